"""Offline rendering: the camera, PRT images, the brute-force reference, and animations.

The camera follows conventions.md ("Camera"): Mitsuba 3's ``perspective`` sensor with ``look_at`` and a
**horizontal** field of view. :func:`render_prt` casts primary rays with the scene's ray engine. At each hit it
interpolates the per-vertex ``t_k`` with the barycentrics and looks the view maps up with the pixel's own view
direction, in the interpolated shading frame. Pixels that miss show the environment along the ray
(:meth:`allfreq.envmap.Environment.radiance`, the lat-long mapping of the conventions).

:func:`reference` is ground truth for the same scene with **no approximation of the method**: the full BRDF
(``eval``), the full lighting (a 6×64×64 cube by default, area-filtered, no wavelets), and ray-cast
visibility of every texel direction. It shades vertices (with each vertex's own view direction) and
interpolates their colours, or with ``per_pixel`` each pixel's own surface point.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass
from functools import partial

import numpy as np

from . import cubemap, normalmap
from . import lights as lights_mod
from . import texture as texture_mod
from .errors import SpecError
from .images import Image
from .relight import Lighting, PRTScene, Transfer
from .viewside import HORIZON_Z, LOBE_REFINED_SAMPLES, LOBE_SAMPLES, shade_points
from .visibility import RAY_EPSILON, Hits, interpolate, interpolate_corners
from .wavelet import LUMA

#: Antialiasing (:func:`supersample`). ``DEFAULT_SPP``: samples per pixel of ``render`` and ``reference`` unless told.
#: Measured on the Lambertian torus knot of ``allfreq bench glossy`` against Mitsuba 3 (object pixels): 8.3% at 1
#: sample, 2.5% at 16 on every pixel; adaptive 16 reaches the same 2.5% refining 28% of the pixels, at 0.53× the
#: time of 16 everywhere (``AA_CONTRAST`` 0.1: 2.7%, 17% refined; 0.05: 2.6%, 22%). ``AA_BASE``: the samples every
#: pixel takes; the rest go to the pixels whose base samples, or those of a 4-neighbour, straddle an edge
#: (another object or the background), lie at a depth step of more than ``AA_DEPTH`` (relative), or differ in
#: luminance by more than ``AA_CONTRAST`` of their mean.
DEFAULT_SPP = 16
#: The per-pixel reference's Monte Carlo rays a pixel (:func:`reference`), measured 2026-12-19 against Mitsuba 3
#: (docs/glossy.md): 2.8% at GGX α = 0.1 and 0.2 under a map with a horizon (8192 spp; the cube quadrature at
#: pixel centres 5.2% at α = 0.1); on the cross-check's knot at α = 0.3 (4096 spp) 2.3% at 1024 rays in 14 s,
#: 1.5% at 4096 in 54 s, where the quadrature at 2 × 2 pixel centres was 2.2% in 127 s.
PIXEL_LIGHT_RAYS = 2048
#: Its bounce rays a pixel: with 2048 light rays, 2.3% from Mitsuba ``path`` at α = 0.3 in 58 s (64 of them:
#: 3.5%; the quadrature reference 2.5% in 146 s).
PIXEL_BOUNCE_RAYS = 256
#: The per-pixel Monte Carlo reference refines where its own samples disagree (:func:`reference`): the pixels that
#: hold the top ``PIXEL_REFINE_SHARE`` of the image's estimated variance (each pixel's variance of the mean from
#: its ``spp`` samples), at most ``PIXEL_REFINE_PIXELS`` of them, take ``PIXEL_REFINE_FACTOR`` times as many
#: samples again (the Sobol sequence continued, the same rays a sample). The sun's glints on a near-mirror hold most
#: of the error there: 75% of the squared error in 1% of the pixels (docs/glossy.md).
PIXEL_REFINE_SHARE = 0.9
PIXEL_REFINE_PIXELS = 0.05
PIXEL_REFINE_FACTOR = 7
#: Samples a shading call of that second pass (its offsets batched).
PIXEL_REFINE_BATCH = 1 << 15
AA_BASE = 4
AA_DEPTH = 0.05
AA_CONTRAST = 0.02
#: Rays per shading pass of the refined samples (:func:`supersample` batches their offsets up to this many).
REFINE_BATCH = 1 << 19

__all__ = ["Camera", "render_prt", "reference", "parse_size", "parse_vec", "spp_offsets", "default_camera"]


@dataclass
class Camera:
    """Perspective look-at camera (Mitsuba 3 framing, horizontal field of view in degrees)."""

    origin: np.ndarray
    target: np.ndarray
    up: np.ndarray
    fov: float = 40.0
    width: int = 640
    height: int = 480

    @classmethod
    def look_at(cls, origin, target, up=(0.0, 1.0, 0.0), fov: float = 40.0, size: tuple[int, int] = (640, 480)):
        return cls(np.asarray(origin, float), np.asarray(target, float), np.asarray(up, float), float(fov),
                   int(size[0]), int(size[1]))

    def __post_init__(self) -> None:
        self.origin = np.asarray(self.origin, dtype=np.float64)
        self.target = np.asarray(self.target, dtype=np.float64)
        self.up = np.asarray(self.up, dtype=np.float64)
        if self.width < 1 or self.height < 1:
            raise SpecError(f"--size {self.width}x{self.height}: width and height must be at least 1")
        if not 0.0 < self.fov < 180.0:
            raise SpecError(f"--fov {self.fov}: the field of view must be between 0 and 180 degrees")
        fwd = self.target - self.origin
        if np.linalg.norm(fwd) == 0:
            raise SpecError("--origin and --target must differ")
        if np.linalg.norm(np.cross(fwd, self.up)) < 1e-9 * np.linalg.norm(fwd) * max(np.linalg.norm(self.up), 1e-30):
            raise SpecError("--up must not be parallel to the viewing direction")

    def basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(forward, right, up)`` unit vectors: right = cross(forward, up), up' = cross(right, forward)."""
        f = self.target - self.origin
        f = f / np.linalg.norm(f)
        r = np.cross(f, self.up)
        r /= np.linalg.norm(r)
        return f, r, np.cross(r, f)

    def rays(self, offsets: np.ndarray | None = None) -> np.ndarray:
        """Unit ray directions ``(H, W, 3)`` through pixel centres (or ``offsets`` ``(2,)`` in [0, 1)² per pixel)."""
        f, r, u = self.basis()
        ox, oy = (0.5, 0.5) if offsets is None else (float(offsets[0]), float(offsets[1]))
        tx = math.tan(math.radians(self.fov) / 2)
        ty = tx * self.height / self.width
        x = (2 * (np.arange(self.width) + ox) / self.width - 1) * tx
        y = (1 - 2 * (np.arange(self.height) + oy) / self.height) * ty
        d = f + x[None, :, None] * r + y[:, None, None] * u
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    def pixel_rays(self, pixels: np.ndarray, offsets: np.ndarray) -> np.ndarray:
        """Unit ray directions ``(P, 3)`` through the flat pixel indices ``pixels (P,)`` (row-major, row 0 at the
        top) at the sub-pixel offset ``offsets (2,)`` in [0, 1)²: the same rays as :meth:`rays` for those pixels."""
        f, r, u = self.basis()
        pixels = np.asarray(pixels, dtype=np.int64)
        tx = math.tan(math.radians(self.fov) / 2)
        ty = tx * self.height / self.width
        x = (2 * (pixels % self.width + float(offsets[0])) / self.width - 1) * tx
        y = (1 - 2 * (pixels // self.width + float(offsets[1])) / self.height) * ty
        d = f + x[:, None] * r + y[:, None] * u
        return d / np.linalg.norm(d, axis=-1, keepdims=True)


#: The widest canvas (width / height) the viewer's default view frames the whole scene in: the page keeps the
#: horizontal field of view, so a wider window shows less height (:func:`default_camera`).
VIEW_ASPECT = 2.0


def default_camera(vertices: np.ndarray, fov: float = 40.0, size: tuple[int, int] = (640, 480)) -> Camera:
    """A camera from the front-above (+Z, +Y) looking at the bounding box's centre, as far as frames the whole
    scene: the sphere about that centre through the farthest vertex fits the smaller of the horizontal field of
    view ``fov`` and the vertical one of ``size``'s aspect, with 5% to spare."""
    v = np.asarray(vertices, dtype=np.float64)
    lo, hi = v.min(axis=0), v.max(axis=0)
    centre = 0.5 * (lo + hi)
    radius = max(float(np.sqrt(np.max(np.sum((v - centre) ** 2, axis=1)))), 1e-6)
    fov_min = min(fov, 2 * math.degrees(math.atan(math.tan(math.radians(fov) / 2) * size[1] / size[0])))
    dist = radius / math.sin(math.radians(fov_min) / 2) * 1.05
    direction = np.array([0.0, 0.45, 1.0]) / np.linalg.norm([0.0, 0.45, 1.0])
    return Camera.look_at(centre + dist * direction, centre, (0, 1, 0), fov, size)


def parse_vec(text: str, name: str) -> np.ndarray:
    try:
        v = np.array([float(x) for x in text.split(",")])
    except ValueError:
        raise SpecError(f"{name} {text!r}: expected X,Y,Z") from None
    if v.shape != (3,) or not np.isfinite(v).all():
        raise SpecError(f"{name} {text!r}: expected three finite numbers X,Y,Z")
    return v


def parse_size(text: str) -> tuple[int, int]:
    parts = text.lower().split("x")
    try:
        w, h = (int(p) for p in parts)
    except ValueError:
        raise SpecError(f"--size {text!r}: expected WxH, e.g. 640x480") from None
    if w < 1 or h < 1 or w > 16384 or h > 16384:
        raise SpecError(f"--size {text!r}: width and height must be from 1 to 16384")
    return w, h


def spp_offsets(spp: int) -> np.ndarray:
    """Sub-pixel offsets ``(spp, 2)`` in [0, 1)²: the pixel centre for 1, else the first ``spp`` points of the 2D
    Sobol sequence, shifted by half a cell of the ``2^m ≥ spp`` grid (so that a full ``2^m`` set is centred).

    Sobol's 2D sequence is a (0, 2)-sequence: every aligned block of ``2^m`` points has one point in each cell of
    every ``2^a × 2^b`` grid with ``a + b = m``. So the first 4 (the base samples of :func:`supersample`) stratify
    the pixel's quadrants and the first 16 its 4 × 4 cells. Dimension 0 is the base-2 radical inverse; dimension 1
    uses the direction numbers of the primitive polynomial ``x + 1`` (``m_1 = 1``, ``m_j = 2 m_{j-1} ⊕ m_{j-1}``).
    """
    if spp < 1:
        raise SpecError(f"--spp {spp} must be at least 1")
    if spp == 1:
        return np.array([[0.5, 0.5]])
    bits = 32
    m = [1]
    for _ in range(bits - 1):
        m.append((m[-1] << 1) ^ m[-1])
    v = [mj << (bits - 1 - j) for j, mj in enumerate(m)]  # v_j = m_j / 2^(j+1), as 32-bit fractions
    out = np.empty((spp, 2))
    for i in range(spp):
        x = y = 0
        for j in range(bits):
            if (i >> j) & 1:
                x |= 1 << (bits - 1 - j)
                y ^= v[j]
        out[i] = (x / 2.0**bits, y / 2.0**bits)
    return (out + 0.5 / (1 << (spp - 1).bit_length())) % 1.0


def _hits(backend, camera: Camera, offsets: np.ndarray):
    d = camera.rays(offsets).reshape(-1, 3)
    o = np.broadcast_to(camera.origin, d.shape)
    return d, backend.intersect(o, d)


def _sample_keys(tri: np.ndarray, face_start: np.ndarray) -> np.ndarray:
    """The object each primary hit belongs to, ``-1`` for a miss."""
    return np.where(tri >= 0, np.searchsorted(face_start, tri, side="right") - 1, -1)


def supersample(backend, camera: Camera, spp: int, shade, face_start: np.ndarray, shade_base: bool = True,
                stats: dict | None = None, shade_refined=None) -> np.ndarray:
    """Adaptive antialiasing: the mean of ``shade`` over up to ``spp`` sub-pixel samples per pixel, ``(H·W, 3)``.

    Every pixel casts the first ``min(spp, AA_BASE)`` offsets of :func:`spp_offsets` (its base samples, one per
    quadrant). A pixel whose base samples hit different objects (or an object and the background), or whose
    4-neighbours' base samples hit another object than its own, whose base samples lie at depths more than
    :data:`AA_DEPTH` apart (relative), or (with ``shade_base``) differ in luminance by more than
    :data:`AA_CONTRAST` of their mean, is the mean of all ``spp`` samples. The others are the mean of their base
    samples, or, without ``shade_base`` (costly shading: the per-pixel reference), their pixel centre's value.
    With ``spp`` at most ``AA_BASE`` and ``shade_base`` every pixel takes every sample: a plain box filter.

    ``shade(d, hits, pixels)`` returns the ``(P, 3)`` radiance of the rays ``d (P, 3)`` from the camera with
    their closest hits (:class:`allfreq.visibility.Hits`) through the flat pixel indices ``pixels (P,)``;
    ``shade_refined`` (the same signature; default ``shade``) shades the refined pixels' samples beyond their base
    ones, where a pixel's mean has more samples to average (``render``'s window takes fewer per sample there).
    ``stats`` (optional) receives ``refined_pixels``, the fraction of pixels that took all ``spp`` samples.
    """
    offs = spp_offsets(spp)
    npx = camera.width * camera.height
    everything = np.arange(npx)
    if spp == 1:
        d, hits = _hits(backend, camera, offs[0])
        if stats is not None:
            stats["refined_pixels"] = 0.0
        return shade(d, hits, everything)
    base = min(spp, AA_BASE)
    acc = np.zeros((npx, 3))
    keys = np.empty((base, npx), dtype=np.int64)
    depth = np.empty((base, npx))
    lum = np.empty((base, npx))
    for i, off in enumerate(offs[:base]):
        d, hits = _hits(backend, camera, off)
        keys[i] = _sample_keys(hits.tri, face_start)
        depth[i] = np.where(hits.tri >= 0, hits.t, np.inf)
        if shade_base:
            col = shade(d, hits, everything)
            acc += col
            lum[i] = col @ LUMA  # Rec. 709
    if shade_base and spp == base:
        if stats is not None:
            stats["refined_pixels"] = 0.0
        return acc / spp
    flag = (keys != keys[0]).any(axis=0)
    # a neighbour's samples see another object: an edge can cut this pixel's corner between its base samples
    grid = keys.reshape(base, camera.height, camera.width)
    across = (grid[:, :, 1:] != grid[:, :, :-1]).any(axis=0)  # between horizontal neighbours
    down = (grid[:, 1:, :] != grid[:, :-1, :]).any(axis=0)  # between vertical neighbours
    near = np.zeros((camera.height, camera.width), dtype=bool)
    near[:, 1:] |= across
    near[:, :-1] |= across
    near[1:, :] |= down
    near[:-1, :] |= down
    flag |= near.reshape(-1)
    with np.errstate(invalid="ignore"):
        flag |= (keys >= 0).all(axis=0) & (depth.max(axis=0) > (1.0 + AA_DEPTH) * depth.min(axis=0))
    if shade_base:
        flag |= (lum.max(axis=0) - lum.min(axis=0)) > AA_CONTRAST * np.maximum(lum.mean(axis=0), 1e-30)
        rest = offs[base:]
    else:  # unrefined pixels: the centre; refined ones: every offset
        d, hits = _hits(backend, camera, np.array([0.5, 0.5]))
        keep = np.flatnonzero(~flag)
        acc[keep] = shade(d[keep], Hits(hits.tri[keep], hits.t[keep], hits.u[keep], hits.v[keep]), keep)
        rest = offs
    pix = np.flatnonzero(flag)
    shade_refined = shade if shade_refined is None else shade_refined
    if pix.size:
        # the refined pixels' other samples, several offsets to a batch (fewer, larger kernel launches: a frame
        # of the textured bench scene took 16 shading passes, now 5), at most REFINE_BATCH rays at a time
        per = max(1, min(len(rest), REFINE_BATCH // pix.size))
        for a in range(0, len(rest), per):
            group = rest[a:a + per]
            d = np.concatenate([camera.pixel_rays(pix, off) for off in group])
            hits = backend.intersect(np.broadcast_to(camera.origin, d.shape), d)
            acc[pix] += shade_refined(d, hits, np.tile(pix, len(group))).reshape(len(group), pix.size, 3).sum(axis=0)
    if stats is not None:
        stats["refined_pixels"] = float(pix.size) / npx
    return acc / np.where(flag, spp, base if shade_base else 1)[:, None]


def render_prt(scene: PRTScene, camera: Camera, transfer: Transfer, light: Lighting | None = None,
               spp: int = DEFAULT_SPP, background: bool = True, clamp: bool = True, exact_visibility: bool = False,
               stats: dict | None = None) -> Image:
    """Render ``transfer`` (from :meth:`PRTScene.relight`) through ``camera``; returns ``(H, W, 3)`` float32 linear
    RGB, an :class:`allfreq.images.Image` (a numpy array that a notebook shows inline and ``.save`` writes).

    ``spp`` samples per pixel at most, adaptively (:func:`supersample`: 4 everywhere, all ``spp`` at edges and
    where the 4 differ); ``stats`` receives the fraction of pixels refined.

    With ``clamp`` (the default) negative radiance is set to zero: the split glossy mode's terms are all
    non-negative, but the wavelet truncation of transport and light can leave a small negative remainder
    (``allfreq bench glossy`` measures the energy this removes: below 0.1% on its scenes).

    ``exact_visibility`` is the brute-force reference of the sharp lights' visibility: one shadow ray per pixel
    and light from the shaded point, instead of the vertices' visibility bits (tests and the glossy study).

    Near-mirror objects of ``--glossy lobe`` (:meth:`PRTScene.lobe_windows`) add their window about each
    sample's mirror direction (:func:`allfreq.viewside.shade_lobe`), :data:`allfreq.viewside.LOBE_SAMPLES` a
    sample, :data:`allfreq.viewside.LOBE_REFINED_SAMPLES` at a refined pixel's extra samples.
    """
    prt = scene.prt
    face_start = np.array([o.meta["face_range"][0] for o in scene.objects])
    gmaps = scene.view_maps(transfer)
    surf = _TextureSampler.of(prt, camera, spp)
    colors = prt.colors
    coloured = [texture_mod.has_vertex_colours(colors, *o.meta["vertex_range"]) for o in scene.objects]
    windows = scene.lobe_windows()
    frames = _Frames.of(prt, [o.textures for o in prt.objects], surf.table) if surf is not None else None
    occluded = [texture_mod.first(o.textures, "occlusion") is not None for o in prt.objects]

    def shade_samples(d, hits, _pixels, lobe_samples=LOBE_SAMPLES):
        hit = hits.tri >= 0
        col = np.zeros((d.shape[0], 3))
        if hit.any():
            tri, u, v = hits.tri[hit], hits.u[hit], hits.v[hit]
            obj_of = np.searchsorted(face_start, tri, side="right") - 1
            pix = np.flatnonzero(hit)
            for i, (o, t, gm) in enumerate(zip(scene.objects, transfer.t, gmaps, strict=True)):
                sel = obj_of == i
                if not sel.any():
                    continue
                a = o.meta["vertex_range"][0]
                at, tri_s, u_s, v_s = pix[sel], tri[sel], u[sel], v[sel]  # this object's hits, selected once
                d_s, t_s = d[at], hits.t[at]
                fg = prt.faces[tri_s]
                f = fg - a
                w0 = (1.0 - u_s - v_s)
                ts = interpolate_corners(t, f, u_s, v_s)
                nrm = interpolate_corners(prt.normals, fg, u_s, v_s)
                tng = interpolate_corners(prt.tangents, fg, u_s, v_s)
                out = np.empty((ts.shape[0], 3))
                vs = None
                if transfer.vis is not None and transfer.vis[i] is not None:
                    vis = transfer.vis[i]
                    if exact_visibility:
                        vs = _shadow_rays(scene, camera, d_s, t_s, nrm, transfer.light_dirs)
                    else:
                        vs = interpolate_corners(vis, f, u_s, v_s)
                fac = None if colors is None or not coloured[i] else interpolate_corners(colors, fg, u_s, v_s)
                where = None if surf is None or not o.textures else surf.hits(tri_s, u_s, v_s, d_s, t_s)
                tail = occ = None
                if where is not None and occluded[i]:  # glTF occlusion: the environment's light darkened
                    occ = texture_mod.occlusion(o.textures, *where.coordinates())
                if frames is not None and frames.textures[i] is not None:  # a normal or bump map: per sample
                    vs, nrm, tng, tail = frames.shade_frames(i, where.coordinates(), tri_s, u_s, v_s, nrm, tng, -d_s,
                                                             vs, transfer)
                corners = None
                if windows[i] > 0 and transfer.smooth is not None:
                    corners = (f, np.stack([w0, u_s, v_s], axis=1), windows[i],
                               None if transfer.occluder is None else transfer.occluder[i])
                shade_points(o, ts, nrm, tng, -d_s, gm, out, vs, transfer, where, fac, corners, lobe_samples, tail,
                             occ)
                col[at] = out
        if clamp:
            np.maximum(col, 0.0, out=col)
        if background and light is not None and (~hit).any():
            col[~hit] = light.background(d[~hit])
        return col

    img = supersample(scene.backend, camera, spp, shade_samples, face_start, stats=stats,
                      shade_refined=partial(shade_samples, lobe_samples=LOBE_REFINED_SAMPLES))
    return Image(img.reshape(camera.height, camera.width, 3).astype(np.float32))


class _TextureSampler:
    """What the view side needs to filter textures at primary hits: the faces' texture coordinates, normals and
    uv scale (:func:`allfreq.texture.face_table`) and each sample's share of the pixel
    (:func:`allfreq.texture.sample_footprints`)."""

    def __init__(self, vertices, faces, uvs, camera: Camera, spp: int, table: np.ndarray | None = None) -> None:
        self.table = texture_mod.face_table(vertices, faces, uvs) if table is None else table
        self.pixel_angle = 2.0 * math.tan(math.radians(camera.fov) / 2.0) / camera.width
        self.samples = min(spp, AA_BASE)  # a pixel's base samples share its footprint (refined ones: finer)

    @classmethod
    def of(cls, prt, camera: Camera, spp: int):
        """The sampler of a ``.prt``'s textured objects (None without textures); its face table made once per file."""
        if prt.uvs is None or not any(o.textures for o in prt.objects):
            return None
        table = prt.__dict__.get("_texture_faces")
        if table is None:
            table = prt.__dict__["_texture_faces"] = texture_mod.face_table(prt.vertices, prt.faces, prt.uvs)
        return cls(None, None, None, camera, spp, table)

    def hits(self, tri, u, v, d, t) -> _SurfaceHits:
        """The hits ``tri, u, v`` of the rays ``d`` at distances ``t``, for :func:`allfreq.viewside.shade_points`."""
        return _SurfaceHits(self, tri, u, v, d, t)

    def at(self, tri, u, v, d, t) -> tuple[np.ndarray, np.ndarray]:
        """``(uv (P, 2), footprint (P,))`` of the hits ``tri, u, v`` of the rays ``d`` at distances ``t``."""
        return texture_mod.hit_coordinates(self.table, tri, u, v, d, t, self.pixel_angle, self.samples)


class _SurfaceHits:
    """Primary hits on a textured object (:meth:`_TextureSampler.hits`): their texture coordinates and footprints,
    or a base-colour texture applied at them in one pass."""

    def __init__(self, sampler: _TextureSampler, tri, u, v, d, t) -> None:
        self.sampler, self.args = sampler, (tri, u, v, d, t)
        self._coords: tuple[np.ndarray, np.ndarray] | None = None

    def coordinates(self) -> tuple[np.ndarray, np.ndarray]:
        if self._coords is None:  # computed once: a normal map and the colour read the same coordinates
            self._coords = self.sampler.at(*self.args)
        return self._coords

    def modulate(self, tex, out: np.ndarray) -> None:
        s = self.sampler
        texture_mod.modulate_hits(tex, out, s.table, *self.args, s.pixel_angle, s.samples)


class _SmoothLight:
    """The smooth rest of a light (:meth:`allfreq.relight.Lighting.sharp`) as the Monte Carlo reference reads a
    light: its exposed radiance along world directions."""

    def __init__(self, env, scale: float) -> None:
        self.env, self.scale = env, scale

    def background(self, dirs: np.ndarray) -> np.ndarray:
        return self.env.radiance(dirs) * np.float32(self.scale)


@dataclass
class _Geometry:
    """What :class:`_Frames` reads of a scene's geometry (the reference's arrays)."""

    vertices: np.ndarray
    faces: np.ndarray
    uvs: np.ndarray | None
    handedness: np.ndarray | None


class _Frames:
    """The objects' normal or bump maps (:mod:`allfreq.normalmap`) and what perturbing at a hit needs: the faces'
    ``∂p/∂u, ∂p/∂v`` and geometric normals, the vertices' handedness."""

    def __init__(self, textures: list, derivatives: np.ndarray, face_normals: np.ndarray, faces: np.ndarray,
                 handedness: np.ndarray | None) -> None:
        self.textures, self.derivatives, self.face_normals = textures, derivatives, face_normals
        self.faces, self.handedness = faces, handedness

    @classmethod
    def of(cls, geo, textures: list, table: np.ndarray | None = None):
        """For ``geo`` (a ``.prt`` file or anything with its ``vertices``, ``faces``, ``uvs``, ``handedness``) and
        each object's ``textures``; None when no object has a normal or bump map. A file's arrays are made once."""
        maps = [normalmap.frame_texture(tx) for tx in textures]
        if geo.uvs is None or all(m is None for m in maps):
            return None
        cache = geo.__dict__
        if "_face_derivatives" not in cache:
            cache["_face_derivatives"] = normalmap.face_derivatives(geo.vertices, geo.faces, geo.uvs)
        if table is None:
            fn = np.cross(geo.vertices[geo.faces[:, 1]] - geo.vertices[geo.faces[:, 0]],
                          geo.vertices[geo.faces[:, 2]] - geo.vertices[geo.faces[:, 0]]).astype(np.float64)
            fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-300)
        else:
            fn = table[:, 6:9]
        hand = None if geo.handedness is None else np.asarray(geo.handedness, dtype=np.float64)
        return cls(maps, cache["_face_derivatives"], np.ascontiguousarray(fn, dtype=np.float64),
                   np.asarray(geo.faces, np.int64), hand)

    def perturb(self, i: int, coords, tri, u, v, nrm, tng, views) -> tuple[np.ndarray, np.ndarray]:
        """Object ``i``'s perturbed ``(normals, tangents)`` at the hits ``tri, u, v`` (their texture
        ``coords = (uv, footprint)``; ``nrm, tng`` interpolated; ``views`` toward the viewer)."""
        hand = None
        if self.handedness is not None:
            hand = interpolate(self.handedness.astype(np.float64)[:, None], tri, self.faces, u, v)[:, 0]
        return normalmap.perturb(self.textures[i], coords[0], coords[1], nrm, tng, hand, self.derivatives[tri],
                                 self.face_normals[tri], views)

    def shade_frames(self, i: int, coords, tri, u, v, nrm, tng, views, vis, transfer: Transfer):
        """What ``render`` shades object ``i``'s hits with: ``(sharp-light visibility, perturbed normals,
        tangents, the tail's frame)`` (:func:`allfreq.viewside.shade_points`'s ``tail_frame``), in one compiled
        pass (:func:`allfreq.normalmap.frame_terms`). The per-pixel terms take the perturbed frame; the tail's view
        maps the unperturbed one at :func:`allfreq.normalmap.equivalent_view`, its parts
        :func:`allfreq.normalmap.tail_scales`; with the ``mitsuba`` convention each sharp light's visibility
        carries the horizon cut and :func:`allfreq.normalmap.terminator`."""
        tex = self.textures[i]
        mom = None if transfer.tail_moments is None else transfer.tail_moments[i]
        if vis is not None:
            vis = np.ascontiguousarray(vis)
        p, t, e, dif, glo = normalmap.frame_terms(tex, coords[0], coords[1], nrm, tng, views, tri, u, v, self.faces,
                                                  self.handedness, self.derivatives, self.face_normals, mom,
                                                  transfer.light_dirs, vis)
        n0 = nrm / np.linalg.norm(nrm, axis=1, keepdims=True)
        return vis, p, t, (n0, tng, e, dif, glo)


def _shadow_rays(scene: PRTScene, camera: Camera, d: np.ndarray, t: np.ndarray, nrm: np.ndarray,
                 dirs: np.ndarray) -> np.ndarray:
    """``(P, J)`` visibility of the lights ``dirs (J, 3)`` from the points ``origin + t d``, one ray each (offset
    along the interpolated normal by the precomputation's epsilon)."""
    eps = RAY_EPSILON * float(scene.prt.attrs["scene"]["diagonal"])
    n = nrm / np.linalg.norm(nrm, axis=1, keepdims=True)
    pts = camera.origin + d * t[:, None] + eps * n
    j = dirs.shape[0]
    o = np.repeat(pts, j, axis=0)
    dd = np.tile(dirs, (pts.shape[0], 1))
    occ = scene.backend.occluded(o, dd).reshape(-1, j)
    return ((~occ) & (n @ dirs.T > 0)).astype(np.float32)


# --------------------------------------------------------------------------------------------- reference
#: A reference run estimates its whole time once it has run this long (seconds), from the share it has done, and
#: says so in one line when the estimate is longer than :data:`ESTIMATE_NOTE_S` (a 640 × 480 per-pixel frame with
#: the bounce ran for 14 minutes with nothing said but a bar).
ESTIMATE_AFTER_S = 2.0
ESTIMATE_NOTE_S = 30.0


_UNITS = {"px": "pixels", "vtx": "vertices", "pt": "points"}


def _duration(seconds: float) -> str:
    return f"{seconds:.0f} s" if seconds < 90 else f"{seconds / 60:.0f} min" if seconds < 5400 else \
        f"{seconds / 3600:.1f} h"


class _Progress:
    """A tqdm bar plus an optional ``callback(done, total)``, and the run's time estimated early
    (:data:`ESTIMATE_AFTER_S`): written above the bar when long, kept in :attr:`estimate`."""

    def __init__(self, bar, callback) -> None:
        self.bar, self.callback, self.done = bar, callback, 0
        self.t0 = time.perf_counter()
        self.estimate: float | None = None

    def update(self, n: int) -> None:
        self.bar.update(n)
        self.done += n
        total = self.bar.total or 0
        if self.estimate is None and self.done and total:
            elapsed = time.perf_counter() - self.t0
            if elapsed >= ESTIMATE_AFTER_S or self.done >= total:
                self.estimate = elapsed * total / self.done
                if self.estimate >= ESTIMATE_NOTE_S and not self.bar.disable:
                    unit = _UNITS.get(self.bar.unit, self.bar.unit)
                    self.bar.write(f"{self.bar.desc}: about {_duration(self.estimate)} for {total:,} {unit} (from "
                                   f"the first {self.done:,}); a smaller frame or fewer light and bounce rays cost "
                                   "less", file=getattr(self.bar, "fp", sys.stderr))
        if self.callback is not None:
            self.callback(self.done, self.bar.total)

    def close(self) -> None:
        self.bar.close()


def _shade_points_reference(backend, points, normals, tangents, eyes, materials, cube_l, n, eps, progress=None,
                            chunk=64, colours=None, bump=None):
    """Exact ``∫ V f cos L dω`` at points ``(P, 3)`` over every upper-hemisphere texel of a ``6 × n × n`` cube.

    ``materials`` is ``(list of TexturedBRDF, (P,) indices into it)``; ``eyes`` ``(P, 3)`` are unit view
    directions; ``colours`` ``(P, 3)`` (optional) the base colour of textured points (NaN elsewhere); ``bump``
    (optional) ``(unperturbed normals (P, 3), cos θ_d (P,))`` of normal-mapped points: where ``cos θ_d`` is not NaN
    (Mitsuba's convention) light from below the unperturbed horizon is cut and the rest takes
    :func:`allfreq.normalmap.terminator` (:func:`_bump_weight`).
    Returns ``(P, 3)`` radiance.
    """
    from .transport import cast_chunk

    mats, which = materials
    dirs = cubemap.texel_directions(n).reshape(-1, 3)
    dw = cubemap.texel_solid_angles(n).reshape(-1)
    lrad = cube_l.reshape(-1, 3).astype(np.float64)
    out = np.zeros((points.shape[0], 3))
    for a in range(0, points.shape[0], chunk):
        b = min(a + chunk, points.shape[0])
        nrm = normals[a:b] / np.linalg.norm(normals[a:b], axis=1, keepdims=True)
        tng = tangents[a:b] - np.sum(tangents[a:b] * nrm, axis=1, keepdims=True) * nrm
        tng /= np.linalg.norm(tng, axis=1, keepdims=True)
        rays = cast_chunk(backend, points[a:b], nrm, n, 1, eps, with_texels=True)
        for i in range(b - a):
            cos = dirs @ nrm[i]
            lo, hi = rays.offsets[i], rays.offsets[i + 1]
            sel = rays.texels[lo:hi][~rays.occluded[lo:hi]]  # the visible upper-hemisphere texels
            weight = None
            if bump is not None and not np.isnan(bump[1][a + i]):
                c = dirs[sel] @ bump[0][a + i]
                sel, weight = sel[c > 0.0], normalmap.terminator(c[c > 0.0], bump[1][a + i])
            if sel.size == 0:
                continue
            bit = np.cross(nrm[i], tng[i])
            frame = np.stack([tng[i], bit, nrm[i]])
            wi = dirs[sel] @ frame.T
            wo_l = frame @ eyes[a + i]
            if wo_l[2] < HORIZON_Z:  # seen from below its horizon (silhouettes): project onto it, as render does
                wo_l = np.array([wo_l[0], wo_l[1], 0.0])
                norm = np.linalg.norm(wo_l)
                wo_l = np.array([1.0, 0.0, 0.0]) if norm == 0 else wo_l / norm
                wo_l = np.array([wo_l[0] * math.sqrt(1 - HORIZON_Z**2), wo_l[1] * math.sqrt(1 - HORIZON_Z**2),
                                 HORIZON_Z])
            wo = np.broadcast_to(wo_l, wi.shape)
            col = None if colours is None or np.isnan(colours[a + i, 0]) else colours[a + i]
            f = mats[which[a + i]].eval(wi, wo, col)
            if weight is not None:
                f = f * weight[:, None]
            out[a + i] = np.einsum("nc,n,nc->c", f, cos[sel] * dw[sel], lrad[sel])
        if progress is not None:
            progress.update(b - a)
    return out


def _bump_weight(bump, dirs: np.ndarray) -> np.ndarray:
    """``(P,)`` what Mitsuba's normal and bump maps do to light from the world directions ``dirs (P, 3)`` at
    points with ``bump = (unperturbed normals (P, 3), cos θ_d (P,))``: 0 below the unperturbed horizon, else
    :func:`allfreq.normalmap.terminator`; 1 where ``cos θ_d`` is NaN (no such map)."""
    n0, cos_d = bump
    c = np.sum(np.asarray(dirs) * n0, axis=1)
    on = ~np.isnan(cos_d)
    out = np.ones(c.shape[0])
    out[on] = np.where(c[on] > 0.0, normalmap.terminator(c[on], cos_d[on]), 0.0)
    return out


def _local_frames(normals, tangents, eyes):
    """``(frames (P, 3, 3), wo (P, 3))``: each point's (tangent, bitangent, normal) rows and its unit view in them,
    a view from below the horizon projected onto it (as render does)."""
    nrm = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    tng = tangents - np.sum(tangents * nrm, axis=1, keepdims=True) * nrm
    tng /= np.linalg.norm(tng, axis=1, keepdims=True)
    frames = np.stack([tng, np.cross(nrm, tng), nrm], axis=1)
    wo = np.einsum("pij,pj->pi", frames, eyes)
    low = wo[:, 2] < HORIZON_Z
    if low.any():
        xy = wo[low, :2]
        norm = np.linalg.norm(xy, axis=1, keepdims=True)
        xy = np.where(norm > 0, xy / np.maximum(norm, 1e-300), [1.0, 0.0]) * math.sqrt(1 - HORIZON_Z**2)
        wo[low] = np.concatenate([xy, np.full((xy.shape[0], 1), HORIZON_Z)], axis=1)
    return frames, wo


def _sun_light(backend, points, normals, tangents, eyes, materials, dirs, irradiance, eps, colours=None, bump=None):
    """``Σ_j f(ω_j, ωo) cos θ_j V(ω_j) E_j`` at points ``(P, 3)``: the directional suns (``dirs (J, 3)`` toward
    them, irradiance ``(J, 3)``), one shadow ray each, with the full BRDF at each point's colour (``bump`` as
    :func:`_shade_points_reference`'s). ``(P, 3)``."""
    mats, which = materials
    frames, wo = _local_frames(normals, tangents, eyes)
    nrm = frames[:, 2]
    out = np.zeros((points.shape[0], 3))
    for d, e in zip(dirs, irradiance, strict=True):
        cos = nrm @ d
        weight = np.ones(points.shape[0]) if bump is None else _bump_weight(bump, d[None, :].repeat(len(cos), 0))
        lit = np.flatnonzero((cos > 0) & (weight > 0))
        if not lit.size:
            continue
        lit = lit[~backend.occluded(points[lit] + eps * nrm[lit], np.broadcast_to(d, (lit.size, 3)))]
        wi = np.einsum("pij,j->pi", frames[lit], d)
        for i in np.unique(which[lit]):
            sel = lit[which[lit] == i]
            c = None if colours is None or np.isnan(colours[sel, 0]).all() else colours[sel]
            out[sel] += mats[i].eval(wi[which[lit] == i], wo[sel], c) * ((cos[sel] * weight[sel])[:, None] * e)
    return out


def _shade_points_sampled(backend, points, normals, tangents, eyes, materials, light, sampler, rays, eps,
                          rng: np.random.Generator, progress=None, colours=None, bump=None) -> np.ndarray:
    """``∫ V f cos L dω`` at points ``(P, 3)`` by Monte Carlo (:func:`allfreq.direct.direct_light`: ``rays`` rays
    each from a mix of environment, cosine and GGX-lobe sampling, the environment's exact radiance along each);
    the arguments as :func:`_shade_points_reference`'s, ``rng`` the random stream. Returns ``(P, 3)`` radiance."""
    from .direct import direct_light

    mats, which = materials
    out = np.zeros((points.shape[0], 3))
    chunk = max(16, (1 << 20) // max(rays, 1))  # about a million rays at a time
    for a in range(0, points.shape[0], chunk):
        b = min(a + chunk, points.shape[0])
        nrm = normals[a:b] / np.linalg.norm(normals[a:b], axis=1, keepdims=True)
        tng = tangents[a:b] - np.sum(tangents[a:b] * nrm, axis=1, keepdims=True) * nrm
        tng /= np.linalg.norm(tng, axis=1, keepdims=True)
        frames = np.stack([tng, np.cross(nrm, tng), nrm], axis=1)
        wo = np.einsum("pij,pj->pi", frames, eyes[a:b])
        low = wo[:, 2] < HORIZON_Z  # seen from below the horizon (silhouettes): projected onto it, as render does
        if low.any():
            xy = wo[low, :2]
            norm = np.linalg.norm(xy, axis=1, keepdims=True)
            xy = np.where(norm > 0, xy / np.maximum(norm, 1e-300), [1.0, 0.0]) * math.sqrt(1 - HORIZON_Z**2)
            wo[low] = np.concatenate([xy, np.full((xy.shape[0], 1), HORIZON_Z)], axis=1)
        w = which[a:b]
        col = None if colours is None else colours[a:b]
        cut = None if bump is None else (bump[0][a:b], bump[1][a:b])

        def brdf_eval(wi, wl, rows, w=w, col=col, frames=frames, cut=cut):
            val = np.zeros((rows.size, 3))
            for i in np.unique(w[rows]):
                sel = w[rows] == i
                c = None if col is None or np.isnan(col[rows[sel], 0]).all() else col[rows[sel]]
                val[sel] = mats[i].eval(wi[sel], wl[sel], c)
            if cut is not None:  # Mitsuba's normal maps: wi back to world through the frame
                world = np.einsum("pji,pj->pi", frames[rows], wi)
                val *= _bump_weight((cut[0][rows], cut[1][rows]), world)[:, None]
            return val

        out[a:b] = direct_light(backend, points[a:b], frames, wo, brdf_eval, light, sampler, rays, eps, rng)
        if progress is not None:
            progress.update(b - a)
    return out


def _bounce_reference(backend, points, normals, tangents, eyes, which, mats, geo, cube_l, cube, eps, rays, quiet,
                      progress, colours=None):
    from tqdm import tqdm

    from .bounce import indirect_reference

    bar = _Progress(tqdm(total=points.shape[0], unit="pt", desc="reference (bounce)", disable=quiet,
                         file=sys.stderr), progress)
    try:
        return indirect_reference(backend, points, normals, tangents, eyes, which, mats, geo, cube_l, cube, eps,
                                  rays=rays, progress=bar, colours=colours)
    finally:
        bar.close()


def _bounce_stats(stats: dict | None, direct: np.ndarray, add: np.ndarray, err: np.ndarray, quiet: bool) -> None:
    """The bounce's share of the energy and the Monte Carlo standard error of the image's total bounce energy
    (independent points: errors add in quadrature), both relative to the total."""
    total = float(np.sum(direct) + np.sum(add))
    frac = float(np.sum(add)) / total if total > 0 else 0.0
    se = float(np.sqrt(np.sum(err**2))) / total if total > 0 else 0.0
    rms = float(np.sqrt(np.mean(np.sum(err, axis=1) ** 2)) / max(np.mean(np.sum(direct + add, axis=1)), 1e-30))
    if stats is not None:
        stats.update({"bounce_fraction": frac, "bounce_std_error": se, "bounce_point_error": rms})
    if not quiet:
        print(f"reference: the bounce adds {100 * frac:.1f}% of the energy; Monte Carlo standard error of the "
              f"total {100 * se:.3f}%, per point {100 * rms:.1f}% (rms)", file=sys.stderr)


def reference(prt_or_scene, camera: Camera, light: Lighting, cube: int = 64, per_pixel: bool = False,
              background: bool = True, quiet: bool = False, progress=None, bounces: int | None = None,
              bounce_rays: int | None = None, stats: dict | None = None, spp: int = DEFAULT_SPP,
              light_rays: int | None = None, refine_noisy: bool = True) -> Image:
    """Brute-force ground truth ``(H, W, 3)`` for the scene of a ``.prt`` file (or a Scene), no PRT approximation:
    an :class:`allfreq.images.Image`, as :func:`render_prt` returns.

    Parameters
    ----------
    prt_or_scene : PRTScene, PRTFile or Scene
        Geometry, shading frames and materials (the full BRDF specs).
    camera : Camera
    light : Lighting
        Its environment and rotation (M and the wavelets are not used).
    cube : int
        Lighting and visibility resolution (default 6×64×64).
    per_pixel : bool
        Shade every pixel's own surface point instead of interpolating vertex colours.
    spp : int
        Samples per pixel, at most (:func:`supersample`). Per vertex the vertex colours are interpolated at every
        sample (antialiased as ``render`` is); per pixel each pixel is shaded once, and at every sample where its
        primary rays straddle an edge (another object, the background or a depth step).
    progress : callable, optional
        ``progress(done, total)`` is called after every chunk of shaded points (from the calling thread); an
        exception it raises stops the computation (the viewer cancels a superseded reference this way).
    bounces : {0, 1}, optional
        1 adds one bounce of interreflection, Monte Carlo (:func:`allfreq.bounce.indirect_reference`, full
        BRDFs at both ends). Default: the ``.prt``'s own setting (0 for a file without); for a Scene what its
        file asks for (:attr:`allfreq.scene.Scene.bounces`), else 1.
    bounce_rays : int, optional
        Bounce rays per shaded point (a square number; default 64); with ``light_rays`` and ``per_pixel``, per
        pixel (default :data:`PIXEL_BOUNCE_RAYS`; its ``spp`` samples take ``bounce_rays / spp`` each, rounded
        down to a square).
    light_rays : int, optional
        0: the direct light is the quadrature over every texel of the ``cube`` (the default per vertex).
        Otherwise that many Monte Carlo rays per shaded point (:mod:`allfreq.direct`: environment, cosine and
        GGX-lobe sampling mixed, the environment's exact radiance along each ray): no texel bias for sharp lobes
        and small sources, noise instead. With ``per_pixel``, that many per pixel (default
        :data:`PIXEL_LIGHT_RAYS`), shared among its ``spp`` samples at every pixel (the pixel's area averaged as
        a box filter does).
    refine_noisy : bool
        With ``per_pixel`` and ``light_rays``: sample again the pixels whose own samples disagree most
        (:data:`PIXEL_REFINE_SHARE` of the image's variance, at most :data:`PIXEL_REFINE_PIXELS` of its pixels,
        :data:`PIXEL_REFINE_FACTOR` times the samples more; ``stats["resampled_pixels"]`` says how many).
    stats : dict, optional
        Filled with ``bounce_fraction`` (bounce / total energy over the shaded points) and ``bounce_std_error``
        (the Monte Carlo standard error of the image's bounce energy, relative to the total), and
        ``refined_pixels`` (the fraction of pixels shaded at every sample).
    """
    from tqdm import tqdm

    from . import brdf as brdf_mod
    from .scene import Scene
    from .visibility import make_backend

    if isinstance(prt_or_scene, Scene):
        verts, nrms, tngs, faces = prt_or_scene.vertices, prt_or_scene.normals, prt_or_scene.tangents, \
            prt_or_scene.faces
        objs = [(o.vertex_range, o.face_range, o.brdf) for o in prt_or_scene.objects]
        textures = [list(o.textures) for o in prt_or_scene.objects]
        uvs, colors = prt_or_scene.uvs, prt_or_scene.colors
        geom = prt_or_scene
        objs_sharp = [True] * len(objs)  # as precompute's default (every isotropic material in split mode)
        diag = prt_or_scene.diagonal
    else:
        p = prt_or_scene.prt if isinstance(prt_or_scene, PRTScene) else prt_or_scene
        verts, nrms, tngs, faces = (p.vertices.astype(np.float64), p.normals.astype(np.float64),
                                    p.tangents.astype(np.float64), p.faces.astype(np.int64))
        objs = [(tuple(o.meta["vertex_range"]), tuple(o.meta["face_range"]), brdf_mod.load_dict(o.meta["material"]))
                for o in p.objects]
        textures = [list(o.textures) for o in p.objects]
        uvs = None if p.uvs is None else p.uvs.astype(np.float64)
        colors = None if p.colors is None else p.colors.astype(np.float64)
        geom = p
        objs_sharp = [bool(o.sharp) for o in p.objects]
        # the occlusion below darkens the light the transport meets: the smooth rest by the file's own rule
        light.use_split(prt_or_scene.light_split if isinstance(prt_or_scene, PRTScene) else
                        lights_mod.split_for(o.meta.get("lobe_window", 0.0) if o.sharp else 0.0 for o in p.objects))
        diag = float(p.attrs["scene"]["diagonal"])
        if bounces is None:
            bounces = int(p.settings.get("bounces", 0))
    if bounces is None:  # a scene: what its file asks for (a Mitsuba integrator), else one bounce
        sb = getattr(prt_or_scene, "bounces", None)
        bounces = 1 if sb is None else int(sb)
    if bounces not in (0, 1):
        raise SpecError(f"--bounces {bounces} is not allowed (allowed: 0, 1)")
    if light_rays is None:
        light_rays = PIXEL_LIGHT_RAYS if per_pixel else 0
    if bounce_rays is None:
        bounce_rays = PIXEL_BOUNCE_RAYS if per_pixel and light_rays else 64
    if bounces and math.isqrt(max(bounce_rays, 0)) ** 2 != bounce_rays:  # before any work, not after the direct part
        raise SpecError(f"--bounce-rays {bounce_rays} must be a square number (a stratified m × m grid)")
    from .visibility.cutout import Cutouts

    backend = make_backend(verts, faces, "embree",
                           cutouts=Cutouts.of(faces, uvs, [(fr, tx) for (_, fr, _), tx in zip(objs, textures,
                                                                                              strict=True)]))
    eps = RAY_EPSILON * diag
    cube_l = light.cube(cube) if bounces or not light_rays else None  # the bounce's hits (a sun splatted)
    cube_d = light.cube(cube, suns=False) if not light_rays else None  # the quadrature's (suns shaded apart)
    sun_dirs, sun_e = light.suns()
    sampler = None
    if light_rays:
        from .direct import SAMPLER_CUBE, EnvironmentSampler

        if light_rays < 0:
            raise SpecError(f"--light-rays {light_rays} must be 0 (the cube quadrature) or positive")
        sampler = EnvironmentSampler(light.cube(SAMPLER_CUBE, suns=False))
    mats = [texture_mod.TexturedBRDF(b, texture_mod.first(tx, "base_color") if uvs is not None else None,
                                     texture_mod.has_vertex_colours(colors, *vr),
                                     texture_mod.mix_texture(tx) if uvs is not None else None,
                                     texture_mod.first(tx, "roughness") if uvs is not None else None)
            for (vr, _, b), tx in zip(objs, textures, strict=True)]
    if uvs is None:
        textures = [[] for _ in objs]
    face_start = np.array([fr[0] for _, fr, _ in objs])
    vert_obj = np.zeros(verts.shape[0], dtype=np.int64)
    for i, (vr, _, _) in enumerate(objs):
        vert_obj[vr[0]:vr[1]] = i
    geo = None  # what the bounce reference traces against
    if bounces:
        fobj = np.zeros(faces.shape[0], dtype=np.int64)
        for i, (_, fr, _) in enumerate(objs):
            fobj[fr[0]:fr[1]] = i
        geo = {"vertices": np.asarray(verts, np.float64), "normals": np.asarray(nrms, np.float64),
               "tangents": np.asarray(tngs, np.float64), "faces": np.asarray(faces, np.int64), "face_object": fobj,
               "uvs": uvs, "colors": colors}
    offs = spp_offsets(spp)
    bounce_parts: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    keep_parts = [True]
    rng = np.random.default_rng(0)  # one stream for every shading call: the sub-pixel samples stay independent

    def light_paths(pts, nrm, tng, eyes, which, bar, uv=None, fp=None, fac=None, bump=None):
        """Direct (and bounce) radiance ``(P, 3)`` at the surface points (their texture coordinates ``uv`` and
        footprints ``fp`` where textured, their vertex colours' factors ``fac``), emission included; the bounce
        parts are kept for the statistics. ``bump``: normal-mapped points' unperturbed normals and tilts
        (:func:`_shade_points_reference`)."""
        colours = None
        if uv is not None or fac is not None:
            colours = np.full((pts.shape[0], 5), np.nan)  # RGB, and where they vary the mix and the roughness
            for i, m in enumerate(mats):
                sel = which == i
                if m.varies and sel.any():
                    c = m.colour(None if uv is None else uv[sel], None if fp is None else fp[sel],
                                 None if fac is None else fac[sel], int(sel.sum()))
                    colours[np.flatnonzero(sel)[:, None], np.arange(c.shape[1])[None]] = c
        share = len(offs) if light_rays and per_pixel else 1  # per pixel: its rays shared among its samples
        if light_rays:
            rays = max(1, light_rays // share)
            out = _shade_points_sampled(backend, pts, nrm, tng, eyes, (mats, which), light, sampler, rays,
                                        eps, rng, bar, colours=colours, bump=bump)
        else:
            out = _shade_points_reference(backend, pts, nrm, tng, eyes, (mats, which), cube_d, cube, eps, bar,
                                          colours=colours, bump=bump)
        if sun_dirs.shape[0]:  # directional suns: exact, with a shadow ray each
            out = out + _sun_light(backend, pts, nrm, tng, eyes, (mats, which), sun_dirs, sun_e, eps, colours,
                                   bump)
        add = None
        if bounces:
            add, err = _bounce_reference(backend, pts, nrm, tng, eyes, which, mats, geo, cube_l, cube, eps,
                                         max(1, math.isqrt(bounce_rays // share)) ** 2, quiet, progress,
                                         colours=colours)
            if keep_parts[0]:
                bounce_parts.append((out.copy(), add, err))
            out = out + add
        if uv is not None and any(occluded):
            _occlude(out, add, pts, nrm, tng, eyes, which, uv, fp, colours, bump,
                     max(1, light_rays // share) if light_rays else 0)
        if uv is not None:  # emission: added where the surface is, lighting nothing else
            for i, tx in enumerate(textures):
                sel = which == i
                emit = texture_mod.emission(tx, uv[sel], None if fp is None else fp[sel]) if sel.any() else None
                if emit is not None:
                    out[sel] += emit
        return out

    occluded = [texture_mod.first(tx, "occlusion") is not None for tx in textures]

    def _occlude(out, add, pts, nrm, tng, eyes, which, uv, fp, colours, bump, rays):
        """glTF occlusion (:func:`allfreq.texture.occlusion`) at the points of occluded objects, in place: the light
        the transport carries (the environment's smooth rest, the bounce) darkened, the sharp lights and suns
        shaded apart and not (an object without sharp lights: all of it darkened, as its transport is all)."""
        occ = np.full(pts.shape[0], np.nan)
        for i, tx in enumerate(textures):
            sel = which == i
            if occluded[i] and sel.any():
                occ[sel] = texture_mod.occlusion(tx, uv[sel], None if fp is None else fp[sel])
        rows = np.flatnonzero(np.isfinite(occ))
        sharp_rows = rows[[objs_sharp[i] for i in which[rows]]]
        out[rows] *= occ[rows, None]  # an object without sharp lights: everything darkened
        if not sharp_rows.size or not light.sharp().count:
            return
        r = sharp_rows
        sub = (lambda a: None if a is None else a[r])  # noqa: E731
        bsub = None if bump is None else (bump[0][r], bump[1][r])
        sharp = light.sharp()
        if rays:  # Monte Carlo as the rest of the reference, over the smooth rest alone
            from .direct import SAMPLER_CUBE, EnvironmentSampler

            smooth = _shade_points_sampled(backend, pts[r], nrm[r], tng[r], eyes[r], (mats, which[r]),
                                           _SmoothLight(sharp.smooth, light.scale),
                                           EnvironmentSampler(light.smooth_cube(SAMPLER_CUBE)), rays, eps, rng,
                                           colours=sub(colours), bump=bsub)
        else:
            smooth = _shade_points_reference(backend, pts[r], nrm[r], tng[r], eyes[r], (mats, which[r]),
                                             light.smooth_cube(cube), cube, eps, colours=sub(colours), bump=bsub)
        lit = _sun_light(backend, pts[r], nrm[r], tng[r], eyes[r], (mats, which[r]), sharp.directions, sharp.power,
                         eps, sub(colours), bsub)
        out[r] = occ[r, None] * (smooth + (0.0 if add is None else add[r])) + lit

    surf = None
    if uvs is not None and any(textures):
        # the per-pixel quadrature shades one sample per unrefined pixel (its centre): its footprint is the pixel's;
        # Monte Carlo shades every pixel at all spp samples, each a 1/spp share of it
        surf = _TextureSampler(verts, np.asarray(faces, np.int64), uvs, camera,
                               spp if light_rays or not per_pixel else 1)
    frames = _Frames.of(_Geometry(verts, faces, uvs, getattr(geom, "handedness", None)), textures) \
        if surf is not None else None
    if per_pixel:
        bar = _Progress(tqdm(total=0, unit="px", desc="reference (per pixel)", disable=quiet, file=sys.stderr),
                        progress)

        def shade_samples(d, hits, _pixels):
            hit = hits.tri >= 0
            col = np.zeros((d.shape[0], 3))
            tri, u, v = hits.tri[hit], hits.u[hit], hits.v[hit]
            bar.bar.total = (bar.bar.total or 0) + int(hit.sum())
            bar.bar.refresh()
            if hit.any():
                pts = camera.origin + d[hit] * hits.t[hit][:, None]
                uv = fp = None
                if surf is not None:
                    uv, fp = surf.at(tri, u, v, d[hit], hits.t[hit])
                fac = None if colors is None else interpolate(colors, tri, faces, u, v)
                nrm, tng = interpolate(nrms, tri, faces, u, v), interpolate(tngs, tri, faces, u, v)
                which = np.searchsorted(face_start, tri, side="right") - 1
                bump = None
                if frames is not None:  # normal and bump maps: each sample's own frame
                    bump = (nrm / np.linalg.norm(nrm, axis=1, keepdims=True), np.full(nrm.shape[0], np.nan))
                    for i in np.unique(which):
                        sel = which == i
                        if frames.textures[i] is not None:
                            nrm[sel], tng[sel] = frames.perturb(i, (uv[sel], fp[sel]), tri[sel], u[sel], v[sel],
                                                                nrm[sel], tng[sel], -d[hit][sel])
                            if frames.textures[i].convention == "mitsuba":  # its horizon cut and terminator
                                bump[1][sel] = np.sum(nrm[sel] * bump[0][sel], axis=1)
                col[hit] = light_paths(pts, nrm, tng, -d[hit], which, bar, uv, fp, fac, bump)
            if background and (~hit).any():
                col[~hit] = light.background(d[~hit])
            return col

        try:
            if light_rays:  # Monte Carlo over the pixel too: every pixel at all spp offsets, light_rays in all
                col = np.zeros((camera.width * camera.height, 3))
                sq = np.zeros(camera.width * camera.height)  # each pixel's samples' squared luminance
                for off in offs:
                    d, hits = _hits(backend, camera, off)
                    c = shade_samples(d, hits, None)
                    col += c
                    sq += (c @ texture_mod.LUMINANCE) ** 2
                n = len(offs)
                sel = (_noisy_pixels(col @ texture_mod.LUMINANCE / n, sq / n, n) if refine_noisy
                       else np.zeros(0, np.int64))
                if sel.size:  # the pixels whose samples disagree most: the Sobol sequence continued there
                    keep_parts[0] = False  # the bounce's statistics stay those of the uniform samples
                    more = spp_offsets((PIXEL_REFINE_FACTOR + 1) * n)[n:]
                    extra = np.zeros((sel.size, 3))
                    group = max(1, min(len(more), PIXEL_REFINE_BATCH // sel.size))  # offsets a shading call
                    for a in range(0, len(more), group):
                        d = np.concatenate([camera.pixel_rays(sel, off) for off in more[a:a + group]])
                        c = shade_samples(d, backend.intersect(np.broadcast_to(camera.origin, d.shape), d), None)
                        extra += c.reshape(-1, sel.size, 3).sum(axis=0)
                    col[sel] += extra
                    col[sel] /= (n + len(more)) / n
                col /= n
                if stats is not None:
                    stats["refined_pixels"] = 1.0
                    stats["resampled_pixels"] = sel.size / col.shape[0]
            else:  # one shaded sample per pixel, all spp where the primary rays straddle an edge (geometry only)
                col = supersample(backend, camera, spp, shade_samples, face_start, shade_base=False, stats=stats)
        finally:
            bar.close()
    else:
        # the vertices of every triangle any sample can hit (primary rays only: cheap next to the shading)
        need = np.unique(np.concatenate([faces[t[t >= 0]].reshape(-1) for t in
                                         (_hits(backend, camera, off)[1].tri for off in offs)] + [np.zeros(0, int)]))
        eyes = camera.origin - verts[need]
        eyes /= np.maximum(np.linalg.norm(eyes, axis=1, keepdims=True), 1e-30)
        bar = _Progress(tqdm(total=need.size, unit="vtx", desc="reference (per vertex)", disable=quiet,
                             file=sys.stderr), progress)
        vc = np.zeros((verts.shape[0], 3))
        vuv = vfp = None
        if surf is not None:  # each vertex's texture filtered over the surface it stands for
            vuv = uvs[need]
            vfp = texture_mod.vertex_footprints(np.asarray(faces, np.int64), uvs, verts.shape[0])[need]
        try:
            vc[need] = light_paths(verts[need], nrms[need], tngs[need], eyes, vert_obj[need], bar, vuv, vfp,
                                   None if colors is None else colors[need])
        finally:
            bar.close()

        def shade_samples(d, hits, _pixels):
            hit = hits.tri >= 0
            col = np.zeros((d.shape[0], 3))
            col[hit] = interpolate(vc, hits.tri[hit], faces, hits.u[hit], hits.v[hit])
            if background and (~hit).any():
                col[~hit] = light.background(d[~hit])
            return col

        col = supersample(backend, camera, spp, shade_samples, face_start, stats=stats)
    if bounces and bounce_parts:
        _bounce_stats(stats, *(np.concatenate(x) for x in zip(*bounce_parts, strict=True)), quiet)
    return Image(col.reshape(camera.height, camera.width, 3).astype(np.float32))


def _noisy_pixels(mean: np.ndarray, mean_sq: np.ndarray, n: int) -> np.ndarray:
    """The flat indices of the pixels the per-pixel reference samples again: those whose variance of the mean
    (``(E[x²] − E[x]²) / (n − 1)`` of their ``n`` samples' luminance) holds the top :data:`PIXEL_REFINE_SHARE` of
    the image's, at most :data:`PIXEL_REFINE_PIXELS` of the pixels (none with fewer than 2 samples)."""
    if n < 2:
        return np.zeros(0, np.int64)
    var = np.maximum(mean_sq - mean * mean, 0.0) / (n - 1)
    total = float(var.sum())
    if total <= 0.0:
        return np.zeros(0, np.int64)
    order = np.argsort(-var, kind="stable")
    upto = int(np.searchsorted(np.cumsum(var[order]), PIXEL_REFINE_SHARE * total)) + 1
    return np.sort(order[:min(upto, int(PIXEL_REFINE_PIXELS * var.size))])


def write_animation(frames, out, fps: int = 30, exposure: float = 0.0, curve: str = "clamp") -> list:
    """Write linear frames (an iterable of ``(H, W, 3)``) as MP4 (``.mp4``, imageio-ffmpeg) or a PNG sequence.

    A PNG sequence is written when ``out`` contains a ``%d``-style pattern (``frames/f_%03d.png``) or names a
    folder (``frame_0000.png``, ...). Files appear atomically; an MP4 is encoded to a temporary name first.
    """
    from pathlib import Path

    from ._fileutil import atomic_path
    from .images import tonemap, write_image

    out = Path(out)
    written = []
    if out.suffix.lower() == ".mp4":
        import imageio_ffmpeg

        writer = None
        with atomic_path(out) as tmp:
            try:
                for img in frames:
                    rgb = tonemap(img, exposure, curve)
                    h, w = rgb.shape[:2]
                    rgb = np.pad(rgb, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")  # yuv420p needs even sizes
                    if writer is None:
                        writer = imageio_ffmpeg.write_frames(str(tmp), (rgb.shape[1], rgb.shape[0]), fps=fps,
                                                             codec="libx264", pix_fmt_out="yuv420p", quality=8,
                                                             macro_block_size=1, ffmpeg_log_level="error")
                        writer.send(None)
                    writer.send(np.ascontiguousarray(rgb))
            finally:
                if writer is not None:
                    writer.close()
        return [out]
    pattern = str(out) if "%" in str(out) else str(out / "frame_%04d.png")
    Path(pattern).parent.mkdir(parents=True, exist_ok=True)
    for i, img in enumerate(frames):
        written.append(write_image(pattern % i, img, exposure, curve))
    return written
