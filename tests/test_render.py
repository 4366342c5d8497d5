"""Relighting, rendering and the brute-force reference against analytic cases and each other."""

from __future__ import annotations

import json
import math
import zipfile
from pathlib import Path

import numpy as np
import pytest

from allfreq import cubemap, envmap, images, metrics, relight, render
from allfreq.formats import load_scene
from allfreq.precompute import Settings, precompute

from conftest import run_cli

#: Issue 5: where the method is exact (Lambert, uniform light) render equals reference to 1%.
EXACT_TOL = 0.01
#: Cube quadrature of the cosine over a hemisphere (texel centres), measured ≤ 1.7e-4 at 6×32×32; ×5 margin.
QUADRATURE_TOL = 1e-3
#: float16 transport storage: 2^-11 relative per value; sums of 128 such terms stay within ~1e-3.
F16_RTOL = 2e-3


def _lambert_scene(tmp_path: Path) -> Path:
    toml = tmp_path / "lambert.toml"
    toml.write_text(
        '[[objects]]\nmesh = "builtin:sphere?vertices=600&radius=0.5"\nmaterial = "diffuse:reflectance=[0.8,0.5,0.3]"\n'
        'transform = { translate = [0, 0.5, 0] }\n'
        '[[objects]]\nmesh = "builtin:ground?vertices=400&size=3"\nmaterial = "diffuse:reflectance=0.6"\n')
    return toml


@pytest.fixture(scope="module")
def lambert(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("lambert")
    # unrefined (the reference is read at the same vertices): refinement only made it slower (18 s here)
    out = precompute(_lambert_scene(tmp), tmp / "l.prt", Settings(cube=16, keep=256, refine="off"), quiet=True)
    return relight.PRTScene(out), tmp


@pytest.fixture(scope="module")
def glossy(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("glossy")
    sc = load_scene("builtin:torus_knot?vertices=3000", "plastic:alpha=0.4,diffuse_reflectance=[0.5,0.3,0.2]")
    # unrefined: refinement would make the 3,000 vertices 23,000 (a 23 s precompute, and a per-vertex reference
    # there of 21 s), and nothing here is about the mesh's density
    out = precompute(sc, tmp / "g.prt", Settings(cube=32, terms=4, keep=128, refine="off"), quiet=True)
    return relight.PRTScene(out)


CAM = render.Camera.look_at((0.0, 1.6, 2.6), (0.0, 0.4, 0.0), fov=45, size=(64, 48))


def _object_mask(scene: relight.PRTScene, cam: render.Camera) -> np.ndarray:
    d = cam.rays().reshape(-1, 3)
    return (scene.backend.intersect(np.broadcast_to(cam.origin, d.shape), d).tri >= 0).reshape(cam.height, cam.width)


def test_lambert_uniform_render_equals_reference(lambert):
    # Same visibility sampling on both sides (the .prt's 6×16×16 cube): what remains is the method's own
    # approximation, which is exact here (rank-one Lambert BRDF, a uniform light is one Haar term per face).
    scene, _ = lambert
    light = relight.Lighting("builtin:uniform?value=1.5", terms=200)
    img = render.render_prt(scene, CAM, scene.relight(light), light)
    ref = render.reference(scene, CAM, light, cube=16, quiet=True)
    m = _object_mask(scene, CAM)
    err = metrics.compare(img, ref, m, flip=False)
    assert err["relative_rmse"] < EXACT_TOL, err


def test_lambert_uniform_unoccluded_at_default_reference_cube(tmp_path):
    # With nothing to occlude, the reference's default 6×64×64 cube and the .prt's 6×32×32 agree to 1% too
    # (unrefined since 2026-12-20: refinement made the 600 vertices 20,000, and the reference at them took 34 s).
    out = precompute("builtin:sphere?vertices=600", tmp_path / "s.prt", Settings(cube=32, refine="off"),
                     material="diffuse:reflectance=[0.8,0.5,0.3]", quiet=True)
    scene = relight.PRTScene(out)
    light = relight.Lighting("builtin:uniform?value=1.5", terms=200)
    cam = render.Camera.look_at((0, 1, 4), (0, 0, 0), fov=40, size=(48, 36))
    img = render.render_prt(scene, cam, scene.relight(light), light)
    ref = render.reference(scene, cam, light, quiet=True)
    err = metrics.compare(img, ref, _object_mask(scene, cam), flip=False)
    assert err["relative_rmse"] < EXACT_TOL, err


def test_reference_furnace_sphere():
    # A lone Lambert sphere under uniform light L: radiance ρ L everywhere (nothing occludes a convex body).
    sc = load_scene("builtin:sphere?vertices=300", "diffuse:reflectance=[0.8,0.5,0.3]")
    light = relight.Lighting("builtin:uniform?value=2", terms=1)
    cam = render.Camera.look_at((0, 0, 4), (0, 0, 0), fov=40, size=(32, 24))
    img = render.reference(sc, cam, light, cube=64, quiet=True, spp=1)  # pixel centres: the mask below is theirs
    d = cam.rays().reshape(-1, 3)
    t = np.sum(-d * cam.origin, axis=1)
    hit = (np.linalg.norm(cam.origin + d * t[:, None], axis=1) < 0.97).reshape(24, 32)
    # Texel-centre quadrature of ∫ cos dω over a tilted hemisphere: measured ≤ 1.7e-4 over 200 random normals at
    # 6×32×32 (less at 64²); QUADRATURE_TOL leaves a factor 5 for float32 storage of the cube.
    np.testing.assert_allclose(img[hit], np.broadcast_to([1.6, 1.0, 0.6], img[hit].shape), rtol=QUADRATURE_TOL)


def test_glossy_studio_error_within_budget(glossy):
    scene = glossy
    light = relight.Lighting("builtin:studio", terms=200)
    cam = render.Camera.look_at((0.0, 1.4, 2.4), (0.0, 0.0, 0.0), fov=50, size=(64, 48))
    img = render.render_prt(scene, cam, scene.relight(light), light)
    ref = render.reference(scene, cam, light, cube=32, quiet=True)
    m = _object_mask(scene, cam)
    err = metrics.compare(img, ref, m, flip=False)["relative_rmse"]
    # Error budget. The image is a linear functional of (BRDF approximation) × (lighting approximation) ×
    # (transport truncation); to first order the relative errors add (triangle inequality):
    o = scene.objects[0]
    e_brdf = o.meta["factor_error"]  # relative L2 of the K-term f·cosθ over all direction pairs
    full = np.asarray(light.cube(32))
    w = cubemap.texel_solid_angles(32)[..., None]
    approx = light.sparse(32).to_cube()
    e_light = float(np.sqrt((w * (approx - full) ** 2).sum() / (w * full**2).sum()))
    e_transport = float(np.sqrt(1 - o.energy.mean()))  # transport energy dropped by keeping N coefficients
    budget = e_brdf + e_light + e_transport
    assert err < budget, (err, e_brdf, e_light, e_transport)
    assert err < 0.2  # and in absolute terms the render is close (measured 2.4% here, unrefined, 2026-12-20)


def test_background_pixels_equal_the_map(tmp_path, lambert):
    scene, _ = lambert
    rng = np.random.default_rng(7)
    lat = rng.random((32, 64, 3)).astype(np.float32)
    path = tmp_path / "bg.exr"
    images.write_image(path, lat)
    light = relight.Lighting(path, terms=50)
    cam = render.Camera.look_at((0, 2, 0), (0, 5, 1), fov=90, size=(40, 30))  # above the sphere, looking up
    img = render.render_prt(scene, cam, scene.relight(light), light, spp=1)  # pixel centres, as below
    d = cam.rays()
    # Mitsuba 3's envmap lookup written out independently: u = atan2(x, -z) / 2π, v = acos(y) / π, bilinear
    # between pixel centres, wrapping in u and clamped in v.
    u = (np.arctan2(d[..., 0], -d[..., 2]) / (2 * np.pi)) % 1.0
    v = np.arccos(np.clip(d[..., 1], -1, 1)) / np.pi
    expect = np.zeros(d.shape)
    for idx in np.ndindex(d.shape[:2]):
        x, y = u[idx] * 64 - 0.5, min(max(v[idx] * 32 - 0.5, 0.0), 31.0)
        i, j = math.floor(x), min(math.floor(y), 31)
        a, b = x - i, y - j
        for di, wi in ((0, 1 - a), (1, a)):
            for dj, wj in ((0, 1 - b), (1, b)):
                expect[idx] += wi * wj * lat[min(j + dj, 31), (i + di) % 64]
    m = ~_object_mask(scene, cam)
    assert m.mean() > 0.9
    np.testing.assert_allclose(img[m], expect[m], rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("layout", ["rows", "columns"])
def test_fast_kernels_equal_dense_relight(glossy, layout):
    scene = relight.PRTScene(glossy.prt, layout=layout)
    light = relight.Lighting("builtin:sky", terms=300, rotation=relight.rotation("y:40", "x:10"))
    t = scene.relight(light)
    # an object with sharp lights (split glossy mode) sees the smooth rest of the environment through its transport
    sparse = light.sparse_smooth(32) if scene.objects[0].sharp else light.sparse(32)
    ref = relight.relight_dense(scene.objects[0], sparse, light.sparse_bounce(32))  # bounce: the full map, blurred
    scale = np.abs(ref).max()
    np.testing.assert_allclose(t.t[0], ref, atol=F16_RTOL * scale)


def test_view_change_reuses_transfer(glossy):
    scene = glossy
    light = relight.Lighting("builtin:studio", terms=100)
    t = scene.relight(light)
    a = scene.vertex_colors(t, np.array([0.0, 1.0, 3.0]))
    b = scene.vertex_colors(t, np.array([3.0, 1.0, 0.0]))
    assert a.shape == b.shape == (scene.prt.vertices.shape[0], 3) and not np.allclose(a, b)


def test_camera_convention():
    cam = render.Camera.look_at((0, 0, 5), (0, 0, 0), (0, 1, 0), fov=90, size=(4, 2))
    f, r, u = cam.basis()
    np.testing.assert_allclose(r, np.cross([0, 0, -1], [0, 1, 0]))  # image right = cross(target - origin, up)
    d = cam.rays()
    # Horizontal fov: the outermost pixel centres are at x = ±(1 - 1/W) tan(45°) on the film at distance 1.
    np.testing.assert_allclose(d[0, -1, 0] / -d[0, -1, 2], 0.75, rtol=1e-12)
    assert d[0, 0, 1] > 0 > d[-1, 0, 1]  # row 0 at the top


def test_render_cli_animation_and_compare(tmp_path, capsys, lambert):
    scene, _ = lambert
    prt_path = scene.prt.path
    base = ["render", prt_path, "--env", "builtin:studio", "--size", "32x24"]
    code, out, _ = run_cli(base + ["--out", tmp_path / "a.exr", "--spp", "4"], capsys)
    assert code == 0 and images.read_image(tmp_path / "a.exr").shape == (24, 32, 3)
    code, out, _ = run_cli(base + ["--out", tmp_path / "t.mp4", "--rotate-light", "y:0:360", "--frames", "4"], capsys)
    assert code == 0 and (tmp_path / "t.mp4").stat().st_size > 1000 and "4 frames" in out
    code, out, _ = run_cli(base + ["--out", tmp_path / "seq", "--rotate-light", "y:0:90", "--frames", "3"], capsys)
    assert code == 0 and len(list((tmp_path / "seq").glob("frame_*.png"))) == 3
    code, _, _ = run_cli(["reference", prt_path, "--env", "builtin:studio", "--size", "32x24", "--cube", "16",
                          "--out", tmp_path / "b.exr", "--quiet"], capsys)
    assert code == 0
    code, out, _ = run_cli(["compare", tmp_path / "a.exr", tmp_path / "b.exr", "--json", "--heatmap",
                            tmp_path / "h.png"], capsys)
    res = json.loads(out)
    assert code == 0 and 0 <= res["relative_rmse"] < 0.5 and (tmp_path / "h.png").exists()


def test_compare_metrics_known_values():
    rng = np.random.default_rng(3)
    b = rng.random((16, 16, 3)) + 0.1
    same = metrics.compare(b, b)
    assert same["relative_rmse"] == 0 and same["max_abs_error"] == 0 and math.isinf(same["psnr_db"])
    assert same["flip"] < 1e-6
    brighter = metrics.compare(1.1 * b, b, flip=False)
    np.testing.assert_allclose(brighter["mean_relative_bias"], 0.1, rtol=1e-12)
    np.testing.assert_allclose(brighter["relative_rmse"], 0.1, rtol=1e-12)


def test_bad_render_input(tmp_path, capsys, lambert):
    scene, _ = lambert
    good = scene.prt.path
    old = tmp_path / "old.prt"
    with zipfile.ZipFile(good) as zin, zipfile.ZipFile(old, "w") as zout:
        for info in zin.infolist():
            data = zin.read(info)
            if info.filename == "zarr.json":
                meta = json.loads(data)
                meta["attributes"]["version"] = 0
                data = json.dumps(meta).encode()
            zout.writestr(info, data)
    cases = [
        ([tmp_path / "missing.prt"], "no such .prt file"),
        ([old], "format version 0"),
        ([good, "--rotate-light", "q:abc"], "expected AXIS:DEG"),
        ([good, "--size", "0x10"], "width and height"),
        ([good, "--rotate-light", "y:0:90"], "add --frames"),
        ([good, "--env", "builtin:nope"], "unknown built-in environment"),
    ]
    for extra, match in cases:
        args = ["render", *extra[:1], "--env", "builtin:studio", "--out", tmp_path / "o.png", *extra[1:]]
        code, _, err = run_cli(args, capsys)
        assert code == 2 and len(err.strip().splitlines()) == 1 and match in err, (extra, err)
        assert not (tmp_path / "o.png").exists()


def test_rotation_moves_the_light(lambert):
    scene, _ = lambert
    env = envmap.load("builtin:point?dir=1,1,0&power=10")
    a = relight.Lighting(env, terms=100)
    b = relight.Lighting(env, terms=100, rotation=relight.rotation("y:180"))
    ca = scene.vertex_colors(scene.relight(a), np.array([0, 3, 3.0]))
    cb = scene.vertex_colors(scene.relight(b), np.array([0, 3, 3.0]))
    x = scene.prt.vertices[:, 0]
    sphere = slice(*scene.objects[0].meta["vertex_range"])
    lit_a = ca[sphere, 1] > 0.5 * ca[sphere, 1].max()
    lit_b = cb[sphere, 1] > 0.5 * cb[sphere, 1].max()
    assert x[sphere][lit_a].mean() > 0.1 and x[sphere][lit_b].mean() < -0.1  # the lit side follows the light


def test_reference_per_pixel_furnace():
    # --per-pixel shades each pixel's own surface point: a lone Lambert sphere under L = 2 is still ρ L.
    sc = load_scene("builtin:sphere?vertices=300", "diffuse:reflectance=0.5")
    light = relight.Lighting("builtin:uniform?value=2", terms=1)
    cam = render.Camera.look_at((0, 0, 4), (0, 0, 0), fov=30, size=(12, 9))
    img = render.reference(sc, cam, light, cube=32, per_pixel=True, light_rays=0, spp=1, quiet=True)
    d = cam.rays().reshape(-1, 3)
    t = np.sum(-d * cam.origin, axis=1)
    hit = (np.linalg.norm(cam.origin + d * t[:, None], axis=1) < 0.9).reshape(9, 12)
    # Per pixel, the shading point lies on a flat facet inside the true sphere: near-horizon rays along its
    # interpolated normal clip neighbouring facets of this 300-vertex mesh (measured 1.6e-3 darker). 5e-3 covers it.
    np.testing.assert_allclose(img[hit], 1.0, rtol=5e-3)


def test_reference_per_pixel_monte_carlo_against_the_quadrature():
    """``light_rays``: the per-pixel reference by Monte Carlo (allfreq.direct), every pixel at all its samples.
    A lone Lambert sphere under L = 2 is ρ L (each pixel the mean of 4 sub-pixel points × 64 rays: their
    standard deviation over the pixels, measured, 2.9%; the mean within five standard errors, plus the facets'
    1.6e-3 of the test above); and a glossy sphere under the sky matches the cube quadrature's
    picture within the noise (relative L2 0.8% measured at 4096 rays against the 6×64×64 quadrature)."""
    sc = load_scene("builtin:sphere?vertices=300", "diffuse:reflectance=0.5")
    light = relight.Lighting("builtin:uniform?value=2", terms=1)
    cam = render.Camera.look_at((0, 0, 4), (0, 0, 0), fov=30, size=(12, 9))
    img = render.reference(sc, cam, light, cube=16, per_pixel=True, spp=4, quiet=True, light_rays=256)
    d = cam.rays().reshape(-1, 3)
    t = np.sum(-d * cam.origin, axis=1)
    hit = (np.linalg.norm(cam.origin + d * t[:, None], axis=1) < 0.8).reshape(9, 12)
    vals = img[hit][:, 0]
    assert abs(vals.mean() - 1.0) < 5 * vals.std() / math.sqrt(vals.size) + 2e-3, (vals.mean(), vals.std())
    assert vals.std() < 0.05
    sc = load_scene("builtin:sphere?vertices=2000", "roughconductor:alpha=0.2")
    light = relight.Lighting("builtin:sky", terms=1)
    cam = render.Camera.look_at((0, 0.5, 4), (0, 0, 0), fov=30, size=(24, 18))
    # one sample per pixel on both sides: the same points (with 4, the Monte Carlo reference averages every
    # pixel's area where the quadrature's shades its centre: 6.4% apart here, the pixel filter, not the light)
    quad = render.reference(sc, cam, light, cube=64, per_pixel=True, light_rays=0, spp=1, quiet=True)
    mc = render.reference(sc, cam, light, cube=16, per_pixel=True, spp=1, quiet=True, light_rays=4096)
    hit = quad.max(axis=-1) > 0
    err = np.linalg.norm((mc - quad)[hit]) / np.linalg.norm(quad[hit])
    assert err < MC_GLOSSY_TOL, err


def test_noisy_pixels_hold_the_share_of_the_variance():
    """The per-pixel reference samples again the fewest pixels whose variance of the mean holds
    ``PIXEL_REFINE_SHARE`` (0.9) of the image's (at most ``PIXEL_REFINE_PIXELS`` of them): here one pixel holds
    80% of it, two 92%; none without spread or with one sample."""
    mean = np.ones(100)
    var = np.full(100, 0.08 / 98)  # 8% of the variance spread over 98 pixels
    var[7], var[42] = 0.8, 0.12
    n = 16
    sq = mean * mean + var * (n - 1)
    assert list(render._noisy_pixels(mean, sq, n)) == [7, 42]  # 0.9 of the variance: both
    assert render._noisy_pixels(mean, mean * mean, n).size == 0
    assert render._noisy_pixels(mean, sq, 1).size == 0
    var[:] = 1.0  # spread evenly: the cap
    assert render._noisy_pixels(mean, mean * mean + var * (n - 1), n).size == int(render.PIXEL_REFINE_PIXELS * 100)


def test_the_reference_samples_its_noisiest_pixels_again():
    """``refine_noisy`` (the default): the per-pixel Monte Carlo reference samples again the pixels whose own
    samples disagree (a glossy sphere's glints of the sky's sun), and leaves every other pixel as it was. Against
    the same picture at 64 times the rays and 16 times the sub-pixel samples (a glint covers part of a pixel: the
    finer picture needs both), its squared error falls: measured 0.33× here, 0.32× against 512 times the rays
    (the study's knot at GGX α 0.1: 3.3 → 1.7% from Mitsuba, docs/glossy.md). The bound leaves room for the finer
    picture's own noise in the glints."""
    sc = load_scene("builtin:sphere?vertices=2000", "roughconductor:alpha=0.1")
    light = relight.Lighting("builtin:sky", terms=1)
    cam = render.Camera.look_at((0, 0.5, 4), (0, 0, 0), fov=30, size=(24, 18))
    kw = dict(cube=16, per_pixel=True, spp=4, quiet=True, background=False)
    st = {}
    on = render.reference(sc, cam, light, light_rays=256, stats=st, **kw)
    off = render.reference(sc, cam, light, light_rays=256, refine_noisy=False, **kw)
    fine = render.reference(sc, cam, light, light_rays=16384, refine_noisy=False, **(kw | {"spp": 64}))
    moved = np.any(on != off, axis=-1)
    assert 0 < moved.sum() == round(st["resampled_pixels"] * moved.size)
    err_on, err_off = (float(np.sum((x - fine) ** 2)) for x in (on, off))
    print(f"resampled {moved.sum()} pixels: squared error {err_on / err_off:.2f}x")
    assert err_on < 0.7 * err_off


#: Monte Carlo against quadrature on the glossy sphere above (GGX α = 0.2, 4096 rays a pixel): its noise and the
#: quadrature's texel bias together, measured 0.8%; three times that.
MC_GLOSSY_TOL = 0.025


# ------------------------------------------------------------------------------------------ antialiasing
def _tilted_square():
    """A unit square in the plane z = 0, turned 30° about z (no edge along a pixel row or column)."""
    c, s = math.cos(math.radians(30)), math.sin(math.radians(30))
    corners = np.array([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]]) @ np.array([[c, s], [-s, c]])
    verts = np.column_stack([corners, np.zeros(4)])
    return verts, np.array([[0, 1, 2], [0, 2, 3]])


def test_supersample_coverage_of_an_edge():
    """Adaptive antialiasing against the exact pixel coverage of a square (a 64 × 64 grid of rays per pixel).

    Shading 1 on the square and 0 elsewhere makes each pixel its covered fraction. A refined pixel's 16 Sobol
    points stratify its 4 × 4 cells, so a straight edge through it is estimated to about 1/16 (one cell's
    worth); a pixel that an edge only clips at a corner can have four base samples that agree, and is refined
    because a neighbour's do not. Measured 0.041 (deterministic: fixed offsets, no random numbers);
    COVERAGE_RMS_TOL = 0.05 over the edge pixels, and the rms must beat one sample per pixel by 4×.
    """
    COVERAGE_RMS_TOL = 0.05
    from allfreq.visibility import make_backend

    verts, faces = _tilted_square()
    backend = make_backend(verts, faces)
    cam = render.Camera.look_at((0.1, 0.05, 2.0), (0.1, 0.05, 0.0), fov=40, size=(24, 20))

    def coverage(d, hits, _pixels):
        return np.repeat((hits.tri >= 0)[:, None], 3, axis=1).astype(float)

    exact = np.zeros(cam.width * cam.height)
    g = (np.arange(64) + 0.5) / 64
    for oy in g:
        for ox in g:
            d = cam.rays(np.array([ox, oy])).reshape(-1, 3)
            exact += backend.intersect(np.broadcast_to(cam.origin, d.shape), d).tri >= 0
    exact /= 64 * 64
    stats: dict = {}
    img = render.supersample(backend, cam, 16, coverage, np.array([0]), stats=stats)[:, 0]
    one = render.supersample(backend, cam, 1, coverage, np.array([0]))[:, 0]
    edge = (exact > 0) & (exact < 1)
    rms = float(np.sqrt(np.mean((img - exact)[edge] ** 2)))
    rms_one = float(np.sqrt(np.mean((one - exact)[edge] ** 2)))
    print(f"edge pixels: rms coverage error {rms:.4f} at 16 spp (adaptive), {rms_one:.4f} at 1")
    assert rms < COVERAGE_RMS_TOL and rms < rms_one / 4, (rms, rms_one)
    assert 0 < stats["refined_pixels"] < 0.5  # the edges only


def test_supersample_is_the_mean_of_its_samples():
    """Every pixel is the mean of either its AA_BASE first samples or all spp of them (brute force: each offset
    rendered on its own), and a pixel whose base samples straddle the square's edge takes all of them."""
    from allfreq.visibility import make_backend

    verts, faces = _tilted_square()
    backend = make_backend(verts, faces)
    cam = render.Camera.look_at((0.1, 0.05, 2.0), (0.1, 0.05, 0.0), fov=40, size=(16, 12))

    def shade(d, hits, _pixels):  # varies inside the square too (the contrast test)
        return np.where(hits.tri[:, None] >= 0, 1.0 + 3.0 * np.abs(d[:, :1]), 0.25) * np.ones(3)

    spp = 16
    per = []
    keys = []
    for off in render.spp_offsets(spp):
        d = cam.rays(off).reshape(-1, 3)
        hits = backend.intersect(np.broadcast_to(cam.origin, d.shape), d)
        per.append(shade(d, hits, None)[:, 0])
        keys.append(hits.tri >= 0)
    per, keys = np.array(per), np.array(keys)
    base, full = per[: render.AA_BASE].mean(axis=0), per.mean(axis=0)
    img = render.supersample(backend, cam, spp, shade, np.array([0]))[:, 0]
    SAMPLE_TOL = 1e-9  # the same float64 sums in another order
    is_base, is_full = np.abs(img - base) < SAMPLE_TOL, np.abs(img - full) < SAMPLE_TOL
    assert (is_base | is_full).all()
    straddle = (keys[: render.AA_BASE] != keys[0]).any(axis=0)
    assert straddle.any() and is_full[straddle].all()
    # shade_refined shades a refined pixel's samples beyond its base ones, and only those: twice the radiance there
    twice = render.supersample(backend, cam, spp, shade, np.array([0]),
                               shade_refined=lambda d, hits, pixels: 2.0 * shade(d, hits, pixels))[:, 0]
    np.testing.assert_allclose(twice[is_base & ~is_full], img[is_base & ~is_full], atol=SAMPLE_TOL)
    refined = is_full & ~is_base
    extra = per[render.AA_BASE:].sum(axis=0)
    np.testing.assert_allclose(twice[refined], (per[: render.AA_BASE].sum(axis=0) + 2.0 * extra)[refined] / spp,
                               atol=SAMPLE_TOL)
    # with spp ≤ AA_BASE every pixel takes every sample: a plain box filter
    four = render.supersample(backend, cam, 4, shade, np.array([0]))[:, 0]
    box = []
    for off in render.spp_offsets(4):
        d = cam.rays(off).reshape(-1, 3)
        box.append(shade(d, backend.intersect(np.broadcast_to(cam.origin, d.shape), d), None)[:, 0])
    np.testing.assert_allclose(four, np.mean(box, axis=0), atol=SAMPLE_TOL)


def test_spp_offsets_stratify_the_pixel():
    """The first 4 offsets fall one in each quadrant, the first 16 one in each cell of the 4 × 4 grid (a (0, 2)-
    sequence), and a full power-of-two set is centred on the pixel."""
    for spp, k in ((4, 2), (16, 4), (64, 8)):
        o = render.spp_offsets(spp)
        cells = (o[:, 0] * k).astype(int) * k + (o[:, 1] * k).astype(int)
        assert sorted(cells) == list(range(k * k))
        np.testing.assert_allclose(o.mean(axis=0), 0.5, atol=1e-12)
    o = render.spp_offsets(16)[:4]
    assert sorted((o[:, 0] * 2).astype(int) * 2 + (o[:, 1] * 2).astype(int)) == [0, 1, 2, 3]
    np.testing.assert_array_equal(render.spp_offsets(1), [[0.5, 0.5]])


@pytest.mark.parametrize("rotated", [False, True])
def test_a_prepared_light_is_the_light_made_piece_by_piece(rotated):
    """Lighting.prepare makes every cube in one pass (the blurred one from the base environment's blurred cube,
    turned); the selections are then those of a Lighting that makes each cube when it is asked for."""
    rot = relight.rotation("y:37", "x:20") if rotated else None
    for spec in ("builtin:studio", "builtin:sky"):
        together = relight.Lighting(spec, 200, rot)
        together.prepare(32, direct=True, smooth=True, bounce=True)
        alone = relight.Lighting(spec, 200, rot)
        for name in ("sparse_bounce", "sparse_smooth", "sparse"):  # the reverse of the order a relight asks
            a, b = getattr(together, name)(32), getattr(alone, name)(32)
            np.testing.assert_array_equal(a.indices, b.indices)
            np.testing.assert_array_equal(a.values, b.values)
        assert together.sparse_bounce(32).terms == relight.BOUNCE_LIGHT_TERMS
    # unrotated, the bounce light is the environment's cube blurred
    light = relight.Lighting("builtin:studio", 200)
    want = cubemap.blur(envmap.load("builtin:studio").to_cube(32), relight.BOUNCE_BLUR_DEGREES)
    got = light.sparse_bounce(32)
    ref = relight.wavelet.select(want, relight.BOUNCE_LIGHT_TERMS)
    np.testing.assert_array_equal(got.indices, ref.indices)
    np.testing.assert_allclose(got.values, ref.values, rtol=1e-6, atol=1e-7)


def test_the_default_camera_frames_the_whole_scene(rng):
    """``default_camera`` (``render`` and the page without a view): every vertex of a tall and of a wide scene
    projects inside the frame at 4:3, 3:4 and 2:1, and the farthest comes past 40% of the way to its edge (the
    scene is not lost in the middle either). The page's camera is framed for canvases up to ``VIEW_ASPECT``."""
    from allfreq.render import VIEW_ASPECT, default_camera

    for scale in ((0.3, 2.0, 0.4), (3.0, 0.5, 0.8)):
        v = rng.normal(size=(5000, 3)) * np.array(scale) + np.array([1.0, 2.0, -1.0])
        for size in ((640, 480), (480, 640), (round(480 * VIEW_ASPECT), 480)):
            cam = default_camera(v, 40.0, size)
            f, r, u = cam.basis()
            d = v - cam.origin
            z = d @ f
            assert (z > 0).all()
            tx = math.tan(math.radians(cam.fov) / 2)
            ty = tx * size[1] / size[0]
            x, y = (d @ r) / z / tx, (d @ u) / z / ty  # in [-1, 1] inside the frame
            reach = max(np.abs(x).max(), np.abs(y).max())
            assert 0.4 < reach <= 1.0, (scale, size, reach)
