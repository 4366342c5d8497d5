"""Normal and bump maps: the shading frame perturbed per pixel.

A ``normal`` texture (:data:`allfreq.texture.ROLES`) holds tangent-space normals, ``c ↦ 2 c − 1`` per channel
(glTF's ``normalTexture``, Mitsuba's ``normalmap``, an OBJ's ``norm``); a ``bump`` texture holds a height whose
gradient tilts the normal (Mitsuba's ``bumpmap``, an OBJ's ``bump`` / ``map_Bump``). The sources differ in how a
map lands on the surface and in what it does to light (:data:`CONVENTIONS`, a texture's ``convention``):

``gltf``
    The mesh's vertex tangents interpolated (its ``TANGENT`` attribute, or generated from the texture
    coordinates as MikkTSpace does: :func:`allfreq.mesh.tangent_space`), the bitangent ``w · n × t`` with the
    vertex's handedness ``w`` (``TANGENT.w``: the image's up, decreasing ``v``), the normal
    ``normalize((2 c − 1) ⊙ (s, s, 1))`` with the texture's ``scale`` ``s``. Nothing else.
``mitsuba``
    Mitsuba 3.9's ``normalmap`` and ``bumpmap`` (checked against ``mi.BSDF.eval``, tests/test_normalmap.py): the
    face's ``∂p/∂u`` Gram–Schmidt against the interpolated normal ``n`` as the tangent, the bitangent ``n × s``
    (a mirrored mapping is not compensated); a perturbed normal ``n'`` facing away from the viewer is mirrored
    about ``n`` (``2 (n · n') n − n'``, :func:`perturb`); light from below ``n``'s horizon is cut, and every light
    direction ``ω`` is shadowed by Conty Estevez et al.'s bump-terminator term (Ray Tracing Gems, 2019, ch. 12;
    :func:`terminator`). A bump map's normal is Mitsuba's: ``∂p/∂u' = ∂p/∂u + n (∂h/∂u − n · ∂p/∂u)`` (and
    ``v``), the normal ``∂p/∂u' × ∂p/∂v'`` turned to the face's side, ``∂h/∂(u, v)`` the derivative of the
    bilinear lookup of the height's luminance (times the texture's factor) through its transform. OBJ maps are
    read with this convention (as Mitsuba renders the same OBJ wrapped in them).

What is per pixel: the sharp lights, the suns, the near-mirror window, the reference's integrals, and the
terminator term of each sharp light. What stays per vertex: the transport, its light maps in the vertex's frame;
the tail takes the perturbed normal only through :func:`tail_factor` (the ``mitsuba`` convention's mean shadowing)
and the view maps, evaluated at the view that mirrors to where the perturbed normal mirrors it
(:func:`equivalent_view`). docs/textures.md measures what that costs.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numba as nb
import numpy as np

from .texture import LUMINANCE, Texture, _wrap1

__all__ = ["CONVENTIONS", "face_derivatives", "height_gradient", "perturb", "frame_texture", "MIN_LENGTH",
           "tilt_texel", "terminator", "tail_factor", "equivalent_view", "irradiance", "tail_scales", "DIFFUSE_RANK",
           "DIFFUSE_FLATNESS", "light_moments", "normal_map_from_height"]

#: How a normal or bump map is applied (module docstring): as glTF viewers do, or as Mitsuba 3 does.
CONVENTIONS = ("gltf", "mitsuba")
#: Shorter than this, a perturbed normal or tangent is degenerate and the unperturbed one is kept.
MIN_LENGTH = 1e-9


def frame_texture(textures: list) -> Texture | None:
    """The object's normal or bump texture among ``textures`` (at most one of the two), or None."""
    return next((t for t in textures if t.role in ("normal", "bump")), None)


def face_derivatives(vertices: np.ndarray, faces: np.ndarray, uvs: np.ndarray) -> np.ndarray:
    """``(F, 2, 3)`` each face's ``∂p/∂u`` and ``∂p/∂v`` (world length per unit of texture coordinate), zero where
    its ``(u, v)`` triangle is degenerate (Mitsuba's rule for a mesh's ``dp_du``, ``dp_dv``)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    w = np.asarray(uvs, dtype=np.float64)
    e1, e2 = v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]
    du1, dv1 = (w[f[:, 1]] - w[f[:, 0]]).T
    du2, dv2 = (w[f[:, 2]] - w[f[:, 0]]).T
    det = du1 * dv2 - du2 * dv1
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(np.abs(det) > 1e-20, 1.0 / det, 0.0)[:, None]
    dpdu = (e1 * dv2[:, None] - e2 * dv1[:, None]) * r
    dpdv = (e2 * du1[:, None] - e1 * du2[:, None]) * r
    return np.ascontiguousarray(np.stack([dpdu, dpdv], axis=1))


@nb.njit(inline="always", cache=True, fastmath=True)
def _level_gradient(flat, off, h, w, x, y, wu, wv, lum):
    """``(∂h/∂x, ∂h/∂y)`` of the bilinear lookup of the luminance at image ``(x, y)`` (in [0, 1]) of one level,
    per unit of image coordinate."""
    px, py = x * w - 0.5, y * h - 0.5
    x0, y0 = np.floor(px), np.floor(py)
    fx, fy = px - x0, py - y0
    i0, j0 = int(x0), int(y0)
    i1, j1 = _wrap1(i0 + 1, w, wu), _wrap1(j0 + 1, h, wv)
    i0, j0 = _wrap1(i0, w, wu), _wrap1(j0, h, wv)
    a, b = off + 3 * (j0 * w + i0), off + 3 * (j0 * w + i1)
    c, d = off + 3 * (j1 * w + i0), off + 3 * (j1 * w + i1)
    f00 = lum[0] * flat[a] + lum[1] * flat[a + 1] + lum[2] * flat[a + 2]
    f10 = lum[0] * flat[b] + lum[1] * flat[b + 1] + lum[2] * flat[b + 2]
    f01 = lum[0] * flat[c] + lum[1] * flat[c + 1] + lum[2] * flat[c + 2]
    f11 = lum[0] * flat[d] + lum[1] * flat[d + 1] + lum[2] * flat[d + 2]
    gx = (1.0 - fy) * (f10 - f00) + fy * (f11 - f01)
    gy = (1.0 - fx) * (f01 - f00) + fx * (f11 - f10)
    return gx * w, gy * h


@nb.njit(parallel=True, cache=True, fastmath=True)
def _gradients(flat, offs, hs, ws, uv, xf, fp, fp_scale, wu, wv, lum, out):
    """:func:`height_gradient`'s kernel: the bilinear derivative at the level ``log2(fp · fp_scale)`` (blended
    between the two nearest levels, as the colour lookups are; ``fp`` empty: level 0), in the mesh's ``(u, v)``."""
    has_fp = fp.shape[0] == uv.shape[0]
    top = len(offs) - 1
    for p in nb.prange(uv.shape[0]):
        x = xf[0, 0] * uv[p, 0] + xf[0, 1] * uv[p, 1] + xf[0, 2]
        y = xf[1, 0] * uv[p, 0] + xf[1, 1] * uv[p, 1] + xf[1, 2]
        lam = np.log2(max(fp[p] * fp_scale, 1e-30)) if has_fp else 0.0
        lv = min(max(lam, 0.0), float(top))
        lo = int(lv)
        f = lv - lo
        gx = gy = 0.0
        for k in range(2):
            level = lo + k
            weight = 1.0 - f if k == 0 else f
            if level > top or weight <= 0.0:
                continue
            ax, ay = _level_gradient(flat, offs[level], hs[level], ws[level], x, y, wu, wv, lum)
            gx += weight * ax
            gy += weight * ay
        out[p, 0] = xf[0, 0] * gx + xf[1, 0] * gy  # through the transform: the transpose of its linear part
        out[p, 1] = xf[0, 1] * gx + xf[1, 1] * gy


def height_gradient(tex: Texture, uv: np.ndarray, footprint: np.ndarray | float | None = None) -> np.ndarray:
    """``(P, 2)`` the gradient ``(∂h/∂u, ∂h/∂v)`` of a bump texture's height (the luminance of its texels times
    its factor, bilinear) at the mesh coordinates ``uv (P, 2)``; with ``footprint`` (as :meth:`Texture.sample`)
    on the level the colour lookups would read. A ``nearest`` texture has none (0, as in Mitsuba)."""
    uv = np.ascontiguousarray(np.atleast_2d(uv), dtype=np.float64)
    out = np.zeros((uv.shape[0], 2))
    if tex.filter == "nearest" or not uv.shape[0]:
        return out
    flat, offs, hs, ws, xf, fp_scale, wu, wv, _ = tex.kernel_args()
    if footprint is None or len(tex.levels()) == 1:
        fp = np.zeros(0)
    else:
        fp = np.ascontiguousarray(np.broadcast_to(np.asarray(footprint, dtype=np.float64), (uv.shape[0],)))
    _gradients(flat, offs, hs, ws, uv, xf, fp, fp_scale, wu, wv, np.asarray(LUMINANCE, np.float64), out)
    return out


def _unit(v: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(v, axis=1, keepdims=True)
    return np.where(norm > MIN_LENGTH, v / np.maximum(norm, 1e-300), fallback)


def _along(v: np.ndarray, n: np.ndarray) -> np.ndarray:
    return np.sum(v * n, axis=1, keepdims=True)


def perturb(tex: Texture, uv: np.ndarray, footprint, normals: np.ndarray, tangents: np.ndarray,
            handedness: np.ndarray | None = None, derivatives: np.ndarray | None = None,
            face_normals: np.ndarray | None = None, views: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The shading frames of ``P`` surface points perturbed by a ``normal`` or ``bump`` texture ``tex``.

    Parameters
    ----------
    tex : Texture
        Role ``normal`` or ``bump``; its :attr:`~allfreq.texture.Texture.convention` says how (module docstring).
    uv : (P, 2)
        The points' texture coordinates; ``footprint`` their lookup widths (:meth:`Texture.sample`).
    normals, tangents : (P, 3)
        The interpolated (unperturbed) shading frames, world space.
    handedness : (P,), optional
        The bitangent's sign of the ``tangents`` frame (glTF's ``TANGENT.w``); None: +1.
    derivatives : (P, 2, 3), optional
        The faces' ``∂p/∂u, ∂p/∂v`` (:func:`face_derivatives`): needed by the ``dpdu`` frame and by bump maps.
    face_normals : (P, 3), optional
        The geometric normals a bump map's normal is turned toward (default: ``normals``).
    views : (P, 3), optional
        Unit directions toward the viewer: with the ``mitsuba`` convention a perturbed normal facing away from
        its view is mirrored about the unperturbed one, as Mitsuba does.

    Returns
    -------
    normals, tangents : (P, 3)
        Unit, orthogonal: the perturbed normal and the tangent Gram–Schmidt against it.
    """
    n = _unit(np.asarray(normals, dtype=np.float64), np.array([0.0, 0.0, 1.0]))
    t = np.asarray(tangents, dtype=np.float64)
    t = _unit(t - _along(t, n) * n, np.cross(n, np.array([1.0, 0.0, 0.0])))
    dp = None if derivatives is None else np.asarray(derivatives, dtype=np.float64)
    mitsuba = tex.convention == "mitsuba"
    if tex.role == "bump" or mitsuba:
        if dp is None:
            raise ValueError(f"texture {tex.source}: the {tex.role} map needs the faces' dp/du (derivatives)")
        s = _unit(dp[:, 0] - _along(dp[:, 0], n) * n, t)  # Mitsuba's shading tangent (the face's dp/du)
    else:
        s = t
    if tex.role == "bump":
        g = height_gradient(tex, uv, footprint)
        du = dp[:, 0] + n * (g[:, :1] - _along(dp[:, 0], n))
        dv = dp[:, 1] + n * (g[:, 1:] - _along(dp[:, 1], n))
        p = _unit(np.cross(du, dv), n)
        geo = n if face_normals is None else np.asarray(face_normals, dtype=np.float64)
        p = np.where(_along(p, geo) < 0.0, -p, p)
    else:
        b = np.cross(n, s)
        if not mitsuba and handedness is not None:
            b = b * np.where(np.asarray(handedness).reshape(-1, 1) < 0, -1.0, 1.0)
        local = 2.0 * tex.sample(uv, footprint) - tex.factor  # (2c − 1) ⊙ factor: glTF's (scale, scale, 1)
        p = _unit(local[:, :1] * s + local[:, 1:2] * b + local[:, 2:3] * n, n)
    if mitsuba and views is not None:  # facing away from the viewer: mirrored about n (Mitsuba 3.9)
        away = _along(p, np.asarray(views, dtype=np.float64)) <= 0.0
        p = np.where(away, 2.0 * _along(p, n) * n - p, p)
    t2 = _unit(s - _along(s, p) * p, _unit(np.cross(p, np.cross(n, s)), t))
    return p, t2


def tilt_texel(normal) -> np.ndarray:
    """The texel ``(3,)`` in [0, 1] of a tangent-space normal map that holds the unit normal ``normal`` (local:
    ``+x`` the tangent, ``+y`` the bitangent, ``+z`` the unperturbed normal), ``(n + 1) / 2``: what tests and
    benchmarks paint."""
    n = np.asarray(normal, dtype=np.float64)
    return 0.5 * (n / math.sqrt(float(n @ n)) + 1.0)


def terminator(cos_light: np.ndarray, cos_tilt: np.ndarray) -> np.ndarray:
    """The bump-terminator shadowing of Conty Estevez et al. (Ray Tracing Gems, 2019, ch. 12), as Mitsuba 3.9's
    ``normalmap`` and ``bumpmap`` apply it: a Smith GGX masking term ``2 / (1 + sqrt(1 + α² tan² θ))`` of the light
    direction's angle ``θ`` to the unperturbed normal (``cos_light``), with ``α² = min(tan² θ_d / 8, 1)`` from the
    tilt ``θ_d`` of the perturbed normal (``cos_tilt``). 1 for an unperturbed normal; any broadcast shapes."""
    cd = np.minimum(np.abs(np.asarray(cos_tilt, dtype=np.float64)), 1.0)
    a2 = np.clip(0.125 * (1.0 - cd * cd) / np.maximum(cd * cd, 1e-300), 0.0, 1.0)
    ci = np.maximum(np.abs(np.asarray(cos_light, dtype=np.float64)), 1e-6)
    return 2.0 / (1.0 + np.sqrt(1.0 + a2 * (1.0 - ci * ci) / (ci * ci)))


#: Tilts of :func:`tail_factor`'s table (cos θ_d, uniform) and the quadrature behind each entry.
TAIL_TABLE = 65
TAIL_QUADRATURE = (96, 192)


@lru_cache(maxsize=1)
def _tail_table() -> np.ndarray:
    """:func:`tail_factor` at :data:`TAIL_TABLE` values of ``cos θ_d`` in [0, 1] (midpoint rule over the
    hemisphere, :data:`TAIL_QUADRATURE` in θ × φ)."""
    nt, nphi = TAIL_QUADRATURE
    th = (np.arange(nt) + 0.5) * (0.5 * np.pi / nt)
    ph = (np.arange(nphi) + 0.5) * (2.0 * np.pi / nphi)
    st, ct = np.sin(th)[:, None], np.cos(th)[:, None]
    w = np.stack([np.broadcast_to(st * np.cos(ph), (nt, nphi)), np.broadcast_to(st * np.sin(ph), (nt, nphi)),
                  np.broadcast_to(ct, (nt, nphi))], axis=-1)
    dw = (st * (0.5 * np.pi / nt) * (2.0 * np.pi / nphi))
    out = np.empty(TAIL_TABLE)
    for i, cd in enumerate(np.linspace(0.0, 1.0, TAIL_TABLE)):
        n2 = np.array([math.sqrt(max(1.0 - cd * cd, 0.0)), 0.0, cd])
        out[i] = np.sum(np.maximum(w @ n2, 0.0) * terminator(w[..., 2], cd) * dw) / np.pi
    return out


def tail_factor(cos_tilt: np.ndarray) -> np.ndarray:
    """What Mitsuba's conventions do to a Lambertian surface's light from a uniform sky, relative to the
    unperturbed surface's: ``(1/π) ∫ G(ω) max(0, n' · ω) dω`` over the unperturbed hemisphere, ``G`` the
    :func:`terminator` term, ``n'`` tilted by ``θ_d`` (``cos_tilt``, any shape). 1 untilted, falling to about
    0.57 at 60° and 0.27 at 90°. The transport's tail is multiplied by it (convention ``mitsuba``): its light
    maps stay in the vertex's frame, so only this mean of the horizon cut and the shadowing reaches it."""
    c = np.clip(np.asarray(cos_tilt, dtype=np.float64), 0.0, 1.0)
    return np.interp(c, np.linspace(0.0, 1.0, TAIL_TABLE), _tail_table())


def equivalent_view(normals: np.ndarray, perturbed: np.ndarray, views: np.ndarray) -> np.ndarray:
    """``(P, 3)`` the view directions whose mirror about ``normals`` is the mirror of ``views`` about
    ``perturbed``: ``M_n M_n' v``, ``M_a(v) = 2 (a · v) a − v`` (two half-turns: a rotation by twice the tilt). The
    tail's view maps are read there in the unperturbed frame, so that the reflection its light maps hold (in the
    vertex's frame) is centred where the perturbed surface reflects; below the horizon it is clamped to it by the
    view side, as any view is."""
    n = np.asarray(normals, dtype=np.float64)
    p = np.asarray(perturbed, dtype=np.float64)
    v = np.asarray(views, dtype=np.float64)
    r = 2.0 * _along(p, v) * p - v
    return 2.0 * _along(n, r) * n - r


#: The tail's irradiance ratio is clipped to [0, this] (SH irradiance of a smooth sky varies a few fold at most).
RATIO_MAX = 4.0
#: Where the unperturbed normal's irradiance is below this fraction of the sky's mean, the ratio is 1.
RATIO_FLOOR = 0.01
#: A colour part (or a material) is diffuse-like when its view maps' terms past the first hold less than this
#: fraction of their energy (Lambertian 0, plastic's and glTF's diffuse parts 0.02, GGX lobes of α 0.3 to 0.6:
#: 0.4 to 0.97; :func:`allfreq.viewside.diffuse_parts`) ...
DIFFUSE_RANK = 0.1
#: ... and its first view map varies over the view hemisphere by less than this (std / mean; those parts 0.1).
DIFFUSE_FLATNESS = 0.25


def light_moments(cube: np.ndarray) -> np.ndarray:
    """``(10, 3)`` a light's moments over the sphere, from an RGB cube ``(6, n, n, 3)`` (exact texel solid
    angles): ``Σ L dω``, ``Σ L ω dω`` (x, y, z) and ``Σ L ω ωᵀ dω`` (xx, yy, zz, xy, xz, yz). They hold its
    spherical-harmonic bands 0 to 2, all that irradiance keeps of it (:func:`irradiance`)."""
    from . import cubemap

    n = cube.shape[1]
    d = cubemap.texel_directions(n).reshape(-1, 3)
    w = cubemap.texel_solid_angles(n).reshape(-1)
    basis = np.stack([np.ones(d.shape[0]), d[:, 0], d[:, 1], d[:, 2], d[:, 0] ** 2, d[:, 1] ** 2, d[:, 2] ** 2,
                      d[:, 0] * d[:, 1], d[:, 0] * d[:, 2], d[:, 1] * d[:, 2]], axis=1) * w[:, None]
    return basis.T @ np.asarray(cube, dtype=np.float64).reshape(-1, 3)


def irradiance(moments: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """``(P, 3)`` the unshadowed irradiance along unit ``normals (P, 3)`` of a light's bands 0 to 2 from its
    :func:`light_moments` ``(10, 3)``: the clamped cosine's expansion (Funk–Hecke; Ramamoorthi and Hanrahan
    2001: ``Â_0 = π, Â_1 = 2π/3, Â_2 = π/4``) makes it ``E(n) = (3/32) m₀ + (1/2) n · m₁ + (15/32) nᵀ m₂ n``."""
    m = np.asarray(moments, dtype=np.float64)
    n = np.asarray(normals, dtype=np.float64)
    x, y, z = n[:, 0:1], n[:, 1:2], n[:, 2:3]
    quad = (x * x * m[4] + y * y * m[5] + z * z * m[6] + 2.0 * (x * y * m[7] + x * z * m[8] + y * z * m[9]))
    return (3.0 / 32.0) * m[0] + 0.5 * (x * m[1] + y * m[2] + z * m[3]) + (15.0 / 32.0) * quad


def tail_scales(tex: Texture, moments: np.ndarray | None, normals: np.ndarray,
                perturbed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """What the transport's tail is multiplied by at normal-mapped points, ``(diffuse (P, 3), glossy (P,))``.

    Its light maps are in the vertex's frame: a diffuse-like part (:data:`DIFFUSE_RANK`) takes the ratio of the
    unshadowed irradiance along the perturbed normal to that along the unperturbed one, from the
    :func:`light_moments` ``(10, 3)`` of the light the transport met (None: 1); a glossy part is read at
    :func:`equivalent_view` instead. With the ``mitsuba`` convention both take :func:`tail_factor` (for a GGX
    lobe of α 0.3 under a sky it measured closer to the reference than the terminator term at the mirror
    direction: 3.1% against 5.1%, 2026-12-24)."""
    n0 = np.asarray(normals, dtype=np.float64)
    p = np.asarray(perturbed, dtype=np.float64)
    diffuse = np.ones((n0.shape[0], 3))
    if moments is not None:
        e0, e1 = irradiance(moments, n0), irradiance(moments, p)
        floor = RATIO_FLOOR * np.abs(np.asarray(moments)[0]) / 4.0  # the mean irradiance: m₀ / 4
        ok = e0 > floor
        diffuse = np.where(ok, np.clip(e1 / np.where(ok, e0, 1.0), 0.0, RATIO_MAX), 1.0)
    glossy = np.ones(n0.shape[0])
    if tex.convention == "mitsuba":  # the mean horizon cut and shadowing, both parts (measured: docs/textures.md)
        glossy = tail_factor(_along(p, n0)[:, 0])
        diffuse *= glossy[:, None]
    return diffuse, glossy


def normal_map_from_height(height: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """``(H, W, 3)`` uint8: the tangent-space normal map of a height field ``height (H, W)`` over the texture
    coordinates (``h(u, v)``, ``u, v`` in [0, 1], row 0 at ``v = 0``) times ``scale``,
    for an unmirrored mapping (``+x`` along ``u``, ``+y`` the image's up, conventions.md): ``n ∝ (−∂h/∂u,
    ∂h/∂v, 1)`` by central differences (wrapping), encoded ``(n + 1) / 2``. What the benchmarks and tests paint."""
    h = np.asarray(height, dtype=np.float64) * float(scale)
    rows, cols = h.shape
    dhdu = (np.roll(h, -1, axis=1) - np.roll(h, 1, axis=1)) * (cols / 2.0)
    dhdv = (np.roll(h, -1, axis=0) - np.roll(h, 1, axis=0)) * (rows / 2.0)
    n = np.stack([-dhdu, dhdv, np.ones_like(h)], axis=-1)  # +y up the image: against increasing v
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    return np.round((n * 0.5 + 0.5) * 255.0).astype(np.uint8)
