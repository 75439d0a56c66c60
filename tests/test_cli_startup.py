"""Start-up time: ``omnifit --help`` and ``omnifit body info`` import none of the heavy libraries.

The rule (CONTRIBUTING.md): a command module imports torch, trimesh, h5py, pyrender, ray, scipy
and matplotlib inside its handlers, never at module level, and building the parser imports nothing
heavy. Checked by the modules a fresh interpreter holds afterwards (exact, load-independent), plus
a wall-time bound that is generous for a busy 2-core machine (measured: benchmarks/results/bench_cli.md).
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import time

import pytest

from omnifit.cli import available_groups

HEAVY = ("torch", "trimesh", "h5py", "pyrender", "ray", "scipy", "matplotlib")
CPU_BOUND_S = 1.0  # the target: 1 s (an idle machine's wall time is about its CPU time)
WALL_HANG_S = 30.0


def _run(code: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600,
                          env={**os.environ, **(env or {})})


PROBE = """
import sys, json, contextlib, io
from omnifit.cli import main
buf = io.StringIO()
with contextlib.redirect_stdout(buf):
    try:
        rc = main({argv!r})
    except SystemExit as e:
        rc = e.code
print(json.dumps({{"rc": rc, "heavy": sorted(m for m in {heavy!r} if m in sys.modules), "out": buf.getvalue()}}))
"""


def _probe(argv: list[str], env: dict | None = None) -> dict:
    r = _run(PROBE.format(argv=argv, heavy=HEAVY), env)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_help_imports_nothing_heavy():
    d = _probe(["--help"])
    assert d["rc"] == 0 and d["heavy"] == [] and "GROUP" in d["out"]


@pytest.fixture(scope="module")
def info_cache(tmp_path_factory):
    """A body-info cache folder and the first (cold, cache-filling) run's result in it."""
    env = {"OMNIFIT_CACHE_DIR": str(tmp_path_factory.mktemp("info_cache"))}
    return env, _probe(["body", "info", "--json"], env)  # loads the model (torch) and fills the cache


def test_body_info_imports_nothing_heavy_once_cached(info_cache):
    env, first = info_cache
    second = _probe(["body", "info", "--json"], env)
    assert first["rc"] == second["rc"] == 0
    assert second["heavy"] == [] and json.loads(second["out"]) == json.loads(first["out"])
    assert len(json.loads(second["out"])["checksum"]) == 64


@pytest.mark.parametrize("group", sorted(available_groups()))
def test_each_group_builds_its_parser_without_heavy_imports(group):
    d = _probe([group, "--help"])
    assert d["rc"] == 0 and d["heavy"] == [], d


def _cpu_seconds(argv: list[str], env: dict) -> tuple[float, float]:
    """(CPU seconds, wall seconds) of ``python -m omnifit.cli ARGV`` in a child process."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "omnifit.cli", *argv], env=env, capture_output=True, timeout=120, check=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime), wall


def test_start_up_time(info_cache):
    """CPU time is what a busy machine cannot inflate much; wall time only catches a hang here."""
    env = {**os.environ, **info_cache[0]}
    for argv in (["--help"], ["body", "info"]):
        cpu, wall = min(_cpu_seconds(argv, env) for _ in range(2))
        assert cpu < CPU_BOUND_S and wall < WALL_HANG_S, (argv, cpu, wall)


def test_a_group_whose_module_is_absent_does_not_appear(monkeypatch, capsys):
    import omnifit.cli as cli

    monkeypatch.setitem(cli.GROUPS, "later", ("a part not built yet", ("omnifit_model.not_built_yet.cli",)))
    assert "later" not in cli.available_groups() and "body" in cli.available_groups()
    with pytest.raises(SystemExit):
        cli.main(["--help"])
    out = capsys.readouterr().out
    assert "later" not in out and "body" in out
