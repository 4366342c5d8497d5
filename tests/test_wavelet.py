"""Haar transform and non-linear approximation (conventions.md, "Haar wavelets")."""

from __future__ import annotations

import numpy as np
import pytest

from allfreq import envmap, wavelet

from conftest import TOL_F32, TOL_F64


@pytest.mark.parametrize("n", [1, 2, 8, 64])
def test_perfect_reconstruction_float64(n, rng):
    x = rng.normal(size=(2, 6, n, n))
    c = wavelet.haar2d(x)
    assert c.dtype == np.float64
    np.testing.assert_allclose(wavelet.ihaar2d(c), x, atol=TOL_F64)


def test_perfect_reconstruction_float32(rng):
    x = rng.random((3, 6, 32, 32)).astype(np.float32)
    c = wavelet.haar2d(x)
    assert c.dtype == np.float32
    np.testing.assert_allclose(wavelet.ihaar2d(c), x, atol=TOL_F32)


def test_parseval(rng):
    x = rng.normal(size=(6, 32, 32))
    c = wavelet.haar2d(x)
    assert abs((x**2).sum() - (c**2).sum()) < TOL_F64 * (x**2).sum()


def test_constant_map_is_one_coefficient_per_face():
    n = 16
    c = wavelet.haar2d(np.full((6, n, n), 2.5))
    np.testing.assert_allclose(c[:, 0, 0], 2.5 * n, atol=TOL_F64)  # <f, 1/n> summed over n² texels = 2.5 n
    c[:, 0, 0] = 0
    assert np.abs(c).max() < TOL_F64


def test_layout_of_a_single_detail():
    # One 2×2 step pattern in the top-left block of an 8×8 face is exactly the finest H coefficient at (0, 0)
    # of the block c[0:4, 4:8] (conventions.md layout).
    x = np.zeros((8, 8))
    x[0:2, 0:2] = [[1, -1], [1, -1]]
    c = wavelet.haar2d(x)
    expect = np.zeros((8, 8))
    expect[0, 4] = 2.0
    np.testing.assert_allclose(c, expect, atol=TOL_F64)


def test_support_solid_angles():
    n = 16
    sa = wavelet.support_solid_angles(n)
    sides = wavelet.support_sizes(n)
    assert sides[0, 0] == n and sides[0, 1] == n and sides[8, 8] == 2
    np.testing.assert_allclose(sa[:, 0, 0].sum(), 4 * np.pi)
    # The H coefficients of one level tile the face: their supports sum to the face's solid angle.
    for h in (1, 2, 4, 8):
        np.testing.assert_allclose(sa[0, :h, h:2 * h].sum(), 4 * np.pi / 6)


def test_error_falls_monotonically_with_m():
    cube = np.asarray(envmap.load("builtin:studio").to_cube(32))
    errs = []
    for m in (1, 10, 50, 200, 1000, 6144):
        approx = wavelet.select(cube, m, weighting="magnitude").to_cube()
        errs.append(float(np.sqrt(((approx - cube) ** 2).sum())))
        assert wavelet.select(cube, m).terms == m
    assert all(b <= a + 1e-9 for a, b in zip(errs, errs[1:], strict=False))
    assert errs[-1] < 1e-4 * np.sqrt((cube**2).sum())  # all coefficients: exact up to float32


def test_select_is_best_m_term_in_l2_for_magnitude(rng):
    # For an orthonormal basis, keeping the M largest |c| minimises the L2 error (monochrome cube).
    x = rng.normal(size=(6, 8, 8))
    cube = np.repeat(x[..., None], 3, axis=-1)
    m = 40
    sel = wavelet.select(cube, m, weighting="magnitude")
    c = wavelet.haar2d(x).reshape(-1)
    best = np.sort(c**2)[::-1][m:].sum()
    err = ((sel.to_cube()[..., 0] - x) ** 2).sum()
    assert abs(err - best) < 1e-6 * (c**2).sum()


def test_area_weighting_prefers_coarse_coefficients():
    cube = np.asarray(envmap.load("builtin:studio").to_cube(32))
    by_mag = wavelet.select(cube, 50, weighting="magnitude")
    by_area = wavelet.select(cube, 50, weighting="area")
    sizes = wavelet.support_sizes(32).reshape(-1)
    n2 = 32 * 32
    assert sizes[by_area.indices % n2].mean() > sizes[by_mag.indices % n2].mean()


def test_select_custom_weighting_and_determinism():
    cube = np.ones((6, 8, 8, 3))
    a = wavelet.select(cube, 3)
    b = wavelet.select(cube, 3)
    np.testing.assert_array_equal(a.indices, b.indices)
    np.testing.assert_array_equal(a.indices, [0, 64, 128])  # ties break toward the lower flat index
    only_face5 = wavelet.select(cube, 1, weighting=lambda mag, n: mag * (np.arange(6)[:, None, None] == 5))
    assert only_face5.indices.tolist() == [5 * 64]


@pytest.mark.parametrize("kind", ["distinct", "few values", "mostly zero"])
def test_select_keeps_the_set_of_a_stable_sort(kind, rng):
    """The partition in select() keeps exactly the terms a stable descending sort would (ties at the cut toward
    the lower index): the brute-force ranking, beside it."""
    n = 16
    for _ in range(40):
        if kind == "distinct":
            cube = rng.normal(size=(6, n, n, 3))
        elif kind == "few values":  # many exact ties in importance
            cube = rng.integers(-2, 3, size=(6, n, n, 3)).astype(np.float64)
        else:
            cube = np.where(rng.random((6, n, n, 1)) < 0.9, 0.0, rng.normal(size=(6, n, n, 3)))
        m = int(rng.integers(1, 6 * n * n))
        coeffs = np.moveaxis(wavelet.haar2d(np.moveaxis(cube, -1, 0)), 0, -1).reshape(-1, 3)
        importance = (np.abs(coeffs) @ wavelet.LUMA) * wavelet.support_solid_angles(n).reshape(-1)
        order = np.lexsort((np.arange(importance.size), -importance))
        got = wavelet.select(cube, m)
        np.testing.assert_array_equal(got.indices, np.sort(order[:m]))
        np.testing.assert_array_equal(got.values, coeffs[got.indices].astype(np.float32))
