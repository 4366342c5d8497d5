"""One-bounce interreflection: light from the environment reflected once by a surface of the scene.

For vertex ``x`` and term ``k`` the bounce transport is (docs/interreflection.md)

    B_k(x, ·) = ∫_{H(x)} F_k(ω) [1 − V(x, ω)] Σ_j G_j^y(−ω) T_j(y(ω), ·) dω

where ``y(ω)`` is the first surface hit from ``x`` in direction ``ω``, ``T_j(y, ·)`` its *direct* transport
vectors (already Haar-transformed, as stored), and ``G_j^y`` its view maps evaluated toward ``x``. The
reflection at ``y`` is therefore made by ``y``'s own representation (its K factored terms, non-negative in the
split glossy mode), and the light leaving ``y`` comes from the whole environment: bounce coefficients are
applied to the full light, also for objects whose direct transport sees only the smooth part (sharp lights),
blurred at run time by ``relight.BOUNCE_BLUR_DEGREES`` (a truncated bounce vector read at a point-like light
returns its Haar block's value; docs/interreflection.md).

The integral is estimated with ``S`` stratified cosine-weighted rays per vertex (``S = m²``, a jittered
``m × m`` grid through the concentric map, rotated per vertex). A hit's three corners take barycentric
shares; the weights of one vertex are merged per corner vertex before the sparse vectors are added, in the
Haar domain (the transform is linear), into a dense accumulator. A back face (Mitsuba's one-sided BSDFs)
reflects nothing.

Colour: ``G`` is RGB, the stored transport scalar. The bounce vector stores the luminance of the weights and
a per-vertex, per-term RGB tint: ``tint = Σ w_rgb e / Σ w_lum e`` with ``e`` the response of ``T_j(y)`` to a
uniform white light. Exact when one colour dominates what a vertex sees (a floor under an object) or under
white light; colour bleeding between differently coloured neighbours under coloured light is approximate.

Storage: bounce coefficients share the vertex's ``N`` slots with the direct ones (one joint top-N selection,
face averages of both kept); a bounce coefficient ``j`` is stored as index ``6 n² + j``.

:func:`indirect_reference` is the Monte Carlo ground truth of the same light paths with the full BRDFs.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from .factor import concentric_polar
from .sharp import orthonormal
from .transport import THRESHOLD_GUESS, _concentric, _emit, _top_k, quantize_q8
from .visibility import interpolate

__all__ = ["gather_directions", "bounce_chunk", "scene_arrays", "quantize_rows", "vertex_albedo", "uniform_response",
           "indirect_reference", "polygon_form_factor", "DEFAULT_RAYS", "DEFAULT_WEIGHT", "LUMINANCE"]

#: Bounce rays per vertex (a square: a 16 × 16 stratified grid). Only the strata that a surface's outline
#: crosses are uncertain (about 16 here), so a vertex's bounce has a standard deviation near
#: sqrt(16 / 6) / 256 ≈ 0.6% of the radiance arriving from that surface (measured in tests/test_bounce.py).
#: On a GGX α = 0.5 knot standing on a floor (K = 4) two seeds differ by 4–5% of each term's bounce per vertex
#: (about 0.5% of its radiance: the faint grain of the demo). Drawing half the rays from a table of the light
#: maps instead (balance heuristic) measured noisier, 9%: the light maps are broad, stratification wins.
DEFAULT_RAYS = 256
#: Weight of a bounce coefficient against a direct one in the joint top-N selection of an object with sharp
#: lights (``--bounce-weight``). There the direct coefficients meet only the smooth rest of the light and the
#: bounce ones all of it, sun included, so a bounce coefficient of the same size carries more of the image.
#: Unweighted (1), a diffuse knot on a floor under the rotated sky kept 0.73 of its bounce against the Monte Carlo
#: reference (62% of Mitsuba's in its pixels, which were 12.1% from ``path``, bias -9.6%); at 16, 0.91 (6.7%).
#: docs/interreflection.md has the measured weights. Objects without
#: sharp lights use 1: both parts of their transport meet the same light.
DEFAULT_WEIGHT = 16.0
#: Rec. 709 luminance weights: the scalar the bounce vector stores (its RGB is the tint).
LUMINANCE = np.array([0.2126, 0.7152, 0.0722])


def gather_directions(count: int, rays: int, rng: np.random.Generator) -> np.ndarray:
    """Cosine-weighted stratified local directions ``(count, rays, 3)`` (z = normal), one jittered grid per vertex.

    ``rays`` must be a square ``m²``. Each vertex's grid is jittered and rotated about the normal by its own
    random angle, so neighbouring vertices do not share a pattern.
    """
    m = math.isqrt(rays)
    if m * m != rays:
        raise ValueError(f"bounce rays must be a square number, got {rays}")
    i, j = np.meshgrid(np.arange(m), np.arange(m), indexing="ij")
    jit = rng.random((count, rays, 2))
    u1 = (i.reshape(-1)[None] + jit[..., 0]) / m
    u2 = (j.reshape(-1)[None] + jit[..., 1]) / m
    r, phi = concentric_polar(2.0 * u1 - 1.0, 2.0 * u2 - 1.0)  # uniform on the disc
    x, y = r * np.cos(phi), r * np.sin(phi)
    rot = rng.random((count, 1)) * (2 * math.pi)
    c, s = np.cos(rot), np.sin(rot)
    x, y = c * x - s * y, s * x + c * y
    z = np.sqrt(np.maximum(0.0, 1.0 - x * x - y * y))
    return np.stack([x, y, z], axis=-1)


def uniform_response(index: np.ndarray, value: np.ndarray, n: int) -> np.ndarray:
    """``T · 1``: response of transport rows ``(..., N)`` to a uniform unit environment (only the face
    averages count: a constant face has scaling coefficient ``n`` and no detail), ``(...)`` float64."""
    nn = n * n
    if index.ndim > 1 and index.shape[0] > 16384:  # a block of rows at a time: its temporaries are 8 bytes an entry
        return np.concatenate([uniform_response(index[a:a + 16384], value[a:a + 16384], n)
                               for a in range(0, index.shape[0], 16384)])
    dc = (index.astype(np.int64) % nn) == 0
    return np.sum(np.where(dc, value.astype(np.float64), 0.0), axis=-1) * n


# --------------------------------------------------------------------------------------------- kernel
@nb.njit(inline="always", cache=True, fastmath=True)
def _taps(p, q, res):
    """Bilinear taps of the concentric point ``(p, q)`` on an ``res × res`` map, clamped (factor.bilinear)."""
    fx = (p + 1.0) * 0.5 * res - 0.5
    fy = (q + 1.0) * 0.5 * res - 0.5
    x0 = min(max(int(fx), 0), res - 1)
    y0 = min(max(int(fy), 0), res - 1)
    return x0, y0, min(x0 + 1, res - 1), min(y0 + 1, res - 1), min(max(fx - x0, 0.0), 1.0), \
        min(max(fy - y0, 0.0), 1.0)


@nb.njit(inline="always", cache=True, fastmath=True)
def _lookup_scalar(maps, k, p, q):
    x0, y0, x1, y1, wx, wy = _taps(p, q, maps.shape[1])
    top = maps[k, y0, x0] * (1.0 - wx) + maps[k, y0, x1] * wx
    bot = maps[k, y1, x0] * (1.0 - wx) + maps[k, y1, x1] * wx
    return top * (1.0 - wy) + bot * wy


@nb.njit(inline="always", cache=True, fastmath=True)
def _lookup_rgb(maps, k, p, q, c):
    x0, y0, x1, y1, wx, wy = _taps(p, q, maps.shape[1])
    top = maps[k, y0, x0, c] * (1.0 - wx) + maps[k, y0, x1, c] * wx
    bot = maps[k, y1, x0, c] * (1.0 - wx) + maps[k, y1, x1, c] * wx
    return top * (1.0 - wy) + bot * wy


@nb.njit(cache=True, nogil=True, fastmath=True)
def _bounce_weights(v, dirs, tri, bu, bv, nrm, tng, lmaps, faces, fnormal, frames, vobj, gmaps, kobj, albedo,
                    scale, corner, wts):
    """Weights ``wts[e, kx, ky, c]`` of vertex ``v``'s hits, one entry per (hit, corner); returns the count."""
    kx_n = lmaps.shape[0]
    ne = 0
    nx, ny, nz, tx, ty, tz, bx, by, bz = orthonormal(nrm[v, 0], nrm[v, 1], nrm[v, 2], tng[v, 0], tng[v, 1],
                                                     tng[v, 2])
    fx = np.empty(kx_n)
    for s in range(dirs.shape[1]):
        tr = tri[v, s]
        if tr < 0:
            continue
        dx, dy, dz = dirs[v, s, 0], dirs[v, s, 1], dirs[v, s, 2]
        if fnormal[tr, 0] * dx + fnormal[tr, 1] * dy + fnormal[tr, 2] * dz >= 0.0:
            continue  # the back of a one-sided surface reflects nothing
        lz = nx * dx + ny * dy + nz * dz
        if lz <= 0.0:
            continue
        p, q = _concentric(tx * dx + ty * dy + tz * dz, bx * dx + by * dy + bz * dz, lz)
        for k in range(kx_n):
            fx[k] = scale * _lookup_scalar(lmaps, k, p, q)  # F_k / cos θ · π / S (cosine-weighted rays)
        bary0 = 1.0 - bu[v, s] - bv[v, s]
        for c in range(3):
            w = bary0 if c == 0 else (bu[v, s] if c == 1 else bv[v, s])
            if w <= 0.0:
                continue
            vid = faces[tr, c]
            o = vobj[vid]
            f = frames[vid]
            # toward x from the corner: -d in the corner's frame (n, t, b)
            oz = -(f[0] * dx + f[1] * dy + f[2] * dz)
            ox = -(f[3] * dx + f[4] * dy + f[5] * dz)
            oy = -(f[6] * dx + f[7] * dy + f[8] * dz)
            gp, gq = _concentric(ox, oy, oz)  # below its horizon: projected onto it, as the renderer does
            corner[ne] = vid
            for k in range(kx_n):
                for j in range(kobj[o]):
                    for ch in range(3):
                        g = 0.0  # the corner's view maps toward x: its colour parts, each with its weight
                        for q in range(gmaps.shape[1]):
                            a = albedo[vid, q, ch]
                            if a != 0.0:
                                g += a * _lookup_rgb(gmaps[o, q], j, gp, gq, ch)
                        wts[ne, k, j, ch] = fx[k] * w * g
                for j in range(kobj[o], wts.shape[2]):
                    for ch in range(3):
                        wts[ne, k, j, ch] = 0.0
            ne += 1
    return ne


@nb.njit(parallel=True, cache=True, nogil=True, fastmath=True)
def _bounce_kernel(dirs, tri, bu, bv, nrm, tng, lmaps, faces, fnormal, frames, vobj, gmaps, kobj, albedo, t_idx,
                   t_val, t_scale, t_resp, d_idx, d_val, n, keep, scale, weight, out_idx, out_val, out_energy,
                   out_tint, out_resp):
    c_n, s_n = tri.shape
    kx_n = lmaps.shape[0]
    ky_n = t_idx.shape[1]
    nn = n * n
    size = 6 * nn
    lum0, lum1, lum2 = 0.2126, 0.7152, 0.0722
    block = 16
    nblocks = (c_n + block - 1) // block
    for blk in nb.prange(nblocks):
        corner = np.empty(3 * s_n, dtype=np.int64)
        wts = np.zeros((3 * s_n, kx_n, ky_n, 3))
        acc = np.zeros((2 * size, kx_n), dtype=np.float32)  # coefficient-major: one cache line per scatter
        vec = np.zeros(2 * size, dtype=np.float32)
        imp = np.zeros(2 * size, dtype=np.float32)  # selection importance: bounce entries weighted
        thr = np.zeros(kx_n)
        merged = np.zeros((kx_n, ky_n, 3))
        num = np.zeros((kx_n, 3))
        den = np.zeros(kx_n)
        hv = np.empty(keep)
        hi = np.empty(keep, dtype=np.int64)
        cand = np.empty(2 * size, dtype=np.int64)
        for v in range(blk * block, min(c_n, (blk + 1) * block)):
            ne = _bounce_weights(v, dirs, tri, bu, bv, nrm, tng, lmaps, faces, fnormal, frames, vobj, gmaps,
                                 kobj, albedo, scale, corner, wts)
            acc[:] = 0.0
            num[:] = 0.0
            den[:] = 0.0
            order = np.argsort(corner[:ne])
            e = 0
            while e < ne:
                vid = corner[order[e]]
                merged[:] = 0.0
                while e < ne and corner[order[e]] == vid:
                    merged += wts[order[e]]
                    e += 1
                for j in range(ky_n):
                    r = t_resp[vid, j]
                    for k in range(kx_n):
                        for ch in range(3):  # the tint's numerator: RGB weights times the response
                            num[k, ch] += merged[k, j, ch] * r
                        wl = lum0 * merged[k, j, 0] + lum1 * merged[k, j, 1] + lum2 * merged[k, j, 2]
                        merged[k, j, 0] = wl  # slot 0 now holds the luminance weight
                        den[k] += wl * r
                    sj = t_scale[vid, j]  # the row's 8-bit step
                    for m in range(t_idx.shape[2]):
                        x = t_val[vid, j, m]
                        if x == 0:
                            continue
                        q = size + t_idx[vid, j, m]
                        for k in range(kx_n):
                            acc[q, k] += merged[k, j, 0] * (sj * x)
            for k in range(kx_n):
                # the bounce's response to a uniform white light, and its tint (luminance 1 by construction)
                out_resp[v, k] = den[k]
                if den[k] > 1e-20:
                    for ch in range(3):
                        out_tint[v, k, ch] = num[k, ch] / den[k]
                else:
                    for ch in range(3):
                        out_tint[v, k, ch] = 1.0
                for j in range(2 * size):
                    vec[j] = acc[j, k]
                    imp[j] = acc[j, k] * weight if j >= size else 0.0
                total = 0.0
                for m in range(d_idx.shape[2]):
                    x = d_val[v, k, m]
                    if x != 0.0:
                        vec[d_idx[v, k, m]] = x
                        imp[d_idx[v, k, m]] = x
                # candidates: above THRESHOLD_GUESS of the previous vertex's keep-th magnitude (as the direct
                # kernel does), the face averages always; a full scan when fewer than keep pass
                ncand = 0
                guess = thr[k]
                for j in range(2 * size):
                    x = vec[j]
                    if x != 0.0:
                        total += np.float64(x) * x
                        if abs(imp[j]) > guess or j % nn == 0:
                            cand[ncand] = j
                            ncand += 1
                if ncand < keep:
                    ncand = 0
                    for j in range(2 * size):
                        if vec[j] != 0.0:
                            cand[ncand] = j
                            ncand += 1
                sz = _top_k(imp, keep, hv, hi, cand, ncand, nn)
                thr[k] = THRESHOLD_GUESS * hv[0] if sz == keep and hv[0] < np.inf else 0.0
                _emit(vec, hi, sz, total, v, k, out_idx, out_val, out_energy)


def bounce_chunk(backend, positions: np.ndarray, normals: np.ndarray, tangents: np.ndarray, lmaps: np.ndarray,
                 direct_index: np.ndarray, direct_value: np.ndarray, scene_arrays: dict, n: int, keep: int,
                 rays: int, epsilon: float, rng: np.random.Generator, weight: float = 1.0) -> dict[str, np.ndarray]:
    """Direct plus bounce transport of a chunk of ``C`` vertices, jointly compressed to ``keep`` per term.

    Parameters
    ----------
    backend : RayBackend
        The scene's rays (closest hits).
    positions, normals, tangents : (C, 3)
        The chunk's vertices and frames.
    lmaps : (K, R, R) float
        The object's ``F_k / cos θ`` (Factorization.light_maps_over_cos).
    direct_index, direct_value : (C, K, N)
        The chunk's direct transport (as stored, values decoded to float32).
    scene_arrays : dict
        From :func:`scene_arrays`: every vertex's direct transport, frames, objects and view maps.
    n, keep, rays, epsilon
        Cube resolution, coefficients kept, bounce rays per vertex (a square), ray offset.
    rng : numpy.random.Generator
        The jitter and rotation of the gather grids.
    weight : float
        A bounce coefficient ranks as ``weight · |B_j|`` against ``|T_j|`` in the joint selection
        (:data:`DEFAULT_WEIGHT` for an object with sharp lights, 1 otherwise); the stored values are unweighted.

    Returns
    -------
    dict
        ``index (C, K, keep)`` int64 (bounce coefficients at ``6 n² + j``), ``value (C, K, keep)`` float32,
        ``energy (C, K)``, ``tint (C, K, 3)``, ``response (C, K)`` (the bounce's response to a uniform white
        light, luminance) and ``rays``.
    """
    c = positions.shape[0]
    k = lmaps.shape[0]
    pos = np.asarray(positions, dtype=np.float64)
    nrm = np.asarray(normals, dtype=np.float64)
    tng = np.asarray(tangents, dtype=np.float64)
    tng = tng - np.sum(tng * nrm, axis=1, keepdims=True) * nrm
    tng /= np.linalg.norm(tng, axis=1, keepdims=True)
    bit = np.cross(nrm, tng)
    local = gather_directions(c, rays, rng)
    world = (local[..., 0:1] * tng[:, None] + local[..., 1:2] * bit[:, None] + local[..., 2:3] * nrm[:, None])
    origins = np.repeat(pos + epsilon * nrm, rays, axis=0)
    hits = backend.intersect(origins, world.reshape(-1, 3))
    sa = scene_arrays
    out = {"index": np.empty((c, k, keep), np.int64), "value": np.empty((c, k, keep), np.float32),
           "energy": np.empty((c, k), np.float32), "tint": np.empty((c, k, 3), np.float32),
           "response": np.empty((c, k), np.float64)}
    _bounce_kernel(np.ascontiguousarray(world), hits.tri.reshape(c, rays), hits.u.reshape(c, rays),
                   hits.v.reshape(c, rays), nrm, tng, np.ascontiguousarray(lmaps, dtype=np.float64), sa["faces"],
                   sa["face_normals"], sa["frames"], sa["vertex_object"], sa["view_maps"], sa["terms"],
                   sa["albedo"], sa["index"], sa["value"], sa["scale"], sa["response"],
                   np.ascontiguousarray(direct_index, dtype=np.int64),
                   np.ascontiguousarray(direct_value, dtype=np.float32), n, keep, math.pi / rays, float(weight),
                   out["index"], out["value"], out["energy"], out["tint"], out["response"])
    out["rays"] = np.int64(c * rays)
    return out


class DirectBlocks:
    """An object's direct rows read a block at a time (from the precompute's chunk files): ``shape (V, K, N)``,
    ``dtype`` of the index, and ``blocks()`` yielding ``(first vertex, index (C, K, N), values (C, K, N) float32)``
    in order. :func:`scene_arrays` takes one in place of an index array, so the rows are never whole in memory
    beside the kernel's own copy."""

    def __init__(self, shape: tuple[int, int, int], dtype, blocks) -> None:
        self.shape, self.dtype, self.blocks = tuple(shape), np.dtype(dtype), blocks


def scene_arrays(vertices: np.ndarray, normals: np.ndarray, tangents: np.ndarray, faces: np.ndarray,
                 objects: list[tuple[tuple[int, int], object, np.ndarray, np.ndarray]], n: int,
                 albedo: np.ndarray | None = None, exact: bool = False) -> dict:
    """Every vertex's direct transport and shading data, padded to the largest K and N, for the bounce kernel.

    ``objects`` holds ``(vertex_range, factorization, index, value_f32)`` per object (``index`` may be a
    :class:`DirectBlocks`, read a block at a time, which brings its values: ``value_f32`` then unused).
    ``albedo (V, P, 3)`` (default 1) weights the view maps each vertex reflects with toward the bounce's receivers
    (:func:`vertex_albedo`): a textured surface's base-colour factor filtered over the vertex's footprint, or, for
    an object with colour parts, each part's weight there (its factorization's ``part_view_maps``); ``(V, 3)`` is
    one part. The values are held in 8 bits with a step a row (:func:`quantize_rows`); ``exact`` holds them in
    float32 instead (4 bytes an entry: the tests' reference).
    """
    nv = vertices.shape[0]
    kmax = max(f.terms for _, f, _, _ in objects)
    nmax = max(ix.shape[2] for _, _, ix, _ in objects)
    # the geometry first, so its float64 temporaries are gone before the rows come in
    pmax = max(1 if f.part_view_maps is None else f.part_view_maps.shape[0] for _, f, _, _ in objects)
    if albedo is None:
        albedo = np.zeros((nv, pmax, 3))
        albedo[:, 0] = 1.0
    elif albedo.ndim == 2:
        albedo = np.concatenate([albedo[:, None], np.zeros((nv, pmax - 1, 3))], axis=1)
    nrm = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    tng = tangents - np.sum(tangents * nrm, axis=1, keepdims=True) * nrm
    tng /= np.maximum(np.linalg.norm(tng, axis=1, keepdims=True), 1e-30)
    # float32 frames, albedo, faces' normals and int32 faces: 116 bytes a vertex fewer than float64 and int64
    frames = np.ascontiguousarray(np.concatenate([nrm, tng, np.cross(nrm, tng)], axis=1), dtype=np.float32)
    albedo = np.ascontiguousarray(albedo, dtype=np.float32)
    del nrm, tng
    fn = np.empty((faces.shape[0], 3), np.float32)
    for a in range(0, faces.shape[0], 65536):  # a block of faces at a time: the corners' float64 temporaries
        v0, v1, v2 = (vertices[faces[a:a + 65536, i]] for i in range(3))
        c = np.cross(v1 - v0, v2 - v0)
        fn[a:a + 65536] = c / np.maximum(np.linalg.norm(c, axis=1, keepdims=True), 1e-30)
    faces32 = np.ascontiguousarray(faces, dtype=np.int32)
    # the stored index type (uint16 up to a 73² cube with the bounce): 2 bytes an entry, not int32's 4
    t_idx = np.zeros((nv, kmax, nmax), np.result_type(*[ix.dtype for _, _, ix, _ in objects], np.uint16))
    # 8-bit values with a step a row (:func:`quantize_rows`): 1 byte an entry where float16 took 2 and float32 4,
    # the bounce pass's largest array (a 2M mesh's 1.28 → 0.64 GB beside its index); what a hit reads is an average
    # of many rows, so their rounding averages out (tests/test_bounce.py measures it against float32 rows)
    t_val = np.zeros((nv, kmax, nmax), np.float32 if exact else np.int8)
    t_scale = np.zeros((nv, kmax), np.float32)
    t_resp = np.zeros((nv, kmax), np.float32)
    vobj = np.zeros(nv, np.int32)
    res = objects[0][1].resolution
    gm = np.zeros((len(objects), pmax, kmax, res, res, 3), np.float64)
    kobj = np.zeros(len(objects), np.int64)

    def put(first: int, bi: np.ndarray, bv: np.ndarray) -> None:  # a block of rows, quantized and its responses
        last = first + bi.shape[0]
        kk, nk = bi.shape[1], bi.shape[2]
        t_idx[first:last, :kk, :nk] = bi
        if exact:
            t_val[first:last, :kk, :nk], t_scale[first:last, :kk] = bv, 1.0
        else:
            t_val[first:last, :kk, :nk], t_scale[first:last, :kk] = quantize_rows(bv)
        t_resp[first:last, :kk] = uniform_response(bi, bv, n)

    for i, ((a, b), fac, ix, val) in enumerate(objects):
        if fac.resolution != res:
            raise ValueError("every object's factorization must have the same resolution")
        kk = ix.shape[1]
        if isinstance(ix, DirectBlocks):
            for c, bi, bv in ix.blocks():
                put(a + c, bi, bv)
        else:
            for c in range(0, b - a, 16384):
                put(a + c, ix[c:c + 16384], val[c:c + 16384])
        vobj[a:b] = i
        if fac.part_view_maps is None:
            gm[i, 0, :kk] = fac.view_maps
        else:
            gm[i, :fac.part_view_maps.shape[0], :kk] = fac.part_view_maps
        kobj[i] = kk
    return {"index": t_idx, "value": t_val, "scale": t_scale, "response": t_resp,
            "vertex_object": vobj, "view_maps": gm, "terms": kobj, "frames": frames,
            "albedo": albedo, "faces": faces32, "face_normals": fn}


def quantize_rows(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``values (..., N)`` as ``int8`` with a step a row, ``(..., N)`` and ``(...)`` float32: ``values ≈ q · step``,
    the ``q8`` storage's rounding (:func:`allfreq.transport.quantize_q8`) with its scale divided by 127."""
    q, scale = quantize_q8(values)
    return q, scale / np.float32(127.0)


def vertex_albedo(meshes: list, textures: list[list], parts: list | None = None) -> np.ndarray | None:
    """``(V, P, 3)`` per-vertex weights of the view maps a surface reflects with (None where nothing is textured or
    coloured): each object's base-colour factor (:func:`allfreq.texture.base_factor`) filtered over the texels
    around each vertex (:func:`allfreq.texture.vertex_footprints`), times the vertex colours' factors where
    present (``meshes``: ``(vertices, faces, uvs, colors)`` each), in part 0, 1 for plain objects. An object
    with colour parts (``parts[i]``, :class:`allfreq.brdf.parts.ColourParts`, tail ``split``) takes each part's
    weight at that colour instead. An approximation: the bounce takes the colour of the surface around each of a
    hit triangle's corners, not of the texel hit."""
    from .texture import base_factor, first, mix_texture, scalar, vertex_footprints

    parts = parts or [None] * len(meshes)
    if all(first(tx, "base_color") is None and mix_texture(tx) is None and first(tx, "roughness") is None
           for tx in textures) \
            and all(m[3] is None for m in meshes):
        return None
    pmax = max([1] + [len(p) for p in parts if p is not None and p.tail == "split"])
    out = []
    for (vertices, faces, uvs, colors), tx, cp in zip(meshes, textures, parts, strict=True):
        col = np.ones((vertices.shape[0], 3))
        base = first(tx, "base_color")
        if base is not None and uvs is not None:
            col = base_factor(base, uvs, vertex_footprints(faces, uvs, vertices.shape[0]))
        if colors is not None:
            col = col * colors
        w = np.zeros((vertices.shape[0], pmax, 3))
        mix_tex, rough_tex = mix_texture(tx), first(tx, "roughness")
        fp = None if uvs is None else vertex_footprints(faces, uvs, vertices.shape[0])
        mix = None if mix_tex is None or uvs is None else scalar(mix_tex, uvs, fp, vertices.shape[0], 0.0)
        rough = None if rough_tex is None or uvs is None else scalar(rough_tex, uvs, fp, vertices.shape[0], 0.0)
        if cp is not None and cp.tail == "split":
            w[:, :len(cp)] = cp.at(col, mix, rough)
        else:
            w[:, 0] = col
        out.append(w)
    return np.concatenate(out)


# --------------------------------------------------------------------------------------------- reference
#: Side of the per-point table of ``f cos θ`` the reference samples a glossy lobe from (concentric map: equal
#: solid angle per texel, 2π / 24² ≈ 0.011 sr, narrower than an α = 0.1 lobe).
LOBE_TABLE = 24


def _lobe_tables(mats: list, which: np.ndarray, eye_l: np.ndarray, res: int = LOBE_TABLE) -> np.ndarray:
    """``(P, res²)`` probabilities of the concentric texels, proportional to the luminance of ``f(ω, eye) cos θ``
    at their centres (plus a floor of 1% of the mean, so no texel of the lobe's support is left out)."""
    from .factor import hemisphere_texel_dirs

    centres = hemisphere_texel_dirs(res).reshape(-1, 3)
    t = centres.shape[0]
    out = np.zeros((eye_l.shape[0], t))
    for oi in np.unique(which):
        sel = np.flatnonzero(which == oi)
        f = mats[oi].eval(np.tile(centres, (sel.size, 1)), np.repeat(eye_l[sel], t, axis=0))
        out[sel] = np.maximum((f @ LUMINANCE).reshape(sel.size, t), 0.0) * centres[None, :, 2]
    out += 0.01 * out.mean(axis=1, keepdims=True) + 1e-30
    return out / out.sum(axis=1, keepdims=True)


def _sample_tables(tables: np.ndarray, count: int, rng: np.random.Generator,
                   res: int = LOBE_TABLE) -> tuple[np.ndarray, np.ndarray]:
    """``count`` local directions per point from its table (texel by probability, uniform inside it) and their
    texel indices, ``(P, count, 3)`` and ``(P, count)``."""
    from .factor import concentric_to_dir

    cdf = np.cumsum(tables, axis=1)
    u = rng.random((tables.shape[0], count))
    texel = np.minimum(np.array([np.searchsorted(c, x) for c, x in zip(cdf, u, strict=True)]), tables.shape[1] - 1)
    row, col = np.divmod(texel, res)
    jit = rng.random(texel.shape + (2,))
    p = 2.0 * (col + jit[..., 0]) / res - 1.0
    q = 2.0 * (row + jit[..., 1]) / res - 1.0
    return concentric_to_dir(p, q), texel


def _table_pdf(tables: np.ndarray, local: np.ndarray, res: int = LOBE_TABLE) -> np.ndarray:
    """Solid-angle density of the table sampler at local directions ``(P, S, 3)``: ``P_texel / (2π / res²)``."""
    from .factor import dir_to_concentric

    p, q = dir_to_concentric(local)
    col = np.clip(((p + 1.0) * 0.5 * res).astype(np.int64), 0, res - 1)
    row = np.clip(((q + 1.0) * 0.5 * res).astype(np.int64), 0, res - 1)
    prob = np.take_along_axis(tables, row * res + col, axis=1)
    return prob * (res * res) / (2.0 * math.pi)


def _eval(mat, wi: np.ndarray, wo: np.ndarray, colour: np.ndarray | None) -> np.ndarray:
    """A material's BRDF, at a base colour where it is textured (:class:`allfreq.texture.TexturedBRDF`)."""
    return mat.eval(wi, wo) if colour is None else mat.eval(wi, wo, colour)


def indirect_reference(backend, points: np.ndarray, normals: np.ndarray, tangents: np.ndarray, eyes: np.ndarray,
                       which: np.ndarray, mats: list, scene_geo: dict, cube_l: np.ndarray, n: int, eps: float,
                       rays: int = 64, env_samples: int = 16, seed: int = 0,
                       progress=None, chunk: int = 256, colours: np.ndarray | None = None
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Monte Carlo ground truth of one bounce at ``points (P, 3)``, full BRDFs and exact visibility.

    From each point, ``rays`` cosine-weighted directions (stratified as :func:`gather_directions`) and ``rays``
    more drawn from a table of its own ``f(ω, eye) cos θ`` (:data:`LOBE_TABLE`), combined by multiple importance
    sampling (balance heuristic), so a glossy lobe is sampled where it is. At each hit ``y`` (front side only),
    the direct radiance toward the point is estimated with ``env_samples`` texels of the ``6 × n × n`` light cube
    drawn in proportion to ``luminance × solid angle`` (the direct reference's quadrature points), each with a
    shadow ray and ``y``'s full BRDF. Unbiased against the same cube quadrature; returns the radiance ``(P, 3)``
    and its standard error ``(P, 3)`` (from the spread of the samples of each technique).

    ``scene_geo`` holds ``vertices, normals, tangents, faces (F, 3)`` and ``face_object (F,)``, and ``uvs (V, 2)``
    and ``colors (V, 3)`` (vertex-colour factors; either may be None) where ``mats``
    (:class:`allfreq.texture.TexturedBRDF`) vary in colour: each hit ``y`` reflects with the colour under it (the
    texel point-sampled), and the points with their ``colours (P, 3)`` (NaN: a plain material).
    """
    from . import cubemap

    rng = np.random.default_rng(seed)
    dirs_c = cubemap.texel_directions(n).reshape(-1, 3)
    dw = cubemap.texel_solid_angles(n).reshape(-1)
    lrad = cube_l.reshape(-1, 3).astype(np.float64)
    pmass = np.maximum((lrad @ LUMINANCE) * dw, 0.0)
    total = pmass.sum()
    out = np.zeros((points.shape[0], 3))
    err = np.zeros((points.shape[0], 3))
    if total <= 0:
        return out, err
    cdf = np.cumsum(pmass / total)
    verts, vn, vt, faces, fobj = (scene_geo[k] for k in ("vertices", "normals", "tangents", "faces",
                                                         "face_object"))
    fnorm = np.cross(verts[faces[:, 1]] - verts[faces[:, 0]], verts[faces[:, 2]] - verts[faces[:, 0]])

    def leaving(o: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Radiance leaving the first front-facing hit of each ray toward its origin, ``(R, 3)``."""
        hits = backend.intersect(o, d)
        tri = hits.tri
        front = tri >= 0
        front[front] = np.sum(fnorm[tri[front]] * d[front], axis=1) < 0.0
        lo_y = np.zeros((d.shape[0], 3))
        if not front.any():
            return lo_y
        h = np.flatnonzero(front)
        tr, u, v = tri[h], hits.u[h], hits.v[h]
        y = o[h] + d[h] * hits.t[h][:, None]
        ny = interpolate(vn, tr, faces, u, v)
        ny /= np.linalg.norm(ny, axis=1, keepdims=True)
        ty = interpolate(vt, tr, faces, u, v)
        ty = ty - np.sum(ty * ny, axis=1, keepdims=True) * ny
        ty /= np.maximum(np.linalg.norm(ty, axis=1, keepdims=True), 1e-30)
        by = np.cross(ny, ty)
        texel = np.minimum(np.searchsorted(cdf, rng.random((h.size, env_samples))), cdf.size - 1)
        wi = dirs_c[texel]  # (H, E, 3)
        cos_y = np.einsum("hec,hc->he", wi, ny)
        occ = backend.occluded(np.repeat(y + eps * ny, env_samples, axis=0), wi.reshape(-1, 3))
        vis = (~occ).reshape(h.size, env_samples) & (cos_y > 0)
        wo_w = -d[h]
        wo_l = np.stack([np.sum(wo_w * ty, 1), np.sum(wo_w * by, 1), np.sum(wo_w * ny, 1)], axis=1)
        wi_l = np.stack([np.einsum("hec,hc->he", wi, ty), np.einsum("hec,hc->he", wi, by), cos_y], axis=-1)
        obj = fobj[tr]
        f = np.zeros((h.size, env_samples, 3))
        uvs, vcol = scene_geo.get("uvs"), scene_geo.get("colors")
        for oi in np.unique(obj):
            sel = obj == oi
            m = int(sel.sum())
            col = None
            if getattr(mats[oi], "varies", False):
                col = mats[oi].colour(None if uvs is None else interpolate(uvs, tr[sel], faces, u[sel], v[sel]), None,
                                      None if vcol is None else interpolate(vcol, tr[sel], faces, u[sel], v[sel]), m)
                col = np.repeat(col, env_samples, axis=0)
            f[sel] = _eval(mats[oi], wi_l[sel].reshape(-1, 3), np.repeat(wo_l[sel], env_samples, axis=0),
                           col).reshape(m, env_samples, 3)
        contrib = f * (np.maximum(cos_y, 0.0) * vis * dw[texel] / (pmass[texel] / total))[..., None] * lrad[texel]
        lo_y[h] = contrib.mean(axis=1) * (wo_l[:, 2:3] > 0)
        return lo_y

    for a in range(0, points.shape[0], chunk):
        b = min(a + chunk, points.shape[0])
        c = b - a
        nrm = normals[a:b] / np.linalg.norm(normals[a:b], axis=1, keepdims=True)
        tng = tangents[a:b] - np.sum(tangents[a:b] * nrm, axis=1, keepdims=True) * nrm
        tng /= np.linalg.norm(tng, axis=1, keepdims=True)
        bit = np.cross(nrm, tng)
        eye_l = np.stack([np.sum(eyes[a:b] * tng, 1), np.sum(eyes[a:b] * bit, 1), np.sum(eyes[a:b] * nrm, 1)], 1)
        eye_l[:, 2] = np.maximum(eye_l[:, 2], 1e-3)
        eye_l /= np.linalg.norm(eye_l, axis=1, keepdims=True)
        tables = _lobe_tables(mats, which[a:b], eye_l)
        lobe, _ = _sample_tables(tables, rays, rng)
        local = np.concatenate([gather_directions(c, rays, rng), lobe], axis=1)  # (c, 2S, 3)
        local[..., 2] = np.maximum(local[..., 2], 1e-9)
        world = local[..., 0:1] * tng[:, None] + local[..., 1:2] * bit[:, None] + local[..., 2:3] * nrm[:, None]
        lo_y = leaving(np.repeat(points[a:b] + eps * nrm, 2 * rays, axis=0), world.reshape(-1, 3))
        pdf = local[..., 2] / math.pi + _table_pdf(tables, local)  # balance heuristic: p_cos + p_table
        wob = np.repeat(eye_l, 2 * rays, axis=0)
        obj_x = np.repeat(which[a:b], 2 * rays)
        fx = np.zeros((c * 2 * rays, 3))
        col_x = None if colours is None else np.repeat(colours[a:b], 2 * rays, axis=0)
        for oi in np.unique(obj_x):
            sel = obj_x == oi
            col = None if col_x is None or np.isnan(col_x[sel][0, 0]) else col_x[sel]
            fx[sel] = _eval(mats[oi], local.reshape(-1, 3)[sel], wob[sel], col)
        sample = (fx * lo_y).reshape(c, 2 * rays, 3) * (local[..., 2] / pdf)[..., None]
        cos_part, lobe_part = sample[:, :rays], sample[:, rays:]
        out[a:b] = cos_part.mean(axis=1) + lobe_part.mean(axis=1)
        err[a:b] = np.sqrt((cos_part.var(axis=1) + lobe_part.var(axis=1)) / rays)
        if progress is not None:
            progress.update(c)
    return out, err


def polygon_form_factor(points: np.ndarray, normals: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Analytic form factor from differential areas ``(P, 3)`` with unit ``normals`` to a planar polygon ``(m, 3)``.

    Lambert's contour formula, ``F = (1/2π) |Σ_i β_i n · γ_i|`` with ``β_i`` the angle the edge ``v_i v_{i+1}``
    subtends at the point and ``γ_i`` the unit normal of the plane through the point and that edge. Exact for a
    polygon wholly above the point's tangent plane (the tests' reference for the bounce's geometry).
    """
    r = polygon[None, :, :] - points[:, None, :]  # (P, m, 3)
    r1 = np.roll(r, -1, axis=1)
    cross = np.cross(r, r1)
    cn = np.linalg.norm(cross, axis=-1)
    gamma = cross / np.maximum(cn, 1e-300)[..., None]
    beta = np.arctan2(cn, np.sum(r * r1, axis=-1))
    return np.abs(np.sum(beta * np.einsum("pmc,pc->pm", gamma, normals), axis=1)) / (2 * math.pi)
