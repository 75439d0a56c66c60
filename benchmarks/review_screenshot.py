"""A screenshot of a folder's review page (``OUT/review.html``) in headless Chromium, for the docs.

    python benchmarks/review_screenshot.py OUT [--shot docs/review.png] [--size 1300x1600] [--rebuild]

Builds the page first when it is missing, older than ``OUT/fits.json`` or ``--rebuild`` is given (and prints how long
that took for how many fits), checks in the browser that every image of the page loaded and that the entries are in
the page's order (:func:`omnifit_model.review.review_order`), then writes the top of the page (the window size) as
an optimised PNG. Chromium: ``chromium`` on the PATH (``make system-libs`` installs it).
"""

from __future__ import annotations

import argparse
import io
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

PROBE_JS = ("<script>window.addEventListener('load',()=>{const im=[...document.images];"
            "const ok=im.filter(i=>i.complete&&i.naturalWidth>0).length;"
            "const ids=[...document.querySelectorAll('#fits .fit')].map(e=>e.dataset.row).join(',');"
            "document.body.insertAdjacentHTML('afterbegin','<pre id=probe>IMAGES '+ok+'/'+im.length+' ORDER '+ids+'</pre>');"
            "});</script>")


def browser() -> str:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        if shutil.which(name):
            return shutil.which(name)
    raise SystemExit("chromium not found on the PATH (`make system-libs` installs it)")


def check_page(chrome: str, page: Path, rows: list[dict]) -> tuple[int, int]:
    """(images loaded, images on the page); exits when the entries are not in the page's order."""
    from omnifit_model.review import review_order

    with tempfile.TemporaryDirectory() as tmp:  # a probe copy; the images are data URIs, so it may live anywhere
        probe = Path(tmp) / "probe.html"
        probe.write_text(page.read_text().replace("</body>", PROBE_JS + "</body>"))
        dom = subprocess.run([chrome, "--headless", "--no-sandbox", "--disable-gpu", "--virtual-time-budget=20000",
                              "--dump-dom", probe.as_uri()], capture_output=True, text=True, timeout=600).stdout
    m = re.search(r"IMAGES (\d+)/(\d+) ORDER ([\d,]*)", dom)
    if not m:
        raise SystemExit(f"{page}: the browser did not finish the page")
    shown = [int(x) for x in m[3].split(",") if x]
    want = [i for i in review_order(rows) if rows[i].get("status") == "ok"]
    if shown != want:
        raise SystemExit(f"{page}: the entries are not in the review order (first shown {shown[:5]}, expected {want[:5]})")
    return int(m[1]), int(m[2])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("out", type=Path, help="the batch command's --out folder (fits.json, one folder per scan)")
    ap.add_argument("--shot", type=Path, default=Path("docs/review.png"), help="the screenshot to write")
    ap.add_argument("--size", default="1300x1600", help="browser window WIDTHxHEIGHT in pixels (the part shown)")
    ap.add_argument("--rebuild", action="store_true", help="rebuild review.html even when it is up to date")
    args = ap.parse_args(argv)
    from PIL import Image

    from omnifit_data.body.fileio import atomic_write
    from omnifit_model.review import build_review, read_fits

    rows = read_fits(args.out)["rows"]
    page = args.out / "review.html"
    if args.rebuild or not page.is_file() or page.stat().st_mtime < (args.out / "fits.json").stat().st_mtime:
        t0 = time.perf_counter()
        res = build_review(args.out, log=print)
        print(f"review: {len(res['drawn'])} fits drawn, {len(res['failed'])} failed rows, {len(rows)} rows in "
              f"{time.perf_counter() - t0:.1f} s; page {page.stat().st_size / 1e6:.1f} MB, contact sheet holds "
              f"{len(res['sheet'])} fits")
    chrome = browser()
    ok, total = check_page(chrome, page, rows)
    if ok != total:
        raise SystemExit(f"{page}: {total - ok} of {total} images did not load")
    w, h = (int(v) for v in args.size.lower().split("x"))
    with tempfile.TemporaryDirectory() as tmp:
        raw = Path(tmp) / "shot.png"
        subprocess.run([chrome, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
                        "--virtual-time-budget=20000", f"--screenshot={raw}", f"--window-size={w},{h}", page.resolve().as_uri()],
                       capture_output=True, timeout=600, check=True)
        img = Image.open(raw).convert("RGB")
        img.load()
    buf = io.BytesIO()
    img.quantize(256, method=Image.Quantize.MEDIANCUT).save(buf, format="PNG", optimize=True)
    with atomic_write(args.shot, "wb") as f:
        f.write(buf.getvalue())
    print(f"wrote {args.shot} ({img.width}x{img.height}, {len(buf.getvalue()) / 1e3:.0f} kB); {ok}/{total} images loaded")
    return 0


if __name__ == "__main__":
    sys.exit(main())
