"""A material as a sum of fixed parts weighted by its textured colour: ``f(c) = Σ_p β_p(c) ⊙ f_p``.

Where a texture gives a material its colour ``c`` per pixel, the BRDF at that pixel is a function of ``c``. For the
models here it is a short sum of **parts** ``f_p(ωi, ωo)`` that do not depend on ``c``, each weighted per channel by
a **weight** ``β_p(c)`` that does not depend on the directions:

- ``plastic`` (:mod:`allfreq.brdf.plastic`): ``f = f_spec + c̃ ⊙ f_diffuse`` with ``c̃ = c / (1 − F̄)`` or, with
  ``nonlinear``, ``c / (1 − F̄ c)``: the highlight keeps the coating's own colour whatever the texel;
- glTF's ``pbr``: ``f = A + c ⊙ B + c ⊙ (1 − c) ⊙ C`` (:meth:`allfreq.brdf.microfacet.MetallicRoughness.colour_parts`;
  ``C = 0`` at metallic 0 and 1);
- ``blinnphong``: ``f = ks · lobe + kd / π``.

A weight is one of :data:`COLOUR_TERMS` of the colour times a constant RGB ``kappa``, optionally times a blend weight
(:data:`MIX_TERMS`, a ``blendbsdf``'s) and a hat of the roughness (``rough``: one of a few roughness levels, glTF's
roughness texture). Two colour terms read the blend weight ``w`` as glTF's metallic ``m`` (its per-pixel
texture): ``f0`` is ``F0 (1 − m) + c m`` and ``f0_diffuse`` is ``c (1 − m)(1 − F0 + F0 m − c m)``, ``F0`` in ``fbar``
(:meth:`allfreq.brdf.microfacet.MetallicRoughness.textured_parts`). The decomposition is exact: tests/test_parts.py
holds ``Σ_p β_p(c) f_p`` to the model evaluated at ``c``. Where it is used (docs/textures.md): the per-pixel terms
(the sharp lights, the near-mirror window) sum the parts' tabulated BRDFs with the pixel's weights, and the
transport's light maps are shared by all parts, each part with its own view maps, so a textured object stores the
bytes of an untextured one.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from .base import BRDF

__all__ = ["Weight", "Decomposition", "ColourParts", "PartBRDF", "COLOUR_TERMS", "MIX_TERMS", "evaluate"]

#: ``β``'s colour factor, per channel: ``1``, ``c``, ``c / (1 − F̄ c)`` (``fbar``), ``c (1 − c)``, and glTF's two of
#: the colour and the metallic ``w`` (module docstring; ``fbar`` the dielectric's F0).
COLOUR_TERMS = ("one", "c", "c_over", "c_c", "f0", "f0_diffuse")
#: ``β``'s blend factor (a scalar weight ``w`` per point): ``1``, ``w``, ``1 − w``.
MIX_TERMS = ("one", "w", "1-w")


@dataclass(frozen=True)
class Weight:
    """One part's weight ``β_p = kappa ⊙ colour_term(c) · mix_term(w)`` (module docstring)."""

    kappa: tuple[float, float, float] = (1.0, 1.0, 1.0)
    colour: str = "one"
    fbar: float = 0.0
    mix: str = "one"
    #: ``(lo, at, hi)``: the hat of the roughness that is 1 at ``at`` and 0 at ``lo`` and ``hi`` (1 below ``at``
    #: where ``lo == at``, above it where ``hi == at``: the first and last levels); None: every roughness
    rough: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        if self.colour not in COLOUR_TERMS or self.mix not in MIX_TERMS:
            raise ValueError(f"weight terms {self.colour!r} / {self.mix!r} are not known")
        if self.colour in ("f0", "f0_diffuse") and self.mix != "one":
            raise ValueError(f"the colour term {self.colour!r} reads the blend weight itself (mix must be 'one')")
        object.__setattr__(self, "kappa", tuple(float(x) for x in np.broadcast_to(self.kappa, 3)))
        if self.rough is not None:
            object.__setattr__(self, "rough", tuple(float(x) for x in self.rough))

    def to_dict(self) -> dict[str, Any]:
        out = {"kappa": list(self.kappa), "colour": self.colour, "fbar": float(self.fbar), "mix": self.mix}
        if self.rough is not None:
            out["rough"] = list(self.rough)
        return out

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Weight:
        return cls(tuple(d.get("kappa", (1.0, 1.0, 1.0))), str(d.get("colour", "one")), float(d.get("fbar", 0.0)),
                   str(d.get("mix", "one")), None if d.get("rough") is None else tuple(d["rough"]))

    def hat(self, rough: np.ndarray) -> np.ndarray:
        """The roughness hat at ``rough (n,)`` (1 without one)."""
        r = np.asarray(rough, dtype=np.float64)
        if self.rough is None:
            return np.ones_like(r)
        lo, at, hi = self.rough
        up = np.ones_like(r) if at <= lo else np.clip((r - lo) / (at - lo), 0.0, 1.0)
        down = np.ones_like(r) if hi <= at else np.clip((hi - r) / (hi - at), 0.0, 1.0)
        return np.where(r <= at, up, down)

    def describe(self) -> str:
        """``1``, ``c``, ``c / (1 − 0.6 c)``, ``c (1 − c)``, with the blend weight and a constant where there are."""
        c = {"one": "1", "c": "c", "c_over": f"c/(1-{self.fbar:.3g}c)", "c_c": "c(1-c)",
             "f0": f"({self.fbar:.3g}(1-m)+cm)", "f0_diffuse": f"c(1-m)({1 - self.fbar:.3g}+{self.fbar:.3g}m-cm)"
             }[self.colour]
        if self.rough is not None:
            c += f"·hat(r={self.rough[1]:.3g})"
        k = "" if np.allclose(self.kappa, 1.0) else (f"{self.kappa[0]:.3g}·" if len(set(self.kappa)) == 1
                                                     else "[" + ",".join(f"{x:.3g}" for x in self.kappa) + "]·")
        m = {"one": "", "w": "w", "1-w": "(1-w)"}[self.mix]
        if c == "1" and m:
            return f"{k}{m}"
        return f"{k}{c}" + (f"·{m}" if m else "")

    def scaled(self, k) -> Weight:
        """The same weight times the constant ``k`` (a float or RGB)."""
        return Weight(tuple(np.asarray(self.kappa) * np.broadcast_to(np.asarray(k, dtype=np.float64), 3)),
                      self.colour, self.fbar, self.mix, self.rough)

    def with_mix(self, mix: str) -> Weight:
        return Weight(self.kappa, self.colour, self.fbar, mix, self.rough)


def evaluate(weights: list[Weight], colour: np.ndarray, mix: np.ndarray | None = None,
             rough: np.ndarray | None = None) -> np.ndarray:
    """The weights ``β (n, P, 3)`` at colours ``colour (n, 3)`` (linear RGB), blend weights ``mix (n,)`` (None:
    0.5, unused by weights without a mix term) and roughness ``rough (n,)`` (None: the hats left out)."""
    c = np.atleast_2d(np.asarray(colour, dtype=np.float64))
    n = c.shape[0]
    w = np.full(n, 0.5) if mix is None else np.broadcast_to(np.asarray(mix, dtype=np.float64), (n,))
    out = np.empty((n, len(weights), 3))
    for p, wt in enumerate(weights):
        if wt.colour == "one":
            b = np.ones_like(c)
        elif wt.colour == "c":
            b = c.copy()
        elif wt.colour == "c_over":
            b = c / (1.0 - wt.fbar * c)
        elif wt.colour == "f0":
            b = wt.fbar * (1.0 - w[:, None]) + c * w[:, None]
        elif wt.colour == "f0_diffuse":
            b = c * (1.0 - w[:, None]) * (1.0 - wt.fbar + wt.fbar * w[:, None] - c * w[:, None])
        else:
            b = c * (1.0 - c)
        if rough is not None and wt.rough is not None:
            b = b * wt.hat(np.broadcast_to(rough, (n,)))[:, None]
        if wt.mix == "w":
            b = b * w[:, None]
        elif wt.mix == "1-w":
            b = b * (1.0 - w[:, None])
        out[:, p] = b * np.asarray(wt.kappa)
    return out


class PartBRDF(BRDF):
    """One part ``f_p`` of a :class:`Decomposition`: a BRDF given by a function of ``(wi, wo)`` in the upper
    hemisphere, ``(n, 3)``. Its spec is its material's, with ``"part": p``."""

    type_name = "part"

    def __init__(self, fn: Callable[[np.ndarray, np.ndarray], np.ndarray], spec: dict[str, Any], index: int,
                 isotropic: bool = True, reciprocal: bool = True) -> None:
        self._fn = fn
        self.params = {}
        self.spec = dict(spec) | {"part": int(index)}
        self._isotropic = bool(isotropic)
        self.reciprocal = bool(reciprocal)

    @property
    def isotropic(self) -> bool:
        return self._isotropic

    def _eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        v = np.asarray(self._fn(wi, wo), dtype=np.float64)
        return np.broadcast_to(v[:, None] if v.ndim == 1 else v, (wi.shape[0], 3)).copy()


@dataclass
class Decomposition:
    """``f(c) = Σ_p β_p(c) ⊙ f_p``: the parts of a material and their weights (module docstring).

    Attributes
    ----------
    parts : list of BRDF
        ``f_p``, each independent of the colour.
    weights : list of Weight
        ``β_p``.
    key : str
        The material parameter the colour ``c`` stands for (``diffuse_reflectance``, ``base_color``, ``kd``).
    """

    parts: list[BRDF]
    weights: list[Weight]
    key: str

    def __len__(self) -> int:
        return len(self.parts)

    def at(self, colour: np.ndarray, mix: np.ndarray | None = None, rough: np.ndarray | None = None) -> np.ndarray:
        """``β (n, P, 3)`` at colours ``(n, 3)`` (:func:`evaluate`)."""
        return evaluate(self.weights, colour, mix, rough)

    def eval(self, wi: np.ndarray, wo: np.ndarray, colour: np.ndarray, mix: np.ndarray | None = None,
             rough: np.ndarray | None = None) -> np.ndarray:
        """``Σ_p β_p(c) ⊙ f_p(ωi, ωo)`` ``(n, 3)`` at one colour ``(3,)`` or one per direction pair ``(n, 3)``."""
        wi = np.atleast_2d(np.asarray(wi, dtype=np.float64))
        n = wi.shape[0]
        b = self.at(np.broadcast_to(np.asarray(colour, dtype=np.float64), (n, 3)), mix, rough)
        out = np.zeros((n, 3))
        for p, part in enumerate(self.parts):
            out += b[:, p] * part.eval(wi, wo)
        return out


@dataclass
class ColourParts:
    """A textured object's colour parts as the view side uses them: the weights, the material's own colour
    ``colour (3,)`` (the texture's mean: a pixel's colour is ``colour ⊙ r`` with ``r`` the texture's texel / mean and
    the vertex colours' factors) and how its transport holds them (``tail``: ``split``, every part its own view
    maps; ``ratio``, the material's own view maps times ``r``). At precompute time it also carries the
    ``decomposition`` and the parts' row ``scales`` for :func:`allfreq.factor.factorize_parts`."""

    weights: list[Weight]
    colour: np.ndarray
    tail: str = "split"
    decomposition: Decomposition | None = None
    scales: np.ndarray | None = None
    #: the blend weight where no texture gives it (a ``blendbsdf``'s own; glTF's metallic)
    mix: float = 0.5
    #: the roughness where no texture gives it (glTF's; the weights' hats read it)
    rough: float = 0.5

    def __post_init__(self) -> None:
        self.colour = np.broadcast_to(np.asarray(self.colour, dtype=np.float64), (3,)).copy()

    def __len__(self) -> int:
        return len(self.weights)

    @property
    def nominal(self) -> np.ndarray:
        """The weights at the material's own colour and blend weight, ``(P, 3)``."""
        return evaluate(self.weights, self.colour[None], np.array([self.mix]), np.array([self.rough]))[0]

    def at(self, ratio: np.ndarray, mix: np.ndarray | None = None, rough: np.ndarray | None = None) -> np.ndarray:
        """The weights ``(n, P, 3)`` at points whose colour is ``colour ⊙ ratio`` (``ratio (n, 3)``), blend weight
        ``mix (n,)`` and roughness ``rough (n,)`` (None: the material's own, :attr:`mix`, :attr:`rough`)."""
        ratio = np.asarray(ratio, dtype=np.float64)
        m = np.full(ratio.shape[0], self.mix) if mix is None else mix
        r = np.full(ratio.shape[0], self.rough) if rough is None else rough
        return evaluate(self.weights, self.colour[None] * ratio, m, r)

    @property
    def mixes(self) -> bool:
        """Whether a weight has a blend term (a ``blendbsdf``'s, glTF's metallic)."""
        return any(w.mix != "one" or w.colour in ("f0", "f0_diffuse") for w in self.weights)

    @property
    def roughens(self) -> bool:
        """Whether the weights hold roughness levels (glTF's roughness texture)."""
        return any(w.rough is not None for w in self.weights)

    def meta(self, tail: str | None = None) -> dict[str, Any]:
        """What the ``.prt`` keeps (an object's ``meta["parts"]``)."""
        return {"weights": [w.to_dict() for w in self.weights], "colour": self.colour.tolist(),
                "tail": tail or self.tail, "mix": float(self.mix), "rough": float(self.rough)}

    @classmethod
    def from_meta(cls, d: dict[str, Any]) -> ColourParts:
        return cls([Weight.from_dict(w) for w in d["weights"]], np.asarray(d["colour"]), str(d.get("tail", "split")),
                   mix=float(d.get("mix", 0.5)), rough=float(d.get("rough", 0.5)))
