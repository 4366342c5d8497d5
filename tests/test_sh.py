"""Spherical harmonics baseline: orthonormality, projection round trips, and the diffuse furnace."""

from __future__ import annotations

import math

import numpy as np

from allfreq import cubemap, envmap, sh
from allfreq.formats import load_scene
from allfreq.visibility import RAY_EPSILON, EmbreeBackend

#: Texel quadrature of products of SH up to band 9 on a 6×64×64 cube: the integrands are smooth polynomials of
#: degree ≤ 18 in the direction, and the midpoint rule on 64² texels per face is accurate to ~1e-4 for them.
ORTHO_TOL = 1e-3


def test_orthonormal_on_the_sphere():
    order = 10
    y = sh.basis(cubemap.texel_directions(64).reshape(-1, 3), order)
    w = cubemap.texel_solid_angles(64).reshape(-1)
    gram = y.T @ (y * w[:, None])
    np.testing.assert_allclose(gram, np.eye(order * order), atol=ORTHO_TOL)


def test_closed_forms():
    d = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    y = sh.basis(d, 2)
    np.testing.assert_allclose(y[:, 0], 0.5 / math.sqrt(math.pi))  # Y_00 = 1 / (2 sqrt(π))
    c1 = math.sqrt(3 / (4 * math.pi))
    np.testing.assert_allclose(y[:, 2], c1 * d[:, 1], atol=1e-15)  # Y_10 ∝ cos θ = y (polar axis +Y)
    np.testing.assert_allclose(y[:, 3], c1 * d[:, 2], atol=1e-15)  # Y_11 ∝ sin θ cos φ = z
    np.testing.assert_allclose(y[:, 1], c1 * d[:, 0], atol=1e-15)  # Y_1-1 ∝ sin θ sin φ = x


def test_projection_round_trip_and_uniform():
    rng = np.random.default_rng(0)
    coeffs = rng.normal(size=(sh.count(6), 3))
    cube = sh.reconstruct_cube(coeffs, 64)
    np.testing.assert_allclose(sh.project_cube(cube, 6), coeffs, atol=ORTHO_TOL * np.abs(coeffs).sum())
    uni = sh.project_cube(np.asarray(envmap.load("builtin:uniform?value=2").to_cube(32)), 4)
    np.testing.assert_allclose(uni[0], 2 * math.sqrt(4 * math.pi), rtol=1e-9)  # ∫ 2 Y_00 = 2 · 2 sqrt(π)
    assert np.abs(uni[1:]).max() < 1e-9


def test_diffuse_furnace_and_clamped_cosine():
    # An unoccluded floor vertex under L = 1: irradiance π exactly from band 0 (the other bands cancel).
    sc = load_scene("builtin:ground?vertices=9&size=1", "diffuse")
    be = EmbreeBackend(sc.vertices, sc.faces)
    t = sh.diffuse_transport(be, sc.vertices, sc.normals, 32, 3, RAY_EPSILON * sc.diagonal)
    light = sh.project_cube(np.ones((6, 32, 32, 3)), 3)
    np.testing.assert_allclose(t @ light[:, 0], math.pi, rtol=1e-3)
    # Band-1 transport of a +Y normal: ∫ max(0, y) Y_10 dω = sqrt(3/(4π)) · 2π/3 (the clamped-cosine lobe).
    np.testing.assert_allclose(t[:, 2], math.sqrt(3 / (4 * math.pi)) * 2 * math.pi / 3, rtol=1e-3)
