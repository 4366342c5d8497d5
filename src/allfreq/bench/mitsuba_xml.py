"""Mitsuba 3 scenes as XML files, and Mitsuba's renderer run in a child process.

:func:`to_xml` writes a scene described as a nested dict (the shape of ``mitsuba.load_dict``'s input, with
transforms and colours as plain data) as a Mitsuba 3 XML file: the cross-checks render the same file with
Mitsuba that allfreq's XML reader loads, so both see one scene.

:func:`render` runs ``mitsuba.render`` in a child process (``python -m allfreq.bench.mitsuba_xml``). A native
abort inside Dr.Jit's JIT (one was measured: libLLVM 15's x86 back end cannot select the ``llvm.maximum``
intrinsic of Mitsuba's render kernels, ``LLVM ERROR: Cannot select ... fmaximum``, then ``abort()``) then fails
one call with the child's stderr in its message, instead of ending the process that asked (a test run).

Values in the dict: ``bool`` → ``<boolean>``, ``int`` → ``<integer>``, ``float`` → ``<float>``, ``str`` →
``<string>``; a list of three → ``<vector>``; ``{"type": "rgb", "value": [r, g, b]}`` → ``<rgb>``;
a transform (``to_world``, ``to_uv``) is
``{"look_at": (origin, target, up)}``, ``{"matrix": 4 × 4 or 3 × 3 rows}`` or ``{"translate": …, "rotate":
(axis, degrees), "scale": …}``; any other dict with a ``type`` is a plugin, its tag told by the type
(:data:`TAGS`).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any
from xml.sax.saxutils import quoteattr

import numpy as np

__all__ = ["to_xml", "write_xml", "render", "available", "TAGS", "RenderFailed", "RENDER_TIMEOUT_S"]

#: The XML tag of each plugin type the cross-checks write.
TAGS = {**{t: "integrator" for t in ("direct", "path", "volpath")},
        "perspective": "sensor", "hdrfilm": "film", **{t: "sampler" for t in ("independent", "stratified")},
        **{t: "rfilter" for t in ("box", "gaussian", "tent")},
        **{t: "emitter" for t in ("envmap", "constant", "directional")},
        **{t: "shape" for t in ("ply", "obj", "rectangle", "disk", "sphere", "cube")},
        **{t: "bsdf" for t in ("diffuse", "roughconductor", "conductor", "roughplastic", "plastic", "twosided",
                               "blendbsdf", "mask", "principled", "normalmap", "bumpmap")},
        **{t: "texture" for t in ("bitmap", "checkerboard")}}
#: A child render that runs longer than this fails (a hang does not stall the caller forever).
RENDER_TIMEOUT_S = 900


class RenderFailed(RuntimeError):
    """Mitsuba's renderer failed or aborted in the child process; the message ends with its stderr."""


def _num(x: float) -> str:
    return f"{float(x):.9g}"


def _transform(name: str, t: dict[str, Any], pad: str) -> list[str]:
    out = [f"{pad}<transform name={quoteattr(name)}>"]
    if "look_at" in t:
        o, tg, up = (np.asarray(v, dtype=np.float64) for v in t["look_at"])
        out.append(f'{pad}  <lookat origin="{",".join(map(_num, o))}" target="{",".join(map(_num, tg))}" '
                   f'up="{",".join(map(_num, up))}"/>')
    if "matrix" in t:
        m = np.asarray(t["matrix"], dtype=np.float64)
        out.append(f'{pad}  <matrix value="{" ".join(map(_num, m.reshape(-1)))}"/>')
    if "scale" in t:
        s = np.broadcast_to(np.asarray(t["scale"], dtype=np.float64), (3,))
        out.append(f'{pad}  <scale x="{_num(s[0])}" y="{_num(s[1])}" z="{_num(s[2])}"/>')
    if "rotate" in t:
        axis, deg = t["rotate"]
        out.append(f'{pad}  <rotate {axis}="1" angle="{_num(deg)}"/>')
    if "translate" in t:
        v = np.asarray(t["translate"], dtype=np.float64)
        out.append(f'{pad}  <translate x="{_num(v[0])}" y="{_num(v[1])}" z="{_num(v[2])}"/>')
    return out + [f"{pad}</transform>"]


def _element(name: str | None, d: dict[str, Any], pad: str) -> list[str]:
    kind = d["type"]
    if kind == "rgb":
        v = np.broadcast_to(np.asarray(d["value"], dtype=np.float64), (3,))
        return [f'{pad}<rgb name={quoteattr(name or "")} value="{",".join(map(_num, v))}"/>']
    tag = TAGS.get(kind)
    if tag is None:
        raise ValueError(f"no XML tag known for plugin type {kind!r}")
    head = f"{pad}<{tag} type={quoteattr(kind)}"
    if name is not None and tag in ("texture", "bsdf") and name not in ("bsdf",):
        head += f" name={quoteattr(name)}"
    if name is not None and tag in ("shape", "emitter"):
        head += f" id={quoteattr(name)}"
    out = [head + ">"]
    for key, value in d.items():
        if key == "type":
            continue
        out += _value(key, value, pad + "  ")
    return out + [f"{pad}</{tag}>"]


def _value(key: str, value: Any, pad: str) -> list[str]:
    if isinstance(value, dict) and key in ("to_world", "to_uv") and "type" not in value:
        return _transform(key, value, pad)
    if isinstance(value, dict):
        return _element(key, value, pad)
    if isinstance(value, bool):
        return [f'{pad}<boolean name={quoteattr(key)} value="{"true" if value else "false"}"/>']
    if isinstance(value, (int, np.integer)):
        return [f'{pad}<integer name={quoteattr(key)} value="{int(value)}"/>']
    if isinstance(value, (float, np.floating)):
        return [f'{pad}<float name={quoteattr(key)} value="{_num(value)}"/>']
    if isinstance(value, (str, os.PathLike)):
        return [f"{pad}<string name={quoteattr(key)} value={quoteattr(str(value))}/>"]
    if isinstance(value, (list, tuple)) and len(value) == 3:  # a vector (a directional emitter's direction)
        v = np.asarray(value, dtype=np.float64)
        return [f'{pad}<vector name={quoteattr(key)} x="{_num(v[0])}" y="{_num(v[1])}" z="{_num(v[2])}"/>']
    raise ValueError(f"{key}: cannot write a value of type {type(value).__name__} as Mitsuba XML")


def to_xml(scene: dict[str, Any]) -> str:
    """The Mitsuba 3 XML text of ``scene`` (a dict with ``"type": "scene"``; see the module docstring)."""
    if scene.get("type") != "scene":
        raise ValueError("the root of a Mitsuba scene dict must have type 'scene'")
    lines = ['<scene version="3.0.0">']
    for key, value in scene.items():
        if key != "type":
            lines += _value(key, value, "  ")
    return "\n".join(lines + ["</scene>", ""])


def write_xml(path: str | os.PathLike, scene: dict[str, Any]) -> Path:
    path = Path(path)
    path.write_text(to_xml(scene))
    return path


def render(xml: str | os.PathLike, spp: int | None = None, variant: str = "llvm_ad_rgb",
           timeout: float = RENDER_TIMEOUT_S) -> np.ndarray:
    """Mitsuba 3's image ``(H, W, 3)`` float32 of the XML scene ``xml``, rendered in a child process.

    Raises
    ------
    RenderFailed
        The child exited non-zero (an exception, or a native abort: its stderr is in the message) or ran past
        ``timeout`` seconds.
    """
    from ..images import read_image

    with tempfile.TemporaryDirectory(prefix="allfreq-mitsuba-") as tmp:
        out = Path(tmp) / "image.exr"
        cmd = [sys.executable, "-m", "allfreq.bench.mitsuba_xml", str(xml), str(out), variant, str(spp or 0)]
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
        except subprocess.TimeoutExpired:
            raise RenderFailed(f"Mitsuba's render of {xml} ran past {timeout:g} s") from None
        if proc.returncode != 0 or not out.exists():
            tail = "\n".join(proc.stderr.strip().splitlines()[-25:])
            raise RenderFailed(f"Mitsuba's render of {xml} failed (exit {proc.returncode}):\n{tail}")
        return read_image(out)


def _child(argv: list[str]) -> int:
    """``python -m allfreq.bench.mitsuba_xml XML OUT.exr VARIANT SPP``: render, write an OpenEXR."""
    import faulthandler

    faulthandler.enable()
    xml, out, variant, spp = argv[0], argv[1], argv[2], int(argv[3])
    from ..visibility.mitsuba import load_mitsuba

    mi = load_mitsuba(variant)
    if mi is None:
        print(f"Mitsuba's {variant} variant cannot run here", file=sys.stderr)
        return 3
    scene = mi.load_file(xml)
    img = mi.render(scene, spp=spp) if spp > 0 else mi.render(scene)
    mi.Bitmap(img).convert(mi.Bitmap.PixelFormat.RGB, mi.Struct.Type.Float32, srgb_gamma=False).write(out)
    return 0


def available(variant: str = "llvm_ad_rgb") -> bool:
    """Whether Mitsuba's ``variant`` runs here (it needs libLLVM >= 16 for ``llvm_*``)."""
    from ..visibility.mitsuba import load_mitsuba

    return load_mitsuba(variant) is not None


if __name__ == "__main__":  # pragma: no cover - run by render() in a child process
    sys.exit(_child(sys.argv[1:]))
