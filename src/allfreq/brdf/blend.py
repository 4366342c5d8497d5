"""``blendbsdf``: two materials mixed by a weight, as Mitsuba 3's ``blendbsdf`` defines it.

    f = (1 − w) · f₀ + w · f₁,      w = ``weight`` in [0, 1]

with ``f₀`` = ``bsdf_0`` and ``f₁`` = ``bsdf_1`` (any of allfreq's models, a blend included). The weight may be
textured (Mitsuba's ``weight`` texture, read as the luminance of its linear RGB as Mitsuba's ``eval_1`` does),
and one of the two materials may take a colour texture (``coloured``: which one): both enter the material as
its colour parts (:meth:`Blend.colour_parts`, :mod:`allfreq.brdf.parts`), the weight through the blend terms
``1 − w`` and ``w`` of the parts' weights, mixed per pixel.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import SpecError
from .base import BRDF, Param, register
from .parts import Decomposition, Weight

__all__ = ["Blend"]


@register("blendbsdf")
class Blend(BRDF):
    """Mitsuba 3's ``blendbsdf``: ``(1 − weight) bsdf_0 + weight bsdf_1``.

    Keys: ``weight`` (0 to 1; its mean where textured), ``bsdf_0``, ``bsdf_1`` (materials), ``coloured``
    (``none``, ``bsdf_0`` or ``bsdf_1``: the material a base-colour texture colours).
    """

    PARAMS = {
        "weight": Param("float", 0.5, lo=0.0, hi=1.0, doc="the share of bsdf_1"),
        "bsdf_0": Param("bsdf", doc="the material of weight 1 - w"),
        "bsdf_1": Param("bsdf", doc="the material of weight w"),
        "coloured": Param("choice", "none", choices=("none", "bsdf_0", "bsdf_1"),
                          doc="which material a base-colour texture colours"),
    }

    @classmethod
    def _check(cls, clean: dict[str, Any], where: str) -> None:
        c = clean["coloured"]
        if c != "none" and clean[c].colour_parts() is None:
            raise SpecError(f"{where}: {c} ({clean[c].type_name}) has no colour a texture can give")
        if c != "none" and isinstance(clean[c], Blend):
            raise SpecError(f"{where}: a colour texture inside a nested blendbsdf is not supported")

    @property
    def isotropic(self) -> bool:
        return self.params["bsdf_0"].isotropic and self.params["bsdf_1"].isotropic

    @property
    def reciprocal(self) -> bool:  # type: ignore[override]
        return self.params["bsdf_0"].reciprocal and self.params["bsdf_1"].reciprocal

    def _eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        w = self.params["weight"]
        return (1.0 - w) * self.params["bsdf_0"]._eval(wi, wo) + w * self.params["bsdf_1"]._eval(wi, wo)

    def colour_parts(self) -> Decomposition:
        """The two materials as parts of weights ``1 − w`` and ``w`` (a textured weight mixes them per pixel); the
        ``coloured`` one as its own colour parts, each weight times its blend term. The decomposition's key is the
        coloured material's colour (``bsdf_1.diffuse_reflectance``), or ``weight`` without one."""
        parts: list[BRDF] = []
        weights: list[Weight] = []
        key = "weight"
        for i, mix in ((0, "1-w"), (1, "w")):
            child = self.params[f"bsdf_{i}"]
            if self.params["coloured"] == f"bsdf_{i}":
                dec = child.colour_parts()
                parts += dec.parts
                weights += [w.with_mix(mix) for w in dec.weights]
                key = f"bsdf_{i}.{dec.key}"
            else:
                parts.append(child)
                weights.append(Weight(mix=mix))
        return Decomposition(parts, weights, key)


def spec_value(spec: dict[str, Any], key: str) -> Any:
    """The value at a dotted ``key`` of a material spec (``bsdf_1.diffuse_reflectance`` of a blend)."""
    v: Any = spec
    for k in key.split("."):
        v = v[k]
    return v
