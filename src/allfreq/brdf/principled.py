"""``principled``: Mitsuba 3's principled BSDF (Burley's Disney BRDF), evaluated by Mitsuba and tabulated once.

Mitsuba's plugin is the source: rather than a second implementation of its many lobes (Disney diffuse with retro-
reflection, fake subsurface, sheen, the principled Fresnel of the dielectric and metallic specular lobes, the GTR1
clearcoat), allfreq asks ``mi.BSDF.eval`` (``scalar_rgb``) for ``f`` at every point of the half/difference-angle
grid of :mod:`allfreq.brdftable` (64 × 64 × 32) and looks it up trilinearly, as it does a measured BRDF. The
table's error against Mitsuba's own values is measured in tests/test_principled.py.

With ``spec_tint`` and ``sheen_tint`` at 0 (Mitsuba's defaults) the BSDF is affine in ``base_color`` per channel
(the diffuse and sheen lobes scale with it, the metallic Fresnel is Schlick's toward it), so two tables make it at
any colour: ``f(c) = f(0) + c ⊙ (f(1) − f(0))`` (:meth:`Principled.colour_parts`), and a ``base_color`` texture
gives each pixel its own. With a tint the colour enters through its luminance: one table at the material's own
colour, and a texture counts as its mean (with a warning). Only reflection: ``spec_trans`` and ``anisotropic``
must be 0 (the readers refuse them).
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

import numpy as np

from ..errors import SpecError
from .base import BRDF, Param, register
from .parts import Decomposition, PartBRDF, Weight

__all__ = ["Principled", "mitsuba_table"]

_UNIT = dict(lo=0.0, hi=1.0)
#: Parameters passed to Mitsuba as they are (floats in [0, 1]).
FLOATS = ("roughness", "metallic", "specular", "spec_tint", "sheen", "sheen_tint", "clearcoat", "clearcoat_gloss",
          "flatness")


class _MitsubaEval(BRDF):
    """``f`` of a Mitsuba BSDF dict by ``mi.BSDF.eval``, one direction pair at a time (``scalar_rgb``)."""

    type_name = "mitsuba_eval"

    def __init__(self, d: dict[str, Any]) -> None:
        self.d, self.params, self.spec = d, {}, {"type": "mitsuba_eval"}

    def _eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        from ..formats.mitsuba import scalar_variant

        out = np.zeros((wi.shape[0], 3))
        with scalar_variant() as mi:
            b = mi.load_dict(self.d)
            ctx, si = mi.BSDFContext(), mi.SurfaceInteraction3f()
            for i in range(wi.shape[0]):
                si.wi = mi.Vector3f(*wi[i])
                out[i] = np.asarray(b.eval(ctx, si, mi.Vector3f(*wo[i]))) / wo[i, 2]  # Mitsuba's eval has cos θo
        return out


@lru_cache(maxsize=32)
def mitsuba_table(items: tuple) -> np.ndarray:
    """The :mod:`allfreq.brdftable` table of Mitsuba's ``principled`` with the parameters ``items`` (a sorted tuple
    of ``(key, value)``, ``base_color`` as an RGB tuple), cached (read-only)."""
    from .. import brdftable

    d: dict[str, Any] = {"type": "principled"}
    for k, v in items:
        d[k] = {"type": "rgb", "value": list(v)} if k == "base_color" else float(v)
    t = brdftable.tabulate(_MitsubaEval(d))
    t.setflags(write=False)
    return t


@register("principled")
class Principled(BRDF):
    """Mitsuba 3's ``principled`` (reflection only), tabulated from Mitsuba's own evaluation (module docstring).

    Keys: ``base_color`` (RGB), ``roughness``, ``metallic``, ``specular``, ``spec_tint``, ``sheen``, ``sheen_tint``,
    ``clearcoat``, ``clearcoat_gloss``, ``flatness`` (Mitsuba's defaults).
    """

    PARAMS = {
        "base_color": Param("rgb", 0.5, **_UNIT),
        "roughness": Param("float", 0.5, **_UNIT),
        "metallic": Param("float", 0.0, **_UNIT),
        "specular": Param("float", 0.5, **_UNIT),
        "spec_tint": Param("float", 0.0, **_UNIT),
        "sheen": Param("float", 0.0, **_UNIT),
        "sheen_tint": Param("float", 0.0, **_UNIT),
        "clearcoat": Param("float", 0.0, **_UNIT),
        "clearcoat_gloss": Param("float", 0.0, **_UNIT),
        "flatness": Param("float", 0.0, **_UNIT),
    }
    #: The table's φd fold is not exactly symmetric under the exchange of the two directions (as MERL's).
    reciprocal = False

    @classmethod
    def _check(cls, clean: dict[str, Any], where: str) -> None:
        if clean["roughness"] < 0.01:
            raise SpecError(f"{where}.roughness {clean['roughness']:g} is below 0.01: a mirror no table resolves")

    @property
    def affine(self) -> bool:
        """Whether ``f`` is affine in ``base_color`` per channel (no tint: module docstring)."""
        return self.params["spec_tint"] == 0.0 and self.params["sheen_tint"] == 0.0

    def _table(self, colour) -> np.ndarray:
        p = self.params
        items = tuple(sorted([(k, float(p[k])) for k in FLOATS]
                             + [("base_color", tuple(float(x) for x in np.broadcast_to(colour, 3)))]))
        return mitsuba_table(items)

    def tables(self) -> tuple[np.ndarray, np.ndarray]:
        """``(f(0), f(1) − f(0))``: the two tables of an affine material."""
        t0, t1 = self._table(0.0), self._table(1.0)
        return t0, t1 - t0

    def _eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        from .. import brdftable

        if not self.affine:
            return brdftable.lookup(self._table(self.params["base_color"]), wi, wo)
        a, b = self.tables()
        return brdftable.lookup(np.stack([a, b]), wi, wo,
                                np.stack([np.ones(3), np.asarray(self.params["base_color"], np.float64)]))

    def colour_parts(self) -> Decomposition | None:
        """``f = f(0) + c ⊙ (f(1) − f(0))`` where the material is affine in its colour, else None."""
        if not self.affine:
            return None
        from .. import brdftable

        a, b = self.tables()
        return Decomposition([PartBRDF(lambda wi, wo: brdftable.lookup(a, wi, wo), self.spec, 0, True, False),
                              PartBRDF(lambda wi, wo: brdftable.lookup(b, wi, wo), self.spec, 1, True, False)],
                             [Weight(), Weight(colour="c")], "base_color")
