"""The Monte Carlo direct-light estimator (allfreq.direct) against closed forms and a brute-force quadrature."""

from __future__ import annotations

import math

import numpy as np
import pytest

from allfreq import brdf, cubemap, direct, envmap


class _Open:
    """A ray backend with nothing in the way."""

    def occluded(self, origins, dirs):
        return np.zeros(origins.shape[0], dtype=bool)


class _Light:
    def __init__(self, env):
        self.env = env

    def background(self, d):
        return np.asarray(self.env.radiance(d), dtype=np.float64)


def _estimate(env, material, wo_local, points=400, rays=256, seed=1):
    """``points`` independent estimates at one flat point (z up) seen from ``wo_local``: their mean and standard
    error (per channel)."""
    sampler = direct.EnvironmentSampler(env.to_cube(64))
    frames = np.broadcast_to(np.eye(3), (points, 3, 3)).copy()
    wo = np.broadcast_to(np.asarray(wo_local, float) / np.linalg.norm(wo_local), (points, 3)).copy()
    out = direct.direct_light(_Open(), np.zeros((points, 3)), frames, wo, lambda wi, wl, rows: material.eval(wi, wl),
                              _Light(env), sampler, rays, 1e-6, np.random.default_rng(seed))
    return out.mean(axis=0), out.std(axis=0) / math.sqrt(points)


#: Five standard errors: a correct estimator fails this one time in about 3.5 million per channel.
SIGMAS = 5.0


def test_a_lambertian_surface_under_a_uniform_sky_is_albedo_times_radiance():
    env = envmap.ConstantEnvironment([1.0, 2.0, 0.5])
    mean, se = _estimate(env, brdf.load("diffuse:reflectance=[0.8,0.5,0.2]"), [0.3, 0.1, 0.9])
    want = np.array([0.8, 0.5, 0.2]) * [1.0, 2.0, 0.5]
    assert (np.abs(mean - want) < SIGMAS * se + 1e-9).all(), (mean, want, se)
    assert (se < 0.01 * want).all()  # and usefully precise at 256 rays


def test_a_small_sun_on_a_lambertian_surface_is_its_irradiance():
    """A 1°-radius disc of radiance 5000 at 40° from the normal: E = Φ cos θ (Φ = L × the disc's solid angle),
    radiance ρ E / π. The environment strategy finds the disc (the cube it samples from is 6 × 64²)."""
    c = np.array([math.sin(math.radians(40.0)), 0.0, math.cos(math.radians(40.0))])
    r = math.radians(1.0)
    env = envmap.ProceduralEnvironment(lambda d: np.where(((d @ c) > math.cos(r))[..., None], 5000.0, 0.0)
                                       * np.ones(3), "disc")
    omega = 2.0 * math.pi * (1.0 - math.cos(r))
    mean, se = _estimate(env, brdf.load("diffuse:reflectance=0.5"), [0.0, 0.0, 1.0])
    want = 0.5 / math.pi * 5000.0 * omega * c[2]
    assert (np.abs(mean - want) < SIGMAS * se).all(), (mean, want, se)
    assert (se < 0.01 * want).all()


def _albedo_quadrature(material, wo):
    """``∫ f(wi, wo) cos θi dωi`` by a product Gauss-Legendre rule in polar coordinates about the mirror direction,
    dense near it (the lobe of α = 0.05 is a few degrees wide): the brute force beside the estimator."""
    r = np.array([-wo[0], -wo[1], wo[2]])
    t = np.cross(r, [0.0, 1.0, 0.0] if abs(r[1]) < 0.9 else [1.0, 0.0, 0.0])
    t /= np.linalg.norm(t)
    b = np.cross(r, t)
    edges = np.radians([0.0, 1.0, 3.0, 8.0, 20.0, 50.0, 180.0])
    x, w = np.polynomial.legendre.leggauss(64)
    total = np.zeros(3)
    phi = (np.arange(720) + 0.5) * (2.0 * math.pi / 720)
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        th = 0.5 * (hi - lo) * x + 0.5 * (hi + lo)
        wt = 0.5 * (hi - lo) * w * np.sin(th)
        d = (np.cos(th)[:, None, None] * r + np.sin(th)[:, None, None]
             * (np.cos(phi)[None, :, None] * t + np.sin(phi)[None, :, None] * b)).reshape(-1, 3)
        up = d[:, 2] > 0
        f = np.zeros((d.shape[0], 3))
        f[up] = material.eval(d[up], np.broadcast_to(wo, (int(up.sum()), 3)))
        total += np.einsum("nc,n,n->c", f, np.where(up, d[:, 2], 0.0),
                           np.repeat(wt, phi.size) * (2.0 * math.pi / phi.size))
    return total


@pytest.mark.parametrize("alpha", [0.05, 0.1, 0.3])
def test_a_rough_conductor_under_a_uniform_sky_is_its_albedo(alpha):
    """GGX at α = 0.05, 0.1 and 0.3 seen from 35°: the estimator's mean against the quadrature of its directional
    albedo (times the sky's radiance), within five standard errors and 1%."""
    m = brdf.load(f"roughconductor:alpha={alpha},specular_reflectance=[0.9,0.7,0.5]")
    wo = np.array([math.sin(math.radians(35.0)), 0.0, math.cos(math.radians(35.0))])
    want = _albedo_quadrature(m, wo)
    mean, se = _estimate(envmap.ConstantEnvironment([1.0, 1.0, 1.0]), m, wo)
    assert (np.abs(mean - want) < SIGMAS * se + 1e-9).all(), (mean, want, se)
    assert (np.abs(mean - want) < 0.01 * want).all(), (mean, want)


def test_the_environment_sampler_density_is_a_density():
    """It integrates to one over the sphere (quadrature over a fine cube's texels), and a drawn direction's
    density is the one :meth:`pdf` gives it."""
    env = envmap.load("builtin:sky")
    s = direct.EnvironmentSampler(env.to_cube(32))
    d = cubemap.texel_directions(128).reshape(-1, 3)
    assert abs(np.sum(s.pdf(d) * cubemap.texel_solid_angles(128).reshape(-1)) - 1.0) < 2e-3
    dirs, dens = s.sample(np.random.default_rng(3).random((1000, 3)))
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=1), 1.0, rtol=1e-12)
    np.testing.assert_allclose(s.pdf(dirs), dens, rtol=1e-9)
