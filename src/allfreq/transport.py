"""Precomputed transport: ray-cast visibility × BRDF light maps, Haar-compressed per vertex.

For vertex ``x``, term ``k`` and cube texel ``ω`` (conventions.md):

    T_k(x, ω) = V(x, ω) · F_k(ω in x's local frame) · dω

where ``F_k`` already holds the cosine (see :mod:`allfreq.factor`). With ``S × S`` supersampling it is the
sum over the texel's stratified sub-directions of ``V · F_k · dω_sub``. Each vector ``T_k(x, ·)`` is
Haar-transformed per face and compressed non-linearly to ``keep`` coefficients: the six face averages
(scaling coefficients) and the ``keep - 6`` largest of the rest (see the selection rule by ``_top_k``). The
fraction of its energy (``Σ kept² / Σ all²``) is recorded.

The work streams over chunks of vertices: rays for a chunk are generated (numba), cast (the ray backend, all
cores), then one parallel numba kernel does the frame change, light-map lookups, Haar transform and top-N
selection per vertex. Nothing of size ``V × 6N² × K`` is ever held.

:func:`dense_transport` is the slow, obviously-correct reference (numpy, no truncation) that tests hold the
kernel to.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numba as nb
import numpy as np

from . import cubemap, wavelet
from .factor import Factorization
from .visibility import RayBackend

__all__ = ["HALF_TABLE", "NO_TINT", "quantize_q8", "sub_directions", "ChunkRays", "ChunkResult", "cast_chunk",
           "shade_chunk", "transport_chunk", "dense_transport", "compress_dense", "bytes_per_vertex"]

#: float16 bit pattern -> float32 value (exact, subnormals included); numba reads float16 data as uint16 bits.
HALF_TABLE = np.arange(65536, dtype=np.uint16).view(np.float16).astype(np.float32)
#: The tint argument of the relight kernels for a transport without bounce coefficients (never read).
NO_TINT = np.ones((0, 0, 3), dtype=np.float32)


def quantize_q8(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows ``values (..., N)`` in 8 bits, as the ``q8`` storage holds them: ``q = round(127 x / s)`` (int8) with
    each row's ``s = max |x|`` (float32, ``(...)``); :func:`allfreq.prt.dequantize` is the inverse."""
    v = np.asarray(values, dtype=np.float32)
    scale = (np.abs(v).max(axis=-1) if v.shape[-1] else np.zeros(v.shape[:-1])).astype(np.float32)
    safe = np.where(scale > 0, scale, 1.0)[..., None]
    return np.clip(np.round(v / safe * 127.0), -127, 127).astype(np.int8), scale


@lru_cache(maxsize=8)
def sub_directions(n: int, s: int) -> tuple[np.ndarray, np.ndarray]:
    """Stratified sub-directions of every cube texel and their exact solid angles.

    Returns
    -------
    dirs : (6 n², s², 3) float64
    weights : (6 n², s²) float64
        Sub-texel solid angles; they sum to each texel's solid angle.
    """
    fine = n * s
    d = cubemap.texel_directions(fine).reshape(6, n, s, n, s, 3).transpose(0, 1, 3, 2, 4, 5)
    w = cubemap.texel_solid_angles(fine).reshape(6, n, s, n, s).transpose(0, 1, 3, 2, 4)
    d = np.ascontiguousarray(d.reshape(6 * n * n, s * s, 3))
    w = np.ascontiguousarray(w.reshape(6 * n * n, s * s))
    d.setflags(write=False)
    w.setflags(write=False)
    return d, w


# --------------------------------------------------------------------------------------------- numba kernels
@nb.njit(parallel=True, cache=True, nogil=True)
def _count_rays(nrm, sub_dirs):
    c = nrm.shape[0]
    t, ns = sub_dirs.shape[0], sub_dirs.shape[1]
    counts = np.zeros(c, dtype=np.int64)
    for v in nb.prange(c):
        k = 0
        for j in range(t):
            for s in range(ns):
                if nrm[v, 0] * sub_dirs[j, s, 0] + nrm[v, 1] * sub_dirs[j, s, 1] + nrm[v, 2] * sub_dirs[j, s, 2] > 0.0:
                    k += 1
        counts[v] = k
    return counts


@nb.njit(parallel=True, cache=True, nogil=True)
def _fill_rays(pos, nrm, eps, sub_dirs, offsets, origins, dirs):
    c = pos.shape[0]
    t, ns = sub_dirs.shape[0], sub_dirs.shape[1]
    for v in nb.prange(c):
        k = offsets[v]
        ox = pos[v, 0] + eps * nrm[v, 0]
        oy = pos[v, 1] + eps * nrm[v, 1]
        oz = pos[v, 2] + eps * nrm[v, 2]
        for j in range(t):
            for s in range(ns):
                dx, dy, dz = sub_dirs[j, s, 0], sub_dirs[j, s, 1], sub_dirs[j, s, 2]
                if nrm[v, 0] * dx + nrm[v, 1] * dy + nrm[v, 2] * dz > 0.0:
                    origins[k, 0] = ox
                    origins[k, 1] = oy
                    origins[k, 2] = oz
                    dirs[k, 0] = dx
                    dirs[k, 1] = dy
                    dirs[k, 2] = dz
                    k += 1


@nb.njit(parallel=True, cache=True, nogil=True)
def _ray_texels(nrm, sub_dirs, offsets, out):
    """The flat sub-direction ``j * S² + s`` of every ray, in the order of :func:`_fill_rays` (the same
    hemisphere test, bit for bit: numpy's dot products may round exact zeros the other way)."""
    c = nrm.shape[0]
    t, ns = sub_dirs.shape[0], sub_dirs.shape[1]
    for v in nb.prange(c):
        k = offsets[v]
        for j in range(t):
            for s in range(ns):
                if nrm[v, 0] * sub_dirs[j, s, 0] + nrm[v, 1] * sub_dirs[j, s, 1] + nrm[v, 2] * sub_dirs[j, s, 2] > 0.0:
                    out[k] = j * ns + s
                    k += 1


@nb.njit(inline="always", cache=True, fastmath=True)
def _atan_unit(x):
    """atan(x) for |x| <= 1: Abramowitz & Stegun 4.4.49, |error| <= 2e-8 (far below a map texel, 1/32)."""
    x2 = x * x
    return x * (1.0 + x2 * (-0.3333314528 + x2 * (0.1999355085 + x2 * (-0.1420889944 + x2 * (
        0.1065626393 + x2 * (-0.0752896400 + x2 * (0.0429096138 + x2 * (-0.0161657367 + x2 * 0.0028662257))))))))


@nb.njit(inline="always", cache=True, fastmath=True)
def _concentric(lx, ly, lz):
    """Inverse concentric hemisphere map (factor.dir_to_concentric) of one local direction.

    The disc point is ``(lx, ly)`` scaled by ``r / rho`` with ``r = sqrt(1 - lz)``: the same positive factor on
    both, so the wedge test and the angle only need ``lx``, ``ly`` themselves (no ``rho``, one division).
    """
    r = math.sqrt(max(1.0 - min(max(lz, 0.0), 1.0), 0.0))
    if abs(lx) >= abs(ly):
        if lx == 0.0:
            return r, 0.0
        p = r if lx > 0.0 else -r
        return p, 4.0 / math.pi * p * _atan_unit(ly / lx)
    q = r if ly > 0.0 else -r
    return 4.0 / math.pi * q * _atan_unit(lx / ly), q


@nb.njit(cache=True, fastmath=True)
def _haar_face(a, tmp, n):
    """In-place orthonormal non-standard Haar transform of the (n, n) array ``a`` (wavelet.haar2d)."""
    h = n
    while h > 1:
        k = h // 2
        for y in range(k):
            for x in range(k):
                p = a[2 * y, 2 * x]
                q = a[2 * y, 2 * x + 1]
                r = a[2 * y + 1, 2 * x]
                w = a[2 * y + 1, 2 * x + 1]
                tmp[y, x] = 0.5 * (p + q + r + w)
                tmp[y, x + k] = 0.5 * (p - q + r - w)
                tmp[y + k, x] = 0.5 * (p + q - r - w)
                tmp[y + k, x + k] = 0.5 * (p - q - r + w)
        for y in range(h):
            for x in range(h):
                a[y, x] = tmp[y, x]
        h = k


@nb.njit(cache=True, inline="always")
def _below(a1, j1, a2, j2):
    """The selection's total order: smaller importance ranks below, and among equal ones the later index (so the
    chosen set is one and the same whatever the candidates' order or pre-filter: ties are common on flat
    receivers)."""
    return a1 < a2 or (a1 == a2 and j1 > j2)


@nb.njit(cache=True)
def _sift_down(hv, hi, size, i):
    while True:
        left = 2 * i + 1
        if left >= size:
            return
        m = left
        right = left + 1
        if right < size and _below(hv[right], hi[right], hv[left], hi[left]):
            m = right
        if _below(hv[m], hi[m], hv[i], hi[i]):
            hv[m], hv[i] = hv[i], hv[m]
            hi[m], hi[i] = hi[i], hi[m]
            i = m
        else:
            return


@nb.njit(cache=True)
def _top_k(vec, keep, hv, hi, cand, ncand, nn):
    """Indices of the ``keep`` most important entries among ``cand[:ncand]`` (min-heap), into ``hi[:size]``.

    Importance is ``|vec[j]|``, except that the six face scaling coefficients (``j % nn == 0``) rank above
    everything (the selection rule above). Returns ``size``. Equal magnitudes rank by index, the earlier above
    (:func:`_below`), so the result is the top ``keep`` of one total order: the same for any candidate set that
    holds them (the pre-filter of :func:`_vertex`, however a chunk is cut into blocks).
    """
    size = 0
    for jj in range(ncand):
        j = cand[jj]
        a = abs(vec[j])
        if a != 0.0 and j % nn == 0:
            a = np.inf
        if a == 0.0:
            continue
        if size < keep:
            hv[size] = a
            hi[size] = j
            i = size
            size += 1
            while i > 0:  # sift up
                parent = (i - 1) // 2
                if _below(hv[i], hi[i], hv[parent], hi[parent]):
                    hv[i], hv[parent] = hv[parent], hv[i]
                    hi[i], hi[parent] = hi[parent], hi[i]
                    i = parent
                else:
                    break
        elif not _below(a, j, hv[0], hi[0]):
            hv[0] = a
            hi[0] = j
            _sift_down(hv, hi, size, 0)
    return size


# Selection rule: the six per-face scaling coefficients (face averages) of every transport vector are always
# kept; the other N - 6 are the largest in magnitude. With plain top-N, a face that only clips the hemisphere can
# lose its average, and up to 1.1% of the irradiance goes with it (measured at 6×32×32, N = 128). Keeping the
# averages makes the response to low-frequency light exact: a uniform environment is one coefficient per face.

#: Fraction of the previous vertex's ``keep``-th magnitude used to pre-filter candidates (see _vertex).
THRESHOLD_GUESS = 0.7


@nb.njit(cache=True, nogil=True, fastmath=True)
def _vertex(v, nrm, tng, sub_dirs, sub_w, occ, offsets, lmaps, n, keep, buf, tmp, hv, hi, cand, thr,
            out_idx, out_val, out_energy):
    """Transport of vertex ``v``: accumulate ``V · F_k · dω``, Haar per face, keep the top ``keep`` per term.

    ``thr[k]`` carries THRESHOLD_GUESS times the previous vertex's ``keep``-th magnitude. Every value above it
    is a candidate. When at least ``keep`` values exceed it, the top ``keep`` are all among the candidates, so
    the heap only visits those (the result is the same as a full scan). Otherwise the full vector is scanned.
    """
    ns = sub_dirs.shape[1]
    kk, res = lmaps.shape[0], lmaps.shape[1]
    nn = n * n
    buf[:] = 0.0
    face_used = np.zeros(6, dtype=np.bool_)
    nx, ny, nz = nrm[v, 0], nrm[v, 1], nrm[v, 2]
    tx, ty, tz = tng[v, 0], tng[v, 1], tng[v, 2]
    bx, by, bz = ny * tz - nz * ty, nz * tx - nx * tz, nx * ty - ny * tx  # b = n × t
    ray = offsets[v]
    for f in range(6):
        for jf in range(nn):
            j = f * nn + jf
            for s in range(ns):
                dx, dy, dz = sub_dirs[j, s, 0], sub_dirs[j, s, 1], sub_dirs[j, s, 2]
                lz = nx * dx + ny * dy + nz * dz
                if lz <= 0.0:
                    continue
                hit = occ[ray]
                ray += 1
                if hit:
                    continue
                face_used[f] = True
                lx = tx * dx + ty * dy + tz * dz
                ly = bx * dx + by * dy + bz * dz
                p, q = _concentric(lx, ly, lz)
                # bilinear lookup of F_k / cos θ at (p, q), clamped edges (factor.bilinear), times the exact cos θ
                fx = (p + 1.0) * 0.5 * res - 0.5
                fy = (q + 1.0) * 0.5 * res - 0.5
                x0 = min(max(int(fx), 0), res - 1)  # int() truncates: differs from floor only for fx < 0,
                y0 = min(max(int(fy), 0), res - 1)  # where the clamps below give the same result
                x1 = min(x0 + 1, res - 1)
                y1 = min(y0 + 1, res - 1)
                wx = min(max(fx - x0, 0.0), 1.0)
                wy = min(max(fy - y0, 0.0), 1.0)
                w = sub_w[j, s] * lz
                for k in range(kk):
                    top = lmaps[k, y0, x0] * (1.0 - wx) + lmaps[k, y0, x1] * wx
                    bot = lmaps[k, y1, x0] * (1.0 - wx) + lmaps[k, y1, x1] * wx
                    buf[k, j] += w * (top * (1.0 - wy) + bot * wy)
    for k in range(kk):
        vec = buf[k]
        for f in range(6):
            if face_used[f]:  # a face with no visible texel stays all zero
                _haar_face(vec[f * nn:(f + 1) * nn].reshape((n, n)), tmp, n)
        total = 0.0
        ncand = 0
        guess = thr[k]
        for f in range(6):
            if not face_used[f]:
                continue
            x = vec[f * nn]
            total += np.float64(x) * x
            cand[ncand] = f * nn  # the face's scaling coefficient is always a candidate (and always kept)
            ncand += 1
            for j in range(f * nn + 1, (f + 1) * nn):
                x = vec[j]
                total += np.float64(x) * x
                if abs(x) > guess:
                    cand[ncand] = j
                    ncand += 1
        if ncand < keep:  # the guess was too high: scan every used face
            ncand = 0
            for f in range(6):
                if face_used[f]:
                    for j in range(f * nn, (f + 1) * nn):
                        cand[ncand] = j
                        ncand += 1
        size = _top_k(vec, keep, hv, hi, cand, ncand, nn)
        thr[k] = THRESHOLD_GUESS * hv[0] if size == keep and hv[0] < np.inf else 0.0
        _emit(vec, hi, size, total, v, k, out_idx, out_val, out_energy)


@nb.njit(cache=True, nogil=True)
def _emit(vec, hi, size, total, v, k, out_idx, out_val, out_energy):
    """Write the chosen entries ``hi[:size]`` of ``vec`` in ascending index order into row ``(v, k)`` (zero
    padded to ``keep``), and the fraction of the energy ``total`` they keep."""
    keep = out_idx.shape[2]
    chosen = np.sort(hi[:size])
    kept = 0.0
    for m in range(size):
        j = chosen[m]
        out_idx[v, k, m] = j
        out_val[v, k, m] = vec[j]
        kept += np.float64(vec[j]) * vec[j]
    for m in range(size, keep):
        out_idx[v, k, m] = 0
        out_val[v, k, m] = 0.0
    out_energy[v, k] = kept / total if total > 0.0 else 1.0


@nb.njit(parallel=True, cache=True, nogil=True)
def _kernel(nrm, tng, sub_dirs, sub_w, occ, offsets, lmaps, n, keep, out_idx, out_val, out_energy):
    c = nrm.shape[0]
    t = sub_dirs.shape[0]
    kk = lmaps.shape[0]
    # consecutive vertices share a selection threshold guess (see _vertex; the result does not depend on it);
    # a small chunk (a small object's) is cut finer, so that its vertices still spread over the threads
    block = min(32, max(1, c // 8))
    nblocks = (c + block - 1) // block
    for b in nb.prange(nblocks):
        buf = np.empty((kk, t), dtype=np.float32)
        tmp = np.empty((n, n), dtype=np.float32)
        hv = np.empty(keep)
        hi = np.empty(keep, dtype=np.int64)
        cand = np.empty(t, dtype=np.int64)
        thr = np.zeros(kk)
        for v in range(b * block, min(c, (b + 1) * block)):
            _vertex(v, nrm, tng, sub_dirs, sub_w, occ, offsets, lmaps, n, keep, buf, tmp, hv, hi, cand, thr,
                    out_idx, out_val, out_energy)


# --------------------------------------------------------------------------------------------- drivers
@dataclass
class ChunkResult:
    """Compressed transport of a chunk of ``C`` vertices: ``indices (C, K, keep)`` int64 (ascending, zero padded),
    ``values (C, K, keep)`` float32 Haar coefficients, ``energy_kept (C, K)``, and the number of rays cast."""

    indices: np.ndarray
    values: np.ndarray
    energy_kept: np.ndarray
    rays: int


def bytes_per_vertex(n: int, s: int, terms: int, keep: int) -> int:
    """Working memory of one vertex in a chunk: its rays (origin, direction, result) and its outputs."""
    rays = 6 * n * n * s * s // 2 + 1
    return rays * (12 + 12 + 1) + terms * keep * (8 + 4) + terms * 4


@dataclass
class ChunkRays:
    """Visibility of one chunk: ``offsets (C+1,)`` into ``occluded (R,) bool``, ray order as :func:`_fill_rays`.

    ``texels (R,)`` (only with ``cast_chunk(..., with_texels=True)``) is each ray's flat sub-direction
    ``texel * S² + sample`` (the texel itself for S = 1).
    """

    offsets: np.ndarray
    occluded: np.ndarray
    texels: np.ndarray | None = None

    @property
    def rays(self) -> int:
        return int(self.offsets[-1])


class RayBuffers:
    """Reusable ray arrays (origins and directions, float32): reusing them spares the page faults of a fresh
    ~150 MB allocation per chunk."""

    def __init__(self) -> None:
        self.origins = np.empty((0, 3), dtype=np.float32)
        self.dirs = np.empty((0, 3), dtype=np.float32)

    def get(self, total: int) -> tuple[np.ndarray, np.ndarray]:
        if self.origins.shape[0] < total:
            self.origins = np.empty((total, 3), dtype=np.float32)
            self.dirs = np.empty((total, 3), dtype=np.float32)
        return self.origins[:total], self.dirs[:total]


def cast_chunk(backend: RayBackend, positions: np.ndarray, normals: np.ndarray, n: int, supersample: int = 1,
               epsilon: float = 1e-4, with_texels: bool = False, buffers: RayBuffers | None = None) -> ChunkRays:
    """Generate and cast the shadow rays of a chunk: one per upper-hemisphere sub-direction of every texel."""
    pos = np.ascontiguousarray(positions, dtype=np.float64)
    nrm = np.ascontiguousarray(normals, dtype=np.float64)
    sub_d, _ = sub_directions(n, supersample)
    counts = _count_rays(nrm, sub_d)
    offsets = np.zeros(counts.size + 1, dtype=np.int64)
    np.cumsum(counts, out=offsets[1:])
    total = int(offsets[-1])
    origins, dirs = (buffers or RayBuffers()).get(total)
    _fill_rays(pos, nrm, float(epsilon), sub_d, offsets, origins, dirs)
    occ = backend.occluded(origins, dirs) if total else np.zeros(0, dtype=bool)
    texels = None
    if with_texels:
        texels = np.empty(total, dtype=np.int64)
        _ray_texels(nrm, sub_d, offsets, texels)
    return ChunkRays(offsets, occ, texels)


def shade_chunk(rays: ChunkRays, normals: np.ndarray, tangents: np.ndarray, fac: Factorization, n: int,
                keep: int, supersample: int = 1) -> ChunkResult:
    """Transport of a chunk from its visibility: light-map lookups, Haar per face, top ``keep`` per term."""
    nrm = np.ascontiguousarray(normals, dtype=np.float64)
    tng = np.ascontiguousarray(tangents, dtype=np.float64)
    keep = min(keep, 6 * n * n)
    sub_d, sub_w = sub_directions(n, supersample)
    k = fac.terms
    c = nrm.shape[0]
    idx = np.empty((c, k, keep), dtype=np.int64)
    val = np.empty((c, k, keep), dtype=np.float32)
    energy = np.empty((c, k), dtype=np.float32)
    lmaps = np.ascontiguousarray(fac.light_maps_over_cos(), dtype=np.float64)
    _kernel(nrm, tng, sub_d, sub_w, rays.occluded, rays.offsets, lmaps, n, keep, idx, val, energy)
    return ChunkResult(idx, val, energy, rays.rays)


def transport_chunk(backend: RayBackend, positions: np.ndarray, normals: np.ndarray, tangents: np.ndarray,
                    fac: Factorization, n: int, keep: int, supersample: int = 1,
                    epsilon: float = 1e-4) -> ChunkResult:
    """Compressed transport of one chunk of vertices (:func:`cast_chunk` then :func:`shade_chunk`).

    Parameters
    ----------
    backend : RayBackend
        Occlusion rays of the whole scene.
    positions, normals, tangents : (C, 3) float
        The chunk's vertices and shading frames (world space, unit normals and tangents).
    fac : Factorization
        The object's light maps (K terms).
    n : int
        Cube face resolution.
    keep : int
        Coefficients kept per transport vector (clipped to ``6 n²``).
    supersample : int
        S: ``S × S`` stratified rays per texel.
    epsilon : float
        Ray origin offset along the normal (world units).
    """
    rays = cast_chunk(backend, positions, normals, n, supersample, epsilon)
    return shade_chunk(rays, normals, tangents, fac, n, keep, supersample)


def dense_transport(backend: RayBackend, positions: np.ndarray, normals: np.ndarray, tangents: np.ndarray,
                    fac: Factorization, n: int, supersample: int = 1, epsilon: float = 1e-4) -> np.ndarray:
    """Reference: the full transport vectors in texel space, ``(C, K, 6, n, n)`` float64 (numpy, no Haar).

    Every upper-hemisphere sub-direction is a ray; values follow the definition in the module docstring
    literally. The hemisphere test and the rays are :func:`cast_chunk`'s, so both paths see the same rays.
    """
    sub_d, sub_w = sub_directions(n, supersample)
    ns = sub_d.shape[1]
    c = positions.shape[0]
    out = np.zeros((c, fac.terms, 6 * n * n))
    flat_d = sub_d.reshape(-1, 3)
    flat_w = sub_w.reshape(-1)
    nrm_all = np.ascontiguousarray(normals, dtype=np.float64)
    rays = cast_chunk(backend, positions, nrm_all, n, supersample, epsilon, with_texels=True)
    for v in range(c):
        nrm, tng = nrm_all[v], tangents[v]
        bit = np.cross(nrm, tng)
        lo, hi = rays.offsets[v], rays.offsets[v + 1]
        up = rays.texels[lo:hi]  # the upper-hemisphere sub-directions, in ray order
        vis = ~rays.occluded[lo:hi]
        d = flat_d[up]
        local = np.stack([d @ tng, d @ bit, d @ nrm], axis=-1)
        f = fac.light(local)  # (m, K), includes the cosine
        contrib = f * (flat_w[up] * vis)[:, None]
        for k in range(fac.terms):
            out[v, k] = np.bincount(up // ns, weights=contrib[:, k], minlength=6 * n * n)
    return out.reshape(c, fac.terms, 6, n, n)


def compress_dense(dense: np.ndarray, keep: int) -> tuple[np.ndarray, np.ndarray]:
    """Reference path: Haar-transform ``(C, K, 6, n, n)`` vectors and keep the face averages plus the largest.

    The rule of the kernel, written with numpy: importance ``|c|``, infinite for the non-zero face averages.
    """
    c, k, _, n, _ = dense.shape
    coeffs = wavelet.haar2d(dense).reshape(c * k, -1)
    importance = np.abs(coeffs)
    dc = np.arange(6) * n * n
    importance[:, dc] = np.where(coeffs[:, dc] != 0, np.inf, 0.0)
    idx, _ = wavelet.top_k_rows(importance, keep)
    return idx.reshape(c, k, -1), np.take_along_axis(coeffs, idx, axis=1).reshape(c, k, -1)



# --------------------------------------------------------------------------------------------- visibility bits
@nb.njit(parallel=True, cache=True, nogil=True)
def _visibility_bits(nrm, sub_dirs, offsets, occ, n, vn, out):
    """``out[v]``: one bit per texel of a ``6 × vn × vn`` cube, set where most of the vertex's upper-hemisphere
    rays through that coarse texel are unoccluded (bit ``i`` of the flat index at byte ``i >> 3``, bit
    ``i & 7``). The texels are visited face, row, column, so that no index is divided per texel."""
    c = nrm.shape[0]
    ns = sub_dirs.shape[1]
    r = n // vn
    ncoarse = 6 * vn * vn
    for v in nb.prange(c):
        vis = np.zeros(ncoarse, dtype=np.int32)
        tot = np.zeros(ncoarse, dtype=np.int32)
        nx, ny, nz = nrm[v, 0], nrm[v, 1], nrm[v, 2]
        k = offsets[v]
        j = 0
        for f in range(6):
            for row in range(n):
                base = f * vn * vn + (row // r) * vn
                for col in range(n):
                    cj = base + col // r
                    for s in range(ns):
                        if nx * sub_dirs[j, s, 0] + ny * sub_dirs[j, s, 1] + nz * sub_dirs[j, s, 2] > 0.0:
                            tot[cj] += 1
                            vis[cj] += 1 - np.int32(occ[k])
                            k += 1
                    j += 1
        for b in range(out.shape[1]):
            out[v, b] = 0
        for i in range(ncoarse):
            if tot[i] > 0 and 2 * vis[i] >= tot[i]:
                out[v, i >> 3] |= np.uint8(1 << (i & 7))


def visibility_bits(rays: ChunkRays, normals: np.ndarray, n: int, supersample: int, vis_cube: int) -> np.ndarray:
    """Directional visibility of a chunk as bits on a ``6 × vis_cube × vis_cube`` cube, ``(C, 6 vis_cube² / 8)``
    uint8, from the rays already cast for the transport (no ray is cast here). A coarse texel is visible when
    at least half of the vertex's upper-hemisphere rays through it are; texels wholly below the horizon are 0."""
    if n % vis_cube:
        raise ValueError(f"the visibility cube ({vis_cube}) must divide the transport cube ({n})")
    nrm = np.ascontiguousarray(normals, dtype=np.float64)
    sub_d, _ = sub_directions(n, supersample)
    out = np.zeros((nrm.shape[0], max(1, 6 * vis_cube * vis_cube // 8)), dtype=np.uint8)
    _visibility_bits(nrm, sub_d, rays.offsets, rays.occluded, n, vis_cube, out)
    return out
