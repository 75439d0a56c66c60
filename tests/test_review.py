"""The review page of a folder of fits: the order, one entry per row, failed rows listed, images that decode, the
views in the body's frame, the contact sheet, and (slow) the page in headless Chromium and its speed on 200 fits.

The folders are written by the tests in the batch command's layout (``tests/review_fixtures.py``) from the real open
body model; the "bad" fits are clouds sampled from a flipped, mirrored or shifted copy of the fitted body."""

from __future__ import annotations

import base64
import io
import json
import re
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from omnifit_model.review import (
    DISTANCE_SCALE_CM,
    build_review,
    distance_colors,
    fit_views,
    measure_ranks,
    read_fits,
    review_order,
)
from review_fixtures import write_folder


def _row(status="ok", rms=None, far=None, spread=None, name="x"):
    return {"input": name, "status": status, "residual_rms_cm": rms, "cloud_far_share": far, "spread_median_cm": spread}


# ----------------------------------------------------------------------------- the order
def test_review_order_mean_rank_by_hand():
    rows = [_row(rms=1.0, far=0.0, spread=1.0, name="A"),  # ranks 4, 3, 3 -> 3.33
            _row("failed", name="B"),
            _row(rms=10.0, far=0.5, spread=2.0, name="C"),  # 1, 2, 2 -> 1.67
            _row(rms=5.0, far=0.9, spread=0.5, name="D"),  # 2, 1, 4 -> 2.33
            _row(name="E"),  # no measure: right after the failed rows
            _row(rms=3.0, far=None, spread=3.0, name="F")]  # 3, -, 1 -> 2.0
    assert review_order(rows) == [1, 4, 2, 5, 3, 0]
    ranks = measure_ranks(rows)
    assert ranks["residual_rms_cm"] == [4, None, 1, 2, None, 3]
    assert ranks["cloud_far_share"] == [3, None, 2, 1, None, None]


def test_review_order_ties_nan_and_failed_order():
    rows = [_row(rms=2.0, far=0.1, spread=1.0, name="a"), _row("failed", name="f1"),
            _row(rms=2.0, far=0.1, spread=1.0, name="b"), _row(rms=float("nan"), far=0.3, spread=True, name="c"),
            _row("failed", rms=99.0, far=1.0, spread=99.0, name="f2")]
    # failed rows in input order (their measures do not count); c has one measure (far: rank 1); a and b tie
    assert measure_ranks(rows)["residual_rms_cm"] == [1.5, None, 1.5, None, None]
    assert review_order(rows) == [1, 4, 3, 0, 2]


def test_review_order_matches_rankdata():
    from scipy.stats import rankdata

    rng = np.random.default_rng(3)
    rows = [_row(rms=float(rng.integers(0, 6)), far=float(rng.uniform()), spread=float(rng.integers(0, 3)))
            for _ in range(60)]
    vals = np.array([[r["residual_rms_cm"], r["cloud_far_share"], r["spread_median_cm"]] for r in rows])
    mean = np.mean([rankdata(-vals[:, j], method="average") for j in range(3)], axis=0)
    want = sorted(range(len(rows)), key=lambda i: (mean[i], i))
    got = review_order(rows)
    assert got == want and sorted(got) == list(range(60))
    assert np.allclose([mean[i] for i in got], np.sort(mean))


# ----------------------------------------------------------------------------- the page
SPECS = [{"input": "scans/good_1.ply", "kind": "good"}, {"input": "scans/flipped.obj", "kind": "flipped"},
         {"input": "scans/broken.ply", "kind": "failed", "error": "scans/broken.ply: not a PLY file (bad header)"},
         {"input": "scans/sub/zup.ply", "kind": "good", "z_up": True},
         {"input": "scans/swapped.ply", "kind": "swapped"},
         {"input": "scans/cm.npz", "kind": "failed", "error": "scans/cm.npz: extent 170.0 m; pass --units cm"},
         {"input": "scans/good_2.ply", "kind": "good"}, {"input": "scans/shifted.ply", "kind": "shifted"}]
BAD = {"scans/flipped.obj", "scans/swapped.ply", "scans/shifted.ply"}


@pytest.fixture(scope="module")
def fits_dir(tmp_path_factory, open_model):
    out = tmp_path_factory.mktemp("review") / "out"
    write_folder(out, SPECS, open_model)
    return out


def _uris(page: str) -> list[str]:
    return re.findall(r"src='data:image/png;base64,([A-Za-z0-9+/=]+)'", page)


def _decode(b64: str):
    from PIL import Image

    img = Image.open(io.BytesIO(base64.b64decode(b64)))
    img.load()
    return np.asarray(img.convert("RGB"))


def test_page_one_entry_per_row_worst_first(fits_dir):
    res = build_review(fits_dir, sheet_columns=3, sheet_count=4)
    rows = read_fits(fits_dir)["rows"]
    page = res["html"].read_text()
    assert res["order"] == review_order(rows)
    failed = [i for i, r in enumerate(rows) if r["status"] == "failed"]
    assert res["failed"] == failed == res["order"][: len(failed)]
    # one entry per fitted row, in the order; the failed rows listed with their errors, above the fits
    entries = [int(m) for m in re.findall(r"<div class='fit' data-row='(\d+)'", page)]
    assert entries == res["order"][len(failed):] and len(entries) == len(rows) - len(failed)
    for i in failed:
        assert f"<td>{rows[i]['input']}</td><td>{rows[i]['error']}</td>" in page
        assert page.index(rows[i]["error"]) < page.index("<div class='fit'")
    # real geometry: the flipped, swapped and shifted fits come before every good one
    names = [rows[i]["input"] for i in entries]
    assert set(names[: len(BAD)]) == BAD, names
    # every image decodes: the legend and one per fitted scan (front and left side, and the colour scale)
    uris = _uris(page)
    assert page.count("<img ") == len(uris) == 1 + len(entries)
    for b64 in uris[1:]:
        img = _decode(b64)
        assert img.shape[0] == 240 and img.shape[1] > 2 * 176
        assert (img < 200).any(axis=2).mean() > 0.05  # a body and points, not a blank panel
    # cm labelled, the row's numbers on the page
    assert "residual rms [cm]" in page and f"fixed scale 0 to {DISTANCE_SCALE_CM:g} cm" in page
    worst = rows[entries[0]]
    assert f"{worst['residual_rms_cm']:.2f}" in page
    # the contact sheet: the worst 4 fits, in 2 rows of 3
    assert res["sheet"] == entries[:4] and res["drawn"] == entries
    sheet = np.asarray(__import__("PIL.Image", fromlist=["Image"]).open(res["png"]).convert("RGB"))
    assert sheet.shape[0] > 2 * 240 and sheet.shape[1] >= 3 * 2 * 176
    assert "holds the worst 4 fits" in page
    assert not list(fits_dir.glob(".*.tmp"))


def test_limit_and_missing_review_files(fits_dir, tmp_path):
    out = tmp_path / "copy"
    shutil.copytree(fits_dir, out)
    rows = read_fits(out)["rows"]
    gone = next(i for i, r in enumerate(rows) if r["input"] == "scans/good_2.ply")
    (out / rows[gone]["output"] / "review.npz").unlink()
    res = build_review(out, limit=3)
    fitted = [i for i in res["order"] if rows[i]["status"] == "ok"]
    drawn_budget = fitted[:3]
    assert res["drawn"] == [i for i in drawn_budget if i != gone]
    assert all("limit" in res["problems"][i] for i in fitted[3:] if i != gone)
    page = res["html"].read_text()
    assert len(re.findall(r"<div class='fit' ", page)) == len(fitted)  # still one entry per row
    res = build_review(out)
    assert "review.npz: not found" in res["problems"][gone]
    assert gone not in res["drawn"] and len(res["drawn"]) == len(fitted) - 1


def test_read_fits_errors_name_the_file_and_field(tmp_path):
    with pytest.raises(FileNotFoundError, match="fits.json"):
        read_fits(tmp_path)
    (tmp_path / "fits.json").write_text(json.dumps({"schema": 1, "rows": [{"input": "a"}]}))
    with pytest.raises(ValueError, match=r"fits.json: rows\[0\] has no field 'status'"):
        read_fits(tmp_path)
    (tmp_path / "fits.json").write_text(json.dumps({"schema": 1}))
    with pytest.raises(ValueError, match="field 'rows'"):
        build_review(tmp_path)


def test_distance_colors_fixed_scale():
    import matplotlib

    c = distance_colors(np.array([0.0, DISTANCE_SCALE_CM / 100, 1.0, np.nan]))
    turbo = matplotlib.colormaps["turbo"]
    assert np.abs(c[0].astype(int) - np.array(turbo(0.0)[:3]) * 255).max() <= 1
    assert (c[1] == c[2]).all() and (c[2] == c[3]).all()  # 10 cm and beyond: one colour; NaN: the far colour
    assert c[0, 2] > c[0, 0] and c[1, 0] > c[1, 2]  # blue near, red far


def test_views_hide_points_behind_the_body_and_follow_its_frame(open_model):
    from review_fixtures import posed_body

    faces = np.asarray(open_model.faces, np.int64)
    from scipy.spatial.transform import Rotation

    for z_up in (False, True):
        params, v = posed_body(open_model, 5, z_up=z_up)
        go = params.global_orient.reshape(3).double().numpy()
        R = Rotation.from_rotvec(go).as_matrix()
        # points 30 cm behind the body's back, inside its silhouette from the front
        behind = v[::7] - 0.30 * R[:, 2]
        dist = np.full(len(behind), 0.30)
        front, left = fit_views(behind, dist, v, faces, go)
        red = distance_colors(np.array([1.0]))[0]
        is_red = (np.abs(front.astype(int) - red).sum(2) < 10)
        is_red_left = (np.abs(left.astype(int) - red).sum(2) < 10)
        assert is_red_left.sum() > 200  # beside the body, seen from its left
        body = (front < 250).any(2) & ~is_red
        assert is_red[body].mean() < 0.01  # hidden behind the body from the front
        # the views are in the body's frame: upright (taller than wide) from its left, also for a Z-up scan
        ys, xs = np.nonzero((left < 250).any(2) & ~is_red_left)
        assert np.ptp(ys) > 1.8 * np.ptp(xs), (z_up, np.ptp(ys), np.ptp(xs))


# ----------------------------------------------------------------------------- Chromium and speed
def _chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        if shutil.which(name):
            return shutil.which(name)
    script = Path(__file__).resolve().parents[1] / "scripts" / "system_libs.sh"
    subprocess.run(["bash", str(script), "chromium"], check=False, timeout=900)  # as the test target does
    return shutil.which("chromium")


@pytest.mark.slow
def test_review_page_renders_in_headless_chromium(fits_dir, tmp_path):
    """Every image loaded, the entries in the browser are the worst first by review_order, and the inline
    script re-sorts them by one measure offline."""
    from PIL import Image

    browser = _chromium()
    if browser is None:
        pytest.skip("chromium is not installed and could not be installed (needs root and apt-get)")
    res = build_review(fits_dir)
    rows = read_fits(fits_dir)["rows"]
    page = res["html"].read_text()
    probe_js = ("<script>window.addEventListener('load',()=>{const im=[...document.images];"
                "const ok=im.filter(i=>i.complete&&i.naturalWidth>0).length;"
                "const ids=()=>[...document.querySelectorAll('#fits .fit')].map(e=>e.dataset.row).join(',');"
                "const first=ids();sortFits('far');const far=ids();sortFits('combined');"
                "document.body.insertAdjacentHTML('afterbegin','<pre id=probe>IMAGES '+ok+'/'+im.length+"
                "' ORDER '+first+' FAR '+far+' BACK '+ids()+'</pre>');});</script>")
    probe = fits_dir / "probe.html"
    probe.write_text(page.replace("</body>", probe_js + "</body>"))
    base = [browser, "--headless", "--no-sandbox", "--disable-gpu", "--allow-file-access-from-files",
            "--virtual-time-budget=5000"]
    dom = subprocess.run([*base, "--dump-dom", probe.as_uri()], capture_output=True, text=True, timeout=120).stdout
    probe.unlink()
    m = re.search(r"IMAGES (\d+)/(\d+) ORDER ([\d,]*) FAR ([\d,]*) BACK ([\d,]*)", dom)
    assert m, dom[:300]
    n_img = page.count("<img ")
    assert int(m[1]) == int(m[2]) == n_img >= 6
    fitted = [i for i in review_order(rows) if rows[i]["status"] == "ok"]
    assert [int(x) for x in m[3].split(",")] == fitted  # the first rows are the worst by the stated order
    far = [int(x) for x in m[4].split(",")]
    assert [rows[i]["cloud_far_share"] for i in far] == sorted((rows[i]["cloud_far_share"] for i in fitted), reverse=True)
    assert [int(x) for x in m[5].split(",")] == fitted
    shot = tmp_path / "shot.png"
    subprocess.run([*base, f"--screenshot={shot}", "--window-size=1300,1600", res["html"].as_uri()], capture_output=True,
                   timeout=120, check=True)
    img = np.asarray(Image.open(shot).convert("L"), dtype=np.float64)
    assert img.std() > 20 and (img < 128).mean() > 0.01  # text, tables and views, not a blank page


@pytest.mark.slow
def test_review_of_200_fits_is_fast(open_model, tmp_path):
    """200 fits (20 distinct ones, each copied ten times, 4,096 review points each) in well under a minute."""
    out = tmp_path / "out"
    specs = [{"input": f"scans/s{k:02d}.ply", "kind": ("good", "good", "flipped", "swapped", "shifted")[k % 5]}
             for k in range(20)]
    fits = write_folder(out, specs, open_model, points=4096, exact=False)
    rows = []
    for c in range(10):
        for r in fits["rows"]:
            rel = f"copy{c}/{r['output']}"
            shutil.copytree(out / r["output"], out / rel)
            rows.append({**r, "input": f"copy{c}/{r['input']}", "output": rel,
                         "residual_rms_cm": r["residual_rms_cm"] + 0.001 * c})
    (out / "fits.json").write_text(json.dumps({**fits, "rows": rows}))
    t0 = time.perf_counter()
    res = build_review(out)
    seconds = time.perf_counter() - t0
    print(f"review of 200 fits: {seconds:.1f} s, page {res['html'].stat().st_size / 1e6:.1f} MB")
    assert len(res["drawn"]) == 200 and not res["problems"]
    assert seconds < 60, seconds


@pytest.mark.slow
def test_review_of_the_batch_commands_output(open_model, tmp_path):
    """The page of a real `omnifit fit scan DIR --out OUT` run: open-model scans, one of two people side by side
    (a fit that cannot explain half the cloud) and an unreadable file; the two people come first, the file is listed."""
    import torch
    import trimesh

    from omnifit.cli import main

    scans = tmp_path / "scans"
    scans.mkdir()
    faces = np.asarray(open_model.faces)

    def body(seed):
        rng = np.random.default_rng(seed)
        p = open_model.zero_params(1)
        p.betas = torch.as_tensor(rng.normal(0, 0.8, (1, p.betas.shape[1])), dtype=p.betas.dtype)
        p.body_pose = p.body_pose + torch.as_tensor(rng.normal(0, 0.08, p.body_pose.shape), dtype=p.body_pose.dtype)
        with torch.no_grad():
            return open_model(p).vertices[0].double().numpy()

    for k in range(3):
        trimesh.Trimesh(body(k), faces, process=False).export(scans / f"person_{k}.ply")
    a, b = body(7), body(8) + [0.7, 0.0, 0.0]
    trimesh.Trimesh(np.concatenate([a, b]), np.concatenate([faces, faces + len(a)]), process=False).export(
        scans / "two_people.ply")
    (scans / "broken.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 3\nend_header\n0 0")
    out = tmp_path / "out"
    main(["fit", "scan", str(scans), "--out", str(out), "--points", "3000"])
    res = build_review(out)
    rows = read_fits(out)["rows"]
    assert [Path(rows[i]["input"]).name for i in res["failed"]] == ["broken.ply"]
    fitted = [i for i in res["order"] if rows[i]["status"] == "ok"]
    assert Path(rows[fitted[0]]["input"]).name == "two_people.ply" and len(fitted) == 4
    assert res["drawn"] == fitted and not res["problems"]
    page = res["html"].read_text()
    assert [int(m) for m in re.findall(r"<div class='fit' data-row='(\d+)'", page)] == fitted
    assert "broken.ply: cannot read" in page
    for b64 in _uris(page):
        assert _decode(b64).size > 0
