"""numba kernels that resample environment maps onto cube maps (conventions.md, "Environment resampling").

The splatting kernels split every source pixel into ``s × s`` sub-pixels and add each sub-pixel's
radiance × solid angle to the cube texel holding its centre. They return the accumulated energy per texel
``(6 n², 3)``, so that dividing by the exact texel solid angles gives mean radiance and the total energy is that
of the source, exactly.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

_PAR = dict(cache=True, nogil=True, fastmath=False)


@nb.njit(inline="always", **_PAR)
def face_st(x, y, z):
    """Face and ``(s, t)`` in ``[0, 1]`` of direction ``(x, y, z)`` (any length; the OpenGL major-axis rule of
    conventions.md)."""
    ax, ay, az = abs(x), abs(y), abs(z)
    if ax >= ay and ax >= az:
        if x >= 0.0:
            f, sc, tc, ma = 0, -z, -y, ax
        else:
            f, sc, tc, ma = 1, z, -y, ax
    elif ay >= az:
        if y >= 0.0:
            f, sc, tc, ma = 2, x, z, ay
        else:
            f, sc, tc, ma = 3, x, -z, ay
    else:
        if z >= 0.0:
            f, sc, tc, ma = 4, x, -y, az
        else:
            f, sc, tc, ma = 5, -x, -y, az
    return f, 0.5 * (sc / ma + 1.0), 0.5 * (tc / ma + 1.0)


@nb.njit(inline="always", **_PAR)
def _face_texel(x, y, z, n):
    """Face, row and column ``(f, j, i)`` of the texel of a ``6 × n × n`` cube holding direction ``(x, y, z)``
    (any length; the OpenGL major-axis rule of conventions.md)."""
    f, s, t = face_st(x, y, z)
    i = int(s * n)
    j = int(t * n)
    if i > n - 1:
        i = n - 1
    if j > n - 1:
        j = n - 1
    if i < 0:
        i = 0
    if j < 0:
        j = 0
    return f, j, i


@nb.njit(inline="always", **_PAR)
def _texel(x, y, z, n):
    """Flat index ``f n² + j n + i`` of :func:`_face_texel`."""
    f, j, i = _face_texel(x, y, z, n)
    return f * n * n + j * n + i


@nb.njit(inline="always", **_PAR)
def _face_point(f, a, b):
    """The point ``(a, b)`` in ``[-1, 1]²`` of face ``f`` on the unit cube (conventions.md; not normalised)."""
    if f == 0:
        return 1.0, -b, -a
    elif f == 1:
        return -1.0, -b, a
    elif f == 2:
        return a, 1.0, b
    elif f == 3:
        return a, -1.0, -b
    elif f == 4:
        return a, -b, 1.0
    return -a, -b, -1.0


@nb.njit(inline="always", **_PAR)
def _face_dir(f, a, b):
    """:func:`_face_point`, normalised."""
    x, y, z = _face_point(f, a, b)
    inv = 1.0 / math.sqrt(x * x + y * y + z * z)
    return x * inv, y * inv, z * inv


@nb.njit(inline="always", **_PAR)
def _rect(x, y):
    return math.atan2(x * y, math.sqrt(x * x + y * y + 1.0))


def _chunks(total: int, parts: int) -> np.ndarray:
    return np.linspace(0, total, parts + 1).astype(np.int64)


@nb.njit(parallel=True, **_PAR)
def _splat_latlong(img, s, n, bounds):
    h, w = img.shape[0], img.shape[1]
    nparts = bounds.size - 1
    acc = np.zeros((nparts, 6 * n * n, 3))
    sphi = np.empty(w * s)
    cphi = np.empty(w * s)
    for k in range(w * s):
        phi = 2.0 * math.pi * (k + 0.5) / (w * s)
        sphi[k] = math.sin(phi)
        cphi[k] = math.cos(phi)
    for p in nb.prange(nparts):
        for j in range(bounds[p], bounds[p + 1]):
            for a in range(s):
                t0 = math.pi * (j + a / s) / h
                t1 = math.pi * (j + (a + 1.0) / s) / h
                tc = 0.5 * (t0 + t1)
                dw = (2.0 * math.pi / (w * s)) * (math.cos(t0) - math.cos(t1))
                st, ct = math.sin(tc), math.cos(tc)
                for i in range(w):
                    r, g, b = img[j, i, 0] * dw, img[j, i, 1] * dw, img[j, i, 2] * dw
                    if r == 0.0 and g == 0.0 and b == 0.0:
                        continue
                    for c in range(s):
                        k = i * s + c
                        idx = _texel(st * sphi[k], ct, -st * cphi[k], n)
                        acc[p, idx, 0] += r
                        acc[p, idx, 1] += g
                        acc[p, idx, 2] += b
    return acc.sum(axis=0)


@nb.njit(parallel=True, **_PAR)
def _splat_probe(img, s, n, bounds):
    h, w = img.shape[0], img.shape[1]
    nparts = bounds.size - 1
    acc = np.zeros((nparts, 6 * n * n, 3))
    da = 2.0 / (w * s)
    db = 2.0 / (h * s)
    for p in nb.prange(nparts):
        for j in range(bounds[p], bounds[p + 1]):
            for a in range(s):
                bb = 1.0 - 2.0 * (j + (a + 0.5) / s) / h
                for i in range(w):
                    for c in range(s):
                        aa = 2.0 * (i + (c + 0.5) / s) / w - 1.0
                        r = math.sqrt(aa * aa + bb * bb)
                        if r > 1.0:
                            continue
                        th = math.pi * r
                        if r > 0.0:
                            k = math.sin(th) / r
                        else:
                            k = math.pi
                        dw = math.pi * k * da * db
                        idx = _texel(k * aa if r > 0.0 else 0.0, k * bb if r > 0.0 else 0.0, math.cos(th), n)
                        acc[p, idx, 0] += img[j, i, 0] * dw
                        acc[p, idx, 1] += img[j, i, 1] * dw
                        acc[p, idx, 2] += img[j, i, 2] * dw
    return acc.sum(axis=0)


@nb.njit(parallel=True, **_PAR)
def _splat_cube(faces, s, n):
    m = faces.shape[1]
    acc = np.zeros((6, 6 * n * n, 3))
    ms = m * s
    for f in nb.prange(6):
        for j in range(m):
            for a in range(s):
                y0 = 2.0 * (j * s + a) / ms - 1.0
                y1 = 2.0 * (j * s + a + 1) / ms - 1.0
                for i in range(m):
                    for c in range(s):
                        x0 = 2.0 * (i * s + c) / ms - 1.0
                        x1 = 2.0 * (i * s + c + 1) / ms - 1.0
                        dw = _rect(x1, y1) - _rect(x0, y1) - _rect(x1, y0) + _rect(x0, y0)
                        x, y, z = _face_dir(f, 0.5 * (x0 + x1), 0.5 * (y0 + y1))
                        idx = _texel(x, y, z, n)
                        acc[f, idx, 0] += faces[f, j, i, 0] * dw
                        acc[f, idx, 1] += faces[f, j, i, 1] * dw
                        acc[f, idx, 2] += faces[f, j, i, 2] * dw
    return acc.sum(axis=0)


@nb.njit(parallel=True, **_PAR)
def _rotate_gather(fa, fb, fc, two, coarse, ratio, rot, n, s, sub_w):
    """Rotated resampling of up to three cubes at once: out texel = Σ w · src[texel(Rᵀ d)] over its ``s × s``
    sub-sample directions ``d`` (the sub-texel centres, made here: the texel lookup needs no normalisation).

    ``fa`` and, if ``two``, ``fb`` are ``(6, M, M, 3)``; if ``coarse``, ``fc`` ``(6, M / ratio, M / ratio, 3)`` is
    read at the coarse texel holding the fine one. ``sub_w`` ``(n², s²)`` holds the normalised sub-sample weights
    of a face's texels (the same on every face); ``rot`` is the 3×3 rotation R (the lookup uses its transpose).
    Returns ``(3, 6 n², 3)`` float32 (the unused ones zero), accumulated in float64; each output cube comes out as
    it would alone.
    """
    nf = fa.shape[1]
    total = 6 * n * n
    out = np.zeros((3, total, 3), dtype=np.float32)
    inv = 1.0 / (n * s)  # exact: n and s are powers of two
    for t in nb.prange(total):
        f = t // (n * n)
        rem = t - f * n * n
        j = rem // n
        i = rem - j * n
        r0 = g0 = b0 = r1 = g1 = b1 = r2 = g2 = b2 = 0.0
        for a in range(s):
            bb = 2.0 * ((j * s + a + 0.5) * inv) - 1.0
            for b in range(s):
                aa = 2.0 * ((i * s + b + 0.5) * inv) - 1.0
                x, y, z = _face_point(f, aa, bb)
                # Rᵀ d
                qx = rot[0, 0] * x + rot[1, 0] * y + rot[2, 0] * z
                qy = rot[0, 1] * x + rot[1, 1] * y + rot[2, 1] * z
                qz = rot[0, 2] * x + rot[1, 2] * y + rot[2, 2] * z
                g, jj, ii = _face_texel(qx, qy, qz, nf)
                wk = sub_w[rem, a * s + b]
                r0 += wk * fa[g, jj, ii, 0]
                g0 += wk * fa[g, jj, ii, 1]
                b0 += wk * fa[g, jj, ii, 2]
                if two:
                    r1 += wk * fb[g, jj, ii, 0]
                    g1 += wk * fb[g, jj, ii, 1]
                    b1 += wk * fb[g, jj, ii, 2]
                if coarse:
                    jc = jj // ratio
                    ic = ii // ratio
                    r2 += wk * fc[g, jc, ic, 0]
                    g2 += wk * fc[g, jc, ic, 1]
                    b2 += wk * fc[g, jc, ic, 2]
        out[0, t, 0] = r0
        out[0, t, 1] = g0
        out[0, t, 2] = b0
        out[1, t, 0] = r1
        out[1, t, 1] = g1
        out[1, t, 2] = b1
        out[2, t, 0] = r2
        out[2, t, 1] = g2
        out[2, t, 2] = b2
    return out


def splat_latlong(img: np.ndarray, s: int, n: int) -> np.ndarray:
    """Energy per cube texel ``(6 n², 3)`` float64 of a lat-long image ``(H, W, 3)`` split ``s × s``."""
    return _splat_latlong(np.ascontiguousarray(img, dtype=np.float32), int(s), int(n), _chunks(img.shape[0], 8))


def splat_probe(img: np.ndarray, s: int, n: int) -> np.ndarray:
    """Energy per cube texel ``(6 n², 3)`` of an angular probe ``(H, W, 3)`` split ``s × s``."""
    return _splat_probe(np.ascontiguousarray(img, dtype=np.float32), int(s), int(n), _chunks(img.shape[0], 8))


def splat_cube(faces: np.ndarray, s: int, n: int) -> np.ndarray:
    """Energy per cube texel ``(6 n², 3)`` of a source cube ``(6, M, M, 3)`` split ``s × s``."""
    return _splat_cube(np.ascontiguousarray(faces, dtype=np.float32), int(s), int(n))


def rotate_gather(fine: list[np.ndarray], rot: np.ndarray, n: int, s: int, sub_w: np.ndarray,
                  coarse: list[np.ndarray] = ()) -> list[np.ndarray]:
    """Rotated cubes ``(6, n, n, 3)`` float32, gathered together (:func:`_rotate_gather`): what a light change turns.

    ``fine`` holds one or two ``(6, M, M, 3)`` cubes of one resolution; ``coarse`` at most one ``(6, m, m, 3)``
    cube with ``m`` dividing ``M``, read at the same rotated directions (its texel at ``M`` divided by ``M / m``:
    the texel it would pick at its own resolution, as ``M / m`` is a power of two). A coarse cube alone is read
    at its own resolution. Each result is the same, to the bit, as when gathered alone. ``sub_w`` is
    :func:`allfreq.envmap.rotation_weights`. Returns the fine cubes' results, then the coarse one's.
    """
    fine = [np.ascontiguousarray(c, dtype=np.float32) for c in fine]
    coarse = [np.ascontiguousarray(c, dtype=np.float32) for c in coarse]
    if not fine:  # a coarse cube alone: at its own resolution
        fine, coarse = coarse, []
    if not 1 <= len(fine) <= 2 or len(coarse) > 1:
        raise ValueError(f"rotate_gather turns one or two cubes and at most one coarse one, got {len(fine)} and "
                         f"{len(coarse)}")
    fa, fb = fine[0], fine[-1]
    fc = coarse[0] if coarse else fa
    if fb.shape != fa.shape or fa.shape[1] % fc.shape[1]:
        raise ValueError(f"cubes of {fa.shape[1]} and {fb.shape[1]}, and a coarse one of {fc.shape[1]}, do not fit")
    got = _rotate_gather(fa, fb, fc, len(fine) == 2, bool(coarse), fa.shape[1] // fc.shape[1],
                         np.ascontiguousarray(rot, dtype=np.float64), int(n), int(s), sub_w)
    return [got[0].reshape(6, n, n, 3)] + [got[k].reshape(6, n, n, 3) for k, on in ((1, len(fine) == 2),
                                                                                     (2, bool(coarse))) if on]
