"""Ctrl-C, SIGTERM and SIGKILL with real signals on real processes: nothing of the project survives.

Each driver runs in its own session, so "no project process is left" means: no process of that
session (driver, fork server, resource tracker, workers) exists 10 s after the signal. The fast
tests drive :func:`omnifit_data.workers.run_pool` itself; the slow one runs
``omnifit data generate --workers 2`` on the smoke config and checks that a rerun gives the same
sha256s as an uninterrupted run.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from shards_helpers import ROOT, SMOKE, shas, smoke_config

GONE_WITHIN_S = 10.0


def session_members(sid: int) -> list[int]:
    """Pids of the processes of session ``sid`` (the leader excluded)."""
    pids = []
    for d in os.listdir("/proc"):
        if not d.isdigit() or int(d) == sid:
            continue
        try:
            stat = Path(f"/proc/{d}/stat").read_text()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()
        if int(fields[3]) == sid and fields[0] != "Z":
            pids.append(int(d))
    return pids


def wait_until(cond, timeout: float, step: float = 0.05) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(step)
    return cond()


def start(argv: list[str], **kw) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"), PYOPENGL_PLATFORM="osmesa")
    return subprocess.Popen(argv, cwd=ROOT, env=env, start_new_session=True, text=True,
                            # SIGINT as a terminal delivers it, even when the test runner itself ignores it
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, **kw)


def stop_and_check(proc: subprocess.Popen, sig: int) -> tuple[int | None, str, str]:
    """Send ``sig`` to the driver only; returns (exit code, stdout, stderr) after every session member is gone."""
    os.kill(proc.pid, sig)
    try:
        out, err = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        out, err = "", ""
    left = session_members(proc.pid)
    gone = wait_until(lambda: not session_members(proc.pid), GONE_WITHIN_S)
    if not gone:  # clean up before failing
        for pid in session_members(proc.pid):
            os.kill(pid, signal.SIGKILL)
    assert gone, f"still running {GONE_WITHIN_S} s after {signal.Signals(sig).name}: {left}"
    return proc.returncode, out, err


POOL_DRIVER = """
import signal, sys, time
from omnifit_data.workers import Interrupted, run_pool
def term(signum, frame):
    raise Interrupted(signum)
signal.signal(signal.SIGTERM, term)
try:
    run_pool(time.sleep, [(120,)] * 5, 2, on_result=lambda i, r: None)
except KeyboardInterrupt as e:
    print("stopped", flush=True)
    sys.exit(128 + getattr(e, "signum", signal.SIGINT))
"""


@pytest.mark.parametrize("sig,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143), (signal.SIGKILL, -9)])
def test_pool_stops_its_workers(sig, code):
    proc = start([sys.executable, "-c", POOL_DRIVER])
    assert wait_until(lambda: len(session_members(proc.pid)) >= 3, 120), "the workers never started"  # server + 2
    t0 = time.monotonic()
    rc, out, err = stop_and_check(proc, sig)
    assert rc == code, err
    assert "Traceback" not in err, err
    if sig != signal.SIGKILL:
        assert "stopped" in out and time.monotonic() - t0 < GONE_WITHIN_S + 5


def test_pool_task_error_propagates_and_stops_the_rest():
    code = """
from omnifit_data.workers import run_pool
try:
    run_pool(int, [("1",), ("x",), ("3",)], 2, on_result=lambda i, r: None)
except ValueError as e:
    print("ValueError", e.__cause__ is not None)
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.stdout.strip() == "ValueError True", r.stderr


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL])
def test_generate_signals_then_rerun(sig, smoke_shards, tmp_path):
    """The acceptance check: a real signal to `omnifit data generate --workers 2` (smoke config)."""
    from omnifit_data.body.fileio import sha256_file
    from omnifit_data.generation import generate
    from omnifit_data.shards.manifest import load_manifest
    from omnifit_data.shards.verify import verify_dir

    out = tmp_path / "out"
    proc = start([sys.executable, "-m", "omnifit.cli", "data", "generate", "--config", str(SMOKE), "--out", str(out),
                  "--workers", "2"])
    # strike while the workers are busy: both started, the folder set up, no shard finished yet
    busy = wait_until(lambda: proc.poll() is not None
                      or (len(session_members(proc.pid)) >= 4 and (out / "manifest.json").is_file()), 900, 0.02)
    assert busy and proc.poll() is None, "the run never got busy (or ended before the signal)"
    rc, stdout, err = stop_and_check(proc, sig)
    expected = {signal.SIGINT: 130, signal.SIGTERM: 143, signal.SIGKILL: -9}[sig]
    assert rc == expected, err[-2000:]
    assert "Traceback" not in err, err[-2000:]
    if sig != signal.SIGKILL:
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert len(lines) == 1 and "resume with: omnifit data generate" in lines[0], err
        assert not list(out.glob(".shard-*.tmp"))
    man = json.loads((out / "manifest.json").read_text())  # consistent: every recorded shard is whole
    assert not man["complete"]
    for s in man["shards"]:
        assert sha256_file(out / s["file"]) == s["sha256"]
    again = generate(smoke_config(), out, workers=0, progress=False)  # the rerun
    assert again["complete"] and verify_dir(out)[1] == []
    assert shas(out) == shas(smoke_shards) and load_manifest(out)["config_hash"] == load_manifest(smoke_shards)["config_hash"]


def test_deferred_signals_hold_a_stop_request_until_the_block_ends():
    """Inside the guard of the pool's queue puts, Ctrl-C only is recorded; it raises just after the block, so
    no queue lock is left held (a held lock made the pool's clean-up hang)."""
    from omnifit_data.workers import deferred_signals

    # Python's own handler, whatever this process inherited (a shell's background job starts with SIGINT ignored)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    done = []
    with pytest.raises(KeyboardInterrupt):
        with deferred_signals():
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)  # the handler runs here and must not raise
            done.append("rest of the block")
    assert done == ["rest of the block"]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # the previous handler is back
    with deferred_signals():  # nothing caught: nothing happens
        pass
