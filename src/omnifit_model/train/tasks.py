"""What the trainer trains: one task object per network (``landmarks``, ``scale``).

The loop (:func:`omnifit_model.train.loop.train`) owns everything a task has in common: data order,
optimizer and schedule, exact resume, DDP, logs, validation timing, best / final weights, signals.
A task supplies the rest: which shard fields it reads, the network and its provenance, the targets
of a batch, the loss, the validation metrics and which of them picks the best checkpoint.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from omnifit_data.body.regions import REGION_NAMES
from omnifit_model.net.normalize import normalize_cloud
from omnifit_model.net.weights import FORMAT, SCALE_FORMAT
from omnifit_model.train import losses
from omnifit_model.train.batches import batch_generator, landmark_targets, open_shards
from omnifit_model.train.config import ScaleTrainConfig, TrainConfig

__all__ = ["LandmarkTask", "ScaleTask", "evaluate_landmarks", "evaluate_scale", "scale_errors_pct"]


# ----------------------------------------------------------------------------- landmarks


@torch.no_grad()
def evaluate_landmarks(net, loader, ids, region: np.ndarray, device: torch.device) -> dict[str, float]:
    """Mean landmark error [cm] over All and per region (metres after undoing the normalisation)."""
    was = net.training
    net.eval()
    errs = []
    for batch in loader:
        x, y, c, s = landmark_targets(batch, ids, device)
        pred = net(x).landmarks
        errs.append(((pred - y).norm(dim=-1) * s[:, None]).cpu())
    net.train(was)
    e = torch.cat(errs).numpy() * 100.0  # [n, M] cm
    out = {"all": float(e.mean())}
    for code, name in enumerate(REGION_NAMES):
        m = region == code
        if m.any():
            out[name] = float(e[:, m].mean())
    return out


class LandmarkTask:
    """``omnifit train landmarks``: the landmark network (:class:`TrainConfig`)."""

    name = "landmarks"
    format = FORMAT
    loss_fields = ("loss", "l1", "anchor", "vote", "spread")
    val_fields = ("all", *REGION_NAMES)
    best_key = "all"
    val_meta_key = "val_cm"
    no_decay_names = ("query",)

    def __init__(self, cfg: TrainConfig) -> None:
        self.cfg = cfg

    def dataset(self, data: Path, allow_incomplete: bool = False):
        """The training dataset; checks the shards' body model and picks the landmark targets
        (``allow_incomplete``: the shards listed so far of a folder still being generated)."""
        from omnifit_data.body import load_body_model
        from omnifit_model.train.augment import extremity_landmarks

        cfg = self.cfg
        earlier = self.__dict__.get("ids", False)  # a second folder of the same run must give the same targets
        self.body = body = load_body_model(cfg.body_model)
        self.lset = lset = body.landmarks(cfg.landmarks.count, cfg.landmarks.allocation, cfg.landmarks.seed)
        self.extremities = extremity_landmarks(body, lset.indices)
        ds = open_shards(data, ("points", "landmarks"), cfg, cfg.data.num_points, cfg.schedule.seed, allow_incomplete=allow_incomplete)
        man_body = (ds.manifest.get("body_model") or {}).get("checksum")
        if man_body is not None and man_body != body.checksum:
            raise ValueError(f"{data / 'manifest.json'}: field 'body_model.checksum' {man_body[:12]}... differs from the "
                             f"training body model's {body.checksum[:12]}...")
        stored = int((ds.manifest.get("config", {}).get("synth") or {}).get("num_landmarks", 600))
        same_set = stored == lset.count and np.array_equal(lset.indices, body.landmarks(stored).indices)
        self.ids = None
        if not same_set:  # another landmark set: read the ground-truth vertices and take its ids
            ds = open_shards(data, ("points", "vertices"), cfg, cfg.data.num_points, cfg.schedule.seed,
                         allow_incomplete=allow_incomplete)
            self.ids = torch.as_tensor(lset.indices, dtype=torch.long)
        if earlier is not False and (earlier is None) != (self.ids is None):
            raise ValueError(f"{data / 'manifest.json'}: field 'config.synth.num_landmarks' {stored}: its landmark targets "
                             "differ in kind from the first training folder's (stored landmarks against vertices); "
                             "the folders of one run must store the same landmark set")
        return ds

    def val_dataset(self, val):
        return open_shards(val, ("points", "landmarks") if self.ids is None else ("points", "vertices"), self.cfg,
                       self.cfg.data.val_points, 12345, train=False)

    def build(self):
        from omnifit_model.net.build import build_landmark_net

        return build_landmark_net(self.cfg.model, self.body, self.lset)

    def provenance(self, **extra: Any) -> dict[str, Any]:
        from omnifit_model.net.build import provenance

        return provenance(self.cfg.model, self.lset, **extra)

    def load_init(self, init, net) -> dict[str, Any]:
        from omnifit_model.net.build import load_landmark_net

        start, _, init_meta = load_landmark_net(init, self.body)
        if start.config != self.cfg.model or not np.array_equal(np.asarray(init_meta["landmarks"]["indices"]), self.lset.indices):
            raise ValueError(f"--init {init}: its architecture or landmark set differs from the config's model section")
        net.load_state_dict(start.state_dict())
        return init_meta

    def batch(self, batch: dict[str, Any], device: torch.device):
        """Normalised cloud and targets of a training batch, after the config's augmentations
        (:mod:`omnifit_model.train.augment`, drawn from the batch's own generator)."""
        aug = getattr(self.cfg, "augment", None)
        if aug is not None and aug.enabled:
            from omnifit_model.train.augment import augment_batch

            tgt = batch["landmarks"] if self.ids is None else batch["vertices"].index_select(1, self.ids)
            pts, tgt = augment_batch(batch["points"].float(), tgt.float(), aug, batch_generator(self.cfg.schedule.seed + 1, batch),
                                     self.extremities)
            batch = {**batch, "points": pts, "landmarks": tgt}
            x, y, _, _ = landmark_targets(batch, None, device)
            return x, y
        x, y, _, _ = landmark_targets(batch, self.ids, device)
        return x, y

    def loss(self, net, x: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, dict[str, float]]:
        cfg = self.cfg
        out = net(x)
        l1 = losses.landmark_l1(out.landmarks, y)
        total = cfg.loss.l1 * l1
        parts = {"l1": float(l1.detach())}
        if cfg.loss.anchor > 0 and out.anchor_logits is not None:
            a = losses.anchor_heatmap_loss(out.anchor_logits.float(), out.centres, y, cfg.loss.anchor_sigma)
            total = total + cfg.loss.anchor * a
            parts["anchor"] = float(a.detach())
        if cfg.loss.vote > 0 and out.votes is not None:
            v = losses.vote_loss(out.votes.float(), y, losses.heat_target(out.centres, y, cfg.loss.anchor_sigma))
            total = total + cfg.loss.vote * v
            parts["vote"] = float(v.detach())
        if cfg.loss.spread > 0:
            sp = losses.spread_nll(out.log_spread.float(), out.landmarks, y)
            total = total + cfg.loss.spread * sp
            parts["spread"] = float(sp.detach())
        parts["loss"] = float(total.detach())
        return total, parts

    def evaluate(self, net, loader, device) -> dict[str, float]:
        return evaluate_landmarks(net, loader, self.ids, np.asarray(self.lset.region), device)

    @staticmethod
    def progress(parts: dict[str, float]) -> str:
        return f"loss {parts['loss']:.4f}  l1 {parts['l1']:.4f}"

    @staticmethod
    def describe(vals: dict[str, float]) -> str:
        return "landmark error [cm] " + "  ".join(f"{k} {v:.2f}" for k, v in vals.items())


# ----------------------------------------------------------------------------- scale


def scale_errors_pct(pred_scale: np.ndarray, true_scale: np.ndarray) -> np.ndarray:
    """Relative scale errors ``|S_pred / S_true - 1| * 100`` [%] (arrays of the same shape)."""
    return np.abs(np.asarray(pred_scale, np.float64) / np.asarray(true_scale, np.float64) - 1.0) * 100.0


def scale_summary(err_pct: np.ndarray) -> dict[str, float]:
    """Median, mean and 95th percentile of relative scale errors [%]."""
    e = np.asarray(err_pct, np.float64)
    return {"median_pct": float(np.median(e)), "mean_pct": float(e.mean()), "p95_pct": float(np.percentile(e, 95))}


@torch.no_grad()
def evaluate_scale(net, loader, device: torch.device) -> dict[str, float]:
    """Relative error of the predicted box size over a loader's clouds: median, mean, p95 [%]."""
    was = net.training
    net.eval()
    pred, true = [], []
    for batch in loader:
        x, _, s = normalize_cloud(batch["points"].to(device, torch.float32))
        pred.append(net(x).scale.cpu())
        true.append(s.cpu())
    net.train(was)
    return scale_summary(scale_errors_pct(torch.cat(pred).numpy(), torch.cat(true).numpy()))


class ScaleTask:
    """``omnifit train scale``: the scale predictor (:class:`ScaleTrainConfig`).

    The target of a cloud is its own box size ``S`` (metres per normalised unit, from
    :func:`~omnifit_model.net.normalize.normalize_cloud` of the metric cloud), full or partial, after
    the reader's rotation; the loss is a smooth L1 on ``log S``.
    """

    name = "scale"
    format = SCALE_FORMAT
    loss_fields = ("loss", "log_l1")
    val_fields = ("median_pct", "mean_pct", "p95_pct")
    best_key = "mean_pct"
    val_meta_key = "val_pct"
    no_decay_names = ("scale_token",)

    def __init__(self, cfg: ScaleTrainConfig) -> None:
        self.cfg = cfg

    def dataset(self, data: Path):
        return open_shards(data, ("points",), self.cfg, self.cfg.data.num_points, self.cfg.schedule.seed)

    def val_dataset(self, val):
        return open_shards(val, ("points",), self.cfg, self.cfg.data.val_points, 12345, train=False)

    def build(self):
        from omnifit_model.net.scale_net import ScaleNet

        return ScaleNet(self.cfg.model)

    def provenance(self, **extra: Any) -> dict[str, Any]:
        from omnifit_model.net.scale_build import scale_provenance

        return scale_provenance(self.cfg.model, input_points=self.cfg.data.val_points, **extra)

    def load_init(self, init, net) -> dict[str, Any]:
        from omnifit_model.net.scale_build import load_scale_net

        start, init_meta = load_scale_net(init)
        if start.config != self.cfg.model:
            raise ValueError(f"--init {init}: its architecture differs from the config's model section")
        net.load_state_dict(start.state_dict())
        return init_meta

    def batch(self, batch: dict[str, Any], device: torch.device):
        x, _, s = normalize_cloud(batch["points"].to(device, torch.float32))
        y = s.log()
        ms = self.cfg.augment.metric_scale
        if ms is not None:  # the body resized by u: the same normalised cloud, target S * u (the batch's own stream)
            lo, hi = ms
            u = torch.rand(y.shape[0], generator=batch_generator(self.cfg.schedule.seed, batch))
            y = y + torch.log(lo + (hi - lo) * u).to(device)
        return x, y

    def loss(self, net, x: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, dict[str, float]]:
        pred = net(x).log_scale.float()
        d = self.cfg.loss.huber_delta
        total = torch.nn.functional.smooth_l1_loss(pred, y, beta=d) if d > 0 else (pred - y).abs().mean()
        return total, {"loss": float(total.detach()), "log_l1": float((pred - y).abs().mean().detach())}

    def evaluate(self, net, loader, device) -> dict[str, float]:
        return evaluate_scale(net, loader, device)

    @staticmethod
    def progress(parts: dict[str, float]) -> str:
        return f"loss {parts['loss']:.4f}  |log S err| {parts['log_l1']:.4f}"

    @staticmethod
    def describe(vals: dict[str, float]) -> str:
        return "scale error [%] " + "  ".join(f"{k.removesuffix('_pct')} {v:.2f}" for k, v in vals.items())
