"""Parsing of ``builtin:NAME?key=value&key=value`` names and small typed values with clear errors."""

from __future__ import annotations

import math

import numpy as np

from .errors import SpecError

__all__ = ["parse_builtin", "is_builtin", "as_float", "as_int", "as_vec3", "take_params", "resolve_builtin"]

PREFIX = "builtin:"


def is_builtin(spec: object) -> bool:
    return isinstance(spec, str) and spec.startswith(PREFIX)


def parse_builtin(spec: str) -> tuple[str, dict[str, str]]:
    """Split ``builtin:NAME?k=v&k=v`` into ``(NAME, {k: v})``; raise :class:`SpecError` when malformed."""
    body = spec[len(PREFIX):]
    name, _, query = body.partition("?")
    if not name:
        raise SpecError(f"{spec!r}: missing name after 'builtin:'")
    params: dict[str, str] = {}
    if query:
        for item in query.split("&"):
            key, eq, value = item.partition("=")
            if not eq or not key:
                raise SpecError(f"{spec!r}: parameter {item!r} is not key=value")
            if key in params:
                raise SpecError(f"{spec!r}: parameter {key!r} given twice")
            params[key] = value
    return name, params


def as_float(value: object, key: str, lo: float = -math.inf, hi: float = math.inf, where: str = "") -> float:
    """``value`` as a finite float in ``[lo, hi]``, else :class:`SpecError` naming ``key``."""
    try:
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise SpecError(f"{where}{key}={value!r} is not a number") from None
    if not math.isfinite(x) or x < lo or x > hi:
        raise SpecError(f"{where}{key}={value!r} is out of range (allowed: {lo:g} to {hi:g})")
    return x


def as_int(value: object, key: str, lo: int = -(2**62), hi: int = 2**62, where: str = "") -> int:
    """``value`` as an int in ``[lo, hi]``, else :class:`SpecError` naming ``key``."""
    try:
        if isinstance(value, float) and not value.is_integer():
            raise ValueError
        x = int(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise SpecError(f"{where}{key}={value!r} is not an integer") from None
    if x < lo or x > hi:
        raise SpecError(f"{where}{key}={value!r} is out of range (allowed: {lo} to {hi})")
    return x


def as_vec3(value: object, key: str, where: str = "", unit: bool = False) -> np.ndarray:
    """``value`` (``"x,y,z"`` or a sequence of 3 numbers) as a float64 3-vector; normalised if ``unit``."""
    if isinstance(value, str):
        parts: list[object] = [p for p in value.split(",")]
    elif isinstance(value, (list, tuple, np.ndarray)):
        parts = list(value)
    else:
        parts = [value]
    if len(parts) != 3:
        raise SpecError(f"{where}{key}={value!r} needs three comma-separated numbers")
    v = np.array([as_float(p, key, where=where) for p in parts])
    if unit:
        norm = float(np.linalg.norm(v))
        if norm == 0.0:
            raise SpecError(f"{where}{key}={value!r} is the zero vector")
        v = v / norm
    return v


def take_params(params: dict[str, str], allowed: dict[str, object], where: str) -> dict[str, object]:
    """Merge ``params`` over defaults ``allowed``; an unknown key is an error listing what is allowed."""
    unknown = sorted(set(params) - set(allowed))
    if unknown:
        raise SpecError(
            f"{where}unknown parameter {unknown[0]!r} (allowed: {', '.join(sorted(allowed)) or 'none'})"
        )
    out = dict(allowed)
    out.update(params)
    return out


def resolve_builtin(spec: str, table: dict[str, tuple], kind: str) -> tuple[str, object, dict[str, object], str]:
    """Look up ``builtin:NAME?k=v`` in ``table`` (name -> (maker, defaults, doc)).

    Returns ``(name, maker, params merged over defaults, where)``; unknown names and keys are a SpecError.
    """
    name, params = parse_builtin(spec)
    if name not in table:
        raise SpecError(f"unknown built-in {kind} {name!r} (allowed: {', '.join(table)})")
    make, defaults = table[name][0], table[name][1]
    where = f"builtin:{name}: "
    return name, make, take_params(params, defaults, where), where
