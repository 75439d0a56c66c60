"""The declared shard schema: every stored field's name, dtype and symbolic shape (the fields of
a :class:`~omnifit_data.synth.sample.Sample`).

A shard holds ``n`` samples; every field is one HDF5 dataset shaped ``[n, *shape]`` where
``shape`` may use the symbolic sizes below. A size is fixed inside one shard (it is recorded
in the shard's attributes) and may differ between shards, e.g. two configs with different
point counts.

Symbolic sizes:
    N   points on the full clothed surface       Np  points on the partial (visible) surface
    M   landmarks                                 V   body-model vertices
    H   image height (pixels)                     W   image width (pixels)
    S   shape coefficients (betas)                E   expression coefficients
    R   extra views (``render_views``)

Versions: 2 (written now) adds the optional extra views ``views``, ``view_masks`` and
``view_cameras`` (all three or none; a shard of a config without ``render_views`` has none); a
version-1 shard (no optional fields) is read as it is. :data:`SUPPORTED_VERSIONS` lists what this
OmniFit reads.

Field kinds: ``array`` (numeric, one chunk per sample) and ``json`` (a dict stored as UTF-8
JSON in a fixed-length byte string, so that it is chunked and checksummed like the arrays).
``params/<key>`` hold the SMPL-X parameters (flat, per key), ``camera`` and ``meta`` the
sample's JSON dicts. The ``clothed_mesh`` of a :class:`~omnifit_data.synth.sample.Sample` is
not stored.

Checks (:func:`validate_record`) run on every write and (:func:`check_shard_schema`) on
every open; value ranges (:attr:`Field.check`) run in ``verify`` and, for finiteness, in the
reader.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = [
    "SCHEMA_VERSION",
    "DIMS",
    "Field",
    "FIELDS",
    "FIELD_BY_NAME",
    "PARAM_KEYS",
    "CAMERA_KEYS",
    "SUPPORTED_VERSIONS",
    "OPTIONAL_GROUPS",
    "present_fields",
    "sample_to_record",
    "validate_record",
    "check_shard_schema",
    "SchemaError",
]

SCHEMA_VERSION = 2
SUPPORTED_VERSIONS = (1, 2)
DIMS = ("N", "Np", "M", "V", "H", "W", "S", "E", "R")
PARAM_KEYS = ("betas", "global_orient", "body_pose", "left_hand_pose", "right_hand_pose",
              "jaw_pose", "leye_pose", "reye_pose", "expression", "transl")
CAMERA_KEYS = ("center", "half_extent", "direction", "up", "resolution")


class SchemaError(ValueError):
    """A record or a file does not match the declared schema; the message names file and field."""

    def __init__(self, message: str, field: str | None = None) -> None:
        super().__init__(message)
        self.field = field


@dataclasses.dataclass(frozen=True)
class Field:
    """One stored field.

    Attributes:
        name: HDF5 dataset path inside the shard (``points_full``, ``params/betas``, ...).
        dtype: numpy dtype name on disk (``float32``, ``uint8``, ``bool``, ``int64``, ``uint64``, or ``json``).
        shape: per-sample shape; ints are fixed sizes, strings are symbolic sizes from :data:`DIMS`.
        check: value check used by ``verify``: ``None``, ``"unit"`` (rows have unit norm),
            ``("range", lo, hi)`` (all values inside), or ``"positive"``.
        doc: meaning and unit.
        optional: the field may be absent from a record and a shard (since schema version 2); the
            fields of one :data:`OPTIONAL_GROUPS` entry are present together or not at all.
    """

    name: str
    dtype: str
    shape: tuple[int | str, ...]
    check: Any = None
    doc: str = ""
    optional: bool = False

    @property
    def is_json(self) -> bool:
        return self.dtype == "json"

    @property
    def is_float(self) -> bool:
        return self.dtype.startswith("float")

    def concrete_shape(self, dims: Mapping[str, int]) -> tuple[int, ...]:
        return tuple(d if isinstance(d, int) else int(dims[d]) for d in self.shape)


_POS = ("range", -20.0, 20.0)  # metres: anything outside is a broken sample, not a person
_POSE = ("range", -10.0, 10.0)  # axis-angle components, radians
# shape coefficients, in standard deviations of the shape space: the children's bank (shape: child) reaches 10-11
_SHAPE = ("range", -30.0, 30.0)
FIELDS: tuple[Field, ...] = (
    Field("index", "int64", (), None, "global sample index i (the seed derives from (root seed, i))"),
    Field("seed", "uint64", (), None, "the sample's seed, from the manifest's seed rule"),
    Field("points_full", "float32", ("N", 3), _POS, "points on the clothed surface, metres, world frame"),
    Field("normals_full", "float32", ("N", 3), "unit", "unit normals of points_full"),
    Field("colors_full", "uint8", ("N", 3), None, "RGB colours of points_full"),
    Field("points_partial", "float32", ("Np", 3), _POS, "points on the surfaces visible from view_dir, metres"),
    Field("view_dir", "float32", (3,), "unit", "unit direction from the body towards the partial-view viewer"),
    Field("image", "uint8", ("H", "W", 3), None, "orthographic front render, RGB"),
    Field("mask", "bool", ("H", "W"), None, "foreground mask of image"),
    Field("landmarks", "float32", ("M", 3), _POS, "ground-truth landmark positions, metres"),
    Field("joints", "float32", (55, 3), _POS, "posed SMPL-X joints, metres"),
    Field("vertices", "float32", ("V", 3), _POS, "posed body vertices, metres"),
    Field("norm_center", "float32", (3,), _POS, "centre of the [-0.9, 0.9] normalisation, metres"),
    Field("norm_scale", "float32", (), "positive", "factor S restoring metric size: X = X_norm * S + norm_center"),
    Field("params/betas", "float32", ("S",), _SHAPE, "shape coefficients (standard deviations of the shape space)"),
    Field("params/global_orient", "float32", (3,), _POSE, "root orientation, axis-angle radians"),
    Field("params/body_pose", "float32", (63,), _POSE, "21 body joints, axis-angle radians"),
    Field("params/left_hand_pose", "float32", (45,), _POSE, "15 left-hand joints, axis-angle radians"),
    Field("params/right_hand_pose", "float32", (45,), _POSE, "15 right-hand joints, axis-angle radians"),
    Field("params/jaw_pose", "float32", (3,), _POSE, "jaw, axis-angle radians"),
    Field("params/leye_pose", "float32", (3,), _POSE, "left eye, axis-angle radians"),
    Field("params/reye_pose", "float32", (3,), _POSE, "right eye, axis-angle radians"),
    Field("params/expression", "float32", ("E",), _POSE, "expression coefficients"),
    Field("params/transl", "float32", (3,), _POS, "translation, metres"),
    Field("camera", "json", (), None, "orthographic camera: center [3], half_extent (m), direction [3], up [3], resolution [2]"),
    Field("meta", "json", (), None, "id, seed, preset, garments, generator version, ..."),
    Field("views", "uint8", ("R", "H", "W", 3), None, "R yaw-spaced orthographic renders, RGB (views[0] is the front view)",
          optional=True),
    Field("view_masks", "bool", ("R", "H", "W"), None, "foreground masks of views", optional=True),
    Field("view_cameras", "json", (), None, "{'views': [R cameras, each like 'camera']}", optional=True),
)
FIELD_BY_NAME: dict[str, Field] = {f.name: f for f in FIELDS}
#: optional fields that come together (a record or shard has all of a group's fields or none)
OPTIONAL_GROUPS: tuple[tuple[str, ...], ...] = (("views", "view_masks", "view_cameras"),)


def present_fields(names: Any) -> list[Field]:
    """The declared fields among ``names`` (a record's keys or a shard's datasets): every required
    field plus the optional ones that are there."""
    have = set(names)
    return [f for f in FIELDS if not f.optional or f.name in have]


def _check_camera(cam: Any, where: str, field: str) -> None:
    if not isinstance(cam, Mapping):
        raise SchemaError(f"{where}: field '{field}' must hold camera dicts, got {type(cam).__name__}")
    lack = [k for k in CAMERA_KEYS if k not in cam]
    if lack:
        raise SchemaError(f"{where}: field '{field}' lacks key(s) {lack}")


def _to_jsonable(obj: Any) -> Any:
    if isinstance(obj, Mapping):
        return {str(k): _to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _to_jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def encode_json(obj: Mapping[str, Any]) -> bytes:
    """Canonical UTF-8 JSON (sorted keys, no spaces) of a dict: same dict, same bytes."""
    return json.dumps(_to_jsonable(obj), sort_keys=True, separators=(",", ":"), allow_nan=False).encode("utf-8")


def sample_to_record(sample: Any, index: int, seed: int) -> dict[str, Any]:
    """Flatten a :class:`~omnifit_data.synth.sample.Sample` into ``{field name: array | dict}``.

    ``params`` become ``params/<key>`` (flattened to 1-D), ``camera``/``meta`` stay dicts
    (stored as JSON), ``clothed_mesh`` is dropped. Dtypes are not converted here:
    :func:`validate_record` rejects a wrong one (float64 ground truth would be a silent change).
    """
    rec: dict[str, Any] = {"index": np.int64(index), "seed": np.uint64(seed)}
    for f in FIELDS:
        if f.name in ("index", "seed"):
            continue
        if f.optional and getattr(sample, f.name, None) is None:
            continue
        if f.name.startswith("params/"):
            key = f.name.split("/", 1)[1]
            if key not in sample.params:
                raise SchemaError(f"sample {index}: params has no key '{key}' (has {sorted(sample.params)})")
            rec[f.name] = np.asarray(sample.params[key]).reshape(-1)
        else:
            rec[f.name] = getattr(sample, f.name)
    return rec


def _infer_dims(rec: Mapping[str, Any], where: str) -> dict[str, int]:
    dims: dict[str, int] = {}
    for f in FIELDS:
        if f.is_json or f.name not in rec:
            continue
        shape = np.shape(rec[f.name])
        if len(shape) != len(f.shape):
            raise SchemaError(f"{where}: field '{f.name}' has shape {shape}, expected {_fmt(f.shape)}")
        for d, s in zip(f.shape, shape):
            if isinstance(d, str):
                if dims.setdefault(d, int(s)) != int(s):
                    raise SchemaError(f"{where}: field '{f.name}' has {d}={s}, other fields have {d}={dims[d]}")
    return dims


def _fmt(shape: tuple[int | str, ...]) -> str:
    return "[" + ",".join(str(d) for d in shape) + "]"


def validate_record(rec: Mapping[str, Any], dims: Mapping[str, int] | None = None, where: str = "sample") -> dict[str, int]:
    """Check one record against the schema; return its symbolic sizes.

    Every declared field must be present with the declared dtype (exactly: no silent casts)
    and shape; symbolic sizes must agree across fields and, when ``dims`` is given, with it
    (all samples of a shard share their sizes); floats must be finite; JSON fields must be
    dicts (``camera`` with :data:`CAMERA_KEYS`). Raises :class:`SchemaError` naming the field.
    """
    missing = [f.name for f in FIELDS if f.name not in rec and not f.optional]
    if missing:
        raise SchemaError(f"{where}: missing field(s) {missing}")
    extra = sorted(set(rec) - set(FIELD_BY_NAME))
    if extra:
        raise SchemaError(f"{where}: undeclared field(s) {extra}")
    for group in OPTIONAL_GROUPS:
        have = [g for g in group if g in rec]
        if have and len(have) != len(group):
            raise SchemaError(f"{where}: field(s) {[g for g in group if g not in rec]} missing beside {have} (they come together)")
    got = _infer_dims(rec, where)
    if dims is not None:
        for k, v in got.items():
            if k in dims and dims[k] != v:
                raise SchemaError(f"{where}: size {k}={v} differs from the shard's {k}={dims[k]} "
                                  f"(fields {[f.name for f in FIELDS if k in f.shape]}); all samples of a shard must share sizes")
    for f in present_fields(rec):
        v = rec[f.name]
        if f.is_json:
            if not isinstance(v, Mapping):
                raise SchemaError(f"{where}: field '{f.name}' must be a dict, got {type(v).__name__}")
            if f.name == "camera":
                _check_camera(v, where, "camera")
            if f.name == "view_cameras":
                cams = v.get("views")
                if not isinstance(cams, list) or len(cams) != got.get("R", -1):
                    raise SchemaError(f"{where}: field 'view_cameras' must hold {got.get('R')} cameras in 'views', "
                                      f"got {len(cams) if isinstance(cams, list) else type(cams).__name__}")
                for c in cams:
                    _check_camera(c, where, "view_cameras")
            continue
        a = np.asarray(v)
        if a.dtype != np.dtype(f.dtype):
            raise SchemaError(f"{where}: field '{f.name}' has dtype {a.dtype}, expected {f.dtype}")
        if f.is_float and not np.isfinite(a).all():
            raise SchemaError(f"{where}: field '{f.name}' has NaN or inf values")
    return got


def check_shard_schema(h5: Any, path: Any, fields: list[str] | tuple[str, ...] | None = None) -> tuple[int, dict[str, int]]:
    """Check an open shard's version, sizes and datasets; return ``(n, dims)``.

    ``fields`` restricts the check to the fields a reader needs (default: every required field and
    the optional ones the shard has). Versions :data:`SUPPORTED_VERSIONS` are read.
    """
    ver = h5.attrs.get("schema_version")
    if ver is None:
        raise SchemaError(f"{path}: not an OmniFit shard (no 'schema_version' attribute)")
    if int(ver) not in SUPPORTED_VERSIONS:
        raise SchemaError(f"{path}: schema_version {int(ver)} is not supported by this OmniFit (reads {list(SUPPORTED_VERSIONS)}); "
                          "regenerate the shards or use the matching OmniFit version")
    try:
        n = int(h5.attrs["num_samples"])
        dims = json.loads(h5.attrs["dims"])
    except KeyError as e:
        raise SchemaError(f"{path}: attribute {e} is missing") from None
    names = list(fields) if fields is not None else [f.name for f in present_fields(h5.keys())]
    for name in names:
        f = FIELD_BY_NAME.get(name)
        if f is None:
            raise SchemaError(f"{path}: '{name}' is not a declared field (known: {list(FIELD_BY_NAME)})")
        if name not in h5:
            hint = " (an optional field: the shards were generated without it, e.g. without synth.render_views)" if f.optional else ""
            raise SchemaError(f"{path}: field '{name}' is missing{hint}", field=name)
        ds = h5[name]
        if f.is_json:
            if ds.dtype.kind != "S" or ds.shape != (n,):
                raise SchemaError(f"{path}: field '{name}' must be [n] JSON bytes, has shape {ds.shape} dtype {ds.dtype}", field=name)
            continue
        try:
            want = (n, *f.concrete_shape(dims))
        except KeyError as e:
            raise SchemaError(f"{path}: attribute 'dims' lacks size {e} needed by field '{name}'", field=name) from None
        if ds.shape != want or ds.dtype != np.dtype(f.dtype):
            raise SchemaError(f"{path}: field '{name}' has shape {ds.shape} dtype {ds.dtype}, "
                              f"expected {list(want)} {f.dtype}", field=name)
    return n, dims
