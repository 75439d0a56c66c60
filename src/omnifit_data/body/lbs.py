"""Pure, batched linear blend skinning for SMPL-X-layout body models.

Every function here takes tensors and returns tensors: no module state, no
hidden caches. They work in float32 and float64 and on any device; the batch
dimension ``B`` always comes first. Shapes use ``V`` vertices, ``J`` joints,
``K`` blend-shape components and ``P = 9 * (J - 1)`` pose-corrective features.

The maths follows the SMPL family: shape blend shapes, joint regression,
axis-angle pose to rotation matrices (Rodrigues), optional pose correctives,
forward kinematics along the kinematic tree, and skinning with per-vertex
weights. Forward kinematics is vectorised by tree depth (one batched matmul per
level instead of one per joint), which is what makes the forward fast.
"""

from __future__ import annotations

import torch

__all__ = [
    "batch_rodrigues",
    "blend_shapes",
    "vertices2joints",
    "kinematic_levels",
    "batch_rigid_transform",
    "pose_features",
    "skin_vertices_cm",
    "lbs",
]


def batch_rodrigues(rot_vecs: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """Axis-angle vectors to rotation matrices.

    Args:
        rot_vecs: ...x3 axis-angle vectors (radians).
        eps: angles below this use the first-order expansion, so the map and its
            gradient are smooth at zero.
    Returns:
        ...x3x3 rotation matrices.
    """
    shape = rot_vecs.shape[:-1]
    r = rot_vecs.reshape(-1, 3)
    angle_sq = (r * r).sum(-1, keepdim=True)
    angle = torch.sqrt(angle_sq.clamp_min(eps * eps))
    small = angle_sq < eps * eps
    # sin(t)/t and (1-cos(t))/t^2, with Taylor expansions near zero.
    a = torch.where(small, 1.0 - angle_sq / 6.0, torch.sin(angle) / angle)
    b = torch.where(small, 0.5 - angle_sq / 24.0, (1.0 - torch.cos(angle)) / (angle * angle))
    x, y, z = r[:, 0:1], r[:, 1:2], r[:, 2:3]
    zeros = torch.zeros_like(x)
    skew = torch.cat([zeros, -z, y, z, zeros, -x, -y, x, zeros], dim=1).view(-1, 3, 3)
    eye = torch.eye(3, dtype=r.dtype, device=r.device).expand(r.shape[0], 3, 3)
    rot = eye + a.unsqueeze(-1) * skew + b.unsqueeze(-1) * (skew @ skew)
    return rot.view(*shape, 3, 3)


def blend_shapes(coeffs: torch.Tensor, dirs: torch.Tensor) -> torch.Tensor:
    """Linear blend-shape offsets.

    Args:
        coeffs: BxK coefficients (betas, expression, or both concatenated).
        dirs: Vx3xK blend-shape directions.
    Returns:
        BxVx3 offsets to add to the template.
    """
    # one GEMM over the flattened directions (a view when contiguous); an einsum here would copy
    # the whole Vx3xK tensor into K-major order on every call
    V, C, K = dirs.shape
    return (dirs.reshape(V * C, K) @ coeffs.T).T.reshape(coeffs.shape[0], V, C)


def vertices2joints(J_regressor: torch.Tensor, vertices: torch.Tensor) -> torch.Tensor:
    """Regress joint locations from vertices.

    Args:
        J_regressor: JxV regressor (dense).
        vertices: BxVx3 vertices.
    Returns:
        BxJx3 joints.
    """
    return torch.einsum("jv,bvc->bjc", J_regressor, vertices)


def kinematic_levels(parents: torch.Tensor) -> list[torch.Tensor]:
    """Group joints by depth in the kinematic tree.

    Args:
        parents: J parent indices, ``parents[0] == -1`` and ``parents[j] < j``.
    Returns:
        A list of LongTensors; entry d holds the joints at depth d (level 0 is the root).
    """
    parents_list = [int(p) for p in parents.tolist()]
    depth = [0] * len(parents_list)
    for j, p in enumerate(parents_list):
        if j == 0:
            if p != -1:
                raise ValueError(f"joint 0 must be the root (parent -1), got parent {p}")
            continue
        if not 0 <= p < j:
            raise ValueError(f"joint {j} has parent {p}; parents must precede their children")
        depth[j] = depth[p] + 1
    levels: list[list[int]] = [[] for _ in range(max(depth) + 1)]
    for j, d in enumerate(depth):
        levels[d].append(j)
    return [torch.tensor(lv, dtype=torch.long, device=parents.device) for lv in levels]


def batch_rigid_transform(
    rot_mats: torch.Tensor,
    joints: torch.Tensor,
    parents: torch.Tensor,
    levels: list[torch.Tensor] | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Forward kinematics.

    Args:
        rot_mats: BxJx3x3 local rotations (relative to the parent, in the rest frame).
        joints: BxJx3 rest joint locations.
        parents: J parent indices.
        levels: optional output of :func:`kinematic_levels` (pass it to avoid recomputing).
    Returns:
        posed_joints: BxJx3 posed joint locations.
        world_rots: BxJx3x3 world rotations of every joint.
        rel_transforms: BxJx3x4 transforms mapping rest-pose points to posed points,
            ``x' = R x + t`` with ``R = world_rots`` and ``t = posed_joint - R @ rest_joint``.
    """
    if levels is None:
        levels = kinematic_levels(parents)
    rel_joints = joints.clone()
    rel_joints[:, 1:] = joints[:, 1:] - joints[:, parents[1:]]
    world_rots = torch.empty_like(rot_mats)
    posed = torch.empty_like(joints)
    root = levels[0]
    world_rots[:, root] = rot_mats[:, root]
    posed[:, root] = joints[:, root]
    for lv in levels[1:]:
        par = parents[lv]
        pr = world_rots[:, par]
        world_rots[:, lv] = pr @ rot_mats[:, lv]
        posed[:, lv] = posed[:, par] + (pr @ rel_joints[:, lv].unsqueeze(-1)).squeeze(-1)
    trans = posed - (world_rots @ joints.unsqueeze(-1)).squeeze(-1)
    rel_transforms = torch.cat([world_rots, trans.unsqueeze(-1)], dim=-1)
    return posed, world_rots, rel_transforms


def pose_features(rot_mats: torch.Tensor) -> torch.Tensor:
    """SMPL pose-corrective features.

    Args:
        rot_mats: BxJx3x3 local rotations.
    Returns:
        Bx(9*(J-1)) features ``(R_j - I)`` of every non-root joint, flattened row-major.
    """
    eye = torch.eye(3, dtype=rot_mats.dtype, device=rot_mats.device)
    return (rot_mats[:, 1:] - eye).reshape(rot_mats.shape[0], -1)


def skin_vertices_cm(vertices_t: torch.Tensor, weights_t: torch.Tensor, rel_transforms: torch.Tensor) -> torch.Tensor:
    """Linear blend skinning, coordinate-major: the coordinates come first, so that every elementwise op
    runs along the V vertices rather than along a last axis of size 3, which CPU kernels cannot
    vectorise (about 1.7x faster than the vertex-major form without autograd, and no slower with it).

    Args:
        vertices_t: Bx3xV rest-pose vertices (shaped, with pose correctives).
        weights_t: JxV skinning weights (columns sum to 1).
        rel_transforms: BxJx3x4 per-joint transforms from :func:`batch_rigid_transform`.
    Returns:
        Bx3xV posed vertices.
    """
    B, J = rel_transforms.shape[:2]
    T = (rel_transforms.reshape(B, J, 12).transpose(1, 2) @ weights_t).view(B, 3, 4, -1)
    return (T[:, :, :3] * vertices_t.unsqueeze(1)).sum(2) + T[:, :, 3]


def lbs(
    coeffs: torch.Tensor,
    pose: torch.Tensor,
    v_template: torch.Tensor,
    shapedirs: torch.Tensor,
    posedirs: torch.Tensor | None,
    J_regressor: torch.Tensor,
    parents: torch.Tensor,
    weights: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The full SMPL-X-style forward, written out from the pieces above.

    Args:
        coeffs: BxK shape and expression coefficients.
        pose: BxJx3 axis-angle local rotations (root first).
        v_template: Vx3 template vertices.
        shapedirs: Vx3xK blend shapes matching ``coeffs``.
        posedirs: Vx3xP pose correctives (``P = 9 * (J - 1)``), or None for none.
        J_regressor: JxV joint regressor.
        parents: J parent indices.
        weights: VxJ skinning weights.
    Returns:
        vertices: BxVx3 posed vertices; joints: BxJx3 posed joints (no translation).
    """
    v_shaped = v_template + blend_shapes(coeffs, shapedirs)
    joints = vertices2joints(J_regressor, v_shaped)
    rot_mats = batch_rodrigues(pose)
    if posedirs is not None:
        v_shaped = v_shaped + torch.einsum("bp,vcp->bvc", pose_features(rot_mats), posedirs)
    posed_joints, _, rel = batch_rigid_transform(rot_mats, joints, parents)
    return skin_vertices_cm(v_shaped.transpose(1, 2), weights.T, rel).transpose(1, 2), posed_joints
