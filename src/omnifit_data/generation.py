"""Config -> many samples -> HDF5 shards, on a local process pool or a Ray cluster (README, "Command line";
the cluster: docs/ray.md).

A data config (YAML, see ``configs/data/``) holds::

    name: cape_like            # free text
    num_samples: 1000          # total samples
    samples_per_shard: 64      # samples per shard file (the last one may hold fewer)
    seed: 0                    # root seed; sample i gets sample_seed(seed, i), nothing else (omnifit_data.seeds)
    body_model: open           # a load_body_model spec (its checksum goes into the manifest)
    generator: omnifit_data.synth.sample:make_sample   # "module:function" or "path/to/file.py:function"
    filter: auto               # shard compression filter (omnifit_data.shards.writer.FILTERS)
    synth: {...}               # passed to the generator (through its config loader, see below)
    mix:                       # optional, instead of one synth: weighted components, e.g. a training mix
      - {name: cape, weight: 0.5, synth: {...}}   # sample i's component: component_of(seed, i, weights)
    reader: {partial_ratio: 0.5}  # optional defaults for ShardDataset (recorded in the manifest)

Shard *k* holds samples ``k*samples_per_shard ...``; each shard is made by one task from the
seeds alone, so ``--workers 1``, ``--workers 16`` and Ray give byte-identical shards. Every
worker process loads the body model, resolves the generator and builds its synthesis config
once (:func:`worker_context`), and runs single-threaded (torch and BLAS) so that floating-point
results cannot depend on thread counts. Local pool workers are forked from a fork server
that :mod:`omnifit_data.pool_preload` has warmed once (imports, body model, clothing caches),
so a pool's start-up is paid once, not once per worker.

Resumable: finished shards are recorded in ``manifest.json`` as they complete; a rerun with
the same config keeps every shard whose file still matches its recorded sha256 (or, for a
finished file the manifest had not recorded yet, passes :func:`verify_shard`), deletes stray
temporary files and redoes the rest. A different config in the same folder is an error.
"""

from __future__ import annotations

import contextlib
import copy
import fcntl
import importlib
import importlib.util
import inspect
import os
import socket
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import yaml

from omnifit_data.body.fileio import atomic_write, sha256_file
from omnifit_data.configio import check_fields, read_yaml_mapping, set_dotted
from omnifit_data.seeds import component_of, sample_seed, seed_rule
from omnifit_data.shards.manifest import (
    FORMAT,
    MANIFEST,
    config_hash,
    load_manifest,
    write_manifest,
)
from omnifit_data.shards.schema import SCHEMA_VERSION, sample_to_record
from omnifit_data.shards.writer import DEFAULT_FILTER, ShardWriter, filter_options, shard_name

__all__ = ["DEFAULTS", "load_config", "resolve_config", "plan_shards", "generate_shard", "generate", "resolve_generator", "build_context", "worker_context"]

DEFAULTS: dict[str, Any] = {
    "name": "unnamed",
    "num_samples": None,
    "samples_per_shard": 64,
    "seed": 0,
    "body_model": "open",
    "generator": "omnifit_data.synth.sample:make_sample",
    "synth_loader": "auto",
    "filter": "auto",
    "synth": {},
    "mix": None,
    "reader": {},
}
CONFIG_COPY = "config.yaml"


# ----------------------------------------------------------------------------- config

def resolve_config(raw: dict[str, Any], overrides: list[str] | tuple[str, ...] = (), source: str = "config") -> dict[str, Any]:
    """Defaults + ``raw`` + ``key.sub=value`` overrides (values parsed as YAML), checked."""
    if not isinstance(raw, dict):
        raise ValueError(f"{source}: a data config must be a mapping, got {type(raw).__name__}")
    check_fields(raw, DEFAULTS, source)
    cfg = copy.deepcopy(DEFAULTS)
    cfg.update(copy.deepcopy(raw))
    for ov in overrides:
        if "=" not in ov:
            raise ValueError(f"override '{ov}' must look like key=value (e.g. num_samples=100, synth.image_size=128)")
        k, v = ov.split("=", 1)
        check_fields({k.split(".")[0]: v}, DEFAULTS, f"override '{ov}'")
        set_dotted(cfg, k, yaml.safe_load(v))
    for key in ("num_samples", "samples_per_shard", "seed"):
        v = cfg[key]
        if not isinstance(v, int) or isinstance(v, bool) or v < (0 if key == "seed" else 1):
            raise ValueError(f"{source}: field '{key}' must be an integer >= {0 if key == 'seed' else 1}, got {v!r}")
    if not isinstance(cfg["synth"], dict):
        raise ValueError(f"{source}: field 'synth' must be a mapping")
    if cfg["mix"] is not None:
        mix = cfg["mix"]
        if not isinstance(mix, list) or not mix:
            raise ValueError(f"{source}: field 'mix' must be a non-empty list of {{name, weight, synth}}")
        for j, c in enumerate(mix):
            if not isinstance(c, dict) or set(c) - {"name", "weight", "synth"} or not isinstance(c.get("synth", {}), dict):
                raise ValueError(f"{source}: mix[{j}] must be a mapping with keys name, weight, synth")
            w = c.get("weight", 1.0)
            if isinstance(w, bool) or not isinstance(w, (int, float)) or not w > 0:
                raise ValueError(f"{source}: mix[{j}].weight must be a number > 0, got {w!r}")
            c.setdefault("name", f"component{j}")
            c["weight"] = float(w)
            c["synth"] = {**cfg["synth"], **c.get("synth", {})}  # the top-level synth is the shared base
    if not isinstance(cfg["reader"], dict) or set(cfg["reader"]) - {"partial_ratio", "num_points", "rotate"}:
        raise ValueError(f"{source}: field 'reader' may hold partial_ratio, num_points, rotate")
    if not isinstance(cfg["generator"], str) or ":" not in cfg["generator"]:
        raise ValueError(f"{source}: field 'generator' must be 'module:function' or 'file.py:function', got {cfg['generator']!r}")
    filter_options(cfg["filter"])  # raises for an unknown filter
    cfg["body_model"] = str(cfg["body_model"])
    return cfg


def load_config(path: str | os.PathLike, overrides: list[str] | tuple[str, ...] = ()) -> dict[str, Any]:
    """Read a data-config YAML file and resolve it (see :func:`resolve_config`)."""
    return resolve_config(read_yaml_mapping(path, "data config"), overrides, source=str(path))


def plan_shards(config: dict[str, Any]) -> list[tuple[int, int, int]]:
    """``[(shard id, start, count)]`` for a resolved config."""
    n, per = config["num_samples"], config["samples_per_shard"]
    return [(k, s, min(per, n - s)) for k, s in enumerate(range(0, n, per))]


# ----------------------------------------------------------------------------- worker side

def resolve_generator(spec: str) -> Callable[..., Any]:
    """``"pkg.module:function"`` or ``"path/to/file.py:function"`` -> the function."""
    mod_name, _, attr = spec.rpartition(":")
    if mod_name.endswith(".py"):
        path = Path(mod_name).resolve()
        if not path.is_file():
            raise FileNotFoundError(f"generator file not found: {path} (field 'generator')")
        name = "omnifit_generator_" + path.stem
        mod = sys.modules.get(name)
        if mod is None:
            spec_ = importlib.util.spec_from_file_location(name, path)
            mod = importlib.util.module_from_spec(spec_)
            sys.modules[name] = mod
            spec_.loader.exec_module(mod)
    else:
        mod = importlib.import_module(mod_name)
    obj = mod
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ValueError(f"field 'generator': {mod_name} has no attribute '{attr}'")
        obj = getattr(obj, part)
    return obj


def _synth_loader(config: dict[str, Any], generator: Callable[..., Any]) -> Callable[[dict[str, Any]], Any]:
    """What turns the ``synth:`` mapping into the generator's config object.

    ``synth_loader: auto`` uses the generator module's ``load_synth_config`` or
    ``SynthConfig.from_dict`` when it has one, else passes the mapping itself.
    """
    spec = config.get("synth_loader", "auto")
    if spec in (None, "none"):
        return lambda d: d
    if spec != "auto":
        return resolve_generator(spec)
    mod = inspect.getmodule(generator)
    for cand in ("load_synth_config",):
        if mod is not None and callable(getattr(mod, cand, None)):
            return getattr(mod, cand)
    sc = getattr(mod, "SynthConfig", None) if mod is not None else None
    if sc is not None and callable(getattr(sc, "from_dict", None)):
        return sc.from_dict
    return lambda d: d


def generator_version(generator: Callable[..., Any]) -> str:
    mod = inspect.getmodule(generator)
    for name in ("GENERATOR_VERSION", "__version__"):
        v = getattr(mod, name, None)
        if isinstance(v, str):
            return v
    from importlib.metadata import PackageNotFoundError, version

    try:
        return f"omnifit {version('omnifit')}"
    except PackageNotFoundError:
        return "unknown"


def generator_source_hash(generator: Callable[..., Any]) -> str | None:
    """sha256 over the ``.py`` files of the generator's package (its module's folder, recursively):
    recorded in the manifest so that a folder finished by changed code can be told apart."""
    mod = inspect.getmodule(generator)
    f = getattr(mod, "__file__", None)
    if not f:
        return None
    import hashlib

    h = hashlib.sha256()
    root = Path(f).parent
    for p in sorted(root.rglob("*.py")):
        h.update(str(p.relative_to(root)).encode())
        h.update(p.read_bytes())
    return h.hexdigest()


_CTX: dict[str, tuple[Callable[..., Any], Any, Any]] = {}


def build_context(config: dict[str, Any]) -> tuple[Callable[..., Any], Any, Any]:
    """(generator, synth config — a list of them for a ``mix`` —, body model) of a resolved config.

    The driver calls it before it writes anything, so that a bad ``synth`` block, generator or
    body model fails with nothing left behind; every worker builds it once (:func:`worker_context`).
    """
    from omnifit_data.body import load_body_model

    gen = resolve_generator(config["generator"])
    load = _synth_loader(config, gen)
    if config.get("mix"):
        synth = []
        for j, c in enumerate(config["mix"]):
            try:
                synth.append(load(copy.deepcopy(c["synth"])))
            except (ValueError, TypeError, KeyError) as e:
                raise ValueError(f"field 'mix[{j}].synth': {e}") from e
    else:
        try:
            synth = load(copy.deepcopy(config["synth"]))
        except (ValueError, TypeError, KeyError) as e:
            raise ValueError(f"field 'synth': {e}") from e
    body = load_body_model(config["body_model"])
    return gen, synth, body


def worker_context(config: dict[str, Any]) -> tuple[Callable[..., Any], Any, Any]:
    """:func:`build_context`, once per process and config, single-threaded torch."""
    key = config_hash(config)
    if key not in _CTX:
        import torch

        torch.set_num_threads(1)
        ctx = build_context(config)
        _CTX.clear()
        _CTX[key] = ctx
    return _CTX[key]


def generate_shard(config: dict[str, Any], out: str | os.PathLike, shard: int,
                   on_sample: Callable[[], None] | None = None) -> dict[str, Any]:
    """Make shard ``shard`` of a resolved config in folder ``out``; return its manifest entry."""
    plan = plan_shards(config)
    if not 0 <= shard < len(plan):
        raise ValueError(f"shard {shard} does not exist (config has {len(plan)} shards)")
    _, start, count = plan[shard]
    t0, c0 = time.perf_counter(), time.process_time()
    gen, synth, body = worker_context(config)
    root = int(config["seed"])
    weights = [c["weight"] for c in config["mix"]] if config.get("mix") else None
    attrs = {"shard": shard, "config_hash": config_hash(config)}
    with ShardWriter(Path(out) / shard_name(shard), count, start=start, filter=config["filter"], attrs=attrs) as w:
        for i in range(start, start + count):
            seed = sample_seed(root, i)
            cfg = synth[component_of(root, i, weights)] if weights else synth
            w.add(sample_to_record(gen(seed, cfg, body), i, seed))
            if on_sample is not None:
                on_sample()
        info = w.close()
    entry = info.to_dict()
    # where and how long (not part of the shard's bytes): wall and CPU seconds in the worker, setup included
    entry.update(worker=f"{socket.gethostname()}:{os.getpid()}", seconds=round(time.perf_counter() - t0, 3),
                 cpu_seconds=round(time.process_time() - c0, 3))
    return entry


def _init_pool_worker() -> None:
    from omnifit_data.workers import SINGLE_THREAD_ENV

    os.environ.update(SINGLE_THREAD_ENV)


def _pool_task(config: dict[str, Any], out: str, shard: int) -> dict[str, Any]:
    from omnifit_data.workers import report

    return generate_shard(config, out, shard, on_sample=lambda: report(1))


# ----------------------------------------------------------------------------- driver side

@contextlib.contextmanager
def _folder_lock(out: Path) -> Iterator[None]:
    out.mkdir(parents=True, exist_ok=True)
    with open(out / ".lock", "w") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise ValueError(f"{out}: another `omnifit data generate` is writing this folder") from None
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def _new_manifest(config: dict[str, Any], body_checksum: str, gen_version: str) -> dict[str, Any]:
    return {
        "format": FORMAT,
        "schema_version": SCHEMA_VERSION,
        "config": config,
        "config_hash": config_hash(config),
        "body_model": {"spec": config["body_model"], "checksum": body_checksum},
        "generator": {"function": config["generator"], "version": gen_version},
        "seed_rule": seed_rule(bool(config.get("mix"))),
        "reader": config.get("reader", {}),
        "root_seed": config["seed"],
        "num_samples": config["num_samples"],
        "samples_per_shard": config["samples_per_shard"],
        "filter": DEFAULT_FILTER if config["filter"] == "auto" else config["filter"],
        "complete": False,
        "shards": [],
    }


def _keep_existing(out: Path, config: dict[str, Any], man: dict[str, Any]) -> dict[int, dict[str, Any]]:
    """Finished shards that can be kept: ``{shard id: entry}``. Removes stray temporaries."""
    from omnifit_data.shards.verify import verify_shard

    for tmp in out.glob(".shard-*.tmp"):
        tmp.unlink()
    plan = {k: (s, c) for k, s, c in plan_shards(config)}
    recorded = {s["shard"]: s for s in man.get("shards", []) if "shard" in s}
    keep: dict[int, dict[str, Any]] = {}
    for k, (start, count) in plan.items():
        p = out / shard_name(k)
        if not p.is_file():
            continue
        e = recorded.get(k)
        if e is not None and e["start"] == start and e["count"] == count and p.stat().st_size == e["bytes"] \
                and sha256_file(p) == e["sha256"]:
            keep[k] = e
            continue
        # finished (renamed into place) but not recorded, or damaged: adopt only if it verifies
        probe = {"start": start, "count": count, "bytes": p.stat().st_size, "sha256": ""}
        probs = verify_shard(p, probe, config["seed"], checksum=False)
        if not probs:
            import json

            import h5py

            with h5py.File(p, "r") as h5:
                dims = json.loads(h5.attrs["dims"])
                same = json.loads(h5.attrs["extra"]).get("config_hash") == config_hash(config)
            if same:
                keep[k] = {"file": p.name, "shard": k, "start": start, "count": count, "sha256": sha256_file(p),
                           "bytes": p.stat().st_size, "dims": dims}
                continue
        p.unlink()
    return keep


def generate(config: dict[str, Any], out: str | os.PathLike, workers: int = 1, executor: str = "local",
             address: str | None = None, progress: bool = True, source: str = "config") -> dict[str, Any]:
    """Generate (or finish) the shards of a resolved config in ``out``; return the manifest.

    The config is checked in full (generator, ``synth`` block, body model) before anything is
    written: a config that fails leaves no folder behind. A folder that holds no shard yet (an
    earlier run that failed or was stopped before its first shard) takes the new config.
    Ctrl-C / SIGTERM (``KeyboardInterrupt``) stop the workers at once; the manifest keeps every
    finished shard, half-written temporaries are removed, and a rerun finishes the folder.

    Args:
        config: from :func:`load_config` / :func:`resolve_config`.
        out: output folder (gets ``manifest.json``, ``config.yaml``, ``shard-*.h5``).
        workers: local processes (``local``; 0 = in this process, for debugging), or CPUs of the
            local Ray instance started when ``address`` is None (``ray``).
        executor: ``"local"`` (process pool, :func:`omnifit_data.workers.run_pool`) or ``"ray"``
            (one ``ray.remote`` task per shard).
        address: Ray cluster address (``"auto"`` or ``HOST:PORT``); None starts a local instance.
        progress: show progress (a bar on a terminal, plain lines every 10 s otherwise).
        source: the config's name in error messages (its file).
    """
    if executor not in ("local", "ray"):
        raise ValueError(f"unknown executor '{executor}'; valid: local, ray")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 0:
        raise ValueError(f"--workers must be an integer >= 0 (0 = in this process), got {workers!r}")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out}: exists and is not a folder; --out must be a folder (new or from an earlier run)")
    try:
        gen, _, body = build_context(config)  # everything that can fail on the config, before any write
    except ValueError as e:
        raise ValueError(f"{source}: {e}") from e
    with _folder_lock(out):
        man = _new_manifest(config, body.checksum, generator_version(gen))
        man["generator"]["source_sha256"] = generator_source_hash(gen)
        old_path = out / MANIFEST
        old = load_manifest(out) if old_path.is_file() else None
        if old is not None and not old["shards"] and not any(out.glob("shard-*.h5")):
            old = None  # nothing was made here yet: the folder takes this config
        if old is not None:
            if old["config_hash"] != man["config_hash"]:
                raise ValueError(f"{old_path}: folder holds shards of a different config (hash {old['config_hash'][:12]}..., "
                                 f"new {man['config_hash'][:12]}...); use a new --out folder or delete this one")
            for field, was, now in (("body_model.checksum", old.get("body_model", {}).get("checksum"), body.checksum),
                                    ("generator.version", old.get("generator", {}).get("version"), man["generator"]["version"])):
                if was != now and old["shards"]:
                    raise ValueError(f"{old_path}: field '{field}' is {was!r} but this run has {now!r}: finishing the folder "
                                     "would mix samples of two versions; use a new --out folder")
            was = old.get("generator", {}).get("source_sha256")
            if old["shards"] and was and was != man["generator"]["source_sha256"]:
                print(f"omnifit: warning: {old_path}: the generator's source files changed since this folder was started "
                      "(field 'generator.source_sha256'); kept shards were made by the old code", file=sys.stderr)
        elif any(out.glob("shard-*.h5")):
            raise ValueError(f"{out}: holds shard files but no manifest.json; use a new --out folder or delete them")
        with atomic_write(out / CONFIG_COPY, "w") as f:
            yaml.safe_dump(config, f, sort_keys=False)
        keep = _keep_existing(out, config, old or {})
        man["shards"] = list(keep.values())
        write_manifest(out, man)
        plan = plan_shards(config)
        todo = [k for k, _, _ in plan if k not in keep]
        total = config["num_samples"]
        done_samples = sum(e["count"] for e in keep.values())
        from omnifit_data.progress import progress as show_progress

        try:
            with show_progress(total, done_samples, f"{config['name']} -> {out}", "samples", enabled=progress) as advance:
                def finished(entry: dict[str, Any]) -> None:
                    man["shards"].append(entry)
                    write_manifest(out, man)

                if todo:
                    if executor == "ray":
                        _run_ray(config, out, todo, workers, address, finished, advance)
                    elif workers == 0:
                        for k in todo:
                            finished(generate_shard(config, out, k, on_sample=lambda: advance(1)))
                    else:
                        _run_pool(config, out, todo, workers, finished, advance)
        except BaseException:
            if executor == "local":  # the workers are stopped: their half-written shards go
                for tmp in out.glob(".shard-*.tmp"):
                    tmp.unlink(missing_ok=True)
            raise
        man["complete"] = len(man["shards"]) == len(plan)
        write_manifest(out, man)
        return load_manifest(out)


def _run_pool(config, out, todo, workers, finished, advance) -> None:
    """The shards ``todo`` on a :func:`omnifit_data.workers.run_pool` of ``workers`` processes.

    The pool's fork server (one clean process, no threads) imports and warms everything once
    (:mod:`omnifit_data.pool_preload`: imports, body model, clothing caches), so each worker starts
    in well under a second instead of ~2.5 s; every process runs single-threaded.
    """
    from omnifit_data.workers import SINGLE_THREAD_ENV, run_pool

    run_pool(_pool_task, [(config, str(out), k) for k in todo], workers,
             on_result=lambda i, entry: finished(entry), on_message=advance,
             initializer=_init_pool_worker, preload=["omnifit_data.generation", "omnifit_data.pool_preload"],
             env={**SINGLE_THREAD_ENV, "OMNIFIT_POOL_PRELOAD": "1"})


def _run_ray(config, out, todo, workers, address, finished, advance) -> None:
    """The shards ``todo`` as one Ray task each (:func:`omnifit_data.workers.run_ray`), single-threaded."""
    from omnifit_data.workers import SINGLE_THREAD_ENV, run_ray

    def done(_i: int, entry: dict[str, Any]) -> None:
        finished(entry)
        advance(entry["count"])

    run_ray(generate_shard, [(config, str(out.resolve()), k) for k in todo], workers, done, address=address,
            env=SINGLE_THREAD_ENV)
