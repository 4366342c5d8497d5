"""Run-time shading of the sharp lights (the ``split`` glossy mode, docs/glossy.md).

For a point with shading frame ``(t, b, n)`` seen from ``ωo``, the sharp lights add

    Σ_j  v_j · f(ω_j, ωo) · max(0, n·ω_j) · P_j

with ``P_j`` the light's power (radiance × steradians, :mod:`allfreq.lights`), ``f`` the tabulated BRDF
(:mod:`allfreq.brdftable`) and ``v_j`` the light's visibility at the vertices, looked up bilinearly in their
visibility bits (:func:`allfreq.transport.visibility_bits`) and interpolated over the triangle like ``t_k``.
Every factor is non-negative, so this part never goes negative.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from . import cubemap
from .brdftable import _lookup_one, as_parts

__all__ = ["light_visibility", "texel_major", "shade_sharp", "shade_sharp_normal", "normal_profile", "orthonormal",
           "shade_sharp_gltf", "shade_sharp_conductor", "shade_sharp_rough", "shade_sharp_anisotropic", "anisotropic"]

#: Vertices per block of the texel-major lookup and transpose (a block's bytes of one texel row share cache lines).
BLOCK = 4096


@nb.njit(inline="always", cache=True, fastmath=True)
def orthonormal(nx, ny, nz, tx, ty, tz):
    """Normalise n, make t orthogonal to it and unit, and return (n, t, b = n × t)."""
    inv = 1.0 / math.sqrt(nx * nx + ny * ny + nz * nz + 1e-30)
    nx, ny, nz = nx * inv, ny * inv, nz * inv
    d = tx * nx + ty * ny + tz * nz
    tx, ty, tz = tx - d * nx, ty - d * ny, tz - d * nz
    inv = 1.0 / math.sqrt(tx * tx + ty * ty + tz * tz + 1e-30)
    tx, ty, tz = tx * inv, ty * inv, tz * inv
    return nx, ny, nz, tx, ty, tz, ny * tz - nz * ty, nz * tx - nx * tz, nx * ty - ny * tx


@nb.njit(parallel=True, cache=True, nogil=True, fastmath=True)
def _light_visibility(bits_t, taps, weights, nrm, dirs, out):
    """``taps (J, 4)`` flat bit indices and ``weights (J, 4)`` of each light's bilinear lookup in texel-major bits
    ``(B, V)``: the cube lookup is in world space, so a light's four taps are the same bytes for every vertex and
    a block of vertices reads four short contiguous runs; only the horizon test is per vertex.

    A block's lights are summed light by light into a buffer of rows (contiguous over its vertices, so the loop
    vectorises; rows padded off the 4 KB stride, which aliased them in the cache) and written to ``out (V, J)``
    once: at 1M vertices and 16 lights 1.6–2.9× faster than writing each light's column straight into ``out``."""
    nv, nj = out.shape
    byte = taps >> 3
    mask = (np.int64(1) << (taps & 7)).astype(np.uint8)
    for blk in nb.prange((nv + BLOCK - 1) // BLOCK):
        v0 = blk * BLOCK
        v1 = min(nv, v0 + BLOCK)
        n = v1 - v0
        nx = np.empty(n, np.float32)
        ny = np.empty(n, np.float32)
        nz = np.empty(n, np.float32)
        for i in range(n):
            nx[i] = nrm[v0 + i, 0]
            ny[i] = nrm[v0 + i, 1]
            nz[i] = nrm[v0 + i, 2]
        buf = np.empty((nj, n + 24), np.float32)
        for j in range(nj):
            dx, dy, dz = dirs[j, 0], dirs[j, 1], dirs[j, 2]
            r0 = bits_t[byte[j, 0], v0:v1]
            r1 = bits_t[byte[j, 1], v0:v1]
            r2 = bits_t[byte[j, 2], v0:v1]
            r3 = bits_t[byte[j, 3], v0:v1]
            m0, m1, m2, m3 = mask[j, 0], mask[j, 1], mask[j, 2], mask[j, 3]
            w0, w1, w2, w3 = weights[j, 0], weights[j, 1], weights[j, 2], weights[j, 3]
            row = buf[j]
            for i in range(n):  # branch-free: shadow bits are data, not control flow
                # a bit's test as a comparison (not min(bit, 1)): 11.5 against 14.5 ms at 1M vertices, 16 lights
                acc = w0 * np.float32((r0[i] & m0) != 0) + w1 * np.float32((r1[i] & m1) != 0) \
                    + w2 * np.float32((r2[i] & m2) != 0) + w3 * np.float32((r3[i] & m3) != 0)
                up = nx[i] * dx + ny[i] * dy + nz[i] * dz > 0.0
                row[i] = acc * np.float32(up)
        for i in range(n):
            for j in range(nj):
                out[v0 + i, j] = buf[j, i]


@nb.njit(inline="always", cache=True, fastmath=True)
def local_view(ox, oy, oz, nx, ny, nz, tx, ty, tz, bx, by, bz, horizon_z):
    """The unit view ``o`` in the frame (t, b, n); seen from below ``horizon_z`` (silhouettes, interpolated
    normals) it is projected onto that height, as the view maps do."""
    lx = ox * tx + oy * ty + oz * tz
    ly = ox * bx + oy * by + oz * bz
    lz = ox * nx + oy * ny + oz * nz
    if lz < horizon_z:
        s = math.sqrt(lx * lx + ly * ly)
        if s > 0.0:
            k = math.sqrt(1.0 - horizon_z * horizon_z) / s
            lx, ly = lx * k, ly * k
        else:
            lx, ly = 1.0, 0.0
        lz = horizon_z
    return lx, ly, lz


@nb.njit(inline="always", cache=True, fastmath=True)
def _point_frame(nrm, tng, wo, i, horizon_z):
    """Point ``i``'s frame (:func:`orthonormal` of its normal and tangent) and its view in it (:func:`local_view`):
    ``(n, t, b, ωo local)``, twelve numbers."""
    nx, ny, nz, tx, ty, tz, bx, by, bz = orthonormal(nrm[i, 0], nrm[i, 1], nrm[i, 2], tng[i, 0], tng[i, 1], tng[i, 2])
    lx, ly, lz = local_view(wo[i, 0], wo[i, 1], wo[i, 2], nx, ny, nz, tx, ty, tz, bx, by, bz, horizon_z)
    return nx, ny, nz, tx, ty, tz, bx, by, bz, lx, ly, lz


@nb.njit(parallel=True, cache=True, nogil=True)
def _transpose(bits, out):
    nv, nb_ = bits.shape
    for blk in nb.prange((nv + BLOCK - 1) // BLOCK):
        v0 = blk * BLOCK
        v1 = min(nv, v0 + BLOCK)
        for c0 in range(0, nb_, 64):
            c1 = min(nb_, c0 + 64)
            for v in range(v0, v1):
                for c in range(c0, c1):
                    out[c, v] = bits[v, c]


def texel_major(bits: np.ndarray) -> np.ndarray:
    """The vertices' visibility bits ``(V, B)`` (as stored) as ``(B, V)`` uint8, for :func:`light_visibility`."""
    bits = np.ascontiguousarray(bits, dtype=np.uint8)
    out = np.empty((bits.shape[1], bits.shape[0]), dtype=np.uint8)
    _transpose(bits, out)
    return out


def _taps(vn: int, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bilinear taps of directions ``(J, 3)`` on a ``6 × vn × vn`` cube: flat indices and weights ``(J, 4)``
    (within the face, clamped at its edges; texel centres at ``(i + 0.5) / vn``)."""
    face, s, t = cubemap.dir_to_face_st(dirs)
    fx = np.clip(s * vn - 0.5, 0.0, vn - 1.0)
    fy = np.clip(t * vn - 0.5, 0.0, vn - 1.0)
    x0 = np.minimum(fx.astype(np.int64), vn - 1)
    y0 = np.minimum(fy.astype(np.int64), vn - 1)
    x1, y1 = np.minimum(x0 + 1, vn - 1), np.minimum(y0 + 1, vn - 1)
    wx, wy = fx - x0, fy - y0
    base = face * vn * vn
    taps = np.stack([base + y0 * vn + x0, base + y0 * vn + x1, base + y1 * vn + x0, base + y1 * vn + x1], axis=1)
    w = np.stack([(1 - wx) * (1 - wy), wx * (1 - wy), (1 - wx) * wy, wx * wy], axis=1)
    return np.ascontiguousarray(taps, dtype=np.int64), np.ascontiguousarray(w, dtype=np.float32)


def light_visibility(bits: np.ndarray, vis_cube: int, normals: np.ndarray, directions: np.ndarray,
                     layout: str = "vertex", out: np.ndarray | None = None) -> np.ndarray:
    """Visibility of directional lights at vertices, ``(V, J)`` float32 in ``[0, 1]``.

    Parameters
    ----------
    bits : (V, B) uint8, or (B, V) with ``layout="texel"``
        The vertices' visibility bits on a ``6 × vis_cube × vis_cube`` cube: as stored (transposed here, for
        one lookup), or :func:`texel_major` of them, made once by a caller that looks up many lights
        (:class:`allfreq.relight.PRTScene`). The lookup reads only the bytes of the lights' taps, contiguous over
        the vertices: measured 3.4 ms against 16 ms for whole rows at 100,000 vertices, 6 × 32 × 32 bits,
        16 lights.
    normals : (V, 3) float
        Zero visibility below a vertex's horizon.
    directions : (J, 3) float
        World directions toward the lights.
    layout : {"vertex", "texel"}
    out : (V, J) float32, optional
        Written in place of a new array.
    """
    if layout not in ("vertex", "texel"):
        raise ValueError(f"layout {layout!r} (allowed: vertex, texel)")
    bits_t = texel_major(bits) if layout == "vertex" else np.ascontiguousarray(bits)
    shape = (bits_t.shape[1], directions.shape[0])
    if out is None:
        out = np.empty(shape, dtype=np.float32)
    elif out.shape != shape or out.dtype != np.float32 or not out.flags.c_contiguous:
        raise ValueError(f"out must be a C-contiguous float32 array of shape {shape}")
    if out.size:
        d = np.ascontiguousarray(directions, dtype=np.float32)
        taps, w = _taps(int(vis_cube), np.asarray(directions, dtype=np.float64))
        _light_visibility(bits_t, taps, w, np.ascontiguousarray(normals, dtype=np.float32), d, out)
    return out


@nb.njit(parallel=True, cache=True, nogil=True, fastmath=True)
def _shade_sharp(vis, nrm, tng, wo, ldirs, lpow, table, beta, horizon_z, out):
    step = 1 if beta.shape[0] > 1 else 0  # one row of weights a point, or one for all
    for i in nb.prange(out.shape[0]):
        bi = beta[i * step]
        nx, ny, nz, tx, ty, tz, bx, by, bz, lx, ly, lz = _point_frame(nrm, tng, wo, i, horizon_z)
        r = 0.0
        g = 0.0
        b = 0.0
        for j in range(ldirs.shape[0]):
            v = vis[i, j]
            if v <= 0.0:
                continue
            dx, dy, dz = ldirs[j, 0], ldirs[j, 1], ldirs[j, 2]
            iz = dx * nx + dy * ny + dz * nz
            if iz <= 0.0:
                continue
            ix = dx * tx + dy * ty + dz * tz
            iy = dx * bx + dy * by + dz * bz
            fr, fg, fb = _lookup_one(table, bi, ix, iy, iz, lx, ly, lz)
            w = v * iz
            r += w * fr * lpow[j, 0]
            g += w * fg * lpow[j, 1]
            b += w * fb * lpow[j, 2]
        out[i, 0] += r
        out[i, 1] += g
        out[i, 2] += b


def shade_sharp(vis: np.ndarray, normals: np.ndarray, tangents: np.ndarray, wo: np.ndarray, directions: np.ndarray,
                power: np.ndarray, table: np.ndarray, out: np.ndarray, horizon_z: float = 1e-3,
                beta: np.ndarray | None = None) -> None:
    """Add the sharp lights' radiance to ``out (P, 3)`` float64 at points with interpolated visibility
    ``vis (P, J)``, world normals and tangents ``(P, 3)`` and unit view directions ``wo (P, 3)`` (toward the eye).
    ``table``: the tabulated BRDF, or the tables of a material's colour parts ``(Q, ...)`` summed with each
    point's weights ``beta (P, Q, 3)`` (:mod:`allfreq.brdf.parts`)."""
    if directions.shape[0] == 0 or out.shape[0] == 0:
        return
    tables = as_parts(table)
    b = np.ones((1, tables.shape[0], 3)) if beta is None else beta
    _shade_sharp(np.ascontiguousarray(vis, dtype=np.float32), np.ascontiguousarray(normals, dtype=np.float64),
                 np.ascontiguousarray(tangents, dtype=np.float64), np.ascontiguousarray(wo, dtype=np.float64),
                 np.ascontiguousarray(directions, dtype=np.float64), np.ascontiguousarray(power, dtype=np.float64),
                 tables, np.ascontiguousarray(b, dtype=np.float64), float(horizon_z), out)


@nb.njit(inline="always", cache=True, fastmath=True)
def _ggx_g1(vx, vy, vz, hx, hy, hz, a2):
    """The separable Smith GGX masking of the direction ``v`` about the half vector ``h`` (local frame)."""
    if (vx * hx + vy * hy + vz * hz) * vz <= 0.0:
        return 0.0
    xy = vx * vx + vy * vy
    if xy == 0.0:
        return 1.0
    return 2.0 / (1.0 + math.sqrt(1.0 + a2 * xy / (vz * vz)))


@nb.njit(inline="always", cache=True, fastmath=True)
def _light_half(dx, dy, dz, nx, ny, nz, tx, ty, tz, bx, by, bz, lx, ly, lz):
    """The light direction ``d`` in the frame ``(t, b, n)`` and the unit half vector with the local view ``l``:
    ``(ix, iy, iz, hx, hy, hz)``, ``iz`` 0 where the light is below the horizon or the two are opposite."""
    iz = dx * nx + dy * ny + dz * nz
    if iz <= 0.0:
        return 0.0, 0.0, 0.0, 0.0, 0.0, 1.0
    ix = dx * tx + dy * ty + dz * tz
    iy = dx * bx + dy * by + dz * bz
    hx, hy, hz = ix + lx, iy + ly, iz + lz
    hn = math.sqrt(hx * hx + hy * hy + hz * hz)
    if hn < 1e-12:
        return 0.0, 0.0, 0.0, 0.0, 0.0, 1.0
    return ix, iy, iz, hx / hn, hy / hn, hz / hn


@nb.njit(parallel=True, cache=True, nogil=True, fastmath=True)
def _shade_sharp_gltf(vis, nrm, tng, wo, ldirs, lpow, colour, metal, rough, horizon_z, f0d, min_alpha, out):
    for i in nb.prange(out.shape[0]):
        nx, ny, nz, tx, ty, tz, bx, by, bz, lx, ly, lz = _point_frame(nrm, tng, wo, i, horizon_z)
        m = metal[i]
        a = max(rough[i] * rough[i], min_alpha)
        a2 = a * a
        acc = np.zeros(3)
        for j in range(ldirs.shape[0]):
            v = vis[i, j]
            if v <= 0.0:
                continue
            ix, iy, iz, hx, hy, hz = _light_half(ldirs[j, 0], ldirs[j, 1], ldirs[j, 2], nx, ny, nz, tx, ty, tz, bx,
                                                 by, bz, lx, ly, lz)
            if iz <= 0.0:
                continue
            d = 0.0
            if hz > 0.0:
                q = (hx * hx + hy * hy) / a2 + hz * hz
                d = 1.0 / (math.pi * a2 * q * q)
            lobe = d * _ggx_g1(ix, iy, iz, hx, hy, hz, a2) * _ggx_g1(lx, ly, lz, hx, hy, hz, a2) / (4.0 * iz * lz)
            sc = (1.0 - abs(lx * hx + ly * hy + lz * hz)) ** 5
            for ch in range(3):
                c = colour[i, ch]
                f0 = f0d * (1.0 - m) + c * m
                fr = f0 + (1.0 - f0) * sc
                acc[ch] += v * iz * ((1.0 - fr) * c * (1.0 - m) / math.pi + fr * lobe) * lpow[j, ch]
        out[i, 0] += acc[0]
        out[i, 1] += acc[1]
        out[i, 2] += acc[2]


def shade_sharp_gltf(vis: np.ndarray, normals: np.ndarray, tangents: np.ndarray, wo: np.ndarray,
                     directions: np.ndarray, power: np.ndarray, colour: np.ndarray, metallic: np.ndarray,
                     roughness: np.ndarray, out: np.ndarray, horizon_z: float = 1e-3) -> None:
    """:func:`shade_sharp` for glTF's pbr at each point's own base colour ``(P, 3)``, metallic ``(P,)`` and
    roughness ``(P,)`` (its metallic-roughness texture): the model evaluated, not tabulated
    (:meth:`allfreq.brdf.microfacet.MetallicRoughness.eval_at`, one table per roughness being none)."""
    from .brdf.microfacet import GLTF_F0, GLTF_MIN_ALPHA

    if directions.shape[0] == 0 or out.shape[0] == 0:
        return
    f64 = lambda a: np.ascontiguousarray(a, dtype=np.float64)  # noqa: E731
    _shade_sharp_gltf(np.ascontiguousarray(vis, dtype=np.float32), f64(normals), f64(tangents), f64(wo),
                      f64(directions), f64(power), f64(colour), f64(metallic), f64(roughness), float(horizon_z),
                      GLTF_F0, GLTF_MIN_ALPHA, out)


@nb.njit(inline="always", cache=True, fastmath=True)
def _fresnel_conductor(c, eta, k):
    """:func:`allfreq.brdf.microfacet.fresnel_conductor` of one channel."""
    c = min(max(c, 0.0), 1.0)
    c2 = c * c
    s2 = 1.0 - c2
    t = eta * eta - k * k - s2
    a2b2 = math.sqrt(max(t * t + 4.0 * eta * eta * k * k, 0.0))
    a = math.sqrt(max(0.5 * (a2b2 + t), 0.0))
    t1 = a2b2 + c2
    t2 = 2.0 * a * c
    rs = (t1 - t2) / (t1 + t2)
    t3 = a2b2 * c2 + s2 * s2
    t4 = t2 * s2
    rp = rs * (t3 - t4) / (t3 + t4)
    return 0.5 * (rs + rp)


@nb.njit(inline="always", cache=True, fastmath=True)
def _smith_g1(vx, vy, vz, hx, hy, hz, au, av, ggx):
    """Smith's masking of ``v`` about ``h`` with α projected on ``v``'s azimuth (α_u along x, α_v along y), GGX or
    Beckmann in Mitsuba's rational form (:func:`allfreq.brdf.microfacet.smith_g1`)."""
    if (vx * hx + vy * hy + vz * hz) * vz <= 0.0:
        return 0.0
    xy = (au * vx) ** 2 + (av * vy) ** 2
    if xy == 0.0:
        return 1.0
    tan2 = xy / (vz * vz)
    if ggx:
        return 2.0 / (1.0 + math.sqrt(1.0 + tan2))
    a = 1.0 / math.sqrt(tan2)
    if a >= 1.6:
        return 1.0
    return (3.535 * a + 2.181 * a * a) / (1.0 + 2.276 * a + 2.577 * a * a)


@nb.njit(parallel=True, cache=True, nogil=True, fastmath=True)
def _shade_sharp_conductor(vis, nrm, tng, wo, ldirs, lpow, colour, alpha_u, alpha_v, horizon_z, eta, k, ggx, a_lo,
                           a_hi, out):
    """A rough conductor's sharp lights at each point's colour and (α_u, α_v); ``colour`` and the α's hold one row
    a point, or one for all."""
    cs = 1 if colour.shape[0] > 1 else 0
    as_ = 1 if alpha_u.shape[0] > 1 else 0
    for i in nb.prange(out.shape[0]):
        nx, ny, nz, tx, ty, tz, bx, by, bz, lx, ly, lz = _point_frame(nrm, tng, wo, i, horizon_z)
        au = min(max(alpha_u[i * as_], a_lo), a_hi)
        av = min(max(alpha_v[i * as_], a_lo), a_hi)
        acc = np.zeros(3)
        for j in range(ldirs.shape[0]):
            v = vis[i, j]
            if v <= 0.0:
                continue
            ix, iy, iz, hx, hy, hz = _light_half(ldirs[j, 0], ldirs[j, 1], ldirs[j, 2], nx, ny, nz, tx, ty, tz, bx,
                                                 by, bz, lx, ly, lz)
            if iz <= 0.0 or hz <= 0.0:
                continue
            ex, ey = hx / au, hy / av
            if ggx:
                q = ex * ex + ey * ey + hz * hz
                d = 1.0 / (math.pi * au * av * q * q)
            else:
                z2 = hz * hz
                d = math.exp(-(ex * ex + ey * ey) / z2) / (math.pi * au * av * z2 * z2)
            d *= _smith_g1(ix, iy, iz, hx, hy, hz, au, av, ggx) * _smith_g1(lx, ly, lz, hx, hy, hz, au, av, ggx)
            lobe = d / (4.0 * iz * lz)
            ch = ix * hx + iy * hy + iz * hz
            for c in range(3):
                f = 1.0 if eta[c] <= 0.0 else _fresnel_conductor(ch, eta[c], k[c])
                acc[c] += v * iz * colour[i * cs, c] * f * lobe * lpow[j, c]
        out[i, 0] += acc[0]
        out[i, 1] += acc[1]
        out[i, 2] += acc[2]


def _conductor(vis, normals, tangents, wo, directions, power, brdf, colour, alpha_u, alpha_v, out, horizon_z):
    """:func:`_shade_sharp_conductor` with ``brdf``'s index and distribution."""
    from .brdf.microfacet import _ALPHA

    if directions.shape[0] == 0 or out.shape[0] == 0:
        return
    p = brdf.params
    fresnel = (np.asarray(p["eta"]) > 0).all()
    f64 = lambda a: np.ascontiguousarray(a, dtype=np.float64)  # noqa: E731
    _shade_sharp_conductor(np.ascontiguousarray(vis, dtype=np.float32), f64(normals), f64(tangents), f64(wo),
                           f64(directions), f64(power), f64(colour), f64(alpha_u), f64(alpha_v), float(horizon_z),
                           f64(p["eta"] if fresnel else np.zeros(3)), f64(p["k"] if fresnel else np.zeros(3)),
                           p["distribution"] == "ggx", _ALPHA["lo"], _ALPHA["hi"], out)


def shade_sharp_conductor(vis: np.ndarray, normals: np.ndarray, tangents: np.ndarray, wo: np.ndarray,
                          directions: np.ndarray, power: np.ndarray, brdf, colour: np.ndarray, alpha: np.ndarray,
                          out: np.ndarray, horizon_z: float = 1e-3) -> None:
    """:func:`shade_sharp` for a ``roughconductor`` at each point's own ``specular_reflectance`` ``(P, 3)`` and
    α ``(P,)`` (Mitsuba's textured alpha): the model evaluated, not tabulated
    (:meth:`allfreq.brdf.microfacet.RoughConductor.eval_alpha`)."""
    _conductor(vis, normals, tangents, wo, directions, power, brdf, colour, alpha, alpha, out, horizon_z)


def anisotropic(brdf) -> bool:
    """Whether ``brdf`` is an anisotropic ``roughconductor``: the one anisotropic model whose sharp lights are
    evaluated from the model itself (:func:`shade_sharp_anisotropic`), the three-angle table fitting isotropic
    models only."""
    return brdf.spec.get("type") == "roughconductor" and not brdf.isotropic


def shade_sharp_anisotropic(vis: np.ndarray, normals: np.ndarray, tangents: np.ndarray, wo: np.ndarray,
                            directions: np.ndarray, power: np.ndarray, brdf, out: np.ndarray,
                            horizon_z: float = 1e-3) -> None:
    """:func:`shade_sharp` for an anisotropic ``roughconductor`` (α_u along the tangent, α_v along the bitangent),
    the model evaluated at every point (:meth:`allfreq.brdf.microfacet.RoughConductor.eval`), into ``out (P, 3)``."""
    p = brdf.params
    _conductor(vis, normals, tangents, wo, directions, power, brdf, np.reshape(p["specular_reflectance"], (1, 3)),
               [p["alpha_u"]], [p["alpha_v"]], out, horizon_z)


def shade_sharp_rough(brdf, vis, normals, tangents, wo, directions, power, colour, mix, rough, out,
                      horizon_z: float = 1e-3) -> None:
    """The sharp lights of a material whose roughness varies per pixel, its model evaluated at each point: glTF's
    pbr (:func:`shade_sharp_gltf`: colour, metallic, roughness) or a rough conductor
    (:func:`shade_sharp_conductor`: colour, α)."""
    if brdf.spec.get("type") == "pbr":
        shade_sharp_gltf(vis, normals, tangents, wo, directions, power, colour, mix, rough, out, horizon_z)
    else:
        shade_sharp_conductor(vis, normals, tangents, wo, directions, power, brdf, colour, rough, out, horizon_z)


#: Samples of :func:`normal_profile`, uniform in ``√(1 − cos θi)`` from 0 to 1 (θi 0 to 90°; near the normal,
#: where a glossy lobe is, about 0.16° apart).
NORMAL_PROFILE = 512


def normal_profile(table: np.ndarray, n: int = NORMAL_PROFILE) -> np.ndarray:
    """``f(ωi, n)`` of a tabulated isotropic BRDF (:mod:`allfreq.brdftable`) seen along the normal, ``(n, 3)``
    float64 at ``√(1 − cos θi) = k / (n − 1)``: with ``ωo = n`` the BRDF depends on ``θi`` alone (isotropy), so
    the sharp lights' radiance along the normal (:func:`shade_sharp_normal`) needs one linear lookup of this, no
    trigonometry, instead of the table's trilinear one."""
    tabs = as_parts(table)
    return _normal_profile(tabs, np.ones((tabs.shape[0], 3)), int(n))


@nb.njit(cache=True)
def _normal_profile(tables, beta, n):
    out = np.empty((n, 3))
    for k in range(n):
        s = k / (n - 1)
        c = 1.0 - s * s
        out[k, 0], out[k, 1], out[k, 2] = _lookup_one(tables, beta, math.sqrt(max(0.0, 1.0 - c * c)), 0.0, c, 0.0,
                                                      0.0, 1.0)
    return out


@nb.njit(parallel=True, cache=True, nogil=True, fastmath=True)
def _shade_sharp_normal(vis, nrm, ldirs, lpow, prof, out):
    m = prof.shape[0] - 1
    for i in nb.prange(out.shape[0]):
        nx, ny, nz = nrm[i, 0], nrm[i, 1], nrm[i, 2]
        s = 1.0 / max(math.sqrt(nx * nx + ny * ny + nz * nz), 1e-30)
        r = 0.0
        g = 0.0
        b = 0.0
        for j in range(ldirs.shape[0]):
            v = vis[i, j]
            if v <= 0.0:
                continue
            iz = (ldirs[j, 0] * nx + ldirs[j, 1] * ny + ldirs[j, 2] * nz) * s
            if iz <= 0.0:
                continue
            x = math.sqrt(max(0.0, 1.0 - iz)) * m
            k = min(int(x), m - 1)
            a = x - k
            w = v * iz
            r += w * ((1.0 - a) * prof[k, 0] + a * prof[k + 1, 0]) * lpow[j, 0]
            g += w * ((1.0 - a) * prof[k, 1] + a * prof[k + 1, 1]) * lpow[j, 1]
            b += w * ((1.0 - a) * prof[k, 2] + a * prof[k + 1, 2]) * lpow[j, 2]
        out[i, 0] += r
        out[i, 1] += g
        out[i, 2] += b


def shade_sharp_normal(vis: np.ndarray, normals: np.ndarray, directions: np.ndarray, power: np.ndarray,
                       profile: np.ndarray, out: np.ndarray) -> None:
    """:func:`shade_sharp` seen along each point's own normal (``wo = n``), from the BRDF's
    :func:`normal_profile`: add the sharp lights' radiance to ``out (P, 3)`` float64 at points with visibility
    ``vis (P, J)`` and world normals ``(P, 3)``. What a lobe window's occluders radiate
    (:meth:`allfreq.relight.PRTScene.occluders`)."""
    if directions.shape[0] == 0 or out.shape[0] == 0:
        return
    _shade_sharp_normal(np.ascontiguousarray(vis, dtype=np.float32), np.ascontiguousarray(normals, dtype=np.float64),
                        np.ascontiguousarray(directions, dtype=np.float64),
                        np.ascontiguousarray(power, dtype=np.float64), np.ascontiguousarray(profile, np.float64), out)
