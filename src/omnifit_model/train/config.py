"""Training configuration: one YAML file per experiment (``configs/model/*.yaml``), overridable
from the command line with dotted keys (``--set model.dim=192 optim.lr=3e-4``).

Sections: ``model`` (:class:`~omnifit_model.net.landmark_net.LandmarkNetConfig`), ``landmarks``
(count, allocation, seed of the body model's dense set), ``data`` (reader settings), ``optim``,
``loss``, ``schedule`` (steps, logging, checkpoint and validation intervals).

The scale predictor (``omnifit train scale``) has its own :class:`ScaleTrainConfig`: ``model``
(:class:`~omnifit_model.net.scale_net.ScaleNetConfig`), the same ``data``, ``optim`` and ``schedule``
sections, ``loss`` (:class:`ScaleLossConfig`) and ``augment`` (:class:`ScaleAugmentConfig`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from pathlib import Path
from typing import Any

from omnifit_data.configio import apply_overrides, check_fields, dataclass_from_dict
from omnifit_model.net.landmark_net import LandmarkNetConfig
from omnifit_model.net.scale_net import ScaleNetConfig
from omnifit_model.train.augment import LandmarkAugmentConfig

__all__ = ["TrainConfig", "DataConfig", "OptimConfig", "LossConfig", "ScheduleConfig", "LandmarkConfig",
           "ScaleTrainConfig", "ScaleLossConfig", "ScaleAugmentConfig", "load_config", "load_scale_config",
           "check_positive", "check_data", "check_optim", "check_schedule", "from_sections"]


def check_positive(source: str, name: str, v: Any, integer: bool = True, zero: bool = False) -> None:
    """``{source}.{name}`` must be a positive (``zero``: non-negative) integer (``integer=False``: number)."""
    ok_type = (isinstance(v, int) and not isinstance(v, bool)) if integer else (isinstance(v, int | float) and not isinstance(v, bool))
    if not ok_type or v < 0 or (v == 0 and not zero):
        raise ValueError(f"{source}.{name} must be a {'non-negative' if zero else 'positive'} {'integer' if integer else 'number'}, got {v!r}")


@dataclasses.dataclass(frozen=True)
class LandmarkConfig:
    """The landmark set: ``body_model.landmarks(count, allocation, seed)``."""

    count: int = 600
    allocation: dict[str, int] | None = None
    seed: int = 0


@dataclasses.dataclass(frozen=True)
class DataConfig:
    """Reader settings (see :class:`omnifit_data.shards.reader.ShardDataset`).

    Attributes:
        num_points: an int or [lo, hi]: points per cloud, one count per batch.
        partial_ratio: share of single-view partial clouds (None: the manifest's reader default).
        rotate: "yaw", "so3" or None.
        num_workers: DataLoader worker processes (0: read in the training process).
        val_samples: validation samples (the first ones of --val), val_points: their point count.
    """

    num_points: int | tuple[int, int] = (5000, 10000)
    partial_ratio: float | None = None
    rotate: str | None = "yaw"
    num_workers: int = 0
    val_samples: int = 128
    val_points: int = 5000


@dataclasses.dataclass(frozen=True)
class OptimConfig:
    """AdamW with linear warm-up then cosine decay to ``lr * min_lr_ratio``."""

    batch_size: int = 16
    lr: float = 1e-3
    weight_decay: float = 0.05
    betas: tuple[float, float] = (0.9, 0.999)
    warmup_steps: int = 200
    min_lr_ratio: float = 0.05
    grad_clip: float = 1.0
    amp: str = "auto"  # "auto" (bf16 autocast on CUDA, off on CPU), "bf16", "fp16", "off"


@dataclasses.dataclass(frozen=True)
class LossConfig:
    """Weights of the loss terms (see :mod:`omnifit_model.train.losses`); ``anchor_sigma`` in normalised units."""

    l1: float = 1.0
    anchor: float = 0.05
    anchor_sigma: float = 0.05
    vote: float = 1.0
    spread: float = 0.05


@dataclasses.dataclass(frozen=True)
class ScheduleConfig:
    """Steps and intervals (in optimizer steps)."""

    steps: int = 6000
    log_every: int = 10
    checkpoint_every: int = 200
    val_every: int = 500
    seed: int = 0


def check_data(s: str, data: DataConfig, num_tokens: int, group_size: int) -> None:
    """The ``data`` section of config ``s`` for a network reading ``num_tokens`` groups of ``group_size`` points."""
    np_ = data.num_points
    lo, hi = (np_, np_) if isinstance(np_, int) else tuple(np_)
    if not (isinstance(lo, int) and isinstance(hi, int) and 0 < lo <= hi):
        raise ValueError(f"{s}.data.num_points must be an int or [lo, hi] with 0 < lo <= hi, got {np_!r}")
    if lo < num_tokens or lo < group_size:
        raise ValueError(f"{s}.data.num_points: {lo} points is fewer than model.num_tokens ({num_tokens}) "
                         f"or model.group_size ({group_size})")
    if data.partial_ratio is not None and not 0 <= data.partial_ratio <= 1:
        raise ValueError(f"{s}.data.partial_ratio must be in [0, 1] or null, got {data.partial_ratio!r}")
    if data.rotate not in ("yaw", "so3", None):
        raise ValueError(f"{s}.data.rotate must be 'yaw', 'so3' or null, got {data.rotate!r}")
    check_positive(f"{s}.data", "num_workers", data.num_workers, zero=True)
    check_positive(f"{s}.data", "val_samples", data.val_samples, zero=True)
    check_positive(f"{s}.data", "val_points", data.val_points)


def check_optim(s: str, o: OptimConfig) -> None:
    """The ``optim`` section of config ``s``."""
    check_positive(f"{s}.optim", "batch_size", o.batch_size)
    check_positive(f"{s}.optim", "lr", o.lr, integer=False)
    check_positive(f"{s}.optim", "weight_decay", o.weight_decay, integer=False, zero=True)
    check_positive(f"{s}.optim", "warmup_steps", o.warmup_steps, zero=True)
    check_positive(f"{s}.optim", "grad_clip", o.grad_clip, integer=False, zero=True)
    if not 0 <= o.min_lr_ratio <= 1:
        raise ValueError(f"{s}.optim.min_lr_ratio must be in [0, 1], got {o.min_lr_ratio!r}")
    if o.amp not in ("auto", "bf16", "fp16", "off"):
        raise ValueError(f"{s}.optim.amp must be auto, bf16, fp16 or off, got {o.amp!r}")


def check_schedule(s: str, sc: ScheduleConfig) -> None:
    """The ``schedule`` section of config ``s``: every count positive."""
    for k in ("steps", "log_every", "checkpoint_every", "val_every"):
        check_positive(f"{s}.schedule", k, getattr(sc, k))


#: per section, the fields a YAML list is read into as a tuple
_TUPLE_FIELDS = {"data": ("num_points",), "optim": ("betas",)}


def from_sections(cls, d: dict[str, Any], source: str, sections: dict[str, type]):
    """``cls(**kw)`` from a nested dict: scalar fields as they are, each section through its dataclass."""
    d = check_fields(d, cls, source)
    kw: dict[str, Any] = {k: d[k] for k in ("name", "body_model") if k in d}
    for key, sub in sections.items():
        kw[key] = dataclass_from_dict(sub, d.get(key), f"{source}: {key}", tuples=_TUPLE_FIELDS.get(key, ()))
    return cls(**kw)


class _Hashed:
    """``to_dict`` and ``hash`` of a training config (a frozen dataclass)."""

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def hash(self) -> str:
        """sha256 of the canonical JSON of the config."""
        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()


@dataclasses.dataclass(frozen=True)
class TrainConfig(_Hashed):
    """``omnifit train landmarks``: sections model, landmarks, data, optim, loss, schedule, and
    ``augment`` (:class:`~omnifit_model.train.augment.LandmarkAugmentConfig`, off by default) and
    ``init_from`` (a ``.safetensors`` file of the same architecture a new run starts from, like ``--init``;
    ignored on resume). ``augment`` and ``init_from`` are left out of :meth:`to_dict` (and the hash) while
    they are at their defaults, so the configs and runs made before they existed keep their hashes."""

    name: str = "compact"
    body_model: str = "open"
    model: LandmarkNetConfig = LandmarkNetConfig()
    landmarks: LandmarkConfig = LandmarkConfig()
    data: DataConfig = DataConfig()
    optim: OptimConfig = OptimConfig()
    loss: LossConfig = LossConfig()
    schedule: ScheduleConfig = ScheduleConfig()
    augment: LandmarkAugmentConfig = LandmarkAugmentConfig()
    init_from: str | None = None

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        if self.augment == LandmarkAugmentConfig():
            del d["augment"]
        else:
            d["augment"] = {k: list(v) if isinstance(v, tuple) else v for k, v in d["augment"].items()}
        if self.init_from is None:
            del d["init_from"]
        return d

    def __post_init__(self) -> None:
        s = "config"
        if self.init_from is not None and (not isinstance(self.init_from, str) or not self.init_from):
            raise ValueError(f"{s}.init_from must be null or the path of a .safetensors file, got {self.init_from!r}")
        if self.model.num_landmarks != self.landmarks.count:
            raise ValueError(f"{s}: model.num_landmarks ({self.model.num_landmarks}) must equal landmarks.count ({self.landmarks.count})")
        check_data(s, self.data, self.model.num_tokens, self.model.group_size)
        check_optim(s, self.optim)
        for k in ("l1", "anchor", "vote", "spread"):
            check_positive(f"{s}.loss", k, getattr(self.loss, k), integer=False, zero=True)
        check_positive(f"{s}.loss", "anchor_sigma", self.loss.anchor_sigma, integer=False)
        check_schedule(s, self.schedule)
        if self.model.head == "direct" and (self.loss.anchor > 0 or self.loss.vote > 0):
            raise ValueError(f"{s}.loss.anchor and loss.vote must be 0 for model.head='direct' (they supervise the attention and the votes)")

    @classmethod
    def from_dict(cls, d: dict[str, Any], source: str = "config") -> TrainConfig:
        d = dict(d or {})
        init_from = d.pop("init_from", None)
        try:
            cfg = from_sections(cls, d, source, {"model": LandmarkNetConfig, "landmarks": LandmarkConfig, "data": DataConfig,
                                                  "optim": OptimConfig, "loss": LossConfig, "schedule": ScheduleConfig,
                                                  "augment": LandmarkAugmentConfig})
            return dataclasses.replace(cfg, init_from=init_from) if init_from is not None else cfg
        except ValueError as e:
            if str(e).startswith(source):
                raise
            raise ValueError(f"{source}: {e}") from None



@dataclasses.dataclass(frozen=True)
class ScaleLossConfig:
    """The scale predictor's loss on ``log S``: smooth L1 (Huber) with transition ``huber_delta`` (in log units;
    0 gives plain L1)."""

    huber_delta: float = 0.02


@dataclasses.dataclass(frozen=True)
class ScaleAugmentConfig:
    """Augmentation of the scale targets.

    Attributes:
        metric_scale: None, or [lo, hi]: each training body is taken as isotropically resized by a factor
            drawn from U(lo, hi) (its target S times the factor). The normalised input does not change
            under an isotropic resize, so this only adds target noise the network cannot explain; it is
            here to measure that, and off in the shipped config.
    """

    metric_scale: tuple[float, float] | None = None


@dataclasses.dataclass(frozen=True)
class ScaleTrainConfig(_Hashed):
    """``omnifit train scale``: the scale predictor (sections model, data, optim, loss, augment, schedule)."""

    name: str = "scale"
    model: ScaleNetConfig = ScaleNetConfig()
    data: DataConfig = DataConfig()
    optim: OptimConfig = OptimConfig()
    loss: ScaleLossConfig = ScaleLossConfig()
    augment: ScaleAugmentConfig = ScaleAugmentConfig()
    schedule: ScheduleConfig = ScheduleConfig()

    def __post_init__(self) -> None:
        s = "config"
        check_data(s, self.data, self.model.num_tokens, self.model.group_size)
        check_optim(s, self.optim)
        check_positive(f"{s}.loss", "huber_delta", self.loss.huber_delta, integer=False, zero=True)
        ms = self.augment.metric_scale
        if ms is not None and not (isinstance(ms, tuple | list) and len(ms) == 2 and all(isinstance(v, int | float) and not isinstance(v, bool) for v in ms)
                                   and 0 < ms[0] <= ms[1] and math.isfinite(ms[1])):
            raise ValueError(f"{s}.augment.metric_scale must be null or [lo, hi] with 0 < lo <= hi, got {ms!r}")
        check_schedule(s, self.schedule)

    @classmethod
    def from_dict(cls, d: dict[str, Any], source: str = "config") -> ScaleTrainConfig:
        d = dict(d or {})
        aug = d.get("augment")
        if isinstance(aug, dict) and isinstance(aug.get("metric_scale"), list):
            d["augment"] = {**aug, "metric_scale": tuple(aug["metric_scale"])}
        return from_sections(cls, d, source, {"model": ScaleNetConfig, "data": DataConfig, "optim": OptimConfig,
                                               "loss": ScaleLossConfig, "augment": ScaleAugmentConfig,
                                               "schedule": ScheduleConfig})



def load_config(path: str | Path | None, overrides: list[str] | None = None, cls: type = TrainConfig):
    """A :class:`TrainConfig` (or ``cls``, e.g. :class:`ScaleTrainConfig`) from a YAML file (None: the defaults)
    and dotted overrides."""
    from omnifit_data.configio import read_yaml_mapping

    d: dict[str, Any] = {}
    source = "config"
    if path is not None:
        source = str(path)
        d = read_yaml_mapping(path, "config file")
    if overrides:
        d = apply_overrides(d, overrides)
    return cls.from_dict(d, source)


def load_scale_config(path: str | Path | None, overrides: list[str] | None = None) -> ScaleTrainConfig:
    """A :class:`ScaleTrainConfig` from a YAML file (None: the defaults) and dotted overrides."""
    return load_config(path, overrides, ScaleTrainConfig)
