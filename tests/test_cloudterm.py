"""The cloud term's kernels (omnifit_model.fitting.cloudterm) on the real open body model: matches, normals, rows."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from omnifit_data.body.geometry import vertex_normals
from omnifit_model.fitting import cloudterm as ct
from omnifit_model.fitting.jacobian import SubsetKinematics, pack_params, unpack_params
from omnifit_model.fitting.so3 import left_jacobian_so3
from omnifit_model.testing.bodies import offset_surface_points, random_bodies


@pytest.fixture(scope="module")
def posed(open_model):
    """Two random bodies (float64), their packed parameters and landmark-subset pose state, and a cloud 1-2 cm off each."""
    m = copy.deepcopy(open_model).double()  # a float64 copy (Module.double() converts in place)
    g = torch.Generator().manual_seed(5)
    p = random_bodies(m, 2, g, max_angle=math.pi / 6)
    kin = SubsetKinematics(m, m.landmarks(600).indices)
    x = pack_params(p, kin.num_coeffs).double()
    st = kin.pose_state(x)
    with torch.no_grad():
        V = m(p).vertices.numpy()
    cloud = offset_surface_points(m, p, 1500, g, offset=(0.01, 0.02)).double().numpy()
    return m, x, st, V, cloud


def test_mesh_graph_lists_each_vertexs_faces(open_model):
    f = np.asarray(open_model.faces)
    gr = ct.mesh_graph(f, open_model.num_vertices)
    for v in (0, 1234, open_model.num_vertices - 1):
        assert sorted(gr.vf_idx[gr.vf_ptr[v] : gr.vf_ptr[v + 1]].tolist()) == np.flatnonzero((f == v).any(1)).tolist()
    assert gr.vf_ptr[-1] == f.size


@pytest.fixture(scope="module")
def moved(posed):
    """The posed bodies moved by 2 cm and turned by 3 degrees (the cloud stays): many points' nearest vertices change,
    some to another limb; and a few points far from the body."""
    m, x, st, V, cloud = posed
    a = math.radians(3.0)
    Rz = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
    V2 = (V - V.mean(1, keepdims=True)) @ Rz.T + V.mean(1, keepdims=True) + np.array([0.02, 0.0, -0.01])
    c = cloud.copy()
    c[:, :20] += np.random.default_rng(1).normal(0.0, 0.4, (len(c), 20, 3))
    return V2, c


def test_match_is_the_nearest_vertex(posed, moved):
    """The grid search finds each point's nearest vertex (against a KD-tree), the mesh's normal there and the exact
    offsets; points with no vertex within reach are left unmatched."""
    m = posed[0]
    V2, cloud = moved
    gr = ct.mesh_graph(np.asarray(m.faces), m.num_vertices)
    reach = 0.2
    j, n, r, d2 = ct.match(gr, V2, cloud, reach)
    dn = np.stack([cKDTree(V2[b]).query(cloud[b])[0] for b in range(len(V2))])
    far = dn > reach
    assert 0 < far.sum() < 40 and (j[far] == -1).all() and np.isinf(d2[far]).all() and (r[far] == 0).all()
    np.testing.assert_allclose(np.sqrt(d2[~far]), dn[~far], rtol=0, atol=1e-12)  # as close as the nearest vertex
    assert (j == ct.nearest_vertices(V2, cloud))[~far].mean() > 0.999  # the same vertex, but for exact ties
    for b in range(len(V2)):
        ok = ~far[b]
        nv = vertex_normals(V2[b], m.faces)[j[b][ok]]
        np.testing.assert_allclose(n[b][ok], nv, atol=1e-9)
        np.testing.assert_allclose(r[b][ok], ((cloud[b][ok] - V2[b][j[b][ok]]) * nv).sum(1), atol=1e-9)
    assert float(np.median(r[~far])) > 0.0  # the cloud lies outside the body
    j_all, _, _, d2_all = ct.match(gr, V2, cloud)  # no reach: every point matched
    assert (j_all >= 0).all()
    np.testing.assert_allclose(np.sqrt(d2_all), dn, rtol=0, atol=1e-12)


def test_match_numpy_fallback_agrees(posed, moved, monkeypatch):
    m = posed[0]
    V2, cloud = moved
    gr = ct.mesh_graph(np.asarray(m.faces), m.num_vertices)
    a = ct.match(gr, V2, cloud, 0.2)
    monkeypatch.setattr(ct, "_match_compiled", None)
    b = ct.match(gr, V2, cloud, 0.2)
    assert (a[0] == b[0]).mean() > 0.999
    same = a[0] == b[0]
    for u, w in zip(a[1:], b[1:]):
        np.testing.assert_allclose(u[same], w[same], atol=1e-9)


def test_plane_rows_are_the_derivatives_of_the_normal_offsets(posed, monkeypatch):
    """Rows against central differences of the model's own forward (packed axis-angles: the rows' world-frame pose
    columns times R_par(k) J_l(theta_k)); the compiled kernel against the numpy reference."""
    m, x, st, V, cloud = posed
    lay = ct.rows_layout(m)
    rng = np.random.default_rng(0)
    vids = rng.choice(m.num_vertices, 40, replace=False)
    nrm = rng.normal(size=(40, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    b = 1
    args = (lay, vids, nrm, x[b, 168:].numpy(), st.R[b].numpy(), st.P[b].numpy(), st.rel[b].numpy())
    rows = ct.plane_rows(*args)
    assert rows.shape == (40, 3 + 66 + m.num_betas)
    monkeypatch.setattr(ct, "_rows_compiled", None)
    np.testing.assert_allclose(ct.plane_rows(*args), rows, atol=1e-12)

    def offsets(xx):
        with torch.no_grad():
            v = m(unpack_params(xx, m.num_betas)).vertices[b, vids].numpy()
        return (v * nrm).sum(1)

    cols = np.r_[0:69, 168 : 168 + m.num_betas]
    fd = np.empty((40, cols.size))
    h = 1e-6
    for c, i in enumerate(cols):
        xp, xm = x.clone(), x.clone()
        xp[b, i] += h
        xm[b, i] -= h
        fd[:, c] = (offsets(xp) - offsets(xm)) / (2 * h)
    R = st.R[b].numpy()
    Rp = R[[0] + m.parents.tolist()[1:]]
    Rp[0] = np.eye(3)
    Jl = left_jacobian_so3(st.theta[b]).numpy()
    aa = rows.copy()
    for k in range(22):
        aa[:, 3 + 3 * k : 6 + 3 * k] = rows[:, 3 + 3 * k : 6 + 3 * k] @ (Rp[k] @ Jl[k])
    np.testing.assert_allclose(aa, fd, atol=1e-7)
    assert float(np.abs(fd).max()) > 0.5  # not all zeros
