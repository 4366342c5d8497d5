"""The view side: what an object's relit ``t`` becomes at a surface point seen along ``ωo``.

At a point with shading frame ``(t, b, n)`` seen along ``ωo`` (unit, toward the viewer) the reflected radiance is

1. ``Σ_k G_k(ωo) t_k``: the view maps, looked up bilinearly in the concentric map of ``ωo`` in the local frame
   (a view below the horizon is projected onto it), against the point's ``t_k`` (:func:`shade`);
2. plus, for objects with sharp lights, ``Σ_j f(ωj, ωo) cos θj V_j P_j`` through the tabulated BRDF
   (:func:`allfreq.sharp.shade_sharp`, the visibility ``V_j`` interpolated from the vertices' bits or cast),
   and, for near-mirror objects of ``--glossy lobe``, the lobe's window about the mirror direction, texel by
   texel of the smooth light with the vertices' bits (:func:`shade_lobe`);
3. times the vertex colours' factors and the base-colour texture, plus the emission
   (:func:`allfreq.texture.apply`).

:func:`shade_points` is that sequence for one object's surface points; ``render.render_prt`` calls it per
sample, :meth:`allfreq.relight.PRTScene.vertex_colors` (:func:`shade_vertices`) per vertex for the benchmarks,
and the viewer's fragment shader (``viewer/static/shaders.js``, ``OBJECT_FS``) mirrors it step by step.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from . import texture as texture_mod
from .brdftable import _lookup_one
from .sharp import local_view, shade_sharp
from .sharp import orthonormal as _orthonormal
from .transport import _concentric

__all__ = ["shade", "shade_from_eye", "shade_points", "shade_vertices", "shade_lobe", "lobe_window",
           "lobe_weight", "HORIZON_Z"]

#: Views below a point's horizon (silhouettes, interpolated normals) are projected to this height above it.
HORIZON_Z = 1e-3


@nb.njit(inline="always", cache=True, fastmath=True)
def _shade_one(i, t, nx, ny, nz, tx, ty, tz, bx, by, bz, ox, oy, oz, gmaps, out):
    """``out[i] = Σ_k G_k(ωo) t[i, k]`` for one point with orthonormal frame (t, b, n) and unit view o."""
    kk, res = gmaps.shape[0], gmaps.shape[1]
    lz = ox * nx + oy * ny + oz * nz
    lx = ox * tx + oy * ty + oz * tz
    ly = ox * bx + oy * by + oz * bz
    p, q = _concentric(lx, ly, lz)  # below-horizon views are projected onto the horizon (clamped lz)
    fx = (p + 1.0) * 0.5 * res - 0.5
    fy = (q + 1.0) * 0.5 * res - 0.5
    x0 = min(max(int(fx), 0), res - 1)  # int() truncates; the clamps make it agree with floor
    y0 = min(max(int(fy), 0), res - 1)
    x1 = min(x0 + 1, res - 1)
    y1 = min(y0 + 1, res - 1)
    wx = min(max(fx - x0, 0.0), 1.0)
    wy = min(max(fy - y0, 0.0), 1.0)
    w00 = (1.0 - wx) * (1.0 - wy)
    w01 = wx * (1.0 - wy)
    w10 = (1.0 - wx) * wy
    w11 = wx * wy
    r = 0.0
    g = 0.0
    b = 0.0
    for k in range(kk):
        r += (w00 * gmaps[k, y0, x0, 0] + w01 * gmaps[k, y0, x1, 0] + w10 * gmaps[k, y1, x0, 0]
              + w11 * gmaps[k, y1, x1, 0]) * t[i, k, 0]
        g += (w00 * gmaps[k, y0, x0, 1] + w01 * gmaps[k, y0, x1, 1] + w10 * gmaps[k, y1, x0, 1]
              + w11 * gmaps[k, y1, x1, 1]) * t[i, k, 1]
        b += (w00 * gmaps[k, y0, x0, 2] + w01 * gmaps[k, y0, x1, 2] + w10 * gmaps[k, y1, x0, 2]
              + w11 * gmaps[k, y1, x1, 2]) * t[i, k, 2]
    out[i, 0] = r
    out[i, 1] = g
    out[i, 2] = b


@nb.njit(parallel=True, cache=True, nogil=True, fastmath=True)
def shade(t, nrm, tng, wo, gmaps, out):
    """``out[i] = Σ_k G_k(ωo_i in the frame (tng_i, nrm_i)) t[i, k]`` for ``i`` in ``range(len(out))``.

    ``t (P, K, 3)``, ``nrm, tng, wo (P, 3)`` world space (``wo`` unit, toward the viewer), ``gmaps (K, R, R, 3)``.
    Normals and tangents are re-orthonormalised (they may come from interpolation).
    """
    for i in nb.prange(out.shape[0]):
        nx, ny, nz, tx, ty, tz, bx, by, bz = _orthonormal(nrm[i, 0], nrm[i, 1], nrm[i, 2], tng[i, 0], tng[i, 1],
                                                          tng[i, 2])
        _shade_one(i, t, nx, ny, nz, tx, ty, tz, bx, by, bz, wo[i, 0], wo[i, 1], wo[i, 2], gmaps, out)


@nb.njit(parallel=True, cache=True, nogil=True, fastmath=True)
def shade_from_eye(t, pos, frames, eye, gmaps, out):
    """As :func:`shade` for vertices, each seen from the point ``eye``; ``frames (P, 9)`` holds the orthonormal
    (n, t, b) of every vertex (precomputed once: the vertex frames of a .prt are already orthonormal)."""
    ex, ey, ez = eye[0], eye[1], eye[2]
    for i in nb.prange(out.shape[0]):
        ox, oy, oz = ex - pos[i, 0], ey - pos[i, 1], ez - pos[i, 2]
        inv = 1.0 / math.sqrt(ox * ox + oy * oy + oz * oz + 1e-30)
        f = frames[i]
        _shade_one(i, t, f[0], f[1], f[2], f[3], f[4], f[5], f[6], f[7], f[8], ox * inv, oy * inv, oz * inv,
                   gmaps, out)


def shade_points(obj, t: np.ndarray, nrm: np.ndarray, tng: np.ndarray, wo: np.ndarray, gmap: np.ndarray,
                 out: np.ndarray, vis: np.ndarray | None = None, transfer=None, surface=None,
                 factors: np.ndarray | None = None, lobe=None) -> None:
    """The view side at ``P`` surface points of one object, into ``out (P, 3)``.

    Parameters
    ----------
    obj : ObjectData
        Its ``brdf_table`` (sharp lights) and ``textures``.
    t : (P, K, 3) float32
        The points' relit transport (interpolated from the vertices').
    nrm, tng, wo : (P, 3)
        Shading normals and tangents (re-orthonormalised here) and unit view directions.
    gmap : (K, R, R, 3) float32
        The object's view maps (truncated to the transfer's K).
    vis : (P, J), optional
        The sharp lights' visibility at the points (with ``transfer``'s ``light_dirs`` and ``light_power``).
    surface : optional
        Where the points are on a textured object: ``coordinates()`` gives their ``(uv (P, 2), footprint (P,))``
        and ``modulate(texture, out)`` applies a base-colour texture in one compiled pass (``render``'s hits).
    factors : (P, 3), optional
        Interpolated vertex-colour factors.
    lobe : tuple, optional
        ``(corners (P, 3), bary (P, 3), window)``: the lobe's window (:func:`shade_lobe`) with the points'
        triangle corners (object-local vertex indices) and barycentric weights.
    """
    shade(np.ascontiguousarray(t, dtype=np.float32), nrm, tng, np.ascontiguousarray(wo), gmap, out)
    if vis is not None:
        shade_sharp(vis, nrm, tng, wo, transfer.light_dirs, transfer.light_power, obj.brdf_table, out, HORIZON_Z)
    if lobe is not None:
        corners, bary, window = lobe
        shade_lobe(corners, bary, obj.visibility, nrm, tng, wo, transfer.smooth, window, obj.brdf_table, out)
    if factors is not None:
        out *= factors
    if surface is None or not obj.textures:
        return
    base = texture_mod.first(obj.textures, "base_color")
    if base is not None and texture_mod.first(obj.textures, "emission") is None:
        surface.modulate(base, out)  # texture.apply's base-colour step, fused with the coordinates
    else:
        texture_mod.apply(obj.textures, out, *surface.coordinates())


def shade_vertices(obj, t: np.ndarray, pos: np.ndarray, nrm: np.ndarray, tng: np.ndarray, frames: np.ndarray,
                   eye: np.ndarray, gmap: np.ndarray, out: np.ndarray, vis: np.ndarray | None = None,
                   transfer=None, window: float = 0.0) -> None:
    """Steps 1 and 2 at an object's vertices ``pos (V, 3)``, each seen from the point ``eye``; ``frames (V, 9)``
    their orthonormal (n, t, b); ``window`` the object's lobe window (0: none). Into ``out (V, 3)`` float32."""
    shade_from_eye(t, pos, frames, eye, gmap, out)
    if vis is not None:
        wo = eye[None, :] - pos
        wo /= np.linalg.norm(wo, axis=1, keepdims=True)
        add = np.zeros((pos.shape[0], 3))
        shade_sharp(vis, nrm, tng, wo, transfer.light_dirs, transfer.light_power, obj.brdf_table, add)
        if window > 0 and transfer.smooth is not None:
            own = np.arange(pos.shape[0])
            shade_lobe(np.stack([own] * 3, axis=1), np.array([[1.0, 0.0, 0.0]]).repeat(own.size, 0),
                       obj.visibility, nrm, tng, wo, transfer.smooth, window, obj.brdf_table, add)
        out += add.astype(np.float32)


# ------------------------------------------------------------------------------------- the lobe's window
#: The window's edge: twice the half-vector angle at which the tabulated lobe (θd = 0) falls below this fraction
#: of its peak: the light's angle from the mirror direction.
LOBE_FRACTION = 0.02
#: Lobes wider than this (degrees, by that rule: GGX α above about 0.22) take no window: the K separable terms
#: fit them (GGX α ≥ 0.3: 2–4% from Mitsuba in ``allfreq bench glossy``), and the window's cost grows with its
#: solid angle.
LOBE_LIMIT_DEGREES = 60.0
#: The widest window (degrees): 45° at GGX α = 0.2 measured 2.6% from Mitsuba (60°: 1.7% at 1.6× the time).
LOBE_MAX_DEGREES = 45.0
#: Texels per side of a window block (the blocks' bounding cones are tested first).
LOBE_BLOCK = 8


def lobe_window(table: np.ndarray) -> float:
    """The window's half-angle (radians) about the mirror direction for a tabulated BRDF
    (:mod:`allfreq.brdftable`): twice the half-vector angle where ``f`` at ``θd = 0`` (less its floor up to 3/4
    of the θh range: a diffuse base) first falls below :data:`LOBE_FRACTION` of its peak, at most
    :data:`LOBE_MAX_DEGREES`; 0 (no window) where that is wider than :data:`LOBE_LIMIT_DEGREES`."""
    lum = np.asarray(table[:, 0, 0, :], dtype=np.float64) @ np.array([0.2126, 0.7152, 0.0722])
    nh = lum.shape[0]
    if nh < 2 or lum.max() <= 0:
        return 0.0
    peak = int(np.argmax(lum[: max(2, nh // 2)]))  # the specular peak (f grows again toward grazing θh)
    lum = lum - lum[peak: max(peak + 2, 3 * nh // 4)].min()  # over a diffuse base (plastic): the lobe alone
    below = np.flatnonzero(lum[peak:] < LOBE_FRACTION * lum[peak])
    if below.size == 0:
        return 0.0
    window = 2.0 * ((peak + int(below[0])) / (nh - 1)) ** 2 * (math.pi / 2)  # the table's √ map of θh
    if math.degrees(window) > LOBE_LIMIT_DEGREES:
        return 0.0
    return min(window, math.radians(LOBE_MAX_DEGREES))


@nb.njit(inline="always", cache=True, fastmath=True)
def _weight(c, cos_w, cos_half):
    """The window's weight at ``c`` = cos(angle to the mirror direction): 1 within half the window (``cos_half``),
    a smoothstep in the cosine to 0 at its edge (``cos_w``)."""
    x = min(max((c - cos_w) / (cos_half - cos_w), 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


def lobe_weight(wi: np.ndarray, wo: np.ndarray, window: float) -> np.ndarray:
    """The window's weight ``w(ωi, ωo)`` ``(n,)`` of local directions ``(n, 3)``: 1 where ``ωi`` is within half
    the ``window`` of the mirror direction of ``ωo``, 0 beyond it, a smoothstep in the cosine between. Symmetric
    in ``ωi, ωo``: the BRDF's ``(1 − w)`` tail stays reciprocal."""
    c = -wi[..., 0] * wo[..., 0] - wi[..., 1] * wo[..., 1] + wi[..., 2] * wo[..., 2]
    if window <= 0:
        return np.zeros(np.shape(c))
    cos_w, cos_half = math.cos(window), math.cos(0.5 * window)
    x = np.clip((c - cos_w) / (cos_half - cos_w), 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


_BLOCKS: dict[int, tuple] = {}


def lobe_blocks(vn: int) -> tuple[np.ndarray, ...]:
    """The ``6 × vn × vn`` cube's texels in blocks of :data:`LOBE_BLOCK`²: ``order (T,)`` flat texel indices
    block by block, ``start (B + 1,)``, the blocks' centre directions ``(B, 3)`` and angular radii ``(B,)``, and
    every texel's direction ``(T, 3)`` and solid angle ``(T,)`` (cached per ``vn``)."""
    if vn not in _BLOCKS:
        from . import cubemap

        dirs = cubemap.texel_directions(vn)
        dw = cubemap.texel_solid_angles(vn).reshape(-1)
        b = min(LOBE_BLOCK, vn)
        order, start, centres, radii = [], [0], [], []
        flat = np.arange(6 * vn * vn).reshape(6, vn, vn)
        for f in range(6):
            for y in range(0, vn, b):
                for x in range(0, vn, b):
                    idx = flat[f, y:y + b, x:x + b].reshape(-1)
                    d = dirs[f, y:y + b, x:x + b].reshape(-1, 3)
                    c = d.sum(axis=0)
                    c /= np.linalg.norm(c)
                    order.append(idx)
                    start.append(start[-1] + idx.size)
                    centres.append(c)
                    radii.append(float(np.arccos(np.clip(d @ c, -1.0, 1.0)).max()))
        _BLOCKS[vn] = (np.concatenate(order).astype(np.int64), np.array(start, np.int64),
                       np.array(centres, np.float64), np.array(radii, np.float64),
                       np.ascontiguousarray(dirs.reshape(-1, 3), np.float64), np.ascontiguousarray(dw, np.float64))
    return _BLOCKS[vn]


@nb.njit(parallel=True, cache=True, nogil=True, fastmath=True)
def _lobe(corners, bary, bits, nrm, tng, wo, order, start, bdirs, bcos, tdirs, tdw, radiance, window, table,
          horizon_z, out):
    """``out[i] += Σ_ω w(ω) L(ω) V(ω) f(ω, ωo) cos θ dω`` over the texels ``ω`` of the window about the mirror
    direction of ``ωo``, ``V`` interpolated from the corners' visibility bits."""
    cos_w = math.cos(window)
    cos_half = math.cos(0.5 * window)
    nblk = bdirs.shape[0]
    for i in nb.prange(out.shape[0]):
        nx, ny, nz, tx, ty, tz, bx, by, bz = _orthonormal(nrm[i, 0], nrm[i, 1], nrm[i, 2], tng[i, 0], tng[i, 1],
                                                          tng[i, 2])
        lx, ly, lz = local_view(wo[i, 0], wo[i, 1], wo[i, 2], nx, ny, nz, tx, ty, tz, bx, by, bz, horizon_z)
        rx = -lx * tx - ly * bx + lz * nx  # the mirror direction, world space
        ry = -lx * ty - ly * by + lz * ny
        rz = -lx * tz - ly * bz + lz * nz
        v0, v1, v2 = corners[i, 0], corners[i, 1], corners[i, 2]
        w0, w1, w2 = bary[i, 0], bary[i, 1], bary[i, 2]
        ar = 0.0
        ag = 0.0
        ab = 0.0
        for blk in range(nblk):
            if rx * bdirs[blk, 0] + ry * bdirs[blk, 1] + rz * bdirs[blk, 2] < bcos[blk]:
                continue
            for pos in range(start[blk], start[blk + 1]):
                j = order[pos]
                dx, dy, dz = tdirs[j, 0], tdirs[j, 1], tdirs[j, 2]
                c = dx * rx + dy * ry + dz * rz
                if c <= cos_w:
                    continue
                iz = dx * nx + dy * ny + dz * nz
                if iz <= 0.0:
                    continue
                byte = j >> 3
                m = np.uint8(1 << (j & 7))
                vis = (w0 * min(bits[v0, byte] & m, 1) + w1 * min(bits[v1, byte] & m, 1)
                       + w2 * min(bits[v2, byte] & m, 1))
                if vis <= 0.0:
                    continue
                fr, fg, fb = _lookup_one(table, dx * tx + dy * ty + dz * tz, dx * bx + dy * by + dz * bz, iz,
                                         lx, ly, lz)
                w = vis * iz * tdw[j] * _weight(c, cos_w, cos_half)
                ar += w * radiance[j, 0] * fr
                ag += w * radiance[j, 1] * fg
                ab += w * radiance[j, 2] * fb
        out[i, 0] += ar
        out[i, 1] += ag
        out[i, 2] += ab


def shade_lobe(corners: np.ndarray, bary: np.ndarray, bits: np.ndarray, nrm: np.ndarray, tng: np.ndarray,
               wo: np.ndarray, radiance: np.ndarray, window: float, table: np.ndarray, out: np.ndarray) -> None:
    """Add the lobe's window to ``out (P, 3)`` (float64) at ``P`` points of one object (``--glossy lobe``).

    The object's transport holds the BRDF's tail ``(1 − w) f`` (:func:`lobe_weight`); the window adds the rest,
    ``Σ_ω w L V f cos θ dω``, texel by texel of the visibility bits' ``6 × c × c`` cube: ``radiance (6 c², 3)``
    the smooth rest of the light on it (the sharp lights have the whole BRDF already), ``f`` the tabulated BRDF
    ``table``, ``V`` from the bits ``(V, 6 c² / 8)`` (vertex-major, as stored) of the points' triangle ``corners
    (P, 3)`` with barycentric weights ``bary (P, 3)``; ``window`` in radians (:func:`lobe_window`).
    """
    if window <= 0.0 or out.shape[0] == 0:
        return
    vn = int(round(math.sqrt(bits.shape[1] * 8 / 6)))
    order, start, bdirs, brad, tdirs, tdw = lobe_blocks(vn)
    bcos = np.cos(np.minimum(window + brad, math.pi))
    _lobe(np.ascontiguousarray(corners, np.int64), np.ascontiguousarray(bary, np.float64),
          np.ascontiguousarray(bits, np.uint8), np.ascontiguousarray(nrm, np.float64),
          np.ascontiguousarray(tng, np.float64), np.ascontiguousarray(wo, np.float64), order, start, bdirs, bcos,
          tdirs, tdw, np.ascontiguousarray(radiance, np.float64), float(window),
          np.ascontiguousarray(table, np.float32), HORIZON_Z, out)
