"""Crash safety (kill a run, rerun: it resumes, the leaderboard is intact), the local pool and Ray give
the same per-sample rows as one process, and the HTML report renders in headless Chromium."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from omnifit_eval.leaderboard import Leaderboard
from omnifit_eval.runner import run_eval

#: a scan-icp schedule short enough for a test (a few Adam steps per stage)
TINY_ICP = {"steps": [3, 3, 3, 3], "yaw_candidates": 2, "body_vertices": 200, "fine_vertices": 300, "cloud_points": 300,
            "up": [0, 1, 0], "batch_size": 1}


def _quiet(*_a, **_k):
    pass


def _rows(db, method, split):
    lb = Leaderboard(db)
    run = next(r for r in lb.runs(split=split, method=method))
    return [{k: v for k, v in s.items() if k not in ("run_id", "seconds")} for s in lb.samples(run["run_id"])]


@pytest.mark.slow
def test_killed_run_resumes_and_leaderboard_is_intact(tmp_path):
    db, work = tmp_path / "lb.sqlite", tmp_path / "work"
    run_eval("mean-body", "toy-12", db=db, work=work, progress=False, log=_quiet)
    before = _rows(db, "mean-body", "toy-12")
    opts = [a for k, v in TINY_ICP.items() for a in ("--option", f"{k}={v}".replace(" ", ""))]
    cmd = [sys.executable, "-c", "import sys; from omnifit.cli import main; sys.exit(main(sys.argv[1:]))",
           "eval", "run", "--method", "scan-icp", "--split", "toy-12", "--db", str(db), "--work", str(work), *opts]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    cache = None
    deadline = time.time() + 600  # start-up (imports, model, first chunk) on a busy host
    while time.time() < deadline and proc.poll() is None:
        found = list(work.glob("toy-12/scan-icp-*/*.npz"))
        if len(found) >= 2:
            cache = found[0].parent
            break
        time.sleep(0.05)
    assert proc.poll() is None, f"the run ended before it could be killed: {proc.stderr.read().decode()[-500:]}"
    assert cache is not None, "no sample finished within the deadline"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    done = sorted(cache.glob("*.npz"))
    assert 2 <= len(done) < 12
    stamps = {p.name: p.stat().st_mtime_ns for p in done}
    # the leaderboard is intact: the earlier run and its samples, nothing of the killed one
    assert _rows(db, "mean-body", "toy-12") == before
    assert not Leaderboard(db).runs(method="scan-icp")
    notes = []
    res = run_eval("scan-icp", "toy-12", options=TINY_ICP, db=db, work=work, progress=False, log=notes.append)
    assert res["status"] == "done" and res["summary"]["v2v_all_cm"]["n"] == 12
    assert f"{len(done)} cached" in notes[-1]
    assert {p.name: p.stat().st_mtime_ns for p in done} == stamps  # finished samples were not recomputed
    assert len(list(cache.glob("*.npz"))) == 12


@pytest.fixture(scope="module")
def one_process_rows(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("one")
    run_eval("scan-icp", "toy-6", options={**TINY_ICP, "batch_size": 2}, db=tmp / "lb.sqlite", work=tmp / "work",
             progress=False, log=_quiet, workers=1)
    rows = _rows(tmp / "lb.sqlite", "scan-icp", "toy-6")
    assert len(rows) == 6
    return rows


@pytest.mark.slow
@pytest.mark.parametrize("executor", ["local", "ray"])
def test_pool_and_ray_give_the_same_rows_as_one_process(executor, one_process_rows, tmp_path):
    if executor == "ray":
        pytest.importorskip("ray")
    run_eval("scan-icp", "toy-6", options={**TINY_ICP, "batch_size": 2}, db=tmp_path / "lb.sqlite", work=tmp_path / "work",
             progress=False, log=_quiet, workers=2, executor=executor)
    assert _rows(tmp_path / "lb.sqlite", "scan-icp", "toy-6") == one_process_rows


def _chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        if shutil.which(name):
            return shutil.which(name)
    script = Path(__file__).resolve().parents[1] / "scripts" / "system_libs.sh"
    subprocess.run(["bash", str(script), "chromium"], check=False, timeout=900)  # as the test target does
    return shutil.which("chromium")


@pytest.mark.slow
def test_html_report_renders_in_headless_chromium(tmp_path):
    """Non-blank screenshot, every image loaded (the page writes its count into the title)."""
    import numpy as np
    from PIL import Image

    from omnifit_eval.report import build_report

    browser = _chromium()
    if browser is None:
        pytest.skip("chromium is not installed and could not be installed (needs root and apt-get)")
    db, work = tmp_path / "lb.sqlite", tmp_path / "work"
    for m in ("oracle-landmarks", "mean-body"):
        run_eval(m, "toy-4", db=db, work=work, progress=False, log=_quiet)
    page = build_report(db, tmp_path / "rep")["html"]
    # a probe copy of the page: after load, count the images that decoded
    probe = tmp_path / "rep" / "probe.html"
    js = ("<script>window.addEventListener('load',()=>{const im=[...document.images];"
          "const ok=im.filter(i=>i.complete&&i.naturalWidth>0).length;"
          "document.body.insertAdjacentHTML('afterbegin','<pre id=probe>IMAGES '+ok+'/'+im.length+'</pre>');});</script>")
    probe.write_text(page.read_text().replace("</body>", js + "</body>"))
    base = [browser, "--headless", "--no-sandbox", "--disable-gpu", "--allow-file-access-from-files",
            "--virtual-time-budget=5000"]
    dom = subprocess.run([*base, "--dump-dom", probe.as_uri()], capture_output=True, text=True, timeout=120).stdout
    n_img = page.read_text().count("<img ")
    assert n_img >= 5 and f"IMAGES {n_img}/{n_img}" in dom, dom[:300]
    shot = tmp_path / "shot.png"
    subprocess.run([*base, f"--screenshot={shot}", "--window-size=1300,2400", page.as_uri()], capture_output=True,
                   timeout=120, check=True)
    img = np.asarray(Image.open(shot).convert("L"), dtype=np.float64)
    assert img.std() > 20 and (img < 128).mean() > 0.01  # text, tables and renders, not a blank page
