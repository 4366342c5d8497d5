"""The BRDF interface, its parameter schema, the registry and ``load_dict``.

Every model answers one question, ``eval(wi, wo)``: the RGB BRDF value for unit directions in the local shading
frame (z = normal, x = tangent; conventions.md, "Local shading frame"), zero when either direction is below the
horizon, **without** the cosine factor. Models are built from dicts in the style of Mitsuba 3's ``load_dict``;
an unknown type, an unknown or missing key, or a value out of range is a :class:`~allfreq.errors.SpecError`
that names the key and what is allowed.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ..errors import SpecError

__all__ = ["BRDF", "Param", "REQUIRED", "register", "load_dict", "parse_spec", "load", "registry", "models"]


class _Required:
    def __repr__(self) -> str:
        return "REQUIRED"


#: Marker for a parameter that has no default.
REQUIRED: Any = _Required()


@dataclass(frozen=True)
class Param:
    """One parameter of a BRDF model.

    Attributes
    ----------
    kind : {"float", "rgb", "choice", "path", "bsdf"}
        ``rgb`` accepts a float or three floats; ``choice`` one of ``choices``; ``bsdf`` a nested material (a
        dict, a ``type:key=value`` string or a BRDF), kept as its spec.
    default : object
        Default value, or :data:`REQUIRED`.
    lo, hi : float
        Inclusive range of ``float`` and of each ``rgb`` component.
    choices : tuple of str
    doc : str
    """

    kind: str
    default: Any = REQUIRED
    lo: float = -math.inf
    hi: float = math.inf
    choices: tuple[str, ...] = ()
    doc: str = ""

    def describe(self) -> str:
        if self.kind == "choice":
            return "one of " + ", ".join(self.choices)
        if self.kind in ("path", "bsdf"):
            return "a file path" if self.kind == "path" else "a material"
        rng = f"{self.lo:g} to {self.hi:g}"
        return f"a number from {rng}" if self.kind == "float" else f"a number or three numbers, each from {rng}"

    def convert(self, value: Any, where: str) -> Any:
        """Validate and convert ``value``; raise :class:`SpecError` naming ``where`` (``type.key``)."""
        if self.kind == "choice":
            if not isinstance(value, str) or value.lower() not in self.choices:
                raise SpecError(f"{where}={value!r} is not allowed (allowed: {', '.join(self.choices)})")
            return value.lower()
        if self.kind == "path":
            if not isinstance(value, str) or not value:
                raise SpecError(f"{where} must be a file path")
            return value
        if self.kind == "bsdf":
            if not isinstance(value, (dict, str, BRDF)):
                raise SpecError(f"{where} must be a material (a dict with a 'type')")
            try:
                return load(value)
            except SpecError as exc:
                raise SpecError(f"{where}: {exc}") from None
        if self.kind == "float":
            return self._number(value, where)
        # rgb
        if isinstance(value, (list, tuple, np.ndarray)):
            if len(value) != 3:
                raise SpecError(f"{where}={value!r} needs one or three numbers")
            return np.array([self._number(v, where) for v in value])
        return np.full(3, self._number(value, where))

    def _number(self, value: Any, where: str) -> float:
        if isinstance(value, bool):
            raise SpecError(f"{where}={value!r} is not a number")
        try:
            x = float(value)
        except (TypeError, ValueError):
            raise SpecError(f"{where}={value!r} is not a number") from None
        if not math.isfinite(x) or x < self.lo or x > self.hi:
            raise SpecError(f"{where}={value!r} is out of range (allowed: {self.lo:g} to {self.hi:g})")
        return x


_REGISTRY: dict[str, type[BRDF]] = {}


def register(name: str) -> Callable[[type[BRDF]], type[BRDF]]:
    """Class decorator that adds a BRDF model to the registry under ``name`` (users may add their own)."""

    def deco(cls: type[BRDF]) -> type[BRDF]:
        if name in _REGISTRY and _REGISTRY[name] is not cls:
            raise ValueError(f"a BRDF named {name!r} is already registered")
        cls.type_name = name
        _REGISTRY[name] = cls
        return cls

    return deco


def registry() -> dict[str, type[BRDF]]:
    """The registered models, by type name."""
    return dict(_REGISTRY)


def models() -> list[str]:
    return sorted(_REGISTRY)


def _json_value(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return [float(x) for x in v]
    if isinstance(v, BRDF):  # a nested material: its own spec
        return dict(v.spec)
    return v


class BRDF:
    """Base class of every BRDF model.

    Subclasses declare :attr:`PARAMS` and implement :meth:`_eval` for directions in the upper hemisphere.
    """

    type_name: ClassVar[str] = ""
    PARAMS: ClassVar[dict[str, Param]] = {}
    #: Whether ``f(wi, wo) == f(wo, wi)`` holds exactly (tested by the generic harness).
    reciprocal: ClassVar[bool] = True

    def __init__(self, **params: Any) -> None:
        self.params = params
        self.spec: dict[str, Any] = {"type": self.type_name}
        self.spec.update({k: _json_value(v) for k, v in params.items()})

    # -- construction -----------------------------------------------------------------------------
    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> BRDF:
        where = cls.type_name
        raw = dict(d)
        raw.pop("type", None)
        raw = cls._aliases(raw, where)
        unknown = sorted(set(raw) - set(cls.PARAMS))
        if unknown:
            raise SpecError(
                f"{where}: unknown key {unknown[0]!r} (allowed: {', '.join(sorted(cls.PARAMS)) or 'none'})"
            )
        clean: dict[str, Any] = {}
        for key, p in cls.PARAMS.items():
            if key in raw:
                clean[key] = p.convert(raw[key], f"{where}.{key}")
            elif p.default is REQUIRED:
                raise SpecError(f"{where}: missing key {key!r} ({p.describe()})")
            else:
                clean[key] = p.convert(p.default, f"{where}.{key}")
        cls._check(clean, where)
        return cls(**clean)

    @classmethod
    def _aliases(cls, raw: dict[str, Any], where: str) -> dict[str, Any]:
        """Hook: rewrite shorthand keys (e.g. ``alpha`` for ``alpha_u`` = ``alpha_v``)."""
        return raw

    @classmethod
    def _check(cls, clean: dict[str, Any], where: str) -> None:
        """Hook: cross-parameter checks."""

    # -- evaluation -------------------------------------------------------------------------------
    @property
    def isotropic(self) -> bool:
        """Whether the model is invariant to rotations about the normal."""
        return True

    def colour_parts(self):
        """The material as parts weighted by its colour parameter (:class:`allfreq.brdf.parts.Decomposition`),
        or None where the model is not such a sum (then a colour texture can only scale the whole BRDF)."""
        return None

    def eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        """BRDF value (no cosine factor).

        Parameters
        ----------
        wi, wo : (n, 3) float
            Unit light and view directions in the local frame (z = normal).

        Returns
        -------
        (n, 3) float64
            RGB values, zero where ``wi.z <= 0`` or ``wo.z <= 0``.
        """
        wi = np.atleast_2d(np.asarray(wi, dtype=np.float64))
        wo = np.atleast_2d(np.asarray(wo, dtype=np.float64))
        wi, wo = np.broadcast_arrays(wi, wo)
        out = np.zeros(wi.shape[:-1] + (3,))
        up = (wi[..., 2] > 0.0) & (wo[..., 2] > 0.0)
        if up.any():
            out[up] = self._eval(wi[up], wo[up])
        return out

    def _eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"<BRDF {json.dumps(self.spec)}>"


def _split_top(text: str) -> list[str]:
    """Split on commas that are not inside brackets."""
    parts, depth, cur = [], 0, []
    for ch in text:
        if ch in "[(":
            depth += 1
        elif ch in "])":
            depth -= 1
        if ch == "," and depth == 0:
            parts.append("".join(cur))
            cur = []
        else:
            cur.append(ch)
    parts.append("".join(cur))
    return [p for p in (s.strip() for s in parts) if p]


def _value(text: str) -> Any:
    t = text.strip()
    if t.startswith("[") and t.endswith("]"):
        return [_value(x) for x in _split_top(t[1:-1])]
    try:
        return float(t)
    except ValueError:
        return t


def parse_spec(text: str) -> dict[str, Any]:
    """Parse the CLI shorthand ``type:key=value,key=value`` into a dict.

    RGB values are written in brackets: ``diffuse:reflectance=[0.8,0.5,0.2]``. Numbers become floats (the model
    checks them); other values stay strings.

    >>> parse_spec("roughconductor:alpha=0.3,distribution=beckmann")
    {'type': 'roughconductor', 'alpha': 0.3, 'distribution': 'beckmann'}
    """
    name, _, rest = text.strip().partition(":")
    if not name:
        raise SpecError(f"BRDF spec {text!r}: missing type before ':'")
    d: dict[str, Any] = {"type": name}
    for item in _split_top(rest):
        key, eq, val = item.partition("=")
        key = key.strip()
        if not eq or not key:
            raise SpecError(f"BRDF spec {text!r}: {item!r} is not key=value")
        if key in d:
            raise SpecError(f"BRDF spec {text!r}: key {key!r} given twice")
        d[key] = _value(val)
    return d


def load_dict(d: dict[str, Any]) -> BRDF:
    """Build a BRDF from a dict ``{"type": NAME, key: value, ...}``."""
    if not isinstance(d, dict) or "type" not in d:
        raise SpecError("a material needs a 'type' key (allowed: " + ", ".join(models()) + ")")
    name = d["type"]
    cls = _REGISTRY.get(name)
    if cls is None:
        raise SpecError(f"unknown BRDF type {name!r} (allowed: {', '.join(models())})")
    return cls.from_dict(d)


def load(spec: str | dict[str, Any] | BRDF) -> BRDF:
    """A BRDF from a dict, a ``type:key=value`` string, or a BRDF (returned as is)."""
    if isinstance(spec, BRDF):
        return spec
    if isinstance(spec, str):
        return load_dict(parse_spec(spec))
    return load_dict(spec)
