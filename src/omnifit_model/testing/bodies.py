"""Random test bodies for fitting checks and benchmarks (until the synthesis pose prior is used).

Shapes: betas ~ N(0, I) (expression too, scaled by ``expression_scale``). Poses: every
joint gets a uniformly random axis and an angle uniform in [0, max_angle]; the root
additionally gets a uniform yaw about +Y. Translation: uniform in a 1 m box.

Predicted-landmark stand-ins (:func:`perturb_landmarks`): isotropic Gaussian noise of a given
sigma, plus a fraction of each body's landmarks moved a fixed distance in a random direction
(outliers: a hand landmark on the wrong finger, a face landmark on the hair).
"""

from __future__ import annotations

import math

import torch

from omnifit_data.body.model import BodyModel
from omnifit_data.body.params import BodyParams

__all__ = ["random_rotvecs", "random_bodies", "offset_surface_points", "perturb_landmarks"]


def random_rotvecs(n: int, max_angle: float, generator: torch.Generator, dtype=torch.float64) -> torch.Tensor:
    """n x3 axis-angle vectors: uniform axis, angle uniform in [0, max_angle]."""
    axis = torch.randn(n, 3, generator=generator, dtype=dtype)
    axis = axis / axis.norm(dim=1, keepdim=True).clamp_min(1e-12)
    angle = torch.rand(n, 1, generator=generator, dtype=dtype) * max_angle
    return axis * angle


def random_bodies(
    model: BodyModel,
    n: int,
    generator: torch.Generator,
    max_angle: float = math.pi / 4,
    expression_scale: float = 1.0,
    eye_max_angle: float | None = None,
) -> BodyParams:
    """n random bodies in the model's dtype (see module doc).

    Args:
        max_angle: per-joint rotation bound (radians), default 45 degrees.
        eye_max_angle: separate bound for the two eye joints (default: ``max_angle``).
    """
    from omnifit_data.body.lbs import batch_rodrigues
    from omnifit_model.fitting.so3 import matrix_to_axis_angle

    g = generator
    f64 = torch.float64
    pose = random_rotvecs(n * 55, max_angle, g).reshape(n, 55, 3)
    if eye_max_angle is not None:
        pose[:, 23:25] = random_rotvecs(n * 2, eye_max_angle, g).reshape(n, 2, 3)
    yaw = (torch.rand(n, generator=g, dtype=f64) * 2 - 1) * math.pi
    yaw_vec = torch.zeros(n, 3, dtype=f64)
    yaw_vec[:, 1] = yaw
    R = batch_rodrigues(yaw_vec) @ batch_rodrigues(pose[:, 0])
    pose[:, 0] = matrix_to_axis_angle(R)
    betas = torch.randn(n, model.num_betas, generator=g, dtype=f64)
    expr = torch.randn(n, model.num_expression, generator=g, dtype=f64) * expression_scale
    transl = torch.rand(n, 3, generator=g, dtype=f64) - 0.5
    return BodyParams.from_full_pose(pose, betas, expr, transl).to(model.dtype)


def offset_surface_points(
    model: BodyModel,
    params: BodyParams,
    n_points: int,
    generator: torch.Generator,
    offset: tuple[float, float] = (0.01, 0.03),
) -> torch.Tensor:
    """BxNx3 points on a crude "clothed" surface: the posed body pushed outward along its
    vertex normals by a smooth random offset in ``offset`` (metres), sampled uniformly by area.

    The offset field is a sum of three random low-frequency sinusoids of the rest-pose
    position, rescaled to the range, so it varies smoothly over ~20-50 cm.
    """
    from omnifit_data.body.geometry import vertex_normals

    g = generator
    lo, hi = offset
    with torch.no_grad():
        verts = model(params).vertices.double()
        rest = model.rest_vertices(params).double()
    faces = torch.as_tensor(model.faces)
    B = verts.shape[0]
    out = []
    for b in range(B):
        k = torch.randn(3, 3, generator=g, dtype=torch.float64) * 12.0  # ~0.5 m wavelengths
        ph = torch.rand(3, generator=g, dtype=torch.float64) * 2 * math.pi
        field = torch.sin(rest[b] @ k.T + ph).sum(1)
        field = (field - field.min()) / (field.max() - field.min()).clamp_min(1e-12)
        n = torch.as_tensor(vertex_normals(verts[b].numpy(), model.faces))
        v = verts[b] + (lo + (hi - lo) * field)[:, None] * n
        tri = v[faces]  # Fx3x3
        area = torch.linalg.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], dim=-1).norm(dim=-1)
        f = torch.multinomial(area, n_points, replacement=True, generator=g)
        uv = torch.rand(n_points, 2, generator=g, dtype=torch.float64)
        flip = uv.sum(1) > 1
        uv[flip] = 1 - uv[flip]
        t = tri[f]
        out.append(t[:, 0] + uv[:, :1] * (t[:, 1] - t[:, 0]) + uv[:, 1:] * (t[:, 2] - t[:, 0]))
    return torch.stack(out).to(model.dtype)


def perturb_landmarks(
    landmarks: torch.Tensor,
    generator: torch.Generator,
    sigma: float = 0.0,
    outlier_fraction: float = 0.0,
    outlier_distance: float = 0.15,
) -> torch.Tensor:
    """Noisy copies of BxMx3 ``landmarks`` (metres, float64 out).

    Every coordinate gets N(0, sigma^2) noise; then, per body, ``round(outlier_fraction * M)``
    landmarks (chosen uniformly without replacement) are moved ``outlier_distance`` metres along a
    uniformly random direction. The draws come from ``generator`` in a fixed order (noise, then
    the outliers body by body), so the same generator state gives the same arrays."""
    if not (0.0 <= outlier_fraction <= 1.0):
        raise ValueError(f"outlier_fraction must lie in [0, 1], got {outlier_fraction}")
    if not (sigma >= 0.0 and outlier_distance >= 0.0):
        raise ValueError(f"sigma and outlier_distance must be non-negative, got {sigma} and {outlier_distance}")
    lm = landmarks.detach().to(torch.float64)
    out = lm + sigma * torch.randn(lm.shape, generator=generator, dtype=torch.float64)
    B, M = lm.shape[:2]
    k = int(round(outlier_fraction * M))
    if k:
        for b in range(B):
            pick = torch.randperm(M, generator=generator)[:k]
            d = torch.randn(k, 3, generator=generator, dtype=torch.float64)
            out[b, pick] += outlier_distance * d / d.norm(dim=1, keepdim=True).clamp_min(1e-12)
    return out
