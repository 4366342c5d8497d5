"""Textures on a surface's ``(u, v)``: the image, how it is addressed, and how it is filtered.

A diffuse albedo multiplies the outgoing radiance, so the transport of a textured diffuse surface is precomputed
for a white surface and the texel colour is applied per pixel, exactly, at no cost to the light side. A
conductor's ``specular_reflectance`` multiplies its whole BRDF in the same way. Materials whose colour enters
the BRDF affinely alongside a white part (``plastic``, glTF's ``pbr``) are precomputed at the texture's mean
colour and the radiance is scaled per pixel by ``texel / mean`` (:data:`MODES`: ``"ratio"``): exact for the
diffuse part, and it tints the white specular part by the same ratio (an approximation that ``allfreq info``
names). See docs/textures.md.

Conventions (docs/conventions.md, "Texture coordinates"): ``(u, v) = (0, 0)`` is the image's top-left corner,
``u`` grows to the right and ``v`` downward (row 0 at the top, as glTF and Mitsuba 3 address their images); a
texel's centre is at ``((i + 1/2) / W, (j + 1/2) / H)``. A texture's ``transform`` maps the mesh's ``(u, v)``
to the image's: ``uv' = A [u, v, 1]`` (glTF's ``KHR_texture_transform``, Mitsuba's ``to_uv``).

Filtering (:meth:`Texture.sample`): bilinear within a level of a box-filtered mip pyramid, the level (and the
blend between two levels) taken from the footprint of each sample in texels, as renderers filter. Mitsuba's
``bitmap`` is bilinear without mip-maps and antialiases by its pixel samples: at magnification both agree, and
under minification the pyramid's box average is what many pixel samples converge to.

Examples
--------
>>> import numpy as np
>>> from allfreq.texture import Texture
>>> tex = Texture(np.array([[[255, 0, 0], [0, 255, 0]]], dtype=np.uint8), srgb=False, filter="nearest")
>>> tex.sample(np.array([[0.25, 0.5], [0.75, 0.5]])).round(3).tolist()
[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]
>>> tex.mean().round(3).tolist()
[0.5, 0.5, 0.0]
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from typing import Any

import numba as nb
import numpy as np

from .errors import SpecError
from .images import srgb_to_linear

__all__ = ["Texture", "WRAP_MODES", "FILTERS", "ROLES", "MODES", "uv_footprint_per_world", "vertex_footprints",
           "checkerboard", "MAX_TEXELS", "RATIO_FLOOR", "base_factor", "apply",
           "sample_footprints", "hit_coordinates", "face_table", "COLOUR_KEYS", "TexturedBRDF",
           "base_affine", "first", "fold_colour", "fold_texture", "emission", "colour_parts", "SCALE_TEXELS",
           "colour_key", "luminance", "LUMINANCE", "occlusion",
           "mix_texture", "scalar", "roughness_levels", "ROUGHNESS_LEVELS"]

#: Addressing outside [0, 1): glTF's REPEAT / MIRRORED_REPEAT / CLAMP_TO_EDGE, Mitsuba's repeat / mirror / clamp.
WRAP_MODES = ("repeat", "mirror", "clamp")
#: Within-level filters: ``bilinear`` (glTF LINEAR, Mitsuba's default) or ``nearest``.
FILTERS = ("bilinear", "nearest")
#: What a texture does: ``base_color`` multiplies the radiance reflected by the surface (or colours the material:
#: :func:`colour_parts`); ``emission`` is added; ``weight`` is a ``blendbsdf``'s weight (the luminance of its texels);
#: ``opacity`` cuts holes that rays pass through (Mitsuba's ``mask``, :mod:`allfreq.visibility.cutout`); ``normal``
#: is a tangent-space normal map and ``bump`` a height (:mod:`allfreq.normalmap`); ``occlusion`` (glTF's
#: ``occlusionTexture``, its ``strength`` the factor) darkens the environment's light the transport carries
#: (:func:`occlusion`); ``metallic`` and ``roughness`` are glTF's per-pixel metallic and roughness (the blue and
#: green channels of its metallic-roughness texture, times their factors; :func:`mix_texture`).
ROLES = ("base_color", "emission", "weight", "opacity", "normal", "bump", "occlusion", "metallic", "roughness")
#: How a base-colour texture meets the material (module docstring): ``scale`` (the BRDF is linear in it: the
#: transport is for a white surface) or ``ratio`` (precomputed at the mean colour, scaled by texel / mean).
MODES = ("scale", "ratio")
#: Largest texture accepted (texels): 16k × 16k.
MAX_TEXELS = 16384 * 16384
#: ``ratio`` mode: a channel whose mean is below this is left unscaled (its texels are all near zero too).
RATIO_FLOOR = 1e-6


def _down(level: np.ndarray) -> np.ndarray:
    """The next level of the pyramid: each texel the mean of the (up to) 2 × 2 texels it covers."""
    h, w = level.shape[:2]
    if h > 1:
        if h % 2:
            level = np.concatenate([level, level[-1:]], axis=0)
        level = 0.5 * (level[0::2] + level[1::2])
    if w > 1:
        if w % 2:
            level = np.concatenate([level, level[:, -1:]], axis=1)
        level = 0.5 * (level[:, 0::2] + level[:, 1::2])
    return level


_WRAP_CODE = {"repeat": 0, "mirror": 1, "clamp": 2}


@nb.njit(inline="always", cache=True)
def _wrap1(i, n, mode):
    if 0 <= i < n:  # inside: every mode leaves it (and skips an integer division, the lookup's costliest step)
        return i
    if mode == 0:
        return i % n
    if mode == 1:
        p = i % (2 * n)
        return p if p < n else 2 * n - 1 - p
    return min(max(i, 0), n - 1)


@nb.njit(inline="always", cache=True, fastmath=True)
def _cell(off, h, w, x, y, wu, wv):
    """The bilinear cell at texel coordinates ``(x, y)`` of one level: the flat offsets of its corners ``(i0, j0),
    (i1, j0), (i0, j1), (i1, j1)`` (wrapped) and the fractions ``fx, fy``."""
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = x - x0, y - y0
    i0, j0 = int(x0), int(y0)
    i1, j1 = _wrap1(i0 + 1, w, wu), _wrap1(j0 + 1, h, wv)
    i0, j0 = _wrap1(i0, w, wu), _wrap1(j0, h, wv)
    return (off + 3 * (j0 * w + i0), off + 3 * (j0 * w + i1), off + 3 * (j1 * w + i0), off + 3 * (j1 * w + i1),
            fx, fy)


@nb.njit(inline="always", cache=True, fastmath=True)
def _texel(flat, off, h, w, x, y, wu, wv, nearest):
    """The (bilinear or nearest) lookup ``(r, g, b)`` at texel coordinates ``(x, y)`` of one level."""
    if nearest:
        i = _wrap1(int(np.floor(x + 0.5)), w, wu)
        j = _wrap1(int(np.floor(y + 0.5)), h, wv)
        q = off + 3 * (j * w + i)
        return flat[q], flat[q + 1], flat[q + 2]
    a, b, cc, d, fx, fy = _cell(off, h, w, x, y, wu, wv)
    w00, w01, w10, w11 = (1.0 - fx) * (1.0 - fy), fx * (1.0 - fy), (1.0 - fx) * fy, fx * fy
    return (w00 * flat[a] + w01 * flat[b] + w10 * flat[cc] + w11 * flat[d],
            w00 * flat[a + 1] + w01 * flat[b + 1] + w10 * flat[cc + 1] + w11 * flat[d + 1],
            w00 * flat[a + 2] + w01 * flat[b + 2] + w10 * flat[cc + 2] + w11 * flat[d + 2])


@nb.njit(inline="always", cache=True, fastmath=True)
def _pyramid(flat, offs, hs, ws, x, y, lam, wu, wv, nearest):
    """``(r, g, b)`` of the pyramid ``flat`` (levels at ``offs``, ``hs × ws``) at image ``(x, y)`` and level ``lam``
    (blended linearly between the two nearest levels)."""
    top = len(offs) - 1
    lv = min(max(lam, 0.0), float(top))
    lo = int(lv)
    f = lv - lo
    r = g = b = 0.0
    for k in range(2):
        level = lo + k
        weight = 1.0 - f if k == 0 else f
        if level > top or weight <= 0.0:
            continue
        h, w = hs[level], ws[level]
        tr, tg, tb = _texel(flat, offs[level], h, w, x * w - 0.5, y * h - 0.5, wu, wv, nearest)
        r += weight * tr
        g += weight * tg
        b += weight * tb
    return r, g, b


@nb.njit(parallel=True, cache=True, fastmath=True)
def _trilinear(flat, offs, hs, ws, uv, xf, fp, fp_scale, wu, wv, nearest, out, mul, add, modulate):
    """The pyramid at ``xf · uv`` (a 2 × 3 affine map) and the level ``log2(fp · fp_scale)`` (``fp (P,)``; empty:
    level 0): into ``out (P, 3)``, or with ``modulate`` multiplying ``out`` by ``texel · mul + add`` (``(3,)``
    each: the view side's base-colour step, in place)."""
    has_fp = fp.shape[0] == uv.shape[0]
    for p in nb.prange(uv.shape[0]):
        x = xf[0, 0] * uv[p, 0] + xf[0, 1] * uv[p, 1] + xf[0, 2]
        y = xf[1, 0] * uv[p, 0] + xf[1, 1] * uv[p, 1] + xf[1, 2]
        lam = np.log2(max(fp[p] * fp_scale, 1e-30)) if has_fp else 0.0
        r, g, b = _pyramid(flat, offs, hs, ws, x, y, lam, wu, wv, nearest)
        if modulate:
            out[p, 0] *= r * mul[0] + add[0]
            out[p, 1] *= g * mul[1] + add[1]
            out[p, 2] *= b * mul[2] + add[2]
        else:
            out[p, 0], out[p, 1], out[p, 2] = r, g, b


@nb.njit(inline="always", cache=True, fastmath=True)
def _hit_one(table, tri, u, v, d, t, scale, p):
    """``(u, v, footprint)`` of primary hit ``p`` (:func:`sample_footprints`) from its face's row of ``table``
    (:func:`face_table`)."""
    r = table[tri[p]]
    w0 = 1.0 - u[p] - v[p]
    hu = w0 * r[0] + u[p] * r[2] + v[p] * r[4]
    hv = w0 * r[1] + u[p] * r[3] + v[p] * r[5]
    cos = abs(d[p, 0] * r[6] + d[p, 1] * r[7] + d[p, 2] * r[8])
    return hu, hv, t[p] * scale / np.sqrt(max(cos, 0.05)) * r[9]


@nb.njit(parallel=True, cache=True, fastmath=True)
def _hit_modulate(table, tri, u, v, d, t, scale, flat, offs, hs, ws, xf, fp_scale, wu, wv, nearest, out, mul, add):
    """The base-colour step at primary hits in one pass: each hit's texture coordinates and footprint
    (:func:`_hit_one`), its trilinear texel, ``out[p] *= texel · mul + add``."""
    for p in nb.prange(tri.shape[0]):
        hu, hv, fp = _hit_one(table, tri, u, v, d, t, scale, p)
        x = xf[0, 0] * hu + xf[0, 1] * hv + xf[0, 2]
        y = xf[1, 0] * hu + xf[1, 1] * hv + xf[1, 2]
        r, g, b = _pyramid(flat, offs, hs, ws, x, y, np.log2(max(fp * fp_scale, 1e-30)), wu, wv, nearest)
        out[p, 0] *= r * mul[0] + add[0]
        out[p, 1] *= g * mul[1] + add[1]
        out[p, 2] *= b * mul[2] + add[2]


_ONES, _ZEROS = np.ones(3), np.zeros(3)
#: What ``info`` says of a normal or bump map (allfreq.normalmap): what is per pixel, what stays per vertex.
_FRAME_NOTE = ("per pixel: the sharp lights, suns and window in the perturbed frame; the transport's light maps stay "
               "in the vertex's frame: 1.6-2.7% from the exact per-pixel reference in bench relief, docs/textures.md")


def _convention(tex) -> str:
    if tex.convention == "mitsuba":
        return ("Mitsuba's: the face's dp/du, a normal facing away from the view mirrored, the bump-terminator "
                "shadowing")
    return "glTF's: the mesh's tangents and their handedness"


@dataclass
class Texture:
    """An image on a surface, with its addressing and filtering.

    Attributes
    ----------
    texels : (H, W, 3) uint8, uint16, float16 or float32
        The image as it was stored in its file (lossless): integers are ``srgb``-encoded or linear, floats are
        linear.
    srgb : bool
        Integer texels are sRGB-encoded (decoded to linear on lookup); ignored for float texels.
    wrap : (str, str)
        :data:`WRAP_MODES` along ``u`` and ``v``.
    filter : str
        :data:`FILTERS`.
    mipmap : bool
        Filter minified lookups from the pyramid (else level 0 only).
    transform : (3, 3) float64
        ``uv' = transform @ [u, v, 1]`` (the last row is ``[0, 0, 1]``).
    factor : (3,) float64
        Multiplies every texel (glTF's ``baseColorFactor`` / ``emissiveFactor`` × strength, Mitsuba's ``scale``).
    role : str
        :data:`ROLES`.
    mode : str
        :data:`MODES` (``base_color`` only).
    uv_set : int
        The texture-coordinate set it reads (0: the mesh's ``uvs``).
    source : str
        Where it came from (a file name, ``checkerboard``): shown by ``allfreq info``.
    convention : str
        How a normal or bump map is applied (:data:`allfreq.normalmap.CONVENTIONS`): ``gltf`` or ``mitsuba``.
    """

    texels: np.ndarray
    srgb: bool = True
    wrap: tuple[str, str] = ("repeat", "repeat")
    filter: str = "bilinear"
    mipmap: bool = True
    transform: np.ndarray = field(default_factory=lambda: np.eye(3))
    factor: np.ndarray = field(default_factory=lambda: np.ones(3))
    role: str = "base_color"
    mode: str = "scale"
    uv_set: int = 0
    source: str = ""
    convention: str = "gltf"

    def __post_init__(self) -> None:
        t = np.asarray(self.texels)
        if t.ndim == 2:
            t = t[..., None]
        if t.ndim != 3 or t.shape[2] not in (1, 2, 3, 4) or t.shape[0] < 1 or t.shape[1] < 1:
            raise SpecError(f"texture {self.source or ''}: texels of shape {t.shape} (expected H × W × 1 to 4)")
        if t.shape[0] * t.shape[1] > MAX_TEXELS:
            raise SpecError(f"texture {self.source}: {t.shape[1]}x{t.shape[0]} is larger than 16384x16384")
        self.channels = int(t.shape[2])  # as stored (a normal map needs 3)
        if t.shape[2] in (1, 2):
            t = np.repeat(t[..., :1], 3, axis=2)
        t = t[..., :3]
        if t.dtype not in (np.uint8, np.uint16, np.float16, np.float32):
            t = t.astype(np.float32)
        self.texels = np.ascontiguousarray(t)
        self.wrap = tuple(str(w) for w in self.wrap)  # type: ignore[assignment]
        if len(self.wrap) != 2 or any(w not in WRAP_MODES for w in self.wrap):
            raise SpecError(f"texture {self.source}: wrap modes {self.wrap} (allowed: {', '.join(WRAP_MODES)})")
        if self.filter not in FILTERS:
            raise SpecError(f"texture {self.source}: filter {self.filter!r} (allowed: {', '.join(FILTERS)})")
        if self.convention not in ("gltf", "mitsuba"):
            raise SpecError(f"texture {self.source}: convention {self.convention!r} is not known (gltf, mitsuba)")
        if self.role not in ROLES or self.mode not in MODES:
            raise SpecError(f"texture {self.source}: role {self.role!r} / mode {self.mode!r} is not known")
        self.transform = np.asarray(self.transform, dtype=np.float64).reshape(3, 3)
        self.factor = np.broadcast_to(np.asarray(self.factor, dtype=np.float64), (3,)).copy()
        if not (np.isfinite(self.factor).all() and np.isfinite(self.transform).all()):
            raise SpecError(f"texture {self.source}: factor and transform must be finite")
        self._levels: list[np.ndarray] | None = None
        self._flat_cache = None
        self._mean: np.ndarray | None = None

    # ---------------------------------------------------------------------------------------- values
    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)`` in texels."""
        return int(self.texels.shape[1]), int(self.texels.shape[0])

    @property
    def colour_space(self) -> str:
        return "sRGB" if self.srgb and self.texels.dtype.kind == "u" else "linear"

    def linear(self) -> np.ndarray:
        """Level 0 as linear RGB float32 ``(H, W, 3)``, times :attr:`factor`."""
        return self.levels()[0]

    def levels(self) -> list[np.ndarray]:
        """The box-filtered mip pyramid, linear float32, level 0 first (down to 1 × 1); one level without
        :attr:`mipmap`."""
        if self._levels is None:
            t = self.texels
            if t.dtype.kind == "u":
                x = t.astype(np.float64) / float(np.iinfo(t.dtype).max)
                x = srgb_to_linear(x) if self.srgb else x
            else:
                x = t.astype(np.float64)
            x = (x * self.factor).astype(np.float32)
            levels = [x]
            while self.mipmap and max(levels[-1].shape[:2]) > 1:
                levels.append(_down(levels[-1]).astype(np.float32))
            self._levels = levels
        return self._levels

    def set_factor(self, factor) -> None:
        """Replace :attr:`factor` (the cached pyramid is made again)."""
        self.factor = np.broadcast_to(np.asarray(factor, dtype=np.float64), (3,)).copy()
        self._levels = self._flat_cache = self._mean = None

    def mean(self) -> np.ndarray:
        """The linear mean colour ``(3,)`` over the image (times :attr:`factor`)."""
        if self._mean is None:
            self._mean = self.linear().reshape(-1, 3).astype(np.float64).mean(axis=0)
        return self._mean.copy()

    def image_uv(self, uv: np.ndarray) -> np.ndarray:
        """The mesh's ``uv (P, 2)`` through :attr:`transform`."""
        uv = np.asarray(uv, dtype=np.float64)
        if np.array_equal(self.transform, np.eye(3)):
            return uv
        return uv @ self.transform[:2, :2].T + self.transform[:2, 2]

    def sample(self, uv: np.ndarray, footprint: np.ndarray | float | None = None) -> np.ndarray:
        """Linear RGB ``(P, 3)`` float64 at the mesh coordinates ``uv (P, 2)``.

        ``footprint`` ``(P,)`` (or a scalar) is each lookup's width in the image's ``(u, v)`` (before
        :attr:`transform`'s scale, which is applied here): the level is ``log2(footprint · max(W, H))``, blended
        linearly between the two nearest levels (trilinear). ``None`` or 0: level 0 (a point sample).
        """
        uv = np.atleast_2d(uv)
        out = np.empty((uv.shape[0], 3))
        self._lookup(uv, footprint, out, None)
        return out

    def modulate(self, out: np.ndarray, uv: np.ndarray, footprint: np.ndarray | float | None,
                 mul: np.ndarray, add: np.ndarray) -> None:
        """``out (P, 3) *= sample(uv, footprint) · mul + add``, in place and in one compiled pass (the view side's
        base-colour step: :func:`base_affine` gives ``mul`` and ``add``)."""
        self._lookup(np.atleast_2d(uv), footprint, out, (mul, add))

    def kernel_args(self) -> tuple:
        """``(flat, offs, hs, ws, xf (2, 3), footprint scale, wrap u, wrap v, nearest)``: what the compiled lookups
        take (the pyramid flattened, the transform's affine part, ``sqrt|det| · max(W, H)``)."""
        xf = np.ascontiguousarray(self.transform[:2], dtype=np.float64)
        a, b, c, d = xf[0, 0], xf[0, 1], xf[1, 0], xf[1, 1]
        fp_scale = (math.sqrt(abs(a * d - b * c)) or 1.0) * max(self.size)
        return (*self._flat(), xf, fp_scale, _WRAP_CODE[self.wrap[0]], _WRAP_CODE[self.wrap[1]],
                self.filter == "nearest")

    def _lookup(self, uv, footprint, out, affine) -> None:
        uv = np.ascontiguousarray(uv, dtype=np.float64)
        if footprint is None or len(self.levels()) == 1:
            fp = np.zeros(0)
        else:
            fp = np.ascontiguousarray(np.broadcast_to(np.asarray(footprint, dtype=np.float64), (uv.shape[0],)))
        flat, offs, hs, ws, xf, fp_scale, wu, wv, nearest = self.kernel_args()
        mul, add = (_ONES, _ZEROS) if affine is None else (np.asarray(affine[0], np.float64),
                                                            np.asarray(affine[1], np.float64))
        _trilinear(flat, offs, hs, ws, uv, xf, fp, fp_scale, wu, wv, nearest, out, mul, add, affine is not None)

    def _flat(self):
        """The pyramid as one flat float32 array with each level's offset and size (for :func:`_trilinear`)."""
        if self._flat_cache is None:
            levels = self.levels()
            sizes = [lv.size for lv in levels]
            offs = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
            self._flat_cache = (np.concatenate([lv.reshape(-1) for lv in levels]).astype(np.float32), offs,
                                np.array([lv.shape[0] for lv in levels], np.int64),
                                np.array([lv.shape[1] for lv in levels], np.int64))
        return self._flat_cache

    # ---------------------------------------------------------------------------------------- storage
    def meta(self) -> dict[str, Any]:
        """Everything but the texels, as JSON (kept in the ``.prt``)."""
        out = {"srgb": bool(self.srgb), "wrap": list(self.wrap), "filter": self.filter, "mipmap": bool(self.mipmap),
               "transform": self.transform.tolist(), "factor": self.factor.tolist(), "role": self.role,
               "mode": self.mode, "uv_set": int(self.uv_set), "source": self.source,
               "size": list(self.size), "dtype": str(self.texels.dtype), "mean": self.mean().tolist()}
        if self.role in ("normal", "bump"):
            out["convention"] = self.convention
        return out

    @classmethod
    def from_meta(cls, meta: dict[str, Any], texels: np.ndarray) -> Texture:
        return cls(texels, bool(meta.get("srgb", True)), tuple(meta.get("wrap", ("repeat", "repeat"))),
                   str(meta.get("filter", "bilinear")), bool(meta.get("mipmap", True)),
                   np.asarray(meta.get("transform", np.eye(3))), np.asarray(meta.get("factor", np.ones(3))),
                   str(meta.get("role", "base_color")), str(meta.get("mode", "scale")), int(meta.get("uv_set", 0)),
                   str(meta.get("source", "")), str(meta.get("convention", "gltf")))

    def content_hash(self) -> str:
        h = hashlib.sha256(np.ascontiguousarray(self.texels).tobytes())
        h.update(repr(sorted((k, v) for k, v in self.meta().items() if k != "mean")).encode())
        return h.hexdigest()

    def describe(self, parts: bool = False) -> str:
        """One line for ``allfreq info`` (``parts``: the object's material takes it through its colour parts)."""
        w, h = self.size
        what = {"base_color": "base colour (" + ("the colour of the material's parts)" if parts else
                                                 "× the radiance reflected" + (")" if self.mode == "scale" else
                                                                                 ", texel / mean: approximate)")),
                "emission": "emission (added; lights no other surface)",
                "weight": "blend weight (its luminance mixes the blend's materials per pixel)",
                "opacity": "opacity (a cut-out: rays pass where it is below 1/2)",
                "normal": f"normal map (tangent space, xy × {self.factor[0]:g}, " + _convention(self) + "; "
                          + _FRAME_NOTE + ")",
                "bump": f"bump map (height × {self.factor[0]:g}, {_convention(self)}; {_FRAME_NOTE})",
                "metallic": f"metallic (× {self.factor[0]:g}): per pixel, exact in the colour parts' weights",
                "roughness": f"roughness (glTF's; Mitsuba's alpha) (× {self.factor[0]:g}): per pixel, exact in the "
                             "sharp lights and the reference; the tail blends the nearest two of its roughness "
                             "levels; no near-mirror window",
                "occlusion": f"occlusion (strength {self.factor[0]:g}): multiplies the environment's light (the "
                             "transport's tail and the near-mirror window), not the sharp lights or suns (as glTF "
                             "viewers apply it to image-based light, not to punctual lights)"}[self.role]
        return (f"{self.source or 'texture'} {w}x{h} {self.colour_space} {self.texels.dtype}, {what}, "
                f"{self.filter}{' + mip-maps' if self.mipmap else ''}, wrap {'/'.join(self.wrap)}")


def checkerboard(color0, color1, resolution: int = 64) -> np.ndarray:
    """Mitsuba 3's ``checkerboard`` baked on ``resolution²`` float32 texels: ``color0`` where ``u mod 1`` and
    ``v mod 1`` are both below or both above 1/2, else ``color1``. With an even resolution every texel lies in one
    square, so the bake is exact under ``nearest`` filtering and its pyramid is the exact box filter of the
    pattern at every level that halves a square."""
    if resolution < 2 or resolution % 2:
        raise SpecError(f"checkerboard bake resolution {resolution} must be even and at least 2")
    c0 = np.broadcast_to(np.asarray(color0, dtype=np.float32), (3,))
    c1 = np.broadcast_to(np.asarray(color1, dtype=np.float32), (3,))
    half = np.arange(resolution) >= resolution // 2
    same = half[:, None] == half[None, :]
    return np.where(same[..., None], c0, c1).astype(np.float32)


def _uv_areas(faces: np.ndarray, uvs: np.ndarray) -> np.ndarray:
    """Each triangle's area in ``(u, v)``, ``(F,)``."""
    w0, w1, w2 = (uvs[faces[:, i]] for i in range(3))
    e1, e2 = w1 - w0, w2 - w0
    return 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])


def uv_footprint_per_world(vertices: np.ndarray, faces: np.ndarray, uvs: np.ndarray) -> np.ndarray:
    """Per face ``(F,)``: how many units of ``(u, v)`` one unit of length on the surface spans, the square root
    of the ratio of the triangle's area in ``(u, v)`` to its area in space (0 for degenerate triangles)."""
    p0, p1, p2 = (vertices[faces[:, i]] for i in range(3))
    area = 0.5 * np.linalg.norm(np.cross(p1 - p0, p2 - p0), axis=1)
    uv_area = _uv_areas(faces, uvs)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(area > 0, np.sqrt(uv_area / np.maximum(area, 1e-300)), 0.0)


def vertex_footprints(faces: np.ndarray, uvs: np.ndarray, n_vertices: int) -> np.ndarray:
    """Per vertex ``(V,)``: the width in ``(u, v)`` of the surface a vertex stands for, the square root of a third
    of the ``(u, v)`` area of its triangles (each triangle's area split among its three corners)."""
    uv_area = _uv_areas(faces, uvs)
    acc = np.zeros(n_vertices)
    for i in range(3):
        np.add.at(acc, faces[:, i], uv_area / 3.0)
    return np.sqrt(acc)


def base_affine(tex: Texture) -> tuple[np.ndarray, np.ndarray]:
    """``(scale (3,), offset (3,))``: the base-colour factor is ``texel · scale + offset`` (the texel with its
    factor). ``scale`` mode: ``(1, 0)``; ``ratio``: ``1 / mean`` (the mean clipped to [0, 1], as the material's
    colour is), and ``(0, 1)`` in a channel whose mean is below :data:`RATIO_FLOOR` (left unscaled)."""
    if tex.mode == "scale":
        return np.ones(3), np.zeros(3)
    m = np.clip(tex.mean(), 0.0, 1.0)
    live = m > RATIO_FLOOR
    return np.where(live, 1.0 / np.maximum(m, RATIO_FLOOR), 0.0), np.where(live, 0.0, 1.0)


def base_factor(tex: Texture, uv: np.ndarray, footprint: np.ndarray | float | None = None) -> np.ndarray:
    """What the radiance reflected at ``uv (P, 2)`` is multiplied by, ``(P, 3)``: the texel colour (``scale``), or
    texel / mean (``ratio``: the material was precomputed at the mean; :func:`base_affine`)."""
    c = tex.sample(uv, footprint)
    if tex.mode == "scale":
        return c
    scale, offset = base_affine(tex)
    return c * scale + offset


def has_vertex_colours(colors: np.ndarray | None, start: int, stop: int) -> bool:
    """Whether the vertices ``start:stop`` of ``colors (V, 3)`` (vertex-colour factors, or None) differ from 1."""
    return colors is not None and not np.allclose(colors[start:stop], 1.0)


def first(textures: list, role: str) -> Texture | None:
    """The texture of ``role`` (``base_color``, ``emission``) among ``textures``, or None."""
    return next((t for t in textures if t.role == role), None)


def colour_key(spec: dict[str, Any]) -> str | None:
    """The parameter a base-colour texture stands for in a material spec (:data:`COLOUR_KEYS`), a dotted path into
    a ``blendbsdf``'s coloured material (``bsdf_1.diffuse_reflectance``), or None."""
    if spec.get("type") == "blendbsdf":
        child = spec.get("coloured", "none")
        sub = colour_key(spec[child]) if child != "none" else None
        return None if sub is None else f"{child}.{sub}"
    return COLOUR_KEYS.get(spec.get("type"))


def _set_path(spec: dict[str, Any], key: str, value) -> dict[str, Any]:
    head, _, rest = key.partition(".")
    return spec | {head: _set_path(spec[head], rest, value) if rest else value}


def _get_path(spec: dict[str, Any], key: str, default=1.0):
    v: Any = spec
    for k in key.split("."):
        if not isinstance(v, dict) or k not in v:
            return default
        v = v[k]
    return v


def fold_colour(spec: dict[str, Any], colour) -> dict[str, Any]:
    """``spec`` with its colour parameter (:func:`colour_key`) multiplied by ``colour`` (clipped to [0, 1]): a
    texture or vertex colours that cannot be applied per pixel, kept as their mean."""
    key = colour_key(spec)
    if key is None:
        return spec
    old = np.broadcast_to(np.asarray(_get_path(spec, key), dtype=np.float64), 3)
    return _set_path(spec, key, [float(x) for x in np.clip(old * np.asarray(colour, dtype=np.float64), 0, 1)])


def fold_texture(spec: dict[str, Any], tex: Texture) -> dict[str, Any]:
    """``spec`` with a texture that cannot be applied per pixel folded in as its mean: a ``scale`` base-colour
    texture's material is white (its mean is the colour); a ``ratio`` one's already holds the mean; a blend's
    weight texture becomes its mean luminance."""
    if tex.role == "weight":
        return spec | {"weight": float(np.clip(luminance(tex.mean()), 0, 1))}
    return spec if tex.mode == "ratio" or tex.role != "base_color" else fold_colour(spec, tex.mean())


#: Rec. 709 luminance of linear RGB: what Mitsuba's ``eval_1`` reads of an RGB texture (a blend's weight).
LUMINANCE = np.array([0.2126, 0.7152, 0.0722])


def luminance(rgb: np.ndarray) -> np.ndarray:
    return np.asarray(rgb, dtype=np.float64) @ LUMINANCE


def apply(textures: list, out: np.ndarray, uv: np.ndarray | None, footprint: np.ndarray | float | None = None,
          factors: np.ndarray | None = None) -> None:
    """The view side's texture step, in place on the reflected radiance ``out (P, 3)`` of one object's surface
    points at ``uv (P, 2)``: times the vertex colours' ``factors (P, 3)`` (interpolated; :attr:`Mesh.colors
    <allfreq.mesh.Mesh.colors>`) and the base colour (:func:`base_factor`), plus the emission."""
    if factors is not None:
        out *= factors
    if uv is None:
        return
    base = first(textures, "base_color")
    if base is not None:
        base.modulate(out, uv, footprint, *base_affine(base))
    emit = emission(textures, uv, footprint)
    if emit is not None:
        out += emit


def mix_texture(textures: list) -> Texture | None:
    """The texture of a material's per-pixel blend weight: a ``blendbsdf``'s ``weight``, or glTF's ``metallic``
    (the colour parts' ``f0`` weights read it as the metallic: :mod:`allfreq.brdf.parts`); None."""
    return first(textures, "weight") or first(textures, "metallic")


def scalar(tex: Texture | None, uv: np.ndarray | None, footprint, count: int, default: float) -> np.ndarray:
    """``(count,)`` a one-channel texture's value (the luminance of its texels, clipped to [0, 1]) at ``uv``, or
    ``default`` everywhere without the texture or coordinates."""
    if tex is None or uv is None:
        return np.full(count, float(default))
    return np.clip(luminance(tex.sample(uv, footprint)), 0.0, 1.0)


def occlusion(textures: list, uv: np.ndarray, footprint: np.ndarray | float | None = None) -> np.ndarray | None:
    """``(P,)`` what the transport's light is multiplied by at ``uv``, ``1 + s (o − 1)`` for the occlusion ``o`` (the
    texel's first channel) and strength ``s`` (the texture's factor: ``1 − s + sample``), as glTF says; None
    without an occlusion texture. As glTF viewers apply it to image-based light and not to punctual lights, it
    multiplies the environment's light (the tail through the transport, its bounce included, and the near-mirror
    window) and not the sharp lights or suns, which are shaded apart (:func:`allfreq.viewside.shade_points`)."""
    tex = first(textures, "occlusion")
    if tex is None:
        return None
    return 1.0 - tex.factor[0] + tex.sample(uv, footprint)[:, 0]


def emission(textures: list, uv: np.ndarray, footprint: np.ndarray | float | None = None) -> np.ndarray | None:
    """The emitted radiance ``(P, 3)`` at ``uv``, or None without an emission texture (it lights nothing else)."""
    emit = first(textures, "emission")
    return None if emit is None else emit.sample(uv, footprint)


#: The material parameter a base-colour texture stands for, by model.
COLOUR_KEYS = {"diffuse": "reflectance", "roughconductor": "specular_reflectance", "plastic": "diffuse_reflectance",
               "pbr": "base_color", "blinnphong": "kd", "principled": "base_color"}
#: Texels of the pyramid level the parts' row scales are measured on (:func:`colour_parts`): at most 64 × 64.
SCALE_TEXELS = 64 * 64


def colour_parts(brdf, textures: list, vertex_colours: np.ndarray | None = None):
    """The colour parts (:class:`allfreq.brdf.parts.ColourParts`) of an object whose material varies over its
    surface, or None: a ``ratio`` base-colour texture, or vertex colours, on a material that is a sum of parts in
    its colour (:meth:`allfreq.brdf.BRDF.colour_parts`: ``plastic``, ``pbr``, ``blinnphong``, a ``blendbsdf``'s
    coloured material), or a ``blendbsdf`` with a ``weight`` texture. The parts' row scales are the RMS of each
    weight over the textures' texels (a pyramid level of at most :data:`SCALE_TEXELS`), times the vertex colours'
    factors where there are some."""
    from .brdf.parts import ColourParts, Weight

    base = first(textures, "base_color")
    mix_tex, rough_tex = mix_texture(textures), first(textures, "roughness")
    ratio_base = base is not None and base.mode == "ratio"
    varies = ratio_base or mix_tex is not None or rough_tex is not None or (
        vertex_colours is not None and not np.allclose(vertex_colours, 1.0))
    gltf = brdf.spec.get("type") == "pbr" and (mix_tex is not None or rough_tex is not None)
    if gltf or (rough_tex is not None and hasattr(brdf, "textured_parts")):
        # glTF's metallic and roughness per pixel (its parts in (c, m)), or Mitsuba's textured alpha: roughness levels
        dec = brdf.textured_parts(roughness_levels(rough_tex))
    else:
        dec = brdf.colour_parts() if varies else None
    key = colour_key(brdf.spec)
    if dec is None or (dec.key != key and not (dec.key == "weight" and key is None)):
        return None
    if len(dec.weights) == 1 and dec.weights[0] == Weight(colour="c"):
        return None  # linear in its colour (diffuse, a conductor): the colour scales the whole BRDF, exactly
    colour = np.ones(3) if key is None else np.broadcast_to(np.asarray(_get_path(brdf.spec, key), np.float64), 3)
    ratio = np.ones((1, 3))
    if ratio_base:
        level = _scale_level(base)
        ratio = level.reshape(-1, 3).astype(np.float64) * base_affine(base)[0] + base_affine(base)[1]
    if vertex_colours is not None:  # a sample of them (64 beside a texture's level, else 4096)
        vc = np.asarray(vertex_colours, dtype=np.float64)
        vc = vc[:: max(1, len(vc) // (64 if ratio.shape[0] > 1 else 4096))]
        ratio = (ratio[:, None, :] * vc[None]).reshape(-1, 3)
    nominal_mix = float(brdf.spec.get("metallic" if gltf else "weight", 0.5))
    nominal_rough = brdf.nominal_rough() if hasattr(brdf, "nominal_rough") else 0.5
    mix = rough = None
    if mix_tex is not None or rough_tex is not None:  # every (weight, roughness) texel against a sample of colours
        w = None if mix_tex is None else np.clip(luminance(_scale_level(mix_tex).reshape(-1, 3)), 0.0, 1.0)
        g = None if rough_tex is None else np.clip(luminance(_scale_level(rough_tex).reshape(-1, 3)), 0.0, 1.0)
        if w is not None and g is not None and w.size != g.size:  # different images: every pair of a sample
            w, g = np.repeat(w[:: max(1, w.size // 64)], min(g.size, 64)), np.tile(g[:: max(1, g.size // 64)],
                                                                                   min(w.size, 64))
        size = (w if w is not None else g).size
        w = np.full(size, nominal_mix) if w is None else w
        g = np.full(size, nominal_rough) if g is None else g
        ratio = ratio[:: max(1, ratio.shape[0] // 64)]
        mix, rough = np.tile(w, ratio.shape[0]), np.tile(g, ratio.shape[0])
        ratio = np.repeat(ratio, size, axis=0)
    parts = ColourParts(dec.weights, colour, decomposition=dec, mix=nominal_mix, rough=nominal_rough)
    beta = parts.at(ratio, mix, rough)
    parts.scales = np.sqrt(np.mean(beta * beta, axis=(0, 2)))
    return parts


#: Roughness levels a glTF roughness texture is held at in the tail (the measured choice: docs/textures.md).
ROUGHNESS_LEVELS = 3
#: A roughness texture whose texels span less than this is held at one level (its mean): exact.
ROUGHNESS_SPAN = 0.02


def roughness_levels(tex: Texture | None) -> list[float] | None:
    """The roughness levels of a roughness texture's tail (:data:`ROUGHNESS_LEVELS`, evenly over its texels'
    range; one, their mean, where they span less than :data:`ROUGHNESS_SPAN`), or None without a texture."""
    if tex is None:
        return None
    r = np.clip(luminance(_scale_level(tex).reshape(-1, 3)), 0.0, 1.0)
    lo, hi = float(r.min()), float(r.max())
    if hi - lo < ROUGHNESS_SPAN or ROUGHNESS_LEVELS < 2:
        return [float(r.mean())]
    return [float(x) for x in np.linspace(lo, hi, ROUGHNESS_LEVELS)]


def _scale_level(tex: Texture) -> np.ndarray:
    """The texture's first pyramid level of at most :data:`SCALE_TEXELS` texels."""
    return next(lv for lv in tex.levels() if lv.shape[0] * lv.shape[1] <= SCALE_TEXELS)


def face_table(vertices: np.ndarray, faces: np.ndarray, uvs: np.ndarray) -> np.ndarray:
    """What the primary hits' texture lookups read of each face, one row of ``(F, 10)`` float64 per face: the
    corners' ``(u, v)`` (6), the unit face normal (3) and :func:`uv_footprint_per_world` (1). One row is one
    cache line or two: a hit reads its face in one place (not from four arrays and three vertex rows)."""
    v = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    uvs = np.asarray(uvs, dtype=np.float64)
    fn = np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]])
    fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-300)
    return np.ascontiguousarray(np.concatenate([uvs[faces].reshape(-1, 6), fn,
                                                uv_footprint_per_world(v, faces, uvs)[:, None]], axis=1))


@nb.njit(parallel=True, cache=True, fastmath=True)
def _hit_uv(table, tri, u, v, d, t, scale, uv_out, fp_out):
    """Texture coordinates and footprints of primary hits (:func:`sample_footprints`, one pass)."""
    for p in nb.prange(tri.shape[0]):
        uv_out[p, 0], uv_out[p, 1], fp_out[p] = _hit_one(table, tri, u, v, d, t, scale, p)


def _hit_arrays(tri, u, v, d, t) -> tuple:
    return (np.ascontiguousarray(tri, dtype=np.int64), np.ascontiguousarray(u, dtype=np.float64),
            np.ascontiguousarray(v, dtype=np.float64), np.ascontiguousarray(d, dtype=np.float64),
            np.ascontiguousarray(t, dtype=np.float64))


def hit_coordinates(table: np.ndarray, tri: np.ndarray, u: np.ndarray, v: np.ndarray, d: np.ndarray, t: np.ndarray,
                    pixel_angle: float, samples: int) -> tuple[np.ndarray, np.ndarray]:
    """``(uv (P, 2), footprint (P,))`` of the hits ``tri, u, v`` (barycentrics of the second and third corners)
    of the rays ``d (P, 3)`` at distances ``t (P,)`` on the faces of ``table`` (:func:`face_table`): the
    interpolated texture coordinates and :func:`sample_footprints`, in one compiled pass."""
    n = tri.shape[0]
    uv, fp = np.empty((n, 2)), np.empty(n)
    _hit_uv(table, *_hit_arrays(tri, u, v, d, t), pixel_angle / math.sqrt(max(samples, 1)), uv, fp)
    return uv, fp


def modulate_hits(tex: Texture, out: np.ndarray, table: np.ndarray, tri: np.ndarray, u: np.ndarray, v: np.ndarray,
                  d: np.ndarray, t: np.ndarray, pixel_angle: float, samples: int) -> None:
    """``out (P, 3) *=`` the base-colour factor (:func:`base_factor`) at the hits ``tri, u, v`` of the rays
    ``d`` at ``t``: :func:`hit_coordinates` and the lookup fused into one compiled pass (no coordinate arrays)."""
    mul, add = base_affine(tex)
    _hit_modulate(table, *_hit_arrays(tri, u, v, d, t), pixel_angle / math.sqrt(max(samples, 1)), *tex.kernel_args(),
                  out, np.asarray(mul, np.float64), np.asarray(add, np.float64))


def sample_footprints(t: np.ndarray, d: np.ndarray, face_normals: np.ndarray, uv_per_world: np.ndarray,
                      pixel_angle: float, samples: int) -> np.ndarray:
    """Each primary sample's width in ``(u, v)`` ``(P,)``: the pixel's width at the hit distance ``t (P,)``
    (``pixel_angle`` radians per pixel), widened by ``1 / sqrt|cos θ|`` on the surface (the geometric mean of the
    two axes of the footprint's ellipse), divided by ``sqrt(samples)`` (a pixel's samples share it), times
    the triangle's ``(u, v)`` per unit of length (:func:`uv_footprint_per_world`, ``face_normals`` and
    ``uv_per_world`` already picked per sample)."""
    cos = np.abs(np.sum(d * face_normals, axis=1))
    return t * pixel_angle / np.sqrt(np.maximum(cos, 0.05)) / math.sqrt(max(samples, 1)) * uv_per_world


class TexturedBRDF:
    """A BRDF whose colour varies over the surface, for the brute-force paths (the reference, its bounce).

    ``eval(wi, wo, colour)`` is the material at the base colour ``colour`` (``(3,)`` or one row per direction):
    for a ``scale`` texture the white material times the colour, for a ``ratio`` one (and for vertex colours) the
    exact material at that colour, the sum of its colour parts (:meth:`allfreq.brdf.BRDF.colour_parts`), not the
    PRT path's approximation of its transport. Without a colour (or a texture or vertex colours) it is the
    material as precomputed.
    """

    def __init__(self, brdf, texture: Texture | None = None, vertex_colours: bool = False,
                 mix_texture: Texture | None = None, rough_texture: Texture | None = None) -> None:
        self.brdf, self.texture, self.mix_texture, self.rough_texture = brdf, texture, mix_texture, rough_texture
        self.spec = brdf.spec
        self.isotropic = brdf.isotropic
        self.key = colour_key(brdf.spec)
        self.varies = texture is not None or mix_texture is not None or rough_texture is not None or (
            vertex_colours and self.key is not None)
        #: glTF's pbr with a per-pixel metallic or roughness: evaluated exactly at each point's (c, m, r)
        self.gltf = brdf.spec.get("type") == "pbr" and (mix_texture is not None or rough_texture is not None)
        #: a conductor with a per-pixel α (Mitsuba's textured alpha): evaluated exactly at each point's (c, α)
        self.alpha = rough_texture is not None and hasattr(brdf, "eval_alpha")
        self._nominal_rough = brdf.nominal_rough() if hasattr(brdf, "nominal_rough") else 0.5
        self._parts = None
        if self.varies and not self.gltf and not self.alpha and (texture is None or texture.mode == "ratio"):
            self._parts = brdf.colour_parts()
            if self._parts is None:  # a material that is linear in its colour: scaled by colour / own colour
                own = np.broadcast_to(np.asarray(_get_path(brdf.spec, self.key), np.float64), 3)
                self._own = np.where(own > RATIO_FLOOR, own, 1.0)

    def colour(self, uv: np.ndarray | None, footprint, factors: np.ndarray | None, count: int) -> np.ndarray | None:
        """The base colour ``(P, 3)`` of ``count`` surface points: the texel at ``uv`` (its factor included) or the
        material's colour, times the vertex colours' ``factors (P, 3)``; None where the colour does not vary."""
        if not self.varies:
            return None
        if self.texture is not None and uv is not None:
            c = self.texture.sample(uv, footprint)
        else:
            own = 1.0 if self.key is None else _get_path(self.spec, self.key)
            c = np.broadcast_to(np.asarray(own, dtype=np.float64), (count, 3)).copy()
        c = c if factors is None else c * factors
        if self.mix_texture is None and self.rough_texture is None:
            return c
        w = scalar(self.mix_texture, uv, footprint, count,
                   self.spec.get("metallic" if self.gltf else "weight", 0.5))
        g = scalar(self.rough_texture, uv, footprint, count, self._nominal_rough)
        return np.concatenate([c, w[:, None], g[:, None]], axis=1)  # the blend weight (metallic), the roughness

    def eval(self, wi: np.ndarray, wo: np.ndarray, colour: np.ndarray | None = None) -> np.ndarray:
        """The material at the base colour ``colour`` (``(3,)`` or ``(n, 3)``; a fourth and fifth column: the
        blend weight or metallic and the roughness, as :meth:`colour` gives them)."""
        if colour is None or not self.varies:
            return self.brdf.eval(wi, wo)
        colour = np.asarray(colour, dtype=np.float64)
        mix = rough = None
        if colour.shape[-1] > 3:
            mix = colour[..., 3]
            rough = colour[..., 4] if colour.shape[-1] > 4 and not np.isnan(colour[..., 4]).any() else None
            colour = colour[..., :3]
        if self.gltf:  # exact at each point: glTF's model at its colour, metallic and roughness
            from .brdf.microfacet import MetallicRoughness

            n = np.atleast_2d(wi).shape[0]
            c = np.broadcast_to(colour, (n, 3))
            m = np.broadcast_to(self.spec.get("metallic", 1.0) if mix is None else mix, (n,))
            r = np.broadcast_to(self.spec.get("roughness", 1.0) if rough is None else rough, (n,))
            return MetallicRoughness.eval_at(np.atleast_2d(wi), np.atleast_2d(wo), c, m, r)
        if self.alpha:  # exact at each point: the conductor at its colour and α
            n = np.atleast_2d(wi).shape[0]
            r = np.broadcast_to(self._nominal_rough if rough is None else rough, (n,))
            return self.brdf.eval_alpha(np.atleast_2d(wi), np.atleast_2d(wo), np.broadcast_to(colour, (n, 3)), r)
        if self.texture is not None and self.texture.mode == "scale":
            return self.brdf.eval(wi, wo) * colour
        if self._parts is None:
            return self.brdf.eval(wi, wo) * (colour / self._own)
        return self._parts.eval(wi, wo, colour, mix)
