"""``omnifit train adapter``: the image adapter on a frozen landmark network, as a task of the shared loop.

```bash
omnifit train adapter --base src/omnifit_model/checkpoints/compact-v2.safetensors --config configs/model/adapter.yaml \\
    --data data/train_views --val data/val_views --out runs/adapter-v3
```

The loop (:func:`omnifit_model.train.loop.train`) gives resume, logs, validation, best/final
weights and signals; this task gives the rest:

* **Data**: the shards' ``points`` and ``landmarks`` with the front render (``image``, ``camera``), or,
  when the shards carry extra views (schema 2, ``render_views``), K views per batch: K drawn from
  ``views.min_views..views.max_views``, each sample's K views a random subset of its R views (from the
  run seed and the reader's draws for the batch, so a resumed run draws the same). The reader's training rotation is applied to the cameras
  too (the cloud is rotated, the images are not), see :func:`~omnifit_model.net.camera.patch_rays`.
* **Network**: :class:`~omnifit_model.net.adapter.AdapterNet` on the base checkpoint ``base`` (frozen;
  its landmark set is the task's). The weights files hold the adapter's tensors only and record the
  base's checksum (:func:`~omnifit_model.net.adapter.load_adapter` refuses another base).
* **Loss**: the landmark network's (L1, anchor heat map, votes, spread), through the adapter.
* **Validation** [cm]: landmark error with the front image (``all`` and per region, which picks the best
  checkpoint), without images (``base_all``: the frozen base, for reference) and with all views
  (``views_all``, when the validation shards have them).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from omnifit_data.body.regions import REGION_NAMES
from omnifit_data.configio import check_fields
from omnifit_model.net.adapter import ADAPTER_FORMAT, AdapterConfig, ViewBatch, base_provenance
from omnifit_model.train.batches import batch_generator, landmark_targets, open_shards
from omnifit_model.train.config import (
    DataConfig,
    LossConfig,
    OptimConfig,
    ScheduleConfig,
    check_data,
    check_optim,
    check_positive,
    check_schedule,
    from_sections,
)
from omnifit_model.train.tasks import LandmarkTask

__all__ = ["ViewSamplingConfig", "AdapterTrainConfig", "AdapterTask", "load_adapter_config", "shards_have_views",
           "batch_views"]


@dataclasses.dataclass(frozen=True)
class ViewSamplingConfig:
    """How many views a training batch shows (shards with extra views; otherwise always the front image).

    Attributes:
        min_views, max_views: K is drawn uniformly from [min_views, max_views] per batch (capped at the
            shards' R views).
    """

    min_views: int = 1
    max_views: int = 4


@dataclasses.dataclass(frozen=True)
class AdapterTrainConfig:
    """Training config of the image adapter (``configs/model/adapter.yaml``).

    Attributes:
        name, body_model: as in the landmark config.
        base: the frozen base landmark network (``.safetensors``; ``--base`` sets it).
        encoder_weights: a local DINOv2 weights file for ``adapter.encoder: dinov2`` (None: random init).
        adapter: :class:`~omnifit_model.net.adapter.AdapterConfig`; views: :class:`ViewSamplingConfig`;
        data, optim, loss, schedule: the landmark trainer's sections.
    """

    name: str = "adapter"
    body_model: str = "open"
    base: str = "src/omnifit_model/checkpoints/compact-v2.safetensors"
    encoder_weights: str | None = None
    adapter: AdapterConfig = AdapterConfig()
    views: ViewSamplingConfig = ViewSamplingConfig()
    data: DataConfig = DataConfig()
    optim: OptimConfig = OptimConfig()
    loss: LossConfig = LossConfig()
    schedule: ScheduleConfig = ScheduleConfig()

    def __post_init__(self) -> None:
        s = "config"
        if not isinstance(self.base, str) or not self.base:
            raise ValueError(f"{s}.base must be the path of the base landmark checkpoint, got {self.base!r}")
        check_data(s, self.data, 1, 1)
        check_optim(s, self.optim)
        for k in ("l1", "anchor", "vote", "spread"):
            check_positive(f"{s}.loss", k, getattr(self.loss, k), integer=False, zero=True)
        check_positive(f"{s}.loss", "anchor_sigma", self.loss.anchor_sigma, integer=False)
        check_schedule(s, self.schedule)
        check_positive(f"{s}.views", "min_views", self.views.min_views)
        check_positive(f"{s}.views", "max_views", self.views.max_views)
        if self.views.min_views > self.views.max_views or self.views.max_views > self.adapter.max_views:
            raise ValueError(f"{s}.views: need 1 <= min_views <= max_views <= adapter.max_views ({self.adapter.max_views}), "
                             f"got {self.views.min_views}..{self.views.max_views}")

    @classmethod
    def from_dict(cls, d: dict[str, Any], source: str = "config") -> AdapterTrainConfig:
        d = check_fields(d, cls, source)
        scalars = {k: d[k] for k in ("base", "encoder_weights") if k in d}
        if isinstance((d.get("adapter") or {}).get("cnn_widths"), list):
            d["adapter"] = {**d["adapter"], "cnn_widths": tuple(d["adapter"]["cnn_widths"])}
        cfg = from_sections(cls, {k: v for k, v in d.items() if k not in scalars}, source,
                             {"adapter": AdapterConfig, "views": ViewSamplingConfig, "data": DataConfig,
                              "optim": OptimConfig, "loss": LossConfig, "schedule": ScheduleConfig})
        return dataclasses.replace(cfg, **scalars)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["adapter"] = self.adapter.to_dict()
        return d

    def hash(self) -> str:
        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()


def load_adapter_config(path: str | Path | None, overrides: list[str] | None = None) -> AdapterTrainConfig:
    """An :class:`AdapterTrainConfig` from a YAML file (None: defaults) and dotted overrides."""
    from omnifit_data.configio import apply_overrides, read_yaml_mapping

    d: dict[str, Any] = read_yaml_mapping(path, "config file") if path is not None else {}
    if overrides:
        d = apply_overrides(d, overrides)
    return AdapterTrainConfig.from_dict(d, str(path) if path is not None else "config")


def shards_have_views(manifest: dict[str, Any]) -> bool:
    """Whether a shard folder's samples carry extra views (every mix component renders them)."""
    cfg = manifest.get("config") or {}
    base = int((cfg.get("synth") or {}).get("render_views", 0) or 0)
    comps = cfg.get("mix") or []
    if not comps:
        return base > 0
    return all(int((c.get("synth") or {}).get("render_views", base) or 0) > 0 for c in comps)


def batch_views(batch: dict[str, Any], centre: torch.Tensor, scale: torch.Tensor, k: int | None,
                gen: torch.Generator | None = None) -> ViewBatch:
    """The views of a reader batch: the front render (``k`` None), or ``k`` of each sample's extra
    views (a random subset from ``gen``; the first ``k`` when ``gen`` is None)."""
    from omnifit_model.net.camera import check_camera

    rot = batch.get("rotation")
    if k is None:
        imgs = batch["image"][:, None]
        cams = [[check_camera(c, f"sample {int(i)}: camera")] for c, i in zip(batch["camera"], batch["index"])]
    else:
        R = batch["views"].shape[1]
        if not 1 <= k <= R:
            raise ValueError(f"asked for {k} views, the shards hold {R}")
        sel = [torch.randperm(R, generator=gen)[:k] if gen is not None else torch.arange(k) for _ in range(len(batch["views"]))]
        imgs = torch.stack([v[s] for v, s in zip(batch["views"], sel)])
        cams = [[check_camera(cs[int(j)], f"sample {int(i)}: view_cameras[{int(j)}]") for j in s]
                for cs, s, i in zip(batch["view_cameras"], sel, batch["index"])]
    return ViewBatch(imgs, cams, centre.detach().double().cpu(), scale.detach().double().cpu(),
                     None if rot is None else rot.double())


class AdapterTask(LandmarkTask):
    """``omnifit train adapter`` (:class:`AdapterTrainConfig`), see the module doc."""

    name = "adapter"
    format = ADAPTER_FORMAT
    val_fields = ("all", *REGION_NAMES, "base_all", "views_all")
    no_decay_names = ()

    def __init__(self, cfg: AdapterTrainConfig) -> None:
        self.cfg = cfg
        self._base = None

    def _load_base(self):
        if self._base is None:
            from omnifit_data.body import load_body_model
            from omnifit_model.net.build import load_landmark_net

            self.body = load_body_model(self.cfg.body_model)
            self._base, self.lset, self.base_meta = load_landmark_net(self.cfg.base, self.body)
        return self._base

    def _fields(self, root) -> tuple[tuple[str, ...], bool]:
        from omnifit_data.shards.manifest import load_manifest

        views = shards_have_views(load_manifest(root))
        return ("points", "landmarks", "image", "camera", *(("views",) if views else ())), views

    def dataset(self, data: Path):
        self._load_base()
        self._check_landmarks(data)
        fields, self.train_views = self._fields(data)
        self.ids = None
        return open_shards(data, fields, self.cfg, self.cfg.data.num_points, self.cfg.schedule.seed)

    def _check_landmarks(self, data) -> None:
        from omnifit_data.shards.manifest import load_manifest

        man = load_manifest(data)
        stored = int((man.get("config", {}).get("synth") or {}).get("num_landmarks", 600))
        if stored != self.lset.count or not np.array_equal(self.lset.indices, self.body.landmarks(stored).indices):
            raise ValueError(f"{Path(data) / 'manifest.json'}: its {stored} landmarks are not the base model's "
                             f"{self.lset.count}-landmark set (the adapter trains on the shards' 'landmarks' field)")

    def val_dataset(self, val):
        fields, self.val_views = self._fields(val)
        self._check_landmarks(val)
        return open_shards(val, fields, self.cfg, self.cfg.data.val_points, 12345, train=False)

    def build(self):
        from omnifit_model.net.adapter import AdapterNet

        return AdapterNet(self._load_base(), self.cfg.adapter, self.cfg.encoder_weights)

    def provenance(self, **extra: Any) -> dict[str, Any]:
        from omnifit_data.body.fileio import sha256_file

        base = self._load_base()
        enc = self.cfg.encoder_weights
        return {"adapter": self.cfg.adapter.to_dict(), **base_provenance(base),
                "base_file": {"path": self.cfg.base, "sha256": sha256_file(Path(self.cfg.base))},
                "landmarks": {"count": self.lset.count, "indices": self.lset.indices.tolist()},
                "body_model_checksum": self.lset.model_checksum,
                "encoder_weights": None if enc is None else {"path": enc, "sha256": sha256_file(Path(enc))}, **extra}

    def load_init(self, init, net) -> dict[str, Any]:
        from omnifit_model.net.adapter import load_adapter

        start, meta = load_adapter(init, self._load_base())
        if start.config != self.cfg.adapter:
            raise ValueError(f"--init {init}: its adapter architecture differs from the config's adapter section")
        net.load_state_dict(start.state_dict())
        return meta

    def _generator(self, batch: dict[str, Any]) -> torch.Generator:
        """The batch's own random stream (:func:`~omnifit_model.train.batches.batch_generator`): a resumed run draws the same views."""
        return batch_generator(self.cfg.schedule.seed, batch)

    def batch(self, batch: dict[str, Any], device: torch.device):
        x, y, c, s = landmark_targets(batch, None, device)
        if not getattr(self, "train_views", False):
            return (x, batch_views(batch, c, s, None)), y
        gen = self._generator(batch)
        v = self.cfg.views
        k = min(int(torch.randint(v.min_views, v.max_views + 1, (), generator=gen)), batch["views"].shape[1])
        return (x, batch_views(batch, c, s, k, gen)), y

    def loss(self, net, x, y: torch.Tensor) -> tuple[torch.Tensor, dict[str, float]]:
        points, views = x
        return super().loss(lambda p: net(p, views), points, y)

    @torch.no_grad()
    def evaluate(self, net, loader, device) -> dict[str, float]:
        was = net.training
        net.eval()
        errs: dict[str, list[torch.Tensor]] = {"front": [], "base": [], "views": []}
        for batch in loader:
            x, y, c, s = landmark_targets(batch, None, device)
            runs = {"front": batch_views(batch, c, s, None), "base": None}
            if getattr(self, "val_views", False):
                runs["views"] = batch_views(batch, c, s, min(self.cfg.views.max_views, batch["views"].shape[1]))
            for key, v in runs.items():
                errs[key].append(((net(x, v).landmarks - y).norm(dim=-1) * s[:, None]).cpu())
        net.train(was)
        e = torch.cat(errs["front"]).numpy() * 100.0
        region = np.asarray(self.lset.region)
        out = {"all": float(e.mean())}
        for code, name in enumerate(REGION_NAMES):
            if (region == code).any():
                out[name] = float(e[:, region == code].mean())
        out["base_all"] = float(torch.cat(errs["base"]).mean()) * 100.0
        if errs["views"]:
            out["views_all"] = float(torch.cat(errs["views"]).mean()) * 100.0
        return out

    @staticmethod
    def describe(vals: dict[str, float]) -> str:
        return "landmark error [cm] with the front image " + "  ".join(f"{k} {v:.2f}" for k, v in vals.items())
