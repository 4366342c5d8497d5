"""The viewer's WebSocket protocol: message validation and the binary frames the server sends.

Client → server messages are JSON text, at most :data:`MAX_MESSAGE_BYTES`. Each is validated against a schema
(:data:`SCHEMAS`): an unknown ``type`` or field, a wrong type or an out-of-range value raises
:class:`ProtocolError`, which the server answers with ``{"type": "error", "message": ...}`` while keeping the
connection open.

Server → client binary frames start with an 80-byte little-endian header (:data:`HEADER`):

======  ======  =====================================================================================
offset  type    field
======  ======  =====================================================================================
0       4 s     magic ``b"AFV1"``
4       u32     kind: 1 transfer (per-vertex ``t``), 2 light inset (M-term cube cross), 3 reference image,
                4 light (the Haar lights the page's own gather pass meets: ``"side": "page"``)
8       u32     seq of the request this answers
12      u32     requests dropped (superseded by a later one) since the previous frame of this kind
16      u32     kind 1: number of objects; kinds 2, 3: image width; kind 4: the cube's face size n
20      u32     kind 1: K sent per object (``min(k, K_i)``); kinds 2, 3: image height; kind 4: 3 (lights)
24      f32     scale: every float16 value is multiplied by it (keeps HDR values inside float16's range)
28      f32     server milliseconds for the whole request (rotation, cube, Haar, top-M, relight, packing)
32      f32     milliseconds of the sparse relight kernel alone
36      u32     M, light terms used
40      9 f32   the light rotation R, row-major (the environment seen is ``L(Rᵀ d)``)
76      u32     kinds 1, 4: J, the number of sharp lights (split glossy mode); 0 otherwise
======  ======  =====================================================================================

The payload follows as float16: kind 1, for every object in order, ``(V_i, K, 3)`` (with ``"clusters": true``
in the request, a compressed object's light projections in their place, in 8 bits (:func:`pack_projections`: the
page sums them with its 8-bit weights, ``/api/weights/{i}``), then ``J × 6`` float32 (not
scaled): the sharp lights' world directions ``(J, 3)`` and powers ``(J, 3)`` (the page looks their visibility up
in the vertices' bits, ``/api/visbits``), then, where an object has a lobe window (``--glossy lobe``:
``"lobe_window" > 0`` in the scene JSON), the smooth rest of the light on the bits' cube ``(6 c², 3)`` float32
(not scaled; ``c`` the objects' ``"vis_cube"``), then, where an object has a normal or bump map (``"relief":
true`` in the scene JSON), the moments of the whole light and of its smooth rest ``(2, 10, 3)`` float32
(:func:`allfreq.normalmap.light_moments`: the tail's irradiance ratio); kinds 2 and 3, ``(H, W, 3)``. Kind 4
carries no float16: for each of the three lights in turn (the whole environment, its smooth rest beside the sharp
lights, the bounce's blurred light; each as :class:`allfreq.wavelet.SparseLight`), its count ``m`` u32 (0: not
needed), ``m`` indices u32 and ``(m, 3)`` float32 values; then the sharp lights, the lobe's smooth light and the
moments as in kind 1.
"""

from __future__ import annotations

import json
import math
import struct
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np

__all__ = ["ProtocolError", "parse_message", "pack_frame", "unpack_header", "half_payload", "HEADER",
           "MAX_MESSAGE_BYTES", "KIND_TRANSFER", "KIND_INSET", "KIND_REFERENCE", "KIND_LIGHT", "Limits",
           "pack_light_frame", "LIGHT_SIDES", "pack_projections"]

#: Largest text message accepted from a client (a light or reference request is about 300 bytes).
MAX_MESSAGE_BYTES = 4096
HEADER = struct.Struct("<4sIIIIIfffI9fI")
MAGIC = b"AFV1"
KIND_TRANSFER, KIND_INSET, KIND_REFERENCE, KIND_LIGHT = 1, 2, 3, 4
#: What a ``light`` request asks for: the relit ``t`` (``server``) or the lights the page relights with (``page``).
LIGHT_SIDES = ("server", "page")
#: float16 values are scaled so that the largest magnitude lands in [2^14, 2^15]: far from float16's maximum
#: (65504) and with 2^29 of dynamic range above its smallest normal number.
HALF_TOP_EXPONENT = 15


class ProtocolError(ValueError):
    """A client message that does not follow the protocol (answered with an error, connection kept)."""


@dataclass(frozen=True)
class Limits:
    """What the open scene allows: environments, BRDF terms, light terms (all cube texels)."""

    environments: int
    max_k: int
    max_terms: int
    max_width: int = 640
    max_height: int = 640


def _number(name: str, value: Any, lo: float, hi: float) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ProtocolError(f"{name} must be a number, got {type(value).__name__}")
    v = float(value)
    if not math.isfinite(v) or not lo <= v <= hi:
        raise ProtocolError(f"{name} = {value!r} is out of range [{lo:g}, {hi:g}]")
    return v


def _integer(name: str, value: Any, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ProtocolError(f"{name} must be an integer, got {type(value).__name__}")
    if not lo <= value <= hi:
        raise ProtocolError(f"{name} = {value} is out of range [{lo}, {hi}]")
    return int(value)


def _boolean(name: str, value: Any) -> bool:
    if not isinstance(value, bool):
        raise ProtocolError(f"{name} must be true or false, got {type(value).__name__}")
    return value


def _vec3(name: str, value: Any) -> list[float]:
    if not isinstance(value, list) or len(value) != 3:
        raise ProtocolError(f"{name} must be a list of three numbers")
    return [_number(f"{name}[{i}]", v, -1e6, 1e6) for i, v in enumerate(value)]


def _side(value: Any) -> str:
    if value not in LIGHT_SIDES:
        raise ProtocolError(f"side = {value!r} must be one of {', '.join(LIGHT_SIDES)}")
    return str(value)


def _reference_cube(value: Any) -> int:
    n = _integer("cube", value, 8, 64)
    if n & (n - 1):
        raise ProtocolError(f"cube = {n} must be a power of two (8, 16, 32 or 64)")
    return n


def _light_fields(lim: Limits) -> dict[str, tuple]:
    return {
        "env": (lambda v: _integer("env", v, 0, lim.environments - 1), 0),
        "yaw": (lambda v: _number("yaw", v, -360.0, 360.0), 0.0),
        "pitch": (lambda v: _number("pitch", v, -90.0, 90.0), 0.0),
        "terms": (lambda v: _integer("terms", v, 1, lim.max_terms), min(200, lim.max_terms)),
    }


def _camera(value: Any) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise ProtocolError("camera must be an object {origin, target, up, fov}")
    unknown = set(value) - {"origin", "target", "up", "fov"}
    if unknown:
        raise ProtocolError(f"unknown camera field(s): {', '.join(sorted(unknown))}")
    missing = {"origin", "target", "up", "fov"} - set(value)
    if missing:
        raise ProtocolError(f"camera lacks {', '.join(sorted(missing))}")
    cam = {k: _vec3(f"camera.{k}", value[k]) for k in ("origin", "target", "up")}
    cam["fov"] = _number("camera.fov", value["fov"], 1.0, 170.0)
    if np.linalg.norm(np.subtract(cam["target"], cam["origin"])) == 0:
        raise ProtocolError("camera.origin and camera.target must differ")
    if np.linalg.norm(np.cross(np.subtract(cam["target"], cam["origin"]), cam["up"])) == 0:
        raise ProtocolError("camera.up must not be parallel to the viewing direction")
    return cam


@lru_cache(maxsize=8)
def SCHEMAS(lim: Limits) -> dict[str, dict[str, tuple]]:  # noqa: N802 (a table, built for the scene's limits)
    """Per message type: field → (validator, default or ``...`` when required)."""
    light = _light_fields(lim)
    return {
        "light": {**light, "k": (lambda v: _integer("k", v, 1, lim.max_k), lim.max_k),
                  "inset": (lambda v: _boolean("inset", v), False),
                  "side": (_side, "server"),
                  "clusters": (lambda v: _boolean("clusters", v), False)},
        "reference": {**light, "camera": (_camera, ...),
                      "width": (lambda v: _integer("width", v, 8, lim.max_width), ...),
                      "height": (lambda v: _integer("height", v, 8, lim.max_height), ...),
                      "cube": (_reference_cube, 32),
                      "background": (lambda v: _boolean("background", v), True)},
        "cancel": {},
    }


def parse_message(text: str | bytes | None, lim: Limits) -> dict[str, Any]:
    """Validate one client message; returns it with defaults filled in, or raises :class:`ProtocolError`.

    Every message has ``type`` and ``seq`` (an integer the replies echo); the other fields depend on the type.
    """
    if text is None:
        raise ProtocolError("binary messages are not accepted (send JSON text)")
    raw = text.encode() if isinstance(text, str) else text
    if len(raw) > MAX_MESSAGE_BYTES:
        raise ProtocolError(f"message of {len(raw)} bytes is over the limit of {MAX_MESSAGE_BYTES}")
    try:
        msg = json.loads(raw)
    except (ValueError, UnicodeDecodeError) as exc:
        raise ProtocolError(f"not valid JSON: {exc}") from None
    if not isinstance(msg, dict):
        raise ProtocolError("a message must be a JSON object")
    kind = msg.get("type")
    schemas = SCHEMAS(lim)
    if kind not in schemas:
        raise ProtocolError(f"unknown message type {kind!r} (allowed: {', '.join(schemas)})")
    fields = schemas[kind]
    unknown = set(msg) - set(fields) - {"type", "seq"}
    if unknown:
        raise ProtocolError(f"unknown field(s) for {kind!r}: {', '.join(sorted(unknown))}")
    out: dict[str, Any] = {"type": kind, "seq": _integer("seq", msg.get("seq", 0), 0, 2**31 - 1)}
    for name, (check, default) in fields.items():
        if name in msg:
            out[name] = check(msg[name])
        elif default is ...:
            raise ProtocolError(f"{kind!r} needs the field {name!r}")
        else:
            out[name] = default
    return out


def half_payload(arrays: list[np.ndarray]) -> tuple[float, list[np.ndarray]]:
    """A common power-of-two scale and the arrays divided by it as float16 (see :data:`HALF_TOP_EXPONENT`)."""
    top = max((max(float(a.max()), -float(a.min())) if a.size else 0.0) for a in arrays) if arrays else 0.0
    if not math.isfinite(top):  # never from validated inputs; kept safe: NaN -> 0, ±Inf -> float16's largest
        arrays = [np.nan_to_num(a, nan=0.0, posinf=65504.0, neginf=-65504.0) for a in arrays]
        top = max((max(float(a.max()), -float(a.min())) if a.size else 0.0) for a in arrays)
    scale = 1.0 if top <= 0.0 else 2.0 ** (math.ceil(math.log2(top)) - HALF_TOP_EXPONENT)
    inv = np.float32(1.0 / scale)
    out = []
    for a in arrays:
        h = np.empty(a.shape, dtype=np.float16)
        np.multiply(a, inv, out=h, casting="unsafe")  # float32 product, rounded once to float16
        out.append(h)
    return scale, out


def pack_projections(base: float, scales: np.ndarray, q: np.ndarray) -> bytes:
    """A compressed object's light projections in a kind-1 frame (:func:`allfreq.compress.quantize_projections`):
    ``base`` f32 (not scaled by the header's scale), the ``scales (C, K, H, 2)`` float16 bits, the numbers
    ``(C, K, B + 1, H, 3)`` int8, zeros to a multiple of 4 bytes."""
    raw = struct.pack("<f", base) + np.ascontiguousarray(scales, dtype="<f2").tobytes() \
        + np.ascontiguousarray(q, dtype=np.int8).tobytes()
    return raw + b"\0" * (-len(raw) % 4)


def pack_frame(kind: int, seq: int, arrays: list[np.ndarray | bytes], a: int, b: int, *, dropped: int = 0,
               started: float | None = None, kernel_ms: float = 0.0, terms: int = 0,
               rotation: np.ndarray | None = None, lights: tuple[np.ndarray, np.ndarray] | None = None,
               smooth: np.ndarray | None = None, moments: np.ndarray | None = None) -> bytes:
    """One binary frame: the header then the arrays as scaled float16 (``bytes`` as they are: an object's
    :func:`pack_projections`), in order, then the sharp lights, the
    smooth light on the bits' cube (``smooth``, float32, where an object has a lobe window) and the lights'
    ``moments`` ``(2, 10, 3)`` float32 (where an object has a normal or bump map).

    ``started`` is the ``time.perf_counter()`` at which the request began: the header's server milliseconds
    are measured from it once the float16 payload is made (0 when not given).
    """
    import time

    scale, halves = half_payload([a for a in arrays if not isinstance(a, bytes)])
    it = iter(halves)
    payload = [a if isinstance(a, bytes) else next(it).tobytes() for a in arrays]
    server_ms = 0.0 if started is None else 1e3 * (time.perf_counter() - started)
    rot = np.eye(3) if rotation is None else np.asarray(rotation)
    nl = 0 if lights is None else int(lights[0].shape[0])
    head = HEADER.pack(MAGIC, kind, seq, dropped, a, b, scale, server_ms, kernel_ms, terms,
                       *rot.reshape(9).tolist(), nl)
    tail = [] if not nl else [np.concatenate([lights[0], lights[1]], axis=0).astype("<f4").tobytes()]
    if smooth is not None:
        tail.append(np.ascontiguousarray(smooth, dtype="<f4").tobytes())
    if moments is not None:
        tail.append(np.ascontiguousarray(moments, dtype="<f4").tobytes())
    return b"".join([head] + payload + tail)


def pack_light_frame(seq: int, n: int, lights: list, *, dropped: int = 0, started: float | None = None,
                     kernel_ms: float = 0.0, terms: int = 0, rotation: np.ndarray | None = None,
                     sharp: tuple[np.ndarray, np.ndarray] | None = None, smooth: np.ndarray | None = None,
                     moments: np.ndarray | None = None) -> bytes:
    """A kind-4 frame: the three :class:`allfreq.wavelet.SparseLight` (None where not needed) and the sharp
    lights ``(directions (J, 3), powers (J, 3))``, exactly as the CPU relight meets them (float32), then the
    smooth light on the bits' cube where an object has a lobe window and the moments (as kind 1)."""
    import time

    parts = []
    for li in lights:
        m = 0 if li is None else int(li.indices.size)
        parts.append(struct.pack("<I", m))
        if m:
            parts += [np.ascontiguousarray(li.indices, dtype="<u4").tobytes(),
                      np.ascontiguousarray(li.values, dtype="<f4").tobytes()]
    nl = 0 if sharp is None else int(sharp[0].shape[0])
    if nl:
        parts.append(np.concatenate([sharp[0], sharp[1]], axis=0).astype("<f4").tobytes())
    if smooth is not None:
        parts.append(np.ascontiguousarray(smooth, dtype="<f4").tobytes())
    if moments is not None:
        parts.append(np.ascontiguousarray(moments, dtype="<f4").tobytes())
    server_ms = 0.0 if started is None else 1e3 * (time.perf_counter() - started)
    rot = np.eye(3) if rotation is None else np.asarray(rotation)
    head = HEADER.pack(MAGIC, KIND_LIGHT, seq, dropped, n, len(lights), 1.0, server_ms, kernel_ms, terms,
                       *rot.reshape(9).tolist(), nl)
    return head + b"".join(parts)


def unpack_light_frame(frame: bytes) -> list[tuple[np.ndarray, np.ndarray] | None]:
    """The lights of a kind-4 frame as ``(indices (m,), values (m, 3))`` each, None where not sent (tests)."""
    off, out = HEADER.size, []
    for _ in range(HEADER.unpack_from(frame)[5]):
        (m,) = struct.unpack_from("<I", frame, off)
        off += 4
        if not m:
            out.append(None)
            continue
        idx = np.frombuffer(frame, dtype="<u4", count=m, offset=off)
        val = np.frombuffer(frame, dtype="<f4", count=3 * m, offset=off + 4 * m).reshape(m, 3)
        out.append((idx, val))
        off += 16 * m
    return out


def unpack_header(frame: bytes) -> dict[str, Any]:
    """The header of a binary frame as a dict (tests and Python clients)."""
    v = HEADER.unpack_from(frame)
    if v[0] != MAGIC:
        raise ProtocolError("not an allfreq viewer frame")
    return {"kind": v[1], "seq": v[2], "dropped": v[3], "a": v[4], "b": v[5], "scale": v[6], "server_ms": v[7],
            "kernel_ms": v[8], "terms": v[9], "rotation": np.array(v[10:19]).reshape(3, 3), "lights": v[19],
            "payload": np.zeros(0, np.float32) if v[1] == KIND_LIGHT else  # kind 4: unpack_light_frame
            np.frombuffer(frame[:len(frame) - 24 * v[19]], dtype=np.float16, offset=HEADER.size).astype(np.float32)
            * v[6],
            "light_data": np.frombuffer(frame[len(frame) - 24 * v[19]:], dtype="<f4").reshape(2, -1, 3)}
