"""One synthetic sample from one integer seed (its fields: :class:`Sample`; stored in shards as
:mod:`omnifit_data.shards.schema` declares).

``make_sample(seed, config, body_model) -> Sample`` is a pure function of the seed
and the config: the same inputs give bitwise-identical arrays in any process.

Every stage draws from its own random stream,
``np.random.default_rng(np.random.SeedSequence([seed, STAGE_KEYS[stage]]))``, so that
changing one stage (e.g. more partial points) never shifts the draws of another
(the pose or the outfit of seed 7 stay the same).

Stages: shape -> pose -> expression -> body forward -> outfit -> dress (clothing) ->
full cloud -> partial cloud (visibility) -> front render -> normalisation (+ optional
scale distortion). :func:`sample_clothed` runs the sampling stages on any clothed
mesh (also a real scan with a known body), :func:`make_sample` runs them all.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from omnifit_data.body.geometry import vertex_normals
from omnifit_data.configio import dataclass_from_dict
from omnifit_data.synth.mesh import ClothedMesh

__all__ = ["GENERATOR_VERSION", "MIN_CLOUD_POINTS", "PRESETS", "STAGE_KEYS", "Sample", "SynthConfig", "load_synth_config",
           "DressedBody", "dressed_body", "make_sample", "sample_clothed", "stage_rng", "body_forward", "landmark_indices"]

GENERATOR_VERSION = "omnifit-synth/1"
PRESETS: tuple[str, ...] = ("cape_like", "4ddress_like")
DEFAULT_POSE_PRESET = {"cape_like": "daily", "4ddress_like": "diverse"}
#: the second entry of each stage's SeedSequence; never renumber (it would change every sample)
STAGE_KEYS: dict[str, int] = {
    "shape": 1, "pose": 2, "expression": 3, "outfit": 4, "dress": 5,
    "full": 6, "view": 7, "partial": 8, "distortion": 9,
}


@dataclasses.dataclass
class Sample:
    """Everything one training or evaluation example needs. Metres, world frame.

    Attributes:
        points_full: Nx3 float32 points on the clothed surface.
        normals_full: Nx3 float32 unit normals of those points.
        colors_full: Nx3 uint8 RGB colours of those points.
        points_partial: Npx3 float32 points on the surfaces visible from ``view_dir``.
        view_dir: 3 float32 unit direction from the body towards the partial-view viewer.
        image: HxWx3 uint8 orthographic front render of the clothed human.
        mask: HxW bool foreground mask of ``image``.
        camera: orthographic camera: ``center`` [3], ``half_extent`` (metres), ``direction`` [3], ``up`` [3],
            ``resolution`` [2].
        landmarks: Mx3 float32 ground-truth landmark positions (body vertices at the landmark ids).
        joints: 55x3 float32 posed joints.
        vertices: Vx3 float32 posed body vertices.
        params: SMPL-X parameters, flat float32 arrays keyed by SMPL-X names (``betas [S]``,
            ``global_orient [3]``, ``body_pose [63]``, ``left_hand_pose [45]``, ``right_hand_pose [45]``,
            ``jaw_pose [3]``, ``leye_pose [3]``, ``reye_pose [3]``, ``expression [E]``, ``transl [3]``).
        norm_center: 3 float32 centre of the [-0.9, 0.9] normalisation.
        norm_scale: float32 factor S that restores metric size, ``X = X_norm * S + norm_center``.
        meta: JSON-serialisable dict: id, seed, preset, garments, generator version, ...
        clothed_mesh: optional ``(vertices [Vc,3] f32, faces [Fc,3] i64, colors [Vc,3] u8)``, on request only.
        views: optional Rx HxWx3 uint8 renders of ``render_views`` yaw-spaced orthographic cameras
            (``views[0]`` is the front view), None without ``render_views``.
        view_masks: optional RxHxW bool masks of ``views``; view_cameras: ``{"views": [R cameras]}``
            (each camera like ``camera``).

    Camera, points and scale distortion: see :mod:`omnifit_data.synth.render` and
    :mod:`omnifit_data.synth.normalize`; with ``scale_distortion`` the observations
    (``points_full``, ``points_partial``, ``camera``, ``clothed_mesh``) are scaled by
    ``meta["scale_distortion"]`` about ``norm_center`` while the ground truth stays metric.
    """

    points_full: np.ndarray
    normals_full: np.ndarray
    colors_full: np.ndarray
    points_partial: np.ndarray
    view_dir: np.ndarray
    image: np.ndarray
    mask: np.ndarray
    camera: dict[str, Any]
    landmarks: np.ndarray
    joints: np.ndarray
    vertices: np.ndarray
    params: dict[str, np.ndarray]
    norm_center: np.ndarray
    norm_scale: np.float32
    meta: dict[str, Any]
    clothed_mesh: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
    views: np.ndarray | None = None
    view_masks: np.ndarray | None = None
    view_cameras: dict[str, Any] | None = None


# ---------------------------------------------------------------------------------------------
# configuration
# ---------------------------------------------------------------------------------------------
#: the fewest points a synthetic cloud (full or partial) holds: the fewest ``omnifit fit scan`` takes of a scan
#: (``omnifit_model.fitting.plausibility.MIN_SCAN_POINTS``: fewer fit a wrong body with a small residual; a test
#: keeps the two equal), so that every sample can be fitted as it is
MIN_CLOUD_POINTS = 500
#: numeric ranges (inclusive) of the config fields
RANGES: dict[str, tuple[float, float]] = {
    "num_points": (MIN_CLOUD_POINTS, 2_000_000),
    "num_partial": (MIN_CLOUD_POINTS, 1_000_000),
    "image_size": (16, 2048),
    "view_elevation_max_deg": (0.0, 90.0),
    "depth_distance": (0.5, 50.0),
    "depth_noise": (0.0, 0.05),
    "num_landmarks": (0, 100_000),
    "render_views": (0, 16),
}
NORMAL_MODES = ("smooth", "face")


@dataclasses.dataclass(frozen=True)
class SynthConfig:
    """What one sample looks like. YAML-friendly (:meth:`from_dict` / :meth:`to_dict`).

    Attributes:
        preset: "cape_like" (tight daily clothing) or "4ddress_like" (loose: skirts, dresses, coats).
        pose_preset: "daily" or "diverse"; None = the preset's default (cape_like: daily, 4ddress_like: diverse).
        garments: explicit garment names instead of a sampled outfit (None = sample from the preset).
        num_points: N points of the full cloud, at least :data:`MIN_CLOUD_POINTS` (500).
        num_partial: Np points of the partial cloud, from :data:`MIN_CLOUD_POINTS` to ``num_points``: the partial
            cloud is the part of the same surface one sensor sees from one side (about half of its area), so it
            holds no more points than the cloud of the whole surface. (The samplers themselves would supply any
            count: the view mode draws area-uniform on the visible surface until it has ``num_partial`` points, the
            depth mode refines its pixel grid until enough pixels hit; the rule is about what a partial scan is.)
        image_size: side of the square front render, pixels.
        render: False skips the front render (image and mask are then all zero).
        partial_mode: "view" (area-uniform on the visible surface) or "depth" (perspective depth sensor).
        view_elevation_max_deg: partial-view elevation limit, degrees (the direction is uniform on that band).
        depth_distance: depth-sensor distance from the mesh centre, metres ("depth" mode).
        depth_noise: Gaussian depth noise sigma, metres ("depth" mode).
        normals: "smooth" (interpolated vertex normals) or "face" normals for ``normals_full``.
        scale_distortion: None, or (lo, hi) factor range (e.g. (0.3, 3.0)), see :mod:`~omnifit_data.synth.normalize`.
        num_landmarks: M landmarks (the body model's dense landmark set of that size).
        return_mesh: keep the clothed mesh in ``Sample.clothed_mesh``.
        render_views: R extra orthographic renders at yaw ``j * 360 / R`` from the front
            (``Sample.views``; 0, the default, renders none). Left out of :meth:`to_dict` while 0, so
            the configs (and config hashes) written before it existed stay the same.
        shape: body shapes, "adult" (the default: typical adults, :func:`~omnifit_data.synth.shapes.sample_betas`)
            or "wide" (rest statures 1.0-2.3 m and wider coefficients, for training beyond typical adults).
            Left out of :meth:`to_dict` while "adult", like ``render_views``.
    """

    preset: str = "cape_like"
    pose_preset: str | None = None
    garments: tuple[str, ...] | None = None
    num_points: int = 20_000
    num_partial: int = 10_000
    image_size: int = 256
    render: bool = True
    partial_mode: str = "view"
    view_elevation_max_deg: float = 30.0
    depth_distance: float = 2.5
    depth_noise: float = 0.002
    normals: str = "smooth"
    scale_distortion: tuple[float, float] | None = None
    num_landmarks: int = 600
    return_mesh: bool = False
    render_views: int = 0
    shape: str = "adult"

    def __post_init__(self) -> None:
        from omnifit_data.synth.normalize import DISTORTION_LIMITS
        from omnifit_data.synth.visibility import PARTIAL_MODES

        if self.preset not in PRESETS:
            raise ValueError(f"SynthConfig.preset: unknown preset {self.preset!r}; valid: {list(PRESETS)}")
        if self.pose_preset is not None:
            from omnifit_data.synth.poses import POSE_PRESETS

            if self.pose_preset not in POSE_PRESETS:
                raise ValueError(f"SynthConfig.pose_preset: unknown pose preset {self.pose_preset!r}; "
                                 f"valid: {list(POSE_PRESETS)} (or null for the preset's default)")
        if self.garments is not None:
            if isinstance(self.garments, str) or not all(isinstance(g, str) for g in self.garments):
                raise ValueError(f"SynthConfig.garments must be a list of garment names, got {self.garments!r}")
            object.__setattr__(self, "garments", tuple(self.garments))
            valid = _valid_garments()
            bad = [g for g in self.garments if valid is not None and g not in valid]
            if bad:
                raise ValueError(f"SynthConfig.garments: unknown garment(s) {bad}; valid: {sorted(valid)}")
        for name, (lo, hi) in RANGES.items():
            val = getattr(self, name)
            is_int = isinstance(lo, int)
            if isinstance(val, bool) or not isinstance(val, int | float) or (is_int and int(val) != val):
                raise ValueError(f"SynthConfig.{name} must be {'an integer' if is_int else 'a number'}, got {val!r}")
            if not (lo <= val <= hi) or (isinstance(val, float) and not math.isfinite(val)):
                raise ValueError(f"SynthConfig.{name}={val!r} is out of range; valid: [{lo}, {hi}]")
            object.__setattr__(self, name, int(val) if is_int else float(val))
        if self.num_partial > self.num_points:
            raise ValueError(f"SynthConfig.num_partial={self.num_partial} is more than num_points={self.num_points}: a "
                             "partial cloud sees part of the surface the full cloud covers, so it holds at most as many points")
        if self.partial_mode not in PARTIAL_MODES:
            raise ValueError(f"SynthConfig.partial_mode: unknown mode {self.partial_mode!r}; valid: {list(PARTIAL_MODES)}")
        from omnifit_data.synth.shapes import SHAPE_MODES

        if self.shape not in SHAPE_MODES:
            raise ValueError(f"SynthConfig.shape: unknown shape mode {self.shape!r}; valid: {list(SHAPE_MODES)}")
        if self.normals not in NORMAL_MODES:
            raise ValueError(f"SynthConfig.normals: unknown mode {self.normals!r}; valid: {list(NORMAL_MODES)}")
        for name in ("render", "return_mesh"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"SynthConfig.{name} must be true or false, got {getattr(self, name)!r}")
        if self.scale_distortion is not None:
            sd = self.scale_distortion
            lo_l, hi_l = DISTORTION_LIMITS
            ok = (not isinstance(sd, str | bytes) and len(sd) == 2
                  and all(isinstance(x, int | float) and not isinstance(x, bool) for x in sd))
            if not ok or not (lo_l <= sd[0] <= sd[1] <= hi_l):
                raise ValueError(f"SynthConfig.scale_distortion must be null or [lo, hi] with "
                                 f"{lo_l} <= lo <= hi <= {hi_l} (e.g. [0.3, 3.0]), got {sd!r}")
            object.__setattr__(self, "scale_distortion", (float(sd[0]), float(sd[1])))

    @property
    def resolved_pose_preset(self) -> str:
        return self.pose_preset if self.pose_preset is not None else DEFAULT_POSE_PRESET[self.preset]

    @classmethod
    def from_dict(cls, d: Mapping[str, Any] | None, source: str = "synth config") -> SynthConfig:
        """Build from a mapping (e.g. YAML); unknown keys and bad values raise ValueError naming ``source``."""
        return dataclass_from_dict(cls, d, source, tuples=("garments", "scale_distortion"))

    @classmethod
    def from_yaml(cls, path) -> SynthConfig:
        import yaml

        with open(path) as f:
            d = yaml.safe_load(f) or {}
        if not isinstance(d, dict):
            raise ValueError(f"{path}: a synth config must be a mapping, got {type(d).__name__}")
        return cls.from_dict(d, source=str(path))

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON/YAML types (tuples as lists)."""
        out = dataclasses.asdict(self)
        for k in ("garments", "scale_distortion"):
            if out[k] is not None:
                out[k] = list(out[k])
        if out["render_views"] == 0:
            del out["render_views"]
        if out["shape"] == "adult":
            del out["shape"]
        return out

    def replace(self, **changes: Any) -> SynthConfig:
        return dataclasses.replace(self, **changes)


def _valid_garments() -> set[str] | None:
    """Garment names the clothing module knows (None when it does not list them)."""
    try:
        from omnifit_data.synth import clothing
    except ImportError:
        return None
    for name in ("GARMENTS", "GARMENT_TYPES", "GARMENT_NAMES"):
        g = getattr(clothing, name, None)
        if g is not None:
            return set(g)
    return None


def load_synth_config(d: Mapping[str, Any] | SynthConfig | None) -> SynthConfig:
    """The pipeline's loader: a mapping, a SynthConfig or None (defaults)."""
    if isinstance(d, SynthConfig):
        return d
    return SynthConfig.from_dict(d)


# ---------------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------------
def stage_rng(seed: int, stage: str) -> np.random.Generator:
    """The random stream of one stage of one sample."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), STAGE_KEYS[stage]]))


_LANDMARKS: dict[tuple[str, int], np.ndarray] = {}


def landmark_indices(body_model, count: int) -> np.ndarray:
    """The body model's landmark vertex ids for ``count`` landmarks (cached per model checksum and count)."""
    key = (body_model.checksum, int(count))
    ids = _LANDMARKS.get(key)
    if ids is None:
        ids = np.zeros(0, dtype=np.int64) if count == 0 else np.asarray(body_model.landmarks(count).indices, dtype=np.int64)
        _LANDMARKS[key] = ids
    return ids


def body_forward(body_model, params: dict[str, np.ndarray]):
    """(vertices [V,3] f32, joints [55,3] f32, BodyParams) of flat float32 SMPL-X ``params``.

    The forward runs on exactly the stored float32 values (through ``BodyParams.from_numpy``),
    so re-running the model on a sample's ``params`` reproduces its ``vertices`` and ``joints``.
    """
    import torch

    from omnifit_data.body import BodyParams

    p = BodyParams.from_numpy(params, num_betas=body_model.num_betas, num_expression=body_model.num_expression,
                              dtype=body_model.dtype).to(body_model.device)
    with torch.no_grad():
        out = body_model(p)
    return (out.vertices[0].cpu().numpy().astype(np.float32), out.joints[0].cpu().numpy().astype(np.float32), p)


def _params_dict(full_pose: np.ndarray, betas: np.ndarray, expression: np.ndarray, num_betas: int,
                 num_expression: int) -> dict[str, np.ndarray]:
    from omnifit_data.body.params import POSE_JOINTS

    fp = np.asarray(full_pose, dtype=np.float64).reshape(55, 3)
    out: dict[str, np.ndarray] = {"betas": np.zeros(num_betas, np.float32)}
    b = np.asarray(betas, dtype=np.float64).reshape(-1)[:num_betas]
    out["betas"][: len(b)] = b
    start = 0
    for name, nj in POSE_JOINTS.items():
        out[name] = fp[start:start + nj].reshape(-1).astype(np.float32)
        start += nj
    out["expression"] = np.zeros(num_expression, np.float32)
    e = np.asarray(expression, dtype=np.float64).reshape(-1)[:num_expression]
    out["expression"][: len(e)] = e
    out["transl"] = np.zeros(3, np.float32)
    order = ("betas", "global_orient", "body_pose", "left_hand_pose", "right_hand_pose", "jaw_pose",
             "leye_pose", "reye_pose", "expression", "transl")
    return {k: out[k] for k in order}


#: the clock of the ``timings`` breakdown (benchmarks set ``time.process_time`` for CPU seconds)
CLOCK = time.perf_counter


class _Timer:
    def __init__(self, sink: dict[str, float] | None) -> None:
        self.sink = sink
        self.t = CLOCK()

    def lap(self, stage: str) -> None:
        now = CLOCK()
        if self.sink is not None:
            self.sink[stage] = self.sink.get(stage, 0.0) + (now - self.t)
        self.t = now


# ---------------------------------------------------------------------------------------------
# the sampling stages on a clothed mesh
# ---------------------------------------------------------------------------------------------
def sample_clothed(
    seed: int,
    config: SynthConfig,
    clothed: ClothedMesh,
    global_orient: np.ndarray,
    timings: dict[str, float] | None = None,
) -> dict[str, Any]:
    """Full cloud, partial cloud, front render and normalisation of a clothed mesh.

    Args:
        seed: the sample's seed (the stages ``full``, ``view``, ``partial``, ``distortion`` draw from it).
        config: the sample config.
        clothed: the posed clothed mesh, metres.
        global_orient: 3 root orientation of the body (sets the front camera).
        timings: optional dict; stage seconds are added to it (``full``, ``visibility_bvh``,
            ``visibility``, ``render``, ``normalize``).
    Returns:
        the Sample fields ``points_full, normals_full, colors_full, points_partial, view_dir, image,
        mask, camera, norm_center, norm_scale`` (float32 / uint8 / bool as in :class:`Sample`),
        ``clothed_mesh`` (or None) and ``info`` (visible share, view angles, distortion, stats).
    """
    from omnifit_data.synth import normalize as nz
    from omnifit_data.synth import render as rd
    from omnifit_data.synth import surface as sf
    from omnifit_data.synth import visibility as vis

    timer = _Timer(timings)
    V = np.asarray(clothed.vertices, dtype=np.float64)
    F = np.asarray(clothed.faces, dtype=np.int64)
    geom = sf.face_geometry(V, F)
    vn = vertex_normals(V, F, geom.normals * geom.areas[:, None])
    full = sf.sample_surface(V, F, config.num_points, stage_rng(seed, "full"), vertex_colors=clothed.vertex_colors,
                             normals=config.normals, geometry=geom, vertex_normal_array=vn)
    timer.lap("full")

    view_dir, az, el = vis.random_view_direction(stage_rng(seed, "view"), config.view_elevation_max_deg)
    inter = vis.make_intersector(V, F)
    timer.lap("visibility_bvh")
    rng_p = stage_rng(seed, "partial")
    if config.partial_mode == "view":
        part = vis.visible_points(V, F, view_dir, config.num_partial, rng_p, intersector=inter, geometry=geom)
    else:
        part = vis.depth_points(V, F, view_dir, config.num_partial, rng_p, distance=config.depth_distance,
                                noise_sigma=config.depth_noise, intersector=inter, geometry=geom)
    timer.lap("visibility")

    res = int(config.image_size)
    camera = rd.front_camera(V, rd.front_direction(global_orient), res)
    if config.render:
        image, mask = rd.render_mesh(V, F, clothed.vertex_colors, camera, vertex_normals=vn)
    else:
        image, mask = np.zeros((res, res, 3), np.uint8), np.zeros((res, res), bool)
    extra = None
    if config.render_views:
        cams = rd.view_cameras(V, rd.front_direction(global_orient), config.render_views, res)
        shots = [rd.render_mesh(V, F, clothed.vertex_colors, c, vertex_normals=vn) if config.render else
                 (np.zeros((res, res, 3), np.uint8), np.zeros((res, res), bool)) for c in cams]
        extra = (np.stack([im for im, _ in shots]), np.stack([m for _, m in shots]), cams)
    timer.lap("render")

    center, S = nz.normalization(V)
    k = nz.sample_distortion(stage_rng(seed, "distortion"), config.scale_distortion)
    points_full, points_partial, mesh_v = full.points, part.points, V
    if k != 1.0:
        points_full = nz.distort(points_full, center, k)
        points_partial = nz.distort(points_partial, center, k)
        mesh_v = nz.distort(V, center, k)
        for cam in [camera, *(extra[2] if extra else [])]:
            cam["center"] = nz.distort(np.asarray(cam["center"]), center, k).tolist()
            cam["half_extent"] = float(cam["half_extent"]) * k
    timer.lap("normalize")
    views = {} if extra is None else {"views": extra[0], "view_masks": extra[1], "view_cameras": {"views": extra[2]}}

    return {
        "points_full": points_full.astype(np.float32),
        "normals_full": full.normals.astype(np.float32),
        "colors_full": full.colors if full.colors is not None else np.zeros((config.num_points, 3), np.uint8),
        "points_partial": points_partial.astype(np.float32),
        "view_dir": part.view_dir.astype(np.float32),
        "image": image,
        "mask": mask,
        "camera": camera,
        "norm_center": center.astype(np.float32),
        "norm_scale": np.float32(S),
        "clothed_mesh": (mesh_v.astype(np.float32), F.copy(), np.asarray(clothed.vertex_colors, np.uint8)[:, :3].copy())
        if config.return_mesh else None,
        **views,
        "info": {
            "visible_share": part.visible_share,
            "view_azimuth_deg": math.degrees(az),
            "view_elevation_deg": math.degrees(el),
            "partial": part.stats,
            "rays": part.rays,
            "scale_distortion": k,
            "clothed_vertices": int(len(V)),
            "clothed_faces": int(len(F)),
            "clothed_area_m2": geom.total_area,
        },
    }


# ---------------------------------------------------------------------------------------------
# the whole sample
# ---------------------------------------------------------------------------------------------
def _coerce(config: Any) -> SynthConfig:
    if isinstance(config, SynthConfig):
        return config
    if config is None or isinstance(config, Mapping):
        return SynthConfig.from_dict(config)
    raise TypeError(f"config must be a SynthConfig or a mapping, got {type(config).__name__}")


@dataclasses.dataclass
class DressedBody:
    """The first half of a sample: the posed, shaped and dressed body (before any point,
    visibility or render stage). Arrays as in :class:`Sample`; ``body_params`` the model-dtype
    :class:`~omnifit_data.body.BodyParams`, ``pose`` the pose prior's draw, ``clothed`` the
    :class:`~omnifit_data.synth.mesh.ClothedMesh`."""

    params: dict[str, np.ndarray]
    vertices: np.ndarray
    joints: np.ndarray
    landmarks: np.ndarray
    body_params: Any
    pose: Any
    clothed: Any


def dressed_body(seed: int, config: Any, body_model: Any, timings: dict[str, float] | None = None) -> DressedBody:
    """Shape, pose, expression, body forward and clothing of ``seed`` (stages ``pose_shape``,
    ``body``, ``dress`` of ``timings``): everything of :func:`make_sample` before the surface
    sampling, visibility and render. No ray casting and no OpenGL, so it is safe to run in a
    process that forks workers afterwards (:mod:`omnifit_data.pool_preload` does)."""
    from omnifit_data.synth.clothing import dress, sample_outfit
    from omnifit_data.synth.poses import sample_expression, sample_pose
    from omnifit_data.synth.shapes import sample_betas

    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    seed = int(seed)
    cfg = _coerce(config)
    timer = _Timer(timings)

    betas = sample_betas(stage_rng(seed, "shape"), body_model, mode=cfg.shape)
    pose = sample_pose(stage_rng(seed, "pose"), cfg.resolved_pose_preset, body_model=body_model)
    expression = sample_expression(stage_rng(seed, "expression"), body_model.num_expression)
    params = _params_dict(pose.full_pose, betas, expression, body_model.num_betas, body_model.num_expression)
    timer.lap("pose_shape")
    vertices, joints, body_params = body_forward(body_model, params)
    landmarks = vertices[landmark_indices(body_model, cfg.num_landmarks)]
    timer.lap("body")

    outfit = _outfit(stage_rng(seed, "outfit"), cfg, sample_outfit)
    clothed = dress(stage_rng(seed, "dress"), outfit, body_model, body_params)
    timer.lap("dress")
    return DressedBody(params, vertices, joints, landmarks, body_params, pose, clothed)


def make_sample(seed: int, config: Any, body_model: Any, timings: dict[str, float] | None = None) -> Sample:
    """The sample of ``seed`` (a non-negative integer) for ``config`` (SynthConfig, mapping or None).

    ``timings``, when given, receives the seconds per stage (it does not change the sample).
    """
    cfg = _coerce(config)
    db = dressed_body(seed, cfg, body_model, timings)
    seed, params, body_params, pose, clothed = int(seed), db.params, db.body_params, db.pose, db.clothed
    sampled = sample_clothed(seed, cfg, clothed, params["global_orient"], timings=timings)
    info = sampled.pop("info")
    import torch

    with torch.no_grad():
        stature = float(body_model.stature(body_params)[0])
    meta = {
        "id": f"{cfg.preset}-{seed:09d}",
        "seed": seed,
        "preset": cfg.preset,
        "pose_preset": cfg.resolved_pose_preset,
        **({"shape": cfg.shape} if cfg.shape != "adult" else {}),
        "pose_family": pose.family,
        "pose_keys": list(pose.keys),
        "hands": list(getattr(pose, "hands", ())),
        "garments": list(clothed.parts),
        "clothing": _jsonable(clothed.meta),
        "stature": stature,
        "body_model": body_model.checksum,
        "num_landmarks": int(cfg.num_landmarks),
        "generator_version": GENERATOR_VERSION,
        **{k: _jsonable(v) for k, v in info.items()},
    }
    return Sample(landmarks=db.landmarks, joints=db.joints, vertices=db.vertices, params=params, meta=meta, **sampled)


def _outfit(rng: np.random.Generator, cfg: SynthConfig, sample_outfit):
    """The preset's random outfit, or (``cfg.garments``) the named garments with random parameters."""
    if cfg.garments is None:
        return sample_outfit(rng, cfg.preset)
    from omnifit_data.synth.clothing import make_outfit

    return make_outfit(rng, list(cfg.garments), preset=cfg.preset)


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, Mapping):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj
