"""Reports of the leaderboard: Markdown, one self-contained HTML page, JSON.

Layout (the same in all three):

1. **Measured here**: per split (named with its sha256, source, sample count, alignment), a table in
   the paper's layout (V2V and MPJPE for All / Hands / Head / Body, plus MPJPE-22, the
   outside-clothing share and seconds per sample), best of each column in bold and a Δ row: the
   best's relative improvement over the second best. Runs on a subset of the split (``--limit``, or fewer
   samples scored than the split has) are listed below it, marked with their sample count, never ranked. Then, in the HTML, per-region bar charts, the
   per-vertex error heat map of each method on the body (front and back, offscreen renderer) and a
   qualitative sheet of its best, median and worst samples (input cloud, fit, ground truth).
2. **Reported in the literature, real data**: the OmniFit paper's Tables 1 and 2 with their
   source, never ranked together with the measured rows.

The HTML embeds every image as a data URI (it opens offline).
"""

from __future__ import annotations

import base64
import html
import io
import json
import math
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from omnifit_eval.metrics import ALIGNMENTS, METRIC_LABELS, PART_ROOTS, REGION_RULE

__all__ = ["build_report", "leaderboard_table", "paper_table", "is_subset", "scope_label", "TABLE_COLUMNS"]

#: the measured table's columns: (metric key, header)
TABLE_COLUMNS: tuple[tuple[str, str], ...] = (
    ("v2v_all_cm", "V2V All"), ("v2v_hands_cm", "V2V Hands"), ("v2v_head_cm", "V2V Head"), ("v2v_body_cm", "V2V Body"),
    ("mpjpe_all_cm", "MPJPE All"), ("mpjpe_hands_cm", "MPJPE Hands"), ("mpjpe_head_cm", "MPJPE Head"),
    ("mpjpe_body_cm", "MPJPE Body"), ("mpjpe22_cm", "MPJPE-22"), ("outside_share", "outside clothing"),
)
_REGION_KEYS = ("all", "hands", "head", "body")
ALIGNMENT_TEXT = {
    "none": "none: the prediction as it is (what ETCH and OmniFit report)",
    "root": "root (AGORA-style): " + "; ".join(f"{k} on its {v}" for k, v in PART_ROOTS.items()),
    "procrustes": "procrustes: the best similarity transform of the predicted vertices onto the ground truth",
}
METRIC_TEXT = (
    "V2V [cm]: mean distance between predicted and ground-truth vertices (same topology), per sample, then over samples.",
    "MPJPE [cm]: mean distance over the 55 SMPL-X joints; MPJPE-22: the first 22 joints (pelvis to wrists), as ETCH.",
    "outside clothing [share]: predicted body vertices outside the clothed surface (winding number, more than 1 cm "
    "from it), a body inflated through the clothing is caught here.",
    f"Regions: {REGION_RULE}",
)


# -- tables -------------------------------------------------------------------------------------
def _mean(run: dict, key: str) -> float | None:
    s = (run.get("summary") or {}).get(key) or {}
    return s.get("mean")


def _rank_key(run: dict) -> float:
    for k in ("v2v_all_cm", "mpjpe22_cm", "mpjpe_all_cm"):
        v = _mean(run, k)
        if v is not None:
            return v
    return math.inf


def is_subset(run: dict) -> bool:
    """A run that scored fewer samples than its split has (``--limit``, ...): shown, never ranked."""
    return run.get("scope", "full") == "subset"


def scope_label(run: dict) -> str:
    """"full", or "subset n/N" (N: the split's size, "?" where a schema-1 row did not record it)."""
    if not is_subset(run):
        return "full"
    return f"subset {run.get('num_samples')}/{run.get('split_samples') or '?'}"


def paper_table(runs: list[dict], ranked: bool = True) -> dict[str, Any]:
    """The measured table of one split: rows ranked by V2V All (MPJPE-22 where there are no vertices).

    ``ranked=False`` (the subset runs): the same rows with their scope in the method cell, no best, no Δ.

    Returns:
        {"columns": [(key, header)], "rows": [{"method", "values": {key: float|None}, "best": {key: bool},
        "seconds": float|None, "scope"}], "delta": {key: percent|None}, "delta_against": (best, second) per key,
        "ranked": bool}.
    """
    runs = sorted(runs, key=_rank_key)
    cols = [c for c in TABLE_COLUMNS if any(_mean(r, c[0]) is not None for r in runs)]
    rows = [{"method": r["method"] if ranked else f"{r['method']} ({scope_label(r)})", "scope": scope_label(r),
             "values": {k: _mean(r, k) for k, _ in cols}, "seconds": r.get("seconds_per_sample"), "best": {}} for r in runs]
    delta, against = {}, {}
    if not ranked:
        return {"columns": cols, "rows": rows, "delta": {k: None for k, _ in cols}, "delta_against": {}, "ranked": False}
    for k, _ in cols:
        vals = sorted((v, i) for i, row in enumerate(rows) if (v := row["values"][k]) is not None)
        if vals:
            rows[vals[0][1]]["best"][k] = True
        if len(vals) >= 2 and vals[1][0] > 0:
            delta[k] = 100.0 * (vals[1][0] - vals[0][0]) / vals[1][0]
            against[k] = (rows[vals[0][1]]["method"], rows[vals[1][1]]["method"])
        else:
            delta[k] = None
    return {"columns": cols, "rows": rows, "delta": delta, "delta_against": against, "ranked": True}


def _cell(key: str, v: float | None) -> str:
    if v is None:
        return "–"
    return f"{100 * v:.1f} %" if key == "outside_share" else f"{v:.3f}"


def _pct(v: float | None) -> str:
    return "–" if v is None else f"{v:.1f} %"


def leaderboard_table(runs: list[dict]) -> str:
    """A plain-text table of runs (``omnifit leaderboard show``); metrics in cm."""
    head = ["split", "method", "alignment", "scope", "V2V [cm]", "MPJPE [cm]", "MPJPE-22 [cm]", "outside", "s/sample",
            "n", "commit", "created"]
    body = []
    for r in sorted(runs, key=lambda r: (r["split"], r["alignment"], is_subset(r), _rank_key(r))):
        body.append([r["split"], r["method"], r["alignment"], scope_label(r), _cell("v", _mean(r, "v2v_all_cm")),
                     _cell("m", _mean(r, "mpjpe_all_cm")), _cell("m", _mean(r, "mpjpe22_cm")),
                     _cell("outside_share", _mean(r, "outside_share")),
                     "–" if r.get("seconds_per_sample") is None else f"{r['seconds_per_sample']:.2f}",
                     str(r.get("num_samples")), str(r.get("git_commit")), str(r.get("created"))])
    w = [max(len(x) for x in col) for col in zip(head, *body)]
    line = lambda cells: "  ".join(c.ljust(n) for c, n in zip(cells, w)).rstrip()  # noqa: E731
    return "\n".join([line(head), line(["-" * n for n in w])] + [line(b) for b in body])


def _md_table(t: dict) -> str:
    cols = t["columns"]
    head = "| Method | " + " | ".join(f"{h} {'[share]' if k == 'outside_share' else '[cm]'}" for k, h in cols) + " | s / sample |"
    sep = "|" + "---|" * (len(cols) + 2)
    lines = [head, sep]
    for row in t["rows"]:
        cells = [(f"**{_cell(k, row['values'][k])}**" if row["best"].get(k) else _cell(k, row["values"][k])) for k, _ in cols]
        sec = "–" if row["seconds"] is None else f"{row['seconds']:.3f}"
        lines.append(f"| {row['method']} | " + " | ".join(cells) + f" | {sec} |")
    if t.get("ranked", True):
        lines.append("| Δ (best vs second) | " + " | ".join(_pct(t["delta"][k]) for k, _ in cols) + " | |")
    return "\n".join(lines)


def _reported_tables() -> tuple[list[str], list[list[str]], list[str], list[list[str]]]:
    from omnifit_eval.methods.reported import REPORTED

    keys = [f"{a}_{r}_cm" for a in ("v2v", "mpjpe") for r in _REGION_KEYS]
    t1 = {}
    for r in REPORTED:
        if r["table"] == "1":
            t1.setdefault(r["method"], {})[r["dataset"]] = r["metrics"]
    head1 = ["Method"] + [f"{ds} {k.split('_')[0].upper()} {k.split('_')[1].capitalize()}" for ds in ("CAPE", "4D-DRESS") for k in keys]
    rows1 = [[m] + [f"{d[ds][k]:.3f}" for ds in ("CAPE", "4D-DRESS") for k in keys] for m, d in t1.items()]
    head2 = ["Method", "input", "4D-DRESS V2V", "4D-DRESS MPJPE"]
    rows2 = [[r["method"], r["input"], f"{r['metrics']['v2v_all_cm']:.3f}", f"{r['metrics']['mpjpe_all_cm']:.3f}"]
             for r in REPORTED if r["table"] == "2"]
    return head1, rows1, head2, rows2


# -- images -------------------------------------------------------------------------------------
def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=80)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return buf.getvalue()


def region_bars(split: str, runs: list[dict]) -> bytes:
    """PNG: per-region V2V and MPJPE bars, one bar per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(1, 2, figsize=(9, 3.1))
    runs = sorted(runs, key=_rank_key)
    width = 0.8 / max(len(runs), 1)
    x = np.arange(len(_REGION_KEYS))
    for ax, metric in zip(axs, ("v2v", "mpjpe")):
        for k, r in enumerate(runs):
            vals = [_mean(r, f"{metric}_{reg}_cm") for reg in _REGION_KEYS]
            ax.bar(x + (k - (len(runs) - 1) / 2) * width, [np.nan if v is None else v for v in vals], width, label=r["method"])
        ax.set_xticks(x, [s.capitalize() for s in _REGION_KEYS])
        ax.set_ylabel(f"{metric.upper()} [cm]")
        ax.set_yscale("log")
        ax.set_ylim(bottom=0.01)  # 0.1 mm: below that, a bar is the fitting floor's rounding
        ax.grid(axis="y", alpha=0.3, which="both")
    axs[1].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    fig.suptitle(f"{split}: per-region error (log scale)", fontsize=10)
    fig.tight_layout()
    return _png(fig)


def _colors(err_cm: np.ndarray, vmax: float) -> np.ndarray:
    import matplotlib

    cmap = matplotlib.colormaps["YlOrRd"]  # pale yellow (no error) to dark red (vmax and beyond)
    return (cmap(0.05 + 0.95 * np.clip(err_cm / max(vmax, 1e-9), 0, 1))[:, :3] * 255).astype(np.uint8)


def heat_map(model, vertex_error_m: np.ndarray, title: str, size: int = 200) -> bytes:
    """PNG: mean per-vertex error on the zero-shape rest body, front and back, with a colour bar (cm)."""
    import torch
    from PIL import Image, ImageDraw

    from omnifit_data.synth import render as rd

    with torch.no_grad():
        v = model(model.zero_params(1)).vertices[0].float().numpy()
    err = np.asarray(vertex_error_m, np.float64) * 100.0
    vmax = float(np.percentile(err, 99)) or 1.0
    col = _colors(err, vmax)
    panels = []
    for d in ((0.0, 0.0, 1.0), (0.0, 0.0, -1.0)):
        cam = rd.front_camera(v, np.array(d), size)
        img, mask = rd.render_mesh(v, model.faces, col, cam)
        img = img.copy()
        img[~mask] = 255
        panels.append(img)
    W, H = 2 * size + 70, size + 22
    sheet = Image.new("RGB", (W, H), (255, 255, 255))
    for k, p in enumerate(panels):
        sheet.paste(Image.fromarray(p), (k * size, 20))
    draw = ImageDraw.Draw(sheet)
    draw.text((4, 3), title, fill=(0, 0, 0))
    bar = _colors(np.linspace(vmax, 0, size - 20), vmax)
    for i, c in enumerate(bar):
        draw.line([(2 * size + 8, 30 + i), (2 * size + 22, 30 + i)], fill=tuple(int(x) for x in c))
    draw.text((2 * size + 25, 26), f"{vmax:.1f}", fill=(0, 0, 0))
    draw.text((2 * size + 25, size - 2), "0 cm", fill=(0, 0, 0))
    buf = io.BytesIO()
    sheet.save(buf, format="PNG", optimize=True)
    return buf.getvalue()


def qualitative_sheet(model, split, run: dict, samples: list[dict], size: int = 150) -> bytes | None:
    """PNG: the best, median and worst samples of a run (by V2V All): input cloud, fit, ground truth."""
    from omnifit_data.synth import render as rd
    from omnifit_data.synth.sheet import compose_sheet, splat_points
    from omnifit_eval.methods.base import metric_points
    from omnifit_eval.runner import load_cached

    key = "v2v_all_cm" if any(s.get("v2v_all_cm") is not None for s in samples) else "mpjpe22_cm"
    scored = sorted((s for s in samples if s.get(key) is not None), key=lambda s: s[key])
    if not scored or not run.get("cache") or not Path(run["cache"]).is_dir():
        return None
    picks = {"best": scored[0], "median": scored[len(scored) // 2], "worst": scored[-1]}
    index = {sid: i for i, sid in enumerate(split.ids())}
    rows, labels = [], []
    for tag, s in picks.items():
        i = index.get(s["sample_id"])
        if i is None:
            return None
        gt = split[i]
        pred = load_cached(run["cache"], i)
        if gt.vertices is None or "vertices" not in pred or len(gt.vertices) != model.num_vertices:
            return None  # no ground-truth body, or another topology (protocol etch: SMPL)
        go = (gt.params or {}).get("global_orient")
        d = rd.front_direction(np.asarray(go)) if go is not None else np.array([0.0, 0.0, 1.0])
        cam = rd.front_camera(np.concatenate([gt.vertices, pred["vertices"]]), d, size)
        row = [splat_points(metric_points(gt), cam)]
        for verts, color in ((pred["vertices"], (120, 170, 230)), (gt.vertices, (200, 200, 200))):
            img, mask = rd.render_mesh(verts, model.faces, np.tile(np.array(color, np.uint8), (len(verts), 1)), cam)
            img = img.copy()
            img[~mask] = 255
            row.append(img)
        rows.append(row)
        labels.append(f"{tag}: {gt.id}  {METRIC_LABELS[key]} {s[key]:.2f}")
    return compose_sheet(rows, labels=labels, title=f"{run['method']} on {split.name}", titles=("input", "fit", "ground truth"))


# -- assembling ---------------------------------------------------------------------------------
def _uri(png: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(png).decode()


_CSS = """body{font-family:system-ui,Arial,sans-serif;margin:24px;max-width:1300px;color:#222}
table{border-collapse:collapse;margin:8px 0 16px;font-size:13px}th,td{border:1px solid #ccc;padding:3px 7px;text-align:right}
th:first-child,td:first-child{text-align:left}thead th{background:#eef}tr.delta td{color:#2a7a2a;font-style:italic}
.banner{padding:10px 14px;border-radius:6px;margin:14px 0}.measured{background:#e8f4ea;border:2px solid #3c9a4c}
.reported{background:#fdf1e2;border:2px solid #d08a2a}code{background:#f4f4f4;padding:0 3px}img{max-width:100%;margin:4px 0}
.note{color:#666;font-size:12px}"""


def build_report(db: str | os.PathLike, out: str | os.PathLike, splits: list[str] | None = None, alignment: str = "none",
                 images: bool = True, root: str | os.PathLike | None = None, work: str | os.PathLike | None = None,
                 qualitative: bool = True, split_settings=None) -> dict[str, Path]:
    """Write ``report.md``, ``report.html`` and ``report.json`` of the leaderboard ``db`` into ``out``.

    Args:
        splits: only these splits (default: every split with runs under ``alignment``); a split without runs
            is a ValueError with the nearest names that have some.
        alignment: the rows shown (one of :data:`~omnifit_eval.metrics.ALIGNMENTS`).
        images: bar charts, heat maps and qualitative sheets in the HTML (off: tables only).
        root: where the splits' files are (the qualitative sheets read their samples).
        work: unused (the runs record their prediction caches); kept for the CLI.
        split_settings: optional ``name -> (root, reader options)`` of the real splits (the CLI's flags and config).
    Returns:
        {"md": path, "html": path, "json": path}.
    """
    from omnifit_data.body.fileio import atomic_write, write_json
    from omnifit_eval.leaderboard import Leaderboard
    from omnifit_eval.methods.reported import LABEL, PROTOCOL, SOURCE

    if alignment not in ALIGNMENTS:
        raise ValueError(f"alignment must be one of {list(ALIGNMENTS)}, got {alignment!r}")
    if not Path(db).is_file():
        raise FileNotFoundError(f"leaderboard not found: {db}")
    lb = Leaderboard(db, create=False)  # read-only: a damaged or foreign file is refused and left as it is
    latest = lb.latest(alignment=alignment)
    if splits is not None:
        have = sorted({r["split"] for r in latest})
        for s in splits:
            if s not in have:
                import difflib

                close = difflib.get_close_matches(s, have, n=3)
                hint = f"; did you mean {', '.join(close)}?" if close else ""
                raise ValueError(f"{db}: no runs on split '{s}' under alignment {alignment}{hint} "
                                 f"(splits with runs: {', '.join(have) or 'none'})")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    runs = [r for r in latest if splits is None or r["split"] in splits]
    by_split: dict[str, list[dict]] = {}
    for r in runs:
        by_split.setdefault(r["split"], []).append(r)
    order = [s for s in (splits or sorted(by_split)) if s in by_split]
    now = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    md = [f"# OmniFit evaluation report\n\n_generated {now} from `{db}`; alignment: **{alignment}**_\n"]
    body = [f"<h1>OmniFit evaluation report</h1><p class='note'>generated {now} from <code>{html.escape(str(db))}</code>; "
            f"alignment: <b>{alignment}</b> ({html.escape(ALIGNMENT_TEXT[alignment])})</p>"]
    js: dict[str, Any] = {"generated": now, "alignment": alignment, "alignment_definition": ALIGNMENT_TEXT[alignment],
                          "metric_definitions": list(METRIC_TEXT), "measured": {}, "reported": {"label": LABEL, "source": SOURCE}}
    model_cache: dict[str, Any] = {}
    headline = None
    md.append("## Measured here, on this toolkit's splits\n")
    body.append("<h2>Measured here, on this toolkit's splits</h2>")
    if not order:
        md.append("_no measured runs yet_\n")
        body.append("<p>no measured runs yet</p>")
    for split in order:
        allruns = by_split[split]
        srun = [r for r in allruns if not is_subset(r)] or allruns  # ranked: the full runs (subsets alone: shown)
        subs = [r for r in allruns if is_subset(r)]
        sha = srun[0]["split_sha256"]
        t = paper_table(srun, ranked=not is_subset(srun[0]))
        st = paper_table(subs, ranked=False) if subs and srun is not subs else None
        if t["ranked"]:
            headline = headline or (split, t)
        n = max(r.get("num_samples") or 0 for r in srun)
        commits = sorted({r["git_commit"] for r in srun})
        machines = sorted({r.get("machine") or "?" for r in srun})
        notes = sorted({r["notes"] for r in srun if r.get("notes")})
        banner = (f"measured here: split {split}, sha256 {sha}, {n} samples, source {srun[0].get('source')}, "
                  f"alignment {alignment}; commit {', '.join(commits)}; machine {', '.join(machines)}")
        sub_head = "Subset runs (fewer samples than the split: shown, not ranked)"
        if not t["ranked"]:
            banner += "; only subset runs (not ranked)"
        md += [f"### {split}\n", f"> **{banner}**\n", *(f"> note: {x}\n" for x in notes), _md_table(t), ""]
        if st is not None:
            md += [f"_{sub_head}_\n", _md_table(st), ""]
        body.append(f"<h3>{html.escape(split)}</h3><div class='banner measured'><b>{html.escape(banner)}</b>"
                    + "".join(f"<br>note: {html.escape(x)}" for x in notes) + "</div>" + _html_table(t)
                    + ("" if st is None else f"<p class='note'>{html.escape(sub_head)}</p>" + _html_table(st)))
        js["measured"][split] = {"sha256": sha, "source": srun[0].get("source"), "num_samples": n, "banner": banner,
                                 "notes": notes, "table": _json_table(t),
                                 "subset_table": None if st is None else _json_table(st),
                                 "runs": [{k: r.get(k) for k in ("run_id", "method", "method_version", "alignment", "num_samples",
                                                                 "scope", "split_samples", "seconds_per_sample", "machine",
                                                                 "git_commit", "config_hash", "created", "notes", "summary")}
                                          for r in allruns]}
        if images:
            body.append(f"<h4>Per-region error</h4><img alt='per-region bars {html.escape(split)}' src='{_uri(region_bars(split, srun))}'>")
            sroot, sopts = split_settings(split) if split_settings is not None else (root, {})
            body.extend(_split_images(lb, split, srun, model_cache, sroot, qualitative, sopts))
    md.append(f"## Reported in the literature, real data ({LABEL})\n")
    md.append(f"> **not measured here**: real CAPE / 4D-DRESS test sets (ETCH's splits), as published in {SOURCE}; "
              f"protocol `{PROTOCOL}` (SMPL-X ground truth). Never ranked with the rows above.\n")
    h1, r1, h2, r2 = _reported_tables()
    md += [_plain_md(h1, r1), "", _plain_md(h2, r2), ""]
    body.append(f"<h2>Reported in the literature, real data</h2><div class='banner reported'><b>{html.escape(LABEL)}</b>: "
                f"not measured here; real CAPE / 4D-DRESS test sets (ETCH's splits), as published in {html.escape(SOURCE)}, "
                f"Tables 1 and 2 (cm); protocol <code>{PROTOCOL}</code> (SMPL-X ground truth). Never ranked with the measured rows.</div>"
                + _plain_html(h1, r1) + _plain_html(h2, r2))
    from omnifit_eval.methods.reported import REPORTED

    js["reported"]["rows"] = list(REPORTED)
    md.append("## Definitions\n")
    md += [f"- {x}" for x in METRIC_TEXT] + [f"- alignment {ALIGNMENT_TEXT[a]}" for a in ALIGNMENTS] + [""]
    body.append("<h2>Definitions</h2><ul>" + "".join(f"<li>{html.escape(x)}</li>" for x in METRIC_TEXT)
                + "".join(f"<li>alignment {html.escape(ALIGNMENT_TEXT[a])}</li>" for a in ALIGNMENTS) + "</ul>")
    paths = {"md": out / "report.md", "html": out / "report.html", "json": out / "report.json"}
    with atomic_write(paths["md"], "w") as f:
        f.write("\n".join(md))
    page = (f"<!doctype html><html><head><meta charset='utf-8'><title>OmniFit evaluation report</title><style>{_CSS}</style>"
            f"</head><body>{''.join(body)}</body></html>")
    with atomic_write(paths["html"], "w") as f:
        f.write(page)
    js["headline"] = None if headline is None else {"split": headline[0], "table": _json_table(headline[1])}
    write_json(paths["json"], js)
    return paths


def _split_images(lb, split: str, srun: list[dict], model_cache: dict, root, qualitative: bool,
                  split_options: dict | None = None) -> list[str]:
    """HTML blocks: heat maps and qualitative sheets of one split (skipped with a note where data is missing)."""
    from omnifit_data.body import load_body_model
    from omnifit_eval.runner import open_split

    out = []
    try:
        sp = open_split(split, root, verify="manifest", split_options=split_options)
    except (FileNotFoundError, ValueError) as e:
        sp = None
        out.append(f"<p class='note'>qualitative sheets skipped: {html.escape(str(e))}</p>")
    spec = sp.body_model if sp is not None else "open"
    if spec not in model_cache:
        model_cache[spec] = load_body_model(spec)
    model = model_cache[spec]
    heat = [r for r in sorted(srun, key=_rank_key) if r.get("vertex_error") is not None
            and len(r["vertex_error"]) == model.num_vertices]
    if heat:
        out.append("<h4>Mean per-vertex error on the body (front, back)</h4>")
        for r in heat:
            png = heat_map(model, r["vertex_error"], f"{r['method']}: mean V2V per vertex [cm]")
            out.append(f"<img alt='heat map {html.escape(r['method'])}' src='{_uri(png)}'>")
    if qualitative and sp is not None and sp.sha256 == srun[0]["split_sha256"]:
        out.append("<h4>Best, median and worst samples</h4>")
        for r in sorted(srun, key=_rank_key):
            png = qualitative_sheet(model, sp, r, lb.samples(r["run_id"]))
            if png is not None:
                out.append(f"<img alt='samples {html.escape(r['method'])}' src='{_uri(png)}'>")
    return out


def _html_table(t: dict) -> str:
    cols = t["columns"]
    head = "".join(f"<th>{html.escape(h)}<br>{'[share]' if k == 'outside_share' else '[cm]'}</th>" for k, h in cols)
    rows = []
    for row in t["rows"]:
        cells = "".join((f"<td><b>{_cell(k, row['values'][k])}</b></td>" if row["best"].get(k) else f"<td>{_cell(k, row['values'][k])}</td>")
                        for k, _ in cols)
        sec = "–" if row["seconds"] is None else f"{row['seconds']:.3f}"
        rows.append(f"<tr><td>{html.escape(row['method'])}</td>{cells}<td>{sec}</td></tr>")
    delta = "".join(f"<td>{_pct(t['delta'][k])}</td>" for k, _ in cols)
    if t.get("ranked", True):
        rows.append(f"<tr class='delta'><td>Δ best vs second</td>{delta}<td></td></tr>")
    return f"<table><thead><tr><th>Method</th>{head}<th>s / sample</th></tr></thead><tbody>{''.join(rows)}</tbody></table>"


def _json_table(t: dict) -> dict:
    return {"columns": [{"key": k, "label": METRIC_LABELS[k]} for k, _ in t["columns"]],
            "rows": [{"method": r["method"], "scope": r["scope"], "values": r["values"], "best": sorted(r["best"]),
                      "seconds_per_sample": r["seconds"]} for r in t["rows"]], "ranked": t.get("ranked", True),
            "delta_percent": t["delta"], "delta_against": {k: list(v) for k, v in t["delta_against"].items()}}


def _plain_md(head: list[str], rows: list[list[str]]) -> str:
    return "\n".join(["| " + " | ".join(head) + " |", "|" + "---|" * len(head)] + ["| " + " | ".join(r) + " |" for r in rows])


def _plain_html(head: list[str], rows: list[list[str]]) -> str:
    h = "".join(f"<th>{html.escape(x)}</th>" for x in head)
    b = "".join("<tr>" + "".join(f"<td>{html.escape(x)}</td>" for x in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{h}</tr></thead><tbody>{b}</tbody></table>"


def headline_text(json_path: str | os.PathLike) -> str:
    """The first split's table of a report.json as plain text (the demo prints it)."""
    js = json.loads(Path(json_path).read_text())
    h = js.get("headline")
    if not h:
        return "(no measured runs)"
    cols = [c for c in h["table"]["columns"] if c["key"] in ("v2v_all_cm", "v2v_hands_cm", "v2v_head_cm", "v2v_body_cm",
                                                              "mpjpe_all_cm", "mpjpe22_cm", "outside_share")]
    head = ["method"] + [c["label"] for c in cols] + ["s/sample"]
    rows = []
    for r in h["table"]["rows"]:
        rows.append([r["method"]] + [_cell(c["key"], r["values"].get(c["key"])) for c in cols]
                    + ["–" if r["seconds_per_sample"] is None else f"{r['seconds_per_sample']:.2f}"])
    w = [max(len(x) for x in col) for col in zip(head, *rows)]
    lines = ["  ".join(x.ljust(n) for x, n in zip(head, w))] + ["  ".join(x.ljust(n) for x, n in zip(r, w)) for r in rows]
    return f"{h['split']} (alignment {js['alignment']}):\n" + "\n".join(lines)
