"""Environment maps: energy-conserving cube resampling, layouts, rotation and built-ins."""

from __future__ import annotations

import numpy as np
import pytest

from allfreq import cubemap, envmap, images, relight
from allfreq.errors import AllfreqError

#: Acceptance bound of issue 2 on ∫ L dω after resampling (the splat conserves it to round-off).
ENERGY_TOL = 0.01
#: Per-texel error of the splat: each texel's covered solid angle is off by ~1/SPLAT_DENSITY (64 → 1.5%),
#: plus the source's own piecewise-constant error; 2.5% bounds both at the sizes below.
COVERAGE_TOL = 0.025


def cube_energy(cube):
    return np.einsum("fij,fijc->c", cubemap.texel_solid_angles(cube.shape[1]), np.asarray(cube, float))


def test_single_bright_pixel_keeps_its_energy():
    img = np.zeros((1024, 2048, 3), np.float32)
    img[211, 1303] = [5e4, 2e4, 1e4]
    env = envmap.ImageEnvironment(img, "latlong")
    src = env.source_power()
    got = cube_energy(env.to_cube(32))
    np.testing.assert_allclose(got, src, rtol=ENERGY_TOL)
    np.testing.assert_allclose(got, src, rtol=1e-6)  # it is in fact exact up to float32 storage
    # and it lands in the texel that holds the pixel's direction
    d = cubemap.latlong_to_dir((1303 + 0.5) / 2048, (211 + 0.5) / 1024)
    k = int(cubemap.dir_to_texel(d, 32))
    assert np.argmax(envmap.luminance(np.asarray(env.to_cube(32))).reshape(-1)) == k


def test_smooth_sky_keeps_its_energy():
    v, u = np.meshgrid((np.arange(1024) + 0.5) / 1024, (np.arange(2048) + 0.5) / 2048, indexing="ij")
    d = cubemap.latlong_to_dir(u, v)
    img = (1.2 + d[..., 1:2] + 0.3 * d[..., 0:1]) * np.array([0.4, 0.6, 1.0])
    env = envmap.ImageEnvironment(img.astype(np.float32), "latlong")
    np.testing.assert_allclose(cube_energy(env.to_cube(32)), env.source_power(), rtol=ENERGY_TOL)
    # Analytic: ∫ (1.2 + y + 0.3x) dω = 1.2 · 4π (odd terms vanish)
    np.testing.assert_allclose(env.source_power(), 1.2 * 4 * np.pi * np.array([0.4, 0.6, 1.0]), rtol=1e-6)


def test_texel_values_are_means_over_their_solid_angle():
    # A linear field's mean over a texel equals its value at the texel's (solid-angle) centroid; compare with a
    # direct 16×16 stratified integral of the same field per texel.
    n = 8
    v, u = np.meshgrid((np.arange(512) + 0.5) / 512, (np.arange(1024) + 0.5) / 1024, indexing="ij")
    img = (2.0 + cubemap.latlong_to_dir(u, v)[..., 2:3]).repeat(3, -1).astype(np.float32)
    cube = np.asarray(envmap.ImageEnvironment(img, "latlong").to_cube(n))[..., 0]
    fine = cubemap.texel_directions(16 * n)[..., 2] + 2.0
    w = cubemap.texel_solid_angles(16 * n)
    ref = (fine * w).reshape(6, n, 16, n, 16).sum(axis=(2, 4)) / cubemap.texel_solid_angles(n)
    # Sub-pixel splatting assigns each sub-pixel whole to one texel: the covered solid angle is off by about
    # 1/SPLAT_DENSITY per texel (1.5% at 64), plus the piecewise-constant source (0.6% per pixel here).
    np.testing.assert_allclose(cube, ref, rtol=COVERAGE_TOL)


@pytest.mark.parametrize("layout", ["hcross", "vcross", "probe", "latlong"])
def test_layouts_round_trip_through_files(layout, tmp_path):
    env = envmap.load("builtin:sky?elevation=50&sun_radius=6")
    path = tmp_path / f"sky_{layout}.exr"
    envmap.save(env, path, layout=layout, size=32)
    back = envmap.load(path)
    assert back.layout == layout
    p0, p1 = env.power(), back.power()
    # Crosses store the cube itself: exact. Lat-long / probe are resampled from the cube (nearest texel,
    # 2×2 per pixel): a few percent at 32² (the probe rim is the coarsest part).
    tol = 1e-6 if "cross" in layout else 0.05
    np.testing.assert_allclose(p1, p0, rtol=tol)
    # The sun (a flat disc) stays where it was: compare energy-weighted centroids of the bright texels.
    def sun_centroid(e):
        cube = np.asarray(e.to_cube(32))
        lum = envmap.luminance(cube) * cubemap.texel_solid_angles(32)
        lum = np.where(envmap.luminance(cube) > 0.5 * envmap.luminance(cube).max(), lum, 0)
        c = np.einsum("fij,fijk->k", lum, cubemap.texel_directions(32))
        return c / np.linalg.norm(c)

    angle = np.degrees(np.arccos(np.clip(sun_centroid(env) @ sun_centroid(back), -1, 1)))
    assert angle < 90 / 32  # within one texel of the cube


def test_six_face_folder(tmp_path):
    env = envmap.load("builtin:studio")
    envmap.save(env, tmp_path / "faces", layout="cube", size=16)
    back = envmap.load(tmp_path / "faces")
    assert back.layout == "faces"
    np.testing.assert_allclose(np.asarray(back.to_cube(16)), np.asarray(env.to_cube(16)), rtol=1e-6)
    np.testing.assert_allclose(cube_energy(back.to_cube(8)), cube_energy(env.to_cube(16)), rtol=1e-6)


def test_layout_detection_and_override():
    assert envmap.detect_layout((512, 1024)) == "latlong"
    assert envmap.detect_layout((512, 512)) == "probe"
    assert envmap.detect_layout((400, 300)) == "vcross"
    assert envmap.detect_layout((300, 400)) == "hcross"
    with pytest.raises(AllfreqError, match="aspect ratio 5:3"):
        envmap.detect_layout((3, 5))


def test_probe_of_uniform_is_uniform():
    img = np.ones((256, 256, 3), np.float32)
    env = envmap.ImageEnvironment(img, "probe")
    cube = np.asarray(env.to_cube(16))
    # Texel coverage of the splat (COVERAGE_TOL) and the probe's Jacobian quadrature, first order in pixel size.
    np.testing.assert_allclose(cube, 1.0, rtol=COVERAGE_TOL)
    np.testing.assert_allclose(env.power(), 4 * np.pi, rtol=0.01)


def test_rotation():
    env = envmap.load("builtin:point?dir=1,0,0&size=32")
    rot = envmap.rotation_matrix("y", 90)  # right-handed about +Y takes +X to −Z
    np.testing.assert_allclose(rot @ [1, 0, 0], [0, 0, -1], atol=1e-12)
    turned = env.rotated(rot)
    d, _ = turned.brightest()
    assert d @ [0, 0, -1] > 0.99
    # Energy survives the resampling (the fine cube holds the point texel exactly; 4×4 samples per texel).
    np.testing.assert_allclose(cube_energy(turned.to_cube(32)), env.power(), rtol=0.02)
    # Rotations compose, and the uniform environment is invariant.
    twice = turned.rotated(rot)
    np.testing.assert_allclose(twice.matrix, envmap.rotation_matrix("y", 180), atol=1e-12)
    uni = envmap.load("builtin:uniform?value=3").rotated(envmap.rotation_matrix([1, 2, 3], 37))
    np.testing.assert_allclose(np.asarray(uni.to_cube(16)), 3.0, rtol=1e-6)
    # Radiance lookups rotate the same way.
    sky = envmap.load("builtin:sky")
    q = np.array([[0.3, 0.5, 0.8]]) / np.linalg.norm([0.3, 0.5, 0.8])
    np.testing.assert_allclose(sky.rotated(rot).radiance(q @ rot.T), sky.radiance(q))


def test_rotation_by_identity_matches_cube():
    sky = envmap.load("builtin:sky?sun_radius=8")
    a = np.asarray(sky.rotated(np.eye(3)).to_cube(32))
    b = np.asarray(sky.to_cube(32))
    # Gathered from the 4× finer cube with 4×4 samples: the same texel means up to sub-texel aliasing at the
    # sun's hard edge; in L2 over the sphere they agree to 1%.
    w = cubemap.texel_solid_angles(32)[..., None]
    assert np.sqrt((w * (a - b) ** 2).sum() / (w * b**2).sum()) < 0.01


@pytest.mark.parametrize("spec, match", [
    ("builtin:nope", "unknown built-in environment 'nope'"),
    ("builtin:sky?elevation=abc", "elevation='abc' is not a number"),
    ("builtin:sky?elevation=100", "out of range"),
    ("builtin:sky?colour=1", "unknown parameter 'colour'"),
    ("builtin:point?dir=0,0,0", "zero vector"),
    ("builtin:point?size=12", "size 12 is not allowed"),
    ("builtin:uniform?value=-1", "out of range"),
])
def test_builtin_errors(spec, match):
    with pytest.raises(AllfreqError, match=match):
        envmap.load(spec)


def test_invalid_radiance_error_and_clamp(tmp_path):
    img = np.ones((8, 16, 3), np.float32)
    img[2, 3, 1] = np.nan
    img[4, 4, 0] = -1
    path = tmp_path / "bad.exr"
    images.write_image(path, img)
    with pytest.raises(AllfreqError, match="2 pixel"):
        envmap.load(path)
    env = envmap.load(path, clamp=True)
    assert env.clamped == 2
    assert np.isfinite(np.asarray(env.to_cube(8))).all()


def test_builtins_have_expected_character():
    studio = envmap.load("builtin:studio")
    cube = np.asarray(studio.to_cube(32))
    lum = envmap.luminance(cube)
    # Small bright lights over a dim gradient: the brightest 2% of texels carry most of the energy.
    w = cubemap.texel_solid_angles(32)
    e = (lum * w).reshape(-1)
    top = np.argsort(lum.reshape(-1))[::-1][: int(0.02 * lum.size)]
    assert e[top].sum() > 0.5 * e.sum()
    uni = envmap.load("builtin:uniform?value=0.5,1,2")
    np.testing.assert_allclose(uni.power(), 4 * np.pi * np.array([0.5, 1, 2]))
    point = envmap.load("builtin:point?power=3")
    np.testing.assert_allclose(point.power(), 3.0, rtol=1e-6)
    assert np.count_nonzero(envmap.luminance(np.asarray(point.to_cube(32)))) == 1


def test_cubes_rotated_together_are_the_cubes_rotated_alone():
    """rotate_cubes gathers several cubes with one set of rotated sample directions; each comes out as it does
    alone, to the bit, and a coarse cube read through the fine grid's texels is the coarse cube rotated alone."""
    rot = envmap.rotation_matrix("y", 37) @ envmap.rotation_matrix("x", 20)
    sky, studio = envmap.load("builtin:sky"), envmap.load("builtin:studio")
    coarse = np.asarray(studio.to_cube(16)) * 0.5
    a, b, c = envmap.rotate_cubes([sky, studio], rot, 16, [coarse])
    np.testing.assert_array_equal(a, sky.rotated(rot).cube_now(16))
    np.testing.assert_array_equal(b, envmap.rotate_cubes([studio], rot, 16)[0])
    np.testing.assert_array_equal(c, envmap.rotate_cubes([], rot, 16, [coarse])[0])
    # the coarse grid is the target grid: at the identity it is returned as it is
    np.testing.assert_array_equal(envmap.rotate_cubes([sky], np.eye(3), 16, [coarse])[1], coarse)


#: A blurred cube turned, against the turned cube blurred. The blur commutes with rotation on the sphere, but on
#: the 6×32×32 grid the turned one is also box-filtered by one texel, on a map whose blur (σ = 4°, 1.4 texels) is
#: barely resolved there. Measured 2.5–7.5% L2 on the studio and the sky (the sun's blurred spot); against a
#: 6×64×64 reference blurred and averaged down, the turned-then-blurred cube is 1.0–4.9% off, the blurred-then-
#: turned 2.8–7.0%. In the bounce part of a relit image that is at most 0.9% (docs/interreflection.md).
BLUR_ROTATION_TOL = 0.09


@pytest.mark.parametrize("spec", ["builtin:studio", "builtin:sky"])
def test_the_blur_commutes_with_rotation(spec):
    env = envmap.load(spec)
    w = cubemap.texel_solid_angles(32)[..., None]
    for rot in (envmap.rotation_matrix("y", 37), envmap.rotation_matrix("x", 20) @ envmap.rotation_matrix("z", 71)):
        turned_then_blurred = cubemap.blur(env.rotated(rot).cube_now(32), 4.0)
        blurred_then_turned = envmap.rotate_cubes([], rot, 32, [env.blurred(32, 4.0)])[0]
        err = np.sqrt((w * (blurred_then_turned - turned_then_blurred) ** 2).sum() / (w * turned_then_blurred**2).sum())
        assert err < BLUR_ROTATION_TOL, err
        # it keeps the environment's power (measured within 0.22%; the turned-then-blurred cube within 1.8%: the
        # sun of the sky, resampled from the 4× finer cube, gains power)
        np.testing.assert_allclose(cube_energy(blurred_then_turned), env.power(), rtol=0.005)
        np.testing.assert_allclose(cube_energy(turned_then_blurred), env.power(), rtol=0.02)
    np.testing.assert_array_equal(env.blurred(32, 4.0), cubemap.blur(env.to_cube(32), 4.0))


def test_a_name_or_an_unchanged_file_loads_once(tmp_path):
    """``envmap.load`` keeps what it loaded (issue 41: a new ``Lighting`` of the same name reuses the cubes made
    of it): the same built-in name, or the same unchanged file, gives the same object; a file changed on disk is
    read again; at most ``LOAD_CACHE`` are kept."""
    import os

    from allfreq.images import write_image

    a, b = envmap.load("builtin:studio"), envmap.load("builtin:studio")
    assert a is b and envmap.load("builtin:sky") is not a
    a.to_cube(16)
    assert relight.Lighting("builtin:studio", 50).base.to_cube(16) is a.to_cube(16)  # the cube made once
    f = tmp_path / "e.exr"
    write_image(f, np.full((8, 16, 3), 0.5, np.float32))
    e1 = envmap.load(f)
    assert envmap.load(str(f)) is e1
    write_image(f, np.full((8, 16, 3), 2.0, np.float32))
    os.utime(f, ns=(os.stat(f).st_atime_ns, os.stat(f).st_mtime_ns + 1_000_000))  # a later modification time
    e2 = envmap.load(f)
    assert e2 is not e1 and float(e2.to_cube(8).mean()) == pytest.approx(2.0, rel=1e-2)
    for i in range(envmap.LOAD_CACHE + 2):
        envmap.load(f"builtin:uniform?value={i + 1}")
    assert len(envmap._LOADED) <= envmap.LOAD_CACHE
