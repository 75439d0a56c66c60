"""Warm-up of the local pool's fork server (imported there, and only there).

:func:`omnifit_data.generation._run_pool` starts its workers from a ``forkserver`` that
preloads this module. Importing it does, once, everything a generation worker would
otherwise redo in every process before its first sample: the synthesis imports
(trimesh, embreex, pyrender, h5py, hdf5plugin), the default body model, and one sample of
each clothing preset up to its dressed body (:func:`~omnifit_data.synth.sample.dressed_body`: the
clothing, pose-prior and landmark caches).
Forked workers inherit all of it, so a pool of N workers starts in well under a second
instead of N x ~2.5 s, and ``--workers 2`` is not penalised by two start-ups running at once.

What stays per worker: the OpenGL (OSMesa) context and the Embree device (it starts a thread), which
must never cross a fork, and the
config-specific context of :func:`omnifit_data.generation.worker_context` (cheap once the caches are warm).

The warm-up is best effort: it never raises (a broken optional dependency must not take the
fork server down; the worker then reports the real error when it builds its own context), and
it runs single-threaded, so the fork server holds no threads when it forks.
"""

from __future__ import annotations

import importlib
import os
import signal
import sys

#: set by :func:`warm`: None (not run), "ok", or the reason it stopped early
STATUS: str | None = None


def warm() -> str:
    """Import and cache what generation workers need; returns "ok" or why it stopped early."""
    global STATUS
    if STATUS is not None:
        return STATUS
    try:
        import torch

        torch.set_num_threads(1)
        import h5py  # noqa: F401
        import hdf5plugin  # noqa: F401

        from omnifit_data.body import load_body_model
        from omnifit_data.synth import render  # noqa: F401  (sets PYOPENGL_PLATFORM before pyrender)
        from omnifit_data.synth.sample import PRESETS, dressed_body

        importlib.import_module("pyrender")  # after render: the module only, no GL context before a fork

        body = load_body_model("open")
        for preset in PRESETS:
            dressed_body(0, {"preset": preset}, body)
        STATUS = "ok"
    except Exception as e:  # noqa: BLE001 - best effort by design, see module doc
        STATUS = f"{type(e).__name__}: {e}"
        print(f"omnifit: pool warm-up stopped early ({STATUS}); workers start cold", file=sys.stderr)
    return STATUS


if os.environ.get("OMNIFIT_POOL_PRELOAD") == "1":
    # a fork server: a terminal's Ctrl-C reaches the whole process group, but the driver decides when
    # the pool stops (omnifit_data.workers); the server ignores SIGINT from here on, and so do its workers
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    warm()
