"""glTF 2.0 (``.gltf``, ``.glb``) and OBJ + MTL scenes, through trimesh.

glTF: one object per mesh primitive under its node (the node transforms applied), with its material mapped
exactly onto the ``pbr`` model (glTF's own ``pbrMetallicRoughness`` BRDF, :class:`allfreq.brdf.MetallicRoughness`):
``baseColorFactor`` → ``base_color``, ``metallicFactor`` → ``metallic``, ``roughnessFactor`` → ``roughness``
(α = roughness²). A base-colour texture scales ``base_color`` by its mean (in linear RGB) and a
metallic-roughness texture its factors by the means of its blue and green channels, with a warning: the
transport keeps no per-texel diffuse part yet. Perspective cameras become named views (``yfov`` and
``aspectRatio`` give the horizontal field of view, the width is 640 pixels). The factors are read from the
file's JSON, since trimesh keeps colours as 8-bit values.

OBJ + MTL: one object per material (trimesh groups the faces by ``usemtl``), named after the material.
``Kd`` alone is ``diffuse``; with ``Ks`` > 0 it is ``blinnphong`` (``exponent = Ns``, ``kd = Kd``,
``ks = Ks``, scaled down together where ``Kd + Ks`` exceeds 1); a ``map_Kd`` texture scales ``Kd`` by its mean.
"""

from __future__ import annotations

import json
import math
import re
import struct
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from .. import brdf as brdf_mod
from ..errors import InputError, SpecError
from ..images import srgb_to_linear
from ..mesh import from_arrays
from ..scene import Scene, SceneObject, View, warn_note

__all__ = ["read", "read_obj", "obj_has_materials", "material_spec", "mtl_spec", "VIEW_WIDTH"]

#: Width in pixels of the views made from glTF cameras (the height follows their aspect ratio).
VIEW_WIDTH = 640
_GLB_MAGIC = 0x46546C67  # b"glTF"
_JSON_CHUNK = 0x4E4F534A  # b"JSON"


def _image_mean(image, srgb: bool) -> np.ndarray:
    """Mean RGB (and alpha-free) of a PIL image, in linear values when ``srgb``."""
    a = np.asarray(image.convert("RGB"), dtype=np.float64) / 255.0
    return (srgb_to_linear(a).astype(np.float64) if srgb else a).reshape(-1, 3).mean(axis=0)


# --------------------------------------------------------------------------------------------- glTF JSON
def _gltf_json(path: Path) -> dict[str, Any]:
    data = path.read_bytes()
    try:
        if path.suffix.lower() == ".glb":
            if len(data) < 20:
                raise ValueError("shorter than a GLB header")
            magic, version, _ = struct.unpack_from("<III", data, 0)
            if magic != _GLB_MAGIC:
                raise ValueError("no glTF magic number")
            if version != 2:
                raise ValueError(f"GLB version {version}, expected 2")
            length, kind = struct.unpack_from("<II", data, 12)
            if kind != _JSON_CHUNK:
                raise ValueError("the first chunk is not JSON")
            doc = json.loads(data[20:20 + length].decode("utf-8"))
        else:
            doc = json.loads(data.decode("utf-8"))
    except (ValueError, UnicodeDecodeError, struct.error) as exc:
        raise InputError(f"{path}: not a valid glTF file ({exc})") from None
    if not isinstance(doc, dict) or not str(doc.get("asset", {}).get("version", "")).startswith("2"):
        raise InputError(f"{path}: not a glTF 2.0 file (asset.version must be 2.x)")
    for kind in ("buffers", "images"):
        for item in doc.get(kind, []):
            uri = item.get("uri") if isinstance(item, dict) else None
            if uri and not uri.startswith("data:") and not (path.parent / uri).exists():
                raise InputError(f"{path}: referenced file {uri} does not exist")
    return doc


def _node_matrix(node: dict[str, Any]) -> np.ndarray:
    if "matrix" in node:
        return np.array(node["matrix"], dtype=np.float64).reshape(4, 4).T  # column-major
    t = np.array(node.get("translation", [0, 0, 0]), dtype=np.float64)
    x, y, z, w = (float(v) for v in node.get("rotation", [0, 0, 0, 1]))
    r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    s = np.array(node.get("scale", [1, 1, 1]), dtype=np.float64)
    m = np.eye(4)
    m[:3, :3] = r * s[None, :]
    m[:3, 3] = t
    return m


def _cameras(doc: dict[str, Any], notes: list[str], where: str) -> list[View]:
    """Views of the perspective cameras on the default scene's nodes (world transforms composed here)."""
    nodes, cams = doc.get("nodes", []), doc.get("cameras", [])
    scenes = doc.get("scenes", [])
    roots = scenes[doc.get("scene", 0)].get("nodes", []) if scenes else range(len(nodes))
    views: list[View] = []
    stack = [(int(i), np.eye(4)) for i in roots]
    seen = set()
    while stack:
        i, parent = stack.pop(0)
        if i in seen or not 0 <= i < len(nodes):
            continue
        seen.add(i)
        node = nodes[i]
        world = parent @ _node_matrix(node)
        stack += [(int(c), world) for c in node.get("children", [])]
        if "camera" not in node:
            continue
        cam = cams[int(node["camera"])] if 0 <= int(node["camera"]) < len(cams) else {}
        name = str(node.get("name") or cam.get("name") or f"camera{len(views)}")
        if cam.get("type") != "perspective":
            warn_note(notes, f"{where}: camera {name!r} is {cam.get('type', 'undefined')}: only perspective cameras "
                         "become views")
            continue
        p = cam.get("perspective", {})
        yfov = float(p.get("yfov", math.radians(40)))
        aspect = float(p.get("aspectRatio", 4.0 / 3.0))
        fov = math.degrees(2 * math.atan(math.tan(yfov / 2) * aspect))
        lin = world[:3, :3]
        views.append(View.from_frame(name, world[:3, 3], -lin[:, 2], lin[:, 1], fov, VIEW_WIDTH,
                                     max(1, round(VIEW_WIDTH / aspect))))
    return views


# --------------------------------------------------------------------------------------------- materials
def material_spec(material, doc: dict[str, Any], notes: list[str], where: str) -> dict[str, Any]:
    """The ``pbr`` spec of a trimesh PBRMaterial, the factors taken from the glTF JSON where it names them."""
    raw: dict[str, Any] = {}
    name = getattr(material, "name", None)
    matches = [m for m in doc.get("materials", []) if name is not None and m.get("name") == name]
    if len(matches) == 1:
        raw = matches[0].get("pbrMetallicRoughness", {})
        base = np.array(raw.get("baseColorFactor", [1, 1, 1, 1]), dtype=np.float64)[:3]
    else:
        f = getattr(material, "baseColorFactor", None)
        base = np.ones(3) if f is None else np.asarray(f, dtype=np.float64)[:3] / 255.0
    metallic = raw.get("metallicFactor", getattr(material, "metallicFactor", None))
    roughness = raw.get("roughnessFactor", getattr(material, "roughnessFactor", None))
    metallic = 1.0 if metallic is None else float(metallic)
    roughness = 1.0 if roughness is None else float(roughness)
    tex = getattr(material, "baseColorTexture", None)
    if tex is not None:
        mean = _image_mean(tex, srgb=True)
        base = base * mean
        warn_note(notes, f"{where}: the base-colour texture is taken as its mean {np.round(mean, 4).tolist()} "
                     "(textures are not supported yet)")
    mr = getattr(material, "metallicRoughnessTexture", None)
    if mr is not None:
        mean = _image_mean(mr, srgb=False)
        metallic, roughness = metallic * mean[2], roughness * mean[1]
        warn_note(notes, f"{where}: the metallic-roughness texture is taken as its mean (metallic {metallic:.3g}, "
                     f"roughness {roughness:.3g})")
    return {"type": "pbr", "base_color": [float(x) for x in np.clip(base, 0, 1)],
            "metallic": float(np.clip(metallic, 0, 1)), "roughness": float(np.clip(roughness, 0, 1))}


def _load_trimesh_scene(path: Path, **kw):
    import trimesh

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return trimesh.load(str(path), force="scene", process=False, **kw)
    except Exception as exc:  # noqa: BLE001 - trimesh raises many types for bad files
        raise InputError(f"{path}: cannot read the scene ({type(exc).__name__}: {' '.join(str(exc).split())})") \
            from None


def _objects(tscene, spec_of, path: Path) -> list[SceneObject]:
    import trimesh

    objects = []
    for node in tscene.graph.nodes_geometry:
        matrix, gname = tscene.graph[node]
        geom = tscene.geometry[gname]
        if not isinstance(geom, trimesh.Trimesh) or len(geom.faces) == 0:
            continue
        where = f"{path}: {node}"
        uv = getattr(geom.visual, "uv", None)
        uvs = np.asarray(uv, dtype=np.float64) if uv is not None and len(uv) == len(geom.vertices) else None
        mesh = from_arrays(np.asarray(geom.vertices), np.asarray(geom.faces), where,
                           normals=np.asarray(geom.vertex_normals), uvs=uvs)
        if not np.allclose(matrix, np.eye(4)):
            mesh = mesh.transformed(np.asarray(matrix, dtype=np.float64))
        spec = spec_of(geom, where)
        try:
            brdf = brdf_mod.load(spec) if spec is not None else None
        except SpecError as exc:
            raise SpecError(f"{where}: {exc}") from None
        objects.append(SceneObject(str(node), mesh, brdf))  # type: ignore[arg-type]
    if not objects:
        raise InputError(f"{path}: no triangle meshes in the scene")
    return objects


def read(path: Path) -> Scene:
    """Read a glTF 2.0 scene (see the module docstring)."""
    path = Path(path)
    doc = _gltf_json(path)
    notes: list[str] = []
    for ext in doc.get("extensionsUsed", []):
        warn_note(notes, f"{path}: extension {ext} is ignored")
    tscene = _load_trimesh_scene(path)

    def spec_of(geom, where):
        material = getattr(geom.visual, "material", None)
        if material is None or type(material).__name__ != "PBRMaterial":
            return {"type": "pbr"}  # the glTF default material: base colour 1, metallic 1, roughness 1
        return material_spec(material, doc, notes, where)

    objects = _objects(tscene, spec_of, path)
    views = _cameras(doc, notes, str(path))
    return Scene(objects, source=str(path), notes=notes + [n for o in objects for n in o.mesh.notes], views=views)


# --------------------------------------------------------------------------------------------- OBJ + MTL
_MTLLIB = re.compile(rb"^\s*mtllib\s+(.+?)\s*$", re.MULTILINE)


def _mtllibs(path: Path) -> list[str]:
    return [m.group(1).decode("utf-8", "replace") for m in _MTLLIB.finditer(path.read_bytes())]


def obj_has_materials(path: Path) -> bool:
    """Whether an OBJ names a material library (``mtllib``): then it is a scene, else a bare mesh."""
    return bool(_mtllibs(Path(path)))


def mtl_spec(entry: dict[str, Any], image, notes: list[str], where: str) -> dict[str, Any]:
    """The allfreq spec of one MTL material (trimesh's parsed ``kd``/``ks``/``ns``), ``image`` its ``map_Kd``."""
    kd = np.broadcast_to(np.asarray(entry.get("kd", [0.8, 0.8, 0.8]), dtype=np.float64), 3).copy()
    ks = np.broadcast_to(np.asarray(entry.get("ks", [0.0, 0.0, 0.0]), dtype=np.float64), 3).copy()
    ns = float(entry.get("ns", 10.0))
    if image is not None:
        mean = _image_mean(image, srgb=True)
        kd *= mean
        warn_note(notes, f"{where}: the map_Kd texture is taken as its mean {np.round(mean, 4).tolist()} "
                     "(textures are not supported yet)")
    kd, ks = np.clip(kd, 0, 1), np.clip(ks, 0, 1)
    if ks.max() <= 0.0:
        return {"type": "diffuse", "reflectance": [float(x) for x in kd]}
    total = float((kd + ks).max())
    if total > 1.0:
        warn_note(notes, f"{where}: Kd + Ks = {total:.3g} reflects more than it receives: both scaled by 1/{total:.3g}")
        kd, ks = kd / total, ks / total
    return {"type": "blinnphong", "exponent": min(max(ns, 0.0), 1e5), "kd": [float(x) for x in kd],
            "ks": [float(x) for x in ks]}


def read_obj(path: Path) -> Scene:
    """Read an OBJ with its MTL materials (see the module docstring)."""
    from trimesh.exchange.obj import parse_mtl

    path = Path(path)
    notes: list[str] = []
    materials: dict[str, dict[str, Any]] = {}
    for lib in _mtllibs(path):
        f = path.parent / lib
        if not f.exists():
            raise InputError(f"{path}: referenced file {lib} does not exist")
        try:
            materials.update(parse_mtl(f.read_text(encoding="utf-8", errors="replace")))
        except Exception as exc:  # noqa: BLE001
            raise InputError(f"{f}: not a valid MTL file ({exc})") from None
    tscene = _load_trimesh_scene(path, group_material=True)

    def spec_of(geom, where):
        material = getattr(geom.visual, "material", None)
        name = getattr(material, "name", None)
        if name not in materials:
            warn_note(notes, f"{where}: no MTL material (give it one with --material)")
            return None
        return mtl_spec(materials[name], getattr(material, "image", None), notes, where)

    objects = _objects(tscene, spec_of, path)
    return Scene(objects, source=str(path), notes=notes + [n for o in objects for n in o.mesh.notes])
