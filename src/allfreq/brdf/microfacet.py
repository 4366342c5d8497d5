"""Microfacet models: ``roughconductor`` (as Mitsuba 3 defines it) and glTF's ``pbr``; the shared terms.

Definitions (Walter et al. 2007; Mitsuba 3 ``microfacet.h`` / ``roughconductor.cpp``), for the half vector
``m = normalize(wi + wo)`` in the local frame:

- GGX: ``D(m) = 1 / (π αu αv (mx²/αu² + my²/αv² + mz²)²)``
- Beckmann: ``D(m) = exp(-(mx²/αu² + my²/αv²) / mz²) / (π αu αv mz⁴)``
- Smith ``G1(v, m)``, with the projected roughness ``α(v)² = (αu² vx² + αv² vy²) / (vx² + vy²)`` and
  ``tan θv``: GGX ``2 / (1 + sqrt(1 + α(v)² tan² θv))``; Beckmann with ``a = 1 / (α(v) tan θv)``:
  ``1`` for ``a >= 1.6``, else ``(3.535 a + 2.181 a²) / (1 + 2.276 a + 2.577 a²)``. ``G1`` is 0 where
  ``(v·m) vz <= 0``.
- Uncorrelated masking-shadowing ``G = G1(wi, m) G1(wo, m)``.
- ``f = F(wi·m) D(m) G / (4 cos θi cos θo)`` times ``specular_reflectance``.

``F`` is the exact unpolarised conductor Fresnel term for the complex index ``eta + i k`` (per RGB channel),
or 1 for ``material = "none"`` (Mitsuba's default).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import SpecError
from .base import BRDF, Param, register
from .parts import Decomposition, PartBRDF, Weight

__all__ = ["RoughConductor", "MetallicRoughness", "GLTF_F0", "ggx_d", "beckmann_d", "smith_g1",
           "fresnel_conductor", "fresnel_dielectric"]

_DIST = Param("choice", "ggx", choices=("ggx", "beckmann"), doc="microfacet distribution")
_ALPHA = dict(lo=1e-3, hi=2.0)
_ALPHA_PARAM = Param("float", **_ALPHA)


def _norm(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def ggx_d(m: np.ndarray, au: float, av: float) -> np.ndarray:
    """GGX normal distribution ``D(m)`` for unit half vectors ``m`` ``(n, 3)``; zero for ``mz <= 0``."""
    x, y, z = m[..., 0], m[..., 1], m[..., 2]
    q = (x / au) ** 2 + (y / av) ** 2 + z * z
    return np.where(z > 0, 1.0 / (np.pi * au * av * q * q), 0.0)


def beckmann_d(m: np.ndarray, au: float, av: float) -> np.ndarray:
    """Beckmann normal distribution ``D(m)``; zero for ``mz <= 0``."""
    x, y, z = m[..., 0], m[..., 1], m[..., 2]
    z2 = np.maximum(z * z, 1e-300)
    return np.where(z > 0, np.exp(-((x / au) ** 2 + (y / av) ** 2) / z2) / (np.pi * au * av * z2 * z2), 0.0)


def smith_g1(v: np.ndarray, m: np.ndarray, au: float, av: float, distribution: str) -> np.ndarray:
    """Smith masking ``G1(v, m)`` of the chosen distribution (conventions of the module docstring)."""
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    xy_alpha2 = (au * x) ** 2 + (av * y) ** 2  # α(v)² tan² θv · vz² (Mitsuba's form)
    with np.errstate(divide="ignore", invalid="ignore"):
        tan_alpha2 = xy_alpha2 / (z * z)
        if distribution == "ggx":
            g = 2.0 / (1.0 + np.sqrt(1.0 + tan_alpha2))
        else:
            a = 1.0 / np.sqrt(tan_alpha2)
            g = np.where(a >= 1.6, 1.0, (3.535 * a + 2.181 * a * a) / (1.0 + 2.276 * a + 2.577 * a * a))
    g = np.where(xy_alpha2 == 0, 1.0, g)  # perpendicular incidence: no masking
    ok = (np.sum(v * m, axis=-1) * z) > 0
    return np.where(ok, g, 0.0)


def fresnel_conductor(cos_i: np.ndarray, eta: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Unpolarised Fresnel reflectance of a conductor with complex index ``eta + i k``.

    Parameters
    ----------
    cos_i : (n,) float
        Cosine of the incident angle (``wi·m``), in [0, 1].
    eta, k : (3,) float

    Returns
    -------
    (n, 3) float
        The mean of the s and p reflectances (exact closed form, e.g. Born & Wolf; Lazányi & Szirmay-Kalos).
    """
    c = np.clip(cos_i, 0.0, 1.0)[..., None]
    c2 = c * c
    s2 = 1.0 - c2
    t = eta * eta - k * k - s2
    a2b2 = np.sqrt(np.maximum(t * t + 4.0 * eta * eta * k * k, 0.0))
    a = np.sqrt(np.maximum(0.5 * (a2b2 + t), 0.0))
    t1 = a2b2 + c2
    t2 = 2.0 * a * c
    rs = (t1 - t2) / (t1 + t2)
    t3 = a2b2 * c2 + s2 * s2
    t4 = t2 * s2
    rp = rs * (t3 - t4) / (t3 + t4)
    return 0.5 * (rs + rp)


def fresnel_dielectric(cos_i: np.ndarray, eta: float) -> np.ndarray:
    """Unpolarised Fresnel reflectance of a dielectric interface (relative index ``eta``), light from outside."""
    c = np.clip(cos_i, 0.0, 1.0)
    s2t = (1.0 - c * c) / (eta * eta)
    ct = np.sqrt(np.maximum(1.0 - s2t, 0.0))
    rs = (c - eta * ct) / (c + eta * ct)
    rp = (eta * c - ct) / (eta * c + ct)
    return np.where(s2t >= 1.0, 1.0, 0.5 * (rs * rs + rp * rp))


def _alpha_aliases(raw: dict[str, Any], where: str) -> dict[str, Any]:
    raw = dict(raw)
    if "alpha" in raw:
        if "alpha_u" in raw or "alpha_v" in raw:
            raise SpecError(f"{where}: give either 'alpha' or 'alpha_u'/'alpha_v', not both")
        a = _ALPHA_PARAM.convert(raw.pop("alpha"), f"{where}.alpha")  # report errors under the user's key
        raw["alpha_u"] = a
        raw["alpha_v"] = a
    return raw


class _Microfacet(BRDF):
    def _lobe(self, wi: np.ndarray, wo: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``D G / (4 cos θi cos θo)`` ``(n,)`` and ``wi·m`` ``(n,)``."""
        p = self.params
        m = _norm(wi + wo)
        au, av = p["alpha_u"], p["alpha_v"]
        d = ggx_d(m, au, av) if p["distribution"] == "ggx" else beckmann_d(m, au, av)
        g = smith_g1(wi, m, au, av, p["distribution"]) * smith_g1(wo, m, au, av, p["distribution"])
        return d * g / (4.0 * wi[:, 2] * wo[:, 2]), np.sum(wi * m, axis=-1)

    @property
    def isotropic(self) -> bool:
        return self.params["alpha_u"] == self.params["alpha_v"]

    @classmethod
    def _aliases(cls, raw: dict[str, Any], where: str) -> dict[str, Any]:
        return _alpha_aliases(raw, where)


@register("roughconductor")
class RoughConductor(_Microfacet):
    """Rough conductor, identical to Mitsuba 3's ``roughconductor`` (uncorrelated Smith masking).

    Keys: ``distribution`` (ggx | beckmann), ``alpha`` or ``alpha_u``/``alpha_v``, ``material`` ("none": Fresnel 1),
    ``eta``/``k`` (RGB complex index; given together, they replace ``material``), ``specular_reflectance``.
    """

    PARAMS = {
        "distribution": _DIST,
        "alpha_u": Param("float", 0.1, **_ALPHA, doc="roughness along the tangent"),
        "alpha_v": Param("float", 0.1, **_ALPHA, doc="roughness along the bitangent"),
        "material": Param("choice", "none", choices=("none",), doc="named conductor ('none' = Fresnel 1)"),
        "eta": Param("rgb", 0.0, lo=0.0, hi=100.0, doc="real part of the index (0: use material)"),
        "k": Param("rgb", 0.0, lo=0.0, hi=100.0, doc="imaginary part of the index"),
        "specular_reflectance": Param("rgb", 1.0, lo=0.0, hi=1.0),
    }

    @classmethod
    def _check(cls, clean: dict[str, Any], where: str) -> None:
        if (clean["eta"] > 0).any() != (clean["eta"] > 0).all():
            raise SpecError(f"{where}.eta must be positive in every channel (or 0 for material = 'none')")

    def _white(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        p = self.params
        lobe, cos_h = self._lobe(wi, wo)
        if (p["eta"] > 0).all():
            f = fresnel_conductor(cos_h, p["eta"], p["k"])
        else:
            f = np.ones((wi.shape[0], 3))
        return lobe[:, None] * f

    def _eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        return self._white(wi, wo) * self.params["specular_reflectance"]

    def colour_parts(self) -> Decomposition:
        """``f = s ⊙ (F D G / (4 cos θi cos θo))``: one part, weighted by ``specular_reflectance``."""
        return Decomposition([PartBRDF(self._white, self.spec, 0, self.isotropic, True)], [Weight(colour="c")],
                             "specular_reflectance")

    #: The parameter a roughness texture stands for (Mitsuba's textured ``alpha``: the texel is α itself).
    ROUGH_KEY = "alpha"

    def nominal_rough(self) -> float:
        """The roughness the hats read where no texture gives it: the material's own α."""
        return float(self.params["alpha_u"])

    def textured_parts(self, levels: list[float] | None = None) -> Decomposition:
        """The decomposition for a per-pixel α (Mitsuba's textured ``alpha``): one part a level of α (ascending),
        ``F D G / (4 cos θi cos θo)`` at that α, weighted by ``specular_reflectance`` times the hat of the pixel's
        α about the level: between two levels the BRDF is their blend, an approximation the tail takes (the
        per-pixel terms evaluate the exact model instead: :meth:`eval_alpha`)."""
        if not self.isotropic:
            raise SpecError("a textured alpha needs an isotropic roughconductor (alpha, not alpha_u / alpha_v)")
        alphas = [self.nominal_rough()] if not levels else [float(a) for a in levels]
        parts, weights = [], []
        for i, a in enumerate(alphas):
            at = self.with_alpha(a)
            hat = None if len(alphas) == 1 else (alphas[max(i - 1, 0)], a, alphas[min(i + 1, len(alphas) - 1)])
            parts.append(PartBRDF(at._white, at.spec, i, True, True))
            weights.append(Weight(colour="c", rough=hat))
        return Decomposition(parts, weights, "specular_reflectance")

    def with_alpha(self, alpha: float) -> RoughConductor:
        """The same conductor at the isotropic roughness ``alpha``."""
        spec = {k: v for k, v in self.spec.items() if k not in ("alpha", "alpha_u", "alpha_v")}
        spec["alpha"] = float(np.clip(alpha, _ALPHA["lo"], _ALPHA["hi"]))
        return RoughConductor.from_dict(spec)

    def eval_alpha(self, wi: np.ndarray, wo: np.ndarray, colour: np.ndarray, alpha: np.ndarray) -> np.ndarray:
        """The model ``(n, 3)`` at each direction pair's own ``specular_reflectance`` ``(n, 3)`` and α ``(n,)`` (a
        textured α at its pixels: the reference, the per-pixel terms)."""
        p = self.params
        a = np.clip(np.asarray(alpha, dtype=np.float64), _ALPHA["lo"], _ALPHA["hi"])
        m = _norm(wi + wo)
        d = ggx_d(m, a, a) if p["distribution"] == "ggx" else beckmann_d(m, a, a)
        g = smith_g1(wi, m, a, a, p["distribution"]) * smith_g1(wo, m, a, a, p["distribution"])
        lobe = d * g / (4.0 * wi[:, 2] * wo[:, 2])
        if (p["eta"] > 0).all():
            f = fresnel_conductor(np.sum(wi * m, axis=-1), p["eta"], p["k"])
        else:
            f = np.ones((wi.shape[0], 3))
        return lobe[:, None] * f * np.asarray(colour, dtype=np.float64)


#: The glTF 2.0 dielectric reflectance at normal incidence (Appendix B of the specification).
GLTF_F0 = 0.04
#: The smallest α = roughness² the model takes: a smaller one is a mirror no cube map resolves.
GLTF_MIN_ALPHA = 1e-3


@register("pbr")
class MetallicRoughness(BRDF):
    """glTF 2.0 ``pbrMetallicRoughness``, exactly as the specification's Appendix B writes it.

    With ``c = base_color``, ``m = metallic``, ``α = max(roughness², 0.001)`` and ``h = normalize(wi + wo)``:

    - ``F = F0 + (1 − F0)(1 − |wo·h|)⁵`` (Schlick), ``F0 = lerp(0.04, c, m)``;
    - ``f = (1 − F) · lerp(c, 0, m) / π + F · D(h) G(wi, wo) / (4 |n·wi| |n·wo|)``,

    with the GGX ``D`` and the separable Smith ``G = G1(wi) G1(wo)`` of this module. Keys: ``base_color``,
    ``metallic``, ``roughness`` (the glTF defaults are 1, 1, 1).

    Like ``plastic``, the layering is not energy-compensated: a white dielectric (``c = 1, m = 0``,
    roughness 0.2) reflects 1.03 of the light at 60° from the normal and 1.31 at 80° (measured by stratified
    quadrature); at base colours of 0.6 and below it stays under 1.
    """

    PARAMS = {
        "base_color": Param("rgb", 1.0, lo=0.0, hi=1.0, doc="baseColorFactor (linear RGB)"),
        "metallic": Param("float", 1.0, lo=0.0, hi=1.0, doc="metallicFactor"),
        "roughness": Param("float", 1.0, lo=0.0, hi=1.0, doc="roughnessFactor (α = roughness²)"),
    }

    @property
    def alpha(self) -> float:
        return max(self.params["roughness"] ** 2, GLTF_MIN_ALPHA)

    def _terms(self, wi: np.ndarray, wo: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The microfacet lobe ``D G / (4 cos θi cos θo)`` and Schlick's ``s = (1 − |wo·h|)⁵``, each ``(n,)``."""
        a = self.alpha
        h = _norm(wi + wo)
        lobe = ggx_d(h, a, a) * smith_g1(wi, h, a, a, "ggx") * smith_g1(wo, h, a, a, "ggx") \
            / (4.0 * wi[:, 2] * wo[:, 2])
        return lobe, (1.0 - np.abs(np.sum(wo * h, axis=-1))) ** 5

    def colour_parts(self) -> Decomposition:
        """``f = A + c ⊙ B + c ⊙ (1 − c) ⊙ C`` in the base colour ``c``, every part ≥ 0 (``a = 0.04 (1 − m)``):
        ``A = (a (1 − s) + s) lobe``, ``B = (1 − s) (m lobe + 0.96 (1 − m)² / π)``, ``C = m (1 − m) (1 − s) / π``
        (the ``c²`` of ``(1 − F) c (1 − m) / π``); ``C`` is left out at metallic 0 and 1."""
        m = float(self.params["metallic"])
        a = GLTF_F0 * (1.0 - m)

        def part_a(wi, wo):
            lobe, s = self._terms(wi, wo)
            return (a * (1.0 - s) + s) * lobe

        def part_b(wi, wo):
            lobe, s = self._terms(wi, wo)
            return (1.0 - s) * (m * lobe + (1.0 - GLTF_F0) * (1.0 - m) ** 2 / np.pi)

        def part_c(wi, wo):
            return m * (1.0 - m) * (1.0 - self._terms(wi, wo)[1]) / np.pi

        parts = [PartBRDF(part_a, self.spec, 0), PartBRDF(part_b, self.spec, 1)]
        weights = [Weight(), Weight(colour="c")]
        if 0.0 < m < 1.0:
            parts.append(PartBRDF(part_c, self.spec, 2))
            weights.append(Weight(colour="c_c"))
        return Decomposition(parts, weights, "base_color")

    #: The parameter a roughness texture stands for (glTF's green channel: α = roughness²).
    ROUGH_KEY = "roughness"

    def nominal_rough(self) -> float:
        """The roughness the hats read where no texture gives it: the material's own."""
        return float(self.params["roughness"])

    def textured_parts(self, levels: list[float] | None = None) -> Decomposition:
        """The decomposition for a per-pixel metallic and roughness (glTF's metallic-roughness texture): ``f = A +
        β_B B + β_D D`` with ``A = s lobe``, ``B = (1 − s) lobe``, ``D = (1 − s) / π`` and the weights of the colour
        ``c`` and metallic ``m`` ``β_B = 0.04 (1 − m) + c m``, ``β_D = c (1 − m)(0.96 + 0.04 m − c m)``
        (:data:`allfreq.brdf.parts.COLOUR_TERMS` ``f0``, ``f0_diffuse``; the metallic is the blend weight): exact at
        every (c, m). With ``levels`` (roughness values, ascending) ``A`` and ``B`` come once per level, each weighted
        by the hat of the pixel's roughness about it: the BRDF at a roughness between two levels is the two levels'
        blend, an approximation (the per-pixel terms evaluate the exact model instead: :meth:`eval_at`)."""
        rough = [float(self.params["roughness"])] if not levels else [float(r) for r in levels]
        parts, weights = [], []
        for i, r in enumerate(rough):
            at = MetallicRoughness.from_dict({"base_color": 1.0, "metallic": 0.0, "roughness": r})
            hat = None if len(rough) == 1 else (rough[max(i - 1, 0)], r, rough[min(i + 1, len(rough) - 1)])

            def part_a(wi, wo, at=at):
                lobe, s = at._terms(wi, wo)
                return s * lobe

            def part_b(wi, wo, at=at):
                lobe, s = at._terms(wi, wo)
                return (1.0 - s) * lobe

            parts += [PartBRDF(part_a, self.spec, len(parts)), PartBRDF(part_b, self.spec, len(parts) + 1)]
            weights += [Weight(rough=hat), Weight(colour="f0", fbar=GLTF_F0, rough=hat)]

        def part_d(wi, wo):
            return (1.0 - self._terms(wi, wo)[1]) / np.pi  # Schlick's s does not depend on the roughness

        parts.append(PartBRDF(part_d, self.spec, len(parts)))
        weights.append(Weight(colour="f0_diffuse", fbar=GLTF_F0))
        return Decomposition(parts, weights, "base_color")

    @staticmethod
    def eval_at(wi: np.ndarray, wo: np.ndarray, colour: np.ndarray, metallic: np.ndarray,
                roughness: np.ndarray) -> np.ndarray:
        """The model ``(n, 3)`` at each direction pair's own base colour ``(n, 3)``, metallic ``(n,)`` and roughness
        ``(n,)`` (a textured material at its pixels: the reference, the per-pixel terms)."""
        c = np.atleast_2d(np.asarray(colour, dtype=np.float64))
        m = np.asarray(metallic, dtype=np.float64)[:, None]
        a = np.maximum(np.asarray(roughness, dtype=np.float64) ** 2, GLTF_MIN_ALPHA)
        h = _norm(wi + wo)
        lobe = ggx_d(h, a, a) * smith_g1(wi, h, a, a, "ggx") * smith_g1(wo, h, a, a, "ggx") \
            / (4.0 * wi[:, 2] * wo[:, 2])
        s = ((1.0 - np.abs(np.sum(wo * h, axis=-1))) ** 5)[:, None]
        f0 = GLTF_F0 * (1.0 - m) + c * m
        fresnel = f0 + (1.0 - f0) * s
        return (1.0 - fresnel) * c * (1.0 - m) / np.pi + fresnel * lobe[:, None]

    def _eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        p = self.params
        lobe, s = self._terms(wi, wo)
        c, m = p["base_color"], p["metallic"]
        f0 = GLTF_F0 * (1.0 - m) + c * m
        fresnel = f0[None, :] + (1.0 - f0[None, :]) * s[:, None]
        return (1.0 - fresnel) * (c * (1.0 - m))[None, :] / np.pi + fresnel * lobe[:, None]
