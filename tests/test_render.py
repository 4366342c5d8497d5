"""Relighting, rendering and the brute-force reference against analytic cases and each other."""

from __future__ import annotations

import json
import math
import zipfile
from pathlib import Path

import numpy as np
import pytest

from allfreq import cubemap, envmap, images, metrics, relight, render
from allfreq.precompute import Settings, precompute
from allfreq.scene import load_scene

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
    out = precompute(_lambert_scene(tmp), tmp / "l.prt", Settings(cube=16, keep=256), quiet=True)
    return relight.PRTScene(out), tmp


@pytest.fixture(scope="module")
def glossy(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("glossy")
    sc = load_scene("builtin:torus_knot?vertices=3000", "plastic:alpha=0.4,diffuse_reflectance=[0.5,0.3,0.2]")
    out = precompute(sc, tmp / "g.prt", Settings(cube=32, terms=4, keep=128), quiet=True)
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
    img = scene.render(CAM, scene.relight(light), light)
    ref = render.reference(scene, CAM, light, cube=16, quiet=True)
    m = _object_mask(scene, CAM)
    err = metrics.compare(img, ref, m, flip=False)
    assert err["relative_rmse"] < EXACT_TOL, err


def test_lambert_uniform_unoccluded_at_default_reference_cube(tmp_path):
    # With nothing to occlude, the reference's default 6×64×64 cube and the .prt's 6×32×32 agree to 1% too.
    out = precompute("builtin:sphere?vertices=600", tmp_path / "s.prt", Settings(cube=32),
                     material="diffuse:reflectance=[0.8,0.5,0.3]", quiet=True)
    scene = relight.PRTScene(out)
    light = relight.Lighting("builtin:uniform?value=1.5", terms=200)
    cam = render.Camera.look_at((0, 1, 4), (0, 0, 0), fov=40, size=(48, 36))
    img = scene.render(cam, scene.relight(light), light)
    ref = render.reference(scene, cam, light, quiet=True)
    err = metrics.compare(img, ref, _object_mask(scene, cam), flip=False)
    assert err["relative_rmse"] < EXACT_TOL, err


def test_reference_furnace_sphere():
    # A lone Lambert sphere under uniform light L: radiance ρ L everywhere (nothing occludes a convex body).
    sc = load_scene("builtin:sphere?vertices=300", "diffuse:reflectance=[0.8,0.5,0.3]")
    light = relight.Lighting("builtin:uniform?value=2", terms=1)
    cam = render.Camera.look_at((0, 0, 4), (0, 0, 0), fov=40, size=(32, 24))
    img = render.reference(sc, cam, light, cube=64, quiet=True)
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
    img = scene.render(cam, scene.relight(light), light)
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
    assert err < 0.2  # and in absolute terms the render is close (measured ≈ 4–6% here)


def test_background_pixels_equal_the_map(tmp_path, lambert):
    scene, _ = lambert
    rng = np.random.default_rng(7)
    lat = rng.random((32, 64, 3)).astype(np.float32)
    path = tmp_path / "bg.exr"
    images.write_image(path, lat)
    light = relight.Lighting(path, terms=50)
    cam = render.Camera.look_at((0, 2, 0), (0, 5, 1), fov=90, size=(40, 30))  # above the sphere, looking up
    img = scene.render(cam, scene.relight(light), light)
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
    ref = relight.relight_dense(scene.objects[0], sparse, light.sparse(32))  # bounce coefficients: the full map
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
    img = render.reference(sc, cam, light, cube=32, per_pixel=True, quiet=True)
    d = cam.rays().reshape(-1, 3)
    t = np.sum(-d * cam.origin, axis=1)
    hit = (np.linalg.norm(cam.origin + d * t[:, None], axis=1) < 0.9).reshape(9, 12)
    # Per pixel, the shading point lies on a flat facet inside the true sphere: near-horizon rays along its
    # interpolated normal clip neighbouring facets of this 300-vertex mesh (measured 1.6e-3 darker). 5e-3 covers it.
    np.testing.assert_allclose(img[hit], 1.0, rtol=5e-3)
