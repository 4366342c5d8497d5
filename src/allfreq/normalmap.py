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

from .mesh import face_derivatives
from .texture import LUMINANCE, Texture, _cell, _pyramid

__all__ = ["CONVENTIONS", "face_derivatives", "height_gradient", "perturb", "frame_texture", "MIN_LENGTH",
           "tilt_texel", "terminator", "tail_factor", "equivalent_view", "irradiance", "tail_scales", "DIFFUSE_RANK",
           "DIFFUSE_FLATNESS", "light_moments", "sparse_moments", "normal_map_from_height",
           "frame_terms"]

#: How a normal or bump map is applied (module docstring): as glTF viewers do, or as Mitsuba 3 does.
CONVENTIONS = ("gltf", "mitsuba")
#: Shorter than this, a perturbed normal or tangent is degenerate and the unperturbed one is kept.
MIN_LENGTH = 1e-9


def frame_texture(textures: list) -> Texture | None:
    """The object's normal or bump texture among ``textures`` (at most one of the two), or None."""
    return next((t for t in textures if t.role in ("normal", "bump")), None)


@nb.njit(inline="always", cache=True, fastmath=True)
def _level_gradient(flat, off, h, w, x, y, wu, wv, lum):
    """``(∂h/∂x, ∂h/∂y)`` of the bilinear lookup of the luminance at image ``(x, y)`` (in [0, 1]) of one level,
    per unit of image coordinate."""
    a, b, c, d, fx, fy = _cell(off, h, w, x * w - 0.5, y * h - 0.5, wu, wv)
    f00 = lum[0] * flat[a] + lum[1] * flat[a + 1] + lum[2] * flat[a + 2]
    f10 = lum[0] * flat[b] + lum[1] * flat[b + 1] + lum[2] * flat[b + 2]
    f01 = lum[0] * flat[c] + lum[1] * flat[c + 1] + lum[2] * flat[c + 2]
    f11 = lum[0] * flat[d] + lum[1] * flat[d + 1] + lum[2] * flat[d + 2]
    gx = (1.0 - fy) * (f10 - f00) + fy * (f11 - f01)
    gy = (1.0 - fx) * (f01 - f00) + fx * (f11 - f10)
    return gx * w, gy * h


@nb.njit(inline="always", cache=True, fastmath=True)
def _gradient(flat, offs, hs, ws, x, y, lam, wu, wv, lum):
    """:func:`_level_gradient` at the level ``lam``, blended between the two nearest (as the colour lookups)."""
    top = len(offs) - 1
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
    return gx, gy


@nb.njit(parallel=True, cache=True, fastmath=True)
def _gradients(flat, offs, hs, ws, uv, xf, fp, fp_scale, wu, wv, lum, out):
    """:func:`height_gradient`'s kernel: the bilinear derivative at the level ``log2(fp · fp_scale)`` (blended
    between the two nearest levels, as the colour lookups are; ``fp`` empty: level 0), in the mesh's ``(u, v)``."""
    has_fp = fp.shape[0] == uv.shape[0]
    for p in nb.prange(uv.shape[0]):
        x = xf[0, 0] * uv[p, 0] + xf[0, 1] * uv[p, 1] + xf[0, 2]
        y = xf[1, 0] * uv[p, 0] + xf[1, 1] * uv[p, 1] + xf[1, 2]
        lam = np.log2(max(fp[p] * fp_scale, 1e-30)) if has_fp else 0.0
        gx, gy = _gradient(flat, offs, hs, ws, x, y, lam, wu, wv, lum)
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
    n = cube.shape[1]
    return _moment_basis(n) @ np.asarray(cube, dtype=np.float32).reshape(-1, 3).astype(np.float64)


def sparse_moments(light) -> np.ndarray:
    """:func:`light_moments` ``(10, 3)`` of an M-term light (:class:`allfreq.wavelet.SparseLight`), the light the
    transport meets: the moments are linear in the cube, so they are the Haar transform of the moments' functions
    (orthonormal: :func:`_moment_haar`) gathered at its kept coefficients, ``10 × M`` products."""
    return _moment_haar(light.n)[:, light.indices] @ np.asarray(light.values, dtype=np.float64)


@lru_cache(maxsize=4)
def _moment_haar(n: int) -> np.ndarray:
    """``(10, 6 n²)`` the Haar coefficients (:func:`allfreq.wavelet.haar2d`, per face) of :func:`_moment_basis`'s
    functions: the transform ``H`` being orthonormal, ``B L = (H Bᵀ)ᵀ (H L)``."""
    from .wavelet import haar2d

    out = haar2d(np.asarray(_moment_basis(n)).reshape(10, 6, n, n)).reshape(10, -1)
    out.flags.writeable = False
    return out


@lru_cache(maxsize=4)
def _moment_basis(n: int) -> np.ndarray:
    """``(10, 6 n²)`` the moments' functions at a cube's texel centres times the texels' solid angles (made once
    per size: read only)."""
    from . import cubemap

    d = cubemap.texel_directions(n).reshape(-1, 3)
    w = cubemap.texel_solid_angles(n).reshape(-1)
    basis = np.stack([np.ones(d.shape[0]), d[:, 0], d[:, 1], d[:, 2], d[:, 0] ** 2, d[:, 1] ** 2, d[:, 2] ** 2,
                      d[:, 0] * d[:, 1], d[:, 0] * d[:, 2], d[:, 1] * d[:, 2]], axis=0) * w[None, :]
    basis.flags.writeable = False
    return basis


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


# ------------------------------------------------------------------------------------------ render's kernel
@nb.njit(inline="always", cache=True, fastmath=True)
def _irr(m, x, y, z, ch):
    """:func:`irradiance` of channel ``ch`` along the unit ``(x, y, z)``."""
    q = x * x * m[4, ch] + y * y * m[5, ch] + z * z * m[6, ch] + 2.0 * (x * y * m[7, ch] + x * z * m[8, ch]
                                                                      + y * z * m[9, ch])
    return (3.0 / 32.0) * m[0, ch] + 0.5 * (x * m[1, ch] + y * m[2, ch] + z * m[3, ch]) + (15.0 / 32.0) * q


@nb.njit(inline="always", cache=True, fastmath=True)
def _g1(cl, cd):
    """:func:`terminator` of one light."""
    cd = min(abs(cd), 1.0)
    a2 = min(max(0.125 * (1.0 - cd * cd) / max(cd * cd, 1e-300), 0.0), 1.0)
    ci = max(abs(cl), 1e-6)
    return 2.0 / (1.0 + math.sqrt(1.0 + a2 * (1.0 - ci * ci) / (ci * ci)))


@nb.njit(parallel=True, cache=True, fastmath=True)
def _frames_kernel(mode, mitsuba, uv, fp, nrm, tng, views, tri, bu, bv, faces, hand, der, fnorm, flat, offs, hs, ws,
                   xf, fp_scale, wu, wv, nearest, factor, lum, mom, table, dirs, vis, p_out, t_out, e_out, d_out,
                   g_out):
    """:func:`frame_terms` point by point (``mode`` 0 a normal map, 1 a bump map)."""
    has_fp = fp.shape[0] == uv.shape[0]
    has_hand = hand.shape[0] > 0
    has_mom = mom.shape[0] == 10
    nt = table.shape[0] - 1
    for i in nb.prange(uv.shape[0]):
        nx, ny, nz = nrm[i, 0], nrm[i, 1], nrm[i, 2]
        ln = math.sqrt(nx * nx + ny * ny + nz * nz)
        nx, ny, nz = nx / ln, ny / ln, nz / ln
        tx, ty, tz = tng[i, 0], tng[i, 1], tng[i, 2]
        d = tx * nx + ty * ny + tz * nz
        tx, ty, tz = tx - d * nx, ty - d * ny, tz - d * nz
        lt = math.sqrt(tx * tx + ty * ty + tz * tz)
        if lt > 1e-12:
            tx, ty, tz = tx / lt, ty / lt, tz / lt
        else:  # n × x, or n × z near ±x
            if abs(nx) < 0.99:
                tx, ty, tz = 0.0, nz, -ny
            else:
                tx, ty, tz = -nz, 0.0, nx
            lt = math.sqrt(tx * tx + ty * ty + tz * tz)
            tx, ty, tz = tx / lt, ty / lt, tz / lt
        f = tri[i]
        ux, uy, uz = der[f, 0, 0], der[f, 0, 1], der[f, 0, 2]
        sx, sy, sz = tx, ty, tz
        if mode == 1 or mitsuba:
            d = ux * nx + uy * ny + uz * nz
            ax, ay, az = ux - d * nx, uy - d * ny, uz - d * nz
            la = math.sqrt(ax * ax + ay * ay + az * az)
            if la > MIN_LENGTH:
                sx, sy, sz = ax / la, ay / la, az / la
        x = xf[0, 0] * uv[i, 0] + xf[0, 1] * uv[i, 1] + xf[0, 2]
        y = xf[1, 0] * uv[i, 0] + xf[1, 1] * uv[i, 1] + xf[1, 2]
        lam = np.log2(max(fp[i] * fp_scale, 1e-30)) if has_fp else 0.0
        if mode == 1:  # a bump map: Mitsuba's dp/du', dp/dv'
            gx = gy = 0.0
            if not nearest:
                gx, gy = _gradient(flat, offs, hs, ws, x, y, lam, wu, wv, lum)
            g0 = xf[0, 0] * gx + xf[1, 0] * gy
            g1 = xf[0, 1] * gx + xf[1, 1] * gy
            vx, vy, vz = der[f, 1, 0], der[f, 1, 1], der[f, 1, 2]
            k0 = g0 - (nx * ux + ny * uy + nz * uz)
            k1 = g1 - (nx * vx + ny * vy + nz * vz)
            ax, ay, az = ux + nx * k0, uy + ny * k0, uz + nz * k0
            bx, by, bz = vx + nx * k1, vy + ny * k1, vz + nz * k1
            px, py, pz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
            lp = math.sqrt(px * px + py * py + pz * pz)
            if lp > MIN_LENGTH:
                px, py, pz = px / lp, py / lp, pz / lp
            else:
                px, py, pz = nx, ny, nz
            if px * fnorm[f, 0] + py * fnorm[f, 1] + pz * fnorm[f, 2] < 0.0:
                px, py, pz = -px, -py, -pz
        else:  # a normal map: (2 c − 1) ⊙ factor in (s, b, n)
            w = 1.0
            if has_hand:
                w0 = 1.0 - bu[i] - bv[i]
                hv = w0 * hand[faces[f, 0]] + bu[i] * hand[faces[f, 1]] + bv[i] * hand[faces[f, 2]]
                w = -1.0 if hv < 0.0 else 1.0
            bx, by, bz = w * (ny * sz - nz * sy), w * (nz * sx - nx * sz), w * (nx * sy - ny * sx)
            cr, cg, cb = _pyramid(flat, offs, hs, ws, x, y, lam, wu, wv, nearest)
            lx, ly, lz = 2.0 * cr - factor[0], 2.0 * cg - factor[1], 2.0 * cb - factor[2]
            px, py, pz = lx * sx + ly * bx + lz * nx, lx * sy + ly * by + lz * ny, lx * sz + ly * bz + lz * nz
            lp = math.sqrt(px * px + py * py + pz * pz)
            if lp > 1e-12:
                px, py, pz = px / lp, py / lp, pz / lp
            else:
                px, py, pz = nx, ny, nz
        ox, oy, oz = views[i, 0], views[i, 1], views[i, 2]
        if mitsuba and px * ox + py * oy + pz * oz <= 0.0:  # facing away: mirrored about n
            d = 2.0 * (nx * px + ny * py + nz * pz)
            px, py, pz = d * nx - px, d * ny - py, d * nz - pz
        d = sx * px + sy * py + sz * pz
        ax, ay, az = sx - d * px, sy - d * py, sz - d * pz
        la = math.sqrt(ax * ax + ay * ay + az * az)
        if la <= 1e-9:  # p × (n × s)
            cx, cy, cz = ny * sz - nz * sy, nz * sx - nx * sz, nx * sy - ny * sx
            ax, ay, az = py * cz - pz * cy, pz * cx - px * cz, px * cy - py * cx
            la = max(math.sqrt(ax * ax + ay * ay + az * az), 1e-300)
        t_out[i, 0], t_out[i, 1], t_out[i, 2] = ax / la, ay / la, az / la
        p_out[i, 0], p_out[i, 1], p_out[i, 2] = px, py, pz
        d = 2.0 * (px * ox + py * oy + pz * oz)  # the equivalent view: M_n M_p v
        rx, ry, rz = d * px - ox, d * py - oy, d * pz - oz
        d = 2.0 * (nx * rx + ny * ry + nz * rz)
        e_out[i, 0], e_out[i, 1], e_out[i, 2] = d * nx - rx, d * ny - ry, d * nz - rz
        cos_d = nx * px + ny * py + nz * pz
        glo = 1.0
        if mitsuba:
            c = min(max(cos_d, 0.0), 1.0) * nt
            j = min(int(c), nt - 1)
            glo = table[j] + (table[j + 1] - table[j]) * (c - j)
            for jj in range(dirs.shape[0]):
                cl = nx * dirs[jj, 0] + ny * dirs[jj, 1] + nz * dirs[jj, 2]
                vis[i, jj] *= _g1(cl, cos_d) if cl > 0.0 else 0.0
        g_out[i] = glo
        for ch in range(3):
            r = 1.0
            if has_mom:
                e0 = _irr(mom, nx, ny, nz, ch)
                if e0 > RATIO_FLOOR * abs(mom[0, ch]) / 4.0:
                    r = min(max(_irr(mom, px, py, pz, ch) / e0, 0.0), RATIO_MAX)
            d_out[i, ch] = r * glo


def frame_terms(tex: Texture, uv: np.ndarray, footprint, normals: np.ndarray, tangents: np.ndarray,
                views: np.ndarray, tri: np.ndarray, bary_u: np.ndarray, bary_v: np.ndarray, faces: np.ndarray,
                handedness: np.ndarray | None, derivatives: np.ndarray, face_normals: np.ndarray,
                moments: np.ndarray | None, dirs: np.ndarray | None = None, vis: np.ndarray | None = None):
    """Everything ``render`` needs at normal-mapped primary hits, in one compiled pass: ``(perturbed normals,
    tangents, equivalent views, diffuse scale (P, 3), glossy scale (P,))`` and, with the ``mitsuba`` convention,
    the sharp lights' visibility ``vis (P, J)`` (toward ``dirs (J, 3)``) multiplied in place by the horizon cut and
    :func:`terminator`. The same as :func:`perturb`, :func:`equivalent_view` and :func:`tail_scales`
    (tests/test_normalmap.py holds them equal); the hits are faces ``tri`` of ``faces`` at barycentrics ``bary_u,
    bary_v``, with the per-face ``derivatives (F, 2, 3)``, ``face_normals (F, 3)`` and per-vertex
    ``handedness (V,)``."""
    n = uv.shape[0]
    p, t, e, dif, glo = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3)), np.empty(n)
    flat, offs, hs, ws, xf, fp_scale, wu, wv, nearest = tex.kernel_args()
    if footprint is None or len(tex.levels()) == 1:
        fp = np.zeros(0)
    else:
        fp = np.ascontiguousarray(np.broadcast_to(np.asarray(footprint, dtype=np.float64), (n,)))
    mitsuba = tex.convention == "mitsuba"
    dirs = np.zeros((0, 3)) if dirs is None or vis is None or not mitsuba else np.ascontiguousarray(dirs, np.float64)
    vis_arr = vis if vis is not None and dirs.shape[0] else np.zeros((n, 0), np.float32)
    f64 = lambda a: np.ascontiguousarray(a, dtype=np.float64)  # noqa: E731
    _frames_kernel(1 if tex.role == "bump" else 0, mitsuba, f64(uv), fp, f64(normals), f64(tangents), f64(views),
                   np.ascontiguousarray(tri, np.int64), f64(bary_u), f64(bary_v), np.ascontiguousarray(faces, np.int64),
                   np.zeros(0) if handedness is None or mitsuba else f64(handedness), f64(derivatives),
                   f64(face_normals), flat, offs, hs, ws, xf, fp_scale, wu, wv, nearest, f64(tex.factor),
                   np.asarray(LUMINANCE, np.float64), np.zeros((0, 3)) if moments is None else f64(moments),
                   _tail_table(), dirs, vis_arr, p, t, e, dif, glo)
    return p, t, e, dif, glo
