"""The review page of a folder of fits: every scan with its fitted body, worst first, offline.

Reads the folder that ``omnifit fit scan A B DIR ... --out OUT`` writes (``fits.json`` and, per scan,
``review.npz``, ``body.obj`` and ``params.npz``) and writes beside them:

* ``OUT/review.html``: one self-contained page (every image a data URI, no script or font from the network).
  Failed rows first (input and error, no images); then one entry per fitted scan, worst first: the scan's cloud
  seen from the body's front and its left side with the fitted body drawn under it, each point coloured by its
  distance to the body on a fixed scale (:data:`DISTANCE_SCALE_CM`, labelled in cm), and the scan's summary row.
  Buttons re-sort the entries by one measure at a time (a small inline script; works offline).
* ``OUT/review.png``: a contact sheet of the worst fits in the same order (:func:`build_review` says how many).

**The order** (:func:`review_order`): failed rows first, in input order. Then every fitted scan by its mean rank
over three measures, each ranked descending (rank 1 = the largest value = the worst): the landmark residual rms
(``residual_rms_cm``), the share of review points farther than 5 cm from the body (``cloud_far_share``) and the
landmarks' median spread (``spread_median_cm``). Ties share their mean rank; a measure a row lacks (null, NaN)
is left out of that row's mean; a fitted row with none of the three comes right after the failed rows (nothing
says it is good). Equal means keep the input order.

The views use the fitted body's own frame (its root orientation from ``params.npz``): up is the body's up,
"front" looks at its face, "left" at its left side, whatever the scan's up axis was. The body is rendered by the
offscreen renderer (``omnifit_data.synth.render``); a cloud point is drawn when it is not hidden behind the body
(more than :data:`OCCLUSION_M` behind the body's nearest surface at its pixel).
"""

from __future__ import annotations

import base64
import html
import io
import json
import math
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from omnifit_model.batch import FAR_M

__all__ = ["MEASURES", "DISTANCE_SCALE_CM", "OCCLUSION_M", "review_order", "measure_ranks", "read_fits", "read_obj",
           "fit_views", "distance_colors", "colour_bar", "build_review"]

#: the three measures of the order: (row key, label with its unit); each ranks descending (larger = worse)
MEASURES: tuple[tuple[str, str], ...] = (
    ("residual_rms_cm", "residual rms [cm]"),
    ("cloud_far_share", f"cloud far share (> {FAR_M * 100:g} cm)"),
    ("spread_median_cm", "spread median [cm]"),
)
#: the distance colour scale: 0 cm (dark blue) to this many cm and beyond (dark red), matplotlib's turbo
DISTANCE_SCALE_CM = 10.0
#: a cloud point farther than this behind the body's nearest surface at its pixel is hidden
OCCLUSION_M = 0.015
#: one view's size in pixels (height, width)
PANEL = (240, 176)
VIEW_TITLES = ("front", "left")
ORDER_TEXT = ("Order: failed rows first; then each fitted scan by the mean of its three ranks (each measure ranked "
              "descending, rank 1 = worst): residual rms [cm], cloud far share (share of review points farther than "
              f"{FAR_M * 100:g} cm from the body), spread median [cm]. Ties share their mean rank; a missing measure is left out of "
              "the mean; a fit with no measure at all comes right after the failed rows; equal means keep the input order.")


# ----------------------------------------------------------------------------- the order
def _value(row: dict, key: str) -> float | None:
    v = row.get(key)
    if v is None or isinstance(v, bool):
        return None
    try:
        v = float(v)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def _is_failed(row: dict) -> bool:
    return row.get("status") != "ok"


def measure_ranks(rows: Sequence[dict]) -> dict[str, list[float | None]]:
    """Per measure of :data:`MEASURES`: each row's rank among the fitted rows that have the measure (1 = largest
    value = worst; ties share their mean rank); None for failed rows and rows without the measure."""
    out: dict[str, list[float | None]] = {}
    for key, _ in MEASURES:
        ranks: list[float | None] = [None] * len(rows)
        have = [(i, v) for i, r in enumerate(rows) if not _is_failed(r) and (v := _value(r, key)) is not None]
        have.sort(key=lambda iv: -iv[1])
        k = 0
        while k < len(have):  # a run of equal values shares the mean of its positions
            j = k
            while j + 1 < len(have) and have[j + 1][1] == have[k][1]:
                j += 1
            for i, _ in have[k : j + 1]:
                ranks[i] = (k + j) / 2 + 1
            k = j + 1
        out[key] = ranks
    return out


def combined_ranks(rows: Sequence[dict]) -> list[float | None]:
    """Each row's mean rank over the measures it has (None: failed, or no measure at all)."""
    per = measure_ranks(rows)
    out: list[float | None] = []
    for i in range(len(rows)):
        got = [per[key][i] for key, _ in MEASURES if per[key][i] is not None]
        out.append(sum(got) / len(got) if got else None)
    return out


def review_order(rows: Sequence[dict]) -> list[int]:
    """The indices of ``rows`` (``fits.json`` rows), worst first, by the order in the module doc.

    Args:
        rows: dicts with at least ``status`` and the keys of :data:`MEASURES` (null allowed).
    Returns:
        a permutation of ``range(len(rows))``.
    """
    mean = combined_ranks(rows)
    failed = [i for i, r in enumerate(rows) if _is_failed(r)]
    unmeasured = [i for i, r in enumerate(rows) if not _is_failed(r) and mean[i] is None]
    measured = sorted((i for i in range(len(rows)) if mean[i] is not None), key=lambda i: (mean[i], i))
    return failed + unmeasured + measured


# ----------------------------------------------------------------------------- reading
def read_fits(out_dir: str | os.PathLike) -> dict[str, Any]:
    """``OUT/fits.json``, checked: a dict with ``rows`` (a list of dicts, each with ``input`` and ``status``)."""
    path = Path(out_dir) / "fits.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: not found (the folder that `omnifit fit scan ... --out OUT` writes)")
    try:
        data = json.loads(path.read_text())
    except (ValueError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: not JSON ({e})") from e
    if not isinstance(data, dict) or not isinstance(data.get("rows"), list):
        raise ValueError(f"{path}: field 'rows' is missing or not a list")
    if data.get("schema", 1) != 1:
        raise ValueError(f"{path}: field 'schema' is {data.get('schema')!r}; this reader knows schema 1")
    for k, r in enumerate(data["rows"]):
        if not isinstance(r, dict):
            raise ValueError(f"{path}: rows[{k}] is not an object")
        for key in ("input", "status"):
            if key not in r:
                raise ValueError(f"{path}: rows[{k}] has no field '{key}'")
    return data


_FACES: dict[tuple[int, str], np.ndarray] = {}  # face blocks already parsed (every fit of one body model shares one)


def read_obj(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """(vertices [V,3] float64, triangles [F,3] int64) of an OBJ. The plain files the fit writes (comments, ``v x y z``
    lines, then ``f a b c`` lines) are parsed directly, their face block once per process (about 10x faster than
    trimesh); anything else (normals, texture coordinates, polygons) goes through trimesh."""
    import hashlib

    path = Path(path)
    text = path.read_text()
    cut = text.find("\nf ")
    head, tail = (text[:cut + 1], text[cut:].rstrip()) if cut >= 0 else (text, "")
    start = 0 if head.startswith("v ") else head.find("\nv ") + 1  # the first vertex line (0: none, or the first)
    prefix, block = head[:start], head[start:]
    rows = block.count("\nv ") + block.startswith("v ")
    try:
        # plain: comment lines, then only "v " lines, then only "f " lines (blank lines at the end allowed)
        plain = (rows > 0 and block.count("\n") == rows and "#" not in block and "/" not in tail
                 and tail.count("\n") == tail.count("\nf ")
                 and all(not line.strip() or line.startswith("#") for line in prefix.splitlines()))
        if not plain:
            raise ValueError
        v = np.fromstring(block.replace("v ", " "), dtype=np.float64, sep=" ").reshape(rows, 3)
        key = (len(tail), hashlib.sha1(tail.encode()).hexdigest())
        f = _FACES.get(key)
        if f is None:
            f = np.fromstring(tail.replace("f ", " "), dtype=np.int64, sep=" ")
            f = f.reshape(tail.count("\nf "), 3) - 1
            _FACES.clear()  # one model at a time: memory stays flat
            _FACES[key] = f
    except ValueError:
        import trimesh

        mesh = trimesh.load(path, process=False, force="mesh")
        v, f = np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64)
    if len(f) and (f.min() < 0 or f.max() >= len(v)):
        raise ValueError(f"{path}: a face refers to a vertex that does not exist")
    return v, f


def _read_review(folder: Path) -> dict[str, np.ndarray]:
    """The arrays a fit's views need; ValueError (one line, naming the file and the field) when one is missing."""
    rp = folder / "review.npz"
    if not rp.is_file():
        raise ValueError(f"{rp}: not found")
    try:
        with np.load(rp, allow_pickle=False) as z:
            pts = np.asarray(z["points"], np.float64)
            dist = np.asarray(z["distance"], np.float64)
    except KeyError as e:
        raise ValueError(f"{rp}: field {e} is missing") from e
    except Exception as e:  # a damaged or foreign file
        raise ValueError(f"{rp}: cannot read as .npz ({e})") from e
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"{rp}: field 'points' has shape {list(pts.shape)}, expected [N, 3]")
    if dist.shape != (len(pts),):
        raise ValueError(f"{rp}: field 'distance' has shape {list(dist.shape)}, expected [{len(pts)}]")
    bodies = sorted(folder.glob("body*.obj"))
    obj = folder / "body.obj" if (folder / "body.obj").is_file() else (bodies[0] if bodies else folder / "body.obj")
    if not obj.is_file():
        raise ValueError(f"{obj}: not found")
    verts, faces = read_obj(obj)
    orient = np.zeros(3)
    pp = folder / "params.npz"
    if pp.is_file():
        with np.load(pp, allow_pickle=False) as z:
            if "global_orient" in z.files:
                orient = np.asarray(z["global_orient"], np.float64).reshape(-1)[:3]
    return {"points": pts, "distance": dist, "vertices": verts, "faces": faces, "global_orient": orient}


# ----------------------------------------------------------------------------- drawing
def distance_colors(distance_m: np.ndarray) -> np.ndarray:
    """[N,3] uint8 colours of distances (metres) on the fixed scale: 0 -> dark blue, DISTANCE_SCALE_CM+ -> dark red."""
    import matplotlib

    t = np.clip(np.asarray(distance_m, np.float64) * 100.0 / DISTANCE_SCALE_CM, 0.0, 1.0)
    t = np.where(np.isfinite(t), t, 1.0)
    return (matplotlib.colormaps["turbo"](t)[:, :3] * 255).astype(np.uint8)


def colour_bar(height: int = 200, width: int = 46, horizontal: bool = False) -> np.ndarray:
    """HxWx3 uint8: the distance scale with its labels (0, half, full scale "+ cm")."""
    from PIL import Image, ImageDraw

    if horizontal:
        img = Image.new("RGB", (width, height), (255, 255, 255))
        strip = distance_colors(np.linspace(0, DISTANCE_SCALE_CM / 100, width - 60))
        bar = np.repeat(strip[None], max(height - 14, 4), axis=0)
        img.paste(Image.fromarray(bar), (4, 0))
        d = ImageDraw.Draw(img)
        for frac, label in ((0.0, "0"), (0.5, f"{DISTANCE_SCALE_CM / 2:g}"), (1.0, f"{DISTANCE_SCALE_CM:g}+ cm")):
            d.text((4 + int(frac * (width - 61)) - (0 if frac == 0 else 6), height - 12), label, fill=(0, 0, 0))
        return np.asarray(img)
    img = Image.new("RGB", (width, height), (255, 255, 255))
    top, bottom = 14, height - 8
    strip = distance_colors(np.linspace(DISTANCE_SCALE_CM / 100, 0, bottom - top))
    img.paste(Image.fromarray(np.repeat(strip[:, None], 10, axis=1)), (3, top))
    d = ImageDraw.Draw(img)
    d.text((2, 1), "cm", fill=(0, 0, 0))
    for frac, label in ((0.0, f"{DISTANCE_SCALE_CM:g}+"), (0.5, f"{DISTANCE_SCALE_CM / 2:g}"), (1.0, "0")):
        d.text((16, top + int(frac * (bottom - top - 1)) - 5), label, fill=(0, 0, 0))
    return np.asarray(img)


def _rotation(rotvec: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(np.asarray(rotvec, np.float64).reshape(3)).as_matrix()


def _camera(frame_points: np.ndarray, robust_points: np.ndarray, back: np.ndarray, up: np.ndarray,
            size: tuple[int, int]) -> dict:
    """An orthographic camera (``omnifit_data.synth.render``'s dict) looking along ``-back`` with image-up ``up``,
    framing all of ``frame_points`` and the central 98 % (per axis) of ``robust_points``."""
    from omnifit_data.synth import render as rd

    H, W = size
    cam = {"center": [0.0, 0.0, 0.0], "half_extent": 1.0, "direction": np.asarray(back, np.float64).tolist(),
           "up": np.asarray(up, np.float64).tolist(), "resolution": [int(H), int(W)]}
    B = rd.camera_basis(cam)
    a = np.asarray(frame_points, np.float64) @ B[:2].T
    lo, hi = a.min(0), a.max(0)
    if len(robust_points):
        b = np.asarray(robust_points, np.float64) @ B[:2].T
        lo, hi = np.minimum(lo, np.percentile(b, 1, axis=0)), np.maximum(hi, np.percentile(b, 99, axis=0))
    mid = (lo + hi) / 2
    depth_mid = float(np.mean(np.asarray(frame_points, np.float64) @ B[2]))
    half = max((hi[1] - lo[1]) / 2, (hi[0] - lo[0]) / 2 * H / W, 1e-3) * 1.04
    cam["center"] = (mid[0] * B[0] + mid[1] * B[1] + depth_mid * B[2]).tolist()
    cam["half_extent"] = float(half)
    cam["direction"] = B[2].tolist()
    cam["up"] = B[1].tolist()
    return cam


def _view(vertices, faces, points, colors, cam, normals=None) -> np.ndarray:
    """One HxWx3 panel: the body rendered light grey, the cloud's points on it (hidden ones left out)."""
    from scipy import ndimage

    from omnifit_data.synth import render as rd

    H, W = cam["resolution"]
    img, mask = rd.render_mesh(vertices, faces, None, cam, vertex_normals=normals)
    img = img.copy()
    img[~mask] = 255
    # the body's nearest depth per pixel (towards the camera), from its vertices, holes closed by a 3x3 maximum
    uv, dep = rd.project(vertices, cam, return_depth=True)
    ij = np.floor(uv).astype(np.int64)
    ok = (ij[:, 0] >= 0) & (ij[:, 0] < W) & (ij[:, 1] >= 0) & (ij[:, 1] < H)
    zb = np.full((H, W), -np.inf)
    np.maximum.at(zb, (ij[ok, 1], ij[ok, 0]), dep[ok])
    zb = ndimage.maximum_filter(zb, size=3)
    uvp, dp = rd.project(points, cam, return_depth=True)
    pij = np.floor(uvp).astype(np.int64)
    inside = (pij[:, 0] >= 0) & (pij[:, 0] < W) & (pij[:, 1] >= 0) & (pij[:, 1] < H)
    x, y = pij[inside, 0], pij[inside, 1]
    d, c = dp[inside], colors[inside]
    seen = ~mask[y, x] | (d >= zb[y, x] - OCCLUSION_M)
    order = np.argsort(d[seen], kind="stable")  # far first: nearer points overwrite
    img[y[seen][order], x[seen][order]] = c[seen][order]
    return img


def fit_views(points: np.ndarray, distance_m: np.ndarray, vertices: np.ndarray, faces: np.ndarray,
              global_orient: np.ndarray | None = None, size: tuple[int, int] = PANEL) -> list[np.ndarray]:
    """The front and left views of one fit (see the module doc), each ``size`` (H, W) x 3 uint8.

    Args:
        points: [N,3] the review cloud, metres, the body's frame; distance_m: [N] each point's distance to the body.
        vertices: [V,3] the fitted body, metres; faces: [F,3].
        global_orient: [3] the body's root orientation (axis-angle); None: the world's Y up, +Z front.
    """
    R = np.eye(3) if global_orient is None else _rotation(global_orient)
    up, front = R[:, 1], R[:, 2]
    left = R[:, 0]  # the body's left (+X of its own frame)
    colors = distance_colors(distance_m)
    pts = np.asarray(points, np.float64)
    from omnifit_data.body.geometry import vertex_normals

    normals = vertex_normals(np.asarray(vertices, np.float32), np.asarray(faces, np.int64))
    return [_view(vertices, faces, pts, colors, _camera(vertices, pts, back, up, size), normals) for back in (front, left)]


def _fit_image(views: list[np.ndarray], bar: np.ndarray) -> np.ndarray:
    H = views[0].shape[0]
    gap = np.full((H, 2, 3), 235, np.uint8)
    return np.concatenate([views[0], gap, views[1], bar[:H]], axis=1)


def _png(img: np.ndarray, colours: int | None = 128) -> bytes:
    """PNG bytes; ``colours``: an adaptive palette of that many colours (a third of the bytes of full RGB, the views
    look the same), None: full RGB."""
    from PIL import Image

    im = Image.fromarray(img)
    if colours:
        im = im.quantize(colours, method=Image.Quantize.FASTOCTREE)
    buf = io.BytesIO()
    im.save(buf, format="PNG", compress_level=3)
    return buf.getvalue()


def _uri(png: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(png).decode()


# ----------------------------------------------------------------------------- the page
def _fmt(v: Any, digits: int = 2) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.{digits}f}" if math.isfinite(v) else str(v)
    if isinstance(v, list):
        return "; ".join(str(x) for x in v) or "none"
    return str(v)


#: the summary row's fields on the page: (key, label with unit, digits)
ROW_FIELDS: tuple[tuple[str, str, int], ...] = (
    ("residual_rms_cm", "residual rms [cm]", 2), ("residual_median_cm", "residual median [cm]", 2),
    ("cloud_far_share", f"cloud far share (> {FAR_M * 100:g} cm)", 3), ("cloud_distance_median_cm", "cloud distance median [cm]", 2),
    ("spread_median_cm", "spread median [cm]", 2), ("units", "units", 0), ("extent_m", "extent (diagonal) [m]", 3),
    ("points", "points", 0), ("points_from", "points from", 0), ("retried", "retried", 0), ("refined", "refined", 0),
    ("implausible", "implausible", 0), ("seconds", "seconds [s]", 2), ("reused", "reused", 0),
)

_CSS = """body{font-family:system-ui,Arial,sans-serif;margin:20px;color:#222}h1{margin:0 0 6px}
.note{color:#555;font-size:13px;max-width:1100px}table{border-collapse:collapse;font-size:12px}
th,td{border:1px solid #ccc;padding:2px 6px;text-align:left;vertical-align:top}th{background:#eef;font-weight:600}
.failed td{background:#fdeaea}.fit{display:flex;gap:14px;align-items:flex-start;border-top:1px solid #ddd;padding:8px 0}
.fit td.long{max-width:520px;word-break:break-all}.fit h3{margin:0 0 4px;font-size:14px;word-break:break-all}.fit .bad{color:#b00}.fit img{image-rendering:pixelated}
.sort button{margin:0 4px 0 0;padding:3px 8px}.sort button.on{background:#335;color:#fff}
.legend{display:flex;gap:10px;align-items:center;margin:8px 0}"""

_JS = """<script>
(function(){
  const box=document.getElementById('fits');
  const keys={combined:['rank',1],rms:['rms',-1],far:['far',-1],spread:['spread',-1],input:['input',1]};
  function val(el,k){const v=el.dataset[k];if(k==='input')return v;return v===''?null:parseFloat(v);}
  window.sortFits=function(name){
    const [k,dir]=keys[name];
    const items=[...box.children];
    items.sort((a,b)=>{const x=val(a,k),y=val(b,k);
      if(x===y)return (+a.dataset.order)-(+b.dataset.order);
      if(x===null)return 1;if(y===null)return -1;
      if(k==='input')return x<y?-1:1;
      return dir*(x-y);});
    items.forEach(e=>box.appendChild(e));
    document.querySelectorAll('.sort button').forEach(b=>b.classList.toggle('on',b.dataset.key===name));
    document.body.dataset.sorted=name;
  };
})();
</script>"""


def _data(v: Any) -> str:
    f = None if isinstance(v, bool) else v
    return "" if f is None or not isinstance(f, (int, float)) or not math.isfinite(float(f)) else repr(float(f))


def _display_names(rows: Sequence[dict]) -> tuple[list[str], str]:
    """(each row's input relative to the inputs' common folder, that folder; "" when there is none)."""
    inputs = [str(r.get("input", "")) for r in rows]
    try:
        root = os.path.commonpath([os.path.dirname(x) for x in inputs]) if len(inputs) > 1 else os.path.dirname(inputs[0])
    except (ValueError, IndexError):  # absolute and relative inputs mixed, or no rows
        return inputs, ""
    if not root:
        return inputs, ""
    return [os.path.relpath(x, root) for x in inputs], root


def _entry(i: int, pos: int, row: dict, name: str, rank: float | None, img_uri: str | None, note: str | None) -> str:
    from urllib.parse import quote

    name = html.escape(name)
    out = str(row.get("output", ""))
    flags = "<span class='bad'> · implausible</span>" if row.get("implausible") else ""
    head = (f"<h3>#{pos + 1} {name}{flags}</h3><div class='note'>combined rank {_fmt(rank, 1)} · output "
            f"<a href='{html.escape(quote(out))}/summary.json'>{html.escape(out)}/</a></div>")
    long = ("input", "warnings", "input_sha256")
    pairs = [f"<th>{html.escape(label)}</th><td>{html.escape(_fmt(row.get(key), digits))}</td>"
             for key, label, digits in ROW_FIELDS if key not in long]
    cells = "".join(f"<tr>{''.join(pairs[k : k + 2])}</tr>" for k in range(0, len(pairs), 2))
    warnings = row.get("warnings") or []
    texts = {"input": html.escape(str(row.get("input", ""))), "input_sha256": html.escape(_fmt(row.get("input_sha256"))),
             "warnings": "<br>".join(html.escape(str(w)) for w in warnings) if isinstance(warnings, list) and warnings
             else html.escape(_fmt(warnings) if warnings else "none")}
    for key, label in (("input", "input"), ("warnings", "warnings"), ("input_sha256", "input sha256")):
        cells += f"<tr><th>{label}</th><td colspan='3' class='long'>{texts[key]}</td></tr>"
    pic = (f"<img alt='front and left views of {name}' src='{img_uri}'>" if img_uri
           else f"<div class='note' style='width:360px'>{html.escape(note or 'no views')}</div>")
    attrs = (f"data-row='{i}' data-order='{pos}' data-rank='{_data(rank)}' data-rms='{_data(row.get('residual_rms_cm'))}' "
             f"data-far='{_data(row.get('cloud_far_share'))}' data-spread='{_data(row.get('spread_median_cm'))}' "
             f"data-input='{name}'")
    return f"<div class='fit' {attrs}>{pic}<div>{head}<table>{cells}</table></div></div>"


def _sheet(tiles: list[tuple[str, np.ndarray]], columns: int, title: str) -> bytes:
    """PNG: the tiles (label, image) in a grid, ``columns`` wide, under a title line and the colour scale."""
    from PIL import Image, ImageDraw

    th, tw = tiles[0][1].shape[:2]
    label_h, head_h = 26, 34
    cols = max(1, min(columns, len(tiles)))
    rows = math.ceil(len(tiles) / cols)
    W = max(cols * (tw + 6), 480)
    sheet = Image.new("RGB", (W, head_h + rows * (th + label_h)), (255, 255, 255))
    d = ImageDraw.Draw(sheet)
    d.text((4, 3), title, fill=(0, 0, 0))
    bar = colour_bar(height=16, width=260, horizontal=True)
    sheet.paste(Image.fromarray(bar), (4, 16))
    d.text((270, 18), "distance from each cloud point to the fitted body", fill=(60, 60, 60))
    for k, (label, img) in enumerate(tiles):
        r, c = divmod(k, cols)
        x, y = c * (tw + 6), head_h + r * (th + label_h)
        for j, line in enumerate(label.split("\n")[:2]):
            d.text((x + 3, y + 1 + 12 * j), line, fill=(0, 0, 0))
        sheet.paste(Image.fromarray(img), (x, y + label_h))
    buf = io.BytesIO()
    sheet.save(buf, format="PNG")
    return buf.getvalue()


def _short(text: str, n: int) -> str:
    return text if len(text) <= n else "…" + text[-(n - 1):]


def build_review(out_dir: str | os.PathLike, *, sheet_columns: int = 6, sheet_count: int = 24, limit: int | None = None,
                 log=None) -> dict[str, Any]:
    """Write ``OUT/review.html`` and ``OUT/review.png`` (atomically) for the fits in ``out_dir``.

    Args:
        out_dir: the batch command's ``--out`` folder (``fits.json`` and one folder per scan).
        sheet_columns: fits per row of the contact sheet.
        sheet_count: how many fits the contact sheet holds (the worst, in the page's order; fewer when fewer fitted).
        limit: draw views for at most this many fits (the worst); every row still gets its entry. None: all.
        log: optional callable taking one line of progress.
    Returns:
        {"html": path, "png": path, "order": row indices worst first (:func:`review_order`), "failed": the failed
        rows' indices, "drawn": row indices with views, "sheet": row indices on the contact sheet, "problems":
        {row index: why it has no views}, "seconds": wall time}.
    """
    from omnifit_data.body.fileio import atomic_write

    if sheet_columns < 1 or sheet_count < 0 or (limit is not None and limit < 0):
        raise ValueError(f"sheet_columns must be >= 1, sheet_count and limit >= 0; got {sheet_columns}, {sheet_count}, {limit}")
    t0 = time.perf_counter()
    out = Path(out_dir)
    data = read_fits(out)
    rows: list[dict] = data["rows"]
    order = review_order(rows)
    ranks = combined_ranks(rows)
    failed = [i for i in order if _is_failed(rows[i])]
    fitted = [i for i in order if not _is_failed(rows[i])]
    budget = len(fitted) if limit is None else limit
    bar = colour_bar(height=PANEL[0])
    images: dict[int, bytes] = {}
    views_of: dict[int, np.ndarray] = {}
    problems: dict[int, str] = {}
    for k, i in enumerate(fitted):
        if k >= budget:
            problems[i] = f"views not drawn: the page draws the worst {budget} fits (limit)"
            continue
        try:
            arrays = _read_review(out / str(rows[i].get("output", "")))
            img = _fit_image(fit_views(arrays["points"], arrays["distance"], arrays["vertices"], arrays["faces"],
                                       arrays["global_orient"]), bar)
        except (ValueError, OSError) as e:
            problems[i] = f"no views: {e}"
            continue
        images[i] = _png(img)
        if len(views_of) < sheet_count:
            views_of[i] = img[:, : img.shape[1] - bar.shape[1]]  # the sheet has one colour scale, in its header
        if log is not None and (k + 1) % 50 == 0:
            log(f"review: {k + 1}/{min(budget, len(fitted))} fits drawn ({time.perf_counter() - t0:.1f} s)")
    sheet_ids = list(views_of)
    n_impl = sum(1 for r in rows if r.get("implausible"))
    names, root = _display_names(rows)
    now = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    body = [f"<h1>OmniFit review: {len(rows)} scans</h1>",
            f"<p class='note'>generated {now} from <code>{html.escape(str(out))}</code>; {len(fitted)} fitted, "
            f"{len(failed)} failed, {n_impl} implausible; options hash <code>{html.escape(str(data.get('options_hash', '–')))}</code>"
            f"{'; command <code>' + html.escape(str(data['command'])) + '</code>' if data.get('command') else ''}"
            f"{'; inputs under <code>' + html.escape(root) + '</code>' if root else ''}</p>",
            f"<p class='note'>{html.escape(ORDER_TEXT)}</p>",
            f"<p class='note'>The contact sheet <code>review.png</code> beside this page holds the worst {len(sheet_ids)} "
            f"fits in this order.</p>"]
    body.append("<div class='legend'><img alt='distance colour scale' src='"
                + _uri(_png(colour_bar(height=22, width=320, horizontal=True)))
                + f"'><span class='note'>colour: each cloud point's distance to the fitted body [cm], fixed scale 0 to "
                  f"{DISTANCE_SCALE_CM:g} cm (farther points are dark red). Views: the body's front and its left side, "
                  f"the fitted body in grey under the scan's points.</span></div>")
    body.append(f"<h2 id='failed'>Failed ({len(failed)})</h2>")
    if failed:
        body.append("<table><tr><th>input</th><th>error</th></tr>" + "".join(
            f"<tr class='failed' data-row='{i}'><td>{html.escape(str(rows[i].get('input', '')))}</td>"
            f"<td>{html.escape(str(rows[i].get('error', '')))}</td></tr>" for i in failed) + "</table>")
    else:
        body.append("<p class='note'>none</p>")
    body.append(f"<h2>Fits, worst first ({len(fitted)})</h2><div class='sort'>sort by: "
                "<button class='on' data-key='combined' onclick=\"sortFits('combined')\">combined order</button>"
                "<button data-key='rms' onclick=\"sortFits('rms')\">residual rms</button>"
                "<button data-key='far' onclick=\"sortFits('far')\">cloud far share</button>"
                "<button data-key='spread' onclick=\"sortFits('spread')\">spread median</button>"
                "<button data-key='input' onclick=\"sortFits('input')\">input name</button></div><div id='fits'>")
    for pos, i in enumerate(fitted):
        uri = _uri(images[i]) if i in images else None
        body.append(_entry(i, pos, rows[i], names[i], ranks[i], uri, problems.get(i)))
    body.append("</div>")
    page = (f"<!doctype html><html><head><meta charset='utf-8'><title>OmniFit review: {len(rows)} scans</title>"
            f"<style>{_CSS}</style></head><body data-sorted='combined'>{''.join(body)}{_JS}</body></html>")
    paths = {"html": out / "review.html", "png": out / "review.png"}
    with atomic_write(paths["html"], "w") as f:
        f.write(page)
    tiles = []
    for pos, i in enumerate(fitted):
        if i in views_of:
            r = rows[i]
            tiles.append((f"#{pos + 1} {_short(names[i], 44)}\nrms {_fmt(_value(r, 'residual_rms_cm'))} cm  "
                          f"far {_fmt(_value(r, 'cloud_far_share'), 3)}  spread {_fmt(_value(r, 'spread_median_cm'))} cm",
                          views_of[i]))
    if tiles:
        title = f"OmniFit review: the worst {len(tiles)} of {len(fitted)} fits ({len(failed)} failed, listed in review.html)"
        png = _sheet(tiles, sheet_columns, title)
    else:
        from PIL import Image, ImageDraw

        im = Image.new("RGB", (480, 40), (255, 255, 255))
        ImageDraw.Draw(im).text((4, 12), f"OmniFit review: no fit to draw ({len(failed)} failed)", fill=(0, 0, 0))
        buf = io.BytesIO()
        im.save(buf, format="PNG")
        png = buf.getvalue()
    with atomic_write(paths["png"], "wb") as f:
        f.write(png)
    return {**paths, "order": order, "failed": failed, "drawn": [i for i in fitted if i in images], "sheet": sheet_ids,
            "problems": problems, "seconds": time.perf_counter() - t0}
