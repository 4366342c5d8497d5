"""allfreq's own TOML scenes and the built-in scenes.

A scene file is TOML::

    [[objects]]
    mesh = "blob.ply"                     # relative to the scene file, or builtin:NAME?key=value
    material = { type = "roughconductor", alpha = 0.35 }   # a dict, or a "type:key=value" string
    transform = { translate = [0, 0.5, 0], rotate = [0, 30, 0], scale = 1.0 }   # optional
    name = "blob"                         # optional (default: the mesh file's stem)

    [environment]                         # optional: the scene's own light, the default of ``render``
    file = "sky.exr"                      # relative to the scene file, or builtin:NAME
    scale = 1.0
    rotate = [0, 90, 0]

    [[views]]                             # optional, repeatable: named cameras (the first is the default)
    name = "front"
    origin = [0, 2, 6]
    target = [0, 0.5, 0]
    up = [0, 1, 0]
    fov = 40                              # horizontal, degrees
    size = [640, 480]

``rotate`` is in degrees about X, then Y, then Z (extrinsic, ``R = Rz Ry Rx``); ``scale`` is a number or three.
The transform applies scale, then rotation, then translation. There are also built-in scenes, ``builtin:demo``
among them.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

from .. import brdf as brdf_mod
from .._spec import is_builtin, parse_builtin, take_params
from ..errors import InputError, SpecError
from ..mesh import load_mesh
from ..scene import Scene, SceneEnvironment, SceneObject, View, transform_matrix

__all__ = ["read", "builtin_scene", "BUILTIN_SCENES", "DEMO_MATERIAL"]

_OBJECT_KEYS = {"mesh", "material", "transform", "name"}
_TRANSFORM_KEYS = {"translate", "rotate", "scale"}


def _vec(value: Any, key: str, where: str, n: int = 3) -> list[float]:
    if isinstance(value, (int, float)) and key == "scale":
        return [float(value)] * 3
    if not isinstance(value, list) or len(value) != n or not all(isinstance(x, (int, float)) for x in value):
        raise SpecError(f"{where}transform.{key} must be {n} numbers, got {value!r}")
    if not all(math.isfinite(x) for x in value):
        raise SpecError(f"{where}transform.{key} must be finite, got {value!r}")
    return [float(x) for x in value]


def _material(value: Any, where: str) -> brdf_mod.BRDF | None:
    if value is None:
        return None  # --material must name it (checked after the overrides, formats.load_scene)
    try:
        return brdf_mod.load(value)
    except SpecError as exc:
        raise SpecError(f"{where}{exc}") from None


def _object(entry: dict[str, Any], base: Path, where: str) -> SceneObject:
    unknown = sorted(set(entry) - _OBJECT_KEYS)
    if unknown:
        raise SpecError(f"{where}unknown key {unknown[0]!r} (allowed: {', '.join(sorted(_OBJECT_KEYS))})")
    if "mesh" not in entry:
        raise SpecError(f"{where}missing key 'mesh'")
    spec = entry["mesh"]
    if not isinstance(spec, str):
        raise SpecError(f"{where}mesh must be a path or builtin:NAME")
    mesh = load_mesh(spec if is_builtin(spec) else base / spec)
    brdf = _material(entry.get("material"), where)
    tr = entry.get("transform", {})
    if not isinstance(tr, dict):
        raise SpecError(f"{where}transform must be a table")
    unknown = sorted(set(tr) - _TRANSFORM_KEYS)
    if unknown:
        raise SpecError(f"{where}transform: unknown key {unknown[0]!r} (allowed: translate, rotate, scale)")
    if tr:
        scale = _vec(tr.get("scale", 1.0), "scale", where)
        if any(abs(x) < 1e-12 for x in scale):
            raise SpecError(f"{where}transform.scale must be non-zero")
        m = transform_matrix(_vec(tr.get("translate", [0, 0, 0]), "translate", where),
                             _vec(tr.get("rotate", [0, 0, 0]), "rotate", where), scale)
        mesh = mesh.transformed(m)
    name = str(entry.get("name", Path(spec).stem if not is_builtin(spec) else parse_builtin(spec)[0]))
    return SceneObject(name, mesh, brdf)


#: The demo's knot: a glossy plastic (α = 0.1) whose highlights and sharp reflection the default lobe glossy mode
#: keeps (docs/glossy.md).
DEMO_MATERIAL = "plastic:alpha=0.1,diffuse_reflectance=[0.4,0.14,0.045]"


def _demo_scene(params: dict[str, str]) -> list[dict[str, Any]]:
    p = take_params(params, {"vertices": 36000, "floor": 14400}, "builtin:demo: ")
    return [
        {"mesh": f"builtin:torus_knot?vertices={int(float(p['vertices']))}", "name": "knot",
         "material": DEMO_MATERIAL,
         "transform": {"translate": [0.0, 0.75, 0.0]}},
        {"mesh": f"builtin:ground?vertices={int(float(p['floor']))}&size=5", "name": "floor",
         "material": "diffuse:reflectance=0.6"},
    ]


#: Built-in scenes (name -> builder of object entries, description).
BUILTIN_SCENES = {"demo": (_demo_scene, "a glossy plastic torus knot above a diffuse floor that catches its shadows")}


def builtin_scene(text: str) -> Scene:
    """A ``builtin:NAME?key=value`` scene of :data:`BUILTIN_SCENES`."""
    name, params = parse_builtin(text)
    entries = BUILTIN_SCENES[name][0](params)
    objs = [_object(e, Path("."), f"{text}: object {i}: ") for i, e in enumerate(entries)]
    return Scene(objs, source=text, notes=[n for o in objs for n in o.mesh.notes])


_ENV_KEYS = {"file", "scale", "rotate"}
_VIEW_KEYS = {"name", "origin", "target", "up", "fov", "size"}


def _table(value: Any, keys: set[str], what: str) -> dict[str, Any]:
    """``value`` as a TOML table with only ``keys``, else a SpecError naming ``what``."""
    if not isinstance(value, dict):
        raise SpecError(f"{what} must be a table")
    unknown = sorted(set(value) - keys)
    if unknown:
        raise SpecError(f"{what}: unknown key {unknown[0]!r} (allowed: {', '.join(sorted(keys))})")
    return value


def _environment(value: Any, base: Path, where: str) -> SceneEnvironment:
    value = _table(value, _ENV_KEYS, f"{where}environment")
    spec = value.get("file")
    if not isinstance(spec, str):
        raise SpecError(f"{where}environment needs file = \"IMAGE\" or \"builtin:NAME\"")
    if not is_builtin(spec):
        path = base / spec
        if not path.exists():
            raise InputError(f"{where}environment: no such file {path}")
        spec = str(path.resolve())
    scale = value.get("scale", 1.0)
    if not isinstance(scale, (int, float)) or not math.isfinite(scale) or scale < 0:
        raise SpecError(f"{where}environment.scale must be a number >= 0, got {scale!r}")
    rot = transform_matrix(rotate=_vec(value.get("rotate", [0, 0, 0]), "rotate", f"{where}environment."))[:3, :3]
    return SceneEnvironment(spec, float(scale), rot)


def _view(value: Any, i: int, where: str) -> View:
    value = _table(value, _VIEW_KEYS, f"{where}views[{i}]")
    for key in ("origin", "target"):
        if key not in value:
            raise SpecError(f"{where}views[{i}]: missing key {key!r}")
    w = f"{where}views[{i}]."
    size = value.get("size", [640, 480])
    if not (isinstance(size, list) and len(size) == 2 and all(isinstance(x, int) and x >= 1 for x in size)):
        raise SpecError(f"{w}size must be two positive integers [width, height], got {size!r}")
    fov = value.get("fov", 40.0)
    if not isinstance(fov, (int, float)):
        raise SpecError(f"{w}fov must be a number of degrees, got {fov!r}")
    return View(str(value.get("name", f"view{i}")), _vec(value["origin"], "origin", w),
                _vec(value["target"], "target", w), _vec(value.get("up", [0, 1, 0]), "up", w), float(fov),
                size[0], size[1])


def read(path: Path) -> Scene:
    """Read an allfreq TOML scene (the format of this module's docstring)."""
    if not path.exists():
        raise InputError(f"{path}: no such scene file")
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not a valid TOML scene ({exc})") from None
    unknown = sorted(set(doc) - {"objects", "environment", "views"})
    if unknown:
        raise SpecError(f"{path}: unknown top-level key {unknown[0]!r} (allowed: objects, environment, views)")
    entries = doc.get("objects")
    if not isinstance(entries, list) or not entries:
        raise SpecError(f"{path}: no [[objects]] in the scene")
    objs = [_object(e, path.parent, f"{path}: object {i}: ") for i, e in enumerate(entries)]
    env = _environment(doc["environment"], path.parent, f"{path}: ") if "environment" in doc else None
    views = doc.get("views", [])
    if not isinstance(views, list):
        raise SpecError(f"{path}: views must be an array of tables ([[views]])")
    return Scene(objs, source=str(path), notes=[n for o in objs for n in o.mesh.notes], environment=env,
                 views=[_view(v, i, f"{path}: ") for i, v in enumerate(views)])
