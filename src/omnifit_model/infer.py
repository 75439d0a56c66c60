"""Scan -> SMPL-X with the landmark network: ``OmniFitPipeline``.

```python
from omnifit_model.infer import OmniFitPipeline
pipe = OmniFitPipeline.from_checkpoint("default")       # the shipped compact-v2, or a path to a .safetensors file
res = pipe(points)                                       # [N,3] or [B,N,3] metres (numpy or torch), or a list of clouds
res.params, res.vertices [B,V,3], res.joints [B,55,3]    # SMPL-X in the input's frame and units (metres)
res.landmarks [B,M,3], res.spread [B,M] (metres), res.confidence [B,M] (the fitter's weights, in (0, 1])

pipe = OmniFitPipeline.from_checkpoint("default", scale="predict")   # input of unknown size / units
res = pipe(points_any_units)
res.scale [B]                                            # the factor applied: metric = input * res.scale
res.vertices                                             # in the metric frame (input * scale)
```

Scale (``scale=``, on the pipeline or per call): ``"metric"`` (default: the input is in metres,
factor 1), a positive float (the input times this factor is metric, e.g. 0.01 for centimetres) or
``"predict"``: the shipped scale predictor (``scale-v2``, :mod:`omnifit_model.net.scale_net`) reads
the cloud normalised to [-0.9, 0.9] by its own box and predicts the box's metric size S; the factor
is ``S / s_box`` (``s_box``: the box size in the input's units), so ``X_metric = X_norm * S``. Every
output (landmarks, spread, vertices, joints) is in the metric frame; divide by ``res.scale`` for the
input's frame.

Images (optional, with an image adapter, :mod:`omnifit_model.net.adapter`): ``pipe(points,
images=[front_rgb, side_rgb], cameras=[front_cam, side_cam])`` for one cloud (K >= 1 views, each an
[H,W,3] uint8 array and its camera dict, orthographic or pinhole, in the input's frame and units), or a
list of such lists for B clouds; the pipeline needs ``from_checkpoint(..., adapter="default" | PATH)``.
The cameras follow the cloud through the ``up`` rotation and the scale factor.

Steps: each cloud is reduced to ``num_points`` (a seeded uniform subset, the training
distribution; fewer points are kept as they are), normalised to [-0.9, 0.9] by its own box,
the network predicts landmarks and spreads, they are mapped back to the input frame, and
:func:`~omnifit_model.fitting.fit_to_landmarks` fits SMPL-X with the confidences as
per-landmark weights. Before that, the ``scale`` step brings the cloud to metres (see above).

Yaw retries (``yaw_retry=``, on the pipeline or per call; :mod:`omnifit_model.yaw_retry`): ``"auto"``
(default) looks again at every cloud the network is unsure of (``low_confidence``): it predicts and fits
at ``retry_yaws - 1`` further yaw turns of the cloud and keeps the fit whose body lies closest to the
cloud (``res.retried``, ``res.yaw``: the turn kept). ``"always"`` retries every cloud, ``"off"`` none.

Up axis (``up=``, on the pipeline or per call): the network sees every cloud upright (+Y). ``None`` (the
pipeline's default): the input is Y-up; a 3-vector, or one per cloud ([B,3]): the input's up; ``"auto"``: found
per cloud (:mod:`omnifit_model.upright`): the box axes ranked by the cloud's principal axes, the first kept where
its fit is clearly good, else every candidate predicted and fitted and the one with the smallest landmark rms x
cloud distance kept, on a full scan also weighed by the share of the fitted head that no cloud point covers
(``res.up``: the up used, ``res.up_tried``: the candidates fitted). Everything comes back in the input frame.

Not a human (on by default, ``check_human=False`` to skip; tens of ms per cloud): every landmark fit (before
any cloud refinement, which could wrap a body round an object) gets the measures of
:func:`~omnifit_model.fitting.plausibility.not_human_measures` (``res.human``) and ``res.not_human`` [B], true where
one exceeds its limit (a cylinder, a box, a chair, two people); ``res.not_human_reasons(b)`` names them.

Cloud refinement (``refine="cloud"``, the default; ``refine="off"`` on the pipeline or per call keeps the landmark
fit; about 40 ms per cloud on 2 CPU cores): the landmark fit is refined against the cloud itself, landmarks and
surface together, with a gate for loose clothing seen from one side
(:func:`~omnifit_model.fitting.refine.refine_to_cloud`; it gains 0.85-1.28 cm V2V on every pinned split, BENCHMARKS.md).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np
import torch

from omnifit_data.body.landmarks import LandmarkSet
from omnifit_data.body.model import BodyModel
from omnifit_data.body.params import BodyParams
from omnifit_data.body.skeleton import JOINT_NAMES
from omnifit_model.fitting import FitResult, fit_to_landmarks
from omnifit_model.fitting.plausibility import (
    SINGLE_VIEW_MAX_FULL,
    body_part_masks,
    head_uncovered,
    not_human_measures,
    not_human_reasons,
    single_view_share,
)
from omnifit_model.fitting.refine import RefineOptions, refine_to_cloud
from omnifit_model.net.landmark_net import LandmarkNet
from omnifit_model.net.normalize import denormalize, normalize_cloud
from omnifit_model.net.scale_net import ScaleNet
from omnifit_model.settings import (  # the pipeline's settings, public here as before
    ADAPTER_BASES,
    ADAPTER_CHECKPOINTS,
    CHECKPOINTS,
    LOW_CONFIDENCE_SPREAD_M,
    REFINE_MODES,
    SCALE_CHECKPOINTS,
    SCALE_MODES,
    base_checkpoint,
    check_refine,
    checkpoint_path,
    parse_scale,
    scale_checkpoint_path,
)
from omnifit_model.upright import check_up, choice_score, gate_passes, up_candidates
from omnifit_model.yaw_retry import (
    DEFAULT_YAWS,
    check_mode,
    cloud_to_body_distance,
    yaw_angles,
    yaw_matrices,
)

__all__ = ["OmniFitPipeline", "PipelineResult", "REFINE_MODES", "CHECKPOINTS", "SCALE_CHECKPOINTS", "ADAPTER_CHECKPOINTS", "checkpoint_path",
           "scale_checkpoint_path", "base_checkpoint", "ADAPTER_BASES", "LOW_CONFIDENCE_SPREAD_M",
           "confidence_from_spread", "parse_scale", "predict_scale_factor", "SCALE_MODES"]


def confidence_from_spread(spread: torch.Tensor, full_weight_spread: float = 0.02) -> torch.Tensor:
    """Per-landmark fitting weights from predicted spreads [.., M] (metres): ``min(1, s0 / spread)``.

    A landmark whose expected error is within ``s0`` (2 cm) counts fully; one of 10 cm counts 1/5.
    The power is a measured choice: on the validation shards (``configs/data/val_compact.yaml``, 256
    bodies, 5,000 points, random yaw) weights ``(s0 / spread)^2`` fitted partial clouds *worse* than
    uniform weights on average (-0.035 cm, 95 % interval [-0.132, +0.028]), ``s0 / spread`` better
    (+0.023 cm, [+0.008, +0.039]; full clouds +0.041, [+0.022, +0.067]). The spread is a learned
    confidence, not a calibrated variance: squaring it trusts its ratios too much. (The weights' overall
    scale does not matter where the clamp does not bind: ``s0`` of 1 or 2 cm fit alike.)
    """
    return (full_weight_spread / spread.clamp_min(1e-6)).clamp(max=1.0)




@dataclasses.dataclass
class PipelineResult:
    """The fit of a batch of B clouds, in the input's frame and units (metres).

    Attributes:
        params: SMPL-X parameters (batched).
        vertices: [B,V,3], joints: [B,55,3].
        landmarks: [B,M,3] predicted landmarks; spread: [B,M] their predicted error scale (metres);
        confidence: [B,M] the weights the fitter used.
        fit: the full :class:`FitResult` (residuals, iterations, ...).
        timings: seconds per stage: prepare, scale, network, fit (of each cloud's first look), up (``up="auto"``:
            the other candidates' networks and fits and the choice, 0 otherwise), retry (the yaw retries' networks and
            fits), refine (the cloud refinement, 0 when off), human (the not-a-human measures).
        scale: [B] float64, the factor applied to the input: everything above is in the frame input * scale
            (metres); 1 for ``scale="metric"``.
        retried: [B] bools, the clouds that got yaw retries (:mod:`omnifit_model.yaw_retry`).
        yaw: [B] float64, the yaw turn (radians, about the upright axis) whose prediction was kept (0: the first look).
        cloud_distance: [B] float64, the kept fit's :func:`~omnifit_model.yaw_retry.cloud_to_body_distance`
            (metres) where a cloud was retried or its up axis chosen (``up="auto"``), NaN elsewhere.
        up: [B,3] float64 unit vectors, the up axis each cloud was turned upright by (the input frame; +Y where
            ``up`` was None).
        up_tried: [B] int64, the up candidates predicted and fitted for each cloud (``up="auto"``,
            :mod:`omnifit_model.upright`; 0 where ``up`` was given).
        human: the not-a-human measures of each fit (:func:`~omnifit_model.fitting.plausibility.not_human_measures`),
            name -> [B] float64 (``head_uncovered`` NaN where the cloud is not a full scan); None when not checked.
        not_human: [B] bools, a measure above its limit (:data:`~omnifit_model.fitting.plausibility.NOT_HUMAN_LIMITS`):
            the cloud is likely not one human (an object, two people); :meth:`not_human_reasons` says which.
        landmark_fit: the landmark fit before the cloud refinement (its residuals are the network's landmarks
            against the body that fits them best: what the plausibility checks read); None where the refinement
            was off (``fit`` is the landmark fit).
    """

    params: BodyParams
    vertices: torch.Tensor
    joints: torch.Tensor
    landmarks: torch.Tensor
    spread: torch.Tensor
    confidence: torch.Tensor
    fit: FitResult
    timings: dict[str, float]
    scale: torch.Tensor | None = None
    retried: torch.Tensor | None = None
    yaw: torch.Tensor | None = None
    cloud_distance: torch.Tensor | None = None
    up: torch.Tensor | None = None
    up_tried: torch.Tensor | None = None
    human: dict[str, torch.Tensor] | None = None
    not_human: torch.Tensor | None = None
    landmark_fit: FitResult | None = None

    def not_human_reasons(self, b: int = 0) -> list[str]:
        """Cloud ``b``'s not-a-human findings, one line per measure above its limit, each naming the measure
        (empty: a plausible human, or not checked)."""
        if self.human is None:
            return []
        return not_human_reasons({k: float(v[b]) for k, v in self.human.items()})

    @property
    def median_spread(self) -> torch.Tensor:
        """[B] median predicted spread over each cloud's landmarks (metres, the output frame)."""
        return self.spread.median(1).values

    @property
    def low_confidence(self) -> torch.Tensor:
        """[B] bools: the network is unsure of this cloud (median spread above :data:`LOW_CONFIDENCE_SPREAD_M`),
        a likely failure (an unusual pose, a garment hiding the body): check the fit."""
        return self.median_spread > LOW_CONFIDENCE_SPREAD_M


def _as_batch(points, num_points: int, min_points: int, seed: int) -> torch.Tensor:
    """[B,N,3] float32 from an [N,3] / [B,N,3] array or a list of [Ni,3] clouds (each reduced to num_points).

    Each cloud's subset is drawn by a generator of its own seeded with ``seed``, so it depends on the cloud
    alone, not on its position in the batch or on the other clouds: a cloud fitted alone or in any batch gets
    the same points. Only clouds below ``num_points`` are cut further, to the batch's smallest count (a batch
    shares one count)."""
    clouds = list(points) if isinstance(points, list | tuple) else None
    if clouds is None:
        t = torch.as_tensor(np.asarray(points) if not isinstance(points, torch.Tensor) else points)
        if t.ndim == 2:
            t = t[None]
        if t.ndim != 3 or t.shape[-1] != 3:
            raise ValueError(f"points must be [N, 3] or [B, N, 3], got {list(t.shape)}")
        clouds = list(t)
    out = []
    for i, c in enumerate(clouds):
        c = torch.as_tensor(np.asarray(c) if not isinstance(c, torch.Tensor) else c).detach().cpu()
        if c.ndim != 2 or c.shape[-1] != 3:
            raise ValueError(f"cloud {i}: must be [N, 3], got {list(c.shape)}")
        if c.shape[0] == 0:
            raise ValueError(f"cloud {i}: is empty (0 points)")
        if not c.is_floating_point():
            c = c.double()
        bad = ~torch.isfinite(c).all(-1)
        if bad.any():
            raise ValueError(f"cloud {i}: {int(bad.sum())} point(s) are NaN or infinite")
        if c.shape[0] < min_points:
            raise ValueError(f"cloud {i}: {c.shape[0]} points, fewer than the model needs ({min_points}: one patch per token)")
        out.append(_subset(c, num_points, seed).float())
    n = min(len(c) for c in out)  # a batch shares one count
    return torch.stack([_subset(c, n, seed) for c in out])


def _subset(c: torch.Tensor, k: int, seed: int) -> torch.Tensor:
    """A seeded uniform subset of ``k`` rows of the cloud ``c`` [N,3] (``c`` itself when ``N <= k``); the
    generator is the cloud's own, so the subset depends on ``c`` and ``seed`` alone."""
    if c.shape[0] <= k:
        return c
    return c[torch.randperm(c.shape[0], generator=torch.Generator().manual_seed(seed))[:k]]


@torch.no_grad()
def predict_scale_factor(scale_net: ScaleNet, x: torch.Tensor, up=None, max_points: int = 2048, seed: int = 1) -> torch.Tensor:
    """[B] float64 factors ``f`` such that ``x * f`` is metric, for a batch ``x`` [B,N,3] in any units.

    The clouds are reduced to ``max_points`` (a seeded subset: the predictor's training point count),
    turned upright when ``up`` is given, normalised to [-0.9, 0.9] by their box (size ``s_box`` in the
    input's units); the predictor gives the box's metric size ``S`` and ``f = S / s_box``.
    """
    x = torch.as_tensor(x)
    n = x.shape[1]
    if n > max_points:
        x = x[:, torch.randperm(n, generator=torch.Generator().manual_seed(seed))[:max_points]]
    R = _to_y_up(up)  # the predictor saw upright (+Y) bodies under any yaw
    xd = x.double() if R is None else x.double() @ R.transpose(-1, -2)
    xn, _, s_box = normalize_cloud(xd)
    return scale_net.eval()(xn.float()).scale.double() / s_box


def _to_y_up(up) -> torch.Tensor | None:
    """The rotation [3,3] float64 taking ``up`` (3,) to +Y, or [B,3,3] for one ``up`` per cloud [B,3] (the
    identity for a +Y row); None when ``up`` is None or +Y everywhere."""
    if up is None:
        return None
    u = np.asarray(up.detach().cpu() if isinstance(up, torch.Tensor) else up, dtype=np.float64)
    if u.ndim == 2 and u.shape[-1] == 3:
        rots = [_y_up_matrix(row, up) for row in u]
        if all(r is None for r in rots):
            return None
        return torch.from_numpy(np.stack([np.eye(3) if r is None else r for r in rots]))
    R = _y_up_matrix(u.reshape(-1), up)
    return None if R is None else torch.from_numpy(R)


def _y_up_matrix(u: np.ndarray, given) -> np.ndarray | None:
    """The rotation [3,3] taking the 3-vector ``u`` to +Y (None for +Y itself); ``given``: for the error."""
    if u.shape != (3,) or not np.isfinite(u).all() or not np.linalg.norm(u) > 0:
        raise ValueError(f"up must be a finite non-zero 3-vector, got {given!r}")
    u = u / np.linalg.norm(u)
    if np.allclose(u, [0.0, 1.0, 0.0]):
        return None
    if np.allclose(u, [0.0, -1.0, 0.0]):  # upside down (a camera's Y-down frame): the half turn about X
        return np.diag([1.0, -1.0, -1.0])
    from scipy.spatial.transform import Rotation

    return Rotation.align_vectors([[0.0, 1.0, 0.0]], [u])[0].as_matrix()


class OmniFitPipeline:
    """Cloud -> landmarks (+ spread) -> SMPL-X. See the module docstring."""

    def __init__(self, net: LandmarkNet, landmarks: LandmarkSet, body_model: BodyModel, meta: dict | None = None,
                 num_points: int = 5000, seed: int = 0, use_confidence: bool = True, fit_options=None,
                 scale: str | float = "metric", scale_net: ScaleNet | None = None, scale_points: int = 2048,
                 adapter=None, yaw_retry: str = "auto", retry_yaws: int = DEFAULT_YAWS, refine: str = "cloud",
                 refine_options: RefineOptions | None = None, bridge=None, up=None, check_human: bool = True) -> None:
        if adapter is not None and adapter.base is not net:
            raise ValueError("adapter: its base must be the pipeline's landmark network (load_adapter(path, net))")
        self.adapter = None if adapter is None else adapter.eval()
        self.net, self.landmarks, self.body_model = net.eval(), landmarks, body_model
        self.meta = meta or {}
        self.num_points, self.seed, self.use_confidence, self.fit_options = int(num_points), int(seed), use_confidence, fit_options
        # what the fitter fits the landmarks to: the network's model's vertex ids, or (through a bridge to another
        # SMPL-X-layout model, omnifit_data.body.correspond) the corresponding points on body_model's surface
        self.bridge = bridge
        if bridge is None:
            self.ids = torch.as_tensor(landmarks.indices, dtype=torch.long)
        else:
            if bridge.target_checksum != body_model.checksum or bridge.source_checksum != landmarks.model_checksum:
                raise ValueError("bridge: it must lead from the landmark set's body model to body_model")
            self.ids = bridge.at(landmarks.indices)
        self.min_points = max(net.config.num_tokens, net.config.group_size)
        self.scale_net = None if scale_net is None else scale_net.eval()
        self.scale_points = int(scale_points)
        self.scale = self._check_scale(scale, "scale")
        self.yaw_retry, self.retry_yaws = check_mode(yaw_retry, retry_yaws)
        self.refine = check_refine(refine)
        self.refine_options = refine_options
        self.up = check_up(up, 1) if up is None or isinstance(up, str) else tuple(float(v) for v in check_up(up, 1)[0])
        self.check_human = bool(check_human)
        self._head, self._upper = body_part_masks(body_model.weights.detach().cpu().numpy(), JOINT_NAMES[: body_model.weights.shape[1]])

    def _check_scale(self, value, option: str) -> str | float:
        mode = parse_scale(value, option)
        if mode == "predict" and self.scale_net is None:
            raise ValueError(f"{option}='predict' needs a scale predictor: build the pipeline with "
                             "OmniFitPipeline.from_checkpoint(..., scale='predict') or pass scale_net=")
        return mode

    @classmethod
    def from_checkpoint(cls, checkpoint: str | Path = "default", body_model: BodyModel | str | None = None,
                        scale: str | float = "metric", scale_checkpoint: str | Path = "default", adapter: str | Path | None = None,
                        **kwargs) -> OmniFitPipeline:
        """A pipeline of a shipped checkpoint name or a ``.safetensors`` path, for ``body_model`` (default: the open model).

        ``body_model`` may be any SMPL-X-layout model (a :class:`BodyModel`, a spec such as ``"smplx"`` or a file's
        path): the network runs as trained on its own model (the open model), and its landmarks are carried to
        ``body_model``'s surface through the bridge (:func:`omnifit_data.body.correspond.bridge`: computed once per
        pair of models, about a minute, then cached), so ``res.params`` are ``body_model``'s parameters and
        ``res.vertices`` have its topology. ``self.bridge`` and ``meta["bridge"]`` hold the bridge and its quality.
        A ``log=`` callable receives the bridge's progress lines.

        ``scale``: the default scale mode of its calls (see the module docstring); with ``"predict"`` the scale
        predictor ``scale_checkpoint`` (a shipped name, default ``scale-v2``, or a path) is loaded too.
        ``adapter``: an image adapter for this landmark network (a shipped name, ``"default"`` = ``adapter-v3``,
        or a path; None: no images); it refuses a landmark network other than its base. With a shipped adapter
        name, ``checkpoint="default"`` loads that adapter's base (:func:`base_checkpoint`).
        """
        from omnifit_data.body import load_body_model
        from omnifit_model.net.build import checkpoint_body_checksum, load_landmark_net

        mode = parse_scale(scale, "scale")
        path = checkpoint_path(base_checkpoint(checkpoint, adapter))
        body = load_body_model(body_model or "open") if not isinstance(body_model, BodyModel) else body_model
        trained_for = checkpoint_body_checksum(path)
        net_body, bridge = body, None
        if trained_for != body.checksum:  # another SMPL-X-layout model: run the network as trained, bridge its landmarks
            from omnifit_data.body.correspond import bridge as make_bridge

            net_body = load_body_model("open")
            if net_body.checksum != trained_for:
                raise ValueError(f"{path}: field 'body_model_checksum' is {trained_for[:12]}..., neither the body model's "
                                 f"({body.source}: {body.checksum[:12]}...) nor the open model's ({net_body.checksum[:12]}...): "
                                 "this checkpoint was trained for a body model that is not here")
            bridge = make_bridge(net_body, body, log=kwargs.pop("log", None))
        kwargs.pop("log", None)
        net, lset, meta = load_landmark_net(path, net_body)
        if bridge is not None:
            meta = {**meta, "bridge": bridge.summary()}
        if mode == "predict":
            from omnifit_model.net.scale_build import load_scale_net

            snet, smeta = load_scale_net(scale_checkpoint_path(scale_checkpoint))
            kwargs.setdefault("scale_points", int(smeta.get("input_points", 2048)))
            kwargs["scale_net"] = snet
            meta = {**meta, "scale_predictor": {k: smeta.get(k) for k in ("name", "step", "train_config_hash", "val_pct")}}
        if adapter is not None:
            from omnifit_model.net.adapter import load_adapter

            kwargs["adapter"], ameta = load_adapter(checkpoint_path(adapter, ADAPTER_CHECKPOINTS), net)
            meta = {**meta, "adapter": {k: ameta.get(k) for k in ("name", "step", "train_config_hash", "val_cm", "base_checksum")}}
        return cls(net, lset, body, meta, scale=mode, bridge=bridge, **kwargs)

    @classmethod
    def from_options(cls, options, body_model: BodyModel | str | None = None, log=None) -> OmniFitPipeline:
        """The pipeline of an :class:`omnifit_model.batch.BatchOptions` (what ``omnifit fit scan`` builds from its
        options): its checkpoint, body model (``body_model`` overrides ``options.model``), scale mode and
        predictor, yaw retries and refinement."""
        return cls.from_checkpoint(options.checkpoint, body_model or options.model, scale=options.scale,
                                   scale_checkpoint=options.scale_checkpoint, yaw_retry=options.yaw_retry,
                                   refine=options.refine, log=log)

    @torch.no_grad()
    def predict_scale(self, points, up=None) -> torch.Tensor:
        """[B] float64 factors ``f`` with ``points * f`` metric, from the scale predictor (``up``: as :meth:`__call__`)."""
        if self.scale_net is None:
            raise ValueError("predict_scale needs a scale predictor (from_checkpoint(..., scale='predict') or scale_net=)")
        x = _as_batch(points, self.num_points, self.min_points, self.seed)
        return self._predict_scale(x, _fixed_up(up, len(x), "predict_scale"))

    def _predict_scale(self, x: torch.Tensor, up=None) -> torch.Tensor:
        return predict_scale_factor(self.scale_net, x, up, self.scale_points, self.seed + 1)

    def _factor(self, x: torch.Tensor, scale, up) -> torch.Tensor:
        """[B] float64 factor taking the batch ``x`` to metres, for the mode ``scale`` (None: the pipeline's)."""
        mode = self.scale if scale is None else self._check_scale(scale, "scale")
        if mode == "predict":
            return self._predict_scale(x, up)
        return torch.full((x.shape[0],), 1.0 if mode == "metric" else float(mode), dtype=torch.float64)

    @torch.no_grad()
    def predict_landmarks(self, points, up=None) -> tuple[torch.Tensor, torch.Tensor]:
        """(landmarks [B,M,3], spread [B,M]) in the input frame, metres. ``up``: a (3,) or [B,3] up (see
        :meth:`__call__`; ``"auto"`` needs the fit, so only :meth:`__call__` takes it)."""
        x = _as_batch(points, self.num_points, self.min_points, self.seed)
        return self._predict(x, _fixed_up(up, len(x), "predict_landmarks"))

    def _views(self, images, cameras, c, s, R, factor):
        """The adapter's :class:`~omnifit_model.net.adapter.ViewBatch` of a call's images and cameras (None: none)."""
        if images is None and cameras is None:
            return None
        if self.adapter is None:
            raise ValueError("images need an image adapter: OmniFitPipeline.from_checkpoint(..., adapter='default' or PATH)")
        if images is None or cameras is None:
            raise ValueError(f"give images and cameras together (got {'cameras' if images is None else 'images'} only)")
        from omnifit_model.net.adapter import prepare_views
        from omnifit_model.net.camera import check_camera, scaled_camera

        nested = len(images) > 0 and isinstance(images[0], list | tuple)
        imgs, cams = (images, cameras) if nested else ([images], [cameras])
        if len(imgs) != len(c) or len(cams) != len(c):
            raise ValueError(f"{len(c)} cloud(s) but images for {len(imgs)} and cameras for {len(cams)}")
        if not nested and len(cameras) and isinstance(cameras[0], list | tuple):
            raise ValueError("cameras are nested per cloud but images are not")
        cams = [[scaled_camera(check_camera(cam, f"camera {k}"), float(f)) if float(f) != 1.0 else cam
                 for k, cam in enumerate(row)] if isinstance(row, list | tuple) else row for row, f in zip(cams, factor)]
        rot = None if R is None else (R if R.ndim == 3 else R[None].expand(len(c), 3, 3))
        return prepare_views(imgs if nested else imgs[0], cams if nested else cams[0], c, s, rot,
                             image_size=self.adapter.config.image_size)

    def _predict(self, x: torch.Tensor, up=None, images=None, cameras=None,
                 factor: torch.Tensor | None = None, yaw: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """(landmarks [B,M,3], spread [B,M]) of the batch ``x`` in its own frame; ``yaw`` [B] (radians): turn
        each upright cloud by this much about the vertical axis before the network (and the landmarks back)."""
        R = _to_y_up(up)  # the network was trained on upright (+Y) bodies under any yaw
        if yaw is not None:  # per cloud: upright, then turned (about the origin: the normalisation re-centres)
            R = yaw_matrices(yaw) if R is None else yaw_matrices(yaw) @ R
        xd = x.double() if R is None else x.double() @ R.transpose(-1, -2)
        xn, c, s = normalize_cloud(xd)
        f = torch.ones(len(x), dtype=torch.float64) if factor is None else factor
        views = self._views(images, cameras, c, s, R, f)
        out = self.net(xn.float()) if views is None else self.adapter(xn.float(), views)
        lm = denormalize(out.landmarks.double(), c, s)
        if R is not None:
            lm = lm @ R
        return lm.float(), (out.log_spread.double().exp() * s[:, None]).float()

    @torch.no_grad()
    def __call__(self, points, weights=None, up=None, scale=None, images=None, cameras=None,
                 yaw_retry: str | None = None, refine: str | None = None) -> PipelineResult:
        """Fit B clouds. ``weights``: optional [B,M] or [M] factors on the confidences; ``up``: the
        input's up direction, (3,) for every cloud or [B,3] one per cloud, when it is not +Y (the network sees
        each cloud rotated upright; the landmarks and the fit come back in the input frame, times the scale), or
        ``"auto"``: found per cloud from its principal axes and the fit (:mod:`omnifit_model.upright`), for a
        cloud in any upright convention (None: the pipeline's ``up``, by default +Y); ``scale``: this call's
        scale mode (``"metric"``, ``"predict"`` or a factor; None: the pipeline's); ``images``, ``cameras``: K views
        of the cloud (or B lists of them) for the image adapter (see the module docstring); ``yaw_retry``:
        this call's retry mode (None: the pipeline's); ``refine``: this call's refinement (``"off"`` or ``"cloud"``,
        :mod:`omnifit_model.fitting.refine`; None: the pipeline's)."""
        retry = self.yaw_retry if yaw_retry is None else check_mode(yaw_retry, self.retry_yaws)[0]
        refine = self.refine if refine is None else check_refine(refine)
        t0 = time.perf_counter()
        x = _as_batch(points, self.num_points, self.min_points, self.seed)
        B = len(x)
        up = check_up(self.up if up is None else up, B)
        t1 = time.perf_counter()
        every = torch.arange(B)
        dist = torch.full((B,), float("nan"), dtype=torch.float64)
        tried = torch.zeros(B, dtype=torch.long)
        if isinstance(up, str):  # "auto": the first candidate of every cloud, then the others where it is not clearly right
            look, up, d, n = self._auto_up(x, scale, images, cameras, weights)
            dist, tried = torch.from_numpy(d), torch.from_numpy(n)
        else:
            look = self._look(x, every, up, scale, images, cameras, weights)
        x, factor = look.x, look.factor  # x: the fits' frame from here on (metres, the scale factor applied)
        fit = look.fit
        ups = torch.tensor([[0.0, 1.0, 0.0]], dtype=torch.float64).expand(B, 3).clone() if up is None else torch.from_numpy(np.array(up))
        timings = {"prepare": t1 - t0, "up": 0.0, **look.timings, "retry": 0.0, "refine": 0.0, "human": 0.0}
        res = PipelineResult(fit.params, fit.vertices, fit.joints, look.landmarks, look.spread, look.confidence, fit,
                             timings, factor, torch.zeros(B, dtype=torch.bool), torch.zeros(B, dtype=torch.float64),
                             dist, ups, tried)
        todo = {"off": torch.zeros_like(res.retried), "auto": res.low_confidence, "always": torch.ones_like(res.retried)}[retry]
        if bool(todo.any()):
            t3 = time.perf_counter()
            res = self._retry(res, x, torch.nonzero(todo).flatten(), weights, up, images, cameras, factor)
            res.timings["retry"] = time.perf_counter() - t3
        if self.check_human:  # on the landmark fit, which the limits were calibrated on (before any refinement)
            t5 = time.perf_counter()
            rms = _rms(res.fit.residuals)
            found = [not_human_measures(x[b].double().numpy(), res.vertices[b].double().numpy(), self._head, self._upper,
                                        float(rms[b])) for b in range(B)]
            res.human = {k: torch.tensor([f[k] for f in found], dtype=torch.float64) for k in found[0]}
            res.not_human = torch.tensor([bool(not_human_reasons(f)) for f in found])
            res.timings["human"] = time.perf_counter() - t5
        if refine == "cloud":
            t4 = time.perf_counter()
            fit = refine_to_cloud(self.body_model, res.fit, res.landmarks, self.ids, res.confidence, x, self.refine_options,
                                  seed=self.seed)
            res = dataclasses.replace(res, params=fit.params, vertices=fit.vertices, joints=fit.joints, fit=fit,
                                      landmark_fit=res.fit)
            res.timings["refine"] = time.perf_counter() - t4
        return res

    def fit_files(self, files, units: str = "m", up="auto", points: int = 20000, batch_size: int = 16,
                  skip_extent_check: bool = False, log=None):
        """Fit scan files (meshes or clouds, any format :func:`omnifit_data.scanprep.prepare_scan` reads), yielding
        one :class:`omnifit_model.batch.ScanFit` per file, in input order, as its batch completes.

        The same steps as ``omnifit fit scan FILES --out OUT`` without the writing (:mod:`omnifit_model.batch`):
        files load in a background thread while the previous batch fits, at most two batches are held at a
        time (memory stays flat for thousands of files), and a bad file is a ``ScanFit`` with its ``error``
        (one line) instead of an exception. ``files``: paths, or the output of
        :func:`omnifit_model.batch.find_scans` (folders and globs). ``units``: the files' units (``m``, ``cm``,
        ``mm``); ``up``: ``"auto"`` (found per scan), 3 numbers or None (+Y); ``points``: sampled from a mesh or
        kept of a cloud. Scale, yaw retries and refinement are this pipeline's. Each ``ScanFit`` holds the fit
        (``.fit``, a batch of one, metres), ``.summary`` (as ``summary.json``) and ``.review`` arrays."""
        from omnifit_model.batch import BatchOptions, fit_files

        options = BatchOptions(units=units, up=up, points=points, scale=self.scale, yaw_retry=self.yaw_retry,
                               refine=self.refine, skip_extent_check=skip_extent_check)
        return fit_files(files, options, pipeline=self, batch_size=batch_size, log=log)

    def _fit(self, lm: torch.Tensor, spread: torch.Tensor, weights=None) -> tuple[torch.Tensor, FitResult]:
        """(confidences [B,M], the fit) of predicted landmarks and spreads."""
        conf = confidence_from_spread(spread) if self.use_confidence else torch.ones_like(spread)
        if weights is not None:
            conf = conf * torch.as_tensor(weights, dtype=conf.dtype)
        return conf, fit_to_landmarks(self.body_model, lm, self.ids, weights=conf, options=self.fit_options)

    def _look(self, x: torch.Tensor, rows: torch.Tensor, up, scale, images, cameras, weights) -> _Look:
        """Scale, predict and fit the clouds ``x[rows]`` [n], cloud ``rows[j]`` turned upright by ``up[j]`` (an [n,3]
        array; None: +Y); ``images``, ``cameras``, ``weights``: the call's, for the B clouds of ``x``."""
        identity = len(rows) == len(x) and bool((rows == torch.arange(len(x))).all())
        t0 = time.perf_counter()
        xs = x if identity else x[rows]
        factor = self._factor(xs, scale, up)
        if not bool((factor == 1.0).all()):
            xs = xs.double() * factor[:, None, None]
        t1 = time.perf_counter()
        if identity:
            imgs, cams, w = images, cameras, weights
        else:
            imgs, cams = _views_of_rows(images, cameras, rows)
            w = _weights_of_rows(weights, rows)
        lm, spread = self._predict(xs, up, imgs, cams, factor)
        t2 = time.perf_counter()
        conf, fit = self._fit(lm, spread, w)
        return _Look(xs, factor, lm, spread, conf, fit, {"scale": t1 - t0, "network": t2 - t1, "fit": time.perf_counter() - t2})

    def _auto_up(self, x: torch.Tensor, scale, images, cameras, weights) -> tuple[_Look, np.ndarray, np.ndarray, np.ndarray]:
        """(the look kept per cloud, its up [B,3], its cloud distance [B] (metres), the candidates tried [B]) for
        ``up="auto"``: each cloud's first candidate (:func:`~omnifit_model.upright.up_candidates`) is kept where
        :func:`~omnifit_model.upright.gate_passes`; elsewhere every candidate is predicted and fitted and the
        smallest :func:`~omnifit_model.upright.choice_score` wins (the first on ties). Per cloud, nothing depends
        on the other clouds of the batch."""
        B = len(x)
        cands = [up_candidates(c.double().numpy()) for c in x]
        up = np.stack([c.axes[0] for c in cands])
        look = self._look(x, torch.arange(B), up, scale, images, cameras, weights)
        t0 = time.perf_counter()
        rms = _rms(look.fit.residuals)
        dist = cloud_to_body_distance(look.x, look.fit.vertices, seed=self.seed)
        tried = np.ones(B, dtype=np.int64)
        todo = [b for b in range(B) if cands[b].ambiguous or not bool(gate_passes(rms[b], dist[b]))]
        if todo:
            rows = torch.tensor([b for b in todo for _ in cands[b].axes[1:]], dtype=torch.long)
            more = self._look(x, rows, np.concatenate([cands[b].axes[1:] for b in todo]), scale, images, cameras, weights)
            rms2 = _rms(more.fit.residuals)
            dist2 = cloud_to_body_distance(more.x, more.fit.vertices, seed=self.seed)
            full = {b: single_view_share(x[b].double().numpy()) < SINGLE_VIEW_MAX_FULL for b in todo}
            head = np.full(B, np.nan)
            head2 = np.full(len(rows), np.nan)
            for b in todo:
                if full[b]:
                    head[b] = head_uncovered(look.x[b].double().numpy(), look.fit.vertices[b].double().numpy()[self._head])
            for j, b in enumerate(rows.tolist()):
                if full[b]:
                    head2[j] = head_uncovered(more.x[j].double().numpy(), more.fit.vertices[j].double().numpy()[self._head])
            score = choice_score(rms, dist, look.factor.numpy(), head)
            score2 = choice_score(rms2, dist2, more.factor.numpy(), head2)
            dst, src, j = [], [], 0
            for b in todo:
                k = len(cands[b].axes) - 1
                best = j + int(np.argmin(score2[j : j + k]))
                if score2[best] < score[b]:
                    dst.append(b)
                    src.append(best)
                    up[b], dist[b] = cands[b].axes[1 + best - j], dist2[best]
                tried[b] = k + 1
                j += k
            look = look.merged(more, torch.tensor(dst, dtype=torch.long), torch.tensor(src, dtype=torch.long))
            for k, v in more.timings.items():  # the other candidates' scale, network and fit count as those stages
                look.timings[k] = look.timings.get(k, 0.0) + v
        look.timings["up"] = time.perf_counter() - t0 - (sum(more.timings.values()) if todo else 0.0)
        return look, up, dist, tried

    def _retry(self, res: PipelineResult, x: torch.Tensor, idx: torch.Tensor, weights, up, images, cameras,
               factor: torch.Tensor) -> PipelineResult:
        """``res`` with the clouds ``idx`` [n] predicted and fitted again at every yaw turn; per cloud the fit
        closest to the cloud (:func:`~omnifit_model.yaw_retry.cloud_to_body_distance`) is kept. ``up``: None, or
        one [B,3] up per cloud."""
        angles = yaw_angles(self.retry_yaws)  # [K]
        n, K = len(idx), len(angles)
        rows = idx.repeat_interleave(K)  # candidate j: cloud rows[j] turned by angles[j % K]
        yaw = angles.repeat(n)
        xs = x[rows]
        imgs, cams = _views_of_rows(images, cameras, rows)  # the same views for every turn (the cameras follow the turn)
        up_rows = None if up is None else np.asarray(up)[rows.numpy()]
        lm, spread = self._predict(xs, up_rows, imgs, cams, factor[rows], yaw)
        conf, fit = self._fit(lm, spread, _weights_of_rows(weights, rows))
        # x is already in the fits' frame (metres, the scale factor applied)
        d0 = cloud_to_body_distance(x[idx], res.vertices[idx], seed=self.seed)  # [n], the first looks
        d = cloud_to_body_distance(xs, fit.vertices, seed=self.seed).reshape(n, K)
        best = d.argmin(1)
        better = torch.from_numpy(d[np.arange(n), best] < d0)  # ties keep the first look
        dst, src = idx[better], torch.from_numpy(np.arange(n) * K + best)[better]  # rows of res <- candidate rows
        kept = _merge_fit(res.fit, fit, dst, src)
        retried = res.retried.clone()
        retried[idx] = True
        yaw_kept = res.yaw.clone()
        yaw_kept[dst] = yaw[src]
        dist = res.cloud_distance.clone()
        dist[idx] = torch.from_numpy(np.minimum(d.min(1), d0))
        return dataclasses.replace(res, params=kept.params, vertices=kept.vertices, joints=kept.joints,
                                   landmarks=_put(res.landmarks, lm, dst, src), spread=_put(res.spread, spread, dst, src),
                                   confidence=_put(res.confidence, conf, dst, src), fit=kept, retried=retried, yaw=yaw_kept,
                                   cloud_distance=dist)


@dataclasses.dataclass
class _Look:
    """One prediction and fit of n clouds: ``x`` [n,N,3] in the fits' frame (the scale ``factor`` [n] applied),
    landmarks [n,M,3], spread and confidence [n,M], the fit, seconds per stage."""

    x: torch.Tensor
    factor: torch.Tensor
    landmarks: torch.Tensor
    spread: torch.Tensor
    confidence: torch.Tensor
    fit: FitResult
    timings: dict[str, float]

    def merged(self, other: _Look, dst: torch.Tensor, src: torch.Tensor) -> _Look:
        """This look with its rows ``dst`` replaced by ``other``'s rows ``src``."""
        if len(dst) == 0:
            return self
        return _Look(_put(self.x, other.x, dst, src), _put(self.factor, other.factor, dst, src),
                     _put(self.landmarks, other.landmarks, dst, src), _put(self.spread, other.spread, dst, src),
                     _put(self.confidence, other.confidence, dst, src), _merge_fit(self.fit, other.fit, dst, src),
                     self.timings)


def _fixed_up(up, batch: int, what: str) -> np.ndarray | None:
    """A given ``up`` ([B,3] or None) for the calls that do not fit (``"auto"`` is refused)."""
    u = check_up(up, batch)
    if isinstance(u, str):
        raise ValueError(f"{what}: up='auto' chooses the up axis by the fit; call the pipeline itself, or give the up axis")
    return u


def _put(a: torch.Tensor, b: torch.Tensor, dst: torch.Tensor, src: torch.Tensor) -> torch.Tensor:
    """A copy of ``a`` with its rows ``dst`` taken from ``b``'s rows ``src`` (floats in the wider of the two dtypes)."""
    dt = torch.promote_types(a.dtype, b.dtype) if a.is_floating_point() and b.is_floating_point() else a.dtype
    out = a.to(dt, copy=True)
    out[dst] = b[src].to(dt)
    return out


def _merge_fit(f0: FitResult, f1: FitResult, dst: torch.Tensor, src: torch.Tensor) -> FitResult:
    """``f0`` with its bodies ``dst`` replaced by ``f1``'s bodies ``src``."""
    params = BodyParams(**{f.name: _put(getattr(f0.params, f.name), getattr(f1.params, f.name), dst, src)
                           for f in dataclasses.fields(BodyParams)})
    return FitResult(params, _put(f0.vertices, f1.vertices, dst, src), _put(f0.joints, f1.joints, dst, src),
                     _put(f0.residuals, f1.residuals, dst, src), max(f0.iterations, f1.iterations),
                     f0.wall_time + f1.wall_time, f0.method,
                     None if f0.converged is None or f1.converged is None else _put(f0.converged, f1.converged, dst, src))


def _views_of_rows(images, cameras, rows: torch.Tensor) -> tuple[list | None, list | None]:
    """The call's views (one cloud's list, or B lists) repeated for the candidate rows (cloud ``rows[j]``)."""
    if images is None:
        return None, None
    nested = len(images) > 0 and isinstance(images[0], list | tuple)
    imgs = [(images if nested else [images])[int(r)] for r in rows]
    cams = [(cameras if nested else [cameras])[int(r)] for r in rows]
    return imgs, cams


def _weights_of_rows(weights, rows: torch.Tensor):
    """The call's ``weights`` ([B,M] or [M]) for the candidate rows."""
    if weights is None:
        return None
    w = torch.as_tensor(weights)
    return w[rows] if w.ndim == 2 else w


def _rms(residuals: torch.Tensor) -> np.ndarray:
    """[B] float64 root-mean-square of each body's landmark residuals [B,M] (metres)."""
    return residuals.detach().double().square().mean(1).sqrt().cpu().numpy()
