"""Scenes: objects with meshes, materials and transforms; every object shadows every other.

A scene file is TOML::

    [[objects]]
    mesh = "blob.ply"                     # relative to the scene file, or builtin:NAME?key=value
    material = { type = "roughconductor", alpha = 0.35 }   # a dict, or a "type:key=value" string
    transform = { translate = [0, 0.5, 0], rotate = [0, 30, 0], scale = 1.0 }   # optional

``rotate`` is in degrees about X, then Y, then Z (extrinsic, ``R = Rz Ry Rx``); ``scale`` is a number or three.
The transform applies scale, then rotation, then translation. A bare mesh with a material (``--material``) is a
one-object scene. There are also built-in scenes, ``builtin:demo`` among them.
"""

from __future__ import annotations

import hashlib
import math
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import brdf as brdf_mod
from ._spec import is_builtin, parse_builtin, take_params
from .errors import InputError, SpecError
from .mesh import Mesh, load_mesh

__all__ = ["Scene", "SceneObject", "load_scene", "transform_matrix", "BUILTIN_SCENES"]


def transform_matrix(translate=(0.0, 0.0, 0.0), rotate=(0.0, 0.0, 0.0), scale=1.0) -> np.ndarray:
    """4×4 affine matrix ``T · Rz Ry Rx · S`` (rotations in degrees)."""
    rx, ry, rz = (math.radians(float(a)) for a in rotate)
    cx, sx, cy, sy, cz, sz = math.cos(rx), math.sin(rx), math.cos(ry), math.sin(ry), math.cos(rz), math.sin(rz)
    mx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    my = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    mz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    s = np.diag(np.broadcast_to(np.asarray(scale, dtype=np.float64), (3,)))
    m = np.eye(4)
    m[:3, :3] = mz @ my @ mx @ s
    m[:3, 3] = np.asarray(translate, dtype=np.float64)
    return m


@dataclass
class SceneObject:
    """One object: its mesh (in world space), its BRDF, and where its vertices sit in the scene arrays."""

    name: str
    mesh: Mesh
    brdf: brdf_mod.BRDF
    vertex_range: tuple[int, int] = (0, 0)
    face_range: tuple[int, int] = (0, 0)


@dataclass
class Scene:
    """A list of objects with merged geometry for ray casting.

    Attributes
    ----------
    objects : list of SceneObject
    vertices, normals, tangents : (V, 3) float64, all objects concatenated
    faces : (F, 3) int64, indices into the concatenated vertices
    source : str
        Where the scene came from (path or built-in name).
    notes : list of str
        What was repaired while loading.
    """

    objects: list[SceneObject]
    source: str = "scene"
    notes: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        v0 = f0 = 0
        for obj in self.objects:
            obj.vertex_range = (v0, v0 + obj.mesh.n_vertices)
            obj.face_range = (f0, f0 + obj.mesh.n_faces)
            v0 += obj.mesh.n_vertices
            f0 += obj.mesh.n_faces
        self.vertices = np.concatenate([o.mesh.vertices for o in self.objects])
        self.normals = np.concatenate([o.mesh.normals for o in self.objects])
        self.tangents = np.concatenate([o.mesh.tangents for o in self.objects])
        self.faces = np.concatenate([o.mesh.faces + o.vertex_range[0] for o in self.objects])

    @property
    def n_vertices(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def bbox(self) -> tuple[np.ndarray, np.ndarray]:
        return self.vertices.min(axis=0), self.vertices.max(axis=0)

    @property
    def diagonal(self) -> float:
        lo, hi = self.bbox
        return float(np.linalg.norm(hi - lo))

    def content_hash(self) -> str:
        """sha256 over every object's mesh hash, material spec and transform result (vertex bytes)."""
        h = hashlib.sha256()
        for o in self.objects:
            h.update(o.mesh.content_hash.encode())
            h.update(repr(sorted(o.brdf.spec.items())).encode())
            h.update(np.ascontiguousarray(o.mesh.vertices).tobytes())
        return h.hexdigest()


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


def _material(value: Any, where: str) -> brdf_mod.BRDF:
    if value is None:
        raise SpecError(f"{where}no material (add material = {{ type = \"diffuse\" }} or pass --material)")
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


#: The demo's knot: a glossy plastic (α = 0.1) whose highlights the split glossy mode keeps (docs/glossy.md).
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


def load_scene(spec: str | os.PathLike, material: str | dict | None = None) -> Scene:
    """Load a scene: a ``.toml`` file, a ``builtin:`` scene, or a mesh (file or built-in) plus ``material``.

    Raises
    ------
    InputError, SpecError
        With a one-line message naming the object and the key at fault.
    """
    text = str(spec)
    if is_builtin(text):
        name, params = parse_builtin(text)
        if name in BUILTIN_SCENES:
            if material is not None:
                raise SpecError(f"{text} is a whole scene: --material only applies to a single mesh")
            entries = BUILTIN_SCENES[name][0](params)
            objs = [_object(e, Path("."), f"{text}: object {i}: ") for i, e in enumerate(entries)]
            return Scene(objs, source=text, notes=[n for o in objs for n in o.mesh.notes])
        return Scene([_object({"mesh": text, "material": material}, Path("."), "")], source=text)
    path = Path(text)
    if path.suffix.lower() != ".toml":
        if material is None:
            raise SpecError(f"{path}: a bare mesh needs --material SPEC (e.g. --material plastic:alpha=0.3)")
        if not path.exists():
            raise InputError(f"{path}: no such mesh file")
        obj = _object({"mesh": str(path.resolve()), "material": material}, Path("."), "")
        return Scene([obj], source=str(path), notes=list(obj.mesh.notes))
    if not path.exists():
        raise InputError(f"{path}: no such scene file")
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not a valid TOML scene ({exc})") from None
    unknown = sorted(set(doc) - {"objects"})
    if unknown:
        raise SpecError(f"{path}: unknown top-level key {unknown[0]!r} (allowed: objects)")
    entries = doc.get("objects")
    if not isinstance(entries, list) or not entries:
        raise SpecError(f"{path}: no [[objects]] in the scene")
    if material is not None:
        raise SpecError(f"{path}: --material only applies to a bare mesh; a scene file names its materials")
    objs = [_object(e, path.parent, f"{path}: object {i}: ") for i, e in enumerate(entries)]
    return Scene(objs, source=str(path), notes=[n for o in objs for n in o.mesh.notes])
