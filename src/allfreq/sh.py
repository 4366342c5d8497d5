"""Spherical harmonics: the low-frequency PRT baseline (Sloan, Kautz and Snyder 2002) for diffuse objects.

Real, orthonormal spherical harmonics ``Y_i``, ``i = l (l + 1) + m`` for ``0 <= l < order``, ``-l <= m <= l``
(``order²`` functions), on world directions with the polar axis **+Y** (the world's up) and azimuth
``φ = atan2(x, z)`` (the lat-long map's, conventions.md, up to its origin). No Condon–Shortley phase. For a
Lambert surface of albedo ``ρ`` the transport of vertex ``x`` is ``T_i(x) = ∫ V(x, ω) max(0, n·ω) Y_i(ω) dω``
(cube texel quadrature, the same rays as the wavelet precomputation). The outgoing radiance is
``ρ/π Σ_i T_i L_i``, with ``L_i`` the SH coefficients of the environment.

This is the baseline that the evaluation compares the wavelet method against. It is accurate for smooth
lighting and blurs sharp shadows.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from . import cubemap

__all__ = ["basis", "project_cube", "reconstruct_cube", "diffuse_transport", "count"]


def count(order: int) -> int:
    """Number of SH functions of bands ``0 .. order - 1``: ``order²``."""
    return order * order


def basis(dirs: np.ndarray, order: int) -> np.ndarray:
    """Real orthonormal SH ``Y_i(d)`` at unit directions ``(n, 3)``; returns ``(n, order²)`` float64."""
    if not 1 <= order <= 20:
        raise ValueError(f"SH order {order} is out of range (1 to 20)")
    d = np.asarray(dirs, dtype=np.float64)
    x = np.clip(d[:, 1], -1.0, 1.0)  # cos θ about +Y
    phi = np.arctan2(d[:, 0], d[:, 2])
    s = np.sqrt(np.maximum(1.0 - x * x, 0.0))
    out = np.zeros((d.shape[0], order * order))
    # Associated Legendre P_l^m(x) by the standard recurrences (no Condon-Shortley phase).
    pmm = np.ones_like(x)
    for m in range(order):
        if m > 0:
            pmm = pmm * (2 * m - 1) * s
        plm_2, plm_1 = None, pmm
        for l in range(m, order):
            if l == m:
                p = pmm
            elif l == m + 1:
                p = x * (2 * m + 1) * pmm
            else:
                p = ((2 * l - 1) * x * plm_1 - (l + m - 1) * plm_2) / (l - m)
            if l > m:
                plm_2, plm_1 = plm_1, p
            k = math.sqrt((2 * l + 1) / (4 * math.pi) * math.factorial(l - m) / math.factorial(l + m))
            if m == 0:
                out[:, l * (l + 1)] = k * p
            else:
                out[:, l * (l + 1) + m] = math.sqrt(2.0) * k * np.cos(m * phi) * p
                out[:, l * (l + 1) - m] = math.sqrt(2.0) * k * np.sin(m * phi) * p
    return out


@lru_cache(maxsize=8)
def _cube_basis(n: int, order: int) -> tuple[np.ndarray, np.ndarray]:
    """The basis at every texel centre of a ``6 × n × n`` cube and the texels' solid angles (cached: read only)."""
    dirs = cubemap.texel_directions(n).reshape(-1, 3)
    return basis(dirs, order), cubemap.texel_solid_angles(n).reshape(-1)


def project_cube(cube: np.ndarray, order: int) -> np.ndarray:
    """SH coefficients ``(order², 3)`` of an RGB cube ``(6, N, N, 3)`` (exact texel solid angles as weights)."""
    n = cube.shape[1]
    y, w = _cube_basis(n, order)
    return y.T @ (np.asarray(cube, dtype=np.float64).reshape(-1, 3) * w[:, None])


def reconstruct_cube(coeffs: np.ndarray, n: int) -> np.ndarray:
    """The SH expansion ``Σ_i c_i Y_i`` on a ``6 × n × n`` cube, ``(6, n, n, 3)``."""
    order = int(round(math.sqrt(coeffs.shape[0])))
    y, _ = _cube_basis(n, order)
    return (y @ coeffs).reshape(6, n, n, -1)


def diffuse_transport(backend, positions: np.ndarray, normals: np.ndarray, n: int, order: int,
                      epsilon: float, chunk: int = 1024) -> np.ndarray:
    """SH transport ``T_i(x) = Σ_texels V max(0, n·ω) Y_i dω`` of every vertex, ``(V, order²)`` float64.

    Visibility uses the wavelet precomputation's rays (:func:`allfreq.transport.cast_chunk`), so the two methods
    see exactly the same occluders.
    """
    from .transport import cast_chunk

    y, w = _cube_basis(n, order)
    dirs = cubemap.texel_directions(n).reshape(-1, 3)
    out = np.zeros((positions.shape[0], order * order))
    for a in range(0, positions.shape[0], chunk):
        b = min(a + chunk, positions.shape[0])
        nrm = np.ascontiguousarray(normals[a:b], dtype=np.float64)
        rays = cast_chunk(backend, positions[a:b], nrm, n, 1, epsilon, with_texels=True)
        for i in range(b - a):
            lo, hi = rays.offsets[i], rays.offsets[i + 1]
            tex = rays.texels[lo:hi][~rays.occluded[lo:hi]]
            weight = np.maximum(dirs[tex] @ nrm[i], 0.0) * w[tex]
            out[a + i] = weight @ y[tex]
    return out
