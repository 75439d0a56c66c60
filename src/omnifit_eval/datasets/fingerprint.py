"""Numeric fingerprints of synthetic samples: what a pin can promise across machines.

A synthetic sample is a pure function of its seed and the generator, but not of the bytes a CPU
produces: BLAS, PyTorch and Embree pick kernels by instruction set (AVX2 on one machine, AVX-512 on
another), and their sums and ray hits differ in the last bits. A regenerated family is therefore the
same set of samples everywhere, while its files' sha256 are only stable on one kind of CPU. So a
pin holds, per sample, a short numeric fingerprint of every stored array, and a regenerated
sample matches when each number lies within its field's tolerance:

==================  =======================================================  ==============
arrays              numbers                                                  tolerance
==================  =======================================================  ==============
``points_*``        shape; per-axis mean and standard deviation; the mean    2 cm; 0.5 mm
                    distance from a point to its nearest neighbour           (nearest)
other float arrays  shape; per-column mean and standard deviation            1e-5 (m, rad)
integer arrays      shape; mean                                              exact
==================  =======================================================  ==============

The clouds' tolerance is wide because of how a partial cloud is drawn: the points that pass the
visibility rays are subsampled to 5,000 by a random choice whose draw depends on how many passed.
One ray that grazes an edge and passes on one CPU but not on another gives another random subset of
the same visible surface; that moves the cloud's mean by up to about 5 mm and its spacing by under
0.1 mm (measured by flipping one ray in each of 16 samples). A generator change (another pose,
garment, view, noise level, point count or seed stream) moves the bodies far beyond 1e-5, and the
clouds by centimetres or their spacing by the change in density or noise. Floating-point
differences alone move the numbers by about 1e-7.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["TOLERANCE", "fingerprint", "deviations"]

#: absolute tolerances of the fingerprint's numbers (metres for positions, radians for angles)
TOLERANCE = {"cloud": 2e-2, "nearest": 5e-4, "float": 1e-5, "int": 0.0}
#: decimals kept in a stored fingerprint (far below every tolerance)
DECIMALS = 8


def _kind(name: str, floating: bool) -> str:
    """The tolerance class of an array: ``"int"``, ``"cloud"`` (``points_*``) or ``"float"``."""
    if not floating:
        return "int"
    return "cloud" if name.startswith("points_") else "float"


def _round(values) -> list[float]:
    return [round(float(x), DECIMALS) for x in np.atleast_1d(values)]


def fingerprint(arrays: dict[str, np.ndarray]) -> dict[str, dict[str, Any]]:
    """``{array name: {"shape", "mean", "std"[, "nearest"]}}`` of one sample's arrays (see the module doc).

    Means and standard deviations are per column of the array reshaped to ``[-1, last axis]`` (per
    axis for an [N,3] array), in float64; ``nearest`` (clouds only) is the mean distance from each
    point to its nearest other point."""
    out: dict[str, dict[str, Any]] = {}
    for name in sorted(arrays):
        a = np.asarray(arrays[name])
        if a.dtype == np.uint8:  # metadata bytes, hashed with the file
            continue
        kind = _kind(name, np.issubdtype(a.dtype, np.floating))
        x = a.reshape(-1, a.shape[-1] if a.ndim > 1 else 1).astype(np.float64)
        entry: dict[str, Any] = {"shape": list(a.shape), "mean": _round(x.mean(0) if len(x) else [])}
        if kind != "int":
            entry["std"] = _round(x.std(0) if len(x) else [])
        if kind == "cloud" and len(x) > 1:
            entry["nearest"] = _round(cKDTree(x).query(x, k=2)[0][:, 1].mean())
        out[name] = entry
    return out


def deviations(pinned: dict[str, dict[str, Any]], got: dict[str, dict[str, Any]], label: str) -> list[str]:
    """One line per number of ``got`` outside its tolerance from ``pinned`` (empty: the sample matches);
    ``label`` (e.g. ``"sample 000003"``) starts each line."""
    out = []
    for name in sorted(set(pinned) | set(got)):
        if name not in got or name not in pinned:
            out.append(f"{label}: array '{name}' is {'missing' if name not in got else 'not in the pin'}")
            continue
        p, g = pinned[name], got[name]
        if list(p["shape"]) != list(g["shape"]):
            out.append(f"{label}: '{name}' has shape {g['shape']}, the pin {p['shape']}")
            continue
        kind = _kind(name, "std" in p)  # a fingerprint has a spread exactly for float arrays
        for stat in ("mean", "std", "nearest"):
            if stat not in p and stat not in g:
                continue
            tol = TOLERANCE["nearest" if stat == "nearest" else kind]
            a, b = np.atleast_1d(p.get(stat, [])), np.atleast_1d(g.get(stat, []))
            if a.shape != b.shape:
                out.append(f"{label}: '{name}' {stat} has {b.size} values, the pin {a.size}")
                continue
            d = np.abs(a - b)
            if d.size and not bool((d <= tol + 1e-12).all()):
                j = int(d.argmax())
                out.append(f"{label}: '{name}' {stat}[{j}] is {b[j]:.6g}, the pin {a[j]:.6g} "
                           f"(off by {d[j]:.3g}, tolerance {tol:g})")
    return out

