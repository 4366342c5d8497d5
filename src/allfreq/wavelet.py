"""Orthonormal non-standard 2D Haar wavelets on cube faces, and non-linear approximation.

The layout of coefficients (in-place Mallat ordering, flat index ``face * N² + row * N + col``) and the
selection rule are defined in ``docs/conventions.md`` ("Haar wavelets").

Examples
--------
>>> import numpy as np
>>> from allfreq import wavelet
>>> x = np.random.default_rng(0).random((6, 8, 8))
>>> c = wavelet.haar2d(x)
>>> bool(np.allclose(wavelet.ihaar2d(c), x))
True
>>> bool(np.isclose((x ** 2).sum(), (c ** 2).sum()))   # Parseval
True
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache

import numba as nb
import numpy as np

from .cubemap import texel_solid_angles

__all__ = [
    "haar2d",
    "ihaar2d",
    "support_solid_angles",
    "support_sizes",
    "select",
    "SparseLight",
    "LUMA",
]

#: Rec. 709 luminance weights, used to rank RGB coefficients.
LUMA = np.array([0.2126, 0.7152, 0.0722])


def _check_square_pow2(n: int, m: int) -> None:
    if n != m or n < 1 or (n & (n - 1)) != 0:
        raise ValueError(f"faces must be square with a power-of-two side, got {n}×{m}")


def haar2d(x: np.ndarray) -> np.ndarray:
    """Forward orthonormal non-standard 2D Haar transform over the last two axes.

    Parameters
    ----------
    x : (..., N, N) float
        Images (e.g. cube maps shaped ``(..., 6, N, N)``); ``N`` a power of two.

    Returns
    -------
    (..., N, N)
        Coefficients in the in-place Mallat layout of the conventions, same dtype as ``x`` (float64 for
        integer input).
    """
    x = np.asarray(x)
    _check_square_pow2(x.shape[-2], x.shape[-1])
    c = np.array(x, dtype=np.result_type(x.dtype, np.float32), copy=True)
    h = c.shape[-1]
    while h > 1:
        blk = c[..., :h, :h]
        p = blk[..., 0::2, 0::2]
        q = blk[..., 0::2, 1::2]
        r = blk[..., 1::2, 0::2]
        w = blk[..., 1::2, 1::2]
        pq, rw = p + q, r + w
        dpq, drw = p - q, r - w
        avg = 0.5 * (pq + rw)
        hor = 0.5 * (dpq + drw)
        ver = 0.5 * (pq - rw)
        dia = 0.5 * (dpq - drw)
        k = h // 2
        c[..., :k, :k] = avg
        c[..., :k, k:h] = hor
        c[..., k:h, :k] = ver
        c[..., k:h, k:h] = dia
        h = k
    return c


@nb.njit(cache=True, nogil=True)
def _haar_cube(c, half):
    """:func:`haar2d` in place over the faces of an RGB cube ``c (6, N, N, C)``: the same operations in the same
    order and precision (``half`` = 0.5 in ``c``'s dtype), so the same bits, without numpy's per-level calls."""
    h = c.shape[1]
    nch = c.shape[3]
    tmp = np.empty((h // 2 if h > 1 else 1, h // 2 if h > 1 else 1, 4), dtype=c.dtype)
    while h > 1:
        k = h // 2
        for f in range(6):
            for ch in range(nch):
                for y in range(k):
                    for x in range(k):
                        p = c[f, 2 * y, 2 * x, ch]
                        q = c[f, 2 * y, 2 * x + 1, ch]
                        r = c[f, 2 * y + 1, 2 * x, ch]
                        w = c[f, 2 * y + 1, 2 * x + 1, ch]
                        pq = p + q
                        rw = r + w
                        dpq = p - q
                        drw = r - w
                        tmp[y, x, 0] = half * (pq + rw)
                        tmp[y, x, 1] = half * (dpq + drw)
                        tmp[y, x, 2] = half * (pq - rw)
                        tmp[y, x, 3] = half * (dpq - drw)
                for y in range(k):
                    for x in range(k):
                        c[f, y, x, ch] = tmp[y, x, 0]
                        c[f, y, k + x, ch] = tmp[y, x, 1]
                        c[f, k + y, x, ch] = tmp[y, x, 2]
                        c[f, k + y, k + x, ch] = tmp[y, x, 3]
        h = k
    return c


def ihaar2d(c: np.ndarray) -> np.ndarray:
    """Inverse of :func:`haar2d` over the last two axes, shape ``(..., N, N)``."""
    c = np.asarray(c)
    _check_square_pow2(c.shape[-2], c.shape[-1])
    x = np.array(c, dtype=np.result_type(c.dtype, np.float32), copy=True)
    n = x.shape[-1]
    h = 1
    while h < n:
        a = x[..., :h, :h].copy()
        hor = x[..., :h, h:2 * h].copy()
        ver = x[..., h:2 * h, :h].copy()
        dia = x[..., h:2 * h, h:2 * h].copy()
        blk = x[..., :2 * h, :2 * h]
        blk[..., 0::2, 0::2] = 0.5 * (a + hor + ver + dia)
        blk[..., 0::2, 1::2] = 0.5 * (a - hor + ver - dia)
        blk[..., 1::2, 0::2] = 0.5 * (a + hor - ver - dia)
        blk[..., 1::2, 1::2] = 0.5 * (a - hor - ver + dia)
        h *= 2
    return x


@lru_cache(maxsize=16)
def _support_sizes(n: int) -> np.ndarray:
    side = np.empty((n, n), dtype=np.int64)
    side[0, 0] = n
    h = 1
    while h < n:
        side[:h, h:2 * h] = n // h
        side[h:2 * h, :h] = n // h
        side[h:2 * h, h:2 * h] = n // h
        h *= 2
    side.setflags(write=False)
    return side


def support_sizes(n: int) -> np.ndarray:
    """Side length in texels of the square support of each coefficient of an ``N × N`` face, ``(N, N)`` int."""
    return _support_sizes(int(n))


@lru_cache(maxsize=16)
def _support_solid_angles(n: int) -> np.ndarray:
    omega = texel_solid_angles(n)[0]
    out = np.empty((n, n))
    out[0, 0] = omega.sum()
    h = 1
    while h < n:
        side = n // h
        sums = omega.reshape(h, side, h, side).sum(axis=(1, 3))
        out[:h, h:2 * h] = sums
        out[h:2 * h, :h] = sums
        out[h:2 * h, h:2 * h] = sums
        h *= 2
    full = np.broadcast_to(out, (6, n, n)).copy()
    full.setflags(write=False)
    return full


def support_solid_angles(n: int) -> np.ndarray:
    """Exact solid angle (sr) of the support of each Haar coefficient of a ``6 × N × N`` cube, ``(6, N, N)``."""
    return _support_solid_angles(int(n))


@dataclass(frozen=True)
class SparseLight:
    """An M-term wavelet approximation of a cube-map lighting vector.

    Attributes
    ----------
    indices : (M,) int64
        Flat coefficient indices (``face * N² + row * N + col``), ascending.
    values : (M, 3) float32
        RGB Haar coefficients of the radiance (no solid-angle factor).
    n : int
        Face resolution of the cube.
    """

    indices: np.ndarray
    values: np.ndarray
    n: int

    @property
    def terms(self) -> int:
        """Number of kept coefficients M."""
        return int(self.indices.size)

    def dense(self) -> np.ndarray:
        """Dense coefficient array ``(6, N, N, 3)`` with zeros where nothing was kept."""
        out = np.zeros((6 * self.n * self.n, 3), dtype=np.float32)
        out[self.indices] = self.values
        return out.reshape(6, self.n, self.n, 3)

    def to_cube(self) -> np.ndarray:
        """Radiance of the approximation on the cube, ``(6, N, N, 3)`` float32."""
        return np.moveaxis(ihaar2d(np.moveaxis(self.dense(), -1, 0)), 0, -1)


Weighting = Callable[[np.ndarray, int], np.ndarray]


def select(
    cube: np.ndarray,
    m: int,
    weighting: str | Weighting = "area",
    coefficients: np.ndarray | None = None,
) -> SparseLight:
    """Keep the ``m`` most important Haar coefficients of an RGB cube-map lighting vector.

    Parameters
    ----------
    cube : (6, N, N, 3) float
        Radiance on the cube.
    m : int
        Number of coefficients to keep (clipped to ``6 N²``).
    weighting : {"area", "magnitude"} or callable
        ``"area"`` (default): luminance of ``|c|`` times the solid angle of the coefficient's support (Ng,
        Ramamoorthi and Hanrahan 2003). ``"magnitude"``: luminance of ``|c|``. A callable
        ``f(abs_luma (6, N, N), n) -> (6, N, N) importance`` gives other weights (e.g. transport-weighted).
    coefficients : (6, N, N, 3) float, optional
        Pre-computed Haar coefficients of ``cube`` (skips the transform).

    Returns
    -------
    SparseLight
    """
    cube = np.asarray(cube)
    if cube.ndim != 4 or cube.shape[0] != 6 or cube.shape[-1] != 3:
        raise ValueError(f"expected a (6, N, N, 3) cube, got shape {cube.shape}")
    n = cube.shape[1]
    if coefficients is None:
        dtype = np.result_type(cube.dtype, np.float32)
        if dtype in (np.float32, np.float64):  # haar2d's arithmetic, in one compiled pass
            _check_square_pow2(cube.shape[1], cube.shape[2])
            coefficients = _haar_cube(np.array(cube, dtype=dtype, copy=True), dtype.type(0.5))
        else:
            coefficients = np.moveaxis(haar2d(np.moveaxis(cube, -1, 0)), 0, -1)
    flat = coefficients.reshape(-1, 3)
    mag = np.abs(flat) @ LUMA
    if weighting == "area":
        importance = mag * support_solid_angles(n).reshape(-1)
    elif weighting == "magnitude":
        importance = mag
    elif callable(weighting):
        importance = np.asarray(weighting(mag.reshape(6, n, n), n), dtype=np.float64).reshape(-1)
    else:
        raise ValueError(f"unknown weighting {weighting!r} (allowed: 'area', 'magnitude' or a callable)")
    total = flat.shape[0]
    m = int(max(0, min(m, total)))
    if m == total:
        keep = np.arange(total)
    elif m == 0:
        keep = np.zeros(0, dtype=np.int64)
    elif np.isfinite(importance).all():
        # The m largest, ties at the cut toward the lower index: the set a stable descending sort would keep,
        # found by a partition (a sort of all 6N² costs most of a light change's selection).
        cut = np.partition(importance, total - m)[total - m]
        above = np.flatnonzero(importance > cut)
        ties = np.flatnonzero(importance == cut)[: m - above.size]
        keep = np.sort(np.concatenate([above, ties]))
    else:  # NaN: rank as the stable sort does (NaN last)
        order = np.lexsort((np.arange(total), -importance))
        keep = np.sort(order[:m])
    return SparseLight(indices=keep.astype(np.int64), values=flat[keep].astype(np.float32), n=n)


def top_k_rows(x: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices and values of the ``k`` largest-magnitude entries of each row of ``x``.

    Parameters
    ----------
    x : (R, D) float
    k : int

    Returns
    -------
    indices : (R, k) int64, ascending within each row
    values : (R, k), same dtype as ``x``
    """
    k = min(k, x.shape[1])
    part = np.argpartition(-np.abs(x), k - 1, axis=1)[:, :k]
    part.sort(axis=1)
    return part, np.take_along_axis(x, part, axis=1)
