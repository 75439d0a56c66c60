"""Farthest-point sampling of large clouds: :func:`omnifit_data.body.landmarks.farthest_point_sampling`'s
indices, bit for bit, without touching every point at every step.

The plain loop updates all N distances for each of the k picks (N k work: about 7 CPU-minutes for
5,000 of 2M points; this takes about 3 CPU-seconds). A pick p at distance D from the chosen set can
only lower the distance of a point q closer to p than q's own distance (at most D, the maximum). So
the points are bucketed in a uniform grid, every cell keeps its largest distance, and a pick updates
only the cells within D of it (one cell of margin for rounding) whose box is nearer to p than the
cell's largest distance; when those hold most of the cloud, the whole cloud, as the plain loop. The
distances are computed by the same expression, so they are the same floats, and the next pick is
the same: the largest distance, ties going to the lowest original index (``np.argmax``'s rule),
found through the cells' maxima.
"""

from __future__ import annotations

import numpy as np

from omnifit_data.body.landmarks import fps_start

__all__ = ["farthest_point_sampling_grid"]

def farthest_point_sampling_grid(points: np.ndarray, count: int, seed: int = 0,
                                 points_per_cell: int = 32) -> np.ndarray:
    """``count`` int64 indices into ``points`` (Nx3) in selection order, equal to
    ``farthest_point_sampling(points, count, seed)``.

    Args:
        points: Nx3 array (any float type; used as float64).
        count: how many to pick (at most N).
        seed: chooses the first point.
        points_per_cell: the grid's mean occupancy over the bounding box (a speed knob only).
    """
    pts, chosen = fps_start(points, count, seed)
    if count == 0:
        return chosen
    n, first = len(pts), int(chosen[0])

    lo = pts.min(0)
    ext = pts.max(0) - lo
    size = float(max(ext.max(), 1e-300))
    h = max((float(np.prod(np.maximum(ext, size * 1e-3))) * points_per_cell / n) ** (1 / 3), size * 1e-6)
    dims = np.maximum(np.floor(ext / h).astype(np.int64) + 1, 1)
    while int(np.prod(dims)) > 4 * n + 64:  # bound the cell table
        h *= 1.26
        dims = np.maximum(np.floor(ext / h).astype(np.int64) + 1, 1)
    ncell = int(np.prod(dims))
    cell = np.minimum(np.floor((pts - lo) / h).astype(np.int64), dims - 1)
    lin = (cell[:, 0] * dims[1] + cell[:, 1]) * dims[2] + cell[:, 2]
    order = np.argsort(lin, kind="stable")
    ids = order.astype(np.int64)
    P = pts[order]
    starts = np.searchsorted(lin[order], np.arange(ncell + 1))
    occupied = np.flatnonzero(starts[1:] > starts[:-1])

    dist = np.linalg.norm(P - pts[first], axis=1)
    cmax = np.full(ncell, -np.inf)  # every cell's largest distance (empty cells: -inf)
    cmax[occupied] = np.maximum.reduceat(dist, starts[occupied])
    for k in range(1, count):
        m = cmax.max()
        top = np.flatnonzero(cmax == m)
        if len(top) == 1:
            c = int(top[0])
            pos = starts[c] + np.flatnonzero(dist[starts[c]:starts[c + 1]] == m)
        else:
            pos = np.concatenate([starts[c] + np.flatnonzero(dist[starts[c]:starts[c + 1]] == m) for c in top])
        nxt = int(pos[np.argmin(ids[pos])]) if len(pos) > 1 else int(pos[0])
        p = P[nxt]
        chosen[k] = ids[nxt]
        # the cells that the pick can reach: within m of p (one cell of margin for rounding) and
        # holding a point farther from the chosen set than the cell's distance from p
        c0 = np.maximum(np.floor((p - m - lo) / h).astype(np.int64) - 1, 0)
        c1 = np.minimum(np.floor((p + m - lo) / h).astype(np.int64) + 1, dims - 1)
        ax = [np.arange(c0[a], c1[a] + 1) for a in range(3)]
        gap = []
        for a in range(3):  # distance from p to each slab of cells along axis a (a lower bound)
            cl = lo[a] + ax[a] * h
            gap.append(np.maximum(np.maximum(cl - p[a], p[a] - (cl + h)), 0.0))
        lb2 = (gap[0][:, None, None] ** 2 + gap[1][None, :, None] ** 2 + gap[2][None, None, :] ** 2).reshape(-1)
        cid = ((ax[0][:, None, None] * dims[1] + ax[1][None, :, None]) * dims[2] + ax[2][None, None, :]).reshape(-1)
        cm = np.maximum(cmax[cid], 0.0)  # an empty cell (-inf) has nothing to update
        sel = cid[lb2 * (1.0 - 1e-9) < cm * cm]
        if len(sel) == 0:
            continue
        s, e = starts[sel], starts[sel + 1]
        lens = e - s
        total = int(lens.sum())
        if total > n // 3:  # the pick reaches most of the cloud: update every point
            np.minimum(dist, np.linalg.norm(P - p, axis=1), out=dist)
            cmax[occupied] = np.maximum.reduceat(dist, starts[occupied])
            continue
        off = np.concatenate([[0], np.cumsum(lens)[:-1]])
        idx = np.repeat(s - off, lens) + np.arange(total)
        d = np.linalg.norm(P[idx] - p, axis=1)
        cur = dist[idx]
        np.minimum(cur, d, out=cur)
        dist[idx] = cur
        cmax[sel] = np.maximum.reduceat(cur, off)
    return chosen
