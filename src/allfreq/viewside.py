"""The view side: what an object's relit ``t`` becomes at a surface point seen along ``ωo``.

At a point with shading frame ``(t, b, n)`` seen along ``ωo`` (unit, toward the viewer) the reflected radiance is

1. ``Σ_k G_k(ωo) t_k``: the view maps, looked up bilinearly in the concentric map of ``ωo`` in the local frame
   (a view below the horizon is projected onto it), against the point's ``t_k`` (:func:`shade`);
2. plus, for objects with sharp lights, ``Σ_j f(ωj, ωo) cos θj V_j P_j`` through the tabulated BRDF
   (:func:`allfreq.sharp.shade_sharp`, the visibility ``V_j`` interpolated from the vertices' bits or cast),
   and, for near-mirror objects of ``--glossy lobe``, the lobe's window about the mirror direction: GGX samples
   of the lobe reading the smooth light and the vertices' bits (:func:`shade_lobe`);
3. times the vertex colours' factors and the base-colour texture, plus the emission
   (:func:`allfreq.texture.apply`).

:func:`shade_points` is that sequence for one object's surface points; ``render.render_prt`` calls it per
sample, :meth:`allfreq.relight.PRTScene.vertex_colors` (:func:`shade_vertices`) per vertex for the benchmarks,
and the viewer's fragment shader (``viewer/static/shaders.js``, ``OBJECT_FS``) mirrors it step by step.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba as nb
import numpy as np

from . import texture as texture_mod
from ._resample import face_st
from .brdftable import _half_grid, _lookup_one, _trilinear_at, as_parts
from .sharp import anisotropic, local_view, shade_sharp, shade_sharp_anisotropic, shade_sharp_rough
from .sharp import orthonormal as _orthonormal
from .transport import _concentric

__all__ = ["shade", "shade_from_eye", "shade_points", "colour_ratio", "shade_vertices", "shade_lobe",
           "shade_lobe_texels", "lobe_window", "lobe_weight", "lobe_alpha", "Occluder", "HitWindows", "window_albedo",
           "bary16", "hit_lod", "occluder_cube", "HORIZON_Z", "diffuse_parts"]

#: Views below a point's horizon (silhouettes, interpolated normals) are projected to this height above it.
HORIZON_Z = 1e-3


@nb.njit(inline="always", cache=True, fastmath=True)
def _shade_one(i, t, nx, ny, nz, tx, ty, tz, bx, by, bz, ox, oy, oz, gmaps, beta, out):
    """``out[i] = Σ_p β_p Σ_k G_pk(ωo) t[i, k]`` for one point with orthonormal frame (t, b, n), unit view o,
    the view maps of the colour parts ``gmaps (P, K, R, R, 3)`` and the point's weights ``beta (P, 3)``."""
    kk, res = t.shape[1], gmaps.shape[2]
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
    for pp in range(gmaps.shape[0]):
        pr = 0.0
        pg = 0.0
        pb = 0.0
        for k in range(kk):
            gm = gmaps[pp, k]
            pr += (w00 * gm[y0, x0, 0] + w01 * gm[y0, x1, 0] + w10 * gm[y1, x0, 0] + w11 * gm[y1, x1, 0]) * t[i, k, 0]
            pg += (w00 * gm[y0, x0, 1] + w01 * gm[y0, x1, 1] + w10 * gm[y1, x0, 1] + w11 * gm[y1, x1, 1]) * t[i, k, 1]
            pb += (w00 * gm[y0, x0, 2] + w01 * gm[y0, x1, 2] + w10 * gm[y1, x0, 2] + w11 * gm[y1, x1, 2]) * t[i, k, 2]
        r += beta[pp, 0] * pr
        g += beta[pp, 1] * pg
        b += beta[pp, 2] * pb
    out[i, 0] = r
    out[i, 1] = g
    out[i, 2] = b


@nb.njit(parallel=True, cache=True, nogil=True, fastmath=True)
def _shade(t, nrm, tng, wo, gmaps, beta, out):
    step = 1 if beta.shape[0] > 1 else 0  # one row of weights a point, or one for all
    for i in nb.prange(out.shape[0]):
        nx, ny, nz, tx, ty, tz, bx, by, bz = _orthonormal(nrm[i, 0], nrm[i, 1], nrm[i, 2], tng[i, 0], tng[i, 1],
                                                          tng[i, 2])
        _shade_one(i, t, nx, ny, nz, tx, ty, tz, bx, by, bz, wo[i, 0], wo[i, 1], wo[i, 2], gmaps,
                   beta[i * step], out)


def _maps_and_weights(gmaps: np.ndarray, beta: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """View maps ``(K, R, R, 3)`` or a colour parts' ``(P, K, R, R, 3)`` as ``(P, K, R, R, 3)`` float32, and the
    weights as ``(n, P, 3)`` float64 (``(1, 1, 3)`` ones without parts)."""
    g = np.asarray(gmaps, dtype=np.float32)
    g = np.ascontiguousarray(g[None] if g.ndim == 4 else g)
    b = np.ones((1, g.shape[0], 3)) if beta is None else np.ascontiguousarray(beta, dtype=np.float64)
    return g, b


def shade(t, nrm, tng, wo, gmaps, out, beta=None) -> None:
    """``out[i] = Σ_k G_k(ωo_i in the frame (tng_i, nrm_i)) t[i, k]`` for ``i`` in ``range(len(out))``.

    ``t (P, K, 3)``, ``nrm, tng, wo (P, 3)`` world space (``wo`` unit, toward the viewer), ``gmaps (K', R, R, 3)``
    (``K' >= K``). With a material's colour parts (:mod:`allfreq.brdf.parts`), ``gmaps (Q, K', R, R, 3)`` and the
    points' weights ``beta (P, Q, 3)``: ``out[i] = Σ_q β_iq Σ_k G_qk t[i, k]``. Normals and tangents are
    re-orthonormalised (they may come from interpolation).
    """
    g, b = _maps_and_weights(gmaps, beta)
    _shade(t, nrm, tng, wo, g, b, out)


@nb.njit(parallel=True, cache=True, nogil=True, fastmath=True)
def _shade_from_eye(t, pos, frames, eye, gmaps, beta, out):
    ex, ey, ez = eye[0], eye[1], eye[2]
    step = 1 if beta.shape[0] > 1 else 0  # one row of weights a point, or one for all
    for i in nb.prange(out.shape[0]):
        ox, oy, oz = ex - pos[i, 0], ey - pos[i, 1], ez - pos[i, 2]
        inv = 1.0 / math.sqrt(ox * ox + oy * oy + oz * oz + 1e-30)
        f = frames[i]
        _shade_one(i, t, f[0], f[1], f[2], f[3], f[4], f[5], f[6], f[7], f[8], ox * inv, oy * inv, oz * inv,
                   gmaps, beta[i * step], out)


def shade_from_eye(t, pos, frames, eye, gmaps, out, beta=None) -> None:
    """As :func:`shade` for vertices, each seen from the point ``eye``; ``frames (P, 9)`` holds the orthonormal
    (n, t, b) of every vertex (precomputed once: the vertex frames of a .prt are already orthonormal)."""
    g, b = _maps_and_weights(gmaps, beta)
    _shade_from_eye(t, pos, frames, eye, g, b, out)


def shade_points(obj, t: np.ndarray, nrm: np.ndarray, tng: np.ndarray, wo: np.ndarray, gmap: np.ndarray,
                 out: np.ndarray, vis: np.ndarray | None = None, transfer=None, surface=None,
                 factors: np.ndarray | None = None, lobe=None, lobe_samples: int | None = None,
                 tail_frame: tuple | None = None, occlusion: np.ndarray | None = None) -> None:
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
        ``(corners (P, 3), bary (P, 3), window[, occluder])``: the lobe's window (:func:`shade_lobe`) with the
        points' triangle corners (object-local vertex indices) and barycentric weights, and the object's
        occluders' radiance (the window's bounce; ``Transfer.occluder``).
    lobe_samples : int, optional
        The window's samples per point (default :data:`LOBE_SAMPLES`; a refined pixel's extra samples take
        :data:`LOBE_REFINED_SAMPLES`).
    tail_frame : (nrm, tng, wo, diffuse (P, 3), glossy (P,)), optional
        Where a normal map perturbs the per-pixel terms' frame: the frames and views the tail's view maps are
        read in (:func:`allfreq.normalmap.equivalent_view`) and what its diffuse-like and glossy parts are
        multiplied by (:func:`allfreq.normalmap.tail_scales`, :func:`diffuse_parts`).
    occlusion : (P,), optional
        glTF's occlusion at the points (:func:`allfreq.texture.occlusion`): it multiplies the environment's light
        (the transport's tail and the window, with the window's bounce), not the sharp lights.
    """
    parts = obj.parts
    if occlusion is not None:
        t = np.asarray(t) * np.asarray(occlusion, dtype=np.float32)[:, None, None]
    if tail_frame is None:
        tail_frame = (nrm, tng, wo, None, None)
    if parts is not None:
        _shade_parts(obj, parts, t, nrm, tng, wo, out, vis, transfer, surface, factors, lobe, lobe_samples,
                     tail_frame, occlusion)
        return
    tn, tt, tw, dif, glo = tail_frame
    t = np.ascontiguousarray(t, dtype=np.float32)
    if dif is not None:
        t = t * (dif[:, None, :] if diffuse_parts(obj)[0] else glo[:, None, None]).astype(np.float32)
    shade(t, tn, tt, np.ascontiguousarray(tw), gmap, out)
    if vis is not None:
        _sharp_lights(obj, vis, nrm, tng, wo, transfer, out)
    if lobe is not None:
        _add_window(out, occlusion, lobe, obj.visibility, nrm, tng, wo, transfer.smooth, obj.brdf_table,
                    lobe_samples)
    if factors is not None:
        out *= factors
    if surface is None or not obj.textures:
        return
    base = texture_mod.first(obj.textures, "base_color")
    if base is not None and texture_mod.first(obj.textures, "emission") is None:
        surface.modulate(base, out)  # texture.apply's base-colour step, fused with the coordinates
    else:
        texture_mod.apply(obj.textures, out, *surface.coordinates())


def _add_window(out, occlusion, lobe, bits, nrm, tng, wo, smooth, tables, lobe_samples, **kw) -> None:
    """Add the lobe's window (:func:`shade_lobe`, ``lobe`` as :func:`shade_points` takes it) to ``out``, times
    glTF's ``occlusion (P,)`` where there is one (the window's light is the environment's too)."""
    corners, bary, window, *occ = lobe
    target = out if occlusion is None else np.zeros_like(out)
    shade_lobe(corners, bary, bits, nrm, tng, wo, smooth, window, tables, target, lobe_samples or LOBE_SAMPLES,
               occluder=occ[0] if occ else None, **kw)
    if occlusion is not None:
        out += np.asarray(occlusion)[:, None] * target


def colour_ratio(obj, count: int, surface=None, factors: np.ndarray | None = None) -> np.ndarray:
    """``r (P, 3)``: how a textured object's colour at ``count`` surface points differs from its material's own
    (:class:`allfreq.brdf.parts.ColourParts`: the point's colour is ``colour ⊙ r``): the vertex colours'
    interpolated ``factors`` times the base-colour texture's texel / mean (``ratio`` textures) at the
    ``surface``'s points (ones where neither is)."""
    r = np.ones((count, 3))
    if factors is not None:
        r *= factors
    base = texture_mod.first(obj.textures, "base_color")
    if surface is not None and base is not None:
        surface.modulate(base, r)
    return r


def _sharp_lights(obj, vis, nrm, tng, wo, transfer, out) -> None:
    """Step 2's sharp lights of an object without colour parts: through its tabulated BRDF, or, for an anisotropic
    ``roughconductor`` (whose table is only its isotropic stand-in), through the model itself."""
    mat = material(obj)
    if anisotropic(mat):
        shade_sharp_anisotropic(vis, nrm, tng, wo, transfer.light_dirs, transfer.light_power, mat, out, HORIZON_Z)
    else:
        shade_sharp(vis, nrm, tng, wo, transfer.light_dirs, transfer.light_power, obj.brdf_table, out, HORIZON_Z)


def blend_weight(obj, surface=None) -> np.ndarray | None:
    """A ``blendbsdf``'s weight (or glTF's metallic) at the ``surface``'s points from its texture (the luminance of
    the texel, clipped to [0, 1], as Mitsuba reads it: :func:`allfreq.texture.mix_texture`), or None (the
    material's own)."""
    tex = texture_mod.mix_texture(obj.textures)
    if tex is None or surface is None:
        return None
    return np.clip(texture_mod.luminance(tex.sample(*surface.coordinates())), 0.0, 1.0)


def roughness_at(obj, surface=None) -> np.ndarray | None:
    """glTF's roughness at the ``surface``'s points from its roughness texture, or None (the material's own)."""
    tex = texture_mod.first(obj.textures, "roughness")
    if tex is None or surface is None:
        return None
    return np.clip(texture_mod.luminance(tex.sample(*surface.coordinates())), 0.0, 1.0)


def material(obj):
    """The object's material as a BRDF (:func:`allfreq.brdf.load_dict` of its ``meta["material"]``), made once."""
    got = obj.__dict__.get("_material")
    if got is None:
        from . import brdf as brdf_mod

        got = obj.__dict__["_material"] = brdf_mod.load_dict(obj.meta["material"])
    return got


def diffuse_parts(obj) -> np.ndarray:
    """``(P,)`` bool: which of an object's colour parts (or, without parts, its material: ``(1,)``) are
    diffuse-like, from their view maps: the terms past the first hold under
    :data:`allfreq.normalmap.DIFFUSE_RANK` of their energy and the first varies over the view hemisphere by under
    :data:`allfreq.normalmap.DIFFUSE_FLATNESS` (std / mean of its luminance). Cached on the object."""
    from .normalmap import DIFFUSE_FLATNESS, DIFFUSE_RANK

    got = obj.__dict__.get("_diffuse_parts")
    if got is None:
        fac = obj.factorization
        maps = fac.part_view_maps if fac.part_view_maps is not None and obj.parts is not None \
            and obj.parts.tail == "split" else fac.view_maps[None]
        lum = np.asarray(maps, dtype=np.float64) @ texture_mod.LUMINANCE  # (P, K, R, R)
        got = np.zeros(lum.shape[0], dtype=bool)
        for p, g in enumerate(lum):
            total = float(np.sum(g * g))
            first = g[0]
            mean = abs(float(first.mean()))
            got[p] = total > 0 and float(np.sum(g[1:] ** 2)) / total < DIFFUSE_RANK and mean > 0 \
                and float(first.std()) / mean < DIFFUSE_FLATNESS
        obj.__dict__["_diffuse_parts"] = got
    return got


def _shade_parts(obj, parts, t, nrm, tng, wo, out, vis, transfer, surface, factors, lobe, lobe_samples,
                 tail_frame, occlusion=None) -> None:
    """:func:`shade_points` for an object with colour parts: each point's weights ``β(colour ⊙ r)``
    (:func:`colour_ratio`) sum the parts' view maps (tail ``split``; ``ratio``: the material's own view maps times
    ``r``) and their tabulated BRDFs in the sharp lights and the window; the emission is added after."""
    r = colour_ratio(obj, out.shape[0], surface, factors)
    mix, rough = blend_weight(obj, surface), roughness_at(obj, surface)
    beta = parts.at(r, mix, rough)
    tt = np.ascontiguousarray(t, dtype=np.float32)
    k = tt.shape[1]
    fn, ft, fw, dif, glo = tail_frame
    if parts.tail == "split":
        tail_beta = beta
        if dif is not None:  # a normal map: each part's tail scaled as it is diffuse-like or glossy
            tail_beta = beta * np.where(diffuse_parts(obj)[None, :, None], dif[:, None, :], glo[:, None, None])
        shade(tt, fn, ft, np.ascontiguousarray(fw), obj.factorization.part_view_maps[:, :k], out, tail_beta)
    else:
        rr = r if dif is None else r * (dif if diffuse_parts(obj)[0] else glo[:, None])
        shade(tt, fn, ft, np.ascontiguousarray(fw), obj.factorization.view_maps[None, :k], out, rr[:, None, :])
    tables = obj.part_tables if obj.part_tables is not None else obj.brdf_table
    if vis is not None and parts.roughens:  # a roughness per pixel: the model itself at every pixel
        n = out.shape[0]
        shade_sharp_rough(material(obj), vis, nrm, tng, wo, transfer.light_dirs, transfer.light_power,
                          parts.colour[None] * r, np.full(n, parts.mix) if mix is None else mix,
                          np.full(n, parts.rough) if rough is None else rough, out, HORIZON_Z)
    elif vis is not None:
        shade_sharp(vis, nrm, tng, wo, transfer.light_dirs, transfer.light_power, tables, out, HORIZON_Z, beta)
    if lobe is not None:
        _add_window(out, occlusion, lobe, obj.visibility, nrm, tng, wo, transfer.smooth, tables, lobe_samples,
                    alpha=lobe_alpha(obj.brdf_table), beta=beta)
    if surface is not None and texture_mod.first(obj.textures, "emission") is not None:
        out += texture_mod.emission(obj.textures, *surface.coordinates())


def shade_vertices(obj, t: np.ndarray, pos: np.ndarray, nrm: np.ndarray, tng: np.ndarray, frames: np.ndarray,
                   eye: np.ndarray, gmap: np.ndarray, out: np.ndarray, vis: np.ndarray | None = None,
                   transfer=None, window: float = 0.0, occluder: Occluder | None = None) -> None:
    """Steps 1 and 2 at an object's vertices ``pos (V, 3)``, each seen from the point ``eye``; ``frames (V, 9)``
    their orthonormal (n, t, b); ``window`` the object's lobe window (0: none) and ``occluder`` its bounce
    (:func:`shade_lobe`). Into ``out (V, 3)`` float32."""
    shade_from_eye(t, pos, frames, eye, gmap, out)
    if vis is not None:
        wo = eye[None, :] - pos
        wo /= np.linalg.norm(wo, axis=1, keepdims=True)
        add = np.zeros((pos.shape[0], 3))
        _sharp_lights(obj, vis, nrm, tng, wo, transfer, add)
        if window > 0 and transfer.smooth is not None:
            own = np.arange(pos.shape[0])
            shade_lobe(np.stack([own] * 3, axis=1), np.array([[1.0, 0.0, 0.0]]).repeat(own.size, 0),
                       obj.visibility, nrm, tng, wo, transfer.smooth, window, obj.brdf_table, add,
                       occluder=occluder)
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


def _lobe_profile(table: np.ndarray) -> tuple[np.ndarray, int]:
    """The tabulated lobe's luminance along θh at ``θd = 0``, less its floor up to 3/4 of the θh range (a diffuse
    base: the lobe alone), and its specular peak's row (``f`` grows again toward grazing θh); peak -1 where the
    table is empty or black."""
    lum = np.asarray(table[:, 0, 0, :], dtype=np.float64) @ np.array([0.2126, 0.7152, 0.0722])
    nh = lum.shape[0]
    if nh < 2 or lum.max() <= 0:
        return lum, -1
    peak = int(np.argmax(lum[: max(2, nh // 2)]))
    return lum - lum[peak: max(peak + 2, 3 * nh // 4)].min(), peak


def lobe_window(table: np.ndarray, limit_degrees: float = LOBE_LIMIT_DEGREES) -> float:
    """The window's half-angle (radians) about the mirror direction for a tabulated BRDF
    (:mod:`allfreq.brdftable`): twice the half-vector angle where ``f`` at ``θd = 0`` (less its floor up to 3/4
    of the θh range: a diffuse base) first falls below :data:`LOBE_FRACTION` of its peak, at most
    :data:`LOBE_MAX_DEGREES`; 0 (no window) where that is wider than ``limit_degrees`` (``--lobe-limit``)."""
    lum, peak = _lobe_profile(table)
    nh = lum.shape[0]
    if peak < 0:
        return 0.0
    below = np.flatnonzero(lum[peak:] < LOBE_FRACTION * lum[peak])
    if below.size == 0:
        return 0.0
    window = 2.0 * ((peak + int(below[0])) / (nh - 1)) ** 2 * (math.pi / 2)  # the table's √ map of θh
    if math.degrees(window) > limit_degrees:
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
          beta, horizon_z, out):
    """``out[i] += Σ_ω w(ω) L(ω) V(ω) f(ω, ωo) cos θ dω`` over the texels ``ω`` of the window about the mirror
    direction of ``ωo``, ``V`` interpolated from the corners' visibility bits."""
    cos_w = math.cos(window)
    cos_half = math.cos(0.5 * window)
    nblk = bdirs.shape[0]
    step = 1 if beta.shape[0] > 1 else 0  # one row of weights a point, or one for all
    for i in nb.prange(out.shape[0]):
        bi = beta[i * step]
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
                fr, fg, fb = _lookup_one(table, bi, dx * tx + dy * ty + dz * tz, dx * bx + dy * by + dz * bz, iz,
                                         lx, ly, lz)
                w = vis * iz * tdw[j] * _weight(c, cos_w, cos_half)
                ar += w * radiance[j, 0] * fr
                ag += w * radiance[j, 1] * fg
                ab += w * radiance[j, 2] * fb
        out[i, 0] += ar
        out[i, 1] += ag
        out[i, 2] += ab


def shade_lobe_texels(corners: np.ndarray, bary: np.ndarray, bits: np.ndarray, nrm: np.ndarray, tng: np.ndarray,
                      wo: np.ndarray, radiance: np.ndarray, window: float, table: np.ndarray, out: np.ndarray,
                      beta: np.ndarray | None = None) -> None:
    """The brute-force reference of :func:`shade_lobe`: the window texel by texel (``--glossy lobe`` until
    2026-12-20; 4–7× :func:`shade_lobe`'s time at GGX α 0.1–0.2, docs/glossy.md).

    The object's transport holds the BRDF's tail ``(1 − w) f`` (:func:`lobe_weight`); the window adds the rest,
    ``Σ_ω w L V f cos θ dω``, texel by texel of the visibility bits' ``6 × c × c`` cube: ``radiance (6 c², 3)``
    the smooth rest of the light on it (the sharp lights have the whole BRDF already), ``f`` the tabulated BRDF
    ``table``, ``V`` from the bits ``(V, 6 c² / 8)`` (vertex-major, as stored) of the points' triangle ``corners
    (P, 3)`` with barycentric weights ``bary (P, 3)``; ``window`` in radians (:func:`lobe_window`).
    """
    if window <= 0.0 or out.shape[0] == 0:
        return
    vn = int(round(math.sqrt(bits.shape[1] * 8 / 6)))
    tables = as_parts(table)
    b = np.ones((1, tables.shape[0], 3)) if beta is None else np.ascontiguousarray(beta, np.float64)
    order, start, bdirs, brad, tdirs, tdw = lobe_blocks(vn)
    bcos = np.cos(np.minimum(window + brad, math.pi))
    _lobe(np.ascontiguousarray(corners, np.int64), np.ascontiguousarray(bary, np.float64),
          np.ascontiguousarray(bits, np.uint8), np.ascontiguousarray(nrm, np.float64),
          np.ascontiguousarray(tng, np.float64), np.ascontiguousarray(wo, np.float64), order, start, bdirs, bcos,
          tdirs, tdw, np.ascontiguousarray(radiance, np.float64), float(window), tables, b, HORIZON_Z, out)


# ------------------------------------------------------------------------- the window, importance sampled
#: Samples of the window per shaded point (:func:`shade_lobe`): GGX half vectors of the lobe's own roughness
#: (:func:`lobe_alpha`). Measured on the horizon scene at 128 × 128 against Mitsuba (docs/glossy.md): α = 0.1
#: 8 samples 2.9%, 16 2.4%, 32 3.0% (the texel sum 2.0%); α = 0.2 8 samples 4.4%, 16 3.0%, 32 2.6% (2.4%);
#: 16 cost 1.4–1.6× the render without the window, the texel sum 7–11×.
LOBE_SAMPLES = 16
#: Samples of the window per shaded point at the sub-pixel samples ``render`` adds where it refines a pixel (the
#: 12 of 16 beyond a pixel's 4 base samples, :func:`allfreq.render.supersample`): a refined pixel then averages
#: 4 × 16 + 12 × 8 window samples instead of 16 × 16. Measured 2026-12-23, the horizon scene at 128 × 128 against
#: Mitsuba (8192 spp), with the half-vector lookup: α = 0.1 2.40% → 3.17% (4 a refined point: 4.2%), α = 0.2
#: 3.00% → 3.82%; the frame over the frame with the tail's terms alone 1.66–1.72× → 1.37–1.48× (best of 3–9
#: frames; ``allfreq bench glossy``'s median of back-to-back pairs: 1.40× / 1.41×).
LOBE_REFINED_SAMPLES = 8
#: Face size of the coarse cube of the occluders' radiance the window meets where its bits say blocked (the
#: bounce inside the window, :meth:`allfreq.relight.PRTScene.occluders`): one ray per texel and vertex, where a
#: file's near-mirrors fit :data:`OCCLUDER_TABLE_BYTES` (:func:`occluder_cube`). A hit takes the normal of the
#: triangle the nearest texels' rays met, so the finer the cube, the sharper a hit's own glint of the sun (the
#: double reflection a mirror that sees itself shows). Issue 42's GGX torus on a floor under the horizon map,
#: against Mitsuba ``path`` max_depth 3 at 8192 spp (2026-12-25): α 0.1 8.1% at 8, **4.7% at 12**, 4.3% at 16;
#: α 0.2 5.4 / 4.6 / 4.5%; the study's knot at α 0.1 3.9 / 3.8 / 3.6%. 8 bytes a texel: 3.1, 6.9 and 12.3 KB a
#: vertex of a near-mirror; the first light change of the 14,400-vertex torus 1.1, 2.4 and 4.0 s; later ones
#: the same (3.4 ms). 12: most of 16's gain at 56% of its bytes.
OCCLUDER_CUBE = 12
#: The bytes of a file's occluder tables (8 a texel and near-mirror vertex) above which :func:`occluder_cube`
#: makes the cube coarser: 12 up to 233,000 near-mirror vertices, 8 up to 524,000 (1.5 GiB).
OCCLUDER_TABLE_BYTES = 3 << 29
#: The coarsest occluder cube :func:`occluder_cube` falls back to.
OCCLUDER_CUBE_MIN = 4


def occluder_cube(vertices: int, budget: int | None = None, least: int | None = None) -> int:
    """The occluder cube's face size for a file's ``vertices`` near-mirror vertices: :data:`OCCLUDER_CUBE`, or
    the largest even size below it whose tables (``vertices · 6 n² · 8`` bytes) fit ``budget`` (default
    :data:`OCCLUDER_TABLE_BYTES`; the page's: :data:`allfreq.viewer.server.PAGE_OCCLUDER_BYTES`), not below
    ``least`` (default :data:`OCCLUDER_CUBE_MIN`)."""
    cap = OCCLUDER_TABLE_BYTES if budget is None else int(budget)
    low = OCCLUDER_CUBE_MIN if least is None else int(least)
    n = OCCLUDER_CUBE
    while n > low and int(vertices) * 6 * n * n * 8 > cap:
        n -= 2
    return max(n, min(OCCLUDER_CUBE, low))


def bary16(u: np.ndarray) -> np.ndarray:
    """Barycentric coordinates in ``[0, 1]`` as :class:`Occluder` stores them: uint16 of ``u · 65535``."""
    return np.round(np.clip(np.asarray(u, np.float64), 0.0, 1.0) * 65535.0).astype(np.uint16)


class Occluder(NamedTuple):
    """What a lobe window meets where its bits say blocked (the bounce inside the window,
    :meth:`allfreq.relight.PRTScene.occluders`): each vertex's ray along each texel centre of a ``6 × o × o``
    cube (:data:`OCCLUDER_CUBE`) hit triangle ``tri (V_i, 6 o²)`` int32 (-1: none, or below the horizon) at
    barycentrics ``u, v (V_i, 6 o²)`` uint16 (:func:`bary16`: 8 bytes a texel with the triangle), of ``faces
    (F, 3)`` (the scene's); ``radiance (V, 3)`` float32 is
    the light's: the outgoing radiance of the scene's vertices (those of hit triangles; 0 elsewhere). The rays
    are the file's; only ``radiance`` changes with the light, and the window interpolates it at the hits."""

    tri: np.ndarray
    u: np.ndarray
    v: np.ndarray
    faces: np.ndarray
    radiance: np.ndarray
    #: The hits' own windows (issue 42: a near-mirror that sees itself), None where no hit has one
    #: (:class:`HitWindows`)
    windows: HitWindows | None = None
    #: The light's sharp lights as those hits see them: ``(vis (R, J) float32, directions (J, 3), power (J, 3))``,
    #: ``vis`` each light's visibility at the sharp objects' vertices (``Transfer.vis_all``, rows
    #: :attr:`HitWindows.vis_row`); None: none
    sharp: tuple | None = None


class HitWindows(NamedTuple):
    """What a window sample meets where it hits a near-mirror (one with a lobe window of its own): besides the
    hit's ``radiance`` along its normal (its tail and sharp lights), its window toward the sample, seen from
    where the sample started. One level deep, as Mitsuba's ``path`` at ``max_depth`` 3: the hit's window is
    ``ρ_w(cos θ) V(r) L(r)``, ``r`` the sample's reversed direction mirrored about the hit's normal, ``L`` the
    smooth rest of the light on the bits' cube filtered to the hit's lobe (``lod``), ``V`` the hit vertex's own
    visibility bits (blocked: black), and ``ρ_w`` the share of the BRDF its window holds (:func:`window_albedo`);
    and its sharp lights through its full BRDF toward the sample (:attr:`Occluder.sharp`).

    ``row (V,)`` int32: each scene vertex's row in ``bits (W, 6 c² / 8)`` uint8 (its vertex-major visibility
    bits), -1 for the vertices of objects without a window; ``slot (W,)`` int32 the row's object in ``albedo
    (S, WINDOW_ALBEDO_BINS, 3)`` float32 (by ``cos θ`` from 0 to 1) and ``lod (S,)`` float64 (the mip level of
    the hit's lobe); ``normals (V, 3)`` float32 the scene's."""

    row: np.ndarray
    slot: np.ndarray
    bits: np.ndarray
    normals: np.ndarray
    albedo: np.ndarray
    lod: np.ndarray
    #: ``(V, 3)`` float32 the scene's tangents, ``tables (S, 1, N_HALF, N_DIFF, N_PHI, 3)`` float32 each slot's
    #: tabulated BRDF, and ``vis_row (W,)`` int32 each row's vertex among the sharp lights' visibility rows: a
    #: hit's sharp lights are its full BRDF toward the sample (a near-mirror's glint of the sun), not along its
    #: normal
    tangents: np.ndarray | None = None
    tables: np.ndarray | None = None
    vis_row: np.ndarray | None = None


#: Bins of :func:`window_albedo` over ``cos θ`` in ``[0, 1]`` (linear between their centres).
WINDOW_ALBEDO_BINS = 32
#: GGX samples a bin of :func:`window_albedo` averages (the estimate's noise: under 1%).
WINDOW_ALBEDO_SAMPLES = 4096


def window_albedo(table: np.ndarray, window: float, bins: int = WINDOW_ALBEDO_BINS,
                  samples: int = WINDOW_ALBEDO_SAMPLES) -> np.ndarray:
    """``ρ_w(cos θo) = ∫ w(ωi) f(ωi, ωo) cos θi dωi``, ``(bins, 3)``: what a material's lobe window (``window``
    radians, :func:`lobe_weight` ``w``) reflects of a uniform unit light, at ``bins`` view angles (bin centres of
    ``cos θo``), by :func:`shade_lobe` itself with every direction visible."""
    cos = (np.arange(bins) + 0.5) / bins
    sin = np.sqrt(1.0 - cos * cos)
    n = 8
    bits = np.full((1, max(1, 6 * n * n // 8)), 0xFF, np.uint8)
    nrm = np.tile([0.0, 0.0, 1.0], (bins, 1))
    tng = np.tile([1.0, 0.0, 0.0], (bins, 1))
    wo = np.stack([sin, np.zeros(bins), cos], axis=1)
    out = np.zeros((bins, 3))
    shade_lobe(np.zeros((bins, 3), np.int64), np.tile([1.0, 0.0, 0.0], (bins, 1)), bits, nrm, tng, wo,
               np.ones((6 * n * n, 3), np.float32), window, table, out, samples=samples, lod_bias=0.0)
    return out.astype(np.float32)


def hit_lod(alpha: float, vis_cube: int) -> float:
    """The mip level (of the bits' ``6 × c × c`` cube) of a reflection off a GGX lobe of roughness ``alpha``:
    where a texel spans the lobe's width in directions, about ``2 α`` radians."""
    texel = 0.5 * math.pi / vis_cube
    levels = int(round(math.log2(vis_cube))) + 1
    return float(np.clip(math.log2(max(2.0 * alpha / texel, 1.0)), 0.0, levels - 1.0))


#: Mip levels relative to a sample's share of the lobe (filtered importance sampling, Křivánek and Colbert 2008;
#: they add +1): measured at 16 samples, α = 0.1: +1 12.2%, 0 5.5%, −1 3.8%, −2 2.4%: every shaded point turns
#: the sample set by its own offset, so the render's samples per pixel average the pattern out, and blurring the
#: light as well only smears the horizon.
LOBE_LOD_BIAS = -2.0
#: Each point's offset of the sample set (the R2 sequence's constants, Roberts 2018: 1/φ₂, 1/φ₂²).
_R2 = (0.7548776662466927, 0.5698402909980532)


def lobe_alpha(table: np.ndarray) -> float:
    """The GGX roughness of a tabulated lobe (:mod:`allfreq.brdftable`), to sample it by: from the half-vector
    angle at which ``f`` at ``θd = 0`` (less its diffuse floor, as :func:`lobe_window`) falls to half its peak,
    where GGX's ``D(θh) / D(0) = 1/2`` gives ``α² = tan²θh / (√2 − 1 + √2 tan²θh)`` (0.100 for GGX α = 0.1,
    0.201 for 0.2)."""
    lum, peak = _lobe_profile(table)
    nh = lum.shape[0]
    below = np.flatnonzero(lum[peak:] < 0.5 * lum[peak]) if peak >= 0 and lum[peak] > 0 else np.empty(0)
    if below.size == 0:
        return 0.3
    i = peak + int(below[0])  # the crossing, linear between table rows i - 1 and i (θh on the table's √ map)
    x = float(i) if i == peak else (i - 1) + (lum[i - 1] - 0.5 * lum[peak]) / max(lum[i - 1] - lum[i], 1e-30)
    t2 = math.tan((x / (nh - 1)) ** 2 * (math.pi / 2)) ** 2
    return float(np.clip(math.sqrt(t2 / (math.sqrt(2.0) - 1.0 + math.sqrt(2.0) * t2)), 0.01, 1.0))


def hammersley(n: int) -> np.ndarray:
    """``(n, 2)`` points ``((i + ½) / n, radical inverse of i in base 2)`` in ``[0, 1)²``."""
    out = np.empty((n, 2))
    for i in range(n):
        r, f, k = 0.0, 0.5, i
        while k:
            r += f * (k & 1)
            k >>= 1
            f *= 0.5
        out[i] = ((i + 0.5) / n, r)
    return out


def mip_cube(cube: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The mip pyramid of a ``6 × n × n`` cube ``(6 n², 3)`` (``n`` a power of two): the levels' texels, flat,
    level by level, ``(Σ 6 n_l², 3)`` float64 (each level the mean of 2 × 2 texels of the one above), and the
    levels' offsets ``(L + 1,)``."""
    c = np.asarray(cube, dtype=np.float64)
    n = int(round(math.sqrt(c.shape[0] / 6)))
    c = c.reshape(6, n, n, 3)
    levels, start = [c.reshape(-1, 3)], [0]
    while n > 1 and n % 2 == 0:
        n //= 2
        c = c.reshape(6, n, 2, n, 2, 3).mean(axis=(2, 4))
        start.append(start[-1] + levels[-1].shape[0])
        levels.append(c.reshape(-1, 3))
    start.append(start[-1] + levels[-1].shape[0])
    return np.ascontiguousarray(np.concatenate(levels)), np.array(start, np.int64)


@nb.njit(inline="always", cache=True, fastmath=True)
def _face_bilinear(x, y, z, n):
    """Bilinear taps of direction ``(x, y, z)`` within its face of a ``6 × n × n`` cube, clamped at the face's
    edges (as :func:`allfreq.sharp._taps`): ``(base, x0, y0, x1, y1, wx, wy)``, flat index ``base + y n + x``."""
    f, s, t = face_st(x, y, z)
    return _st_bilinear(f, s, t, n)


@nb.njit(inline="always", cache=True, fastmath=True)
def _st_bilinear(f, s, t, n):
    """:func:`_face_bilinear` from the direction's face ``f`` and ``(s, t)`` (:func:`allfreq._resample.face_st`)."""
    fx = min(max(s * n - 0.5, 0.0), n - 1.0)
    fy = min(max(t * n - 0.5, 0.0), n - 1.0)
    x0 = min(int(fx), n - 1)
    y0 = min(int(fy), n - 1)
    return f * n * n, x0, y0, min(x0 + 1, n - 1), min(y0 + 1, n - 1), fx - x0, fy - y0


@nb.njit(inline="always", cache=True, fastmath=True)
def _vertex_bilinear(bits, v, j0, j1, dx, wx, wy):
    """Vertex ``v``'s bits at texels ``j0, j0 + dx`` (row y0) and ``j1, j1 + dx`` (row y1), bilinear. Each row's
    pair is read from the 16 bits of its byte and the next (the last byte of a row alone: ``dx`` is 0 there, at
    the face's edge), without branches: a texel pair shares a byte 7 times in 8, and the test cost more than the
    second read (the window's kernel −3%)."""
    last = bits.shape[1] - 1
    b0 = j0 >> 3
    b1 = j1 >> 3
    a = np.int32(bits[v, b0]) | (np.int32(bits[v, min(b0 + 1, last)]) << 8)
    c = np.int32(bits[v, b1]) | (np.int32(bits[v, min(b1 + 1, last)]) << 8)
    s0 = j0 & 7
    s1 = j1 & 7
    r0 = (1.0 - wx) * ((a >> s0) & 1) + wx * ((a >> (s0 + dx)) & 1)
    r1 = (1.0 - wx) * ((c >> s1) & 1) + wx * ((c >> (s1 + dx)) & 1)
    return (1.0 - wy) * r0 + wy * r1


@nb.njit(inline="always", cache=True, fastmath=True)
def _mip_trilinear(mip, start, lod, vn, f, s, t):
    """:func:`_mip_bilinear` at a fractional level ``lod`` (in ``[0, levels − 1]``), linear between two levels."""
    nlev = start.shape[0] - 1
    l0 = min(int(lod), nlev - 1)
    fl = lod - l0
    r, g, b = _mip_bilinear(mip, start, l0, vn, f, s, t)
    if fl > 0.0:
        ur, ug, ub = _mip_bilinear(mip, start, min(l0 + 1, nlev - 1), vn, f, s, t)
        r += fl * (ur - r)
        g += fl * (ug - g)
        b += fl * (ub - b)
    return r, g, b


@nb.njit(inline="always", cache=True, fastmath=True)
def _mip_bilinear(mip, start, lev, vn, f, s, t):
    """Level ``lev`` of :func:`mip_cube`'s pyramid, bilinear at face ``f``, ``(s, t)`` of a direction: RGB."""
    n = vn >> lev
    base, x0, y0, x1, y1, wx, wy = _st_bilinear(f, s, t, n)
    base += start[lev]
    a, b, c, d = base + y0 * n + x0, base + y0 * n + x1, base + y1 * n + x0, base + y1 * n + x1
    w00, w01, w10, w11 = (1.0 - wx) * (1.0 - wy), wx * (1.0 - wy), (1.0 - wx) * wy, wx * wy
    return (w00 * mip[a, 0] + w01 * mip[b, 0] + w10 * mip[c, 0] + w11 * mip[d, 0],
            w00 * mip[a, 1] + w01 * mip[b, 1] + w10 * mip[c, 1] + w11 * mip[d, 1],
            w00 * mip[a, 2] + w01 * mip[b, 2] + w10 * mip[c, 2] + w11 * mip[d, 2])


@nb.njit(inline="always", cache=True, fastmath=True)
def _occluder(otri, ou, ov, ofaces, orad, on, v0, v1, v2, w0, w1, w2, f, s, t, wrow, wnrm):
    """The occluders' radiance along a direction (face ``f`` at ``(s, t)``, :class:`Occluder`): bilinear on the
    coarse cube over the texels whose rays hit, interpolated over the corners; each hit's radiance interpolated
    over its triangle. Returns it (RGB), and of the hits on near-mirrors (:class:`HitWindows`; ``wrow`` empty:
    none) their share of the weight, their normal (weighted, not unit) and the likeliest one's triangle and
    barycentrics, for :func:`_hit_window`."""
    base, x0, y0, x1, y1, wx, wy = _st_bilinear(f, s, t, on)
    r = 0.0
    g = 0.0
    b = 0.0
    a = 0.0
    aw = 0.0  # the weight of hits on a near-mirror, their normal and the likeliest one
    mx = 0.0
    my = 0.0
    mz = 0.0
    best = 0.0
    bf = -1
    bb0 = 0.0
    bb1 = 0.0
    bb2 = 0.0
    windows = wrow.shape[0] > 0
    for c in range(4):
        j = base + (y0 if c < 2 else y1) * on + (x0 if c % 2 == 0 else x1)
        wt = (1.0 - wx if c % 2 == 0 else wx) * (1.0 - wy if c < 2 else wy)
        for v, wv in ((v0, w0), (v1, w1), (v2, w2)):
            h = otri[v, j]
            q = wt * wv
            if h < 0 or q <= 0.0:
                continue
            b1 = ou[v, j] * (1.0 / 65535.0)
            b2 = ov[v, j] * (1.0 / 65535.0)
            b0 = 1.0 - b1 - b2
            p0, p1, p2 = ofaces[h, 0], ofaces[h, 1], ofaces[h, 2]
            r += q * (b0 * orad[p0, 0] + b1 * orad[p1, 0] + b2 * orad[p2, 0])
            g += q * (b0 * orad[p0, 1] + b1 * orad[p1, 1] + b2 * orad[p2, 1])
            b += q * (b0 * orad[p0, 2] + b1 * orad[p1, 2] + b2 * orad[p2, 2])
            a += q
            if windows and wrow[p0] >= 0 and wrow[p1] >= 0 and wrow[p2] >= 0:
                aw += q
                mx += q * (b0 * wnrm[p0, 0] + b1 * wnrm[p1, 0] + b2 * wnrm[p2, 0])
                my += q * (b0 * wnrm[p0, 1] + b1 * wnrm[p1, 1] + b2 * wnrm[p2, 1])
                mz += q * (b0 * wnrm[p0, 2] + b1 * wnrm[p1, 2] + b2 * wnrm[p2, 2])
                if q > best:
                    best, bf, bb0, bb1, bb2 = q, h, b0, b1, b2
    if a <= 0.0:
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1, 0.0, 0.0, 0.0
    return r / a, g / a, b / a, aw / a, mx, my, mz, bf, bb0, bb1, bb2


@nb.njit(cache=True, fastmath=True)
def _hit_window(dx, dy, dz, share, mx, my, mz, bf, bb0, bb1, bb2, ofaces, wrow, wslot, wbits, walb, wlod, vn, mip,
                mstart, wtng, wtab, wvrow, svis, sdir, spow, one):
    """What near-mirror hits (:class:`HitWindows`; ``share`` of the occluders' weight, normal ``m``, likeliest
    triangle ``bf`` at ``bb``) add toward a sample along ``d`` (world, unit), seen from where it started: each
    one's window, once for the sample at the hits' normal and that triangle's bits, and its sharp lights through
    its whole BRDF (RGB)."""
    r = 0.0
    g = 0.0
    b = 0.0
    if share > 0.0:
        nl = math.sqrt(mx * mx + my * my + mz * mz)
        cs = -(dx * mx + dy * my + dz * mz) / max(nl, 1e-30)  # the hit seen from the sample's start: ω = -d
        if cs > 0.0 and nl > 0.0:
            mx, my, mz = mx / nl, my / nl, mz / nl
            rx, ry, rz = dx + 2.0 * cs * mx, dy + 2.0 * cs * my, dz + 2.0 * cs * mz  # ω mirrored about n
            p0, p1, p2 = ofaces[bf, 0], ofaces[bf, 1], ofaces[bf, 2]
            pq = p0 if bb0 >= bb1 and bb0 >= bb2 else p1 if bb1 >= bb2 else p2  # the nearest corner: its material
            sl = wslot[wrow[pq]]
            rf, rs, rt = face_st(rx, ry, rz)
            vb, vx0, vy0, vx1, _, vwx, vwy = _st_bilinear(rf, rs, rt, vn)
            j0 = vb + vy0 * vn + vx0
            j1 = vb + min(vy0 + 1, vn - 1) * vn + vx0
            vis = (bb0 * _vertex_bilinear(wbits, wrow[p0], j0, j1, vx1 - vx0, vwx, vwy)
                   + bb1 * _vertex_bilinear(wbits, wrow[p1], j0, j1, vx1 - vx0, vwx, vwy)
                   + bb2 * _vertex_bilinear(wbits, wrow[p2], j0, j1, vx1 - vx0, vwx, vwy))
            if vis > 0.0:
                nb_ = walb.shape[1]
                fx = min(max(cs * nb_ - 0.5, 0.0), nb_ - 1.0)
                i0 = min(int(fx), nb_ - 1)
                i1 = min(i0 + 1, nb_ - 1)
                fr = fx - i0
                lr, lg, lb = _mip_trilinear(mip, mstart, min(wlod[sl], mstart.shape[0] - 2.0), vn, rf, rs, rt)
                k = vis * share
                r += k * lr * ((1.0 - fr) * walb[sl, i0, 0] + fr * walb[sl, i1, 0])
                g += k * lg * ((1.0 - fr) * walb[sl, i0, 1] + fr * walb[sl, i1, 1])
                b += k * lb * ((1.0 - fr) * walb[sl, i0, 2] + fr * walb[sl, i1, 2])
            if sdir.shape[0] > 0:  # its sharp lights through its whole BRDF toward the sample's start
                q0, q1, q2 = wrow[p0], wrow[p1], wrow[p2]
                nx, ny, nz, tx, ty, tz, bx, by, bz = _orthonormal(mx, my, mz, wtng[pq, 0], wtng[pq, 1], wtng[pq, 2])
                ox = -(dx * tx + dy * ty + dz * tz)
                oy = -(dx * bx + dy * by + dz * bz)
                oz = cs
                k = share
                for jl in range(sdir.shape[0]):
                    vl = (bb0 * svis[wvrow[q0], jl] + bb1 * svis[wvrow[q1], jl] + bb2 * svis[wvrow[q2], jl])
                    lx, ly, lz = sdir[jl, 0], sdir[jl, 1], sdir[jl, 2]
                    iz = lx * nx + ly * ny + lz * nz
                    if vl <= 0.0 or iz <= 0.0:
                        continue
                    ix = lx * tx + ly * ty + lz * tz
                    iy = lx * bx + ly * by + lz * bz
                    fr_, fg_, fb_ = _lookup_one(wtab[sl], one, ix, iy, iz, ox, oy, oz)
                    e = k * vl * iz
                    r += e * fr_ * spow[jl, 0]
                    g += e * fg_ * spow[jl, 1]
                    b += e * fb_ * spow[jl, 2]
    return r, g, b


#: Points a block of the window's kernel (:func:`_lobe_sampled`): its per-sample scratch is allocated once a block.
LOBE_KERNEL_BLOCK = 16


@nb.njit(parallel=True, cache=True, nogil=True, fastmath=True)
def _lobe_sampled(corners, bary, bits, vn, nrm, tng, wo, uv, alpha, mip, mstart, window, lod_bias, table, beta,
                  horizon_z, otri, ou, ov, ofaces, orad, on, wrow, wslot, wbits, wnrm, walb, wlod, wtng, wtab, wvrow,
                  svis, sdir, spow, out):
    """``out[i] += (1/S) Σ_s w L V f cos θ / pdf`` over ``S`` GGX samples of the lobe about each point's view.

    A point's samples go in two passes: first the arithmetic of each (its direction, weight ``w cos θ / (S pdf)``,
    mip level's argument and the BRDF table's grid coordinates), then the reads (bits, light, table, occluders)
    of those that count; the two passes took the kernel −8% against one (2026-12-25, the same values)."""
    cos_w = math.cos(window)
    cos_half = math.cos(0.5 * window)
    a2 = alpha * alpha
    ns = uv.shape[0]
    nlev = mstart.shape[0] - 1
    texel0 = 4.0 * math.pi / (6.0 * vn * vn)
    # the mip level of a sample's share of the lobe, 1 / (S pdf) against a level-0 texel, with
    # pdf = a2 cos θh / (4π e² ωo·h) and 1 / cos θh = sqrt(1 + tan²θh): 0.5 log2(e² ωo·h / cos θh) - lod0
    lod0 = 0.5 * math.log2(a2 * ns * texel0 / (4.0 * math.pi)) - lod_bias
    cs = np.cos(2.0 * math.pi * uv[:, 1])
    sn = np.sin(2.0 * math.pi * uv[:, 1])
    step = 1 if beta.shape[0] > 1 else 0  # one row of weights a point, or one for all
    one = np.ones((1, 3))  # a hit's table is its material's whole one (a part of weight 1)
    npt = out.shape[0]
    blk_n = LOBE_KERNEL_BLOCK
    for blk in nb.prange((npt + blk_n - 1) // blk_n):
        kw = np.empty(ns)  # per sample: w cos θ / (S pdf) (0: it does not count), its world direction,
        qx = np.empty(ns)  # the mip level's argument and the table's grid coordinates
        qy = np.empty(ns)
        qz = np.empty(ns)
        ql = np.empty(ns)
        gu = np.empty(ns)
        gv = np.empty(ns)
        gw = np.empty(ns)
        for i in range(blk * blk_n, min(npt, blk * blk_n + blk_n)):
            bi = beta[i * step]
            nx, ny, nz, tx, ty, tz, bx, by, bz = _orthonormal(nrm[i, 0], nrm[i, 1], nrm[i, 2], tng[i, 0], tng[i, 1],
                                                              tng[i, 2])
            lx, ly, lz = local_view(wo[i, 0], wo[i, 1], wo[i, 2], nx, ny, nz, tx, ty, tz, bx, by, bz, horizon_z)
            v0, v1, v2 = corners[i, 0], corners[i, 1], corners[i, 2]
            w0, w1, w2 = bary[i, 0], bary[i, 1], bary[i, 2]
            r1 = i * _R2[0]  # this point's offset of the sample set: u1 + r1 (mod 1), φh turned by 2π r2
            r1 -= math.floor(r1)
            r2 = 2.0 * math.pi * (i * _R2[1])
            cr, sr = math.cos(r2), math.sin(r2)
            for s in range(ns):  # the samples' arithmetic
                u1 = uv[s, 0] + r1
                if u1 >= 1.0:
                    u1 -= 1.0
                t2 = a2 * u1 / (1.0 - u1)  # tan²θh, from GGX's D(h) cos θh
                rsq = math.sqrt(1.0 + t2)
                ch = 1.0 / rsq
                sh = math.sqrt(max(0.0, 1.0 - ch * ch))
                pc, ps = cs[s] * cr - sn[s] * sr, sn[s] * cr + cs[s] * sr  # cos φh, sin φh
                hx, hy, hz = sh * pc, sh * ps, ch
                oh = lx * hx + ly * hy + lz * hz
                ix, iy, iz = 2.0 * oh * hx - lx, 2.0 * oh * hy - ly, 2.0 * oh * hz - lz
                w = _weight(-ix * lx - iy * ly + iz * lz, cos_w, cos_half)  # by the angle to the mirror direction
                kw[s] = 0.0
                if oh <= 0.0 or iz <= 0.0 or w <= 0.0:
                    continue
                e = ch * ch * (a2 - 1.0) + 1.0
                ql[s] = e * e * oh * rsq  # 1 / pdf up to a constant: pdf of ωi = D cos θh / (4 ωo·h)
                kw[s] = w * iz * ql[s] * (4.0 * math.pi / (a2 * ns))
                qx[s] = ix * tx + iy * bx + iz * nx  # world direction
                qy[s] = ix * ty + iy * by + iz * ny
                qz[s] = ix * tz + iy * bz + iz * nz
                gu[s], gv[s], gw[s] = _half_grid(table, pc, ps, sh, ch, oh, ix, iy, iz)
            ar = 0.0
            ag = 0.0
            ab = 0.0
            for s in range(ns):  # their reads
                k = kw[s]
                if k <= 0.0:
                    continue
                dx, dy, dz = qx[s], qy[s], qz[s]
                f, fs, ft = face_st(dx, dy, dz)  # once: the bits' taps and every mip level's
                base, x0, y0, x1, y1, wx, wy = _st_bilinear(f, fs, ft, vn)
                j0 = base + y0 * vn + x0
                j1 = base + y1 * vn + x0
                vis = (w0 * _vertex_bilinear(bits, v0, j0, j1, x1 - x0, wx, wy)
                       + w1 * _vertex_bilinear(bits, v1, j0, j1, x1 - x0, wx, wy)
                       + w2 * _vertex_bilinear(bits, v2, j0, j1, x1 - x0, wx, wy))
                lr = 0.0
                lg = 0.0
                lb = 0.0
                if vis > 0.0:
                    lod = max(0.0, min(0.5 * math.log2(ql[s]) - lod0, nlev - 1.0))
                    lr, lg, lb = _mip_trilinear(mip, mstart, lod, vn, f, fs, ft)
                    lr *= vis
                    lg *= vis
                    lb *= vis
                if vis < 1.0 and otri.shape[0] > 0:  # blocked: what the vertices' rays hit there (the bounce)
                    orr, og, ob, share, mx, my, mz, bf, bb0, bb1, bb2 = _occluder(otri, ou, ov, ofaces, orad, on, v0,
                                                                                  v1, v2, w0, w1, w2, f, fs, ft, wrow,
                                                                                  wnrm)
                    if share > 0.0:  # near-mirrors among the hits: their own windows and sharp lights toward us
                        hr, hg, hb = _hit_window(dx, dy, dz, share, mx, my, mz, bf, bb0, bb1, bb2, ofaces, wrow,
                                                 wslot, wbits, walb, wlod, vn, mip, mstart, wtng, wtab, wvrow, svis,
                                                 sdir, spow, one)
                        orr += hr
                        og += hg
                        ob += hb
                    lr += (1.0 - vis) * orr
                    lg += (1.0 - vis) * og
                    lb += (1.0 - vis) * ob
                if lr <= 0.0 and lg <= 0.0 and lb <= 0.0:
                    continue
                fr, fg, fb = _trilinear_at(table, bi, gu[s], gv[s], gw[s])  # the table at the sampled h
                ar += k * lr * fr
                ag += k * lg * fg
                ab += k * lb * fb
            out[i, 0] += ar
            out[i, 1] += ag
            out[i, 2] += ab


#: The last light's pyramid (:func:`mip_cube`) with the light it was made from (held, so never another's).
_MIP: tuple = (None, None, None)


def shade_lobe(corners: np.ndarray, bary: np.ndarray, bits: np.ndarray, nrm: np.ndarray, tng: np.ndarray,
               wo: np.ndarray, radiance: np.ndarray, window: float, table: np.ndarray, out: np.ndarray,
               samples: int = LOBE_SAMPLES, alpha: float | None = None, lod_bias: float = LOBE_LOD_BIAS,
               occluder: Occluder | None = None, beta: np.ndarray | None = None) -> None:
    """Add the lobe's window to ``out (P, 3)`` (float64) at ``P`` points of one object (``--glossy lobe``).

    The object's transport holds the BRDF's tail ``(1 − w) f`` (:func:`lobe_weight`); the window adds the rest,
    ``∫ w L V f cos θ dω``, by filtered importance sampling: ``samples`` directions per point from GGX half vectors
    of the lobe's roughness (``alpha``; :func:`lobe_alpha` of ``table`` by default) on a Hammersley set turned by
    the point's own offset, each weighted by ``w f cos θ / pdf``, ``f`` the tabulated BRDF ``table``, ``V``
    bilinear on the visibility bits ``(V, 6 c² / 8)`` (vertex-major, as stored) of the points' triangle ``corners
    (P, 3)`` with barycentric weights ``bary (P, 3)``, ``L`` the smooth rest of the light ``radiance (6 c², 3)``
    on the bits' cube (the sharp lights have the whole BRDF already), read from the mip level of the sample's
    share of the lobe (:data:`LOBE_LOD_BIAS`). ``window`` in radians (:func:`lobe_window`). Where ``V < 1`` the
    ``occluder`` radiance (:class:`Occluder`, :meth:`allfreq.relight.PRTScene.occluders`, the bounce; None: black)
    takes the blocked share.
    :func:`shade_lobe_texels` is its brute-force reference.
    """
    if window <= 0.0 or out.shape[0] == 0:
        return
    vn = int(round(math.sqrt(bits.shape[1] * 8 / 6)))
    global _MIP
    if _MIP[0] is not radiance:  # a render shades a frame in chunks, every one with the transfer's own cube
        _MIP = (radiance, *mip_cube(radiance))
    _, mip, mstart = _MIP
    tables = as_parts(table)
    b = np.ones((1, tables.shape[0], 3)) if beta is None else np.ascontiguousarray(beta, np.float64)
    a = lobe_alpha(tables.sum(axis=0)) if alpha is None else float(alpha)  # a sum of parts: the same lobe
    if occluder is None:
        occ = (np.full((0, 6), -1, np.int32), np.zeros((0, 6), np.uint16), np.zeros((0, 6), np.uint16),
               np.zeros((1, 3), np.int64), np.zeros((1, 3), np.float32))
    else:
        occ = (np.ascontiguousarray(occluder.tri, np.int32), np.ascontiguousarray(occluder.u, np.uint16),
               np.ascontiguousarray(occluder.v, np.uint16), np.ascontiguousarray(occluder.faces, np.int64),
               np.ascontiguousarray(occluder.radiance, np.float32))
    on = max(1, int(round(math.sqrt(occ[0].shape[1] / 6))))
    hw = None if occluder is None else occluder.windows
    if hw is None:
        wins = (np.full(0, -1, np.int32), np.zeros(1, np.int32), np.zeros((1, 1), np.uint8),
                np.zeros((1, 3), np.float32), np.zeros((1, 1, 3), np.float32), np.zeros(1))
    else:
        wins = (np.ascontiguousarray(hw.row, np.int32), np.ascontiguousarray(hw.slot, np.int32),
                np.ascontiguousarray(hw.bits, np.uint8), np.ascontiguousarray(hw.normals, np.float32),
                np.ascontiguousarray(hw.albedo, np.float32), np.ascontiguousarray(hw.lod, np.float64))
    sh = None if occluder is None or hw is None or hw.tables is None else occluder.sharp
    if sh is None:
        hits_sharp = (np.zeros((1, 3), np.float32), np.zeros((1, 1) + tables.shape[1:], np.float32),
                      np.zeros(1, np.int32), np.zeros((1, 1), np.float32), np.zeros((0, 3)), np.zeros((0, 3)))
    else:
        hits_sharp = (np.ascontiguousarray(hw.tangents, np.float32), np.ascontiguousarray(hw.tables, np.float32),
                      np.ascontiguousarray(hw.vis_row, np.int32), np.ascontiguousarray(sh[0], np.float32),
                      np.ascontiguousarray(sh[1], np.float64), np.ascontiguousarray(sh[2], np.float64))
    _lobe_sampled(np.ascontiguousarray(corners, np.int64), np.ascontiguousarray(bary, np.float64),
                  np.ascontiguousarray(bits, np.uint8), vn, np.ascontiguousarray(nrm, np.float64),
                  np.ascontiguousarray(tng, np.float64), np.ascontiguousarray(wo, np.float64),
                  hammersley(int(samples)), a, mip, mstart, float(window), float(lod_bias), tables, b, HORIZON_Z,
                  *occ, on, *wins, *hits_sharp, out)
