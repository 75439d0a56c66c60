"""Clothing: outfits, refined topology, offsets posed with the body's skinning, drapes, acceptance numbers."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from omnifit_data.body import BodyParams
from omnifit_data.synth.clothing import (
    CLOTHING_PRESETS,
    GARMENTS,
    Outfit,
    clothing_report,
    dress,
    dress_layers,
    dressing_stats,
    make_outfit,
    measure_preset,
    sample_outfit,
)
from omnifit_data.synth.clothing.bodymap import body_map, refine_topology
from omnifit_data.synth.poses import KEY_POSES

TIGHT = ("tshirt", "tank_top", "long_sleeve", "leggings", "shorts", "trousers")
LOOSE = ("hoodie", "jacket", "coat", "wide_trousers")


def _params(model, key: str = "stand_relaxed", seed: int = 0, yaw: float = 0.4) -> BodyParams:
    rng = np.random.default_rng(seed)
    full = np.zeros((55, 3))
    full[:22] = KEY_POSES[key].body
    from scipy.spatial.transform import Rotation

    full[0] = (Rotation.from_euler("y", yaw) * Rotation.from_rotvec(full[0])).as_rotvec()
    t = lambda a: torch.as_tensor(np.asarray(a)[None], dtype=model.dtype)  # noqa: E731
    betas = np.clip(rng.normal(size=model.num_betas), -2, 2)
    return BodyParams.from_full_pose(t(full), t(betas), t(np.zeros(model.num_expression)), t([0.1, 0.9, -0.2]))


def _dress(model, garments, key="stand_relaxed", seed=0):
    rng = np.random.default_rng(seed)
    return dress_layers(rng, make_outfit(rng, garments), model, _params(model, key, seed))


@pytest.fixture(scope="module")
def reports(open_model):
    return {
        "cape_like": measure_preset(open_model, "cape_like", range(4), "daily"),
        "4ddress_like": measure_preset(open_model, "4ddress_like", range(4), "diverse"),
    }


def test_catalogue_and_presets():
    kinds = {g.name: g for g in GARMENTS.values()}
    for name in TIGHT + LOOSE + ("skirt", "dress", "hair_short", "hair_long", "hair_bun", "shoes"):
        assert name in kinds
    assert all(not GARMENTS[g].loose for g in TIGHT) and all(GARMENTS[g].loose for g in LOOSE)
    rng = np.random.default_rng(0)
    cape = [sample_outfit(rng, "cape_like") for _ in range(40)]
    loose = [sample_outfit(rng, "4ddress_like") for _ in range(40)]
    for o in cape:
        body = [g for g in o.garments if GARMENTS[g].kind in ("top", "bottom", "tube")]
        assert body and all(not GARMENTS[g].loose for g in body)
    for o in loose:
        assert any(GARMENTS[g].loose for g in o.garments)
    styles = {g for o in loose for g in o.garments}
    assert {"skirt", "dress", "coat", "wide_trousers"} <= styles


def test_outfit_json_and_determinism():
    a = sample_outfit(np.random.default_rng(4), "4ddress_like")
    b = sample_outfit(np.random.default_rng(4), "4ddress_like")
    assert a.to_json() == b.to_json()
    c = Outfit.from_dict(json.loads(a.to_json()))
    assert c.to_json() == a.to_json()


def test_bad_inputs(open_model):
    with pytest.raises(ValueError, match="cape_like"):
        sample_outfit(np.random.default_rng(0), "ballgown")
    with pytest.raises(ValueError, match="tshirt"):
        make_outfit(np.random.default_rng(0), ["tshirt", "toga"])
    with pytest.raises(ValueError, match="params"):
        Outfit(("tshirt",), {}, {})
    with pytest.raises(ValueError, match="at most one"):
        make_outfit(np.random.default_rng(0), ["skirt", "dress"])
    outfit = make_outfit(np.random.default_rng(0), ["tshirt"])
    two = BodyParams.cat([_params(open_model), _params(open_model)])
    with pytest.raises(ValueError, match="batch of 1"):
        dress(np.random.default_rng(0), outfit, open_model, two)
    with pytest.raises(TypeError):
        dress(np.random.default_rng(0), {"garments": ["tshirt"]}, open_model, _params(open_model))


def test_refinement_is_watertight_and_fine(open_model):
    import trimesh

    bm = body_map(open_model)
    v = bm.S @ open_model.v_template.numpy().astype(np.float64)
    mesh = trimesh.Trimesh(v, bm.faces, process=False)
    body = trimesh.Trimesh(open_model.v_template.numpy(), open_model.faces, process=False)
    assert mesh.is_watertight and mesh.euler_number == body.euler_number
    assert np.isclose(mesh.area, body.area, rtol=1e-9)  # midpoint refinement keeps the surface
    assert bm.N > 1.5 * bm.V
    e = mesh.edges_unique_length
    torso = ~(bm.head | bm.hands)[mesh.edges_unique].any(1)
    assert np.median(e[torso]) < 0.013  # ~1 cm edges where wrinkles live
    # a refined single triangle and a neighbour: 4 + 2 faces, no T-junctions
    S, f = refine_topology(4, np.array([[0, 1, 2], [2, 1, 3]]), np.array([True, False]))
    assert S.shape == (7, 4) and len(f) == 6
    assert trimesh.Trimesh(np.random.default_rng(0).normal(size=(7, 3)), f, process=False).is_winding_consistent


def test_dress_deterministic_and_valid(open_model):
    a = _dress(open_model, ["shoes", "trousers", "tshirt", "hair_long"], "walk_contact", seed=3).mesh
    b = _dress(open_model, ["shoes", "trousers", "tshirt", "hair_long"], "walk_contact", seed=3).mesh
    for name in ("vertices", "faces", "vertex_colors", "face_part"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert a.vertices.dtype == np.float32 and a.vertex_colors.dtype == np.uint8
    assert a.faces.min() >= 0 and a.faces.max() < len(a.vertices)
    assert np.unique(a.faces).size == len(a.vertices)  # no unreferenced vertices
    assert set(np.unique(a.face_part)) <= set(range(len(a.parts) + 1))
    assert {1, 2, 3, 4} <= set(np.unique(a.face_part).tolist())  # every part has faces
    json.dumps(a.meta)
    c = _dress(open_model, ["shoes", "trousers", "tshirt", "hair_long"], "walk_contact", seed=4).mesh
    assert not np.array_equal(a.vertex_colors, c.vertex_colors[: len(a.vertex_colors)]) or len(a.vertices) != len(c.vertices)


def test_uncovered_skin_is_the_posed_body(open_model):
    """Garment vertices are skinned with the body's weights: where there is no offset the clothed
    surface coincides with the body model's own output."""
    params = _params(open_model, "walk_push", seed=2)
    rng = np.random.default_rng(2)
    L = dress_layers(rng, make_outfit(rng, ["shorts", "tank_top"]), open_model, params)
    with torch.no_grad():
        body = open_model(params).vertices[0].numpy().astype(np.float64)
    V = len(body)
    assert np.allclose(L.body_vertices, body, atol=2e-5)
    free = L.offset[:V] == 0
    assert free.sum() > 2000
    assert np.allclose(L.surface_vertices[:V][free], body[free], atol=2e-5)
    covered = L.offset[:V] > 0.003
    d = np.linalg.norm(L.surface_vertices[:V] - body, axis=1)
    assert np.all(d[covered] > 0.002) and d.max() < 0.025


@pytest.mark.parametrize("garments,lo,hi", [
    (["trousers", "tshirt"], 0.003, 0.02),
    (["leggings", "long_sleeve"], 0.003, 0.02),
    (["shorts", "tank_top"], 0.003, 0.02),
    (["wide_trousers", "jacket"], 0.02, 0.08),
    (["trousers", "hoodie"], 0.02, 0.08),
])
def test_offsets_per_garment(open_model, garments, lo, hi):
    st = dressing_stats(_dress(open_model, garments, "stand_relaxed", seed=1))
    for g in garments:
        d = st["garments"][g]
        if g == "trousers" and GARMENTS[garments[1]].loose:
            continue  # mostly hidden under the loose top's hem
        assert lo <= d["mean_offset_m"] <= hi, (g, d)
        assert d["max_offset_m"] <= GARMENTS[g].max_offset + 1e-9
    assert st["outside_share"] <= 0.01


def test_skirt_bridges_the_legs(open_model):
    for key in ("walk_contact", "sit_chair", "stand_wide"):
        L = _dress(open_model, ["tshirt", "skirt"], key, seed=5)
        assert L.tube is not None and L.tube_covered.sum() > 300
        st = dressing_stats(L)
        assert st["outside_tube"] <= 0.02 * L.tube_covered.sum(), key
        # one tube around both legs: thigh vertices of both sides are hidden inside it
        bm = body_map(open_model)
        thigh = (bm.y[: bm.V] < bm.levels["crotch"]) & (bm.y[: bm.V] > bm.levels["knee"] + 0.1)
        left, right = thigh & (bm.x[: bm.V] > 0), thigh & (bm.x[: bm.V] < 0)
        if key != "sit_chair":
            assert L.tube_covered[left].mean() > 0.5 and L.tube_covered[right].mean() > 0.5, key
        # hidden faces are dropped from the clothed mesh
        assert L.mesh.meta["dropped_faces"] > 500


def test_acceptance_numbers(reports):
    """Body under the clothes (winding-number inside test), loose differs from tight."""
    cape, loose = reports["cape_like"], reports["4ddress_like"]
    assert cape["outside_share"] <= 0.01 and cape["outside_share_max"] <= 0.02
    assert loose["outside_share"] <= 0.02
    assert loose["mean_body_to_cloth_m"] > 2.0 * cape["mean_body_to_cloth_m"]
    assert 0.003 < cape["mean_body_to_cloth_m"] < 0.02
    for rep in (cape, loose):
        for g, d in rep["garments"].items():
            assert 0.0 < d["mean_offset_m"] <= d["max_offset_m"], g


def test_report_accepts_a_body_model(open_model):
    r = clothing_report(open_model, "cape_like", num_samples=1)
    assert r["samples"] == 1 and 0.0 <= r["outside_share"] <= 1.0
    with pytest.raises(ValueError):
        clothing_report([])
    assert CLOTHING_PRESETS == ("cape_like", "4ddress_like")


def test_model_agnostic_on_tiny_fixture(tiny_npz):
    """Any SMPL-X-layout file works (the tiny fixture: 55 cubes, with pose correctives)."""
    from omnifit_data.body import load_body_model
    from omnifit_data.synth.poses import sample_pose

    m = load_body_model(tiny_npz)
    rng = np.random.default_rng(0)
    pose = sample_pose(rng, "diverse", m)
    t = lambda a: torch.as_tensor(np.asarray(a)[None], dtype=m.dtype)  # noqa: E731
    params = BodyParams.from_full_pose(t(pose.full_pose), t(np.zeros(m.num_betas)), t(np.zeros(m.num_expression)), t([0, 0, 0]))
    L = dress_layers(rng, make_outfit(rng, ["shoes", "trousers", "hoodie", "skirt", "hair_bun"]), m, params)
    with torch.no_grad():
        body = m(params).vertices[0].numpy()
    assert np.allclose(L.body_vertices, body, atol=1e-4)  # pose correctives included
    assert L.mesh.faces.max() < len(L.mesh.vertices) and len(L.mesh.faces) > len(m.faces)


def test_bun_sits_on_the_head(open_model):
    L = _dress(open_model, ["hair_bun"], "stand_look_side", seed=1)
    mesh = L.mesh
    k = mesh.parts.index("hair_bun") + 1
    bun = np.unique(mesh.faces[mesh.face_part == k])
    head_top = L.body_vertices[:, 1].max()
    assert bun.size > 100
    assert np.all(mesh.vertices[bun, 1] > head_top - 0.2)


def test_an_outfit_of_no_garments_is_the_bare_body(open_model):
    """``garments: []``: the dressed mesh is the body's own surface (a naked scan): skin faces only, no vertex off
    the body by more than its refined topology's midpoints."""
    from scipy.spatial import cKDTree

    mesh = _dress(open_model, []).mesh
    assert mesh.parts == () and np.all(mesh.face_part == 0)
    with torch.no_grad():
        body = open_model(_params(open_model, "stand_relaxed", 0)).vertices[0].double().numpy()
    d, _ = cKDTree(body).query(mesh.vertices)
    assert len(mesh.vertices) > 5000 and float(np.median(d)) < 0.005 and float(d.max()) < 0.03  # midpoints: ~3 mm median
