"""Run-time relighting: sparse light × sparse transport, then the view-map lookup.

For every vertex and term, ``t_k = T_k · L`` (RGB) is the dot product of the compressed transport row with
the M-term wavelet lighting. The colour seen from ``ωo`` is ``Σ_k G_k(ωo in the local frame) t_k``.
Changing the light redoes the products; changing the view reuses the cached ``t`` and redoes only the
view-map lookups.

Two transport layouts are implemented and measured (``allfreq bench relight``):

- ``rows``: vertex-major, as stored (Wang et al.): each row's ``N`` indices gather from a dense light vector.
- ``columns``: light-coefficient-major (Ng et al.): for each of the M light coefficients, the rows that hold it.
  It touches only the M light coefficients' columns.

:func:`relight_dense` is the obviously-correct reference (every coefficient against the dense light, numpy) that
tests hold both to.

Examples
--------
>>> import allfreq
>>> scene = allfreq.load("demo.prt")                                     # doctest: +SKIP
>>> light = allfreq.Lighting("builtin:studio", terms=200, rotation=allfreq.rotation("y:30"))  # doctest: +SKIP
>>> t = scene.relight(light)                                             # doctest: +SKIP
>>> img = allfreq.render_prt(scene, allfreq.Camera.look_at((0, 1, 4), (0, 0.5, 0)), t, light)  # doctest: +SKIP
"""

from __future__ import annotations

import math
import os
import sys
import threading
from dataclasses import dataclass

import numba as nb
import numpy as np

from . import compress as compress_mod
from . import envmap, viewside, wavelet
from . import lights as lights_mod
from .errors import SpecError
from .prt import ObjectData, PRTFile, read_prt
from .sharp import light_visibility, normal_profile, shade_sharp_normal, texel_major
from .transport import HALF_TABLE, NO_TINT
from .viewside import shade, shade_vertices

__all__ = ["Lighting", "rotation", "PRTScene", "load", "relight_dense", "Transfer", "LAYOUTS"]

LAYOUTS = ("rows", "columns")
#: Rows per tile of the column layout: 16k rows × 3 float32 = 192 KB of output per tile, resident in L2.
COLUMN_TILE_ROWS = 16384
#: Whether a window sample that hits a near-mirror takes that mirror's own window toward it (issue 42,
#: :class:`allfreq.viewside.HitWindows`); off, the hit is seen along its normal only (its tail and sharp lights).
HIT_WINDOWS = True
#: Angular σ (degrees) of the spherical Gaussian that the light is blurred by before it meets the *bounce*
#: coefficients (``Lighting(bounce_blur=...)``, ``--bounce-blur``; 0: the light as it is). The bounce transport is
#: smooth in the light's direction, but its top-N Haar approximation is constant on blocks of several texels, and
#: a point-like light reads one block at its corner: the wall lit only by the floor's bounce of a one-texel
#: light came out 1.42× the closed form at the default N. Meeting a blurred light is meeting the truncated
#: transport smoothed by the same kernel: 1 °: 1.40×, 2 °: 1.17×, 3 °: 1.05×, 4 °: 1.00×, 6 °: 0.97×, 8 °: 1.01×
#: (docs/interreflection.md). The direct coefficients and the sharp lights keep the light unblurred.
BOUNCE_BLUR_DEGREES = 4.0
#: Wavelet terms of the blurred light the bounce coefficients meet (at most the light's M). The blurred light is
#: smooth: against all 6,144 terms, 64 leave 0.1–0.3% of the bounce (0.01–0.06% of the image; 32: 0.5–2%, 200:
#: 0.02–0.05%) on a glossy knot alone and a diffuse knot on a floor, under the studio and the sky. Bounce
#: coefficients are low-frequency, so nearly every one meets these columns: the 100k knot (K = 4) relights in
#: 1.20× the time of its --bounces 0 file with 64 terms, 1.29× with 200 (docs/interreflection.md).
BOUNCE_LIGHT_TERMS = 64


def rotation(*specs: str) -> np.ndarray:
    """Compose ``AXIS:DEG`` rotations (applied left to right) into one 3×3 matrix."""
    r = np.eye(3)
    for s in specs:
        axis, degs = envmap.parse_rotation(s)
        if len(degs) != 1:
            raise SpecError(f"--rotate-light {s!r}: a sweep AXIS:START:STOP needs --frames")
        r = envmap.rotation_matrix(axis, degs[0]) @ r
    return r


class Lighting:
    """An environment, rotated and exposed, reduced to its M most important wavelet terms.

    Parameters
    ----------
    env : str, path or Environment
        ``builtin:NAME``, an image file, or an Environment.
    terms : int
        M, the number of wavelet coefficients kept (default 200).
    rotation : (3, 3) array, optional
        The light rotation ``R``: the environment seen is ``L(Rᵀ d)``.
    exposure : float
        Stops: radiance is scaled by ``2 ** exposure``.
    weighting : str
        Coefficient ranking, ``"area"`` (default) or ``"magnitude"`` (see :func:`allfreq.wavelet.select`).
    sharp_lights : int
        At most this many directional lights are taken out of the environment's compact bright part for the
        objects precomputed with ``--glossy lobe`` or ``split`` (:mod:`allfreq.lights`); 0 leaves the environment whole.
    bounce_blur : float
        σ in degrees of the spherical Gaussian blur of the light that the bounce coefficients meet
        (:data:`BOUNCE_BLUR_DEGREES`; 0: unblurred). The direct coefficients always meet the light as it is.
    bounce_terms : int, optional
        Wavelet terms of that blurred light (default: :data:`BOUNCE_LIGHT_TERMS`, at most ``terms``).
    """

    def __init__(self, env, terms: int = 200, rotation: np.ndarray | None = None, exposure: float = 0.0,
                 weighting: str = "area", layout: str | None = None, clamp: bool = False,
                 sharp_lights: int = lights_mod.MAX_LIGHTS, bounce_blur: float = BOUNCE_BLUR_DEGREES,
                 bounce_terms: int | None = None) -> None:
        if terms < 1:
            raise SpecError(f"--light-terms {terms} must be at least 1")
        base = envmap.load(env, layout=layout, clamp=clamp)
        self.base = base
        self.rotation = np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64)
        self.env = base if rotation is None else base.rotated(self.rotation)
        self.terms = int(terms)
        self.scale = float(2.0**exposure)
        self.weighting = weighting
        if not 0 <= int(sharp_lights) <= 256:
            raise SpecError(f"--sharp-lights {sharp_lights} is out of range (allowed: 0 to 256)")
        self.sharp_lights = int(sharp_lights)
        if not (math.isfinite(bounce_blur) and 0.0 <= bounce_blur <= 30.0):
            raise SpecError(f"--bounce-blur {bounce_blur} is out of range (allowed: 0 to 30 degrees)")
        self.bounce_blur = float(bounce_blur)
        bt = min(self.terms, BOUNCE_LIGHT_TERMS) if bounce_terms is None else int(bounce_terms)
        if bt < 1:
            raise SpecError(f"--bounce-light-terms {bt} must be at least 1")
        self.bounce_terms = bt
        self._cubes: dict[str, dict[int, np.ndarray]] = {"direct": {}, "bounce": {},
                                                         **{"smooth:" + r: {} for r in lights_mod.SPLITS}}
        self._bounce: dict[int, wavelet.SparseLight] = {}
        self._sparse: dict[int, wavelet.SparseLight] = {}
        self._smooth: dict[tuple[str, int], wavelet.SparseLight] = {}
        self._sharp: dict[str, lights_mod.SharpLights] = {}
        #: The rule the sharp lights are taken by (:data:`allfreq.lights.SPLITS`): a scene sets its own
        #: (:attr:`PRTScene.light_split`) when it relights; both rules' results stay cached.
        self.split = "narrow"

    def use_split(self, split: str) -> None:
        """Take the sharp lights by the rule ``split`` (``"narrow"`` or ``"wide"``, :mod:`allfreq.lights`) from now
        on; what either rule made stays cached, so scenes of different rules can share one Lighting."""
        if split not in lights_mod.SPLITS:
            raise SpecError(f"unknown light split {split!r} (allowed: {', '.join(lights_mod.SPLITS)})")
        self.split = split

    def sharp(self) -> lights_mod.SharpLights:
        """The sharp lights in world space (rotated, exposed) and the smooth rest (:mod:`allfreq.lights`), by the
        rule :attr:`split`.

        The extraction runs once per environment, count and rule (:func:`allfreq.lights.extract_cached`); the
        rotation only turns it. ``smooth`` is rotated like :attr:`env` (not exposed, as :attr:`env`).
        """
        if self.split not in self._sharp:
            base = lights_mod.extract_cached(self.base, self.sharp_lights, self.split)
            smooth = base.smooth if self.env is self.base else base.smooth.rotated(self.rotation)
            self._sharp[self.split] = lights_mod.SharpLights(base.directions @ self.rotation.T,
                                                             base.power * self.scale, base.threshold, smooth)
        return self._sharp[self.split]

    def prepare(self, n: int, direct: bool = True, smooth: bool = False, bounce: bool = False) -> None:
        """Make the ``6 × n × n`` cubes that a relight needs, those not made yet, in one resampling pass.

        ``direct``: the environment; ``smooth``: its smooth rest (:meth:`sharp`); ``bounce``: the environment
        blurred by :attr:`bounce_blur`. A rotated environment's cubes are gathered together from their finer
        cubes (:func:`allfreq.envmap.rotate_cubes`: one set of rotated sample directions for all), and the blurred
        one is the base environment's blurred cube turned (:meth:`allfreq.envmap.Environment.blurred`: the blur
        commutes with rotation, so it runs once per environment). Every cube comes out as it would alone, so
        calling this first only saves time; :meth:`sparse`, :meth:`sparse_smooth` and :meth:`sparse_bounce`
        call it for what they need.
        """
        if smooth and self.sharp().count == 0:
            smooth, direct = False, True  # the smooth rest is the environment itself
        if bounce and self.bounce_blur == 0:
            bounce, direct = False, True  # the bounce coefficients meet the environment as it is
        sk = "smooth:" + self.split
        want = [k for k, on in (("direct", direct), (sk, smooth), ("bounce", bounce))
                if on and n not in self._cubes[k]]
        if not want:
            return
        rotated = isinstance(self.env, envmap.RotatedEnvironment)
        src = self.env.base if rotated else self.env
        turn = self.env.matrix if rotated else None
        # (name, rotation or None, source environment or a cube already on the grid); one pass per rotation
        jobs = []
        if "direct" in want:
            jobs.append(("direct", turn, src))
        if sk in want:
            smooth_src = lights_mod.extract_cached(self.base, self.sharp_lights, self.split).smooth
            jobs.append((sk, None if self.env is self.base else self.rotation, smooth_src))
        if "bounce" in want:
            jobs.append(("bounce", turn, src.blurred(n, self.bounce_blur)))
        groups: dict[bytes | None, list] = {}
        for job in jobs:
            groups.setdefault(None if job[1] is None else job[1].tobytes(), []).append(job)
        for group in groups.values():
            envs = [j for j in group if isinstance(j[2], envmap.Environment)]
            cubes = [j for j in group if not isinstance(j[2], envmap.Environment)]
            if group[0][1] is None:
                made = [j[2].to_cube(n) for j in envs] + [j[2] for j in cubes]
            else:
                made = envmap.rotate_cubes([j[2] for j in envs], group[0][1], n, [j[2] for j in cubes])
            for (name, _, _), cube in zip(envs + cubes, made, strict=True):
                self._cubes[name][n] = np.asarray(cube, dtype=np.float32) * np.float32(self.scale)

    def sparse_smooth(self, n: int) -> wavelet.SparseLight:
        """The M-term approximation of the smooth part (the environment less its sharp lights), cached."""
        sh = self.sharp()
        if sh.count == 0:
            return self.sparse(n)
        key = (self.split, n)
        if key not in self._smooth:
            self.prepare(n, direct=False, smooth=True)
            self._smooth[key] = wavelet.select(self._cubes["smooth:" + self.split][n], self.terms, self.weighting)
        return self._smooth[key]

    def smooth_cube(self, n: int) -> np.ndarray:
        """The smooth rest of the light (the environment less its sharp lights, rotated and exposed) on a
        ``6 × n × n`` cube, ``(6, n, n, 3)`` float32 (cached: do not modify)."""
        if self.sharp().count == 0:
            return self._full_cube(n)
        self.prepare(n, direct=False, smooth=True)
        return self._cubes["smooth:" + self.split][n]

    def _full_cube(self, n: int) -> np.ndarray:
        self.prepare(n)
        return self._cubes["direct"][n]

    def cube(self, n: int, suns: bool = True) -> np.ndarray:
        """The rotated, exposed environment on a ``6 × n × n`` cube, ``(6, n, n, 3)`` (a copy of the cached one);
        ``suns=False``: without the splat of its directional suns (:meth:`suns`, shaded apart)."""
        if not suns and isinstance(self.base, envmap.SunEnvironment):
            rest = self.base.base if self.env is self.base else self.base.base.rotated(self.rotation)
            return np.asarray(rest.to_cube(n), dtype=np.float32) * np.float32(self.scale)
        return self._full_cube(n).copy()

    def suns(self) -> tuple[np.ndarray, np.ndarray]:
        """The environment's directional suns (:class:`allfreq.envmap.SunEnvironment`), rotated and exposed:
        directions toward them ``(J, 3)`` and irradiance ``(J, 3)`` (``(0, 3)`` each without)."""
        if not isinstance(self.base, envmap.SunEnvironment):
            return np.zeros((0, 3)), np.zeros((0, 3))
        return self.base.directions @ self.rotation.T, self.base.irradiance * self.scale

    def sparse(self, n: int) -> wavelet.SparseLight:
        """The M-term approximation at face resolution ``n`` (cached)."""
        if n not in self._sparse:
            self._sparse[n] = wavelet.select(self._full_cube(n), self.terms, self.weighting)
        return self._sparse[n]

    def sparse_bounce(self, n: int) -> wavelet.SparseLight:
        """The M-term approximation of the light the bounce coefficients meet: the whole environment (sharp lights
        included) blurred by :attr:`bounce_blur` degrees on the sphere (:func:`allfreq.cubemap.blur`), cached."""
        if self.bounce_blur == 0 and self.bounce_terms == self.terms:
            return self.sparse(n)
        if n not in self._bounce:
            if self.bounce_blur == 0:
                cube = self._full_cube(n)
            else:
                self.prepare(n, direct=False, bounce=True)
                cube = self._cubes["bounce"][n]
            self._bounce[n] = wavelet.select(cube, self.bounce_terms, self.weighting)
        return self._bounce[n]

    def background(self, dirs: np.ndarray) -> np.ndarray:
        """Radiance of the (rotated, exposed) environment along world directions ``(..., 3)``."""
        return self.env.radiance(dirs) * np.float32(self.scale)


@dataclass
class Transfer:
    """The relit per-vertex vectors: ``t[i]`` is ``(V_i, K_i, 3)`` float32 for object ``i``.

    With sharp lights (split glossy mode), ``vis[i]`` is the ``(V_i, J)`` visibility of each light at the
    vertices of object ``i`` (None for an object without them), and ``light_dirs (J, 3)`` / ``light_power (J, 3)``
    the lights in world space.
    """

    t: list[np.ndarray]
    seconds: float = 0.0
    light_terms: int = 0
    vis: list[np.ndarray | None] | None = None
    light_dirs: np.ndarray | None = None
    light_power: np.ndarray | None = None
    #: Where an object has a lobe window (``--glossy lobe``): the smooth rest of the light on the visibility
    #: bits' cube, ``(6 c², 3)`` float32 (:func:`allfreq.viewside.shade_lobe`)
    smooth: np.ndarray | None = None
    #: Where such an object has bounce coefficients: what its vertices' rays hit on a coarse cube and the hits'
    #: radiance under this light, per object (:class:`allfreq.viewside.Occluder`; None elsewhere): the window's
    #: bounce, where its bits say blocked (:meth:`PRTScene.occluders`)
    occluder: list[viewside.Occluder | None] | None = None
    #: Where an object has a normal or bump map: the moments ``(10, 3)`` of the light its transport met
    #: (:func:`allfreq.normalmap.light_moments`), per object (None for the others): the tail's irradiance ratio
    tail_moments: list[np.ndarray | None] | None = None
    #: The arrays that ``t`` are views of: ``(t_all (ΣV, K, 3), [(object, start, stop)])`` per group of objects
    #: relit together (:meth:`PRTScene.columns`; the rows layout: each object its own), and the sharp lights'
    #: visibility of every sharp object ``(ΣV, J)`` with each object's rows
    groups: list[tuple] | None = None
    vis_all: tuple | None = None
    #: With ``relight(..., clusters=True)``: each compressed object's projections ``(C, K, B + 1, H, 3)``
    #: (:func:`allfreq.compress.fold`; None for the others)
    projections: list[np.ndarray | None] | None = None

    @property
    def sharp_count(self) -> int:
        return 0 if self.light_dirs is None else int(self.light_dirs.shape[0])


# --------------------------------------------------------------------------------------------- kernels
@nb.njit(parallel=True, cache=True, nogil=True, fastmath=True)
def _relight_rows(index, value, half, light, size, tint, out):
    """``out[v, k, c] = Σ_m value[v, k, m] · light[index[v, k, m], c]`` (vertex-major), entries with an index
    ``>= size`` (bounce coefficients, gathering the second half of ``light``: the full environment, blurred)
    summed apart and scaled by ``tint[v, k, c]``. Without bounce coefficients pass ``size = len(light)`` (tint unused).

    ``value`` holds float16 bit patterns (uint16), decoded through ``half`` (:data:`HALF_TABLE`).
    """
    nv, kk, nm = index.shape
    tinted = tint.shape[0] == nv and tint.shape[1] == kk
    for v in nb.prange(nv):
        for k in range(kk):
            r = np.float32(0.0)
            g = np.float32(0.0)
            b = np.float32(0.0)
            rb = np.float32(0.0)
            gb = np.float32(0.0)
            bb = np.float32(0.0)
            for m in range(nm):
                x = half[value[v, k, m]]
                j = index[v, k, m]
                if j < size:
                    r += x * light[j, 0]
                    g += x * light[j, 1]
                    b += x * light[j, 2]
                else:
                    rb += x * light[j, 0]
                    gb += x * light[j, 1]
                    bb += x * light[j, 2]
            if tinted:
                out[v, k, 0] = r + tint[v, k, 0] * rb
                out[v, k, 1] = g + tint[v, k, 1] * gb
                out[v, k, 2] = b + tint[v, k, 2] * bb
            else:
                out[v, k, 0] = r
                out[v, k, 1] = g
                out[v, k, 2] = b


@nb.njit(parallel=True, cache=True, nogil=True, fastmath=True)
def _relight_columns(col_ptr, col_row, col_val, half, light_idx, light_val, nrows, parts, tile_start, size, tint):
    """Column layout: ``parts`` row tiles, each with its own CSC; only the light's columns are read.

    ``col_row`` holds uint16 row offsets within the tile that starts at ``tile_start[p]``. Entries of columns
    ``>= size`` (bounce coefficients) are scaled by their row's ``tint (nrows, 3)`` as they are added (a read
    per bounce entry; no buffer). Without bounce coefficients pass ``size`` above every column.
    """
    out = np.zeros((nrows, 3), dtype=np.float32)
    ncols = light_idx.size
    for p in nb.prange(parts):
        base = tile_start[p]
        for c in range(ncols):
            j = light_idx[c]
            lr, lg, lb = light_val[c, 0], light_val[c, 1], light_val[c, 2]
            a = col_ptr[p, j]
            e = col_ptr[p, j + 1]
            if j < size:
                for q in range(a, e):
                    row = base + col_row[q]
                    x = half[col_val[q]]
                    out[row, 0] += x * lr
                    out[row, 1] += x * lg
                    out[row, 2] += x * lb
            else:
                for q in range(a, e):
                    row = base + col_row[q]
                    x = half[col_val[q]]
                    out[row, 0] += x * lr * tint[row, 0]
                    out[row, 1] += x * lg * tint[row, 1]
                    out[row, 2] += x * lb * tint[row, 2]
    return out


# --------------------------------------------------------------------------------------------- reference
def relight_dense(obj: ObjectData, light: wavelet.SparseLight,
                  full: wavelet.SparseLight | None = None) -> np.ndarray:
    """Reference relight against the dense light: ``Σ_j T[v, k, j] L[index j]`` over every stored coefficient,
    numpy float64, ``(V, K, 3)`` (the product ``T (V, K, 6n²) @ L (6n², 3)`` with ``T`` kept sparse: the full
    matrix took 29 s at 3,000 vertices with the bounce's second half, for the same sums).

    With bounce coefficients (``obj.tint``, stored at ``6n² + j``), those apply to ``full`` (default:
    ``light``) and are tinted.
    """
    v = obj.index.shape[0]
    size = 6 * light.n * light.n
    ld = light.dense().reshape(size, 3).astype(np.float64)
    lf = (full or light).dense().reshape(size, 3).astype(np.float64)
    if obj.cpca is not None:  # the clusters' rows rebuilt densely (allfreq.compress)
        return compress_mod.relight_reference(obj.cpca, ld, lf, obj.tint)
    out = np.zeros(obj.index.shape[:2] + (3,))
    for a in range(0, v, 4096):  # (chunk, K, N, 3) gathers at a time
        idx = obj.index[a:a + 4096].astype(np.int64)
        vals = obj.values_f32()[a:a + 4096].astype(np.float64)
        direct = idx < size
        out[a:a + 4096] = np.einsum("vkn,vknc->vkc", np.where(direct, vals, 0.0), ld[np.where(direct, idx, 0)])
        if obj.tint is not None:
            bounce = np.einsum("vkn,vknc->vkc", np.where(direct, 0.0, vals), lf[np.where(direct, 0, idx - size)])
            out[a:a + 4096] += obj.tint[a:a + 4096].astype(np.float64) * bounce
    return out


@nb.njit(parallel=True, cache=True, nogil=True, fastmath=True)
def _terms_at(t, rows, g, out):
    """``out[i] = Σ_k t[rows[i], k] g[k]`` (RGB): the rows' radiance seen where every view map reads ``g (K, 3)``
    (PRTScene.occluders: along the normal)."""
    for i in nb.prange(rows.shape[0]):
        r = rows[i]
        for c in range(3):
            acc = 0.0
            for k in range(g.shape[0]):
                acc += t[r, k, c] * g[k, c]
            out[i, c] = acc


# --------------------------------------------------------------------------------------------- scene
@nb.njit(parallel=True, cache=True, nogil=True)
def _build_columns(index, value, size, bounds, ptr, row_out, val_out):
    """Counting sort of every row tile's entries by coefficient: a CSC per tile, rows ascending in a column.

    ``index, value (R, N)`` (value as float16 bits), tile ``p`` covers rows ``bounds[p]:bounds[p+1]``; ``ptr``
    ``(P, size + 1)`` must hold each tile's entry offsets (their bases) on entry. Zero values are skipped.
    """
    parts = bounds.size - 1
    m = index.shape[1]
    for p in nb.prange(parts):
        counts = np.zeros(size, dtype=np.int64)
        for r in range(bounds[p], bounds[p + 1]):
            for q in range(m):
                if value[r, q] & 0x7FFF:  # skip +0 and -0
                    counts[index[r, q]] += 1
        base = ptr[p, 0]
        acc = base
        for j in range(size):
            ptr[p, j] = acc
            acc += counts[j]
        ptr[p, size] = acc
        fill = ptr[p, :size].copy()
        for r in range(bounds[p], bounds[p + 1]):
            for q in range(m):
                if value[r, q] & 0x7FFF:
                    j = index[r, q]
                    k = fill[j]
                    row_out[k] = r - bounds[p]
                    val_out[k] = value[r, q]
                    fill[j] = k + 1


class _Columns:
    """Light-coefficient-major copy of the transport of one object, or of several that meet the same light
    (their vertices one after another), cut into ``parts`` row tiles (a CSC per tile)."""

    def __init__(self, index: np.ndarray, value_bits: np.ndarray, size: int, parts: int) -> None:
        v, k, m = index.shape
        rows = v * k
        bounds = np.linspace(0, rows, parts + 1).astype(np.int64)
        if np.diff(bounds).max() > 65536:
            raise ValueError("a column tile holds more than 65536 rows")
        index = index.reshape(rows, m)
        value = value_bits.reshape(rows, m)
        nonzero = (value & 0x7FFF) != 0
        per_tile = np.add.reduceat(nonzero.sum(axis=1), bounds[:-1]) if rows else np.zeros(parts, np.int64)
        ptr = np.zeros((parts, size + 1), dtype=np.int64)
        ptr[:, 0] = np.concatenate([[0], np.cumsum(per_tile)[:-1]])
        total = int(per_tile.sum())
        self.row = np.empty(total, dtype=np.uint16)  # row offsets within the tile
        self.val = np.empty(total, dtype=np.uint16)  # float16 bits
        _build_columns(index, value, size, bounds, ptr, self.row, self.val)
        self.ptr = ptr
        self.tile_start = bounds[:-1].copy()
        self.parts = parts
        self.shape = (v, k)
        self.nbytes = self.ptr.nbytes + self.row.nbytes + self.val.nbytes


def _free_refs() -> int:
    """``sys.getrefcount`` of an array that nothing else holds, seen as :meth:`_Scratch.get` sees one (its list's
    entry, the loop's name, the call's argument: 3 in CPython 3.11), measured on this interpreter."""
    held = [np.empty(1)]
    for a in held:
        return sys.getrefcount(a)
    return 0


_FREE_REFS = _free_refs()


class _Scratch:
    """The arrays a light change writes whole (a compressed object's ``t``, the sharp lights' visibility ``(V,
    J)``), kept for the next one: a new array of 48–64 MB is page-faulted in at each light change, 3 ms each at
    1M vertices (measured 2026-12-25). An array is handed out again only when nothing else holds it or a view of
    it (its reference count), so a :class:`Transfer` a caller keeps is never written over; two a use, so that
    ``tr = scene.relight(light)`` in a loop takes them in turn."""

    KEEP = 2

    def __init__(self) -> None:
        self._held: dict[object, list[np.ndarray]] = {}
        self._lock = threading.Lock()

    def get(self, key: object, shape: tuple[int, ...], dtype=np.float32) -> np.ndarray:
        with self._lock:
            arrays = self._held.setdefault(key, [])
            for a in arrays:
                if a.shape == shape and a.dtype == dtype and sys.getrefcount(a) <= _FREE_REFS:
                    return a
            fresh = np.empty(shape, dtype)
            arrays.append(fresh)
            if len(arrays) > self.KEEP:  # the oldest is let go (whoever holds it keeps it)
                arrays.pop(0)
            return fresh


#: Rays a batch of the near-mirrors' occluder rays (:meth:`PRTScene._occluder_hits`): about 100 MB of
#: temporaries a batch, whatever the object's size.
OCCLUDER_CHUNK_RAYS = 1 << 20


class PRTScene:
    """A precomputed scene ready to relight and render (the run-time object of the Python API).

    Parameters
    ----------
    prt : PRTFile or path
    layout : {"rows", "columns"}
        Transport layout for :meth:`relight`: ``columns`` (default) measured faster than ``rows`` at 100k
        vertices, K = 4, N = 128, M = 200 (12 ms against 20 ms; ``allfreq bench relight``).
    """

    def __init__(self, prt: PRTFile | str | os.PathLike, layout: str = "columns") -> None:
        self.prt = prt if isinstance(prt, PRTFile) else read_prt(prt)
        if layout not in LAYOUTS:
            raise SpecError(f"unknown transport layout {layout!r} (allowed: {', '.join(LAYOUTS)})")
        self.layout = layout
        self.n = self.prt.cube
        self._columns: list[_Columns] | None = None
        self._cpca_cols: dict[int, _Columns] = {}  # compressed objects' vectors in the column layout
        self._groups: list[tuple] = []  # each column copy's objects and vertex spans, and its tints (columns)
        # float16 bit patterns for the kernels (q8 files are decoded to float16 once, here)
        self._frames: np.ndarray | None = None  # (V, 9) orthonormal (n, t, b) per vertex, built on first use
        self._gm: list[np.ndarray] | None = None  # view maps as contiguous float32, built on first use
        self._values = [np.ascontiguousarray(o.values_f32().astype(np.float16) if o.value.dtype == np.int8
                                             else o.value).view(np.uint16) for o in self.prt.objects]
        self._index = [np.ascontiguousarray(o.index) for o in self.prt.objects]
        self._tints = [None if o.tint is None else np.ascontiguousarray(o.tint, dtype=np.float32)
                       for o in self.prt.objects]
        self._backend = None
        self._bits_t: dict[str, tuple] = {}  # the texel-major visibility bits of every sharp object (_texel_bits)
        self._occ_hits: dict[tuple[int, int], tuple] = {}  # the lobe windows' occluder rays (occluders)
        self._occ_need: np.ndarray | None = None  # their hit triangles' vertices, every object's
        self._profiles: dict[int, np.ndarray] = {}  # each object's BRDF seen along the normal (occluders)
        self._g_normal: dict[tuple[int, int], np.ndarray] = {}  # each object's G_k(n) (occluders)
        self._occ_plan: dict[tuple, list] = {}  # the occluders' gathers per group and material, per K and HIT_WINDOWS
        self._faces64 = np.ascontiguousarray(self.prt.faces, dtype=np.int64)
        self._hw: tuple | None = None  # the near-mirrors' windows at the occluders' hits (_hit_windows)
        self._scratch = _Scratch()  # t of compressed objects and the lights' visibility, kept between light changes
        self._fold_tints: dict[int, np.ndarray | None] = {}  # what compress.fold takes, per object (cluster_halves)
        self._light_split: str | None = None  # light_split's override (None: by the objects' windows)

    def show(self, environments=(), height: int = 480, **kw):
        """This scene's relightable viewer in a notebook (:func:`allfreq.show`: a widget with the light and the
        camera as traitlets; ``pip install 'allfreq[notebook]'``)."""
        # the one call from here up into the viewer package, made only when asked (as trimesh's Scene.show)
        from .viewer import show

        return show(self, environments, height, **kw)

    @property
    def objects(self) -> list[ObjectData]:
        return self.prt.objects

    @property
    def has_bounce(self) -> bool:
        """Whether any object holds bounce coefficients (``--bounces 1``)."""
        return any(t is not None for t in self._tints)

    def _texel_bits(self) -> tuple[np.ndarray, np.ndarray, list[tuple[int, int]]]:
        """Every sharp object's visibility bits side by side, texel-major ``(B, ΣV_i)``
        (:func:`allfreq.sharp.texel_major`), their vertices' normals ``(ΣV_i, 3)`` and each object's columns
        (None for objects without bits), cached: a copy as large as the bits, made once so that every light change
        reads only its taps' bytes, in one lookup however many objects there are."""
        if "all" not in self._bits_t:
            cols, start, parts, nrm = [], 0, [], []
            for o in self.objects:
                if o.sharp:
                    a, b = o.meta["vertex_range"]
                    parts.append(texel_major(o.visibility))
                    nrm.append(self.prt.normals[a:b])
                    cols.append((start, start + (b - a)))
                    start += b - a
                else:
                    cols.append(None)
            bits = np.concatenate(parts, axis=1) if parts else np.zeros((0, 0), np.uint8)
            normals = np.concatenate(nrm) if nrm else np.zeros((0, 3), np.float32)
            self._bits_t["all"] = (np.ascontiguousarray(bits), np.ascontiguousarray(normals, dtype=np.float32), cols)
        return self._bits_t["all"]

    @property
    def backend(self):
        if self._backend is None:
            from .visibility import make_backend
            from .visibility.cutout import Cutouts

            p = self.prt
            cut = Cutouts.of(p.faces, p.uvs, [(tuple(o.meta["face_range"]), o.textures) for o in self.objects])
            self._backend = make_backend(p.vertices, p.faces, "embree", cutouts=cut)
        return self._backend

    def columns(self) -> list[_Columns]:
        """The column copies, built on first use: one per group of objects that meet the same light the same way
        (sharp lights or not, bounce coefficients or not, the same K and N), their vertices one after another,
        so that a scene of many small objects costs one kernel call per group, not per object
        (:attr:`_groups`: each group's objects and their vertex spans). Rows are cut into tiles of
        COLUMN_TILE_ROWS so that every tile's output (``rows × 3`` float32) stays in cache while the M columns
        sweep it."""
        if self._columns is None:
            groups: dict[tuple, list[int]] = {}
            for i, (o, tint) in enumerate(zip(self.objects, self._tints, strict=True)):
                if o.cpca is not None:  # compressed: relit by its clusters (_relight_compressed)
                    continue
                key = (bool(o.sharp), int(o.bounces), tint is None) + tuple(o.index.shape[1:])
                groups.setdefault(key, []).append(i)
            self._columns, self._groups = [], []
            for members in groups.values():
                index = np.concatenate([self._index[i] for i in members]) if len(members) > 1 \
                    else self._index[members[0]]
                vals = np.concatenate([self._values[i] for i in members]) if len(members) > 1 \
                    else self._values[members[0]]
                tints = [self._tints[i] for i in members]
                tint = None if tints[0] is None else np.ascontiguousarray(np.concatenate(tints))
                rows = index.shape[0] * index.shape[1]
                parts = max(nb.config.NUMBA_NUM_THREADS, -(-rows // COLUMN_TILE_ROWS))
                size = 6 * self.n * self.n * (1 + self.objects[members[0]].bounces)
                self._columns.append(_Columns(index, vals, size, parts))
                spans = np.cumsum([0] + [self._index[i].shape[0] for i in members])
                self._groups.append(([(i, int(spans[j]), int(spans[j + 1])) for j, i in enumerate(members)], tint))
        return self._columns

    def _cpca_projections(self, i: int, li: wavelet.SparseLight, bl: wavelet.SparseLight | None):
        """Compressed object ``i``'s light projections on every cluster vector, ``(C K (B + 1), 3)`` float32 on
        their direct halves (against ``li``) and on their bounce halves (against ``bl``; None without it): the
        vectors in the column layout (built on first use), so only the light's M columns are read."""
        cp = self.objects[i].cpca
        if i not in self._cpca_cols:
            nc, kk, nb1, j = cp.basis_index.shape
            rows = nc * kk * nb1
            parts = max(nb.config.NUMBA_NUM_THREADS, -(-rows // COLUMN_TILE_ROWS))
            self._cpca_cols[i] = _Columns(cp.basis_index.reshape(rows, 1, j), cp.basis_value.view(np.uint16)
                                          .reshape(rows, 1, j), 2 * cp.size, parts)
        col = self._cpca_cols[i]
        rows, above = col.shape[0], 2 * cp.size  # no tint here: combine applies it per vertex
        pd = _relight_columns(col.ptr, col.row, col.val, HALF_TABLE, li.indices, li.values, rows, col.parts,
                              col.tile_start, above, NO_TINT.reshape(0, 3))
        pb = None
        if bl is not None and col.ptr[:, cp.size].sum() < col.ptr[:, -1].sum():  # the vectors have a bounce half
            pb = _relight_columns(col.ptr, col.row, col.val, HALF_TABLE, bl.indices + cp.size, bl.values, rows,
                                  col.parts, col.tile_start, above, NO_TINT.reshape(0, 3))
        return pd, pb

    def _fold_tint(self, i: int) -> np.ndarray | None:
        """Object ``i``'s bounce tint as :func:`allfreq.compress.fold` takes it: its one value ``(K, 3)`` where
        every vertex has the same (looked for once, not at each light change), else the ``(V, K, 3)`` tints."""
        if i not in self._fold_tints:
            tint = self._tints[i]
            same = compress_mod.one_tint(tint)
            self._fold_tints[i] = same if same is not None else tint
        return self._fold_tints[i]

    def cluster_halves(self, i: int) -> int:
        """The halves ``H`` of compressed object ``i``'s projections with ``relight(..., clusters=True)``: 2 where
        its bounce tint varies by vertex (it sees objects of other colours, or a texture), else 1."""
        ft = self._fold_tint(i)
        return 2 if ft is not None and ft.ndim == 3 else 1

    def prepare(self, light: Lighting) -> lights_mod.SharpLights | None:
        """Make the cubes :meth:`relight` needs from ``light``, in one pass (:meth:`Lighting.prepare`); returns
        its sharp lights when an object has them to meet (None otherwise). The viewer's server calls it under
        its environment lock, :meth:`relight` itself otherwise."""
        light.use_split(self.light_split)
        sharp = light.sharp() if any(o.sharp for o in self.objects) else None
        if sharp is not None and sharp.count == 0:
            sharp = None
        light.prepare(self.n, direct=sharp is None or not all(o.sharp for o in self.objects),
                      smooth=sharp is not None, bounce=self.has_bounce)
        return sharp

    def relight(self, light: Lighting | wavelet.SparseLight, terms: int | None = None,
                visibility: bool = True, clusters: bool = False) -> Transfer:
        """``t_k = T_k · L`` for every vertex and term of every object.

        Parameters
        ----------
        light : Lighting or SparseLight
            A SparseLight is met as it is by every coefficient, bounce ones included (no blur: that needs the
            environment, :meth:`Lighting.sparse_bounce`).
        terms : int, optional
            Use only the first K BRDF terms (view maps and transport are truncated alike).
        visibility : bool
            Look the sharp lights' visibility up at every vertex (``Transfer.vis``). The viewer passes False:
            its vertex shader does the same lookups in the bits itself.
        clusters : bool
            Leave compressed objects (``--compress cpca``) as the light's projections on their cluster vectors,
            ``Transfer.projections[i]`` (:func:`allfreq.compress.fold`; their ``t[i]`` is then ``(0, K, 3)``): what
            the viewer's server side sends to a page that holds the weights and sums them itself.
        """
        import time

        size = 6 * self.n * self.n
        if isinstance(light, Lighting):
            sharp = self.prepare(light)
            # objects with sharp lights see the smooth rest of the environment through their transport, the
            # others all of it; bounce coefficients meet the whole environment, blurred (BOUNCE_BLUR_DEGREES)
            lights = [light.sparse_smooth(self.n) if sharp is not None and o.sharp else light.sparse(self.n)
                      for o in self.objects]
            bl = light.sparse_bounce(self.n) if self.has_bounce else None
            light_terms = min(light.terms, size)
        else:
            if light.n != self.n:
                raise SpecError(f"the light is on a 6×{light.n}×{light.n} cube, the .prt on 6×{self.n}×{self.n}")
            sharp, lights, bl, light_terms = None, [light] * len(self.objects), light, light.terms
        t0 = time.perf_counter()
        out, groups = [], []
        dense: dict[int, np.ndarray] = {}

        def dense_of(x):  # each distinct light once, as a dense (6 n², 3) vector
            if id(x) not in dense:
                dense[id(x)] = np.ascontiguousarray(x.dense().reshape(-1, 3), dtype=np.float32)
            return dense[id(x)]

        compressed = [None] * len(self.objects)
        projections: list[np.ndarray | None] = [None] * len(self.objects)
        for i, o in enumerate(self.objects):
            if o.cpca is None:
                continue
            if clusters:  # the projections alone: the page sums each vertex's weights (the viewer's server side)
                pd, pb = self._cpca_projections(i, lights[i], bl)
                projections[i] = compress_mod.fold(o.cpca, pd, pb, self._fold_tint(i))
                compressed[i] = np.zeros((0,) + o.cpca.weights.shape[1:2] + (3,), np.float32)
            elif self.layout == "columns":  # the light's columns of the clusters' vectors, then each vertex's weights
                pd, pb = self._cpca_projections(i, lights[i], bl)
                v, kk = o.cpca.weights.shape[:2]
                compressed[i] = compress_mod.combine(o.cpca, pd, pb, self._fold_tint(i),
                                                     out=self._scratch.get(("t", i), (v, kk, 3)))
            else:  # allfreq.compress: every vector's entries against the dense light, then the weights
                compressed[i] = compress_mod.relight_cpca(o.cpca, dense_of(lights[i]),
                                                          None if bl is None else dense_of(bl), self._tints[i])
        if self.layout == "rows":
            for i, (idx, val, li, tint) in enumerate(zip(self._index, self._values, lights, self._tints,
                                                         strict=True)):
                if compressed[i] is not None:
                    out.append(compressed[i])
                    groups.append((compressed[i], [(i, 0, compressed[i].shape[0])]))
                    continue
                dense_li = dense_of(li)
                t = np.empty(idx.shape[:2] + (3,), dtype=np.float32)
                if tint is None:
                    _relight_rows(idx, val, HALF_TABLE, dense_li, size, NO_TINT, t)
                else:  # bounce coefficients see the full environment, blurred (bl), the direct ones li
                    both = np.ascontiguousarray(np.concatenate([dense_li, dense_of(bl)]))
                    _relight_rows(idx, val, HALF_TABLE, both, size, tint, t)
                out.append(t)
                groups.append((t, [(len(out) - 1, 0, t.shape[0])]))  # each object a group of its own
        else:
            out = [None] * len(self.objects)
            for col, (members, tint) in zip(self.columns(), self._groups, strict=True):
                li = lights[members[0][0]]  # one light a group: its objects meet it alike
                nrows = col.shape[0] * col.shape[1]
                if tint is None:
                    flat = _relight_columns(col.ptr, col.row, col.val, HALF_TABLE, li.indices, li.values, nrows,
                                            col.parts, col.tile_start, size, NO_TINT.reshape(0, 3))
                else:  # bounce columns (size + j) see the full environment, blurred (bl), the direct ones li
                    idx = np.concatenate([li.indices, bl.indices + size])
                    vals = np.ascontiguousarray(np.concatenate([li.values, bl.values]))
                    flat = _relight_columns(col.ptr, col.row, col.val, HALF_TABLE, idx, vals, nrows, col.parts,
                                            col.tile_start, size, tint.reshape(nrows, 3))
                t_all = flat.reshape(col.shape[0], col.shape[1], 3)
                for i, a, b in members:
                    out[i] = t_all[a:b]
                groups.append((t_all, members))
            for i, t in enumerate(compressed):
                if t is not None:
                    out[i] = t
                    groups.append((t, [(i, 0, t.shape[0])]))
        vis = vis_all = None
        if sharp is not None and visibility:
            bits, normals, cols = self._texel_bits()
            every = light_visibility(bits, int(self.prt.settings["vis_cube"]), normals, sharp.directions,
                                     layout="texel", out=self._scratch.get("vis", (bits.shape[1], sharp.count))) \
                if bits.size else None
            vis = [None if c is None else every[c[0]:c[1]] for c in cols]
            vis_all = (every, cols)
        smooth = self.lobe_light(light, sharp) if isinstance(light, Lighting) else None
        if terms is not None:
            out = [t[:, : max(1, min(terms, t.shape[1]))] for t in out]
            groups = [(t[:, : max(1, min(terms, t.shape[1]))], m) for t, m in groups]
            projections = [None if p is None else p[:, : max(1, min(terms, p.shape[1]))] for p in projections]
        tr = Transfer(out, time.perf_counter() - t0, light_terms, vis,
                      None if sharp is None else sharp.directions, None if sharp is None else sharp.power, smooth)
        tr.groups, tr.vis_all = groups, vis_all
        if clusters:
            tr.projections = projections
        if any(o.frame_texture is not None for o in self.objects):
            tr.tail_moments = self.tail_moments(lights)
        if smooth is not None and visibility and self.has_bounce and not clusters:  # the occluders read t
            tr.occluder = self.occluders(tr)
        return tr

    def tail_moments(self, lights: list) -> list[np.ndarray | None]:
        """Per object with a normal or bump map, the moments ``(10, 3)`` of the M-term light its transport met
        (``lights``, one per object: :func:`allfreq.normalmap.sparse_moments`), None for the others
        (:attr:`Transfer.tail_moments`)."""
        from .normalmap import sparse_moments

        memo: dict[int, np.ndarray] = {}
        out: list[np.ndarray | None] = []
        for o, li in zip(self.objects, lights, strict=True):
            if o.frame_texture is None:
                out.append(None)
                continue
            if id(li) not in memo:
                memo[id(li)] = sparse_moments(li)
            out.append(memo[id(li)])
        return out

    def occluders(self, transfer: Transfer) -> list[viewside.Occluder | None]:
        """The bounce inside a lobe window, per object with one (None elsewhere): each vertex's ray along each
        texel centre of a ``6 × o × o`` cube (:func:`allfreq.viewside.occluder_cube` of the file's near-mirror
        vertices), cast once per file
        (:meth:`_occluder_hits`), and the outgoing radiance of the hit triangles' vertices under ``transfer``'s
        light (:class:`allfreq.viewside.Occluder`), which the window interpolates at the hits.

        A vertex's radiance is seen along its own normal: ``Σ_k G_k(n) t_k`` and its sharp lights (exact for a
        Lambertian occluder; textures are left out). Only the hit triangles' vertices are shaded, so a light
        change costs what they do, not a gather of every texel (until 2026-12-20: 22 ms of 28 at 32,748
        vertices)."""
        p = self.prt
        windows = self.lobe_windows()
        n = self.occluder_cube()
        hits = {i: self._occluder_hits(i, n) for i, w in enumerate(windows) if w > 0}
        if self._occ_need is None:  # the vertices of the hit triangles, every object's
            self._occ_need = np.unique(np.concatenate([h[3] for h in hits.values()]))
        need = self._occ_need
        radiance = np.zeros((p.vertices.shape[0], 3), np.float32)
        self._occluder_radiance(transfer, need, radiance)
        hw = self._hit_windows() if HIT_WINDOWS else None
        sharp = None
        if hw is not None and transfer.vis_all is not None and transfer.sharp_count:
            lit = np.flatnonzero(np.asarray(transfer.light_power).max(axis=1) > 0)  # lights with any power
            vis = transfer.vis_all[0]
            sharp = (np.ascontiguousarray(vis if lit.size == vis.shape[1] else vis[:, lit], np.float32),
                     np.asarray(transfer.light_dirs, np.float64)[lit], np.asarray(transfer.light_power,
                                                                                   np.float64)[lit])
        return [viewside.Occluder(*hits[i][:3], self._faces64, radiance, hw, sharp) if i in hits else None
                for i in range(len(self.objects))]

    def near_mirror_vertices(self) -> int:
        """The vertices of the objects with a lobe window (:meth:`lobe_windows`): what the occluder tables hold."""
        return sum(int(np.diff(o.meta["vertex_range"])[0]) for o, w in zip(self.objects, self.lobe_windows(),
                                                                           strict=True) if w > 0)

    def occluder_cube(self) -> int:
        """The face size of the occluders' cube (:meth:`occluders`) for this file's near-mirrors, by their vertices
        (:func:`allfreq.viewside.occluder_cube`)."""
        return viewside.occluder_cube(self.near_mirror_vertices())

    def _hit_windows(self) -> viewside.HitWindows | None:
        """The near-mirrors' windows that the occluders' hits take toward the sample (:class:`allfreq.viewside.
        HitWindows`), made once per file: every windowed object's bits in one vertex-major array, and one window
        albedo and mip level per distinct table and window (None: no object has a window)."""
        if self._hw is None:
            p = self.prt
            rows = np.full(p.vertices.shape[0], -1, np.int32)
            parts, slots, albedo, lods, tables, vrows, memo, start = [], [], [], [], [], [], {}, 0
            vc = int(p.settings.get("vis_cube", 0))
            cols = self._texel_bits()[2]  # each sharp object's rows among the sharp lights' visibility
            for i, (o, w) in enumerate(zip(self.objects, self.lobe_windows(), strict=True)):
                if w <= 0 or o.visibility is None:
                    continue
                a, b = o.meta["vertex_range"]
                key = (id(o.brdf_table), w)
                if key not in memo:
                    memo[key] = len(albedo)
                    albedo.append(viewside.window_albedo(o.brdf_table, w))
                    lods.append(viewside.hit_lod(viewside.lobe_alpha(o.brdf_table), vc))
                    tables.append(np.asarray(o.brdf_table, np.float32)[None])
                rows[a:b] = np.arange(start, start + b - a, dtype=np.int32)
                start += b - a
                parts.append(o.visibility)
                slots.append(np.full(b - a, memo[key], np.int32))
                vrows.append(np.arange(cols[i][0], cols[i][1], dtype=np.int32))
            self._hw = (viewside.HitWindows(rows, np.concatenate(slots), np.ascontiguousarray(np.concatenate(parts)),
                                            np.ascontiguousarray(p.normals, np.float32), np.stack(albedo),
                                            np.asarray(lods, np.float64),
                                            np.ascontiguousarray(p.tangents, np.float32), np.stack(tables),
                                            np.concatenate(vrows)),) if parts else (None,)
        return self._hw[0]

    def _g_at_normal(self, i: int, gm: np.ndarray) -> np.ndarray:
        """Object ``i``'s view maps ``gm (K, R, R, 3)`` seen along the normal, ``G_k(n)`` ``(K, 3)`` (cached)."""
        k = gm.shape[0]
        if (i, k) not in self._g_normal:
            up = np.array([[0.0, 0.0, 1.0]])
            g_n = np.zeros((k, 3))
            shade(np.repeat(np.eye(k, dtype=np.float32)[:, :, None], 3, axis=2), up.repeat(k, 0),
                  np.array([[1.0, 0.0, 0.0]]).repeat(k, 0), up.repeat(k, 0), gm, g_n)
            self._g_normal[(i, k)] = g_n
        return self._g_normal[(i, k)]

    def _occluder_radiance(self, transfer: Transfer, need: np.ndarray, radiance: np.ndarray) -> None:
        """:meth:`occluders`' radiance at the hit vertices ``need`` into ``radiance (V, 3)``, in one kernel call
        per group of objects relit together and material (``Transfer.groups``): the objects' hit vertices
        gathered once into a plan (cached per K), so a scene of many small objects costs what its vertices do."""
        k = transfer.groups[0][0].shape[1] if transfer.groups else 0
        plan = self._occ_plan.get((k, HIT_WINDOWS))
        if plan is None:
            p = self.prt
            entries: dict[tuple, dict] = {}
            gms = self.view_maps(transfer)
            cols = self._texel_bits()[2] if any(o.sharp for o in self.objects) else None
            for gi, (_, members) in enumerate(transfer.groups):
                for i, a, _ in members:
                    o = self.objects[i]
                    v0, v1 = o.meta["vertex_range"]
                    sel = need[(need >= v0) & (need < v1)]
                    if sel.size == 0:
                        continue
                    local = sel - v0
                    g_n = self._g_at_normal(i, gms[i])
                    prof = None
                    if o.sharp and cols is not None and cols[i] is not None \
                            and not (HIT_WINDOWS and float(o.meta.get("lobe_window", 0.0)) > 0):
                        if i not in self._profiles:
                            pr = normal_profile(o.brdf_table)
                            self._profiles[i] = (pr.tobytes(), pr)
                        prof = self._profiles[i]
                    key = (gi, g_n.tobytes(), None if prof is None else prof[0])
                    e = entries.setdefault(key, {"group": gi, "g": g_n, "prof": None if prof is None else prof[1],
                                                 "rows": [], "sel": [], "vrows": []})
                    e["rows"].append(a + local)
                    e["sel"].append(sel)
                    if prof is not None:
                        e["vrows"].append(cols[i][0] + local)
            plan = []
            for e in entries.values():
                sel = np.concatenate(e["sel"])
                plan.append((e["group"], e["g"], e["prof"], np.ascontiguousarray(np.concatenate(e["rows"])), sel,
                             np.ascontiguousarray(p.normals[sel], dtype=np.float64),
                             np.concatenate(e["vrows"]) if e["vrows"] else None))
            self._occ_plan[(k, HIT_WINDOWS)] = plan
        every = transfer.vis_all[0] if transfer.vis_all is not None else None
        for gi, g_n, prof, rows, sel, nrm, vrows in plan:
            rad = np.empty((sel.size, 3))
            _terms_at(transfer.groups[gi][0], rows, g_n, rad)
            if prof is not None and every is not None and transfer.sharp_count:
                shade_sharp_normal(np.ascontiguousarray(every[vrows]), nrm, transfer.light_dirs,
                                   transfer.light_power, prof, rad)  # the sun on a floor: most of it
            radiance[sel] = rad

    def _occluder_hits(self, i: int, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Object ``i``'s vertices' rays along the ``6 n²`` texel centres: hit triangles ``(V_i, 6 n²)`` (-1: none,
        or below the vertex's horizon), barycentrics ``u, v``, and the hit triangles' vertices (cached)."""
        key = (i, n)
        if key not in self._occ_hits:
            from . import cubemap
            from .visibility import RAY_EPSILON

            p = self.prt
            a, b = self.objects[i].meta["vertex_range"]
            dirs = cubemap.texel_directions(n).reshape(-1, 3)
            nrm = p.normals[a:b].astype(np.float64)
            nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-30)
            eps = RAY_EPSILON * float(p.attrs["scene"]["diagonal"])
            count = b - a
            tri = np.empty((count, dirs.shape[0]), np.int32)
            u = np.empty((count, dirs.shape[0]), np.uint16)
            v = np.empty_like(u)
            # in chunks of OCCLUDER_CHUNK_RAYS rays: the rays' origins, directions and hits are ~100 bytes a ray,
            # so one batch of a 30k-vertex object's 11.5 M rays peaked 1.3 GB above the tables it makes
            step = max(1, OCCLUDER_CHUNK_RAYS // dirs.shape[0])
            for c in range(0, count, step):
                e = min(count, c + step)
                up = nrm[c:e] @ dirs.T > 0  # only the rays above each vertex's horizon are cast: about half
                vi, di = np.nonzero(up)
                tri[c:e], u[c:e], v[c:e] = -1, 0, 0
                if vi.size:
                    hits = self.backend.intersect(p.vertices[a + c + vi] + eps * nrm[c + vi], dirs[di])
                    tri[c + vi, di] = hits.tri
                    u[c + vi, di] = viewside.bary16(hits.u)
                    v[c + vi, di] = viewside.bary16(hits.v)
            need = np.unique(p.faces[np.unique(tri[tri >= 0])].reshape(-1)).astype(np.int64)
            self._occ_hits[key] = (tri, u, v, need)
        return self._occ_hits[key]

    def lobe_light(self, light: Lighting, sharp) -> np.ndarray | None:
        """What a lobe window meets (:func:`allfreq.viewside.shade_lobe`): the smooth rest of ``light`` on the
        visibility bits' cube, ``(6 c², 3)`` float32, where an object has a window and ``sharp`` (the light's
        sharp lights, :meth:`prepare`) is not None; else None."""
        if sharp is None or not any(w > 0 for w in self.lobe_windows()):
            return None
        return light.smooth_cube(int(self.prt.settings["vis_cube"])).reshape(-1, 3)

    @property
    def light_split(self) -> str:
        """The rule this scene's sharp lights are taken by (:data:`allfreq.lights.SPLITS`): ``"narrow"`` where an
        object has a lobe window (a near-mirror samples an extended source in the smooth rest, and 16 points
        would show in it), else ``"wide"`` (extended bright regions become lights too: the K terms of a rougher
        lobe blur their reflection). Set it to override the choice; :meth:`prepare` applies it to each light."""
        if self._light_split is not None:
            return self._light_split
        return lights_mod.split_for(self.lobe_windows())

    @light_split.setter
    def light_split(self, split: str | None) -> None:
        if split is not None and split not in lights_mod.SPLITS:
            raise SpecError(f"unknown light split {split!r} (allowed: {', '.join(lights_mod.SPLITS)})")
        self._light_split = split

    def lobe_windows(self) -> list[float]:
        """Each object's lobe window in radians (``--glossy lobe``, :func:`allfreq.viewside.shade_lobe`; 0: none):
        its transport holds the BRDF's tail, and every view of it adds the window."""
        return [float(o.meta.get("lobe_window", 0.0)) if o.sharp else 0.0 for o in self.objects]

    def vertex_colors(self, transfer: Transfer, eye: np.ndarray) -> np.ndarray:
        """Per-vertex colour ``(V, 3)`` seen from the point ``eye`` (world), each vertex with its own view direction
        (:func:`allfreq.viewside.shade_vertices`; textures are a per-pixel step, not applied here)."""
        p = self.prt
        out = np.zeros((p.vertices.shape[0], 3), dtype=np.float32)
        if self._frames is None:
            n = p.normals.astype(np.float32)
            tg = p.tangents.astype(np.float32)
            self._frames = np.ascontiguousarray(np.concatenate([n, tg, np.cross(n, tg)], axis=1))
        windows = self.lobe_windows()
        for i, (o, t, gm) in enumerate(zip(self.objects, transfer.t, self.view_maps(transfer), strict=True)):
            a, b = o.meta["vertex_range"]
            vis = None if transfer.vis is None else transfer.vis[i]
            shade_vertices(o, t, p.vertices[a:b], p.normals[a:b], p.tangents[a:b], self._frames[a:b],
                           np.asarray(eye, dtype=np.float64), gm, out[a:b], vis, transfer, windows[i],
                           None if transfer.occluder is None else transfer.occluder[i])
        np.maximum(out, 0.0, out=out)
        return out

    def view_maps(self, transfer: Transfer) -> list[np.ndarray]:
        """Each object's view maps as contiguous float32 ``(K, R, R, 3)``, truncated to the transfer's K."""
        if self._gm is None:
            self._gm = [np.ascontiguousarray(o.factorization.view_maps, dtype=np.float32) for o in self.objects]
        return [np.ascontiguousarray(g[: t.shape[1]]) for g, t in zip(self._gm, transfer.t, strict=True)]


def load(path: str | os.PathLike, layout: str = "columns") -> PRTScene:
    """Open a ``.prt`` file for relighting: ``scene = allfreq.load("x.prt")``."""
    return PRTScene(path, layout)
