"""``plastic``: a diffuse base under a dielectric coating, as Mitsuba 3's ``roughplastic`` and ``plastic`` define it.

With the relative index ``η`` (``int_ior``), the half vector ``m = normalize(wi + wo)`` and the microfacet terms of
:mod:`allfreq.brdf.microfacet` (``D``, the uncorrelated Smith ``G``), the BRDF (no cosine) is

    f = s · F(wi·m, η) D(m) G / (4 cos θi cos θo)  +  c̃ · t(θi) t(θo) / (π η²)

with ``s`` = ``specular_reflectance``, ``c`` = ``diffuse_reflectance`` and, per channel,
``c̃ = c / (1 − F̄)`` (Mitsuba's default) or ``c̃ = c / (1 − F̄ c)`` (``nonlinear = true``: the colour shift of
light scattered many times inside the coating). The coating (``coating``) says what ``t`` and ``F̄`` are:

- ``rough`` (Mitsuba's ``roughplastic``, the default): ``t(θ)`` is the rough dielectric interface's total
  transmittance for light arriving from outside at ``θ`` (the microfacet transmission lobe integrated over the
  inside hemisphere, with its masking), ``F̄`` the cosine-weighted mean of the interface's reflectance for light
  from inside (relative index ``1/η``: total internal reflection included). Both are tabulated here as Mitsuba
  tabulates them: ``t`` at the 64 cosines ``μ_i = max(10⁻⁶, i / 63)``, linearly interpolated in ``cos θ``, and
  ``F̄ = 2 · mean_i(R(μ_i) μ_i)`` over the same cosines. The integrals themselves are computed here by
  Gauss–Legendre quadrature over the microfacet normals (:data:`ALBEDO_NODES`); Mitsuba's own quadrature
  differs by far less than the 1% the eval cross-check allows (tests/test_plastic.py).
- ``smooth`` (the diffuse part of Mitsuba's ``plastic``): ``t(θ) = 1 − F(cos θ, η)``, the smooth interface's
  Fresnel transmittance, and ``F̄`` the published fits of the diffuse Fresnel reflectance that Mitsuba uses
  (:func:`fresnel_diffuse_reflectance`). Mitsuba's specular lobe is a delta there; the readers give it a small
  GGX roughness (``allfreq.formats.mitsuba.SMOOTH_ALPHA``).
- ``none``: ``c̃ t t / (π η²)`` is replaced by ``c / π``: the Lambertian diffuse part of allfreq's ``plastic``
  before 2026-12-24 (``.prt`` files of that time read their materials with it).

Energy: a white ``rough`` plastic never reflects more than it receives (GGX α = 0.1: 0.91 at normal incidence,
0.87 at 89°; α = 0.3: 0.69 to 0.60, what the rough interface's masking loses in Mitsuba's model), where the
``none`` one creates light toward grazing (α = 0.1: 1.04 at normal incidence, 1.36 at 89°). docs/formats.md has
the table, tests/test_plastic.py the furnace test.

As a function of the diffuse colour the BRDF is affine in ``c̃`` (:meth:`Plastic.colour_parts`): the specular
part does not depend on ``c`` and the diffuse part is ``c̃`` times a fixed, rank-one function of the two angles.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Any

import numpy as np

from ..errors import SpecError
from .base import Param, register
from .microfacet import _ALPHA, _DIST, _Microfacet, smith_g1
from .parts import Decomposition, PartBRDF, Weight

__all__ = ["Plastic", "COATINGS", "TRANSMITTANCE_RES", "ALBEDO_NODES", "rough_interface", "smooth_interface",
           "fresnel_dielectric_full", "fresnel_diffuse_reflectance", "interface_albedo"]

#: What the diffuse part is seen through (module docstring).
COATINGS = ("rough", "smooth", "none")
#: Cosines of the transmittance table (Mitsuba's ``MI_ROUGH_TRANSMITTANCE_RES``).
TRANSMITTANCE_RES = 64
#: Gauss–Legendre nodes per axis of the quadrature over microfacet normals (the CDF of ``D cos θm`` and the
#: azimuth; 0.1 s a material). Against ``mi.BSDF.eval`` of ``roughplastic`` over α 0.05–0.5, η 1.3–1.9 (2026-12-24):
#: GGX within 0.39% at 128 nodes (0.21% at 256); Beckmann within 0.65% at 128 and at 512 alike: that is Mitsuba's
#: own quadrature, whose sampler of Beckmann's visible normals is approximate (tests/test_plastic.py).
ALBEDO_NODES = 128


def fresnel_dielectric_full(cos_i: np.ndarray, eta: float) -> tuple[np.ndarray, np.ndarray]:
    """Unpolarised Fresnel reflectance of a dielectric interface seen from the side of incidence (relative
    index ``eta`` = transmitted / incident, total internal reflection where ``eta < 1``) and the cosine of the
    refracted direction, both ``cos_i.shape`` (``cos_i`` in [0, 1])."""
    c = np.clip(cos_i, 0.0, 1.0)
    s2t = (1.0 - c * c) / (eta * eta)
    ct = np.sqrt(np.maximum(1.0 - s2t, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        rs = (c - eta * ct) / (c + eta * ct)
        rp = (eta * c - ct) / (eta * c + ct)
        f = 0.5 * (rs * rs + rp * rp)
    return np.where((s2t >= 1.0) | ~np.isfinite(f), 1.0, f), ct


def fresnel_diffuse_reflectance(eta: float) -> float:
    """The cosine-weighted mean of the Fresnel reflectance of a smooth interface of relative index ``eta`` (light
    from the side of incidence), by the fits Mitsuba 3 uses: Egan and Hilgeman (1973) below 1, d'Eon and Irving
    (2011) above."""
    if eta < 1.0:
        return -1.4399 * eta * eta + 0.7099 * eta + 0.6681 + 0.0636 / eta
    x = 1.0 / eta
    return 0.919317 + x * (-3.4793 + x * (6.75335 + x * (-7.80989 + x * (4.98554 + x * -1.36881))))


def _normals(alpha: float, distribution: str, nodes: int) -> tuple[np.ndarray, np.ndarray]:
    """Microfacet normals ``(S, 3)`` and weights ``(S,)`` such that ``Σ w g(m) ≈ ∫ g(m) D(m) cos θm dm`` for
    any ``g`` symmetric under ``y → −y``: Gauss–Legendre in the CDF of ``D cos θm`` (GGX: ``tan²θ = α² u / (1 −
    u)``, Beckmann: ``tan²θ = −α² ln(1 − u)``) and in the azimuth over ``[0, π]`` (the mirror half is the same)."""
    x, w = np.polynomial.legendre.leggauss(nodes)
    u, wu = 0.5 * (x + 1.0), 0.5 * w
    phi, wp = 0.5 * math.pi * (x + 1.0), 0.5 * w  # ∫ over [0, π] of dφ / π: the mirror half doubles dφ / (2π)
    uu, pp = np.meshgrid(u, phi, indexing="ij")
    t2 = alpha * alpha * uu / (1.0 - uu) if distribution == "ggx" else -alpha * alpha * np.log1p(-uu)
    ct = 1.0 / np.sqrt(1.0 + t2)
    st = np.sqrt(np.maximum(1.0 - ct * ct, 0.0))
    m = np.stack([st * np.cos(pp), st * np.sin(pp), ct], axis=-1).reshape(-1, 3)
    return m, (wu[:, None] * wp[None, :]).reshape(-1)


def interface_albedo(mu: np.ndarray, alpha: float, eta: float, distribution: str = "ggx", transmit: bool = False,
                     nodes: int = ALBEDO_NODES) -> np.ndarray:
    """The rough dielectric interface's reflectance (``transmit=False``) or transmittance for light arriving at
    the cosines ``mu (n,)`` on the side of relative index ``eta``, ``(n,)``: the integral over the visible normals
    ``D_wi(m) = G1(wi, m) (wi·m) D(m) / cos θi`` of ``F G1(wo, m)`` for the reflected ``wo`` (above the surface),
    or of ``(1 − F) G1(wt, m)`` for the refracted ``wt`` (below it)."""
    m, w = _normals(alpha, distribution, nodes)
    out = np.empty(len(mu))
    for i, mz in enumerate(np.asarray(mu, dtype=np.float64)):
        wi = np.array([math.sqrt(max(1.0 - mz * mz, 0.0)), 0.0, mz])
        c = m @ wi
        up = c > 0.0
        f, ct = fresnel_dielectric_full(c, eta)
        g_in = smith_g1(np.broadcast_to(wi, m.shape), m, alpha, alpha, distribution)
        if transmit:  # refracted into the other side: wt = m (c / η − cos θt) − wi / η
            wo = m * (c / eta - ct)[:, None] - wi[None, :] / eta
            val = (1.0 - f) * smith_g1(wo, m, alpha, alpha, distribution) * (wo[:, 2] < 0.0)
        else:
            wo = 2.0 * c[:, None] * m - wi[None, :]
            val = f * smith_g1(wo, m, alpha, alpha, distribution) * (wo[:, 2] > 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            integrand = np.where(up, g_in * c / (mz * m[:, 2]) * val, 0.0)
        out[i] = float(np.sum(integrand * w))
    return out


def _table_cosines() -> np.ndarray:
    return np.maximum(1e-6, np.linspace(0.0, 1.0, TRANSMITTANCE_RES))


@lru_cache(maxsize=128)
def rough_interface(distribution: str, alpha: float, eta: float) -> tuple[np.ndarray, float]:
    """``(t (64,), F̄)`` of the ``rough`` coating (module docstring), cached per material."""
    mu = _table_cosines()
    a = max(float(alpha), 1e-4)  # Mitsuba's smallest roughness
    t = interface_albedo(mu, a, eta, distribution, transmit=True)
    fbar = 2.0 * float(np.mean(interface_albedo(mu, a, 1.0 / eta, distribution) * mu))
    t.setflags(write=False)
    return t, fbar


def smooth_interface(eta: float) -> float:
    """``F̄`` of the ``smooth`` coating (its ``t`` is the closed form ``1 − F``)."""
    return fresnel_diffuse_reflectance(1.0 / eta)


def _bool(value: Any, where: str) -> bool:
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, str) and value.lower() in ("true", "false"):
        return value.lower() == "true"
    if isinstance(value, (int, float)) and value in (0, 1):
        return bool(value)
    raise SpecError(f"{where}={value!r} is not allowed (allowed: true, false)")


@register("plastic")
class Plastic(_Microfacet):
    """A diffuse base under a dielectric coating, Mitsuba 3's ``roughplastic`` (and ``plastic``'s diffuse part).

    Keys: ``diffuse_reflectance``, ``specular_reflectance``, ``distribution``, ``alpha`` (isotropic, as
    Mitsuba's), ``int_ior`` (the relative index ``int_ior / ext_ior``), ``nonlinear``, ``coating`` (``rough``,
    ``smooth`` or ``none``; module docstring).
    """

    PARAMS = {
        "diffuse_reflectance": Param("rgb", 0.5, lo=0.0, hi=1.0),
        "specular_reflectance": Param("rgb", 1.0, lo=0.0, hi=1.0),
        "distribution": _DIST,
        "alpha_u": Param("float", 0.1, **_ALPHA),
        "alpha_v": Param("float", 0.1, **_ALPHA),
        "int_ior": Param("float", 1.49, lo=1.0, hi=4.0, doc="relative index of refraction of the coating"),
        "nonlinear": Param("choice", "false", choices=("false", "true"),
                           doc="the colour shift of internal scattering, c / (1 - F̄ c)"),
        "coating": Param("choice", "rough", choices=COATINGS,
                         doc="rough (roughplastic), smooth (plastic's diffuse part), none (Lambertian)"),
    }

    @classmethod
    def _aliases(cls, raw: dict[str, Any], where: str) -> dict[str, Any]:
        raw = super()._aliases(raw, where)
        if "nonlinear" in raw:
            raw["nonlinear"] = "true" if _bool(raw["nonlinear"], f"{where}.nonlinear") else "false"
        return raw

    @classmethod
    def _check(cls, clean: dict[str, Any], where: str) -> None:
        if clean["alpha_u"] != clean["alpha_v"]:
            raise SpecError(f"{where}: an anisotropic roughness is not supported (as Mitsuba's roughplastic)")
        if clean["coating"] != "none" and clean["int_ior"] <= 1.0:
            raise SpecError(f"{where}.int_ior must be above 1 for a coating (int_ior = ext_ior has no interface)")

    def __init__(self, **params: Any) -> None:
        super().__init__(**params)
        p = self.params
        eta = p["int_ior"]
        self.eta = float(eta)
        coating = p["coating"]
        if coating == "rough":
            self._t, self.fbar = rough_interface(p["distribution"], float(p["alpha_u"]), self.eta)
        elif coating == "smooth":
            self._t, self.fbar = None, smooth_interface(self.eta)
        else:
            self._t, self.fbar = None, 0.0
        self.nonlinear = p["nonlinear"] == "true"

    # ---------------------------------------------------------------------------------------- the parts
    def transmittance(self, cos_theta: np.ndarray) -> np.ndarray:
        """``t(θ)`` of the coating at the cosines ``cos_theta (n,)`` (1 for ``none``)."""
        c = np.clip(np.asarray(cos_theta, dtype=np.float64), 0.0, 1.0)
        coating = self.params["coating"]
        if coating == "rough":
            return np.interp(c, np.linspace(0.0, 1.0, TRANSMITTANCE_RES), self._t)
        if coating == "smooth":
            return 1.0 - fresnel_dielectric_full(c, self.eta)[0]
        return np.ones_like(c)

    def effective_colour(self, c: np.ndarray) -> np.ndarray:
        """``c̃`` of diffuse colours ``c (..., 3)``: ``c / (1 − F̄)``, or ``c / (1 − F̄ c)`` with ``nonlinear``."""
        c = np.asarray(c, dtype=np.float64)
        return c / (1.0 - (self.fbar * c if self.nonlinear else self.fbar))

    def specular(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        """The coating's specular lobe ``s · F D G / (4 cos θi cos θo)`` ``(n, 3)`` (upper hemisphere)."""
        lobe, cos_h = self._lobe(wi, wo)
        fr = fresnel_dielectric_full(cos_h, self.eta)[0] if self.eta > 1.0 else np.ones_like(cos_h)
        return (lobe * fr)[:, None] * self.params["specular_reflectance"]

    def unit_diffuse(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        """The diffuse part per unit ``c̃``: ``t(θi) t(θo) / (π η²)`` (``1 / π`` for ``none``), ``(n,)``."""
        if self.params["coating"] == "none":
            return np.full(wi.shape[0], 1.0 / math.pi)
        return self.transmittance(wi[:, 2]) * self.transmittance(wo[:, 2]) / (math.pi * self.eta * self.eta)

    def colour_parts(self) -> Decomposition:
        """``f = f_spec + c̃ ⊙ f_diffuse`` in the diffuse colour ``c`` (:mod:`allfreq.brdf.parts`)."""
        if self.params["coating"] == "none":
            w = Weight(colour="c")
        elif self.nonlinear:
            w = Weight(colour="c_over", fbar=self.fbar)
        else:
            w = Weight(kappa=(1.0 / (1.0 - self.fbar),) * 3, colour="c")
        return Decomposition([PartBRDF(self.specular, self.spec, 0), PartBRDF(self.unit_diffuse, self.spec, 1)],
                             [Weight(), w], "diffuse_reflectance")

    def _eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        c = self.params["diffuse_reflectance"]
        ct = c if self.params["coating"] == "none" else self.effective_colour(c)
        return self.specular(wi, wo) + self.unit_diffuse(wi, wo)[:, None] * ct

