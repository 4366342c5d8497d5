"""Receiver refinement (allfreq.refine, ``--refine auto``): conforming splits, where the new vertices go, and that
the transport and the pictures follow."""

from __future__ import annotations

import math

import numpy as np
import pytest

from allfreq import refine, relight, render
from allfreq.formats import load_scene
from allfreq.mesh import load_mesh
from allfreq.precompute import Interrupted, Settings, precompute

from conftest import run_cli

#: The plate of the penumbra test: half-width and height over the floor.
PLATE, HEIGHT = 0.5, 0.08


def _boundary_length(faces: np.ndarray, vertices: np.ndarray) -> float:
    edges, face_edges = refine.unique_edges(faces)
    count = np.bincount(face_edges.reshape(-1), minlength=edges.shape[0])
    once = edges[count == 1]
    return float(np.linalg.norm(vertices[once[:, 0]] - vertices[once[:, 1]], axis=1).sum())


def test_split_is_conforming_and_keeps_the_surface():
    """A T-junction leaves an edge used by one face inside the mesh, so the length of the edges used once would
    exceed the outline's: it must equal it. The area is kept, the input vertices are untouched, every face keeps
    its orientation, and a face with two marked edges is quartered (the closure)."""
    m = load_mesh("builtin:ground?vertices=9&size=2")  # 3 × 3 vertices, 8 triangles
    rng = np.random.default_rng(1)
    for _ in range(4):
        edges, face_edges = refine.unique_edges(m.faces)
        marked = rng.random(edges.shape[0]) < 0.3
        out = refine.split_edges(m, edges, face_edges, marked)
        assert math.isclose(_boundary_length(out.faces, out.vertices), 8.0, rel_tol=1e-12)
        area = 0.5 * np.linalg.norm(np.cross(out.vertices[out.faces[:, 1]] - out.vertices[out.faces[:, 0]],
                                             out.vertices[out.faces[:, 2]] - out.vertices[out.faces[:, 0]]), axis=1)
        assert math.isclose(area.sum(), 4.0, rel_tol=1e-12) and (area > 0).all()
        up = np.cross(out.vertices[out.faces[:, 1]] - out.vertices[out.faces[:, 0]],
                      out.vertices[out.faces[:, 2]] - out.vertices[out.faces[:, 0]])[:, 1]
        assert (up > 0).all()  # the ground faces +Y, so does every new face
        np.testing.assert_array_equal(out.vertices[:m.n_vertices], m.vertices)
        np.testing.assert_allclose(np.linalg.norm(out.normals, axis=1), 1.0, atol=1e-12)
        assert np.abs(np.sum(out.normals * out.tangents, axis=1)).max() < 1e-9
        closed = refine.closure(face_edges, marked)
        assert (closed[face_edges].sum(axis=1) != 2).all() and (closed >= marked).all()
        m = out


def _plate_scene(tmp_path):
    """A 2-triangle floor (4 × 4) under a small square plate at HEIGHT: near the footprint's outline, the part of
    the sky the plate hides changes fastest."""
    plate = tmp_path / "plate.obj"
    p, h = PLATE, HEIGHT
    plate.write_text(f"v {-p} {h} {-p}\nv {-p} {h} {p}\nv {p} {h} {p}\nv {p} {h} {-p}\nf 1 2 3\nf 1 3 4\n")
    toml = tmp_path / "plate.toml"
    toml.write_text('[[objects]]\nmesh = "builtin:ground?vertices=4&size=4"\nname = "floor"\n'
                    'material = "diffuse:reflectance=0.5"\n'
                    '[[objects]]\nmesh = "plate.obj"\nname = "plate"\nmaterial = "diffuse:reflectance=0.5"\n')
    return load_scene(toml)


@pytest.fixture(scope="module")
def plate(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("plate")
    sc = _plate_scene(tmp)
    kw = dict(cube=16, keep=64, bounces=0, max_vertices=3000)
    off = precompute(sc, tmp / "off.prt", Settings(refine="off", **kw), quiet=True)
    on = precompute(sc, tmp / "on.prt", Settings(**kw), quiet=True)
    return sc, off, on, tmp


def test_new_vertices_gather_at_the_shadow_outline(plate):
    """Under an overhead point-like light the plate's shadow edge is its footprint's outline. A light-independent
    measure cannot know the light, but the floor's transport changes fastest within about HEIGHT of the outline
    (the plate hides half of the hemisphere on it, almost all of it far inside, little far outside). After the
    uniform pre-split of long edges, most vertices the transport asked for must lie within 2 × HEIGHT of the
    outline: a band of about 8% of the floor (measured: 69%)."""
    sc, off, on, _ = plate
    floor = on.objects[0]
    first = refine.presplit(sc.objects[0].mesh, sc.diagonal, 10**6).n_vertices  # the pre-split's vertices
    assert floor.meta["input_vertices"] == 4 and floor.meta["vertex_count"] > first + 300
    a, b = floor.meta["vertex_range"]
    new = on.vertices[a + first:b].astype(np.float64)
    dx, dz = np.abs(new[:, 0]) - PLATE, np.abs(new[:, 2]) - PLATE  # distance to the square's outline
    dist = np.where((dx <= 0) & (dz <= 0), -np.maximum(dx, dz), np.hypot(np.maximum(dx, 0), np.maximum(dz, 0)))
    near = dist < 2 * HEIGHT
    print(f"{near.mean():.2f} of {new.shape[0]} refined vertices within 2h of the outline")
    assert near.mean() > 0.5
    assert on.stats["input_vertices"] == 8 and on.stats["refine_passes"] >= 2


def test_input_vertices_keep_their_transport(plate):
    """Refinement only adds vertices: the input ones' transport is bit for bit the same as without it."""
    _, off, on, _ = plate
    for o_off, o_on in zip(off.objects, on.objects, strict=True):
        k = o_off.meta["vertex_count"]
        np.testing.assert_array_equal(o_on.index[:k], o_off.index[:k])
        np.testing.assert_array_equal(o_on.value[:k], o_off.value[:k])
        a = o_on.meta["vertex_range"][0]
        b = o_off.meta["vertex_range"][0]
        np.testing.assert_array_equal(on.vertices[a:a + k], off.vertices[b:b + k])


@pytest.fixture(scope="module")
def floor_error(plate):
    """``err(prt)``: a render of the floor under the sky against the per-pixel reference (relative L2)."""
    sc = plate[0]
    light = relight.Lighting("builtin:sky", 200)
    cam = render.Camera.look_at((0.0, 2.2, 2.6), (0.0, 0.0, 0.2), fov=45, size=(48, 36))
    ref = render.reference(sc, cam, light, cube=32, per_pixel=True, light_rays=0, background=False, quiet=True,
                           bounces=0,
                           spp=1)
    m = ref.sum(axis=-1) > 0

    def err(p):
        s = relight.PRTScene(p)
        img = render.render_prt(s, cam, s.relight(light), light, background=False, spp=1)
        return math.sqrt(float(((img - ref)[m] ** 2).sum() / (ref[m] ** 2).sum()))

    return err


def test_refined_render_follows_the_reference(plate, floor_error):
    """Render against the per-pixel reference over the floor under a sun: the 2-triangle floor has no shadow at
    all; refined, it is within REFINED_TOL (measured 3.9% at this size; the unrefined floor is 15% off)."""
    REFINED_TOL = 0.08
    _, off, on, _ = plate
    e_off, e_on = floor_error(off), floor_error(on)
    print(f"floor without refinement {e_off:.3f}, refined {e_on:.3f}")
    assert e_on < REFINED_TOL < e_off


def test_render_improves_with_the_budget(plate, floor_error):
    """The same floor at growing vertex budgets: render against the per-pixel reference never gets worse (each
    budget's refinement is a superset of the smaller one's first passes; ties within MONOTONE_SLACK, the
    rasterisation noise of a 48 × 36 image)."""
    MONOTONE_SLACK = 0.002
    sc, _, _, tmp = plate
    errs = []
    for budget in (200, 800, 2400, 4800):
        p = precompute(sc, tmp / f"b{budget}.prt", Settings(cube=16, keep=64, bounces=0, max_vertices=budget),
                       quiet=True)
        assert p.vertices.shape[0] <= budget
        errs.append(floor_error(p))
    print("render vs reference by budget", [round(e, 4) for e in errs])
    assert all(b <= a + MONOTONE_SLACK for a, b in zip(errs, errs[1:], strict=False))
    assert errs[-1] < 0.6 * errs[0]


def test_info_and_the_budget(plate, capsys):
    _, _, on, _ = plate
    code, out, _ = run_cli(["info", on.path], capsys)
    assert code == 0 and "(refined from 4)" in out and "refinement" in out
    assert on.vertices.shape[0] <= 3000  # --max-vertices is the total


def test_dense_scene_is_left_alone(tmp_path):
    """A mesh whose edges are already short is not refined (``auto`` finds nothing to do)."""
    p = precompute("builtin:torus_knot?vertices=20000", tmp_path / "k.prt", Settings(cube=8, keep=16, bounces=0),
                   material="diffuse", quiet=True)
    assert p.stats["refine_passes"] == 0 and p.objects[0].meta["input_vertices"] == p.vertices.shape[0]


def test_refinement_resumes_after_an_interrupt(plate, monkeypatch):
    """Interrupted during a refinement pass, the same command continues from the saved chunks and writes the
    same file as an uninterrupted run."""
    import allfreq.precompute as pc

    sc, _, on, tmp = plate
    kw = dict(cube=16, keep=64, bounces=0, max_vertices=3000, chunk=256)
    full = precompute(sc, tmp / "full.prt", Settings(**kw), quiet=True)
    real = pc.shade_chunk
    calls = {"n": 0}

    def flaky(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 4:  # past the input vertices' chunk: inside a refinement pass
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(pc, "shade_chunk", flaky)
    with pytest.raises(Interrupted):
        precompute(sc, tmp / "again.prt", Settings(**kw), quiet=True)
    monkeypatch.setattr(pc, "shade_chunk", real)
    again = precompute(sc, tmp / "again.prt", Settings(**kw), quiet=True)
    assert again.stats["resumed"]
    np.testing.assert_array_equal(again.vertices, full.vertices)
    np.testing.assert_array_equal(again.faces, full.faces)
    for a, b in zip(again.objects, full.objects, strict=True):
        np.testing.assert_array_equal(a.index, b.index)
        np.testing.assert_array_equal(a.value, b.value)


@pytest.mark.parametrize("args, match", [(["--refine", "sometimes"], "invalid choice"),
                                         (["--max-vertices", "-5"], "--max-vertices"),
                                         (["--refine-threshold", "0"], "--refine-threshold")])
def test_bad_refine_flags(tmp_path, capsys, args, match):
    code, _, err = run_cli(["precompute", "builtin:sphere?vertices=100", "--material", "diffuse", "--out",
                            tmp_path / "x.prt", *args], capsys)
    assert code == 2 and match in err and not (tmp_path / "x.prt").exists()


def test_a_lone_coarse_object_is_not_refined(tmp_path):
    """``--refine auto`` leaves a scene of one object as it is (:data:`allfreq.refine.LONE_OBJECTS`: measured
    against Mitsuba, its own shadows gained nothing), even where the mesh counts as coarse (a scene of two is
    refined as before: the plate tests above)."""
    sc = load_scene("builtin:torus_knot?vertices=2000", "diffuse")
    assert refine.is_coarse(sc.objects[0].mesh, sc.diagonal)
    p = precompute(sc, tmp_path / "k.prt", Settings(cube=8, keep=16, bounces=0), quiet=True)
    assert p.stats["refine_passes"] == 0 and p.vertices.shape[0] == sc.n_vertices
