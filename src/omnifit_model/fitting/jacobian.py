"""Analytic Jacobian of linear blend skinning on a vertex subset.

:class:`SubsetKinematics` gathers a body model's buffers for M vertices (the
landmarks) once, in float64, and evaluates the posed subset together with its
exact Jacobian with respect to the packed parameter vector

    x = [transl (3) | full pose (55 x 3 axis-angle) | coeffs (K = betas + expression)]

The forward is the same computation as ``BodyModel.forward_subset`` (tests check
equality, and the Jacobian against forward-mode autodiff of the body model).

The solver's side (:meth:`SubsetKinematics.pose_state`, :meth:`~SubsetKinematics.normal_equations_slots`,
the step map) runs on the host, whatever the model's device: for models without pose
correctives in the compiled kernels of :mod:`omnifit_model.fitting.kernels` (numba; one loop per
body, where the numpy form below costs mostly the overhead of its few hundred operations on
small arrays: about 5x faster per linearisation at batch 1), else in numpy, whose per-call cost
is a fraction of torch's (the fit of one body is about 1.2x faster than the same code in torch).
The numpy form is the kernels' reference (tests check they agree) and their fallback. The
tensors it returns share the arrays' memory; the scatters use torch's ``index_add_`` on such
tensors, which beats numpy's.

Derivation (``x_id = R_d (t_i - J_d) + P_d`` is vertex i moved by joint d's
rigid transform, ``w_id`` its skinning weight, ``R_d`` / ``P_d`` world rotation
and posed position of joint d, ``sub(k)`` the subtree rooted at joint k):

* pose: a change of joint k's axis-angle ``d theta_k`` rotates every joint of
  ``sub(k)`` about ``P_k`` with world angular velocity ``w = R_par(k) J_l(theta_k) d theta_k``
  (``J_l`` the left Jacobian of SO(3)), so
  ``dv_i/dtheta_k = -[u_ik]x R_par(k) J_l(theta_k)`` with
  ``u_ik = sum_{d in sub(k)} w_id x_id - W_ik P_k`` and ``W_ik = sum_{d in sub(k)} w_id``;
* pose correctives (when the model has them): ``dv_i = T_i dt_i`` with the blended
  rotation ``T_i = sum_d w_id R_d`` and ``dt_i = posedirs_i dF``, ``dR_j = [J_l dtheta_j]x R_j``;
* shape: ``dv_i/dc = T_i dirs_i + sum_k W_ik (R_par(k) - R_k) Jdirs_k``
  (the rest joints move with the coefficients; the sum telescopes along each chain);
* translation: identity.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import torch

from omnifit_data.body import lbs
from omnifit_data.body.model import BodyModel
from omnifit_data.body.params import BodyParams
from omnifit_data.body.surface import SurfacePoints
from omnifit_model.fitting import kernels
from omnifit_model.fitting.so3 import inverse_left_jacobian_so3, left_jacobian_so3, rodrigues, skew

__all__ = ["SubsetKinematics", "SubsetState", "pack_params", "unpack_params"]

NUM_JOINTS = 55


def take1(a: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``a[:, idx]`` for a Bx N x ... tensor and an integer index tensor of any shape
    (``index_select`` on the flattened index: several times faster than advanced indexing on CPU)."""
    return a.index_select(1, idx.reshape(-1)).view(a.shape[0], *idx.shape, *a.shape[2:])


@functools.cache
def numpy_dtype(dtype: torch.dtype) -> np.dtype:
    """The numpy dtype of a torch dtype (``torch.float32`` -> ``float32``)."""
    return torch.empty(0, dtype=dtype).numpy().dtype


def _host_array(a, dtype: torch.dtype) -> np.ndarray:
    """A tensor (or array) as a host numpy array of ``dtype`` (no copy when it already is one)."""
    if isinstance(a, torch.Tensor):
        if a.dtype != dtype or a.device.type != "cpu" or a.requires_grad:
            a = a.detach().to(device="cpu", dtype=dtype)
        return a.numpy()
    return np.asarray(a, dtype=numpy_dtype(dtype))


def pack_params(p: BodyParams, num_coeffs: int) -> torch.Tensor:
    """BodyParams -> Bx(3 + 165 + K) packed vector (see module doc)."""
    B = p.batch_size
    coeffs = torch.cat([p.betas, p.expression], dim=1)
    if coeffs.shape[1] != num_coeffs:
        raise ValueError(f"params have {coeffs.shape[1]} shape+expression coefficients, expected {num_coeffs}")
    return torch.cat([p.transl, p.full_pose().reshape(B, -1), coeffs], dim=1)


def unpack_params(x: torch.Tensor, num_betas: int) -> BodyParams:
    """Inverse of :func:`pack_params`."""
    B = x.shape[0]
    transl, pose, coeffs = x[:, :3], x[:, 3 : 3 + 3 * NUM_JOINTS], x[:, 3 + 3 * NUM_JOINTS :]
    return BodyParams.from_full_pose(
        pose.reshape(B, NUM_JOINTS, 3), coeffs[:, :num_betas], coeffs[:, num_betas:], transl
    )


@dataclasses.dataclass(frozen=True)
class _Layout:
    """Slot layout of :class:`SubsetKinematics`: G chunks of ``rmax`` slots.

    slot_landmark: L landmark of each slot (padding slots repeat a real one); slot_valid: L bools;
    cover: G deepest joint whose subtree holds every influence of every landmark of the chunk;
    explicit: G x ce joints below ``cover`` that influence some landmark of the chunk (55: padding)."""

    slot_landmark: np.ndarray
    slot_valid: np.ndarray
    cover: np.ndarray
    explicit: np.ndarray

    @property
    def shape(self) -> tuple[int, int, int]:
        G, ce = self.explicit.shape
        return G, self.slot_landmark.size // G, ce


def _chunk_layout(w: np.ndarray, anc: np.ndarray, chunk: int, max_explicit: int) -> _Layout:
    """Cut M landmarks with skin weights ``w`` [M,55] into chunks (``anc[d, a]``: a is d or an
    ancestor of d). A landmark's lever arm about any joint on the root path of its *cover* (the
    deepest joint whose subtree holds all its influences) is ``v_i - s_i P_k``, so those joints
    only need the chunk's moments; the joints below the chunk's cover are *explicit* columns.
    Landmarks are ordered depth-first by cover and cut greedily so that a chunk holds at most
    ``chunk`` landmarks and ``max_explicit`` explicit joints (more only for a single landmark)."""
    J = NUM_JOINTS
    depth = anc.sum(1)
    par = [int(np.flatnonzero(anc[d] & (depth == depth[d] - 1))[0]) if d else -1 for d in range(J)]
    children = [[c for c in range(1, J) if par[c] == j] for j in range(J)]
    order, stack = [], [0]
    while stack:
        j = stack.pop()
        order.append(j)
        stack.extend(reversed(children[j]))
    dfs = np.empty(J, np.int64)
    dfs[order] = np.arange(J)
    infl = w > 0
    reach = (infl.astype(np.int64) @ anc.astype(np.int64)) > 0  # M x 55: W_ik > 0

    def lca(joints) -> int:
        common = anc[np.asarray(joints)].all(0)
        return int(np.flatnonzero(common)[np.argmax(depth[common])])

    cov = np.array([lca(np.flatnonzero(r)) for r in infl])
    key = [(dfs[c], tuple(np.flatnonzero(reach[i] & ~anc[c]).tolist()), i) for i, c in enumerate(cov)]
    chunks, cur = [], []
    for _, _, i in sorted(key):
        trial = cur + [i]
        c = lca(cov[trial])
        if cur and (len(trial) > chunk or int((reach[trial].any(0) & ~anc[c]).sum()) > max_explicit):
            chunks.append(cur)
            trial = [i]
        cur = trial
    chunks.append(cur)
    covers = np.array([lca(cov[r]) for r in chunks])
    expls = [np.flatnonzero(reach[r].any(0) & ~anc[c]) for r, c in zip(chunks, covers)]
    G, rmax, ce = len(chunks), max(len(r) for r in chunks), max(1, max(e.size for e in expls))
    slot_lm = np.zeros(G * rmax, np.int64)
    valid = np.zeros(G * rmax, bool)
    explicit = np.full((G, ce), J, np.int64)
    for g, (r, e) in enumerate(zip(chunks, expls)):
        slot_lm[g * rmax : (g + 1) * rmax] = r[0]
        slot_lm[g * rmax : g * rmax + len(r)] = r
        valid[g * rmax : g * rmax + len(r)] = True
        explicit[g, : e.size] = e
    return _Layout(slot_lm, valid, covers, explicit)


@dataclasses.dataclass
class SubsetState:
    """Posed subset and the pieces the Jacobian needs.

    Attributes:
        vertices: BxMx3 posed subset vertices, metres (translation included).
        joints: Bx55x3 posed joints, metres (translation included).
        jacobian: BxMx3xP d vertices / d packed params, or None when not asked for.
    """

    vertices: torch.Tensor
    joints: torch.Tensor
    jacobian: torch.Tensor | None


@dataclasses.dataclass
class PoseState:
    """Forward intermediates of :class:`SubsetKinematics` (slot order, batch first)."""

    theta: torch.Tensor  # Bx55x3 axis-angles
    rot: torch.Tensor  # Bx55x3x3 local rotations
    P: torch.Tensor  # Bx55x3 posed joints (no translation)
    R: torch.Tensor  # Bx55x3x3 world rotations
    rel: torch.Tensor  # Bx55x3x4 rest-to-posed transforms
    t: torch.Tensor  # BxLx3 shaped rest vertices (with pose correctives; a view of a Bx3xL tensor)
    A: torch.Tensor  # Bx3x4xL blended transforms sum_d w_id rel_d, coordinate-major (A[:, :, :3]: rotation T_i)
    verts: torch.Tensor  # BxLx3 posed vertices (with translation)
    joints: torch.Tensor  # Bx55x3 posed joints (with translation)

    def astuple(self):
        return (self.theta, self.rot, self.P, self.R, self.rel, self.t, self.A, self.verts, self.joints)

    def select(self, idx: torch.Tensor) -> PoseState:
        return PoseState(*(a[idx] for a in self.astuple()))

    def where(self, mask: torch.Tensor, other: PoseState) -> PoseState:
        """Per body (``mask`` [B] bool): this state where True, ``other`` where False."""
        return PoseState(*(torch.where(mask.view(-1, *[1] * (a.ndim - 1)), a, b) for a, b in zip(self.astuple(), other.astuple())))

    def translated(self, d: torch.Tensor) -> PoseState:
        """The same pose moved by a translation ``d`` [B,3] (only ``verts`` and ``joints`` include it)."""
        f = list(self.astuple())
        f[-2], f[-1] = f[-2] + d.unsqueeze(1).to(f[-2].dtype), f[-1] + d.unsqueeze(1).to(f[-1].dtype)
        return PoseState(*f)


class SubsetKinematics:
    """Posed vertices of a fixed subset and their analytic Jacobian.

    Internally the M landmarks are stored in *slots*, cut into chunks of at most
    ``chunk`` landmarks and padded to one chunk size (padding slots repeat a real
    landmark and always get weight 0); see :func:`_chunk_layout`. A landmark's lever
    arm about any joint on the root path of its chunk's *cover* joint is ``v_i - s_i P_k``,
    so those (many) joints only need the chunk's moments; the few joints below the cover
    that influence the chunk are explicit columns. One batched GEMM per iteration forms
    every chunk's Gram and moment products, and the tree aggregates them.

    Args:
        model: any SMPL-X-layout :class:`BodyModel` (with or without pose correctives).
        vertex_ids: M vertex indices, or :class:`~omnifit_data.body.surface.SurfacePoints` (points inside
            triangles): a surface point is skinned as one vertex with its corners' interpolated template, shape,
            pose-corrective and skinning rows (for a vertex id exactly the model's own rows). That differs from
            interpolating the three skinned corners by a second-order term (the spread of the corners' weights
            times the triangle's size times the joints' relative rotation: well under a millimetre on body
            meshes, ``benchmarks/bench_bridge.py``), so the solver stays the vertex solver at the same cost.
        dtype: dtype of the forward and the residuals (float64: exact to ~1e-12 m).
        ne_dtype: dtype in which the normal equations are accumulated (float32 is
            about twice as fast; the residual is still float64, so the fixed point of
            the iteration, and hence the accuracy, does not change).
        chunk: landmarks per chunk.
        max_explicit: explicit joints per chunk (a chunk is cut before it needs more).
        compiled: run the forward and the normal equations in the compiled kernels of
            :mod:`~omnifit_model.fitting.kernels` (None: wherever numba is installed; False:
            the numpy reference). Models with pose correctives take the numpy forward and the
            dense Jacobian either way.
    """

    def __init__(
        self,
        model: BodyModel,
        vertex_ids,
        dtype: torch.dtype = torch.float64,
        ne_dtype: torch.dtype = torch.float32,
        chunk: int = 16,
        max_explicit: int = 6,
        compiled: bool | None = None,
    ) -> None:
        sp = vertex_ids if isinstance(vertex_ids, SurfacePoints) else SurfacePoints.from_vertex_ids(vertex_ids)
        if len(sp) and (sp.corners.min() < 0 or sp.max_index() >= model.num_vertices):
            raise ValueError(f"landmark_ids must lie in [0, {model.num_vertices}), got [{sp.corners.min()}, {sp.max_index()}]")
        if len(sp) == 0:
            raise ValueError("landmark_ids is empty")
        ids_np = sp.corners[:, 0]
        dev = torch.device("cpu")  # the solver runs on the host (numpy), whatever the model's device
        kw = {"dtype": dtype, "device": dev}
        self.dtype, self.ne_dtype, self.device = dtype, ne_dtype, dev
        if compiled and not kernels.AVAILABLE:
            raise RuntimeError("SubsetKinematics(compiled=True) needs numba (pip install numba)")
        self.compiled = kernels.AVAILABLE if compiled is None else bool(compiled)
        self.num_betas, self.num_expression = model.num_betas, model.num_expression
        self.num_coeffs = model.num_betas + model.num_expression
        self.num_params = 3 + 3 * NUM_JOINTS + self.num_coeffs
        self.num_landmarks = M = ids_np.size
        self.parents = model.parents.cpu()
        self.levels = lbs.kinematic_levels(self.parents)
        # pointer-jumping schedule for forward kinematics: node NUM_JOINTS is an identity
        # "parent of the root"; after step s every joint holds its transform relative to its
        # 2^s-th ancestor, so log2(depth) batched compositions give every world transform
        anc = np.array([NUM_JOINTS] + model.parents.tolist()[1:] + [NUM_JOINTS])
        self.fk_steps = []
        while not np.all(anc[:NUM_JOINTS] == NUM_JOINTS):
            self.fk_steps.append(torch.as_tensor(anc.copy(), device=dev))
            anc = anc[anc]
        self.fk_parent = torch.as_tensor([0] + model.parents.tolist()[1:], device=dev)
        par = model.parents.tolist()
        anc = np.eye(NUM_JOINTS)  # anc[d, a] = 1 when a is d or an ancestor of d
        for d in range(1, NUM_JOINTS):
            anc[d] += anc[par[d]]
        S = (anc.T > 0).astype(np.float64)  # S[k, d] = 1 when d lies in the subtree of k
        self.par_idx = torch.as_tensor([0] + par[1:], device=dev)
        self.J_template = model.J_template.to(**kw)  # 55x3
        self.J_dirs = model.J_dirs.to(**kw)  # 55x3xK

        # -- slot layout (see _chunk_layout) -------------------------------------------------------
        rows = lambda t, pts: pts.gather(t.detach()).to(**kw)  # noqa: E731 - model rows at the points -> host
        w = rows(model.weights, sp).numpy()  # Mx55
        Wn = w @ S.T  # W[i, k] = sum_{d in sub(k)} w_id
        lay = _chunk_layout(w, anc > 0, chunk, max_explicit)
        G, rmax, ce = lay.shape
        L = G * rmax
        slot_lm, slot_valid, cover, expl = lay.slot_landmark, lay.slot_valid, lay.cover, lay.explicit
        landmark_slot = np.empty(M, np.int64)
        landmark_slot[slot_lm[slot_valid]] = np.flatnonzero(slot_valid)
        ws = w[slot_lm]
        Ws = Wn[slot_lm]
        s_row = ws.sum(1)  # W_ik on every covering joint k (1 up to rounding)
        n = NUM_JOINTS + 1
        S_ext = np.vstack([S, np.zeros((1, NUM_JOINTS))])
        kslot = np.repeat(expl, rmax, axis=0)  # L x ce: the explicit joints of each slot's chunk (55: padding)
        Wexp = np.take_along_axis(np.hstack([Ws, np.zeros((L, 1))]), kslot, axis=1) * slot_valid[:, None]
        pair_slot, pair_e = np.nonzero(Wexp > 0)  # (slot, explicit column) pairs with a lever arm
        pair_joint = kslot[pair_slot, pair_e]
        npair = pair_slot.size
        pos = np.full((L, ce), npair, np.int64)  # -> row of [lever arms; 0]
        pos[pair_slot, pair_e] = np.arange(npair)
        ancl = anc > 0  # ancl[d, a]: a is d or an ancestor of d
        ap_k, ap_l = np.nonzero(ancl.T)  # ordered ancestor pairs (k above or at l)
        ap_index = np.full((NUM_JOINTS, NUM_JOINTS), -1, np.int64)
        ap_index[ap_k, ap_l] = np.arange(ap_k.size)
        tri_ge, tri_k = [], []  # (chunk, explicit column) x joints of the chunk's cover path
        for g in range(G):
            path = np.flatnonzero(ancl[cover[g]])
            for e in np.flatnonzero(expl[g] < NUM_JOINTS):
                tri_ge += [g * ce + e] * path.size
                tri_k += path.tolist()
        tri_ge, tri_k = np.asarray(tri_ge, np.int64), np.asarray(tri_k, np.int64)
        tri_ap = ap_index[tri_k, expl.reshape(-1)[tri_ge]]
        Pn = 3 + 3 * NUM_JOINTS + self.num_coeffs
        ab = np.arange(3)
        hrow = lambda j: 3 + 3 * np.asarray(j)[..., None] + ab  # noqa: E731 - H rows of joints' pose blocks
        # ancestor-pair blocks land at (k, l) and, transposed, at (l, k) (k != l)
        off = ap_k != ap_l
        # H is accumulated in a (Pn + 1) x (Pn + 1) buffer: its last element collects what belongs nowhere,
        # and H is the leading Pn x Pn view (no copy)
        Pn1 = Pn + 1
        spare = Pn1 * Pn1 - 1
        blk = lambda r, c: (r[..., :, None] * Pn1 + c[..., None, :]).reshape(-1)  # noqa: E731
        self.c_ap_flat = torch.as_tensor(np.concatenate([blk(hrow(ap_k), hrow(ap_l)), blk(hrow(ap_l[off]), hrow(ap_k[off]))]), device=dev)
        self.c_ap_k = torch.as_tensor(ap_k, device=dev)
        self.c_ap_l = torch.as_tensor(ap_l, device=dev)
        self.c_ap_off = torch.as_tensor(np.flatnonzero(off), device=dev)
        # explicit Gram entry (g, (e, a), (e', b)) = Q_{e e'}[a, b] -> -Q^T at H[(e', a), (e, b)] (with the
        # traces folded in, see normal_equations_slots); padding joints -> the spare element
        er = (3 + 3 * expl)[..., None] + ab  # G x ce x 3: H rows of (e, a)
        real = np.broadcast_to((expl < NUM_JOINTS)[..., None], er.shape)
        ee = er.transpose(0, 2, 1)[:, None, :, :, None] * Pn1 + er[:, :, None, None, :]  # [g, e, a, e', b] -> H[(e', a), (e, b)]
        ok = real.transpose(0, 2, 1)[:, None, :, :, None] & real[:, :, None, None, :]
        self.c_gr_flat = torch.as_tensor(np.where(ok, ee, spare).reshape(-1), device=dev)
        self.c_tri_ge = torch.as_tensor(tri_ge, device=dev)
        self.c_tri_k = torch.as_tensor(tri_k, device=dev)
        self.c_tri_ap = torch.as_tensor((9 * tri_ap[:, None] + np.arange(9)).reshape(-1), device=dev)  # element indices: index_add_ is slow on slices
        # rows (g, c) of a chunk's N = U~^T rhs: explicit column (e, b) -> joint row 3 expl + b; the 4
        # moment rows and padding -> spare rows (joints 55, 56)
        nrow = np.full((G, 4 + 3 * ce), 3 * n, np.int64)
        nrow[:, 4:] = (3 * expl[..., None] + ab).reshape(G, -1)
        self.c_nrow = torch.as_tensor(nrow.reshape(-1), device=dev)
        self.c_zc = torch.as_tensor(ancl[cover].T.astype(np.float64), **kw)  # 55 x G: k on chunk g's cover path
        # [E; D] = [anc; I] D: E_j = sum_{k on j's root path} D_k
        self.c_anc_ext = torch.as_tensor(np.vstack([ancl, np.eye(NUM_JOINTS)]).astype(np.float64), **kw)
        self.c_pair_slot = torch.as_tensor(pair_slot, device=dev)
        self.c_pair_joint = torch.as_tensor(pair_joint, device=dev)
        self.c_pair_W = torch.as_tensor(Wexp[pair_slot, pair_e], **kw)
        self.c_pair_coef = torch.as_tensor(ws[pair_slot] * S_ext[pair_joint], **kw)  # npair x 55: w_id [d in sub(k)]
        # U~^T of chunk g: row c, column r (slot i = g rmax + r) from the flat [sw v (3 x L) | sw s (L) | lever arms (3 npair) | 0 (3)]
        ut = np.empty((G, 4 + 3 * ce, rmax), np.int64)
        slots = np.arange(L).reshape(G, rmax)
        ut[:, :3] = slots[:, None, :] + L * ab[None, :, None]  # sw v is coordinate-major (3 x L)
        ut[:, 3] = 3 * L + slots
        ut[:, 4:] = (4 * L + 3 * pos.reshape(G, rmax, ce).transpose(0, 2, 1)[:, :, None, :] + ab[None, None, :, None]).reshape(G, 3 * ce, rmax)
        self.c_ut_gather = torch.as_tensor(ut.reshape(-1), device=dev)
        self.c_s = torch.as_tensor(s_row, **kw)
        # shape Jacobian: sum_k W_ik D_k = s_i E_cover + sum_e W_i,e D_e (rows of [E; D])
        # (padding columns point at row 0: their coefficients are 0)
        self.c_shape_cols = torch.as_tensor(np.hstack([cover[:, None], np.where(expl < NUM_JOINTS, NUM_JOINTS + expl, 0)]), device=dev)
        self.c_shape_coef = torch.as_tensor(np.hstack([s_row[:, None] * slot_valid[:, None], Wexp]).reshape(G, rmax, 1 + ce), **kw)
        self.slot_shape = (G, rmax, ce)
        self.num_slots = L
        self.slot_landmark = torch.as_tensor(slot_lm, device=dev)
        self.slot_valid = torch.as_tensor(slot_valid, device=dev)
        self.landmark_slot = torch.as_tensor(landmark_slot, device=dev)
        self._slot_landmark_np, self._landmark_slot_np = slot_lm, landmark_slot
        self._slot_valid_np = slot_valid.astype(np.float64)
        sids = sp.subset(slot_lm)
        self.v_template = rows(model.v_template, sids)  # Lx3
        self.dirs = rows(model.dirs, sids)  # Lx3xK
        self.v_template_T = self.v_template.T.contiguous()  # 3xL
        self.dirs_flat_T = self.dirs.permute(2, 1, 0).reshape(-1, 3 * L).contiguous()  # Kx3L, coordinate-major
        self.J_dirs_flat = self.J_dirs.reshape(NUM_JOINTS * 3, -1).T.contiguous()  # Kx165
        self.weights = torch.as_tensor(ws, **kw)  # Lx55
        self.weights_T = self.weights.T.contiguous()  # 55xL
        self.W = torch.as_tensor(Wn[slot_lm], **kw)  # Lx55
        self.subtree = torch.as_tensor(S, **kw)
        if model.posedirs is not None:
            pd = rows(model.posedirs, sids)  # Lx3x(9*54)
            self.posedirs = pd.reshape(L, 3, NUM_JOINTS - 1, 9)
            self.posedirs_flat_T = pd.permute(2, 1, 0).reshape(pd.shape[-1], 3 * L).contiguous()  # (9*54)x3L, coordinate-major
        else:
            self.posedirs = self.posedirs_flat_T = None

    # -- slots <-> landmarks -------------------------------------------------------------------
    def to_slots(self, a: torch.Tensor, pad_zero: bool = False) -> torch.Tensor:
        """BxMx... landmark-ordered -> BxLx... slot-ordered (padding slots zero when ``pad_zero``);
        a host tensor (the gather runs in numpy)."""
        out = _host_array(a, a.dtype)[:, self._slot_landmark_np]
        if pad_zero:
            out *= self._slot_valid_np.reshape(1, -1, *([1] * (out.ndim - 2)))
        return torch.from_numpy(out)

    def from_slots(self, a: torch.Tensor) -> torch.Tensor:
        """BxLx... slot-ordered -> BxMx... landmark-ordered (host tensor)."""
        return torch.from_numpy(_host_array(a, a.dtype)[:, self._landmark_slot_np])

    def rest_vertices(self) -> torch.Tensor:
        """Mx3 template landmarks (zero shape, zero pose), landmark order."""
        return self.v_template[self.landmark_slot]

    def rest_joint(self, coeffs: torch.Tensor) -> torch.Tensor:
        """Bx3 rest position of the root joint for BxK coefficients."""
        return self.J_template[0] + coeffs @ self.J_dirs[0].T

    # -- forward -------------------------------------------------------------------------------
    def _host(self) -> dict[str, np.ndarray]:
        """numpy views / copies of the constant buffers the host-side forward and normal equations use."""
        hb = self.__dict__.get("_host_cache")
        if hb is None:
            f = lambda t: t.detach().numpy()  # noqa: E731 - zero-copy views of the host buffers
            hb = self._host_cache = {
                "J_template": f(self.J_template), "J_dirs_flat": f(self.J_dirs_flat), "v_template_T": f(self.v_template_T),
                "dirs_flat_T": f(self.dirs_flat_T), "weights_T": f(self.weights_T), "fk_parent": f(self.fk_parent),
                "fk_steps": [f(a) for a in self.fk_steps], "par_idx": f(self.par_idx),
                "posedirs_flat_T": None if self.posedirs_flat_T is None else f(self.posedirs_flat_T),
                "G0": np.broadcast_to(np.eye(4), (1, NUM_JOINTS + 1, 4, 4)).astype(numpy_dtype(self.dtype)),
            }
        return hb

    def _pose(self, x: torch.Tensor, rot: torch.Tensor | None = None):
        """The forward in numpy on the host (a fraction of torch's per-call cost on these small
        arrays); the :class:`PoseState` holds tensors that share the numpy arrays' memory."""
        hb = self._host()
        xn = _host_array(x, self.dtype)
        if self.compiled and hb["posedirs_flat_T"] is None and self.dtype == torch.float64:
            cb = self._ne_buffers()
            out = kernels.pose(cb["kernel"], xn, None if rot is None else _host_array(rot, self.dtype), cb["J_template64"],
                               cb["J_dirs64"], cb["v_template64"], cb["dirs64"])
            theta, rotn, P, R, rel, tT, A, verts, joints = (torch.from_numpy(a) for a in out)
            return PoseState(theta, rotn, P, R, rel, tT.transpose(1, 2), A, verts, joints)
        B, J = xn.shape[0], NUM_JOINTS
        transl = xn[:, :3]
        theta = xn[:, 3 : 3 + 3 * J].reshape(B, J, 3)
        coeffs = xn[:, 3 + 3 * J :]
        rotn = rodrigues(theta) if rot is None else _host_array(rot, self.dtype)  # Bx55x3x3
        J_rest = hb["J_template"] + (coeffs @ hb["J_dirs_flat"]).reshape(B, J, 3)
        P, R, rel = self._forward_kinematics(rotn, J_rest)
        # coordinate-major (Bx3xL): every elementwise op below runs along the L slots
        tT = hb["v_template_T"] + (coeffs @ hb["dirs_flat_T"]).reshape(B, 3, -1)
        if hb["posedirs_flat_T"] is not None:
            tT += ((rotn[:, 1:] - np.eye(3)).reshape(B, -1) @ hb["posedirs_flat_T"]).reshape(tT.shape)
        # linear blend skinning: one GEMM blends the joints' transforms per vertex, then A_i [t_i; 1]
        A = (rel.reshape(B, J, 12).transpose(0, 2, 1) @ hb["weights_T"]).reshape(B, 3, 4, -1)
        verts = ((A[:, :, :3] * tT[:, None]).sum(2) + A[:, :, 3]).transpose(0, 2, 1) + transl[:, None]
        t = tT.transpose(0, 2, 1)
        joints = P + transl[:, None]
        f = torch.from_numpy
        return PoseState(f(theta), f(rotn), f(P), f(R), f(rel), f(t), f(A), f(verts), f(joints))

    def _forward_kinematics(self, rot: np.ndarray, J_rest: np.ndarray):
        """(numpy) Same outputs as :func:`omnifit_data.body.lbs.batch_rigid_transform` (a test checks
        it) for local rotations Bx55x3x3 and rest joints Bx55x3, by pointer jumping on homogeneous 4x4
        transforms (node 55: an identity "parent of the root"): ~4 batched compositions instead of
        one step per tree level."""
        hb = self._host()
        B, J = rot.shape[0], NUM_JOINTS
        G = np.repeat(hb["G0"], B, 0)
        G[:, :J, :3, :3] = rot
        G[:, :J, :3, 3] = J_rest
        G[:, 1:J, :3, 3] -= J_rest[:, hb["fk_parent"][1:]]
        for anc in hb["fk_steps"]:
            G = G[:, anc] @ G
        R, P = G[:, :J, :3, :3], G[:, :J, :3, 3]
        rel = G[:, :J, :3].copy()
        rel[..., 3] -= (R @ J_rest[..., None])[..., 0]
        return P, R, rel

    def slot_vertices(self, x: torch.Tensor) -> torch.Tensor:
        """BxLx3 posed vertices in slot order."""
        return self._pose(x).verts

    def _shape_jacobian(self, R, R_par, W):
        T = torch.einsum("md,bdrc->bmrc", self.weights.to(R.dtype), R)  # BxLx3x3 blended rotation
        D = (R_par - R) @ self.J_dirs.to(R.dtype).unsqueeze(0)  # Bx55x3xK
        Js = torch.einsum("bmrc,mck->bmrk", T, self.dirs.to(R.dtype)) + torch.einsum("mj,bjrk->bmrk", W, D)
        return T, Js

    def _rpar(self, R):
        R_par = take1(R, self.par_idx)
        R_par[:, 0] = torch.eye(3, dtype=R.dtype, device=R.device)
        return R_par

    def evaluate(self, x: torch.Tensor, with_jacobian: bool = True) -> SubsetState:
        """Pose the subset for packed parameters ``x`` [B,P]; optionally the dense Jacobian
        BxMx3xP (landmark order). The dense Jacobian is for tests and small problems;
        the solver uses :meth:`normal_equations`."""
        x = x.to(self.dtype)
        theta, rot, P, R, rel, t, A, verts, joints = self._pose(x).astuple()
        if not with_jacobian:
            return SubsetState(self.from_slots(verts), joints, None)
        jac = self._dense_jacobian(x, theta, rot, P, R, rel, t)
        return SubsetState(self.from_slots(verts), joints, self.from_slots(jac))

    def _dense_jacobian(self, x, theta, rot, P, R, rel, t):
        B, L = t.shape[:2]
        x_id = torch.einsum("bdrc,bmc->bmrd", R, t) + rel[..., 3].transpose(1, 2).unsqueeze(1)  # BxLx3x55
        A = (x_id * self.weights.unsqueeze(1)) @ self.subtree.T  # sum of w_id x_id over sub(k)
        u = A - self.W.unsqueeze(1) * P.transpose(1, 2).unsqueeze(1)  # BxLx3x55
        R_par = self._rpar(R)
        Jl = left_jacobian_so3(theta)
        Mk = R_par @ Jl  # Bx55x3x3  (omega = Mk dtheta)
        # -[u]x Mk: cross product of every column of Mk with u
        Jpose = torch.linalg.cross(
            Mk.transpose(-1, -2).unsqueeze(1), u.permute(0, 1, 3, 2).unsqueeze(3).expand(-1, -1, -1, 3, -1), dim=-1
        ).permute(0, 1, 4, 2, 3)  # BxLx3(r)x55x3(q)
        T, Js = self._shape_jacobian(R, R_par, self.W)
        if self.posedirs is not None:
            Jpose = Jpose.clone()
            Jpose[:, :, :, 1:] += self._corrective_jacobian(theta, rot, T, Jl)
        Jtr = torch.eye(3, dtype=x.dtype, device=x.device).expand(B, L, 3, 3)
        return torch.cat([Jtr, Jpose.reshape(B, L, 3, -1), Js], dim=-1)

    def _corrective_jacobian(self, theta, rot, T, Jl):
        """BxLx3x54x3: d(pose-corrective offsets, skinned) / d(non-root joint axis-angles)."""
        B = theta.shape[0]
        dR = skew(Jl[:, 1:].transpose(-1, -2)) @ rot[:, 1:].unsqueeze(2)  # Bx54x3(q)x3x3 = [Jl e_q]x R_j
        dF = dR.reshape(B, NUM_JOINTS - 1, 3, 9)
        dt = torch.einsum("mcjp,bjqp->bmcjq", self.posedirs, dF)  # BxLx3x54x3
        return torch.einsum("bmrc,bmcjq->bmrjq", T, dt)

    # -- Gauss-Newton ----------------------------------------------------------------------------
    def _ne_buffers(self) -> dict[str, np.ndarray]:
        """The constant buffers :meth:`normal_equations_slots` needs, as host numpy arrays (the real
        ones in ``ne_dtype``, cast once), and the index plans of its scatters."""
        cb = self.__dict__.get("_ne_cache")
        if cb is None:
            nd = numpy_dtype(self.ne_dtype)
            names = ("J_dirs", "dirs", "weights", "c_shape_coef", "c_pair_W", "c_s", "c_zc", "c_anc_ext")
            cb = {n: getattr(self, n).numpy().astype(nd) for n in names}
            for n in ("J_dirs", "dirs"):  # two zero columns: see the rhs rows
                cb[n] = np.concatenate([cb[n], np.zeros((*cb[n].shape[:-1], 2), nd)], -1)
            cb["c_pair_coef_T"] = self.c_pair_coef.numpy().T.astype(nd, order="C")
            for n in ("c_shape_cols", "c_pair_slot", "c_pair_joint", "c_ut_gather", "c_ap_k", "c_ap_l", "c_ap_off",
                      "c_tri_ge", "c_tri_k", "par_idx"):
                cb[n] = getattr(self, n).numpy()
            # the scatters run in torch (on tensors sharing the arrays' memory): its index_add_ beats
            # numpy's add.at and bincount; every scatter into H (ancestor-pair blocks, chunk Grams, traces) is one
            cb["h_flat"] = torch.cat([self.c_ap_flat, self.c_gr_flat])
            cb["c_tri_ap"], cb["c_nrow"] = self.c_tri_ap, self.c_nrow
            cb["dtype"] = nd
            for n in ("dirs", "J_dirs", "J_template", "v_template"):
                cb[n + "64"] = np.ascontiguousarray(getattr(self, n).numpy(), np.float64)
            cb["kernel"] = kernels.kernel_layout(np.asarray([-1] + self.parents.tolist()[1:]), self.weights.numpy())
            self._ne_cache = cb
        return cb

    def pose_state(self, x: torch.Tensor, rot: torch.Tensor | None = None) -> PoseState:
        """Forward intermediates for packed parameters BxP (reused by :meth:`normal_equations_slots`);
        ``rot``: the local rotations Bx55x3x3 of ``x``'s axis-angles when the caller has them."""
        return self._pose(x, rot)

    def cost(self, state: PoseState, targets_s: torch.Tensor, sw_s: torch.Tensor) -> torch.Tensor:
        """B weighted sums of squares of a :class:`PoseState` against slot-ordered targets BxLx3
        and square-root weights BxL."""
        r = (_host_array(state.verts, self.dtype) - _host_array(targets_s, self.dtype)) * _host_array(sw_s, self.dtype)[..., None]
        return torch.from_numpy((r * r).sum((1, 2)))

    def squared_residuals(self, state: PoseState, targets_s: torch.Tensor) -> np.ndarray:
        """BxL squared distances (m^2, float64 numpy) of a :class:`PoseState`'s slots to slot-ordered
        targets BxLx3."""
        d = _host_array(state.verts, self.dtype) - _host_array(targets_s, self.dtype)
        return (d * d).sum(-1)

    def normal_equations(self, x: torch.Tensor, targets: torch.Tensor, sw: torch.Tensor):
        """Normal equations w.r.t. the packed parameters (cost B, H BxPxP, g BxP) for
        landmark-ordered targets BxMx3 and square-root weights BxM (a reference for tests:
        the solver works in the world frame of :meth:`normal_equations_slots`)."""
        x = x.to(self.dtype)
        st = self._pose(x)
        c, H, g, _ = self.normal_equations_slots(
            x, self.to_slots(targets).to(self.dtype), self.to_slots(sw, pad_zero=True).to(self.dtype), st
        )
        # delta_k = M_k dtheta_k with M_k = R_par(k) J_l(theta_k): H_theta = M^T H_delta M, g_theta = M^T g_delta
        B, J = x.shape[0], NUM_JOINTS
        Mk = (self._rpar(st.R) @ left_jacobian_so3(st.theta)).to(H.dtype)
        sl = slice(3, 3 + 3 * J)
        H, g = H.clone(), g.clone()
        H[:, :, sl] = (H[:, :, sl].reshape(B, -1, J, 1, 3) @ Mk.unsqueeze(1)).reshape(B, -1, 3 * J)
        H[:, sl, :] = torch.einsum("bjqp,bjqc->bjpc", Mk, H[:, sl, :].reshape(B, J, 3, -1)).reshape(B, 3 * J, -1)
        g[:, sl] = (Mk.transpose(-1, -2) @ g[:, sl].reshape(B, J, 3, 1)).reshape(B, -1)
        return c, H, g

    def step_map(self, theta: torch.Tensor, R: torch.Tensor, R_par: torch.Tensor | None = None) -> torch.Tensor:
        """Bx55x3x3 ``M_k^-1 = J_l(theta_k)^-1 R_par(k)^T`` for axis-angles Bx55x3 and world rotations
        Bx55x3x3: the axis-angle change ``dtheta_k = M_k^-1 delta_k`` that rotates joint k's subtree
        by the small world-frame angle ``delta_k`` (to first order). ``R_par``: the parents' world
        rotations when the caller has them."""
        R_par = self._rpar(R) if R_par is None else R_par
        return inverse_left_jacobian_so3(theta) @ R_par.transpose(-1, -2)

    @staticmethod
    def params_step(step: torch.Tensor, Minv: torch.Tensor) -> torch.Tensor:
        """A step BxP with world-frame pose increments -> the same step in packed parameters."""
        B, J = step.shape[0], NUM_JOINTS
        s = _host_array(step, step.dtype)
        out = s.copy()
        out[:, 3 : 3 + 3 * J] = (_host_array(Minv, step.dtype) @ s[:, 3 : 3 + 3 * J].reshape(B, J, 3, 1)).reshape(B, 3 * J)
        return torch.from_numpy(out).to(step.device)

    def normal_equations_slots(self, x: torch.Tensor, targets_s: torch.Tensor, sw_s: torch.Tensor, state: PoseState | None = None):
        """Gauss-Newton normal equations of ``sum_i sw_i^2 |v_i(x) - y_i|^2`` (slot order), with the
        pose in the *world frame*: the unknowns are ``[transl | delta_0 .. delta_54 | coeffs]``, ``delta_k``
        a small rotation of joint k's subtree about the joint, in world axes (``dv_i/d delta_k = -[u_ik]x``).

        Returns:
            cost B (weighted sum of squares, float64), H BxPxP (``J^T W J``) and g BxP (``J^T W r``)
            in ``ne_dtype`` (float64 on the dense pose-corrective path), and the float64 step map Bx55x3x3 of
            :meth:`step_map` (``dtheta_k = Minv_k delta_k``, see :meth:`params_step`).

        Without pose correctives this never forms the Jacobian: ``sum_i J_ik^T J_il = tr(Q_kl) I - Q_kl^T``
        with ``Q_kl = sum_i u_ik u_il^T`` over the lever arms (one row per landmark, not three). Per chunk,
        one GEMM gives the Gram of its rows ``[sw v | sw s | sw u_ik (explicit joints)]`` and their
        products with ``[sw Js | r | sw]``; the moment parts are summed up the tree (every joint on the
        cover path of a chunk sees ``u = v - s P_k``), the explicit parts are scattered. The world frame
        spares the left Jacobian and the block-diagonal products a parametrisation by axis-angles needs.
        With pose correctives it falls back to the dense Jacobian.
        """
        B, L = targets_s.shape[:2]
        sw = sw_s
        x = x.to(self.dtype)
        st = state if state is not None else self._pose(x)
        theta, rot, P, R, rel, t, A, verts, joints = st.astuple()
        if self.posedirs is not None:
            Minv = self.step_map(theta, R)
            jac = self._dense_jacobian(x, theta, rot, P, R, rel, t)
            J = NUM_JOINTS
            jac[..., 3 : 3 + 3 * J] = (jac[..., 3 : 3 + 3 * J].reshape(B, L, 3, J, 1, 3) @ Minv.unsqueeze(1).unsqueeze(1)).reshape(B, L, 3, 3 * J)
            r = ((verts - targets_s) * sw.unsqueeze(-1)).reshape(B, 3 * L)
            Jw = (jac * sw[..., None, None]).reshape(B, 3 * L, -1)
            Jt = Jw.transpose(1, 2)
            f64 = torch.float64
            return (r * r).sum(1).to(f64), (Jt @ Jw).to(f64), (Jt @ r.unsqueeze(-1)).squeeze(-1).to(f64), Minv
        return self._normal_equations_host(x, targets_s, sw, st)

    def _normal_equations_host(self, x, targets_s, sw_s, st: PoseState):
        """:meth:`normal_equations_slots` without pose correctives, on the host: the compiled kernel of
        :mod:`~omnifit_model.fitting.kernels` where numba is installed (``compiled``), else numpy."""
        if not self.compiled:
            return self._normal_equations_numpy(x, targets_s, sw_s, st)
        cb = self._ne_buffers()
        f64 = lambda a: _host_array(a, self.dtype)  # noqa: E731
        cost, H, g, Minv = kernels.normal_equations(cb["kernel"], *(f64(a) for a in (x, st.P, st.R, st.rel, st.t, st.verts, targets_s, sw_s)),
                                                    cb["dirs64"], cb["J_dirs64"])
        nd = cb["dtype"]
        f = torch.from_numpy
        return f(cost), f(H.astype(nd, copy=False)), f(g.astype(nd, copy=False)), f(Minv)

    def _normal_equations_numpy(self, x, targets_s, sw_s, st: PoseState):
        """:meth:`normal_equations_slots` without pose correctives, in numpy (the reference of the
        compiled kernel, and its fallback)."""
        cb = self._ne_buffers()
        nd = cb["dtype"]
        f64 = lambda a: _host_array(a, self.dtype)  # noqa: E731
        theta, P, R, rel, A, verts = (f64(a) for a in (st.theta, st.P, st.R, st.rel, st.A, st.verts))
        tT = f64(st.t).transpose(0, 2, 1)  # Bx3xL (the state's t is a view of it)
        xn, tg, swn = f64(x), f64(targets_s), f64(sw_s)
        B, L = tg.shape[:2]
        r64 = (verts - tg) * swn[..., None]  # BxLx3, float64
        cost = (r64 * r64).sum((1, 2))
        v = verts - xn[:, None, :3]  # posed slots without the translation, the frame of P
        R_par = R[:, cb["par_idx"]]
        R_par[:, 0] = np.eye(3)
        Minv = inverse_left_jacobian_so3(theta) @ R_par.swapaxes(-1, -2)  # float64, as the steps it maps
        dR = (R_par - R).astype(nd)
        r, sw, P, rel, tT, A, v = (a.astype(nd) for a in (r64, swn, P, rel, tT, A, v))
        J = NUM_JOINTS
        G, rmax, ce = self.slot_shape
        nc = 4 + 3 * ce
        K = self.dirs.shape[-1]
        Pn = 3 + 3 * J + K
        # -- rhs rows (one per landmark and axis a): [sw_i Js_i[a, :] | r_i[a] | sw_i] -----------------
        # shape Jacobian Js_i = T_i dirs_i + sum_k W_ik D_k, D_k = (R_par(k) - R_k) Jdirs_k (the rest joints
        # move with the coefficients); on a chunk's cover path W_ik = s_i, so that part is s_i E_cover with
        # E_j = sum of D_k along j's root path
        # (the directions carry two zero columns, so that the products land straight in the rhs layout)
        Dx = cb["c_anc_ext"] @ (dR @ cb["J_dirs"]).reshape(B, J, 3 * (K + 2))  # [E; D]
        swc = cb["c_shape_coef"] * sw.reshape(B, G, rmax, 1)  # BxGxrmaxx(1+ce)
        rhs = (swc @ Dx[:, cb["c_shape_cols"]]).reshape(B, L, 3, K + 2)  # BxLx3x(K+2)
        # sw_i T_i, slot-major (LxBx3x3): the blended rotations again by one GEMM (cheaper than transposing A)
        Tw = (cb["weights"] @ rel[..., :3].transpose(1, 0, 2, 3).reshape(J, 9 * B)).reshape(L, B, 3, 3) * sw.T[:, :, None, None]
        rhs += (Tw.reshape(L, 3 * B, 3) @ cb["dirs"]).reshape(L, B, 3, K + 2).transpose(1, 0, 2, 3)  # one GEMM per slot
        rhs[..., K] = r
        rhs[..., K + 1] = sw[..., None]
        # -- lever-arm rows U~_i = [sw v_i | sw s_i | sw u_ik for the chunk's explicit joints k] -----------
        # u_ik = sum_{d in sub(k)} w_id x_id - W_ik P_k = A_ik [t_i; 1] - W_ik P_k, A_ik the partially
        # blended transform (one GEMM over every (slot, explicit joint) pair with W_ik > 0)
        swp = sw[:, cb["c_pair_slot"]]
        npair = swp.shape[1]
        # coordinate-major (Bx3x4xnpair, Bx3xnpair), as the forward's skinning
        Ap = (rel.reshape(B, J, 12).transpose(0, 2, 1) @ cb["c_pair_coef_T"]).reshape(B, 3, 4, npair)
        upT = (Ap[:, :, :3] * tT[:, None][..., cb["c_pair_slot"]]).sum(2) + Ap[:, :, 3]
        up = (upT.transpose(0, 2, 1) - cb["c_pair_W"][:, None] * P[:, cb["c_pair_joint"]]) * swp[..., None]
        # U~ transposed (rows: the chunk's columns, one column per slot), gathered in one go
        src = np.concatenate([(v * sw[..., None]).transpose(0, 2, 1).reshape(B, -1), sw * cb["c_s"], up.reshape(B, -1),
                              np.zeros((B, 3), nd)], 1)
        UtT = src[:, cb["c_ut_gather"]].reshape(B * G, nc, rmax)
        Gr = (UtT @ UtT.transpose(0, 2, 1)).reshape(B, G, nc, nc)
        Nr = (UtT @ rhs.reshape(B * G, rmax, 3 * (K + 2))).reshape(B, G * nc, 3 * (K + 2))
        # -- pose-pose: sum_i J_ik^T J_il = tr(Q_kl) I - Q_kl^T with Q_kl = sum_i u_ik u_il^T ------------
        # (a) k above or at l, both on the cover path of the chunk: sum over the chunks below l of
        #     sw^2 (v - s P_k)(v - s P_l)^T = Mvv - Mvs P_l^T - P_k (Mvs - Mss P_l)^T (moments of l)
        Mg = (cb["c_zc"] @ Gr[:, :, :4].reshape(B, G, -1)).reshape(B, J, 4, nc)
        a_l = Mg[:, :, :3, :3] - Mg[:, :, :3, 3:4] * P[:, :, None, :]
        b_l = Mg[:, :, :3, 3] - Mg[:, :, 3, 3:4] * P
        Qap = a_l[:, cb["c_ap_l"]] - P[:, cb["c_ap_k"], :, None] * b_l[:, cb["c_ap_l"], None, :]
        # (b) k on the cover path, l an explicit joint: sum sw^2 (v - s P_k) u_l^T
        Gme = Gr[:, :, :4, 4:].reshape(B, G, 4, ce, 3).transpose(0, 1, 3, 2, 4).reshape(B, G * ce, 4, 3)
        Gt = Gme[:, cb["c_tri_ge"]]
        Qf = np.ascontiguousarray(Qap).reshape(B, -1)  # (a fancy-indexed result need not be C-ordered: add in place into a flat view)
        torch.from_numpy(Qf).index_add_(1, cb["c_tri_ap"], torch.from_numpy(
            np.ascontiguousarray(Gt[:, :, :3] - P[:, cb["c_tri_k"], :, None] * Gt[:, :, 3:4]).reshape(B, -1)))
        Qap = Qf.reshape(Qap.shape)
        eye = np.eye(3, dtype=nd)
        tr = np.trace(Qap, axis1=-2, axis2=-1)[..., None, None] * eye
        # (c) both explicit joints of a chunk: tr(Q_kl) I - Q_kl^T from the explicit block of the chunk's Gram
        # (padding entries go to the spare element). The Gram entry ((e', a), (e, a)) lands on the diagonal of
        # block (e, e'), where tr Q_{e e'} = tr Q_{e' e} goes: the traces are added before the scatter.
        # (a), (b) and (c) go into H in one scatter.
        Me = -Gr[:, :, 4:, 4:].reshape(B, G, ce, 3, ce, 3)
        st6 = Me.strides
        dg = np.lib.stride_tricks.as_strided(Me, (B, G, ce, ce, 3), (*st6[:3], st6[4], st6[3] + st6[5]))  # the (a, a) entries
        dg -= dg.sum(-1, keepdims=True)
        vals = np.concatenate([(tr - Qap.transpose(0, 1, 3, 2)).reshape(B, -1), (tr - Qap)[:, cb["c_ap_off"]].reshape(B, -1),
                               Me.reshape(B, -1)], 1)
        Hbuf = torch.zeros(B, (Pn + 1) ** 2, dtype=self.ne_dtype).index_add_(1, cb["h_flat"], torch.from_numpy(vals))
        H = Hbuf.numpy().reshape(B, Pn + 1, Pn + 1)[:, :Pn, :Pn]  # the last element collects what belongs nowhere
        # -- N_k = sum_i u_ik rhs_i^T (pose-shape, gradient, pose-translation) ----------------------------
        # cover paths: sum sw (v - s P_k) rhs^T from the moment rows; explicit joints: their own rows
        Mn = (cb["c_zc"] @ Nr.reshape(B, G, nc, -1)[:, :, :4].reshape(B, G, -1)).reshape(B, J, 4, 3, K + 2)
        N = torch.zeros(B, 3 * (J + 2), 3 * (K + 2), dtype=self.ne_dtype).index_add_(1, cb["c_nrow"], torch.from_numpy(np.ascontiguousarray(Nr))).numpy()
        N = N[:, : 3 * J].reshape(B, J, 3, 3, K + 2) + (Mn[:, :, :3] - P[:, :, :, None, None] * Mn[:, :, 3:4])
        # sum_i [u_ik]x rhs_i = sum_i u_ik x rhs_i: pose-shape, pose gradient and (last column) pose-translation
        # (u x rhs)_p = (N - N^T)[q, r] for (p, q, r) = (0, 1, 2), (1, 2, 0), (2, 0, 1): flat entries 5, 6, 1 of the 3x3
        cross = (N - N.swapaxes(2, 3)).reshape(B, J, 9, K + 2)[:, :, [5, 6, 1]]  # BxJx3x(K+2)
        # shape-shape and shape gradient from one Gram of the rhs rows; translation rows by a sum
        rf = rhs.reshape(B, L * 3, K + 2)
        rft = torch.from_numpy(rf)
        Hs = (rft.transpose(1, 2) @ rft[..., : K + 1]).numpy()  # (K+2)x(K+1): [Hss | gs] and the sw row (torch: BLAS takes the transpose)
        St = (sw[:, None] @ rhs.reshape(B, L, 3 * (K + 2))).reshape(B, 3, K + 2)  # sum_i sw_i rhs_i
        H[:, [0, 1, 2], [0, 1, 2]] = St[:, :, K + 1]
        H[:, :3, 3 : 3 + 3 * J] = -skew(N[:, :, :, 0, K + 1]).transpose(0, 2, 1, 3).reshape(B, 3, 3 * J)  # sum_i sw_i (-[u_ik]x)
        H[:, :3, 3 + 3 * J :] = St[:, :, :K]
        H[:, 3 : 3 + 3 * J, 3 + 3 * J :] = cross[..., :K].reshape(B, 3 * J, K)
        H[:, 3 + 3 * J :, 3 + 3 * J :] = Hs[:, :K, :K]
        H[:, 3:, :3] = H[:, :3, 3:].transpose(0, 2, 1)
        H[:, 3 + 3 * J :, 3 : 3 + 3 * J] = H[:, 3 : 3 + 3 * J, 3 + 3 * J :].transpose(0, 2, 1)
        g = np.concatenate([St[:, :, K], cross[..., K].reshape(B, -1), Hs[:, :K, K]], 1)
        f = torch.from_numpy
        return f(cost), f(H), f(g), f(Minv)
