"""Train-time augmentations of the landmark network's clouds: what real scans have and the generator's
clouds lack.

* **tilt**: a rotation of cloud and landmarks about a random horizontal axis through the cloud's centre,
  by up to ``tilt_deg`` (the residual tilt of a scan that ``--up`` does not take out);
* **missing extremities**: the points within ``drop_radius`` of one hand's, both hands', one foot's or both
  feet's landmarks are removed (scanners lose hands and feet first);
* **holes**: the points within a few random balls centred on the cloud are removed (occlusions, dark or
  shiny cloth);
* **noise**: Gaussian noise per point with a per-cloud sigma (sensor noise).

The landmark targets stay where the body is: the network has to predict a hand it does not see.
Removed points are replaced by copies of random kept points, so a batch keeps one point count. Every
draw comes from the batch's own :class:`torch.Generator` (:func:`omnifit_model.train.batches.batch_generator`:
the run seed and what the reader drew), so a resumed run draws the same, and so does any ``num_workers``.
Everything is in metres, before the cloud's normalisation.
"""

from __future__ import annotations

import dataclasses
import math

import torch

__all__ = ["LandmarkAugmentConfig", "EXTREMITIES", "extremity_landmarks", "augment_batch"]

#: the extremity groups a cloud may lose (one is drawn per affected cloud)
EXTREMITIES: tuple[tuple[str, ...], ...] = (("left_hand",), ("right_hand",), ("left_hand", "right_hand"),
                                            ("left_foot",), ("right_foot",), ("left_foot", "right_foot"))
_JOINTS_OF = {
    "left_hand": ("left_wrist", "left_"),  # the wrist and every left finger joint
    "right_hand": ("right_wrist", "right_"),
    "left_foot": ("left_ankle", "left_foot"),
    "right_foot": ("right_ankle", "right_foot"),
}
_FINGERS = ("index", "middle", "pinky", "ring", "thumb")


@dataclasses.dataclass(frozen=True)
class LandmarkAugmentConfig:
    """Probabilities and ranges of the augmentations (all off by default).

    Attributes:
        tilt_prob: share of clouds tilted; tilt_deg: the largest tilt, degrees (uniform in [0, tilt_deg]).
        drop_prob: share of clouds that lose a hand, both hands, a foot or both feet (uniform over :data:`EXTREMITIES`);
            drop_radius: metres around each of those landmarks.
        hole_prob: share of clouds with holes; holes: [lo, hi] balls per cloud; hole_radius: [lo, hi] metres.
        noise_prob: share of clouds with noise; noise_sigma: [lo, hi] metres, the cloud's sigma uniform in it.
    """

    tilt_prob: float = 0.0
    tilt_deg: float = 12.0
    drop_prob: float = 0.0
    drop_radius: float = 0.04
    hole_prob: float = 0.0
    holes: tuple[int, int] = (1, 3)
    hole_radius: tuple[float, float] = (0.03, 0.10)
    noise_prob: float = 0.0
    noise_sigma: tuple[float, float] = (0.001, 0.006)

    def __post_init__(self) -> None:
        s = "config.augment"
        for k in ("tilt_prob", "drop_prob", "hole_prob", "noise_prob"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, int | float) or not 0 <= v <= 1:
                raise ValueError(f"{s}.{k} must be a probability in [0, 1], got {v!r}")
        for k, hi in (("tilt_deg", 90.0), ("drop_radius", 0.5)):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, int | float) or not 0 <= v <= hi:
                raise ValueError(f"{s}.{k} must be a number in [0, {hi}], got {v!r}")
        for k, integer, hi in (("holes", True, 64), ("hole_radius", False, 1.0), ("noise_sigma", False, 0.1)):
            v = getattr(self, k)
            if isinstance(v, list):
                v = tuple(v)
                object.__setattr__(self, k, v)
            ok = isinstance(v, tuple) and len(v) == 2 and all(
                (isinstance(x, int) if integer else isinstance(x, int | float)) and not isinstance(x, bool) for x in v)
            if not ok or not 0 <= v[0] <= v[1] <= hi:
                raise ValueError(f"{s}.{k} must be [lo, hi] with 0 <= lo <= hi <= {hi}, got {v!r}")

    @property
    def enabled(self) -> bool:
        return any(getattr(self, k) > 0 for k in ("tilt_prob", "drop_prob", "hole_prob", "noise_prob"))


def extremity_landmarks(body_model, landmark_ids) -> dict[str, torch.Tensor]:
    """Per extremity (``left_hand``, ``right_hand``, ``left_foot``, ``right_foot``) the positions (into the
    landmark set) of the landmarks whose vertex is dominated by that extremity's joints (skinning weights)."""
    import numpy as np

    from omnifit_data.body.skeleton import JOINT_NAMES

    ids = np.asarray(landmark_ids, dtype=np.int64)
    w = body_model.weights.detach().cpu().numpy()[ids]
    dom = w.argmax(1)
    out = {}
    for name, (first, prefix) in _JOINTS_OF.items():
        if name.endswith("hand"):
            joints = [first] + [n for n in JOINT_NAMES if n.startswith(prefix) and any(f in n for f in _FINGERS)]
        else:
            joints = [first, prefix]
        codes = [JOINT_NAMES.index(j) for j in joints]
        out[name] = torch.as_tensor(np.flatnonzero(np.isin(dom, codes)), dtype=torch.long)
    return out


def _tilt(rng: torch.Generator, max_deg: float) -> torch.Tensor:
    """3x3 rotation by U(0, max_deg) about a uniformly drawn horizontal axis (+Y is up)."""
    az = float(torch.rand((), generator=rng, dtype=torch.float64)) * 2 * math.pi
    ang = float(torch.rand((), generator=rng, dtype=torch.float64)) * math.radians(max_deg)
    k = torch.tensor([math.cos(az), 0.0, math.sin(az)], dtype=torch.float64)
    K = torch.tensor([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]], dtype=torch.float64)
    return torch.eye(3, dtype=torch.float64) + math.sin(ang) * K + (1 - math.cos(ang)) * (K @ K)


def _refill(pts: torch.Tensor, keep: torch.Tensor, rng: torch.Generator) -> torch.Tensor:
    """``pts`` [N,3] with the rows outside ``keep`` replaced by random kept rows (the order of kept rows stays)."""
    n = pts.shape[0]
    kept = torch.nonzero(keep).squeeze(1)
    if kept.numel() == n:
        return pts
    fill = kept[torch.randint(0, kept.numel(), (n - kept.numel(),), generator=rng)]
    return pts[torch.cat([kept, fill])]


def augment_batch(points: torch.Tensor, landmarks: torch.Tensor, cfg: LandmarkAugmentConfig, rng: torch.Generator,
                  extremities: dict[str, torch.Tensor] | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Augmented copies of a batch (module docstring).

    Args:
        points: [B,N,3] float32 clouds, metres. landmarks: [B,M,3] float32 targets, metres.
        cfg: the probabilities and ranges. rng: the batch's generator (the only randomness).
        extremities: :func:`extremity_landmarks` of the landmark set (needed when ``cfg.drop_prob > 0``).
    Returns:
        (points [B,N,3], landmarks [B,M,3]), float32; the inputs are not changed.
    """
    if not cfg.enabled:
        return points, landmarks
    pts_out, lm_out = [], []
    n = points.shape[1]
    for b in range(points.shape[0]):
        p, y = points[b], landmarks[b]
        u = torch.rand(4, generator=rng, dtype=torch.float64)  # one draw per kind and cloud, whatever is on
        if u[0] < cfg.tilt_prob and cfg.tilt_deg > 0:
            R = _tilt(rng, cfg.tilt_deg).to(p.dtype)
            c = p.mean(0, keepdim=True)
            p, y = (p - c) @ R.T + c, (y - c) @ R.T + c
        keep = torch.ones(n, dtype=torch.bool)
        if u[1] < cfg.drop_prob and extremities:
            group = EXTREMITIES[int(torch.randint(0, len(EXTREMITIES), (), generator=rng))]
            ids = torch.cat([extremities[g] for g in group])
            if ids.numel():
                d = torch.cdist(p, y[ids])
                keep &= d.min(1).values > cfg.drop_radius
        if u[2] < cfg.hole_prob:
            lo, hi = cfg.holes
            k = int(torch.randint(lo, hi + 1, (), generator=rng))
            if k > 0:
                centres = p[torch.randint(0, n, (k,), generator=rng)]
                r0, r1 = cfg.hole_radius
                radii = r0 + (r1 - r0) * torch.rand(k, generator=rng, dtype=torch.float64).to(p.dtype)
                keep &= (torch.cdist(p, centres) > radii[None]).all(1)
        if int(keep.sum()) >= n // 2:  # never leave less than half of a cloud
            p = _refill(p, keep, rng)
        if u[3] < cfg.noise_prob:
            s0, s1 = cfg.noise_sigma
            sigma = s0 + (s1 - s0) * float(torch.rand((), generator=rng, dtype=torch.float64))
            p = p + sigma * torch.randn(p.shape, generator=rng, dtype=p.dtype)
        pts_out.append(p)
        lm_out.append(y)
    return torch.stack(pts_out), torch.stack(lm_out)
