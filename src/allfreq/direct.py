"""Monte Carlo direct lighting from an environment: the estimator of the per-pixel reference at low roughness.

Every shading point takes its samples from a fixed mix of strategies, combined with the balance heuristic (multi-
sample multiple importance sampling, Veach and Guibas 1995), each strategy's samples a Latin hypercube: the
environment's luminance (piecewise constant over the texels of a fine cube, uniform in face coordinates within a
texel), the cosine over the shading hemisphere, and GGX normal-distribution lobes of a few widths
(:data:`LOBE_ALPHAS`) reflected about the view, so that any glossy lobe down to α ≈ 0.05 is sampled where it is,
whatever the material. The estimate ``Σ f L V cos / Σ_k n_k p_k`` is unbiased for any BRDF (the cosine strategy
covers the hemisphere), and the radiance is the environment's own at each exact direction
(:meth:`allfreq.relight.Lighting.background`, the bilinear lookup Mitsuba's ``envmap`` makes), not a cube texel's
mean: a small bright source seen through a sharp lobe keeps its shape.

Against the cube quadrature of :func:`allfreq.render.reference` (every texel of a 6×n×n cube, its centre's BRDF
value and visibility) it has noise instead of bias; ``allfreq bench glossy`` measures both against Mitsuba.
"""

from __future__ import annotations

import math

import numpy as np

from . import cubemap
from .wavelet import LUMA

__all__ = ["EnvironmentSampler", "LOBE_ALPHAS", "MIX", "SAMPLER_CUBE", "direct_light", "ggx_pdf", "sample_ggx"]

#: Widths of the GGX lobes sampled about the view's mirror direction (a narrow lobe's samples go to waste on a
#: rough material but are weighted down by the balance heuristic, and the reverse).
LOBE_ALPHAS = (0.04, 0.12, 0.35)
#: Share of the samples each strategy takes: the environment, the cosine, then one per lobe of LOBE_ALPHAS.
MIX = (0.4, 0.15, 0.15, 0.15, 0.15)
#: Face resolution of the cube the environment's luminance is sampled from (6 × 256², 0.35° texels).
SAMPLER_CUBE = 256


class EnvironmentSampler:
    """Directions drawn in proportion to an environment's luminance × solid angle, and their density.

    Parameters
    ----------
    cube : (6, n, n, 3)
        The environment on a cube (rotated and exposed as the light is): the texels' mean radiance.
    """

    def __init__(self, cube: np.ndarray) -> None:
        cube = np.asarray(cube, dtype=np.float64)
        self.n = n = cube.shape[1]
        lum = (cube @ LUMA).clip(min=0.0)  # (6, n, n)
        # half the weight spread to each texel's 3 × 3 neighbourhood (within its face): a source that reaches a
        # texel the cube holds as dark (its radiance is read exactly, the cube is a texel mean; a bilinear lookup
        # reaches a little further) is still found there, not left to the rare cosine or lobe sample
        pad = np.pad(lum, ((0, 0), (1, 1), (1, 1)), mode="edge")
        near = np.max([pad[:, 1 + dy:1 + dy + n, 1 + dx:1 + dx + n] for dy in (-1, 0, 1) for dx in (-1, 0, 1)], axis=0)
        w = (0.5 * lum + 0.5 * near).reshape(-1) * cubemap.texel_solid_angles(n).reshape(-1)
        total = w.sum()
        if not total > 0:  # a black environment: sample uniformly (nothing to find anyway)
            w, total = cubemap.texel_solid_angles(n).reshape(-1), 4.0 * math.pi
        self.p = w / total  # probability of each texel
        self.cdf = np.cumsum(self.p)
        self.cdf[-1] = 1.0

    def sample(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Directions ``(m, 3)`` for uniform numbers ``u (m, 3)``, and their density per steradian ``(m,)``."""
        n = self.n
        t = np.minimum(np.searchsorted(self.cdf, u[:, 0], side="right"), self.p.size - 1)
        f, rem = np.divmod(t, n * n)
        j, i = np.divmod(rem, n)
        s = (i + u[:, 1]) / n
        tt = (j + u[:, 2]) / n
        d = cubemap.face_st_to_dir(f, s, tt)
        return d, self._density(self.p[t], s, tt)

    def pdf(self, d: np.ndarray) -> np.ndarray:
        """Density per steradian ``(m,)`` of drawing the unit directions ``d (m, 3)``."""
        face, s, t = cubemap.dir_to_face_st(d)
        n = self.n
        idx = face * n * n + np.minimum((t * n).astype(np.int64), n - 1) * n + np.minimum((s * n).astype(np.int64),
                                                                                              n - 1)
        return self._density(self.p[idx], s, t)

    def _density(self, p_texel, s, t):
        # uniform over the texel's (2/n)² of face coordinates (a, b); dω = da db / (1 + a² + b²)^(3/2)
        a, b = 2.0 * s - 1.0, 2.0 * t - 1.0
        return p_texel * (self.n * self.n / 4.0) * (1.0 + a * a + b * b) ** 1.5


def ggx_d(cos_h: np.ndarray, alpha: float) -> np.ndarray:
    """The GGX normal distribution at half-vector cosines ``cos_h``."""
    a2 = alpha * alpha
    c2 = cos_h * cos_h
    return a2 / (math.pi * ((a2 - 1.0) * c2 + 1.0) ** 2)


def sample_ggx(wo: np.ndarray, alpha: float, u: np.ndarray) -> np.ndarray:
    """Light directions ``(m, 3)`` (local frame, z the normal) reflected about half-vectors drawn from GGX ``D(h)
    cos θh`` for the views ``wo (m, 3)`` and uniform numbers ``u (m, 2)``; below the horizon where the reflection
    falls there (their estimate is zero)."""
    tan2 = alpha * alpha * u[:, 0] / np.maximum(1.0 - u[:, 0], 1e-12)
    cos_t = 1.0 / np.sqrt(1.0 + tan2)
    sin_t = np.sqrt(np.maximum(0.0, 1.0 - cos_t * cos_t))
    phi = 2.0 * math.pi * u[:, 1]
    h = np.stack([sin_t * np.cos(phi), sin_t * np.sin(phi), cos_t], axis=1)
    return 2.0 * np.sum(wo * h, axis=1, keepdims=True) * h - wo


def ggx_pdf(wi: np.ndarray, wo: np.ndarray, alpha: float) -> np.ndarray:
    """Density per steradian of :func:`sample_ggx` drawing ``wi`` for ``wo`` (local frame)."""
    h = wi + wo
    h /= np.maximum(np.linalg.norm(h, axis=1, keepdims=True), 1e-300)
    cos_h = np.abs(h[:, 2])
    return ggx_d(cos_h, alpha) * cos_h / (4.0 * np.maximum(np.abs(np.sum(wo * h, axis=1)), 1e-12))


def _latin(rng: np.random.Generator, points: int, count: int) -> np.ndarray:
    """Uniform numbers ``(points · count, 3)``, a Latin hypercube of ``count`` per point: along each axis one number
    in each of the ``count`` strata (the sun's share of an environment's samples is then fixed to a sample, not
    binomial), the strata of the axes paired at random."""
    strata = (np.arange(count)[None, :, None] + rng.random((points, count, 3))) / count
    for axis in range(3):
        strata[:, :, axis] = np.take_along_axis(strata[:, :, axis], rng.permuted(
            np.broadcast_to(np.arange(count), (points, count)), axis=1), axis=1)
    return strata.reshape(-1, 3)


def _counts(samples: int) -> list[int]:
    c = [int(round(m * samples)) for m in MIX]
    c[0] += samples - sum(c)
    return c


def direct_light(backend, points: np.ndarray, frames: np.ndarray, wo: np.ndarray, brdf_eval, light,
                 sampler: EnvironmentSampler, samples: int, eps: float, rng: np.random.Generator) -> np.ndarray:
    """Direct radiance ``(P, 3)`` at ``P`` points from the environment of ``light``, ``samples`` rays each.

    Parameters
    ----------
    backend : RayBackend
        Shadow rays (``occluded``).
    points : (P, 3)
    frames : (P, 3, 3)
        Rows: tangent, bitangent, shading normal (world space, orthonormal).
    wo : (P, 3)
        Local view directions (z up; at or above the horizon).
    brdf_eval : callable
        ``brdf_eval(wi (m, 3), wo (m, 3), rows (m,)) -> (m, 3)`` the BRDF of the points ``rows`` (local frame).
    light : Lighting
        Its ``background(dirs)`` is the radiance along world directions.
    sampler : EnvironmentSampler
    samples : int
        Rays per point, shared among the strategies as :data:`MIX`.
    """
    p = points.shape[0]
    counts = _counts(samples)
    out = np.zeros((p, 3))
    rows_all = np.arange(p)
    for k, count in enumerate(counts):
        if count == 0:
            continue
        rows = np.repeat(rows_all, count)
        u = _latin(rng, p, count)
        f = frames[rows]
        wl = wo[rows]
        if k == 0:
            world, _ = sampler.sample(u)
            local = np.einsum("mij,mj->mi", f, world)
        elif k == 1:
            r = np.sqrt(u[:, 0])
            phi = 2.0 * math.pi * u[:, 1]
            local = np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(np.maximum(0.0, 1.0 - u[:, 0]))], axis=1)
            world = np.einsum("mji,mj->mi", f, local)
        else:
            local = sample_ggx(wl, LOBE_ALPHAS[k - 2], u[:, :2])
            local /= np.maximum(np.linalg.norm(local, axis=1, keepdims=True), 1e-300)
            world = np.einsum("mji,mj->mi", f, local)
        up = local[:, 2] > 0.0
        rows, local, world, wl = rows[up], local[up], world[up], wl[up]
        if not rows.size:
            continue
        # the mix's density at each direction: Σ_j n_j p_j (the balance heuristic over the strategies' counts)
        mix = counts[0] * sampler.pdf(world) + counts[1] * local[:, 2] / math.pi
        for j, alpha in enumerate(LOBE_ALPHAS):
            if counts[2 + j]:
                mix = mix + counts[2 + j] * ggx_pdf(local, wl, alpha)
        vis = ~backend.occluded(points[rows] + eps * f[up][:, 2], world)
        if not vis.any():
            continue
        rows, local, world, wl, mix = rows[vis], local[vis], world[vis], wl[vis], mix[vis]
        val = brdf_eval(local, wl, rows) * light.background(world) * (local[:, 2] / mix)[:, None]
        np.add.at(out, rows, val)
    return out
