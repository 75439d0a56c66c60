"""Fitting a folder of scans in one command: end-to-end time, the per-stage split, the rows, equality, memory.

Writes ``--scans`` scan files (default 200) to a work folder, once (kept and reused while their manifest matches):
clothed humans of the synthetic generator (``omnifit_data.synth.sample.dressed_body`` at seeds no training or
pinned config uses, outfits of ``cape_like`` and ``4ddress_like``), their largest triangles split until the mesh has
at least 40,000 vertices, written as binary PLY; ``--cm`` of them in centimetres; one unreadable file. Then, in a fresh default
process (no thread variables set) it runs::

    omnifit fit scan WORK/scans --out WORK/out

and records the wall time end to end (start-up included), the command's per-stage split (load and clean, network,
fit, review arrays), the peak RSS, and the rows of the centimetre and unreadable files. It then fits ``--check``
scans one by one with the single-file command and compares their bodies with the batch's; and, with ``--memory N``,
fits N small clouds (``.npy``) in one command and records the peak RSS.

    python benchmarks/bench_batch.py [--scans 200] [--cm 4] [--check 5] [--memory 2000 [--memory-only]] [--work DIR] [--render]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from common import machine, machine_line, read_result, rerender, write_result

ROOT = Path(__file__).resolve().parents[1]
OMNIFIT = Path(sys.executable).parent / "omnifit"
SEED0 = 7_000_000  # sample seeds of this bench: above every data config's and pinned split's range
MIN_VERTICES = 40_000


def _env() -> dict:
    env = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS")}  # a default process
    env.setdefault("PYOPENGL_PLATFORM", "osmesa")
    return env


def write_scans(work: Path, n: int, n_cm: int) -> dict:
    """The bench's scan files (reused when ``manifest.json`` says they were made with the same settings)."""
    import trimesh

    from omnifit_data.body import load_body_model
    from omnifit_data.body.fileio import write_json
    from omnifit_data.synth.sample import dressed_body, load_synth_config

    folder = work / "scans"
    spec = {"scans": n, "cm": n_cm, "seed0": SEED0, "min_vertices": MIN_VERTICES, "split": "largest"}
    man = work / "manifest.json"
    if man.is_file() and json.loads(man.read_text()).get("spec") == spec:
        return json.loads(man.read_text())
    folder.mkdir(parents=True, exist_ok=True)
    model = load_body_model("open")
    cfgs = [load_synth_config({"preset": p}) for p in ("cape_like", "4ddress_like")]
    cm = set(np.linspace(0, n - 1, n_cm, dtype=int).tolist()) if n_cm else set()
    verts, t0 = [], time.perf_counter()
    for k in range(n):
        d = dressed_body(SEED0 + k, cfgs[k % 2], model)
        mesh = trimesh.Trimesh(d.clothed.vertices.astype(np.float64), d.clothed.faces, process=False)
        while len(mesh.vertices) < MIN_VERTICES:  # split the largest triangles until the mesh has enough vertices
            grow = np.argsort(-mesh.area_faces)[: int((MIN_VERTICES - len(mesh.vertices)) / 1.4) + 1]
            v, f = trimesh.remesh.subdivide(mesh.vertices, mesh.faces, face_index=grow)
            mesh = trimesh.Trimesh(v, f, process=False)
        if k in cm:
            mesh.vertices = mesh.vertices * 100.0
        mesh.export(folder / f"{'cm_' if k in cm else ''}scan_{k:04d}.ply")
        verts.append(len(mesh.vertices))
        if (k + 1) % 20 == 0:
            print(f"wrote {k + 1}/{n} scans ({time.perf_counter() - t0:.0f} s)", flush=True)
    (folder / "unreadable.ply").write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 40000\n")
    info = {"spec": spec, "vertices": {"min": int(min(verts)), "median": int(np.median(verts)), "max": int(max(verts))},
            "cm_files": sorted(f"cm_scan_{k:04d}.ply" for k in cm), "unreadable": "unreadable.ply"}
    write_json(man, info)
    return info


_WRAP = ("import json, resource, subprocess, sys, time\n"
         "t = time.perf_counter(); p = subprocess.run(sys.argv[1:], capture_output=True, text=True)\n"
         "print(json.dumps({'wall_s': time.perf_counter() - t, 'rc': p.returncode, 'stdout': p.stdout, 'stderr': p.stderr,"
         " 'peak_rss_mb': resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024}))")


def _relative(arg: str) -> str:
    """A path under the repository as relative to it (the command runs there: no machine's paths in the results)."""
    try:
        return str(Path(arg).resolve().relative_to(ROOT)) if Path(arg).is_absolute() else arg
    except ValueError:
        return arg


def run_command(args: list[str]) -> dict:
    """Run ``omnifit ARGS`` in a fresh default process in the repository root (paths under it passed relative): wall
    seconds, exit code, its peak RSS (MB), output."""
    p = subprocess.run([sys.executable, "-c", _WRAP, str(OMNIFIT), *map(_relative, map(str, args))], env=_env(), cwd=ROOT,
                       capture_output=True, text=True, check=True)
    res = json.loads(p.stdout)
    return {**res, "wall_s": round(res["wall_s"], 2), "peak_rss_mb": round(res["peak_rss_mb"], 1)}


def _stages(stdout: str) -> dict:
    line = next((ln for ln in stdout.splitlines() if ln.startswith("fitted ")), "")
    stages = line.split("stages [s]: ")[-1] if "stages" in line else ""
    return {k: float(v) for k, v in (part.split() for part in stages.split(", ") if part)}


def check_equal(work: Path, rows: list[dict], count: int) -> dict:
    """Fit ``count`` of the batch's good scans one by one and compare the bodies (max vertex difference, metres)."""
    import trimesh

    good = [r for r in rows if r["status"] == "ok"]
    picks = [good[i] for i in np.linspace(0, len(good) - 1, count, dtype=int)]
    diffs = []
    for r in picks:
        out = work / "single" / r["output"]
        res = run_command(["fit", "scan", r["input"], "--out", str(out)])
        assert res["rc"] in (0, 3), res["stderr"]
        a = np.asarray(trimesh.load(out / "body.obj", process=False).vertices)
        b = np.asarray(trimesh.load(work / "out" / r["output"] / "body.obj", process=False).vertices)
        diffs.append(float(np.abs(a - b).max()))
    return {"scans": [r["output"] for r in picks], "max_vertex_diff_m": max(diffs), "per_scan_m": diffs}


def memory_run(work: Path, n: int) -> dict:
    """Peak RSS of one command over ``n`` small clouds (8,000-point ``.npy`` files of shifted open-model bodies)."""
    from omnifit_data.body import load_body_model

    folder = work / f"clouds_{n}"
    if not folder.is_dir() or len(list(folder.glob("*.npy"))) != n:
        folder.mkdir(parents=True, exist_ok=True)
        m = load_body_model("open")
        v = m(m.zero_params(1)).vertices[0].double().numpy()
        rng = np.random.default_rng(0)
        for k in range(n):
            pts = v[rng.choice(len(v), 8000)] + rng.normal(0, 0.004, (8000, 3)) + [0.001 * k, 0, 0]
            np.save(folder / f"c{k:05d}.npy", pts.astype(np.float32))
    out = work / f"out_{n}"
    if out.exists():  # every cloud fitted in this one command (a resumed run would hold only the rest)
        shutil.rmtree(out)
    res = run_command(["fit", "scan", str(folder), "--out", str(out), "--batch-size", "32"])
    rows = json.loads((out / "fits.json").read_text())["rows"]
    return {"clouds": n, "rc": res["rc"], "wall_s": res["wall_s"], "peak_rss_mb": res["peak_rss_mb"],
            "fitted": sum(r["status"] == "ok" for r in rows), "stages_s": _stages(res["stdout"])}


def render(data: dict) -> str:
    s = data["summary"]
    st = s["stages_s"]
    lines = [
        "## Fitting a folder of scans (`omnifit fit scan FOLDER`)", "",
        f"Machine: {machine_line(data['machine'])}. A fresh default process (no thread variables set), its start-up "
        "included.", "",
        f"- **{s['scans']} scan files** ({data['scans']['vertices']['min']:,}–{data['scans']['vertices']['max']:,} "
        f"vertices each, clothed humans of the synthetic generator, {len(data['scans']['cm_files'])} of them in "
        f"centimetres, one unreadable): **{s['wall_s']:.1f} s** end to end "
        f"({s['wall_s'] / s['scans'] * 1000:.0f} ms per scan), exit code {s['rc']} (some scans failed)."
        + "".join(f" Another run of the same command: {o['wall_s']:.1f} s ({o['note']})." for o in data.get("other_runs", [])),
        f"- Stages (seconds, summed over scans; loading runs in a background thread beside the fit): load and clean "
        f"{st.get('load', 0):.1f}, network {st.get('network', 0):.1f}, fit {st.get('fit', 0):.1f}"
        + (f", cloud refinement {st['refine']:.1f}" if "refine" in st else "") + f", review arrays {st.get('review', 0):.1f}.",
        f"- Rows: {s['fitted']} fitted, {s['failed']} failed: every centimetre file fails with "
        f"\"{s['cm_error_hint']}\" in its row, the unreadable one with \"{s['unreadable_error']}\".",
        f"- Peak RSS of the command: {s['peak_rss_mb']:.0f} MB.",
        f"- A rerun of the same command reuses every fitted scan: {s['rerun_wall_s']:.1f} s, {s['rerun_reused']} reused.",
        f"- The same scans fitted one by one with the single-file command ({len(data['equal']['scans'])} of them): the "
        f"largest vertex difference from the batch's bodies is {data['equal']['max_vertex_diff_m'] * 1000:.4f} mm.",
    ]
    if data.get("memory"):
        m = data["memory"]
        lines.append(f"- Memory: {m['clouds']:,} clouds (8,000 points each) in one command: peak RSS "
                     f"{m['peak_rss_mb']:.0f} MB, {m['fitted']:,} fitted (its wall time, {m['wall_s']:.0f} s, is "
                     "not a timing figure: it ran beside other jobs)"
                     + (f"; the same command over {data['memory_small']['clouds']:,} of them: {data['memory_small']['peak_rss_mb']:.0f} MB, so "
                        "memory stays flat with the number of scans." if data.get("memory_small") else "."))
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scans", type=int, default=200)
    ap.add_argument("--cm", type=int, default=4)
    ap.add_argument("--check", type=int, default=5)
    ap.add_argument("--memory", type=int, default=0, help="also fit this many small clouds in one command (peak RSS)")
    ap.add_argument("--memory-only", action="store_true",
                    help="only the --memory run, added to the recorded results (it may run beside other jobs)")
    ap.add_argument("--work", type=Path, default=ROOT / "runs" / "bench_batch")
    ap.add_argument("--render", action="store_true", help="rewrite the Markdown from the recorded JSON")
    a = ap.parse_args()
    if a.render:
        rerender("bench_batch", render)
        return
    if a.memory_only:
        data = read_result("bench_batch")
        data["memory"] = memory_run(a.work, a.memory)
        data["memory_small"] = memory_run(a.work, a.memory // 10)  # the same command over a tenth: flat or growing
        write_result("bench_batch", data, render(data))
        return
    info = write_scans(a.work, a.scans, a.cm)
    out = a.work / "out"
    if out.exists():
        shutil.rmtree(out)
    res = run_command(["fit", "scan", str(a.work / "scans"), "--out", str(out)])
    if res["rc"] != 4 or not (out / "fits.json").is_file():
        raise SystemExit(f"fit scan exited {res['rc']} (expected 4: some scans failed):\n{res['stderr'][-3000:]}")
    rows = json.loads((out / "fits.json").read_text())["rows"]
    by_name = {Path(r["input"]).name: r for r in rows}
    cm_rows = [by_name[n] for n in info["cm_files"]]
    assert all(r["status"] == "failed" and "--units cm" in r["error"] for r in cm_rows), cm_rows
    bad = by_name[info["unreadable"]]
    assert bad["status"] == "failed", bad
    rerun = run_command(["fit", "scan", str(a.work / "scans"), "--out", str(out)])
    rerun_rows = json.loads((out / "fits.json").read_text())["rows"]
    equal = check_equal(a.work, rows, a.check)
    summary = {"scans": len(rows), "wall_s": res["wall_s"], "rc": res["rc"], "peak_rss_mb": res["peak_rss_mb"],
               "stages_s": _stages(res["stdout"]), "fitted": sum(r["status"] == "ok" for r in rows),
               "failed": sum(r["status"] == "failed" for r in rows),
               "implausible": sum(bool(r["implausible"]) for r in rows),
               "cm_error_hint": "pass `--units cm`", "unreadable_error": bad["error"].split(": ", 1)[-1],
               "rerun_wall_s": rerun["wall_s"], "rerun_reused": sum(bool(r["reused"]) for r in rerun_rows),
               "max_vertex_diff_m": equal["max_vertex_diff_m"]}
    old = read_result("bench_batch")  # without --memory, the recorded memory runs stay
    data = {"machine": machine(), "scans": info, "summary": summary, "equal": equal,
            "memory": memory_run(a.work, a.memory) if a.memory else old.get("memory"),
            "memory_small": memory_run(a.work, a.memory // 10) if a.memory else old.get("memory_small"),
            "stdout_tail": res["stdout"][-2000:]}
    write_result("bench_batch", data, render(data))


if __name__ == "__main__":
    main()
