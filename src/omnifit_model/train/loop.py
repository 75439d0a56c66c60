"""The trainer: a plain PyTorch loop (nanoGPT-style), one process or many under ``torchrun``.

```bash
omnifit train landmarks --config configs/model/compact.yaml --data data/train_compact --val data/val_compact --out runs/compact
omnifit train scale --config configs/model/scale.yaml --data data/train_compact --val data/val_compact --out runs/scale
torchrun --nproc_per_node 8 -m omnifit train landmarks --config configs/model/paper.yaml --data ... --out ...
```

One loop serves every task (:mod:`omnifit_model.train.tasks`: the landmark network, the scale
predictor); the config's type picks the task, which supplies the fields, network, targets, loss and
validation metrics. Everything below holds for both.

* Data: :class:`~omnifit_data.shards.reader.ShardDataset` (point counts per batch from
  ``data.num_points``, partial clouds by the manifest's ratio, yaw or SO(3) rotations); each cloud
  and its targets are normalised to [-0.9, 0.9] by the cloud's own box (as at inference).
* Scale-out: the sampler makes *global* batches of ``batch_size * world_size`` keys and rank r
  reads its slice, so N processes of batch b follow exactly the run of 1 process of batch N*b
  (DDP averages the gradients; gloo on CPU, NCCL on GPUs).
* Exact resume: ``ckpt-last.pt`` holds model, optimizer, scheduler, step, data position and RNG
  state; a resumed run reaches bitwise the same weights as an uninterrupted one. Ctrl-C or
  SIGTERM writes it and exits (the command: 130 after Ctrl-C, 143 after SIGTERM). On resume, ``schedule.steps`` (the cosine continues over the
  new total), the log / checkpoint / validation intervals and the landmark config's ``augment`` section
  may change; each change is recorded in the checkpoint's metadata (``schedule_changes``, ``recipe_changes``).
* Growing data (``allow_incomplete``): a run may start on the shards listed so far of a folder still
  being generated, and resume on more of them (same config, every earlier shard still there); the
  resumed run starts a new epoch over the larger set, recorded as ``data_changes``.
* Several folders (``data=[A, B]``, ``--data A --data B``): read as one set
  (:class:`~omnifit_data.shards.concat.ShardConcat`); a run's data id covers all of them in order. With
  ``allow_incomplete`` a resumed run may add folders after the ones it was trained on (each earlier folder
  first, in its place, with every shard it had), again a new epoch recorded as ``data_changes``.
* Logs: ``log.csv`` (every ``log_every`` steps), ``val.csv``, TensorBoard when installed,
  a progress line (terminal) or plain lines at least every 10 s (logs). Both CSVs carry ``cpu_s``:
  the process CPU seconds (all threads) of the run so far, summed over its resumed calls (the steps a
  resume repeats are counted once, from the checkpoint on).
"""

from __future__ import annotations

import csv
import dataclasses
import math
import os
import signal
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import torch

from omnifit_data.body.fileio import atomic_write, sha256_file
from omnifit_model.net.weights import save_weights
from omnifit_model.train.checkpoint import load_state, save_state
from omnifit_model.train.config import ScaleTrainConfig, TrainConfig
from omnifit_model.train.tasks import LandmarkTask, ScaleTask
from omnifit_model.train.tasks import evaluate_landmarks as evaluate

__all__ = ["train", "TrainResult", "evaluate", "lr_at"]


@dataclasses.dataclass
class TrainResult:
    """What a run ended with: ``step`` reached, ``stopped`` (before ``schedule.steps``), ``interrupted`` (by a signal),
    the last validation metrics (landmarks: errors [cm] per region; scale: relative errors [%]) and the run folder."""

    step: int
    stopped: bool
    interrupted: bool
    val_cm: dict[str, float] | None
    out: Path
    signal: int | None = None  # the signal that interrupted it (SIGINT, SIGTERM), None otherwise


def _check_shards(root: Path, manifest: dict) -> None:
    """One line naming every shard of ``root`` whose file is missing or whose sha256 differs from the manifest."""
    from omnifit_data.shards.verify import verify_checksums

    probs = verify_checksums(root, manifest)
    if probs:
        raise ValueError(f"{root}: {len(probs)} shard(s) fail their checksum before training: "
                         + "; ".join(str(p) for p in probs[:3]) + ("; ..." if len(probs) > 3 else "")
                         + f" (details: `omnifit data verify {root}`; regenerate with the same `omnifit data generate` command)")


def _checkpoint_on_read_error(loader, checkpoint, folders: list[Path]):
    """The loader's batches; a read error (a shard damaged during the run) checkpoints the last finished step before it
    propagates, named with the data folders, so the run resumes there once the file is regenerated."""
    it = iter(loader)
    while True:
        try:
            batch = next(it)
        except StopIteration:
            return
        except (OSError, KeyError, RuntimeError, ValueError) as e:
            checkpoint()
            verify = " and ".join(f"`omnifit data verify {f}`" for f in folders)
            raise ValueError(f"{' and '.join(map(str, folders))}: reading a training batch failed ({type(e).__name__}: "
                             f"{str(e).splitlines()[0][:300]}); the run is checkpointed at its last finished step (details: "
                             f"{verify})") from e
        yield batch


def lr_at(step: int, cfg: TrainConfig | ScaleTrainConfig) -> float:
    """Learning-rate factor at ``step``: linear warm-up, then cosine to ``min_lr_ratio``."""
    o, total = cfg.optim, cfg.schedule.steps
    if o.warmup_steps and step < o.warmup_steps:
        return (step + 1) / o.warmup_steps
    t = min(1.0, (step - o.warmup_steps) / max(1, total - o.warmup_steps))
    return o.min_lr_ratio + (1 - o.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * t))


class _RankBatches(torch.utils.data.Sampler):
    """This rank's slice of the global batches, from global batch ``start`` of epoch ``epoch`` on."""

    def __init__(self, base, rank: int, world: int, start: int) -> None:
        self.base, self.rank, self.world, self.start = base, rank, world, start

    def __len__(self) -> int:
        return max(0, len(self.base) - self.start)

    def __iter__(self) -> Iterator[list]:
        per = self.base.batch_size // self.world
        for b, keys in enumerate(self.base):
            if b >= self.start:
                yield keys[self.rank * per:(self.rank + 1) * per]


def _dist() -> tuple[int, int, torch.device]:
    """(rank, world size, device); initialises the process group under torchrun."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world == 1:
        return 0, 1, torch.device("cuda" if torch.cuda.is_available() else "cpu")
    import torch.distributed as dist

    cuda = torch.cuda.is_available()
    if not dist.is_initialized():
        dist.init_process_group("nccl" if cuda else "gloo")
    rank = dist.get_rank()
    dev = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0"))) if cuda else torch.device("cpu")
    if cuda:
        torch.cuda.set_device(dev)
    return rank, world, dev


def _amp(cfg: TrainConfig | ScaleTrainConfig, device: torch.device):
    mode = cfg.optim.amp
    if mode == "auto":
        mode = "bf16" if device.type == "cuda" else "off"
    if mode == "off":
        return torch.autocast(device.type, enabled=False)
    return torch.autocast(device.type, dtype=torch.bfloat16 if mode == "bf16" else torch.float16)


class _Log:
    """CSV rows (atomic rewrite is not needed: appended lines, flushed), optional TensorBoard."""

    def __init__(self, path: Path, fields: list[str], tb_dir: Path | None) -> None:
        self.path, self.fields = path, fields
        if path.exists():  # a log of an older trainer: rewrite it once with the new columns (left empty)
            with open(path, newline="") as f:
                head = next(csv.reader(f), None)
            if head and head != fields:
                with open(path, newline="") as f:
                    rows = list(csv.DictReader(f))
                with atomic_write(path, "w") as f:
                    w = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
                    w.writeheader()
                    w.writerows(rows)
        new = not path.exists()
        self.f = open(path, "a", newline="")
        self.w = csv.DictWriter(self.f, fieldnames=fields, extrasaction="ignore")
        if new:
            self.w.writeheader()
        self.tb = None
        if tb_dir is not None:
            try:
                from torch.utils.tensorboard import SummaryWriter

                self.tb = SummaryWriter(str(tb_dir))
            except Exception:  # tensorboard not installed
                self.tb = None

    def row(self, step: int, vals: dict[str, Any], prefix: str) -> None:
        self.w.writerow({"step": step, **vals})
        self.f.flush()
        if self.tb is not None:
            for k, v in vals.items():
                if isinstance(v, int | float):
                    self.tb.add_scalar(f"{prefix}/{k}", v, step)

    def close(self) -> None:
        self.f.close()
        if self.tb is not None:
            self.tb.close()


def _truncate_log(path: Path, step: int) -> None:
    """Drop rows past ``step`` (written after the checkpoint a resumed run restarts from)."""
    if not path.exists():
        return
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        return
    keep = [rows[0]] + [r for r in rows[1:] if r and int(r[0]) <= step]
    with atomic_write(path, "w") as f:
        csv.writer(f).writerows(keep)


#: the schedule fields a resumed run may change besides ``steps``: when it logs, validates and checkpoints
_INTERVALS = ("log_every", "checkpoint_every", "val_every")


def _without_steps(d: dict[str, Any]) -> dict[str, Any]:
    """A config dict without the fields a resumed run may change: ``schedule.steps``, the intervals, ``augment``."""
    return {**{k: v for k, v in d.items() if k != "augment"},
            "schedule": {k: v for k, v in d["schedule"].items() if k != "steps" and k not in _INTERVALS}}


def _manifest_sha(roots: list[Path]) -> str | list[str]:
    """The manifest file's sha256 of one folder, or the list of them for several."""
    shas = [sha256_file(r / "manifest.json") for r in roots]
    return shas[0] if len(shas) == 1 else shas


def _as_list(v) -> list:
    return list(v) if isinstance(v, list | tuple) else [v]


def _grown_from(st: dict, meta: dict, ds) -> bool:
    """Whether a checkpoint's data is a subset of ``ds`` that ``allow_incomplete`` may resume on: its folders'
    config hashes come first, in order, and every shard it trained on is still listed."""
    old_hashes, new_hashes = _as_list(st["meta"].get("data_config_hash")), _as_list(meta["data_config_hash"])
    old_shards = st.get("data_shards")
    return (old_shards is not None and new_hashes[: len(old_hashes)] == old_hashes
            and set(old_shards) <= {sh["sha256"] for sh in ds.manifest["shards"]})


def data_id(manifest: dict[str, Any]) -> str:
    """Content identity of a shard folder: sha256 of its config hash and its shards' sha256s (a
    regenerated folder has the same id; its manifest file differs in timings and worker names)."""
    import hashlib
    import json

    body = {"config_hash": manifest.get("config_hash"), "shards": [s["sha256"] for s in manifest["shards"]]}
    return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()


def task_for(cfg):
    """The task of a resolved config: :class:`TrainConfig` -> landmarks, :class:`ScaleTrainConfig` -> scale,
    ``AdapterTrainConfig`` -> the image adapter (:mod:`omnifit_model.train.adapter_task`)."""
    from omnifit_model.train.adapter_task import AdapterTask, AdapterTrainConfig

    if isinstance(cfg, ScaleTrainConfig):
        return ScaleTask(cfg)
    if isinstance(cfg, TrainConfig):
        return LandmarkTask(cfg)
    if isinstance(cfg, AdapterTrainConfig):
        return AdapterTask(cfg)
    raise TypeError(f"no training task for a {type(cfg).__name__}")


def train(cfg: TrainConfig | ScaleTrainConfig, data: str | Path | list, out: str | Path, val: str | Path | None = None,
          stop_after: int | None = None, progress: bool = True, init: str | Path | None = None,
          allow_incomplete: bool = False) -> TrainResult:
    """Train (or resume, when ``out/ckpt-last.pt`` exists) the network of ``cfg``'s task.

    Args:
        cfg: the resolved config (its copy goes to ``out/config.yaml``): a :class:`TrainConfig` trains the
            landmark network, a :class:`ScaleTrainConfig` the scale predictor.
        data, val: shard folders (``val`` optional); ``data`` may be a list of folders read as one set
            (module docstring).
        out: run folder.
        stop_after: stop (with a checkpoint) once this many steps have run in this call, as a kill
            would, for resumable chunks of a long run.
        init: a ``.safetensors`` file of the same architecture to start a new run from (e.g. the shipped
            ``compact-v2`` weights); the optimizer starts fresh. Ignored when the run resumes. None: the
            config's ``init_from`` (landmark configs), if any.
        allow_incomplete: train on the shards listed so far of a folder still being generated, and
            resume on a larger set of the same folder, or on more folders (module docstring).
    """
    import yaml

    from omnifit_data.shards.concat import ShardConcat, concat_data_id
    from omnifit_data.shards.reader import ShardBatchSampler, collate

    task = task_for(cfg)

    rank, world, device = _dist()
    main_proc = rank == 0
    out = Path(out)
    folders = [Path(d) for d in _as_list(data)]
    if not folders:
        raise ValueError("data: no training folder given")
    if len({f.resolve() for f in folders}) != len(folders):
        raise ValueError(f"--data: a folder is given twice ({', '.join(map(str, folders))})")
    data = str(folders[0]) if len(folders) == 1 else " and ".join(map(str, folders))  # the name in messages
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: exists and is not a folder")
    if cfg.optim.batch_size % 1:
        raise ValueError("optim.batch_size must be an integer")
    parts = [task.dataset(f, allow_incomplete=True) if allow_incomplete else task.dataset(f) for f in folders]
    ds = parts[0] if len(parts) == 1 else ShardConcat(parts)
    if init is None:
        init = getattr(cfg, "init_from", None)
    if main_proc:  # every shard's checksum before step 1: a damaged file is found now, not hours into the run
        for f, p in zip(folders, parts):
            if getattr(p, "manifest", None) is not None:
                _check_shards(f, p.manifest)
    gbatch = cfg.optim.batch_size * world
    if len(ds) < gbatch:
        raise ValueError(f"{data}: {len(ds)} samples, fewer than one global batch of {gbatch}")
    torch.manual_seed(cfg.schedule.seed)
    net = task.build().to(device)
    decay = [p for n, p in net.named_parameters() if p.ndim >= 2 and n not in task.no_decay_names]
    no_decay = [p for n, p in net.named_parameters() if p.ndim < 2 or n in task.no_decay_names]
    opt = torch.optim.AdamW([{"params": decay, "weight_decay": cfg.optim.weight_decay}, {"params": no_decay, "weight_decay": 0.0}],
                            lr=cfg.optim.lr, betas=cfg.optim.betas)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: lr_at(s, cfg))
    meta = task.provenance(data_manifest_sha256=_manifest_sha(folders), data_id=concat_data_id([data_id(p.manifest) for p in parts]),
                      data_config_hash=ds.manifest.get("config_hash"),
                      train_config_hash=cfg.hash(), name=cfg.name)
    step, epoch, batch_in_epoch, best, seen = 0, 0, 0, float("inf"), 0
    cpu_base, cpu0 = 0.0, time.process_time()
    last = out / "ckpt-last.pt"
    if last.exists():
        st = load_state(last)
        if st["format"] != task.format:
            raise ValueError(f"{last}: field 'format' is {st['format']!r}: a run of another task, not {task.name!r}; use a new --out")
        if st["config_hash"] != cfg.hash():
            if _without_steps(st["config"]) != _without_steps(cfg.to_dict()):
                raise ValueError(f"{last}: was written by another config (hash {st['config_hash'][:12]}... vs {cfg.hash()[:12]}...); "
                                 "use a new --out or the same config (only schedule.steps may change on resume)")
            old_steps = st["config"]["schedule"]["steps"]
            if cfg.schedule.steps < st["step"]:
                raise ValueError(f"{last}: is at step {st['step']}, past the new schedule.steps={cfg.schedule.steps}")
            if old_steps != cfg.schedule.steps:
                meta["schedule_changes"] = [*st["meta"].get("schedule_changes", []),
                                            {"at_step": st["step"], "from": old_steps, "to": cfg.schedule.steps}]
                if main_proc:
                    print(f"schedule.steps changed from {old_steps} to {cfg.schedule.steps} at step {st['step']}: the cosine "
                          "decay continues over the new total (recorded in the checkpoint)", flush=True)
            old_iv = {k: st["config"]["schedule"].get(k) for k in _INTERVALS}
            new_iv = {k: getattr(cfg.schedule, k) for k in _INTERVALS}
            if old_iv != new_iv:
                meta["recipe_changes"] = [*meta.get("recipe_changes", st["meta"].get("recipe_changes", [])),
                                          {"at_step": st["step"], "intervals_from": old_iv, "intervals_to": new_iv}]
            old_aug, new_aug = st["config"].get("augment"), cfg.to_dict().get("augment")
            if old_aug != new_aug:
                meta["recipe_changes"] = [*meta.get("recipe_changes", st["meta"].get("recipe_changes", [])),
                                          {"at_step": st["step"], "augment_from": old_aug, "augment_to": new_aug}]
                if main_proc:
                    print(f"augment changed at step {st['step']}: {old_aug} -> {new_aug} (recorded in the checkpoint)", flush=True)
        key = "data_id" if "data_id" in st["meta"] else "data_manifest_sha256"
        grown = False
        if st["meta"][key] != meta[key]:
            if not (allow_incomplete and _grown_from(st, meta, ds)):
                where = " and ".join(str(f / "manifest.json") for f in folders)
                raise ValueError(f"{last}: was trained on other data (its shards' sha256s differ from {where}'s"
                                 + ("" if allow_incomplete else "; a folder that has grown since, or an added folder, needs "
                                    "allow_incomplete") + ")")
            grown = True
            meta["data_changes"] = [*st["meta"].get("data_changes", []),
                                    {"at_step": st["step"], "from_samples": int(st.get("data_samples", -1)), "to_samples": len(ds),
                                     **({"folders": [str(f) for f in folders]} if len(folders) > 1 else {})}]
            if main_proc:
                print(f"the data grew from {st.get('data_samples')} to {len(ds)} samples at step {st['step']}: "
                      "a new epoch starts over the larger set (recorded in the checkpoint)", flush=True)
        for k in ("schedule_changes", "recipe_changes", "data_changes"):
            if k in st["meta"] and k not in meta:
                meta[k] = st["meta"][k]
        net.load_state_dict(st["model"])
        opt.load_state_dict(st["optimizer"])
        sched.load_state_dict(st["scheduler"])
        step, epoch, batch_in_epoch, best, seen = st["step"], st["epoch"], st["batch_in_epoch"], st["best"], st["samples_seen"]
        cpu_base = float(st.get("cpu_s", 0.0))
        torch.set_rng_state(st["rng"])
        if grown and batch_in_epoch > 0:
            epoch, batch_in_epoch = epoch + 1, 0
        if "init_from" in st["meta"]:
            meta["init_from"] = st["meta"]["init_from"]
        if main_proc:
            print(f"resuming {out} at step {step} (epoch {epoch}, batch {batch_in_epoch})", flush=True)
    if init is not None and not last.exists():
        init_meta = task.load_init(init, net)
        meta["init_from"] = {"file": str(init), "sha256": sha256_file(Path(init)), "step": init_meta.get("step")}
    ddp = net
    if world > 1:
        from torch.nn.parallel import DistributedDataParallel

        ddp = DistributedDataParallel(net, device_ids=[device.index] if device.type == "cuda" else None)
    val_loader = None
    if val is not None and cfg.data.val_samples > 0:
        vds = task.val_dataset(val)
        if main_proc and getattr(vds, "manifest", None) is not None:
            _check_shards(Path(val), vds.manifest)
        sub = torch.utils.data.Subset(vds, range(min(cfg.data.val_samples, len(vds))))
        val_loader = torch.utils.data.DataLoader(sub, batch_size=cfg.optim.batch_size, shuffle=False, collate_fn=collate)
    if main_proc:
        out.mkdir(parents=True, exist_ok=True)
        with atomic_write(out / "config.yaml", "w") as f:
            yaml.safe_dump(cfg.to_dict(), f, sort_keys=False)
        _truncate_log(out / "log.csv", step)
        _truncate_log(out / "val.csv", step)
        log = _Log(out / "log.csv", ["step", "epoch", "samples_seen", "lr", *task.loss_fields, "samples_per_s", "elapsed_s",
                                     "cpu_s"], out / "tb")
        vlog = _Log(out / "val.csv", ["step", "samples_seen", *task.val_fields, "cpu_s"], None)
    stop = {"flag": False, "signal": None}

    def cpu_s() -> float:
        return round(cpu_base + time.process_time() - cpu0, 1)

    def _on_signal(signum, frame):  # finish the step, checkpoint, exit
        stop["flag"], stop["signal"] = True, int(signum)

    old = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)} if main_proc else {}

    def checkpoint(tag: str = "last") -> None:
        if not main_proc:
            return
        save_state(out / f"ckpt-{tag}.pt", {
            "format": task.format, "model": net.state_dict(), "optimizer": opt.state_dict(), "scheduler": sched.state_dict(),
            "step": step, "epoch": epoch, "batch_in_epoch": batch_in_epoch, "best": best, "samples_seen": seen,
            "rng": torch.get_rng_state(), "config": cfg.to_dict(), "config_hash": cfg.hash(), "meta": meta,
            "data_shards": [sh["sha256"] for sh in ds.manifest["shards"]], "data_samples": len(ds), "cpu_s": cpu_s()})

    base = ShardBatchSampler(ds, gbatch, shuffle=True, drop_last=True)
    tty = progress and sys.stdout.isatty()
    t_start, t_last_print, ran, val_cm = time.perf_counter(), 0.0, 0, None
    window: list[tuple[float, int]] = []
    amp = _amp(cfg, device)
    net.train()
    try:
        while step < cfg.schedule.steps and not stop["flag"]:
            base.set_epoch(epoch)
            loader = torch.utils.data.DataLoader(ds, batch_sampler=_RankBatches(base, rank, world, batch_in_epoch),
                                                 num_workers=cfg.data.num_workers, collate_fn=collate,
                                                 persistent_workers=False)
            for batch in _checkpoint_on_read_error(loader, checkpoint, folders):
                t0 = time.perf_counter()
                x, y = task.batch(batch, device)
                with amp:
                    loss, parts = task.loss(ddp, x, y)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                if cfg.optim.grad_clip > 0:
                    torch.nn.utils.clip_grad_norm_(net.parameters(), cfg.optim.grad_clip)
                opt.step()
                sched.step()
                step += 1
                ran += 1
                batch_in_epoch += 1
                seen += gbatch
                window = (window + [(time.perf_counter() - t0, gbatch)])[-20:]
                if main_proc:
                    rate = sum(n for _, n in window) / max(1e-9, sum(t for t, _ in window))
                    if step % cfg.schedule.log_every == 0:
                        log.row(step, {"epoch": epoch, "samples_seen": seen, "lr": sched.get_last_lr()[0], **parts,
                                       "samples_per_s": round(rate, 2), "elapsed_s": round(time.perf_counter() - t_start, 1),
                                       "cpu_s": cpu_s()}, "train")
                    now = time.perf_counter()
                    if progress and (tty or now - t_last_print >= 10.0 or step == cfg.schedule.steps):
                        eta = (cfg.schedule.steps - step) * gbatch / max(rate, 1e-9)
                        line = (f"step {step}/{cfg.schedule.steps}  {task.progress(parts)}  "
                                f"{rate:.1f} samples/s  ETA {eta / 60:.1f} min")
                        print(("\r" + line) if tty else line, end="" if tty else "\n", flush=True)
                        t_last_print = now
                if val_loader is not None and (step % cfg.schedule.val_every == 0 or step == cfg.schedule.steps):
                    if main_proc:
                        val_cm = task.evaluate(net, val_loader, device)
                        vlog.row(step, {"samples_seen": seen, **{k: round(v, 3) for k, v in val_cm.items()}, "cpu_s": cpu_s()}, "val")
                        if tty:
                            print()
                        print(f"val step {step}: {task.describe(val_cm)}", flush=True)
                        if val_cm[task.best_key] < best:
                            best = val_cm[task.best_key]
                            save_weights(out / "best.safetensors", net.state_dict(), {**meta, "step": step, task.val_meta_key: val_cm},
                                         format=task.format)
                if step % cfg.schedule.checkpoint_every == 0:
                    checkpoint()
                if step >= cfg.schedule.steps or stop["flag"] or (stop_after is not None and ran >= stop_after):
                    break
            else:
                epoch, batch_in_epoch = epoch + 1, 0
                continue
            if stop_after is not None and ran >= stop_after:
                break
        checkpoint()
        if main_proc and step >= cfg.schedule.steps:
            save_weights(out / "final.safetensors", net.state_dict(), {**meta, "step": step, task.val_meta_key: val_cm},
                         format=task.format)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        if main_proc:
            if tty:
                print()
            log.close()
            vlog.close()
    stopped = step < cfg.schedule.steps
    if main_proc and stopped:
        print(f"stopped at step {step}; resume with the same command (it continues from {last})", flush=True)
    return TrainResult(step, stopped, stop["flag"], val_cm, out, stop["signal"])
