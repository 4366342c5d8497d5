"""HDR environment maps: reading, layouts, area-correct cube resampling, rotation and built-ins.

An :class:`Environment` is a function of direction, radiance ``L(d)`` in linear RGB. It can be loaded from a
file in any of the layouts of ``docs/conventions.md`` (lat-long, angular probe, horizontal / vertical cross,
six face images) or built procedurally (``builtin:studio``, ``builtin:sky``, ``builtin:uniform``,
``builtin:point``). Every environment can be resampled onto a cube with :meth:`Environment.to_cube` and
rotated with :meth:`Environment.rotated`.

Examples
--------
>>> from allfreq import envmap
>>> env = envmap.load("builtin:sky?elevation=30")
>>> env.to_cube(16).shape
(6, 16, 16, 3)
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from . import _resample, cubemap
from ._spec import as_float, as_int, as_vec3, is_builtin, resolve_builtin
from .errors import FormatError, InputError, SpecError
from .images import HDR_SUFFIXES, LDR_SUFFIXES, check_radiance, read_image, write_image

__all__ = [
    "Environment",
    "ImageEnvironment",
    "ProceduralEnvironment",
    "RotatedEnvironment",
    "load",
    "detect_layout",
    "LAYOUTS",
    "BUILTINS",
    "CUBE_SIZES",
    "rotation_matrix",
    "rotation_weights",
    "rotate_cubes",
    "parse_rotation",
    "cube_lookup",
    "save",
]

#: Layout names accepted by :func:`load` (``faces`` is a folder of six images).
LAYOUTS = ("latlong", "probe", "hcross", "vcross", "faces")
#: Allowed cube face resolutions.
CUBE_SIZES = tuple(2**k for k in range(3, 9))
#: Sub-pixels per cube-texel side that the splatting aims for (conventions.md, "Environment resampling").
#: Energy is conserved exactly at any density; a texel's covered solid angle is off by about 1/density
#: (1.5% measured at 64 for a uniform 2048×1024 map onto 6×32×32).
SPLAT_DENSITY = 64
#: Largest sub-division of one source pixel, and the most sub-pixels one resampling may use (bounds the time).
MAX_SPLIT = 16
MAX_SUBPIXELS = 100_000_000
#: Stratified samples per texel side for procedural environments, by cube size.
_PROC_SAMPLES = {8: 8, 16: 8, 32: 8, 64: 4, 128: 2, 256: 2}
#: Samples per texel side and fine-cube factor for rotations.
ROTATION_SAMPLES = 4
ROTATION_FINE = 4

_FACE_STEMS = (
    ("px", "nx", "py", "ny", "pz", "nz"),
    ("posx", "negx", "posy", "negy", "posz", "negz"),
    ("+x", "-x", "+y", "-y", "+z", "-z"),
)


def check_cube_size(n: int, what: str = "cube size") -> int:
    """Return ``n`` if it is an allowed face resolution, else raise :class:`SpecError`."""
    if n not in CUBE_SIZES:
        raise SpecError(f"{what} {n} is not allowed (a power of two from 8 to 256)")
    return int(n)


def luminance(rgb: np.ndarray) -> np.ndarray:
    """Rec. 709 luminance of ``(..., 3)`` RGB."""
    return rgb[..., 0] * 0.2126 + rgb[..., 1] * 0.7152 + rgb[..., 2] * 0.0722


def cube_lookup(cube: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """Nearest-texel radiance of a cube ``(6, N, N, 3)`` at directions ``(..., 3)``; returns ``(..., 3)``."""
    n = cube.shape[1]
    idx = cubemap.dir_to_texel(dirs, n)
    return cube.reshape(-1, cube.shape[-1])[idx]


@dataclass(frozen=True)
class EnvInfo:
    """Summary of an environment (what ``allfreq envmap info`` prints)."""

    name: str
    layout: str
    resolution: str
    power: np.ndarray  # (3,) ∫ L dω per channel, W/sr·sr = W/m² units of radiance × sr
    brightest_dir: np.ndarray  # (3,)
    brightest_radiance: np.ndarray  # (3,)
    mean_radiance: np.ndarray  # (3,) power / 4π

    def lines(self) -> list[str]:
        u, v = cubemap.dir_to_latlong(self.brightest_dir)
        p, b, m = self.power, self.brightest_radiance, self.mean_radiance
        return [
            f"environment   {self.name}",
            f"layout        {self.layout}",
            f"resolution    {self.resolution}",
            f"power         ∫L dω = ({p[0]:.6g}, {p[1]:.6g}, {p[2]:.6g}) RGB, luminance {luminance(p):.6g}",
            f"mean radiance ({m[0]:.6g}, {m[1]:.6g}, {m[2]:.6g})",
            f"brightest     direction ({self.brightest_dir[0]:+.4f}, {self.brightest_dir[1]:+.4f}, "
            f"{self.brightest_dir[2]:+.4f}) at lat-long u={float(u):.4f} v={float(v):.4f}, "
            f"radiance ({b[0]:.6g}, {b[1]:.6g}, {b[2]:.6g})",
        ]


class Environment:
    """Radiance as a function of direction: the one interface every environment implements.

    Subclasses implement :meth:`_make_cube` and :meth:`radiance`; :meth:`to_cube` caches per resolution.
    """

    name: str = "environment"
    layout: str = "procedural"

    def __init__(self) -> None:
        self._cubes: dict[int, np.ndarray] = {}
        self._blurred: dict[tuple[int, float], np.ndarray] = {}

    # -- the interface ---------------------------------------------------------------------------
    def radiance(self, dirs: np.ndarray) -> np.ndarray:
        """Radiance seen along world directions ``(..., 3)``; returns ``(..., 3)`` float32."""
        raise NotImplementedError

    def _make_cube(self, n: int) -> np.ndarray:
        raise NotImplementedError

    def to_cube(self, n: int = 32) -> np.ndarray:
        """Area-correct resampling onto a ``6 × n × n`` cube: each texel is the mean radiance over its solid angle.

        Parameters
        ----------
        n : int
            Face resolution, a power of two from 8 to 256.

        Returns
        -------
        (6, n, n, 3) float32, read-only (cached)
        """
        n = check_cube_size(int(n))
        cube = self._cubes.get(n)
        if cube is None:
            cube = np.ascontiguousarray(self._make_cube(n), dtype=np.float32)
            cube.setflags(write=False)
            self._cubes[n] = cube
        return cube

    def blurred(self, n: int, sigma_degrees: float) -> np.ndarray:
        """:meth:`to_cube` ``(n)`` blurred on the sphere by a Gaussian of ``sigma_degrees``
        (:func:`allfreq.cubemap.blur`), ``(6, n, n, 3)`` float32, read-only (cached per ``(n, σ)``).

        The blur commutes with rotations, so a rotated environment's blurred cube is this one turned
        (:meth:`allfreq.relight.Lighting.prepare`): the blur runs once per environment, not per light change.
        """
        n = check_cube_size(int(n))
        key = (n, float(sigma_degrees))
        if key not in self._blurred:
            cube = np.ascontiguousarray(cubemap.blur(self.to_cube(n), float(sigma_degrees)), dtype=np.float32)
            cube.setflags(write=False)
            self._blurred[key] = cube
        return self._blurred[key]

    def power(self) -> np.ndarray:
        """``∫ L dω`` over the sphere per channel, ``(3,)`` float64, from the source's own quadrature."""
        cube = self.to_cube(128).astype(np.float64)
        return np.einsum("fij,fijc->c", cubemap.texel_solid_angles(128), cube)

    def brightest(self) -> tuple[np.ndarray, np.ndarray]:
        """Direction ``(3,)`` and radiance ``(3,)`` of the brightest point (texel of a 6×128×128 cube)."""
        cube = self.to_cube(128)
        k = int(np.argmax(luminance(cube).reshape(-1)))
        return cubemap.texel_directions(128).reshape(-1, 3)[k], cube.reshape(-1, 3)[k].astype(np.float64)

    def resolution(self) -> str:
        return "procedural (any resolution)"

    def info(self) -> EnvInfo:
        d, b = self.brightest()
        p = self.power()
        return EnvInfo(self.name, self.layout, self.resolution(), p, d, b, p / (4.0 * math.pi))

    def rotated(self, rotation: np.ndarray) -> Environment:
        """This environment turned by the rotation matrix ``rotation`` (3×3): ``L'(d) = L(Rᵀ d)``."""
        return RotatedEnvironment(self, rotation)

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name} ({self.layout})>"


# --------------------------------------------------------------------------------------------- images
def _aspect_layout(h: int, w: int) -> str | None:
    if w == 2 * h:
        return "latlong"
    if w == h:
        return "probe"
    if 4 * w == 3 * h and w % 3 == 0:
        return "vcross"
    if 3 * w == 4 * h and w % 4 == 0:
        return "hcross"
    return None


def detect_layout(shape: tuple[int, ...], name: str = "image") -> str:
    """Layout of an image of ``shape`` ``(H, W, ...)`` from its aspect ratio; :class:`FormatError` if ambiguous."""
    h, w = int(shape[0]), int(shape[1])
    layout = _aspect_layout(h, w)
    if layout is None:
        g = math.gcd(w, h)
        raise FormatError(
            f"{name}: a {w}×{h} image has aspect ratio {w // g}:{h // g}, which is no known layout "
            "(lat-long 2:1, probe 1:1, vertical cross 3:4, horizontal cross 4:3); pass --layout"
        )
    return layout


class ImageEnvironment(Environment):
    """An environment held as an image in one of the :data:`LAYOUTS`.

    Parameters
    ----------
    image : (H, W, 3) float32 for ``latlong``/``probe``/crosses, (6, N, N, 3) for ``faces``
    layout : str
    name : str
    """

    def __init__(self, image: np.ndarray, layout: str, name: str = "image") -> None:
        super().__init__()
        image = np.ascontiguousarray(image, dtype=np.float32)
        #: Number of invalid pixels replaced by 0 when loaded with ``clamp=True``.
        self.clamped = 0
        self.name = name
        self.layout = layout
        if layout in ("hcross", "vcross"):
            rows, cols = cubemap.CROSS_CELLS[layout]["grid"]
            h, w = image.shape[:2]
            if h * cols != w * rows or h % rows:
                raise FormatError(f"{name}: a {w}×{h} image cannot be a {layout} layout ({cols}:{rows} cells)")
            self.faces = cubemap.cross_to_cube(image, layout)
        elif layout == "faces":
            if image.ndim != 4 or image.shape[0] != 6 or image.shape[1] != image.shape[2]:
                raise FormatError(f"{name}: six square faces of one size are needed, got {image.shape}")
            self.faces = image
        elif layout in ("latlong", "probe"):
            self.faces = None
        else:
            raise SpecError(f"unknown layout {layout!r} (allowed: {', '.join(LAYOUTS)})")
        if layout == "latlong" and image.shape[1] != 2 * image.shape[0]:
            raise FormatError(f"{name}: a lat-long map must be 2:1, got {image.shape[1]}×{image.shape[0]}")
        if layout == "probe" and image.shape[1] != image.shape[0]:
            raise FormatError(f"{name}: an angular probe must be square, got {image.shape[1]}×{image.shape[0]}")
        min_side = 4 if layout in ("latlong", "probe") else 1
        if min(image.shape[:2]) < min_side:
            raise FormatError(f"{name}: image of {image.shape[1]}×{image.shape[0]} pixels is too small")
        self.image = image

    def resolution(self) -> str:
        if self.faces is not None:
            m = self.faces.shape[1]
            return f"6×{m}×{m} faces" + (f" ({self.image.shape[1]}×{self.image.shape[0]} image)"
                                          if self.layout != "faces" else "")
        return f"{self.image.shape[1]}×{self.image.shape[0]}"

    @staticmethod
    def _split(ratio: float, pixels: int) -> int:
        """Sub-division ``s`` of each source pixel: ``ceil(ratio)``, bounded by MAX_SPLIT and MAX_SUBPIXELS."""
        s = max(1, min(MAX_SPLIT, math.ceil(ratio)))
        while s > 1 and pixels * s * s > MAX_SUBPIXELS:
            s -= 1
        return s

    # Cube from source, conserving energy exactly (see module _resample).
    def _make_cube(self, n: int) -> np.ndarray:
        omega = cubemap.texel_solid_angles(n)
        if self.faces is not None:
            m = self.faces.shape[1]
            if m >= n and m % n == 0:
                # Exact block average weighted by solid angle (sub-texel solid angles add up exactly).
                b = m // n
                w = cubemap.texel_solid_angles(m)[..., None]
                e = (self.faces * w).reshape(6, n, b, n, b, 3).sum(axis=(2, 4))
                return e / omega[..., None]
            s = self._split(SPLAT_DENSITY * n / m, 6 * m * m)
            energy = _resample.splat_cube(self.faces, s, n)
        elif self.layout == "latlong":
            h = self.image.shape[0]
            s = self._split(SPLAT_DENSITY * 2 * n / h, 2 * h * h)
            energy = _resample.splat_latlong(self.image, s, n)
        else:  # probe
            w = self.image.shape[1]
            s = self._split(SPLAT_DENSITY * 4 * n / w, w * w)
            energy = _resample.splat_probe(self.image, s, n)
        return energy.reshape(6, n, n, 3) / omega[..., None]

    def source_power(self) -> np.ndarray:
        """``∫ L dω`` from the source pixels and their exact (lat-long, cube) or Jacobian (probe) solid angles."""
        img = self.image.astype(np.float64)
        if self.faces is not None:
            m = self.faces.shape[1]
            return np.einsum("fij,fijc->c", cubemap.texel_solid_angles(m), self.faces.astype(np.float64))
        h, w = img.shape[:2]
        if self.layout == "latlong":
            return np.einsum("j,jic->c", cubemap.latlong_solid_angles(w, h), img)
        v, u = np.meshgrid((np.arange(h) + 0.5) / h, (np.arange(w) + 0.5) / w, indexing="ij")
        a, b = 2 * u - 1, 1 - 2 * v
        r = np.hypot(a, b)
        jac = np.where(r <= 1.0, math.pi * np.sinc(r) * math.pi, 0.0)  # π sin(πr)/r = π² sinc(r)
        return np.einsum("ji,jic->c", jac * (2.0 / w) * (2.0 / h), img)

    def power(self) -> np.ndarray:
        return self.source_power()

    def radiance(self, dirs: np.ndarray) -> np.ndarray:
        dirs = np.asarray(dirs, dtype=np.float64)
        if self.faces is not None:
            return cube_lookup(self.faces, dirs)
        h, w = self.image.shape[:2]
        if self.layout == "latlong":
            u, v = cubemap.dir_to_latlong(dirs)
        else:
            u, v = cubemap.dir_to_probe(dirs)
        # bilinear between pixel centres, as Mitsuba 3's envmap: u wraps around a lat-long map, v is clamped
        x = np.asarray(u) * w - 0.5
        y = np.clip(np.asarray(v) * h - 0.5, 0.0, h - 1.0)
        x0 = np.floor(x).astype(np.int64)
        y0 = np.minimum(np.floor(y).astype(np.int64), h - 1)
        fx = (x - x0)[..., None].astype(np.float32)
        fy = (y - y0)[..., None].astype(np.float32)
        if self.layout == "latlong":
            x1, x0 = (x0 + 1) % w, x0 % w
        else:
            x0, x1 = np.clip(x0, 0, w - 1), np.clip(x0 + 1, 0, w - 1)  # off the edge both taps are the edge
        y1 = np.minimum(y0 + 1, h - 1)
        img = self.image
        top = img[y0, x0] * (1 - fx) + img[y0, x1] * fx
        bot = img[y1, x0] * (1 - fx) + img[y1, x1] * fx
        return (top * (1 - fy) + bot * fy).astype(np.float32)

    def brightest(self) -> tuple[np.ndarray, np.ndarray]:
        if self.faces is not None:
            m = self.faces.shape[1]
            k = int(np.argmax(luminance(self.faces).reshape(-1)))
            return cubemap.texel_directions(m).reshape(-1, 3)[k], self.faces.reshape(-1, 3)[k].astype(np.float64)
        h, w = self.image.shape[:2]
        lum = luminance(self.image)
        if self.layout == "probe":
            v, u = np.meshgrid((np.arange(h) + 0.5) / h, (np.arange(w) + 0.5) / w, indexing="ij")
            lum = np.where(np.hypot(2 * u - 1, 1 - 2 * v) <= 1.0, lum, -np.inf)
        j, i = np.unravel_index(int(np.argmax(lum)), lum.shape)
        u, v = (i + 0.5) / w, (j + 0.5) / h
        d = cubemap.latlong_to_dir(u, v) if self.layout == "latlong" else cubemap.probe_to_dir(u, v)[0]
        return np.asarray(d, dtype=np.float64), self.image[j, i].astype(np.float64)


# --------------------------------------------------------------------------------------------- procedural
class ProceduralEnvironment(Environment):
    """An environment given by a vectorised function ``fn(dirs (..., 3)) -> (..., 3)`` radiance.

    :meth:`to_cube` evaluates ``fn`` at ``S × S`` stratified points per texel, weighted by their exact solid
    angles (``S`` from 8 at small cubes down to 2 at 6×256×256).
    """

    def __init__(self, fn: Callable[[np.ndarray], np.ndarray], name: str) -> None:
        super().__init__()
        self.fn = fn
        self.name = name
        self.layout = "procedural"

    def radiance(self, dirs: np.ndarray) -> np.ndarray:
        return np.asarray(self.fn(np.asarray(dirs, dtype=np.float64)), dtype=np.float32)

    def _make_cube(self, n: int) -> np.ndarray:
        s = _PROC_SAMPLES[n]
        fine = n * s
        dirs = cubemap.texel_directions(fine)
        w = cubemap.texel_solid_angles(fine)[..., None]
        val = np.asarray(self.fn(dirs), dtype=np.float64)
        e = (val * w).reshape(6, n, s, n, s, 3).sum(axis=(2, 4))
        return e / cubemap.texel_solid_angles(n)[..., None]


class ConstantEnvironment(ProceduralEnvironment):
    """Constant radiance in every direction (``builtin:uniform``): exact at every resolution."""

    def __init__(self, value: np.ndarray, name: str = "builtin:uniform") -> None:
        self.value = np.asarray(value, dtype=np.float32).reshape(3)
        super().__init__(lambda d: np.broadcast_to(self.value, d.shape[:-1] + (3,)), name)

    def _make_cube(self, n: int) -> np.ndarray:
        return np.broadcast_to(self.value, (6, n, n, 3)).copy()

    def power(self) -> np.ndarray:
        return 4.0 * math.pi * self.value.astype(np.float64)


class ScaledEnvironment(Environment):
    """``base`` times a constant ``scale`` (a Mitsuba ``envmap``'s ``scale``): ``L'(d) = s L(d)``."""

    def __init__(self, base: Environment, scale: float) -> None:
        super().__init__()
        if not (math.isfinite(scale) and scale >= 0.0):
            raise SpecError(f"environment scale {scale} must be finite and >= 0")
        self.base, self.scale = base, float(scale)
        self.name, self.layout = base.name, base.layout
        self.clamped = getattr(base, "clamped", 0)

    def resolution(self) -> str:
        return self.base.resolution()

    def radiance(self, dirs: np.ndarray) -> np.ndarray:
        return (self.base.radiance(dirs) * np.float32(self.scale)).astype(np.float32)

    def _make_cube(self, n: int) -> np.ndarray:
        return self.base.to_cube(n) * np.float32(self.scale)

    def power(self) -> np.ndarray:
        return self.base.power() * self.scale


class SunEnvironment(Environment):
    """``base`` and distant delta lights (Mitsuba's ``directional`` emitter): each sun ``j`` lights along the
    direction ``directions[j]`` (toward the light) with the irradiance ``irradiance[j]`` (W/m² at normal
    incidence, RGB: ``∫ L dω`` of the sun).

    A sun is invisible to a ray (:meth:`radiance` is ``base``'s, as Mitsuba's directional emitter is never seen),
    is an exact sharp light (:func:`allfreq.lights.extract`: its own direction and irradiance, not a texel's), and
    is splatted into the texel around it on a cube (:meth:`to_cube`: ``irradiance / Ω_texel``), so that whatever
    meets the light as a cube (the transport of an object without sharp lights, the bounce, the cube quadrature
    of the per-vertex reference) receives its power at that texel.
    """

    def __init__(self, base: Environment, directions: np.ndarray, irradiance: np.ndarray) -> None:
        super().__init__()
        d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
        e = np.broadcast_to(np.asarray(irradiance, dtype=np.float64), d.shape).copy()
        norms = np.linalg.norm(d, axis=1)
        if d.shape[0] == 0 or not (np.isfinite(d).all() and (norms > 0).all() and np.isfinite(e).all()
                                   and (e >= 0).all()):
            raise SpecError("a directional light needs a non-zero direction and a finite irradiance >= 0")
        self.base, self.directions, self.irradiance = base, d / norms[:, None], e
        self.name = f"{base.name} + {d.shape[0]} sun" + ("s" if d.shape[0] > 1 else "")
        self.layout = base.layout
        self.clamped = getattr(base, "clamped", 0)

    def resolution(self) -> str:
        return self.base.resolution()

    def radiance(self, dirs: np.ndarray) -> np.ndarray:
        return self.base.radiance(dirs)

    def _make_cube(self, n: int) -> np.ndarray:
        cube = np.array(self.base.to_cube(n), dtype=np.float32)
        flat = cube.reshape(-1, 3)
        sa = cubemap.texel_solid_angles(n).reshape(-1)
        for d, e in zip(self.directions, self.irradiance, strict=True):
            k = int(cubemap.dir_to_texel(d, n))
            flat[k] += (e / sa[k]).astype(np.float32)
        return cube

    def power(self) -> np.ndarray:
        return self.base.power() + self.irradiance.sum(axis=0)


# --------------------------------------------------------------------------------------------- rotation
@lru_cache(maxsize=8)
def rotation_weights(n: int, s: int = ROTATION_SAMPLES) -> np.ndarray:
    """Weights ``(n², s²)`` of the ``s × s`` sub-texels of a face's ``n × n`` texels: their exact solid angles,
    normalised per texel (the same on every face). Read-only, cached."""
    w = cubemap.texel_solid_angles(n * s)[0].reshape(n, s, n, s).transpose(0, 2, 1, 3).reshape(n * n, s * s)
    w = np.ascontiguousarray(w / w.sum(axis=1, keepdims=True))
    w.setflags(write=False)
    return w


class RotatedEnvironment(Environment):
    """``base`` turned by the rotation ``R``: ``L'(d) = L(Rᵀ d)``.

    Resampled in direction space from a finer cube of the base (``4n``, at most 256) with 4×4 stratified samples
    per target texel, so rotation + cube costs about a millisecond at 6×32×32.
    """

    def __init__(self, base: Environment, rotation: np.ndarray) -> None:
        super().__init__()
        r = np.asarray(rotation, dtype=np.float64)
        if r.shape != (3, 3) or not np.allclose(r @ r.T, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
            raise SpecError("the light rotation must be a proper 3×3 rotation matrix")
        if isinstance(base, RotatedEnvironment):
            r = r @ base.matrix
            base = base.base
        self.base = base
        self.matrix = r
        self.name = base.name
        self.layout = base.layout

    def resolution(self) -> str:
        return self.base.resolution()

    def radiance(self, dirs: np.ndarray) -> np.ndarray:
        return self.base.radiance(np.asarray(dirs, dtype=np.float64) @ self.matrix)

    def power(self) -> np.ndarray:
        return self.base.power()

    def _make_cube(self, n: int) -> np.ndarray:
        return self.cube_now(n)

    def cube_now(self, n: int) -> np.ndarray:
        """The rotated cube ``(6, n, n, 3)``, recomputed (not cached): the interactive path."""
        return rotate_cubes([self.base], self.matrix, n)[0]

    def rotated(self, rotation: np.ndarray) -> Environment:
        return RotatedEnvironment(self, rotation)


def rotate_cubes(envs: list[Environment], matrix: np.ndarray, n: int,
                 coarse: list[np.ndarray] = ()) -> list[np.ndarray]:
    """Environments turned by ``matrix`` on ``6 × n × n`` cubes, in one pass (:func:`allfreq._resample.rotate_gather`).

    Each of ``envs`` is resampled from its own finer cube (``4n``, at most 256) with 4×4 stratified samples per
    target texel; ``coarse`` (at most one ``(6, n, n, 3)`` cube, already on the target grid) is read at the same
    samples. One or two ``envs`` (or none, with a coarse cube). Returns float32 cubes, ``envs`` first.
    """
    fine = [e.to_cube(min(CUBE_SIZES[-1], ROTATION_FINE * n)) for e in envs]
    return _resample.rotate_gather(fine, matrix, n, ROTATION_SAMPLES, rotation_weights(n), list(coarse))


def rotation_matrix(axis: str | np.ndarray, degrees: float) -> np.ndarray:
    """Right-handed rotation by ``degrees`` about ``axis`` (``"x"``, ``"y"``, ``"z"`` or a 3-vector), ``(3, 3)``."""
    if isinstance(axis, str):
        key = axis.lower()
        if key not in ("x", "y", "z"):
            raise SpecError(f"unknown rotation axis {axis!r} (allowed: x, y, z)")
        a = np.eye(3)["xyz".index(key)]
    else:
        a = np.asarray(axis, dtype=np.float64)
        a = a / np.linalg.norm(a)
    t = math.radians(degrees)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(t) * k + (1 - math.cos(t)) * (k @ k)


def parse_rotation(text: str) -> tuple[str, list[float]]:
    """Parse ``AXIS:DEG`` or ``AXIS:START:STOP`` (an animated sweep); returns ``(axis, [deg, ...])``."""
    parts = text.split(":")
    if len(parts) not in (2, 3) or parts[0].lower() not in ("x", "y", "z"):
        raise SpecError(f"--rotate-light {text!r}: expected AXIS:DEG or AXIS:START:STOP with AXIS one of x, y, z")
    degs = [as_float(p, "--rotate-light", where="") for p in parts[1:]]
    return parts[0].lower(), degs


# --------------------------------------------------------------------------------------------- built-ins
def _dir_from_angles(elevation_deg: float, azimuth_deg: float) -> np.ndarray:
    """Direction at ``elevation`` above the horizon and ``azimuth`` measured like lat-long ``φ`` (0 = −Z, 90 = +X)."""
    e, a = math.radians(elevation_deg), math.radians(azimuth_deg)
    return np.array([math.cos(e) * math.sin(a), math.sin(e), -math.cos(e) * math.cos(a)])


def _disc(dirs: np.ndarray, centre: np.ndarray, radius_deg: float) -> np.ndarray:
    return (dirs @ centre) >= math.cos(math.radians(radius_deg))


def _studio(p: dict[str, object], where: str) -> Environment:
    k = as_float(p["intensity"], "intensity", 0.0, 1e6, where)
    lights = [  # (elevation, azimuth, radius in degrees, RGB radiance): key, rim, fill
        (45.0, 150.0, 7.0, np.array([40.0, 37.0, 33.0])),
        (35.0, 320.0, 5.0, np.array([30.0, 30.0, 34.0])),
        (20.0, 240.0, 12.0, np.array([5.0, 5.5, 6.5])),
    ]
    discs = [(_dir_from_angles(e, a), r, c) for e, a, r, c in lights]

    def fn(d: np.ndarray) -> np.ndarray:
        y = d[..., 1:2]
        out = (0.02 + 0.06 * (0.5 + 0.5 * y)) * np.array([1.0, 0.98, 0.95])
        out = np.broadcast_to(out, d.shape[:-1] + (3,)).copy()
        for c, r, rgb in discs:
            out[_disc(d, c, r)] = rgb
        return k * out

    return ProceduralEnvironment(fn, "builtin:studio")


def _sky(p: dict[str, object], where: str) -> Environment:
    elev = as_float(p["elevation"], "elevation", -90.0, 90.0, where)
    azim = as_float(p["azimuth"], "azimuth", -360.0, 360.0, where)
    radius = as_float(p["sun_radius"], "sun_radius", 0.05, 30.0, where)
    sun_k = as_float(p["sun"], "sun", 0.0, 1e7, where)
    sun_dir = _dir_from_angles(elev, azim)
    # Sun radiance chosen so that its irradiance at normal incidence is `sun` × 10 (the sky gives ~π × 0.5).
    sun_rad = sun_k * 10.0 / (2.0 * math.pi * (1.0 - math.cos(math.radians(radius))))
    zenith, horizon, ground = np.array([0.15, 0.30, 0.75]), np.array([0.75, 0.80, 0.90]), np.array([0.12, 0.10, 0.08])

    def fn(d: np.ndarray) -> np.ndarray:
        y = d[..., 1:2]
        t = np.clip(y, 0.0, 1.0) ** 0.5
        sky = horizon * (1 - t) + zenith * t
        glow = np.exp(-np.arccos(np.clip(d @ sun_dir, -1, 1)) * 3.0)[..., None] * np.array([0.8, 0.6, 0.3])
        out = np.where(y >= 0.0, sky + glow * (y >= 0.0), ground * (0.5 + 0.5 * np.exp(4 * y)))
        out = np.array(out, dtype=np.float64)
        out[_disc(d, sun_dir, radius)] = sun_rad * np.array([1.0, 0.95, 0.85])
        return out

    return ProceduralEnvironment(fn, f"builtin:sky?elevation={elev:g}&azimuth={azim:g}")


def _uniform(p: dict[str, object], where: str) -> Environment:
    raw = p["value"]
    if isinstance(raw, str) and "," in raw:
        v = as_vec3(raw, "value", where)
    else:
        v = np.full(3, as_float(raw, "value", where=where))
    if (v < 0).any():
        raise SpecError(f"{where}value={raw!r} is out of range (radiance must be >= 0)")
    return ConstantEnvironment(v)


def _point(p: dict[str, object], where: str) -> Environment:
    d = as_vec3(p["dir"], "dir", where, unit=True)
    power = as_float(p["power"], "power", 0.0, 1e9, where)
    size = check_cube_size(as_int(p["size"], "size", where=where), f"{where}size")
    faces = np.zeros((6, size, size, 3), dtype=np.float32)
    k = int(cubemap.dir_to_texel(d, size))
    faces.reshape(-1, 3)[k] = power / cubemap.texel_solid_angles(size).reshape(-1)[k]
    env = ImageEnvironment(faces, "faces", name="builtin:point")
    return env


BUILTINS: dict[str, tuple[Callable[[dict[str, object], str], Environment], dict[str, object], str]] = {
    "studio": (_studio, {"intensity": 1.0},
               "three small bright area lights over a dim gradient (sharp shadows)"),
    "sky": (_sky, {"elevation": 35.0, "azimuth": 60.0, "sun_radius": 2.0, "sun": 1.0},
            "sky gradient with a sun disc (elevation, azimuth in degrees)"),
    "uniform": (_uniform, {"value": 1.0}, "constant radiance (furnace tests)"),
    "point": (_point, {"dir": "0.4,0.8,0.45", "power": 1.0, "size": 32},
              "one bright texel of a 6×size×size cube carrying ∫L dω = power"),
}


def _load_faces_folder(folder: Path, clamp: bool) -> tuple[np.ndarray, int]:
    files = {p.stem.lower(): p for p in folder.iterdir() if p.suffix.lower() in HDR_SUFFIXES + LDR_SUFFIXES}
    for stems in _FACE_STEMS:
        if all(s in files for s in stems):
            faces = [read_image(files[s]) for s in stems]
            break
    else:
        raise FormatError(
            f"{folder}: a folder environment needs six face images named px nx py ny pz nz "
            "(or posx…negz, or +x…-z)"
        )
    shapes = {f.shape for f in faces}
    if len(shapes) != 1 or faces[0].shape[0] != faces[0].shape[1]:
        raise FormatError(f"{folder}: the six faces must be square and of one size, got {sorted(shapes)}")
    cube = np.stack(faces)
    cube, nbad = check_radiance(cube, str(folder), clamp)
    return cube, nbad


#: Environments :func:`load` keeps, most recent last (each holds its image and the cubes made of it): a new
#: ``Lighting`` of the same name or file reuses them instead of resampling the image again (issue 41).
LOAD_CACHE = 8
_LOADED: dict[tuple, Environment] = {}


def _load_key(spec, layout: str | None, clamp: bool) -> tuple | None:
    """What identifies a loaded environment: a built-in's name, a file's or folder's resolved path with its
    modification time and size (a file changed on disk is read again); None where there is nothing to key."""
    if is_builtin(spec):
        return ("builtin", str(spec), layout, clamp)
    try:
        path = Path(spec).resolve()
        st = path.stat()
    except (OSError, TypeError, ValueError):
        return None
    stamp = (st.st_mtime_ns, st.st_size)
    if path.is_dir():
        stamp += tuple((f.name, f.stat().st_mtime_ns, f.stat().st_size) for f in sorted(path.iterdir())
                       if f.is_file())
    return ("file", str(path), stamp, layout, clamp)


def load(spec: str | os.PathLike | Environment, layout: str | None = None, clamp: bool = False) -> Environment:
    """Load an environment from a path or a ``builtin:NAME?key=value`` name.

    The last :data:`LOAD_CACHE` environments loaded are kept: the same name, or the same file unchanged (its
    path, modification time and size), with the same ``layout`` and ``clamp``, gives the same object back, with
    the cubes already made of it (environments are not modified after loading).

    Parameters
    ----------
    spec : str, path or Environment
        An image file (``.exr``, ``.hdr``, ``.png``, ``.jpg``), a folder of six face images, or a built-in.
    layout : str, optional
        One of :data:`LAYOUTS`; by default detected from the aspect ratio.
    clamp : bool
        Replace NaN, Inf and negative radiance with 0 (and report it in ``env.clamped``) instead of failing.

    Raises
    ------
    InputError, SpecError
        Missing, corrupt or invalid input, with a one-line message.
    """
    if isinstance(spec, Environment):
        return spec
    if layout is not None and layout not in LAYOUTS:
        raise SpecError(f"unknown layout {layout!r} (allowed: {', '.join(LAYOUTS)})")
    key = _load_key(spec, layout, clamp)
    if key is not None and key in _LOADED:
        env = _LOADED.pop(key)
        _LOADED[key] = env  # the most recent last
        return env
    env = _load_uncached(spec, layout, clamp)
    if key is not None:
        _LOADED[key] = env
        while len(_LOADED) > LOAD_CACHE:
            _LOADED.pop(next(iter(_LOADED)))
    return env


def _load_uncached(spec, layout: str | None, clamp: bool) -> Environment:
    if is_builtin(spec):
        _, make, params, where = resolve_builtin(str(spec), BUILTINS, "environment")
        return make(params, where)
    path = Path(spec)
    if path.is_dir():
        cube, nbad = _load_faces_folder(path, clamp)
        env = ImageEnvironment(cube, "faces", name=str(path))
        env.clamped = nbad
        return env
    if not path.exists():
        raise InputError(f"{path}: no such environment file")
    img = read_image(path)
    img, nbad = check_radiance(img, str(path), clamp)
    lay = layout or detect_layout(img.shape, str(path))
    if lay == "faces":
        raise SpecError(f"{path}: layout 'faces' needs a folder of six images")
    env = ImageEnvironment(img, lay, name=str(path))
    env.clamped = nbad
    return env


# --------------------------------------------------------------------------------------------- writing
def _sample_cube_to(cube: np.ndarray, layout: str, size: int, ss: int = 2) -> np.ndarray:
    """Resample a cube onto a lat-long (``4size × 2size``) or probe (``2size``²) image, ``ss × ss`` per pixel."""
    if layout == "latlong":
        h, w = 2 * size, 4 * size
    else:
        h = w = 2 * size
    off = (np.arange(ss) + 0.5) / ss
    acc = np.zeros((h, w, 3))
    for a in off:
        for b in off:
            v, u = np.meshgrid((np.arange(h) + a) / h, (np.arange(w) + b) / w, indexing="ij")
            if layout == "latlong":
                d = cubemap.latlong_to_dir(u, v)
                acc += cube_lookup(cube, d)
            else:
                d, inside = cubemap.probe_to_dir(u, v)
                acc += cube_lookup(cube, d) * inside[..., None]
    return (acc / (ss * ss)).astype(np.float32)


def save(env: Environment, out: str | os.PathLike, layout: str = "latlong", size: int = 32) -> list[Path]:
    """Write ``env`` resampled to a ``6 × size × size`` cube in ``layout``.

    ``layout`` is ``latlong`` (``4size × 2size``), ``probe`` (``2size × 2size``), ``cross``/``hcross``,
    ``vcross``, or ``cube`` (a folder ``out`` holding ``px.exr … nz.exr``). The file type comes from the suffix
    (``.exr``, ``.hdr``; ``.png``/``.jpg`` tonemapped). Every file is written atomically.
    """
    check_cube_size(size, "--size")
    out = Path(out)
    cube = env.to_cube(size)
    if layout == "cube":
        out.mkdir(parents=True, exist_ok=True)
        suffix = ".exr"
        paths = []
        for stem, face in zip(_FACE_STEMS[0], cube, strict=True):
            paths.append(write_image(out / f"{stem}{suffix}", face))
        return paths
    if out.suffix.lower() not in HDR_SUFFIXES + LDR_SUFFIXES:
        raise SpecError(f"{out}: unknown image type {out.suffix!r} (allowed: .exr, .hdr, .png, .jpg)")
    if layout in ("cross", "hcross", "vcross"):
        img = cubemap.cube_to_cross(np.asarray(cube), "hcross" if layout == "cross" else layout)
    elif layout in ("latlong", "probe"):
        img = _sample_cube_to(np.asarray(cube), layout, size)
    else:
        raise SpecError(f"unknown output layout {layout!r} (allowed: cube, latlong, probe, cross, hcross, vcross)")
    return [write_image(out, img)]


__all__ += ["luminance", "check_cube_size", "EnvInfo", "ConstantEnvironment", "ScaledEnvironment"]
