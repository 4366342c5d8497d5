"""The view side: what an object's relit ``t`` becomes at a surface point seen along ``ωo``.

At a point with shading frame ``(t, b, n)`` seen along ``ωo`` (unit, toward the viewer) the reflected radiance is

1. ``Σ_k G_k(ωo) t_k``: the view maps, looked up bilinearly in the concentric map of ``ωo`` in the local frame
   (a view below the horizon is projected onto it), against the point's ``t_k`` (:func:`shade`);
2. plus, for objects with sharp lights, ``Σ_j f(ωj, ωo) cos θj V_j P_j`` through the tabulated BRDF
   (:func:`allfreq.sharp.shade_sharp`, the visibility ``V_j`` interpolated from the vertices' bits or cast);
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
from .sharp import orthonormal as _orthonormal
from .sharp import shade_sharp
from .transport import _concentric

__all__ = ["shade", "shade_from_eye", "shade_points", "shade_vertices", "HORIZON_Z"]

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
                 factors: np.ndarray | None = None) -> None:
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
    """
    shade(np.ascontiguousarray(t, dtype=np.float32), nrm, tng, np.ascontiguousarray(wo), gmap, out)
    if vis is not None:
        shade_sharp(vis, nrm, tng, wo, transfer.light_dirs, transfer.light_power, obj.brdf_table, out, HORIZON_Z)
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
                   transfer=None) -> None:
    """Steps 1 and 2 at an object's vertices ``pos (V, 3)``, each seen from the point ``eye``; ``frames (V, 9)``
    their orthonormal (n, t, b). Into ``out (V, 3)`` float32."""
    shade_from_eye(t, pos, frames, eye, gmap, out)
    if vis is not None:
        wo = eye[None, :] - pos
        wo /= np.linalg.norm(wo, axis=1, keepdims=True)
        add = np.zeros((pos.shape[0], 3))
        shade_sharp(vis, nrm, tng, wo, transfer.light_dirs, transfer.light_power, obj.brdf_table, add)
        out += add.astype(np.float32)
