"""One-bounce interreflection (issue 12): closed-form form factors, the furnace, colour, render vs reference."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from allfreq import bounce, prt, relight, render
from allfreq.formats import load_scene
from allfreq.precompute import Interrupted, Settings, precompute
from allfreq.visibility import RAY_EPSILON, make_backend

from conftest import blob_on_floor, run_cli

#: The gather's hit fraction against Lambert's contour formula, 1024 stratified rays per vertex: only the strata
#: the floor's outline crosses are uncertain, about 32 of them, so one vertex's estimate has a standard deviation
#: near sqrt(32 / 6) / 1024 ≈ 0.0023 (absolute). 0.01 is 4 of those; the mean over 300 vertices is unbiased to
#: well within 0.5%.
FORM_FACTOR_ABS, FORM_FACTOR_MEAN = 0.01, 0.005
#: The furnace's one-bounce radiance at the wall against the closed form (quadrature of the floor's analytic
#: radiance through the differential form factor). 256 rays per vertex: a standard deviation near
#: sqrt(16 / 6) / 256 ≈ 0.0064 of the light's radiance per vertex (as for the form factor above), so 0.03 (4.7 of
#: them) per vertex; the mean over 300 vertices also carries the floor's radiance interpolated between its
#: vertices (0.034 apart) and its visibility quantised to 6×32×32 texels: 2%.
FURNACE_ABS, FURNACE_MEAN_TOL = 0.03, 0.02
#: The wall in the floor's shadow, lit only by the floor's bounce of a one-texel light, against the closed form.
#: The sum: what an exact bounce must reach (the shadow edge interpolated between floor vertices 0.034 apart).
#: Measured 0.986 with the bounce's light blurred by 4° (relight.BOUNCE_BLUR_DEGREES); 1.41 unblurred, where the
#: truncated bounce vector is read at one texel. Per vertex, twice that of the largest value: 1,024 rays
#: (the default 256 leave a per-vertex noise of 7.5% RMS of the largest here, 0.21 at the worst of 300 vertices
#: even with --keep 2048; 1,024: 3.0% RMS, 0.09 worst) and the default N: 0.127 worst.
SHADOW_WALL_TOL = 0.1
#: Radiance may exceed the light's (1) by no more than the noise of the bounce estimate: energy is not created.
ENERGY_TOL = 0.01
#: ``render`` (bounces 1) against ``reference --bounces 1`` per pixel, diffuse blob on a 900-vertex floor under
#: the discs map: measured 1.9% (2.2% with the bounce's light unblurred; without the bounce 13.5% from the
#: reference). About twice that.
RENDER_TOL = 0.04
#: The bounce a knot standing on a floor takes from the floor under the rotated sky (the sun low, most of the
#: bounce), summed over 600 of its vertices, against the Monte Carlo reference with the full BRDFs. Measured at
#: the default weight: 0.91 (the rest: the light's M terms and what 64 slots keep; 0.89 with the bounce's light
#: unblurred, 0.91 with 6×16×16 bits and 80 slots); unweighted (1): 0.70.
#: The reference's standard error of the sum is under 0.5%.
SUN_BOUNCE_TOL = 0.12
#: The tint (colour of the bounce) against the Monte Carlo reference's per-channel ratios on a red floor.
TINT_TOL = 0.1

PLATE = "ground?vertices=900&size=1"
WALL = [[-0.5, 0.0, -0.5], [-0.5, 1.0, -0.5], [-0.5, 1.0, 0.5], [-0.5, 0.0, 0.5]]
FLOOR = [[-0.5, 0.0, -0.5], [0.5, 0.0, -0.5], [0.5, 0.0, 0.5], [-0.5, 0.0, 0.5]]


#: The plates share an edge exactly, and the floor's vertices on it lie in the wall's plane. A ray from such a
#: vertex that leaves through the wall's own boundary edge is decided differently by the two tracers: Embree
#: (embreex) counts a hit at t = 0, Mitsuba 3 does not, and the light that leaks there on Mitsuba pushes a
#: corner vertex of the albedo-1 furnace to 1.12. The closed forms below are held to Embree; the backends agree
#: on every non-degenerate ray (tests/test_visibility.py).
PLATES_BACKEND = "embree"


def _plates(tmp_path, albedo: str = "1.0", sink: float = 0.0, wide: float = 1.0):
    """A floor (y = 0, facing +Y) and a wall (x = -0.5, facing +X) sharing an edge, both unit squares.

    ``sink`` extends the wall that far below the floor (its top stays at y = 1): with a light behind the wall,
    rays from the floor's vertices on the shared edge would otherwise slip under the wall's bottom edge.
    ``wide`` scales the wall along z (the shared edge): wider than the floor, its shadow covers the floor's
    side edges too.
    """
    toml = tmp_path / "plates.toml"
    toml.write_text(f'[[objects]]\nmesh = "builtin:{PLATE}"\nname = "floor"\n'
                    f'material = "diffuse:reflectance={albedo}"\n'
                    f'[[objects]]\nmesh = "builtin:{PLATE}"\nname = "wall"\nmaterial = "diffuse:reflectance={albedo}"\n'
                    f"transform = {{ rotate = [0, 0, -90], translate = [-0.5, {0.5 - sink / 2}, 0], "
                    f"scale = [{1 + sink}, 1, {wide}] }}\n")
    sc = load_scene(toml)
    wall = sc.objects[1]
    np.testing.assert_allclose(wall.mesh.normals, np.tile([1.0, 0, 0], (wall.mesh.n_vertices, 1)), atol=1e-9)
    return sc


def _interior(sc, i):
    a, b = sc.objects[i].vertex_range
    v = sc.vertices[a:b]
    sel = (np.abs(v[:, 2]) < 0.3) & (v[:, 1] > 0.15) & (v[:, 1] < 0.85) if i == 1 else \
        (np.abs(v[:, 2]) < 0.3) & (v[:, 0] > -0.35) & (v[:, 0] < 0.35)
    return a + np.flatnonzero(sel)


def test_polygon_form_factor_closed_forms():
    # a unit disc's limit: a huge square right above the point sees everything, F -> 1
    big = np.array([[-1e4, 1, -1e4], [1e4, 1, -1e4], [1e4, 1, 1e4], [-1e4, 1, 1e4]], float)
    p, n = np.zeros((1, 3)), np.array([[0.0, 1.0, 0.0]])
    assert bounce.polygon_form_factor(p, n, big)[0] == pytest.approx(1.0, abs=1e-6)
    # a parallel square of side 2a at distance c centred over the point: (2/π)[X/√(1+X²) atan(X/√(1+X²))]·2 terms
    a, c = 1.0, 1.0
    sq = np.array([[-a, c, -a], [a, c, -a], [a, c, a], [-a, c, a]])
    x = a / c
    closed = (2 / math.pi) * (2 * x / math.sqrt(1 + x * x) * math.atan(x / math.sqrt(1 + x * x)))
    assert bounce.polygon_form_factor(p, n, sq)[0] == pytest.approx(closed, rel=1e-9)


def test_gather_hit_fraction_is_the_form_factor(tmp_path):
    """Unit radiance leaving the floor: the wall's gathered bounce is ρ · F(point → floor) (Lambert's formula)."""
    sc = _plates(tmp_path)
    n = 8
    objs = []
    for o in sc.objects:
        from allfreq import factor

        fac = factor.factorize(o.brdf, terms=1, resolution=16, method="nmf")
        nv = o.mesh.n_vertices
        objs.append((o.vertex_range, fac, np.zeros((nv, 1, 1), np.int64), np.zeros((nv, 1, 1), np.float32)))
    arrays = bounce.scene_arrays(sc.vertices, sc.normals, sc.tangents, sc.faces, objs, n)
    fa, fb = sc.objects[0].vertex_range
    arrays["response"][:] = 0.0
    arrays["response"][fa:fb] = 1.0  # the floor's transport answers a uniform white light with 1
    g_floor = float(objs[0][1].view_maps[0].mean(axis=(0, 1)) @ bounce.LUMINANCE)
    g_wall = float(objs[1][1].view_maps[0].mean(axis=(0, 1)) @ bounce.LUMINANCE)
    idx = _interior(sc, 1)
    backend = make_backend(sc.vertices, sc.faces)
    lm = objs[1][1].light_maps_over_cos()
    res = bounce.bounce_chunk(backend, sc.vertices[idx], sc.normals[idx], sc.tangents[idx], lm,
                              np.zeros((idx.size, 1, 1), np.int64), np.zeros((idx.size, 1, 1), np.float32), arrays,
                              n, 8, 1024, RAY_EPSILON * sc.diagonal, np.random.default_rng(0))
    gathered = res["response"][:, 0] * g_wall / g_floor  # = ρ_wall · F with ρ = 1
    exact = bounce.polygon_form_factor(sc.vertices[idx], sc.normals[idx], np.array(FLOOR))
    assert np.max(np.abs(gathered - exact)) < FORM_FACTOR_ABS
    assert abs(gathered.mean() / exact.mean() - 1) < FORM_FACTOR_MEAN


def _furnace_prediction(points: np.ndarray, normal: np.ndarray, grid: int = 120) -> np.ndarray:
    """One bounce at wall points under a uniform unit light, albedo 1: ∫_floor (1 − F(y → wall)) dF(x → dy)."""
    g = (np.arange(grid) + 0.5) / grid - 0.5
    x, z = np.meshgrid(g, g, indexing="ij")
    ys = np.stack([x.ravel(), np.zeros(x.size), z.ravel()], 1)
    radiance = 1.0 - bounce.polygon_form_factor(ys, np.tile([0.0, 1.0, 0.0], (ys.shape[0], 1)), np.array(WALL))
    out = []
    for p in points:
        r = ys - p
        d2 = np.sum(r * r, axis=1)
        cos_x = r @ normal / np.sqrt(d2)
        cos_y = -r[:, 1] / np.sqrt(d2)
        out.append(np.sum(radiance * np.maximum(cos_x, 0) * np.maximum(cos_y, 0) / (math.pi * d2)) / grid**2)
    return np.array(out)


@pytest.fixture(scope="module")
def furnace(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("furnace")
    sc = _plates(tmp)
    # refine off: the closed forms are read at the input vertices. Embree: see PLATES_BACKEND
    cfg = dict(refine="off", backend=PLATES_BACKEND)
    p0 = relight.load(precompute(sc, tmp / "b0.prt", Settings(bounces=0, **cfg), quiet=True).path)
    p1 = relight.load(precompute(sc, tmp / "b1.prt", Settings(bounces=1, **cfg), quiet=True).path)
    light = relight.Lighting("builtin:uniform", 200)
    eye = np.array([40.0, 20.0, 3.0])
    return sc, p0, p1, p0.vertex_colors(p0.relight(light), eye), p1.vertex_colors(p1.relight(light), eye)


def test_furnace_bounce_closes_the_predicted_part_of_the_gap(furnace):
    sc, _, _, c0, c1 = furnace
    idx = _interior(sc, 1)
    pts = sc.vertices[idx]
    gap = bounce.polygon_form_factor(pts, sc.normals[idx], np.array(FLOOR))  # direct: 1 - F(x → floor)
    np.testing.assert_allclose(c0[idx].mean(axis=1), 1.0 - gap, atol=0.01)
    got = (c1 - c0)[idx].mean(axis=1)
    expect = _furnace_prediction(pts, np.array([1.0, 0.0, 0.0]))
    print(f"furnace bounce: max abs error {np.max(np.abs(got - expect)):.4f}, "
          f"mean ratio {got.mean() / expect.mean():.4f}")
    assert np.max(np.abs(got - expect)) < FURNACE_ABS
    assert abs(got.mean() / expect.mean() - 1) < FURNACE_MEAN_TOL
    assert (expect < gap).all()  # the bounce closes part of the gap, never all of it (albedo 1, one bounce)


def test_furnace_never_creates_energy(furnace):
    _, _, p1, c0, c1 = furnace
    assert c1.max() <= 1.0 + ENERGY_TOL
    assert (c1 >= c0 - 1e-3).all()  # a bounce only adds light
    assert 0 < p1.prt.stats["bounce_energy"] < 1


def test_furnace_info_shows_the_bounce(furnace, capsys):
    _, _, p1, _, _ = furnace
    code, out, _ = run_cli(["info", p1.prt.path], capsys)
    assert code == 0 and "bounces       1" in out and "adds" in out
    assert f"weighted ×{bounce.DEFAULT_WEIGHT:g} in the selection" in out  # the plates take the sharp lights


def test_cli_bounce_blur(furnace, tmp_path, capsys):
    from allfreq.cli import build_parser

    _, _, p1, _, _ = furnace
    args = build_parser().parse_args(["render", "x.prt", "--out", "x.exr"])
    assert args.bounce_blur == relight.BOUNCE_BLUR_DEGREES
    out = tmp_path / "x.exr"
    base = ["render", p1.prt.path, "--size", "16x12", "--env", "builtin:sky", "--out", out]
    code, _, err = run_cli(base + ["--bounce-blur", "45"], capsys)
    assert code == 2 and "--bounce-blur" in err and len(err.strip().splitlines()) == 1 and not out.exists()
    code, _, _ = run_cli(base + ["--bounce-blur", "0"], capsys)
    assert code == 0 and out.exists()


def test_a_lit_floor_lights_the_wall_in_its_shadow(tmp_path):
    """A point light behind the wall: the wall gets no direct light and the floor's far half is lit uniformly,
    so the wall's radiance is ρ_wall · L_floor · F(point → lit half), Lambert's formula again."""
    sc = _plates(tmp_path, "0.8", sink=0.02, wide=1.2)
    cfg = dict(cube=32, refine="off", backend=PLATES_BACKEND)  # the closed form is read at the input vertices
    p0 = relight.load(precompute(sc, tmp_path / "b0.prt", Settings(bounces=0, **cfg), quiet=True).path)
    p1 = relight.load(precompute(sc, tmp_path / "b1.prt", Settings(bounces=1, bounce_rays=1024, **cfg),
                                 quiet=True).path)
    light = relight.Lighting("builtin:point?dir=-1,2,0&power=3", 200)
    from allfreq import cubemap

    cube = light.cube(32).reshape(-1, 3)
    k = int(np.argmax(cube.sum(axis=1)))
    s = cubemap.texel_directions(32).reshape(-1, 3)[k]
    power = cube[k] * cubemap.texel_solid_angles(32).reshape(-1)[k]
    edge = -0.5 + abs(s[0]) / s[1]  # the wall's shadow covers the floor up to x = edge
    lit = np.array([[edge, 0, -0.5], [0.5, 0, -0.5], [0.5, 0, 0.5], [edge, 0, 0.5]])
    eye = np.array([40.0, 20.0, 3.0])
    c0 = p0.vertex_colors(p0.relight(light), eye)
    c1 = p1.vertex_colors(p1.relight(light), eye)
    idx = _interior(sc, 1)
    assert np.abs(c0[idx]).max() < 1e-6  # the wall faces away from the light
    l_floor = 0.8 / math.pi * power * s[1]
    expect = 0.8 * l_floor[None] * bounce.polygon_form_factor(sc.vertices[idx], sc.normals[idx], lit)[:, None]
    got = c1[idx]
    ratio = got.sum() / expect.sum()
    print(f"wall in shadow: bounce / closed form {ratio:.4f}, max abs error "
          f"{np.max(np.abs(got - expect)) / expect.max():.4f} of the largest")
    assert abs(ratio - 1) < SHADOW_WALL_TOL
    assert np.max(np.abs(got - expect)) < SHADOW_WALL_TOL * expect.max() * 2
    # the gap the blur closes: the same transport meeting the light unblurred
    sharp = relight.Lighting("builtin:point?dir=-1,2,0&power=3", 200, bounce_blur=0.0)
    unblurred = p1.vertex_colors(p1.relight(sharp), eye)[idx].sum() / expect.sum()
    assert unblurred > 1 + 2 * SHADOW_WALL_TOL


def _reference_bounce(sc, idx: np.ndarray, light: relight.Lighting) -> np.ndarray:
    """The Monte Carlo one-bounce radiance ``(len(idx), 3)`` at vertices ``idx`` of the scene's first object,
    with the full BRDFs at both ends (256 rays each, the light on a 6×32×32 cube)."""
    fobj = np.concatenate([np.full(x.mesh.n_faces, i) for i, x in enumerate(sc.objects)])
    geo = {"vertices": sc.vertices, "normals": sc.normals, "tangents": sc.tangents, "faces": sc.faces,
           "face_object": fobj}
    ref, _ = bounce.indirect_reference(make_backend(sc.vertices, sc.faces), sc.vertices[idx], sc.normals[idx],
                                       sc.tangents[idx], sc.normals[idx], np.zeros(idx.size, np.int64),
                                       [x.brdf for x in sc.objects], geo, light.cube(32), 32,
                                       RAY_EPSILON * sc.diagonal, rays=256)
    return ref


def test_the_suns_bounce_survives_the_joint_selection(tmp_path):
    """In split mode the direct coefficients meet the light without its sun and the bounce ones meet all of it:
    weighted in the selection (the default), the bounce the knot gets from the sunlit floor is kept; with weight
    1 the direct coefficients crowd it out and a quarter of it is lost."""
    from allfreq.bench.mitsuba_check import standing_scene

    sc = load_scene(standing_scene(tmp_path, "diffuse:reflectance=[0.6,0.5,0.4]", 4000, 2500))
    light = relight.Lighting("builtin:sky", 200, rotation=relight.rotation("y:70"))
    a, b = sc.objects[0].vertex_range
    sel = a + np.random.default_rng(0).choice(b - a, 600, replace=False)
    ref = _reference_bounce(sc, sel, light)
    ratios = {}
    for w in (bounce.DEFAULT_WEIGHT, 1.0):
        p = relight.load(precompute(sc, tmp_path / f"w{w:g}.prt", Settings(bounce_weight=w, refine="off"),
                                    quiet=True).path)
        o = p.objects[0]
        size = 6 * p.n * p.n
        only = dataclasses.replace(o, value=np.where(o.index < size, np.float16(0), o.value))  # bounce entries
        t = relight.relight_dense(only, light.sparse_smooth(p.n), light.sparse_bounce(p.n))[sel - a]
        got = np.einsum("vkc,kc->vc", t, o.factorization.view_maps.mean(axis=(1, 2)))  # Lambert: constant maps
        ratios[w] = float(got.sum() / ref.sum())
    print(f"the knot's bounce against the reference: {ratios}")
    assert abs(ratios[bounce.DEFAULT_WEIGHT] - 1.0) < SUN_BOUNCE_TOL
    assert ratios[1.0] < 1.0 - SUN_BOUNCE_TOL  # the gap the weight closes


def test_lone_convex_object_is_unchanged_by_bounces(tmp_path):
    """Nothing to bounce off: the bounce vectors are zero and the joint selection keeps the direct vectors."""
    sc = load_scene("builtin:blob?vertices=600", "roughconductor:alpha=0.3")
    cfg = dict(cube=16, keep=48, brdf_resolution=16, refine="off")
    a = precompute(sc, tmp_path / "a.prt", Settings(bounces=0, **cfg), quiet=True)
    b = precompute(sc, tmp_path / "b.prt", Settings(bounces=1, **cfg), quiet=True)
    # the blob's bumps are not convex everywhere: compare the vertices whose bounce rays all escaped
    assert a.objects[0].tint is None and b.objects[0].tint is not None
    size = 6 * 16 * 16
    escaped = ~(b.objects[0].index >= size).any(axis=(1, 2))
    assert escaped.mean() > 0.5

    def dense(o):  # the same transport, whatever slot order: a stored zero (a float16 underflow) adds nothing
        v, k, m = o.index.shape
        out = np.zeros((v * k, 2 * size), np.float32)
        np.add.at(out, (np.repeat(np.arange(v * k), m), o.index.reshape(-1).astype(np.int64)),
                  o.values_f32().reshape(-1))  # padding slots (index 0, value 0) add nothing
        return out.reshape(v, k, -1)[escaped]

    np.testing.assert_array_equal(dense(a.objects[0]), dense(b.objects[0]))


@pytest.fixture(scope="module")
def blob(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bblob")
    toml, exr = blob_on_floor(tmp, "diffuse:reflectance=0.8", "diffuse:reflectance=[0.7,0.3,0.2]")
    sc = load_scene(toml)
    p1 = relight.load(precompute(sc, tmp / "b1.prt", Settings(), quiet=True).path)
    return sc, p1, exr, tmp


CAM = render.Camera.look_at((0.0, 1.35, 3.1), (0.0, 0.6, 0.0), fov=45, size=(48, 48))


def test_render_with_bounce_matches_the_reference(blob):
    sc, p1, exr, tmp = blob
    assert p1.prt.settings["bounces"] == 1  # the default
    light = relight.Lighting(exr, 200)
    stats: dict = {}
    ref1 = render.reference(sc, CAM, light, cube=64, per_pixel=True, light_rays=0, spp=1, background=False,
                            quiet=True, stats=stats)
    ref0 = render.reference(sc, CAM, light, cube=64, per_pixel=True, light_rays=0, spp=1, background=False,
                            quiet=True, bounces=0)
    m = ref0.sum(axis=-1) > 0
    img = render.render_prt(p1, CAM, p1.relight(light), light, spp=1, background=False)

    def err(a, b):
        return math.sqrt(float(((a - b)[m] ** 2).sum() / (b[m] ** 2).sum()))

    print(f"render vs reference (bounce) {err(img, ref1):.4f}; without the bounce {err(ref0, ref1):.4f}")
    assert err(img, ref1) < RENDER_TOL < err(ref0, ref1)
    assert stats["bounce_std_error"] < 0.01 and stats["bounce_fraction"] > 0.05


def test_relight_layouts_and_dense_reference_agree_with_bounces(blob):
    _, p1, exr, _ = blob
    light = relight.Lighting(exr, 200)
    cols = p1.relight(light, visibility=False)
    rows = relight.PRTScene(p1.prt.path, layout="rows").relight(light, visibility=False)
    assert cols.sharp_count > 0  # the bounce (full light) and the direct part (smooth rest) see different lights
    for i, o in enumerate(p1.objects):
        dense = relight.relight_dense(o, light.sparse_smooth(p1.n), light.sparse_bounce(p1.n))
        scale = np.abs(dense).max()
        np.testing.assert_allclose(cols.t[i], dense, atol=2e-5 * scale)
        np.testing.assert_allclose(rows.t[i], dense, atol=2e-5 * scale)


def test_bounce_colour_follows_the_floor(blob):
    """White blob on a red floor under white light: the bounce on the blob's underside is the floor's colour,
    channel by channel as the Monte Carlo reference (full BRDFs) has it."""
    sc, p1, _, _ = blob
    o = p1.objects[0]
    a, b = o.meta["vertex_range"]
    under = a + np.flatnonzero(p1.prt.normals[a:b, 1] < -0.7)
    light = relight.Lighting("builtin:uniform", 200)
    t = p1.relight(light)
    eye = np.array([0.0, -5.0, 0.0])
    with_b = p1.vertex_colors(t, eye)[under]
    # the direct part alone: drop the bounce coefficients
    size = 6 * p1.n * p1.n
    o_direct = prt.ObjectData(o.meta, o.factorization, np.where(o.index >= size, 0, o.index),
                              np.where(o.index >= size, np.float16(0), o.value), o.scale, o.energy)
    g = o.factorization.view_maps.mean(axis=(1, 2))  # Lambert: a constant view map
    direct = np.einsum("vkc,kc->vc", relight.relight_dense(o_direct, light.sparse(p1.n))[under - a], g)
    got = (with_b - direct).sum(axis=0)
    ref = _reference_bounce(sc, under, light).sum(axis=0)
    assert got[0] > 2 * got[2]  # red, not white
    np.testing.assert_allclose(got / got.sum(), ref / ref.sum(), atol=TINT_TOL / 3)
    assert got.sum() == pytest.approx(ref.sum(), rel=TINT_TOL)


def test_resume_in_the_bounce_pass(tmp_path, monkeypatch):
    sc = _plates(tmp_path, "0.7")
    cfg = Settings(cube=8, keep=32, brdf_resolution=16, chunk=300, bounce_rays=64)
    clean = precompute(sc, tmp_path / "clean.prt", cfg, quiet=True)
    import allfreq.precompute as pc

    real = pc.bounce_mod.bounce_chunk
    calls = {"n": 0}

    def flaky(*a, **k):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(pc.bounce_mod, "bounce_chunk", flaky)
    out = tmp_path / "r.prt"
    with pytest.raises(Interrupted, match="bounce pass"):
        precompute(sc, out, cfg, quiet=True)
    assert len(list((tmp_path / "r.prt.partial").glob("bounce_*.npz"))) == 2
    monkeypatch.setattr(pc.bounce_mod, "bounce_chunk", real)
    resumed = precompute(sc, out, cfg, quiet=True)
    for x, y in zip(resumed.objects, clean.objects, strict=True):
        np.testing.assert_array_equal(x.index, y.index)
        np.testing.assert_array_equal(x.value, y.value)
        np.testing.assert_array_equal(x.tint, y.tint)


@pytest.mark.parametrize("args, match", [
    (["--bounces", "2"], "invalid choice"),
    (["--bounce-rays", "10"], "square number"),
    (["--bounce-weight", "0.5"], "out of range"),
    (["--bounce-weight", "nan"], "out of range"),
])
def test_bad_bounce_flags(tmp_path, capsys, args, match):
    code, _, err = run_cli(["precompute", "builtin:blob?vertices=200", "--material", "diffuse", "--out",
                            str(tmp_path / "x.prt"), *args], capsys)
    assert code == 2 and match in err and not (tmp_path / "x.prt").exists()


#: The bounce from 8-bit source rows (:func:`allfreq.bounce.quantize_rows`) against float32 ones, as a share of
#: the bounce rows' response to a light. Each source value is off by at most half its row's step (its largest
#: magnitude / 254), and a receiver sums many hits, so the rounding averages out; what remains is mostly the joint
#: top-N selection keeping a slightly different set. Measured 1.0% at 128 kept (2.3% at 64, 0.7% at 256), where
#: another seed of the same 64 rays moves it by 30%.
QUANT_BOUNCE_TOL = 0.02


def test_eight_bit_source_rows_keep_the_bounce(tmp_path):
    toml, _ = blob_on_floor(tmp_path, "roughconductor:alpha=0.3", "diffuse:reflectance=0.7")
    sc = load_scene(toml)
    n = 16
    f = precompute(sc, tmp_path / "d.prt", Settings(cube=n, bounces=0, refine="off", compress="none"),
                   quiet=True)
    objs = [(o.meta["vertex_range"], o.factorization, o.index, prt.dequantize(o.value, o.scale))
            for o in f.objects]
    backend = make_backend(sc.vertices, sc.faces)
    size = 6 * n * n
    light = np.random.default_rng(1).random(2 * size)  # any light: the rows' difference, not a picture
    got = {}
    for exact in (False, True):
        arrays = bounce.scene_arrays(sc.vertices, sc.normals, sc.tangents, sc.faces, objs, n, exact=exact)
        assert (arrays["value"].dtype == np.float32) == exact
        a, b = f.objects[1].meta["vertex_range"]  # the floor: what the blob above it sends down
        idx = np.arange(a, b)
        fac = f.objects[1].factorization
        res = bounce.bounce_chunk(backend, sc.vertices[idx], sc.normals[idx], sc.tangents[idx],
                                  fac.light_maps_over_cos(), f.objects[1].index, prt.dequantize(
                                      f.objects[1].value, f.objects[1].scale), arrays, n, 128, 64,
                                  RAY_EPSILON * sc.diagonal, np.random.default_rng(0))
        bounced = res["index"] >= size
        got[exact] = np.sum(np.where(bounced, res["value"] * light[res["index"]], 0.0), axis=2)  # (C, K)
    scale = np.linalg.norm(got[True])
    assert scale > 0
    assert np.linalg.norm(got[False] - got[True]) / scale < QUANT_BOUNCE_TOL
