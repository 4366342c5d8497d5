"""Separable BRDF approximation: ``f(ωi, ωo) cos θi ≈ Σ_k G_k(ωo) F_k(ωi)`` (Wang, Tran and Luebke 2004).

The BRDF is sampled at the texel centres of two concentric hemisphere maps (conventions.md, "Hemisphere
parameterisation for BRDF maps"), one for the view direction and one for the light direction. The matrix
``A[c·V + v, l] = sqrt(Ω_v) f_c(ωo_v, ωi_l) cos θi_l sqrt(Ω_l)`` stacks the three colour channels' view rows over the
same light columns. By Eckart–Young, its truncated SVD minimises the solid-angle-integrated squared error over
both hemispheres. The light maps ``F_k`` are shared by all channels (so the transport stores K vectors per
vertex, not 3K); the view maps ``G_k`` carry the colour.

The cosine factor ``max(0, n·ωi)`` **is** in the light maps, so the transport is ``V · F_k · dω``. Measured on
the models of the report, factoring ``f cos θi`` rather than ``f`` lowers the K-term error at every K
(plastic α = 0.4, K = 4: 20% instead of 52%). The reason: the plain BRDF's L2 norm is dominated by grazing light
directions, which carry no radiance once the cosine is applied.

Examples
--------
>>> from allfreq import factor
>>> fac = factor.factorize("plastic:alpha=0.3", terms=4, resolution=16)
>>> fac.light_maps.shape, fac.view_maps.shape
((4, 16, 16), (4, 16, 16, 3))
"""

from __future__ import annotations

import functools
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import brdf as brdf_mod
from ._fileutil import atomic_path, require_file
from .errors import FormatError, SpecError

__all__ = [
    "Factorization",
    "factorize",
    "factorize_parts",
    "concentric_to_dir",
    "dir_to_concentric",
    "hemisphere_texel_dirs",
    "hemisphere_texel_solid_angle",
    "bilinear",
    "relative_error_mc",
    "target",
    "FORMAT_VERSION",
    "clear_cache",
]

#: Version of the saved factorization layout (``.npz`` and the ``.prt`` group).
FORMAT_VERSION = 1
#: Above this many matrix entries the SVD is randomised (Halko, Martinsson and Tropp 2011).
RANDOMIZED_ABOVE = 1_000_000
#: Factorization methods (see :func:`factorize`).
METHODS = ("svd", "nmf")
#: HALS iterations of the non-negative factorization, at most: the fit error changes by less than 0.1% of itself
#: past about 150 on the report's models (plastic, GGX α = 0.1 to 0.5) at R = 32, K = 4.
NMF_ITERATIONS = 200
#: ... and HALS stops early once ten iterations improve the fit error by less than this fraction of itself.
NMF_STOP = 1e-4
#: The NMF uses at most as many terms as the matrix has singular values above this fraction of the first (a
#: Lambertian BRDF is rank 1, and its one non-negative term is exact).
NMF_RANK_TOL = 1e-6
#: Factored matrices kept in this process (:func:`_factor_matrix`), keyed by the matrix's bytes and the settings:
#: the factorization is deterministic (the randomised SVD is seeded), so a material factored again (the same
#: spec in another precompute, a shared default across a notebook's runs) costs one hash of its matrix (25 ms
#: at R = 32) instead of the NMF's 200 iterations (about 2 s here).
FACTOR_CACHE_SIZE = 32
_FACTOR_CACHE: dict[tuple, tuple] = {}


# --------------------------------------------------------------------------------------------- maps
def concentric_polar(p: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Shirley–Chiu concentric map of square points ``(p, q)`` in ``[-1, 1]²`` onto the unit disc, as polar
    ``(r, φ)`` (``r`` signed: the point is ``r (cos φ, sin φ)``); area-preserving."""
    p = np.asarray(p, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    p, q = np.broadcast_arrays(p, q)
    big_p = np.abs(p) > np.abs(q)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(big_p, p, q)
        phi = np.where(big_p, (np.pi / 4) * q / np.where(p == 0, 1, p),
                       np.pi / 2 - (np.pi / 4) * p / np.where(q == 0, 1, q))
    return r, np.where((p == 0) & (q == 0), 0.0, phi)


def concentric_to_dir(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Directions of square points ``(p, q)`` in ``[-1, 1]²`` under the concentric hemisphere map, ``(..., 3)``.

    Shirley–Chiu concentric square-to-disc map (:func:`concentric_polar`), then ``z = 1 - r²``,
    ``(x, y) = r sqrt(2 - r²)(cos φ, sin φ)``: area-preserving, so equal square areas are equal solid angles.
    """
    r, phi = concentric_polar(p, q)
    z = 1.0 - r * r
    s = r * np.sqrt(np.maximum(2.0 - r * r, 0.0))
    return np.stack([s * np.cos(phi), s * np.sin(phi), z], axis=-1)


def dir_to_concentric(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`concentric_to_dir` for upper-hemisphere directions ``(..., 3)``; returns ``(p, q)``.

    Directions below the horizon are first projected onto it (``z`` clamped to 0).
    """
    d = np.asarray(d, dtype=np.float64)
    x, y = d[..., 0], d[..., 1]
    z = np.clip(d[..., 2], 0.0, 1.0)
    rho = np.hypot(x, y)
    r = np.sqrt(np.maximum(1.0 - z, 0.0))  # disc radius
    with np.errstate(divide="ignore", invalid="ignore"):
        ux = np.where(rho > 0, x / rho, 1.0) * r
        uy = np.where(rho > 0, y / rho, 0.0) * r
        big = np.abs(ux) >= np.abs(uy)
        pp = np.where(big, np.sign(ux) * r, 0.0)
        qq = np.where(big, 4.0 / np.pi * pp * np.arctan(uy / np.where(ux == 0, 1, ux)), 0.0)
        q2 = np.where(~big, np.sign(uy) * r, 0.0)
        p2 = np.where(~big, 4.0 / np.pi * q2 * np.arctan(ux / np.where(uy == 0, 1, uy)), 0.0)
    p = np.where(big, pp, p2)
    q = np.where(big, qq, q2)
    return np.clip(p, -1.0, 1.0), np.clip(q, -1.0, 1.0)


def hemisphere_texel_dirs(res: int) -> np.ndarray:
    """Directions of the texel centres of an ``R × R`` concentric map, ``(R, R, 3)`` (rows ``q``, columns ``p``;
    read-only, made once per resolution: every chunk's lookups need them)."""
    return _texel_dirs(int(res))


@functools.lru_cache(maxsize=8)
def _texel_dirs(res: int) -> np.ndarray:
    c = 2.0 * (np.arange(res) + 0.5) / res - 1.0
    q, p = np.meshgrid(c, c, indexing="ij")
    d = concentric_to_dir(p, q)
    d.flags.writeable = False
    return d


def hemisphere_texel_solid_angle(res: int) -> float:
    """Solid angle of every texel of an ``R × R`` concentric hemisphere map: exactly ``2π / R²``."""
    return 2.0 * math.pi / (res * res)


def bilinear(maps: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Bilinear lookup of concentric hemisphere maps at directions.

    Parameters
    ----------
    maps : (K, R, R[, C]) float
        K maps (rows ``q``, columns ``p``).
    d : (n, 3) float
        Local directions (below-horizon ones are projected onto the horizon).

    Returns
    -------
    (n, K[, C]) float
        Values with clamped edges.
    """
    res = maps.shape[1]
    p, q = dir_to_concentric(d)
    x = (p + 1.0) * 0.5 * res - 0.5
    y = (q + 1.0) * 0.5 * res - 0.5
    x0 = np.clip(np.floor(x).astype(np.int64), 0, res - 1)
    y0 = np.clip(np.floor(y).astype(np.int64), 0, res - 1)
    x1 = np.minimum(x0 + 1, res - 1)
    y1 = np.minimum(y0 + 1, res - 1)
    fx = np.clip(x - x0, 0.0, 1.0)
    fy = np.clip(y - y0, 0.0, 1.0)
    m = np.moveaxis(maps, 0, 2)  # (R, R, K[, C])
    extra = (slice(None), None) + (None,) * (maps.ndim - 3)
    wx, wy = fx[extra], fy[extra]
    top = m[y0, x0] * (1 - wx) + m[y0, x1] * wx
    bot = m[y1, x0] * (1 - wx) + m[y1, x1] * wx
    return top * (1 - wy) + bot * wy


# --------------------------------------------------------------------------------------------- SVD
def _randomized_svd(a: np.ndarray, k: int, oversample: int = 20, power: int = 4, seed: int = 0):
    """Truncated SVD by randomised range finding with power iterations (Halko et al. 2011, Alg. 4.4)."""
    rng = np.random.default_rng(seed)
    m, n = a.shape
    ell = min(n, m, k + oversample)
    q, _ = np.linalg.qr(a @ rng.standard_normal((n, ell)))
    for _ in range(power):
        q, _ = np.linalg.qr(a.T @ q)
        q, _ = np.linalg.qr(a @ q)
    u_small, s, vt = np.linalg.svd(q.T @ a, full_matrices=False)
    return (q @ u_small)[:, :k], s[:k], vt[:k]


@dataclass
class Factorization:
    """K separable terms of a BRDF: light maps ``F_k`` and view maps ``G_k``.

    Attributes
    ----------
    light_maps : (K, R, R) float32
        ``F_k`` on the concentric light hemisphere (includes ``cos θi``), normalised so that ``∫ F_k² dω = 1``.
    view_maps : (K, R, R, 3) float32
        ``G_k`` per RGB channel on the concentric view hemisphere (carry the singular values).
    singular_values : (S,) float64
        All singular values of the weighted matrix that were computed (at least K), in decreasing order.
    spec : dict
        The full BRDF spec the factorization came from.
    resolution : int
        ``R``.
    total_energy : float
        ``Σ A²`` of the weighted matrix (``∫∫ |f cos θi|² dωi dωo``, summed over channels, at the samples).
    """

    light_maps: np.ndarray
    view_maps: np.ndarray
    singular_values: np.ndarray
    spec: dict[str, Any]
    resolution: int
    total_energy: float
    meta: dict[str, Any] = field(default_factory=dict)
    #: ``(P, K, R, R, 3)`` float32: each colour part's view maps over the shared light maps
    #: (:func:`factorize_parts`; ``view_maps`` is then their sum at the material's own colour), or None
    part_view_maps: np.ndarray | None = None

    @property
    def terms(self) -> int:
        return int(self.light_maps.shape[0])

    def truncated(self, k: int) -> Factorization:
        """The first ``k`` terms (the best rank-k approximation, by Eckart–Young)."""
        if not 1 <= k <= self.terms:
            raise SpecError(f"terms must be from 1 to {self.terms}, got {k}")
        parts = None if self.part_view_maps is None else self.part_view_maps[:, :k]
        return Factorization(self.light_maps[:k], self.view_maps[:k], self.singular_values, dict(self.spec),
                             self.resolution, self.total_energy, dict(self.meta), parts)

    def light_maps_over_cos(self) -> np.ndarray:
        """``F_k / cos θ`` at the texel centres, ``(K, R, R)`` float32: the smooth part that lookups interpolate."""
        cos = hemisphere_texel_dirs(self.resolution)[..., 2]
        return (self.light_maps / cos[None]).astype(np.float32)

    def light(self, wi: np.ndarray) -> np.ndarray:
        """``F_k(ωi)`` at local light directions ``(n, 3)``; returns ``(n, K)``.

        The lookup interpolates ``F_k / cos θ`` bilinearly and multiplies by the exact ``max(0, cos θi)``: the
        cosine is then exact everywhere (Lambert's single term is reproduced exactly, horizon included).
        """
        wi = np.asarray(wi, dtype=np.float64)
        return bilinear(self.light_maps_over_cos(), wi) * np.maximum(wi[:, 2:3], 0.0)

    def view(self, wo: np.ndarray) -> np.ndarray:
        """``G_k(ωo)`` at local view directions ``(n, 3)``; returns ``(n, K, 3)`` (bilinear)."""
        return bilinear(self.view_maps, np.asarray(wo, dtype=np.float64))

    def reconstruct(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        """``Σ_k G_k(ωo) F_k(ωi)`` ``(n, 3)``, zero below either horizon; approximates :func:`target`."""
        wi = np.atleast_2d(np.asarray(wi, dtype=np.float64))
        wo = np.atleast_2d(np.asarray(wo, dtype=np.float64))
        out = np.einsum("nk,nkc->nc", self.light(wi), self.view(wo))
        up = (wi[:, 2] > 0) & (wo[:, 2] > 0)
        return out * up[:, None]

    def matrix_error(self, k: int | None = None) -> float:
        """Relative L2 error of the first ``k`` terms on the sampled matrix: ``sqrt(Σ_{j>k} σ_j²) / ||A||``."""
        k = self.terms if k is None else k
        if self.meta.get("method") == "nmf":
            if k == self.terms:
                return float(self.meta["fit_error"])
            return _matrix_error_of(self.truncated(k))
        kept = float(np.sum(self.singular_values[:k] ** 2))
        return math.sqrt(max(self.total_energy - kept, 0.0) / self.total_energy) if self.total_energy > 0 else 0.0

    # -- persistence -----------------------------------------------------------------------------
    def to_arrays(self) -> dict[str, np.ndarray]:
        """Arrays and a JSON header, as stored in ``.npz`` files and ``.prt`` files."""
        header = {"format": "allfreq.factorization", "version": FORMAT_VERSION, "spec": self.spec,
                  "resolution": self.resolution, "total_energy": self.total_energy, "meta": self.meta}
        out = {"light_maps": self.light_maps.astype(np.float32), "view_maps": self.view_maps.astype(np.float32),
               "singular_values": self.singular_values.astype(np.float64),
               "header": np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)}
        if self.part_view_maps is not None:
            out["part_view_maps"] = self.part_view_maps.astype(np.float32)
        return out

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], where: str = "factorization") -> Factorization:
        try:
            header = json.loads(bytes(np.asarray(arrays["header"], dtype=np.uint8)).decode())
            light, view = np.asarray(arrays["light_maps"]), np.asarray(arrays["view_maps"])
            sv = np.asarray(arrays["singular_values"])
        except (KeyError, ValueError, UnicodeDecodeError) as exc:
            raise FormatError(f"{where}: not an allfreq factorization ({exc})") from None
        if header.get("format") != "allfreq.factorization":
            raise FormatError(f"{where}: not an allfreq factorization")
        if header.get("version") != FORMAT_VERSION:
            raise FormatError(f"{where}: factorization format version {header.get('version')} "
                              f"(this allfreq reads version {FORMAT_VERSION})")
        r = int(header["resolution"])
        k = light.shape[0] if light.ndim == 3 else -1
        if light.shape != (k, r, r) or view.shape != (k, r, r, 3):
            raise FormatError(f"{where}: map shapes {light.shape} and {view.shape} do not match resolution {r}")
        parts = arrays.get("part_view_maps")
        if parts is not None:
            parts = np.asarray(parts, dtype=np.float32)
            if parts.ndim != 5 or parts.shape[1:] != view.shape:
                raise FormatError(f"{where}: part view maps {parts.shape} do not match the view maps {view.shape}")
        return cls(light.astype(np.float32), view.astype(np.float32), sv, header["spec"], r,
                   float(header["total_energy"]), header.get("meta", {}), parts)

    def save(self, path: str | os.PathLike) -> Path:
        """Write an ``.npz`` file (atomically)."""
        p = Path(path)
        with atomic_path(p) as tmp:
            with open(tmp, "wb") as fh:
                np.savez_compressed(fh, **self.to_arrays())
        return p

    @classmethod
    def load(cls, path: str | os.PathLike) -> Factorization:
        p = require_file(path, "factorization file")
        try:
            with np.load(p) as z:
                arrays = {k: z[k] for k in z.files}
        except (OSError, ValueError, EOFError) as exc:
            raise FormatError(f"{p}: not a readable .npz factorization ({exc})") from None
        return cls.from_arrays(arrays, str(p))

    def brdf(self) -> brdf_mod.BRDF:
        """The full BRDF this factorization approximates."""
        return brdf_mod.load_dict(dict(self.spec))


def _matrix_error_of(fac: Factorization) -> float:
    """Relative L2 error of a factorization's terms on its own sampled matrix (NMF terms are not nested)."""
    res = fac.resolution
    omega = hemisphere_texel_solid_angle(res)
    a = sample_matrix(fac.brdf(), res).reshape(3 * res * res, res * res) * omega
    w = np.transpose(fac.view_maps.astype(np.float64), (3, 1, 2, 0)).reshape(3 * res * res, fac.terms)
    h = fac.light_maps.astype(np.float64).reshape(fac.terms, -1)
    r = a - (w * math.sqrt(omega)) @ (h * math.sqrt(omega))
    return math.sqrt(float(np.sum(r * r)) / max(float(np.sum(a * a)), 1e-300))


def target(model: brdf_mod.BRDF, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
    """The factored quantity ``f(ωi, ωo) max(0, cos θi)``, ``(n, 3)``: what :meth:`Factorization.reconstruct`
    approximates."""
    wi = np.atleast_2d(np.asarray(wi, dtype=np.float64))
    return model.eval(wi, wo) * np.maximum(wi[..., 2:3], 0.0)


def sample_matrix(model: brdf_mod.BRDF, res: int) -> np.ndarray:
    """``f_c(ωo_v, ωi_l) cos θi_l`` at the texel centres of two ``R × R`` concentric maps, ``(3, R², R²)``.

    For a reciprocal model, ``f`` on the common grid is a symmetric matrix: only the pairs ``v <= l`` are
    evaluated and mirrored (half the BRDF evaluations), then the columns are scaled by ``cos θi``.
    """
    dirs = hemisphere_texel_dirs(res).reshape(-1, 3)
    n = dirs.shape[0]
    out = np.empty((3, n, n))
    if model.reciprocal:
        vv, ll = np.triu_indices(n)
        for a in range(0, vv.size, 2_000_000):
            b = min(a + 2_000_000, vv.size)
            vals = model.eval(dirs[ll[a:b]], dirs[vv[a:b]])  # f(ωi = l, ωo = v)
            out[:, vv[a:b], ll[a:b]] = vals.T
            out[:, ll[a:b], vv[a:b]] = vals.T
        return out * np.maximum(dirs[:, 2], 0.0)[None, None, :]
    step = max(1, 2_000_000 // n)
    for v0 in range(0, n, step):
        wo = dirs[v0:v0 + step]
        wo_rep = np.repeat(wo, n, axis=0)
        wi_rep = np.tile(dirs, (wo.shape[0], 1))
        vals = target(model, wi_rep, wo_rep).reshape(wo.shape[0], n, 3)
        out[:, v0:v0 + step, :] = np.moveaxis(vals, -1, 0)
    return out


def _nmf(a: np.ndarray, u: np.ndarray, s: np.ndarray, vt: np.ndarray, k: int, iterations: int = NMF_ITERATIONS,
         stop: float = NMF_STOP):
    """Non-negative ``a ≈ W H`` (``W (m, k)``, ``H (k, n)``, both ≥ 0) by hierarchical alternating least squares
    (Cichocki and Phan 2009), started from the non-negative double SVD of Boutsidis and Gallopoulos (2008)."""
    m, n = a.shape
    w = np.zeros((m, k))
    h = np.zeros((k, n))
    for j in range(k):  # NNDSVD: the larger of the positive and negative parts of every singular pair
        x, y = u[:, j], vt[j]
        xp, xn, yp, yn = np.maximum(x, 0), np.maximum(-x, 0), np.maximum(y, 0), np.maximum(-y, 0)
        pos = np.linalg.norm(xp) * np.linalg.norm(yp)
        neg = np.linalg.norm(xn) * np.linalg.norm(yn)
        xx, yy, sig = (xp, yp, pos) if pos >= neg else (xn, yn, neg)
        nx, ny = np.linalg.norm(xx), np.linalg.norm(yy)
        if nx > 0 and ny > 0:
            w[:, j] = math.sqrt(s[j] * sig) * xx / nx
            h[j] = math.sqrt(s[j] * sig) * yy / ny
    mean = float(a.mean())
    w[w == 0] = mean * 1e-3  # HALS cannot leave an exact zero of the start where a term needs it
    h[h == 0] = mean * 1e-3
    tiny = 1e-300
    norm2 = float(np.sum(a * a))
    last = math.inf
    for it in range(iterations):
        ah, hh = a @ h.T, h @ h.T
        for j in range(k):
            w[:, j] = np.maximum(w[:, j] + (ah[:, j] - w @ hh[:, j]) / max(hh[j, j], tiny), 0.0)
        wa, ww = w.T @ a, w.T @ w
        for j in range(k):
            h[j] = np.maximum(h[j] + (wa[j] - ww[j] @ h) / max(ww[j, j], tiny), 0.0)
        if it % 10 == 9:  # ||a − w h||² = ||a||² − 2 <wᵀa, h> + <wᵀw, h hᵀ>, from the products at hand
            err = math.sqrt(max(norm2 - 2.0 * float(np.sum(wa * h)) + float(np.sum(ww * (h @ h.T))), 0.0))
            if last - err <= stop * err:
                break
            last = err
    return w, h


def factorize(spec: str | dict[str, Any] | brdf_mod.BRDF, terms: int = 4, resolution: int = 32,
              randomized: bool | None = None, method: str = "svd") -> Factorization:
    """Factor a BRDF into ``terms`` separable terms on ``resolution × resolution`` hemisphere maps.

    Parameters
    ----------
    spec : str, dict or BRDF
        The BRDF (``"plastic:alpha=0.2"``, ``{"type": "diffuse"}``, ...).
    terms : int
        K, from 1 to ``resolution²``.
    resolution : int
        R, side of both concentric maps (default 32, as the issue asks; 8 to 128).
    randomized : bool, optional
        Force (True) or forbid (False) the randomised SVD; by default it is used above
        :data:`RANDOMIZED_ABOVE` matrix entries.
    method : {"svd", "nmf"}
        ``svd``: the truncated SVD (Wang et al. 2004; the best rank-K fit, but its terms change sign, so a
        reconstruction can be negative). ``nmf``: a non-negative factorization (every light and view map ≥ 0,
        so ``Σ G_k F_k`` and the transport never go negative), at a somewhat larger error for the same K.

    Returns
    -------
    Factorization
    """
    model = brdf_mod.load(spec)
    ntex = _check_factor_args(terms, resolution, method)
    omega = hemisphere_texel_solid_angle(resolution)
    # Row weights sqrt(Ω_v), column weights sqrt(Ω_l): constant here (equal-area map), kept explicit.
    a = sample_matrix(model, resolution).reshape(3 * ntex, ntex) * omega
    light, w, s_all, total, meta = _factor_matrix(a, terms, resolution, randomized, method)
    view = np.transpose((w / math.sqrt(omega)).reshape(3, resolution, resolution, -1), (3, 1, 2, 0))
    meta["isotropic"] = model.isotropic
    return Factorization(light.astype(np.float32), view.astype(np.float32), np.asarray(s_all, dtype=np.float64),
                         dict(model.spec), resolution, total, meta)


def factorize_parts(parts: list[brdf_mod.BRDF], scales, nominal: np.ndarray, spec: dict[str, Any], terms: int = 4,
                    resolution: int = 32, method: str = "svd") -> Factorization:
    """Factor the parts ``f_p`` of a material (:mod:`allfreq.brdf.parts`) over **shared** light maps:
    ``f_p cos θi ≈ Σ_k G_pk(ωo) F_k(ωi)`` for every part ``p``, so that a transport made for the ``F_k`` serves
    the material at any colour (``Σ_p β_p G_pk`` are its view maps there).

    The matrices of the parts are stacked over the same light columns (as the colour channels are in
    :func:`factorize`), part ``p``'s rows weighted by ``scales[p]`` (the RMS of its weight over the texture: the
    fit then minimises the error of the textured material, not of one part); the part view maps are unweighted
    after. ``nominal (P, 3)``: the weights at the material's own colour; the returned ``view_maps`` are
    ``Σ_p nominal_p G_p`` and ``part_view_maps`` holds every ``G_p`` ``(P, K, R, R, 3)``.
    """
    ntex = _check_factor_args(terms, resolution, method)
    omega = hemisphere_texel_solid_angle(resolution)
    scales = np.asarray(scales, dtype=np.float64)
    blocks = [sample_matrix(brdf_mod.load(p), resolution).reshape(3 * ntex, ntex) * (omega * max(float(k), 1e-12))
              for p, k in zip(parts, scales, strict=True)]
    light, w, s_all, total, meta = _factor_matrix(np.concatenate(blocks), terms, resolution, None, method)
    kk = light.shape[0]
    w = w.reshape(len(parts), 3 * ntex, kk) / np.maximum(scales, 1e-12)[:, None, None]
    pv = np.transpose((w / math.sqrt(omega)).reshape(len(parts), 3, resolution, resolution, kk), (0, 4, 2, 3, 1))
    view = np.einsum("pc,pkyxc->kyxc", np.asarray(nominal, dtype=np.float64), pv)
    meta["isotropic"] = all(p.isotropic for p in parts)
    meta["parts"] = len(parts)
    return Factorization(light.astype(np.float32), view.astype(np.float32), np.asarray(s_all, dtype=np.float64),
                         dict(spec), resolution, total, meta, pv.astype(np.float32))


def _check_factor_args(terms: int, resolution: int, method: str) -> int:
    if method not in METHODS:
        raise SpecError(f"factorization method {method!r} is not allowed (allowed: {', '.join(METHODS)})")
    if not 4 <= resolution <= 128:
        raise SpecError(f"factorization resolution {resolution} is out of range (allowed: 4 to 128)")
    ntex = resolution * resolution
    if not 1 <= terms <= ntex:
        raise SpecError(f"terms={terms} is out of range (allowed: 1 to {ntex})")
    return ntex


def clear_cache() -> None:
    """Forget the factorizations made in this process (a benchmark timing a first precompute calls it)."""
    _FACTOR_CACHE.clear()


def _factor_matrix(a: np.ndarray, terms: int, resolution: int, randomized: bool | None, method: str):
    """The K terms of the weighted matrix ``a (rows, R²)``: light maps ``(K, R, R)``, the row factors ``(rows, K)``
    (the view side, times ``sqrt(Ω)``), every singular value computed, ``Σ a²`` and the meta. A matrix factored
    before in this process with the same settings is answered from :data:`FACTOR_CACHE_SIZE`'s cache (copies)."""
    import hashlib

    a = np.ascontiguousarray(a, dtype=np.float64)
    key = (hashlib.blake2b(a.data, digest_size=20).hexdigest(), a.shape, terms, resolution, randomized, method)
    hit = _FACTOR_CACHE.get(key)
    if hit is None:
        hit = _factor_matrix_uncached(a, terms, resolution, randomized, method)
        while len(_FACTOR_CACHE) >= FACTOR_CACHE_SIZE:
            _FACTOR_CACHE.pop(next(iter(_FACTOR_CACHE)))
        _FACTOR_CACHE[key] = hit
    light, w, s_all, total, meta = hit
    return light.copy(), w.copy(), np.array(s_all, copy=True), total, dict(meta)  # meta: scalars and strings


def _factor_matrix_uncached(a: np.ndarray, terms: int, resolution: int, randomized: bool | None, method: str):
    ntex = resolution * resolution
    omega = hemisphere_texel_solid_angle(resolution)
    total = float(np.sum(a * a))
    # the NMF needs only its start (the first K singular pairs) and the rank test: the randomised SVD always
    # (0.3 s against 2.5 s for the full SVD at R = 32)
    use_rand = (a.size > RANDOMIZED_ABOVE if randomized is None else randomized) or method == "nmf"
    if use_rand and terms < ntex // 4:
        u, s, vt = _randomized_svd(a, terms)
        s_all = s
    else:
        u, s_all, vt = np.linalg.svd(a, full_matrices=False)
        u, s, vt = u[:, :terms], s_all[:terms], vt[:terms]
    # Sign convention: each light map integrates to a non-negative value (the first is then positive).
    sign = np.where(vt.sum(axis=1) < 0, -1.0, 1.0)
    u, vt = u * sign, vt * sign[:, None]
    light = (vt / math.sqrt(omega)).reshape(terms, resolution, resolution)
    w = u * s
    meta = {"svd": "randomized" if use_rand and terms < ntex // 4 else "full", "method": method}
    if method == "nmf":
        s_top = np.asarray(s_all, dtype=np.float64)
        k = max(1, min(terms, int(np.sum(s_top[:terms] > NMF_RANK_TOL * s_top[0])) if s_top[0] > 0 else 1))
        w, h = _nmf(a, u, s, vt, k)
        hn = np.linalg.norm(h, axis=1)
        keep = hn > 0
        w, h, hn = w[:, keep], h[keep], hn[keep]
        h, w = h / hn[:, None], w * hn[None, :]
        order = np.argsort(-np.linalg.norm(w, axis=0))
        w, h = w[:, order], h[order]
        k = h.shape[0]
        resid = a - w @ h
        meta["fit_error"] = math.sqrt(float(np.sum(resid * resid)) / total) if total > 0 else 0.0
        light = (h / math.sqrt(omega)).reshape(k, resolution, resolution)
    return light, w, s_all, total, meta


def random_hemisphere(n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` uniform random directions on the upper hemisphere (via the equal-area concentric map)."""
    return concentric_to_dir(rng.uniform(-1, 1, n), rng.uniform(-1, 1, n))


def relative_error_mc(fac: Factorization, model: brdf_mod.BRDF | None = None, k: int | None = None,
                      samples: int = 200_000, seed: int = 1) -> float:
    """Relative L2 error of the K-term reconstruction against :func:`target` at random direction pairs.

    Solid-angle weighted over both hemispheres (uniform sampling), summed over RGB: unlike
    :meth:`Factorization.matrix_error` it includes the sampling resolution and the bilinear lookups.
    """
    model = fac.brdf() if model is None else model
    f = fac if k is None else fac.truncated(k)
    rng = np.random.default_rng(seed)
    wi = random_hemisphere(samples, rng)
    wo = random_hemisphere(samples, rng)
    ref = target(model, wi, wo)
    approx = f.reconstruct(wi, wo)
    den = float(np.sum(ref * ref))
    return math.sqrt(float(np.sum((approx - ref) ** 2)) / den) if den > 0 else 0.0


#: The models of the accuracy table in docs/factorization.md (issue 3).
REPORT_SPECS = (
    "diffuse",
    "plastic:alpha=0.2",
    "plastic:alpha=0.4",
    "roughconductor:alpha=0.1",
    "roughconductor:alpha=0.3",
    "roughconductor:alpha=0.5",
    "phong:exponent=10",
    "phong:exponent=50",
    "ward:alpha_x=0.1,alpha_y=0.3",
)


def report(specs: list[str], terms: list[int], resolution: int = 32, samples: int = 200_000) -> list[dict[str, Any]]:
    """Relative L2 errors of K-term approximations, one row per (spec, K).

    ``matrix`` is the error on the sampled matrix (the SVD's own, exact for the samples); ``continuous`` is
    measured at ``samples`` random direction pairs with bilinear lookups (:func:`relative_error_mc`).
    """
    rows = []
    kmax = max(terms)
    for spec in specs:
        fac = factorize(spec, terms=kmax, resolution=resolution)
        model = fac.brdf()
        for k in terms:
            rows.append({"brdf": spec, "K": k, "matrix": fac.matrix_error(k),
                         "continuous": relative_error_mc(fac, model, k=k, samples=samples)})
    return rows


def report_markdown(rows: list[dict[str, Any]]) -> str:
    """The report as a markdown table: one row per BRDF, one column pair per K."""
    ks = sorted({r["K"] for r in rows})
    specs = list(dict.fromkeys(r["brdf"] for r in rows))
    head = "| BRDF | " + " | ".join(f"K={k}" for k in ks) + " |"
    sep = "|---|" + "---:|" * len(ks)
    lines = [head, sep]
    for spec in specs:
        cells = []
        for k in ks:
            r = next(x for x in rows if x["brdf"] == spec and x["K"] == k)
            cells.append(f"{100 * r['matrix']:.2f}% ({100 * r['continuous']:.2f}%)")
        lines.append(f"| `{spec}` | " + " | ".join(cells) + " |")
    return "\n".join(lines)
