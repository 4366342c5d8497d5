"""Direction parameterisations against docs/conventions.md."""

from __future__ import annotations

import numpy as np
import pytest

from allfreq import cubemap

from conftest import TOL_F64


def test_latlong_six_axes():
    # conventions.md: top row +Y, bottom −Y, u=0 −Z, u=1/4 +X, u=1/2 +Z, u=3/4 −X (v = 1/2 on the equator).
    cases = {
        (0.0, 0.5): (0, 0, -1), (0.25, 0.5): (1, 0, 0), (0.5, 0.5): (0, 0, 1), (0.75, 0.5): (-1, 0, 0),
        (0.3, 0.0): (0, 1, 0), (0.7, 1.0): (0, -1, 0),
    }
    for (u, v), d in cases.items():
        np.testing.assert_allclose(cubemap.latlong_to_dir(u, v), d, atol=TOL_F64)
    # And back (the poles have no defined u; check v only there).
    for (u, v), d in cases.items():
        uu, vv = cubemap.dir_to_latlong(np.array(d, float))
        assert abs(vv - v) < TOL_F64
        if 0 < v < 1:
            assert abs(uu - u) < TOL_F64


def test_latlong_matches_mitsuba_formula(rng):
    # Mitsuba 3 envmap.cpp: uv = (atan2(v.x, -v.z) / 2π, acos(v.y) / π), u wrapped into [0, 1).
    d = rng.normal(size=(1000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    u = np.arctan2(d[:, 0], -d[:, 2]) / (2 * np.pi) % 1.0
    v = np.arccos(d[:, 1]) / np.pi
    uu, vv = cubemap.dir_to_latlong(d)
    np.testing.assert_allclose(uu, u, atol=TOL_F64)
    np.testing.assert_allclose(vv, v, atol=TOL_F64)
    np.testing.assert_allclose(cubemap.latlong_to_dir(u, v), d, atol=1e-10)


@pytest.mark.parametrize("n", [1, 8, 32, 256])
def test_cube_solid_angles_sum_to_4pi(n):
    w = cubemap.texel_solid_angles(n)
    assert w.shape == (6, n, n)
    assert abs(w.sum() - 4 * np.pi) < 1e-9
    assert (w > 0).all()


def test_solid_angle_matches_numerical_integral():
    # The closed form against a midpoint rule on a 64× finer grid (Jacobian 1/(1+a²+b²)^{3/2} · da db).
    n, f = 4, 64
    e = (np.arange(n * f) + 0.5) / (n * f) * 2 - 1
    b, a = np.meshgrid(e, e, indexing="ij")
    jac = (2 / (n * f)) ** 2 / (1 + a * a + b * b) ** 1.5
    num = jac.reshape(n, f, n, f).sum(axis=(1, 3))
    np.testing.assert_allclose(cubemap.texel_solid_angles(n)[0], num, rtol=1e-4)


def test_opengl_face_table():
    # Face centres are the axes, in face order +X −X +Y −Y +Z −Z.
    axes = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    np.testing.assert_allclose(cubemap.face_st_to_dir(np.arange(6), 0.5, 0.5), axes, atol=TOL_F64)
    # OpenGL 4.6 table 8.19, corner (s, t) = (0, 0) of each face (sc = tc = −1 for every face).
    corners = np.array([[1, 1, 1], [-1, 1, -1], [-1, 1, -1], [-1, -1, 1], [-1, 1, 1], [1, 1, -1]], float)
    np.testing.assert_allclose(cubemap.face_st_to_dir(np.arange(6), 0.0, 0.0), corners / np.sqrt(3), atol=TOL_F64)


def test_face_round_trip(rng):
    d = rng.normal(size=(5000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    f, s, t = cubemap.dir_to_face_st(d)
    np.testing.assert_allclose(cubemap.face_st_to_dir(f, s, t), d, atol=1e-12)
    dirs = cubemap.texel_directions(16)
    idx = cubemap.dir_to_texel(dirs, 16)
    np.testing.assert_array_equal(idx.reshape(-1), np.arange(6 * 16 * 16))


def test_probe_mapping(rng):
    d, inside = cubemap.probe_to_dir(np.array([0.5, 1.0, 0.5, 0.75]), np.array([0.5, 0.5, 0.0, 0.5]))
    np.testing.assert_allclose(d[0], [0, 0, 1], atol=TOL_F64)  # centre: +Z
    np.testing.assert_allclose(d[1], [0, 0, -1], atol=1e-12)  # rim: −Z
    np.testing.assert_allclose(d[2], [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(d[3], [1, 0, 0], atol=TOL_F64)  # half radius to the right: +X
    assert inside.all()
    q = rng.normal(size=(1000, 3))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    u, v = cubemap.dir_to_probe(q)
    np.testing.assert_allclose(cubemap.probe_to_dir(u, v)[0], q, atol=1e-9)


@pytest.mark.parametrize("layout", ["hcross", "vcross"])
def test_cross_round_trip_and_seams(layout, rng):
    n = 8
    faces = rng.random((6, n, n, 3)).astype(np.float32)
    img = cubemap.cube_to_cross(faces, layout)
    assert img.shape[:2] == ((3 * n, 4 * n) if layout == "hcross" else (4 * n, 3 * n))
    np.testing.assert_array_equal(cubemap.cross_to_cube(img, layout), faces)
    # Seamless unfolding: directions of neighbouring pixels across every internal cell edge are close.
    dirs = cubemap.cube_to_cross(cubemap.texel_directions(n), layout, fill=np.nan)
    step = np.deg2rad(90 / n) * 1.8
    for axis in (0, 1):
        a = np.take(dirs, range(dirs.shape[axis] - 1), axis=axis)
        b = np.take(dirs, range(1, dirs.shape[axis]), axis=axis)
        ok = ~np.isnan(a[..., 0]) & ~np.isnan(b[..., 0])
        ang = np.arccos(np.clip(np.sum(a[ok] * b[ok], axis=-1), -1, 1))
        assert ang.max() < step


#: The blur of a one-texel light against the Gaussian it stands for: the mean of θ² over the blurred map is
#: 2σ² in the small-angle limit (a 2D Gaussian), less the truncation at 3σ (the 1.1% of the weight beyond it
#: carries about 6% of the moment: ≈ 0.95 · 2σ²). Measured 0.942–0.953 · 2σ² at σ = 4° and 8°, at the centre
#: of a face and at its corner (where three faces meet) alike; 4% around 0.95 holds both.
BLUR_MOMENT_RTOL = 0.04
#: Power (Σ value · dω) of a blurred impulse against the impulse's: the rows are normalised, not the columns, so
#: a texel's power spreads with its neighbours' solid angles; at most 1% at n = 32 (measured 0.33% at a corner).
BLUR_POWER_RTOL = 0.01


@pytest.mark.parametrize("sigma", [4.0, 8.0])
@pytest.mark.parametrize("where", ["centre", "corner"])
def test_blur_is_the_spherical_gaussian(sigma, where):
    n = 32
    dirs = cubemap.texel_directions(n).reshape(-1, 3)
    dw = cubemap.texel_solid_angles(n).reshape(-1)
    flat = cubemap.dir_to_texel(np.array([0.0, 1.0, 0.0]) if where == "centre"
                                else np.array([1.0, 1.0, 1.0]) / np.sqrt(3.0), n)
    impulse = np.zeros(6 * n * n)
    impulse[flat] = 1.0 / dw[flat]
    out = cubemap.blur(impulse.reshape(6, n, n), sigma).reshape(-1).astype(np.float64)
    assert (out >= 0).all()
    power = float(np.sum(out * dw))
    assert power == pytest.approx(1.0, rel=BLUR_POWER_RTOL)
    theta = np.arccos(np.clip(dirs @ dirs[flat], -1, 1))
    moment = float(np.sum(out * dw * theta**2)) / power
    assert moment == pytest.approx(0.95 * 2 * np.radians(sigma) ** 2, rel=BLUR_MOMENT_RTOL)


def test_blur_keeps_a_constant_and_zero():
    n = 16
    const = np.full((6, n, n, 3), 2.5, np.float32)
    np.testing.assert_allclose(cubemap.blur(const, 6.0), const, rtol=1e-6)
    assert cubemap.blur(const, 0.0) is const or np.array_equal(cubemap.blur(const, 0.0), const)
    with pytest.raises(ValueError, match="positive angle"):
        cubemap.blur_matrix(n, -1.0)
