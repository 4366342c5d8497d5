"""glTF 2.0 (``.gltf``, ``.glb``) and OBJ + MTL scenes.

glTF, read here from its JSON and buffers: one object per triangle primitive (modes 4–6) under its node (the node
transforms applied), named after the node (``node_k`` for its primitive ``k`` when it has several), its
``POSITION``, ``NORMAL``, the ``TEXCOORD_n`` set its textures read (0 or 1) and ``COLOR_0``, from accessors with
strides, normalized integers and sparse parts. Its material is mapped exactly onto the ``pbr`` model (glTF's own
``pbrMetallicRoughness`` BRDF, :class:`allfreq.brdf.MetallicRoughness`): ``baseColorFactor`` → ``base_color``,
``metallicFactor`` → ``metallic``, ``roughnessFactor`` → ``roughness`` (α = roughness²). The base-colour and
emissive textures are applied per pixel (:mod:`allfreq.texture`, docs/textures.md), and so are the vertex
colours, which multiply the base colour, the normal map (``normalTexture`` with its ``scale``; tangents from
``TANGENT``, else generated as MikkTSpace does: :mod:`allfreq.normalmap`), the metallic-roughness texture and the
occlusion (on the environment's light, not the sharp lights). Perspective cameras become named views
(``yfov`` and ``aspectRatio`` give the horizontal field of view, the width is 640 pixels). Compressed meshes
(Draco, meshopt) are refused.

OBJ + MTL, through trimesh: one object per material (trimesh groups the faces by ``usemtl``), named after the
material. ``Kd`` alone is ``diffuse``; with ``Ks`` > 0 it is ``blinnphong`` (``exponent = Ns``, ``kd = Kd``,
``ks = Ks``, scaled down together where ``Kd + Ks`` exceeds 1); a ``map_Kd`` texture multiplies ``Kd`` per pixel.
A ``norm`` normal map or a ``bump`` / ``map_Bump`` height (``-bm`` its scale; a ``map_Bump`` that holds normals is
read as a normal map) perturbs the shading frame per pixel as Mitsuba's ``normalmap`` / ``bumpmap`` would.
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

from ..errors import InputError
from ..mesh import from_arrays, tangent_space
from ..scene import Scene, SceneObject, View, load_material, place_textures, warn_note
from ..texture import fold_colour

__all__ = ["read", "read_obj", "obj_has_materials", "material_spec", "mtl_spec", "VIEW_WIDTH"]

#: glTF extensions that are read (the others are named in a note).
READ_EXTENSIONS = ("KHR_texture_transform", "KHR_materials_emissive_strength")
#: Width in pixels of the views made from glTF cameras (the height follows their aspect ratio).
VIEW_WIDTH = 640
_GLB_MAGIC = 0x46546C67  # b"glTF"
_JSON_CHUNK = 0x4E4F534A  # b"JSON"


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


def _glb_bin(path: Path) -> bytes | None:
    """The BIN chunk of a ``.glb`` (None for a ``.gltf`` or a GLB without one)."""
    if path.suffix.lower() != ".glb":
        return None
    data = path.read_bytes()
    offset = 12
    while offset + 8 <= len(data):
        length, kind = struct.unpack_from("<II", data, offset)
        if kind == 0x004E4942:  # b"BIN\0"
            return data[offset + 8:offset + 8 + length]
        offset += 8 + length + (-length % 4)
    return None


# --------------------------------------------------------------------------------------------- textures
#: glTF sampler constants (OpenGL enums).
_GL_NEAREST = (9728, 9984, 9986)
_GL_MIPMAP = (9984, 9985, 9986, 9987)
_GL_WRAP = {10497: "repeat", 33648: "mirror", 33071: "clamp"}


class _Images:
    """The bytes of a glTF file's images: a file beside it, a ``data:`` URI, or a buffer view."""

    def __init__(self, doc: dict[str, Any], path: Path) -> None:
        self.doc, self.path = doc, path
        self._bin = _glb_bin(path)
        self._buffers: dict[int, bytes] = {}

    def buffer(self, i: int) -> bytes:
        """Buffer ``i``'s bytes (read or decoded once, shared by the images and the accessors)."""
        import base64

        if i in self._buffers:
            return self._buffers[i]
        buf = self.doc.get("buffers", [])[i]
        uri = buf.get("uri")
        if uri is None:
            if self._bin is None:
                raise InputError(f"{self.path}: buffer {i} has no data")
            data = self._bin
        elif uri.startswith("data:"):
            data = base64.b64decode(uri.split(",", 1)[1])
        else:
            data = (self.path.parent / uri).read_bytes()
        self._buffers[i] = data
        return data

    def bytes_of(self, index: int) -> tuple[bytes, str]:
        import base64
        from urllib.parse import unquote

        images = self.doc.get("images", [])
        if not 0 <= index < len(images):
            raise InputError(f"{self.path}: image {index} does not exist")
        img = images[index]
        uri = img.get("uri")
        if uri is not None:
            if uri.startswith("data:"):
                return base64.b64decode(uri.split(",", 1)[1]), f"image {index} (data URI)"
            return (self.path.parent / unquote(uri)).read_bytes(), unquote(uri)
        view = self.doc.get("bufferViews", [])[int(img["bufferView"])]
        data = self.buffer(int(view["buffer"]))
        start = int(view.get("byteOffset", 0))
        return data[start:start + int(view["byteLength"])], str(img.get("name") or f"image {index}")


def _texture_transform(info: dict[str, Any]) -> tuple[np.ndarray, int]:
    """``KHR_texture_transform`` of a texture reference as a 3 × 3 matrix (``T · R · S`` of the extension) and
    the texture-coordinate set it reads."""
    ext = info.get("extensions", {}).get("KHR_texture_transform")
    uv_set = int(info.get("texCoord", 0))
    if not ext:
        return np.eye(3), uv_set
    ox, oy = (float(x) for x in ext.get("offset", [0.0, 0.0]))
    r = float(ext.get("rotation", 0.0))
    sx, sy = (float(x) for x in ext.get("scale", [1.0, 1.0]))
    t = np.array([[1.0, 0.0, ox], [0.0, 1.0, oy], [0.0, 0.0, 1.0]])
    rot = np.array([[math.cos(r), math.sin(r), 0.0], [-math.sin(r), math.cos(r), 0.0], [0.0, 0.0, 1.0]])
    return t @ rot @ np.diag([sx, sy, 1.0]), int(ext.get("texCoord", uv_set))


def _gltf_texture(info: dict[str, Any], doc: dict[str, Any], images: _Images, where: str, **kw):
    """The :class:`allfreq.texture.Texture` of a glTF ``textureInfo`` (sampler, transform, texCoord)."""
    from ..images import decode_texels
    from ..texture import Texture

    textures = doc.get("textures", [])
    ti = int(info.get("index", -1))
    if not 0 <= ti < len(textures):
        raise InputError(f"{where}: texture {ti} does not exist")
    tex = textures[ti]
    source = tex.get("source")
    if source is None:
        kinds = ", ".join(tex.get("extensions", {})) or "none"
        raise InputError(f"{where}: texture {ti} has no PNG or JPEG source (extensions: {kinds}; allowed: PNG, "
                         "JPEG)")
    data, name = images.bytes_of(int(source))
    texels, srgb = decode_texels(data, f"{where}: {name}")
    channel = kw.pop("channel", None)
    if kw.pop("red", False):  # one channel of data: the red one (glTF's occlusion)
        channel = 0
    if channel is not None:  # one channel of data (the red one where the image has fewer than asked)
        texels = texels[..., None] if texels.ndim == 2 else texels[..., channel:channel + 1] \
            if texels.shape[2] > channel else texels[..., :1]
    if kw.pop("alpha", False):  # the alpha channel (linear in glTF), opaque where the image has none
        texels = texels[..., 3:4] if texels.ndim == 3 and texels.shape[2] == 4 else np.full(
            texels.shape[:2] + (1,), np.iinfo(texels.dtype).max if texels.dtype.kind == "u" else 1, texels.dtype)
        srgb = False
    samplers = doc.get("samplers", [])
    smp = samplers[int(tex["sampler"])] if "sampler" in tex and 0 <= int(tex["sampler"]) < len(samplers) else {}
    mag, minf = smp.get("magFilter"), smp.get("minFilter")
    transform, uv_set = _texture_transform(info)
    return Texture(texels, srgb=kw.pop("srgb", srgb),
                   wrap=(_GL_WRAP.get(smp.get("wrapS", 10497), "repeat"), _GL_WRAP.get(smp.get("wrapT", 10497),
                                                                                   "repeat")),
                   filter="nearest" if mag in _GL_NEAREST else "bilinear",
                   mipmap=minf is None or minf in _GL_MIPMAP, transform=transform, uv_set=uv_set,
                   source=name, **kw)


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


def _scene_nodes(doc: dict[str, Any]):
    """``(index, node, world matrix)`` of each node under the default scene's roots, parents first, once each."""
    nodes = doc.get("nodes", [])
    scenes = doc.get("scenes", [])
    roots = scenes[doc.get("scene", 0)].get("nodes", []) if scenes else range(len(nodes))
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
        yield i, node, world


def _cameras(doc: dict[str, Any], notes: list[str], where: str) -> list[View]:
    """Views of the perspective cameras on the default scene's nodes (world transforms composed here)."""
    cams = doc.get("cameras", [])
    views: list[View] = []
    for _, node, world in _scene_nodes(doc):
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


# --------------------------------------------------------------------------------------------- geometry
#: Accessor component types (glTF 2.0, 3.6.2.2): numpy dtype and the divisor of a ``normalized`` integer.
_COMPONENTS = {5120: (np.int8, 127.0), 5121: (np.uint8, 255.0), 5122: (np.int16, 32767.0),
               5123: (np.uint16, 65535.0), 5125: (np.uint32, 4294967295.0), 5126: (np.float32, 1.0)}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
#: Mesh-compression extensions whose buffers this reader cannot decode (named in the error).
_COMPRESSED = ("KHR_draco_mesh_compression", "EXT_meshopt_compression", "KHR_mesh_quantization")


class _Accessors:
    """Typed arrays of a glTF file's accessors (buffer views with strides, normalized integers, sparse parts)."""

    def __init__(self, doc: dict[str, Any], buffers: _Images, where: str) -> None:
        self.doc, self.buffers, self.where = doc, buffers, where

    def _view(self, index: int, dtype, width: int, count: int, offset: int) -> np.ndarray:
        views = self.doc.get("bufferViews", [])
        if not 0 <= index < len(views):
            raise InputError(f"{self.where}: buffer view {index} does not exist")
        view = views[index]
        data = self.buffers.buffer(int(view["buffer"]))
        start = int(view.get("byteOffset", 0)) + offset
        item = np.dtype(dtype).itemsize * width
        stride = int(view.get("byteStride", 0)) or item
        end = start + stride * (count - 1) + item if count else start
        if end > len(data) or end > int(view.get("byteOffset", 0)) + int(view["byteLength"]):
            raise InputError(f"{self.where}: buffer view {index} is shorter than its accessor")
        raw = np.frombuffer(data, dtype=np.uint8, count=end - start, offset=start)
        rows = np.lib.stride_tricks.as_strided(raw, shape=(count, item), strides=(stride, 1)) if count else \
            raw.reshape(0, item)
        return np.ascontiguousarray(rows).view(dtype).reshape(count, width)

    def read(self, index: int, what: str) -> np.ndarray:
        """The accessor ``index`` as ``(count, width)`` float64 (normalized integers mapped to [0, 1] / [-1, 1])
        or, for unnormalized integers, int64."""
        accessors = self.doc.get("accessors", [])
        if not 0 <= index < len(accessors):
            raise InputError(f"{self.where}: the {what} accessor {index} does not exist")
        acc = accessors[index]
        ctype, kind = acc.get("componentType"), acc.get("type")
        if ctype not in _COMPONENTS or kind not in _WIDTH:
            raise InputError(f"{self.where}: the {what} accessor {index} has an unknown type "
                             f"({ctype}, {kind})")
        dtype, norm = _COMPONENTS[ctype]
        width, count = _WIDTH[kind], int(acc.get("count", 0))
        if "bufferView" in acc:
            out = self._view(int(acc["bufferView"]), dtype, width, count, int(acc.get("byteOffset", 0)))
        else:
            out = np.zeros((count, width), dtype=dtype)
        sparse = acc.get("sparse")
        if sparse:
            n = int(sparse["count"])
            ind, val = sparse["indices"], sparse["values"]
            idx = self._view(int(ind["bufferView"]), _COMPONENTS[ind["componentType"]][0], 1, n,
                             int(ind.get("byteOffset", 0)))[:, 0]
            out = out.copy()
            out[idx] = self._view(int(val["bufferView"]), dtype, width, n, int(val.get("byteOffset", 0)))
        if ctype == 5126:
            return out.astype(np.float64)
        if acc.get("normalized"):
            return np.maximum(out.astype(np.float64) / norm, -1.0)
        return out.astype(np.int64)


#: glTF primitive modes that are triangles (4 list, 5 strip, 6 fan); the others (points, lines) have no surface.
_TRIANGLES, _STRIP, _FAN = 4, 5, 6


def _triangles(mode: int, idx: np.ndarray) -> np.ndarray:
    """``(F, 3)`` triangles of a primitive's index list in ``mode`` (the strip's winding alternates)."""
    if mode == _TRIANGLES:
        return idx[: len(idx) // 3 * 3].reshape(-1, 3)
    k = np.arange(max(len(idx) - 2, 0))
    if mode == _STRIP:
        even = k % 2 == 0
        return np.stack([idx[k], np.where(even, idx[k + 1], idx[k + 2]), np.where(even, idx[k + 2], idx[k + 1])],
                        axis=1)
    return np.stack([np.full_like(k, idx[0]), idx[k + 1], idx[k + 2]], axis=1)


def _uv_sets_wanted(material: dict[str, Any]) -> int:
    """The texture-coordinate set the material's base-colour texture reads (its emission texture's otherwise)."""
    for info in (material.get("pbrMetallicRoughness", {}).get("baseColorTexture"), material.get("emissiveTexture")):
        if info:
            return _texture_transform(info)[1]
    return 0


def _primitives(doc: dict[str, Any], accessors: _Accessors, notes: list[str], where: str):
    """Each triangle primitive of the default scene's nodes: ``(name, world matrix, attributes, faces, material
    JSON)``, the attributes ``POSITION``, ``NORMAL``, ``TEXCOORD`` (the set its textures read), ``COLOR_0`` and
    ``TANGENT`` where present."""
    meshes, materials = doc.get("meshes", []), doc.get("materials", [])
    names: set[str] = set()
    for i, node, world in _scene_nodes(doc):
        if "mesh" not in node:
            continue
        mi = int(node["mesh"])
        if not 0 <= mi < len(meshes):
            raise InputError(f"{where}: node {i} names mesh {mi}, which does not exist")
        mesh = meshes[mi]
        prims = mesh.get("primitives", [])
        base = str(node.get("name") or mesh.get("name") or f"node{i}")
        for k, prim in enumerate(prims):
            name = base if len(prims) == 1 else f"{base}_{k}"
            while name in names:
                name += "_"
            names.add(name)
            mode = int(prim.get("mode", _TRIANGLES))
            if mode not in (_TRIANGLES, _STRIP, _FAN):
                warn_note(notes, f"{where}: {name}: a primitive of mode {mode} (points or lines) is skipped")
                continue
            attrs = prim.get("attributes", {})
            if "POSITION" not in attrs:
                raise InputError(f"{where}: {name}: a primitive without POSITION")
            out = {"POSITION": accessors.read(int(attrs["POSITION"]), "POSITION")[:, :3]}
            material = materials[int(prim["material"])] if 0 <= int(prim.get("material", -1)) < len(materials) \
                else None
            uv_set = _uv_sets_wanted(material or {})
            for key, as_key in (("NORMAL", "NORMAL"), (f"TEXCOORD_{uv_set}", "TEXCOORD"), ("COLOR_0", "COLOR_0"),
                                ("TANGENT", "TANGENT")):
                if key in attrs:
                    out[as_key] = accessors.read(int(attrs[key]), key).astype(np.float64)
            if uv_set and f"TEXCOORD_{uv_set}" not in attrs:
                warn_note(notes, f"{where}: {name}: its textures read TEXCOORD_{uv_set}, which it does not have")
            n = out["POSITION"].shape[0]
            idx = accessors.read(int(prim["indices"]), "indices")[:, 0] if "indices" in prim else np.arange(n)
            yield name, world, out, _triangles(mode, np.asarray(idx, dtype=np.int64)), material


# --------------------------------------------------------------------------------------------- materials
def material_spec(js: dict[str, Any] | None, doc: dict[str, Any], notes: list[str], where: str,
                  images: _Images | None = None) -> tuple[dict[str, Any], list]:
    """The ``pbr`` spec of a glTF material (its JSON; None for the default material) and its textures (base
    colour, emission, opacity: :mod:`allfreq.texture`).

    The base-colour texture is applied per pixel through the material's colour parts (docs/textures.md). With
    ``alphaMode`` MASK the base colour's alpha (× ``baseColorFactor``'s) cuts the surface out where it is below
    ``alphaCutoff`` (an ``opacity`` texture scaled so that the cut-outs' threshold of ½ is the cutoff:
    :mod:`allfreq.visibility.cutout`); BLEND is read as MASK at 0.5, with a note. A normal map (its ``scale`` in
    the texture's factor, ``(s, s, 1)``) perturbs the shading frame per pixel (:mod:`allfreq.normalmap`); an
    occlusion map (its red channel, ``strength`` the factor) darkens the transport's light
    (:func:`allfreq.texture.occlusion`); a metallic-roughness texture gives the metallic (its blue channel) and
    the roughness (green) per pixel, times their factors (:meth:`allfreq.brdf.microfacet.MetallicRoughness.
    textured_parts`), the material holding their means.
    """
    from ..texture import Texture

    if js is None:
        return {"type": "pbr"}, []  # the glTF default material: base colour 1, metallic 1, roughness 1
    textures: list = []
    raw = js.get("pbrMetallicRoughness", {})
    base = np.array(raw.get("baseColorFactor", [1, 1, 1, 1]), dtype=np.float64)[:3]
    metallic = float(raw.get("metallicFactor", 1.0))
    roughness = float(raw.get("roughnessFactor", 1.0))
    if images is not None and "baseColorTexture" in raw:
        tex = _gltf_texture(raw["baseColorTexture"], doc, images, where, factor=base, mode="ratio")
        textures.append(tex)
        base = tex.mean()
    if images is not None and "metallicRoughnessTexture" in raw:  # blue: metallic, green: roughness (linear)
        info = raw["metallicRoughnessTexture"]
        met = _gltf_texture(info, doc, images, f"{where}: metallic-roughness", srgb=False, channel=2,
                            factor=metallic, role="metallic")
        rough = _gltf_texture(info, doc, images, f"{where}: metallic-roughness", srgb=False, channel=1,
                              factor=roughness, role="roughness")
        textures += [met, rough]
        metallic, roughness = float(met.mean()[0]), float(rough.mean()[0])  # the material's own: their means
    if images is not None and "normalTexture" in js:
        info = js["normalTexture"]
        s = float(info.get("scale", 1.0))
        nmap = _gltf_texture(info, doc, images, f"{where}: normal map", srgb=False, factor=[s, s, 1.0],
                             role="normal", convention="gltf")
        if nmap.channels < 3:
            raise InputError(f"{where}: normal map {nmap.source} has {nmap.channels} channel(s) (a tangent-space "
                             "normal map needs three: x, y, z)")
        textures.append(nmap)
    if images is not None and "occlusionTexture" in js:  # its red channel, linear; strength in the factor
        info = js["occlusionTexture"]
        occ = _gltf_texture(info, doc, images, f"{where}: occlusion", srgb=False, red=True,
                            factor=float(info.get("strength", 1.0)), role="occlusion")
        if not 0.0 <= occ.factor[0] <= 1.0:
            raise InputError(f"{where}: occlusionTexture strength {occ.factor[0]:g} is out of range (0 to 1)")
        textures.append(occ)
    alpha_mode = str(js.get("alphaMode", "OPAQUE")).upper()
    if alpha_mode in ("MASK", "BLEND") and images is not None:
        cutoff = float(js.get("alphaCutoff", 0.5)) if alpha_mode == "MASK" else 0.5
        if alpha_mode == "BLEND":
            warn_note(notes, f"{where}: alphaMode BLEND is read as MASK at alpha 0.5 (a cut-out: allfreq's surfaces "
                             "are opaque or cut out)")
        if not 0.0 < cutoff <= 1.0:
            raise InputError(f"{where}: alphaCutoff {cutoff:g} is out of range (allowed: above 0, at most 1)")
        factor = float(raw.get("baseColorFactor", [1, 1, 1, 1])[3]) * 0.5 / cutoff  # the threshold ½ at the cutoff
        if "baseColorTexture" in raw:
            cut = _gltf_texture(raw["baseColorTexture"], doc, images, f"{where}: alpha", alpha=True,
                                factor=factor, role="opacity")
        else:
            cut = Texture(np.ones((1, 1, 3), np.float32), srgb=False, factor=factor, role="opacity",
                          source="baseColorFactor alpha")
        cut.source = f"{cut.source} (alpha, cutoff {cutoff:g})"
        textures.append(cut)
    elif alpha_mode != "OPAQUE":
        warn_note(notes, f"{where}: alphaMode {js['alphaMode']} is ignored (the surface is opaque)")
    emissive = np.array(js.get("emissiveFactor", [0, 0, 0]), dtype=np.float64)[:3]
    strength = float(js.get("extensions", {}).get("KHR_materials_emissive_strength", {})
                     .get("emissiveStrength", 1.0))
    if np.any(emissive > 0) and images is not None:
        if "emissiveTexture" in js:
            textures.append(_gltf_texture(js["emissiveTexture"], doc, images, f"{where}: emission",
                                          factor=emissive * strength, role="emission"))
        else:
            textures.append(Texture(np.ones((1, 1, 3), np.float32), srgb=False, factor=emissive * strength,
                                    role="emission", source="emissiveFactor"))
    spec = {"type": "pbr", "base_color": [float(x) for x in np.clip(base, 0, 1)],
            "metallic": float(np.clip(metallic, 0, 1)), "roughness": float(np.clip(roughness, 0, 1))}
    return spec, textures


def vertex_colour_factors(colors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(mean (3,), factors (V, 3))`` of vertex colours ``(V, 3)`` (linear RGB, glTF ``COLOR_0``): the material is
    precomputed at its colour times the mean, and each vertex carries ``colour / mean`` (1 in a channel whose
    mean is below :data:`allfreq.texture.RATIO_FLOOR`), interpolated per pixel (docs/textures.md)."""
    from ..texture import RATIO_FLOOR

    c = np.clip(np.asarray(colors, dtype=np.float64)[:, :3], 0.0, None)
    mean = c.mean(axis=0)
    live = mean > RATIO_FLOOR
    return mean, np.where(live, c / np.maximum(mean, RATIO_FLOOR), 1.0)


def _gltf_objects(doc: dict[str, Any], path: Path, images: _Images, notes: list[str]) -> list[SceneObject]:
    """One object per triangle primitive (:func:`_primitives`), its material read from the JSON by index."""
    from ..texture import first

    objects = []
    accessors = _Accessors(doc, images, str(path))
    for name, world, attrs, faces, material in _primitives(doc, accessors, notes, str(path)):
        where = f"{path}: {name}"
        uv_set = _uv_sets_wanted(material or {})
        colors = attrs.get("COLOR_0")
        mean, factors = (None, None) if colors is None or np.allclose(colors[:, :3], 1.0) else \
            vertex_colour_factors(colors)
        spec, textures = material_spec(material, doc, notes, where, images)
        tangents = hand = None
        mapped = first(textures, "normal") is not None and attrs.get("TEXCOORD") is not None
        if mapped and attrs.get("TANGENT") is not None and attrs["TANGENT"].shape[1] == 4:
            tangents, hand = attrs["TANGENT"][:, :3], attrs["TANGENT"][:, 3]  # the file's own tangent frame
        mesh = from_arrays(attrs["POSITION"], faces, where, normals=attrs.get("NORMAL"), uvs=attrs.get("TEXCOORD"),
                           colors=factors, tangents=tangents, handedness=hand)
        if mapped and hand is None:  # no TANGENT: MikkTSpace's rule, as glTF asks
            mesh.tangents, mesh.handedness = tangent_space(mesh.vertices, mesh.faces, mesh.normals, mesh.uvs)
        if not np.allclose(world, np.eye(4)):
            mesh = mesh.transformed(world)
        for tex in textures:
            if tex.uv_set != uv_set:
                warn_note(notes, f"{where}: the {tex.role.replace('_', ' ')} texture ({tex.source}) reads "
                                 f"TEXCOORD_{tex.uv_set}: TEXCOORD_{uv_set} (the base colour's) is used")
            tex.uv_set = 0  # the mesh holds the set the textures read
        kept, spec = place_textures(textures, spec, mesh, notes, where)
        if mean is not None:  # COLOR_0 multiplies the base colour: its mean in the material, the rest per pixel
            spec = fold_colour(spec, mean)
            base = first(kept, "base_color")
            if base is not None:  # the texture's mean stays the material's colour
                base.set_factor(np.asarray(base.factor, dtype=np.float64) * mean)
        objects.append(SceneObject(name, mesh, load_material(spec, where), textures=kept))
    if not objects:
        raise InputError(f"{path}: no triangle meshes in the scene")
    return objects


def _load_trimesh_scene(path: Path, **kw):
    import trimesh

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return trimesh.load(str(path), force="scene", process=False, **kw)
    except Exception as exc:  # noqa: BLE001 - trimesh raises many types for bad files
        raise InputError(f"{path}: cannot read the scene ({type(exc).__name__}: {' '.join(str(exc).split())})") \
            from None


def _objects(tscene, spec_of, path: Path, notes: list[str]) -> list[SceneObject]:
    import trimesh

    objects = []
    for node in tscene.graph.nodes_geometry:
        matrix, gname = tscene.graph[node]
        geom = tscene.geometry[gname]
        if not isinstance(geom, trimesh.Trimesh) or len(geom.faces) == 0:
            continue
        where = f"{path}: {node}"
        uv = getattr(geom.visual, "uv", None)
        uvs = None
        if uv is not None and len(uv) == len(geom.vertices):
            # trimesh turns both glTF's and OBJ's texture coordinates to a lower-left origin: back to the image's
            # top-left origin of conventions.md ("Texture coordinates")
            uvs = np.asarray(uv, dtype=np.float64) * [1.0, -1.0] + [0.0, 1.0]
        mesh = from_arrays(np.asarray(geom.vertices), np.asarray(geom.faces), where,
                           normals=np.asarray(geom.vertex_normals), uvs=uvs)
        if not np.allclose(matrix, np.eye(4)):
            mesh = mesh.transformed(np.asarray(matrix, dtype=np.float64))
        spec, textures = spec_of(geom, where)
        kept, spec = place_textures(textures, spec, mesh, notes, where)
        colors = getattr(geom.visual, "vertex_attributes", {}).get("color") if hasattr(geom.visual, "uv") else None
        if colors is None:
            colors = getattr(geom.visual, "vertex_colors", None) if getattr(geom.visual, "kind", "") == "vertex" \
                else None
        if colors is not None and len(colors) == len(geom.vertices) and spec is not None:
            c = np.asarray(colors, dtype=np.float64)[:, :3]
            c = c / 255.0 if np.asarray(colors).dtype == np.uint8 else c
            if not np.allclose(c, 1.0):
                mean = c.mean(axis=0)
                warn_note(notes, f"{where}: the vertex colours (COLOR_0) are taken as their mean "
                                 f"{np.round(mean, 4).tolist()}")
                spec = fold_colour(spec, mean)
        objects.append(SceneObject(str(node), mesh, load_material(spec, where), textures=kept))  # type: ignore[arg-type]
    if not objects:
        raise InputError(f"{path}: no triangle meshes in the scene")
    return objects


def read(path: Path) -> Scene:
    """Read a glTF 2.0 scene (see the module docstring)."""
    path = Path(path)
    doc = _gltf_json(path)
    notes: list[str] = []
    for ext in doc.get("extensionsRequired", []):
        if ext in _COMPRESSED:
            raise InputError(f"{path}: the meshes are compressed with {ext}, which is not read (write the file "
                             "without mesh compression, e.g. gltf-transform copy)")
    for ext in doc.get("extensionsUsed", []):
        if ext not in READ_EXTENSIONS:
            warn_note(notes, f"{path}: extension {ext} is ignored")
    images = _Images(doc, path)
    try:
        objects = _gltf_objects(doc, path, images, notes)
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise InputError(f"{path}: not a valid glTF file ({type(exc).__name__}: {exc})") from None
    views = _cameras(doc, notes, str(path))
    return Scene(objects, source=str(path), notes=notes + [n for o in objects for n in o.mesh.notes], views=views)


# --------------------------------------------------------------------------------------------- OBJ + MTL
_MTLLIB = re.compile(rb"^\s*mtllib\s+(.+?)\s*$", re.MULTILINE)


def _mtllibs(path: Path) -> list[str]:
    return [m.group(1).decode("utf-8", "replace") for m in _MTLLIB.finditer(path.read_bytes())]


def obj_has_materials(path: Path) -> bool:
    """Whether an OBJ names a material library (``mtllib``): then it is a scene, else a bare mesh."""
    return bool(_mtllibs(Path(path)))


def mtl_spec(entry: dict[str, Any], texture, notes: list[str], where: str) -> tuple[dict[str, Any], list]:
    """The allfreq spec of one MTL material (trimesh's parsed ``kd``/``ks``/``ns``) and its textures: ``texture``
    is its ``map_Kd`` (:class:`allfreq.texture.Texture`, multiplied by ``Kd`` as MTL says), or None."""
    kd = np.broadcast_to(np.asarray(entry.get("kd", [0.8, 0.8, 0.8]), dtype=np.float64), 3).copy()
    ks = np.broadcast_to(np.asarray(entry.get("ks", [0.0, 0.0, 0.0]), dtype=np.float64), 3).copy()
    ns = float(entry.get("ns", 10.0))
    textures = []
    if texture is not None:
        texture.set_factor(kd)
        textures.append(texture)
    kd, ks = np.clip(kd, 0, 1), np.clip(ks, 0, 1)
    if ks.max() <= 0.0:
        if texture is not None:  # Lambertian: exact with a white transport, the texel × Kd per pixel
            texture.mode = "scale"
            return {"type": "diffuse", "reflectance": 1.0}, textures
        return {"type": "diffuse", "reflectance": [float(x) for x in kd]}, textures
    if texture is not None:
        texture.mode = "ratio"
        kd = np.clip(texture.mean(), 0, 1)
    total = float((kd + ks).max())
    if total > 1.0:
        warn_note(notes, f"{where}: Kd + Ks = {total:.3g} reflects more than it receives: both scaled by 1/{total:.3g}")
        kd, ks = kd / total, ks / total
    return {"type": "blinnphong", "exponent": min(max(ns, 0.0), 1e5), "kd": [float(x) for x in kd],
            "ks": [float(x) for x in ks]}, textures


_MAP = re.compile(r"^\s*(map_Kd|map_Bump|bump|norm)\s+(.+?)\s*$", re.IGNORECASE)
_NEWMTL = re.compile(r"^\s*newmtl\s+(.+?)\s*$")
#: ``map_Kd`` options and how many values each takes at most (the Wavefront MTL specification).
_MAP_OPTIONS = {"-o": 3, "-s": 3, "-t": 3, "-mm": 2, "-clamp": 1, "-blendu": 1, "-blendv": 1, "-bm": 1,
                "-boost": 1, "-texres": 1, "-cc": 1, "-imfchan": 1}


def _mtl_maps(text: str) -> dict[str, dict[str, tuple[str, dict[str, list[str]]]]]:
    """Each MTL material's maps, ``{material: {"map_kd" | "bump" | "norm": (file name, options)}}`` (``map_Bump``
    read as ``bump``)."""
    out: dict[str, dict[str, tuple[str, dict[str, list[str]]]]] = {}
    current = None
    for line in text.splitlines():
        m = _NEWMTL.match(line)
        if m:
            current = m.group(1)
            continue
        m = _MAP.match(line)
        if m and current is not None:
            key = {"map_kd": "map_kd", "map_bump": "bump", "bump": "bump", "norm": "norm"}[m.group(1).lower()]
            words, opts, i = m.group(2).split(), {}, 0
            while i < len(words) and words[i] in _MAP_OPTIONS:
                n = _MAP_OPTIONS[words[i]]
                vals = []
                j = i + 1
                while j < len(words) - 1 and len(vals) < n and (n == 1 or _is_number(words[j])):
                    vals.append(words[j])
                    j += 1
                opts[words[i]] = vals
                i = j
            out.setdefault(current, {})[key] = (" ".join(words[i:]), opts)
    return out


def _is_number(w: str) -> bool:
    try:
        float(w)
    except ValueError:
        return False
    return True


def _obj_texture(folder: Path, name: str, opts: dict[str, list[str]], where: str, srgb: bool = True):
    """The Texture of a ``map_Kd`` (``-o`` / ``-s`` as its transform, ``-clamp on`` as clamped wrapping), in the
    top-left-origin coordinates of conventions.md (the OBJ's ``vt`` have their origin at the bottom left);
    ``srgb=False``: data (a normal or bump map), its 8- and 16-bit texels linear."""
    from ..images import read_texels
    from ..texture import Texture

    f = folder / name.replace("\\", "/")
    if not f.exists():
        raise InputError(f"{where}: referenced file {name} does not exist")
    texels, decoded_srgb = read_texels(f)
    o = [float(x) for x in opts.get("-o", [])] + [0.0, 0.0]
    sc = [float(x) for x in opts.get("-s", [])] + [1.0, 1.0]
    sc = sc[:2] if len(opts.get("-s", [])) >= 2 else [sc[0], sc[0]] if opts.get("-s") else [1.0, 1.0]
    # in the OBJ's own (s, t) = (u, 1 - v): s' = sx s + ox, t' = sy t + oy; turned to (u, v) of conventions.md
    transform = np.array([[sc[0], 0.0, o[0]], [0.0, sc[1], 1.0 - sc[1] - o[1]], [0.0, 0.0, 1.0]])
    wrap = "clamp" if opts.get("-clamp", ["off"])[0].lower() == "on" else "repeat"
    return Texture(texels, srgb=srgb and bool(decoded_srgb), wrap=(wrap, wrap), transform=transform, source=f.name)


def _looks_like_normals(tex) -> bool:
    """Whether a ``bump`` map's texels are a tangent-space normal map (three channels, ``2 c − 1`` of unit
    length within :data:`NORMAL_MAP_TOLERANCE` on average, pointing up: mean ``z`` above 0.5), as Blender and
    others write a normal map under ``map_Bump``."""
    if tex.channels < 3:
        return False
    v = 2.0 * tex.linear().reshape(-1, 3).astype(np.float64) - 1.0
    unit = float(np.mean(np.abs(np.linalg.norm(v, axis=1) - 1.0))) < NORMAL_MAP_TOLERANCE
    return unit and float(v[:, 2].mean()) > 0.5


#: A ``map_Bump`` whose texels decode to unit vectors within this (mean) is read as a normal map.
NORMAL_MAP_TOLERANCE = 0.1


def _obj_relief(own: dict, notes: list[str], where: str):
    """A material's normal map (``norm``) or bump map (``bump`` / ``map_Bump``, its ``-bm`` the height's scale;
    one that holds normals is read as a normal map, with a note), in Mitsuba's convention
    (:mod:`allfreq.normalmap`: as Mitsuba renders the OBJ wrapped in its ``normalmap`` / ``bumpmap``); None
    without one."""
    if "norm" not in own and "bump" not in own:
        return None
    key = "norm" if "norm" in own else "bump"
    if "norm" in own and "bump" in own:
        warn_note(notes, f"{where}: the bump map is ignored (its normal map, norm, is applied; one per object)")
    folder, name, opts = own[key]
    tex = _obj_texture(folder, name, opts, f"{where}: {'norm' if key == 'norm' else 'map_Bump'}", srgb=False)
    scale = float(opts.get("-bm", ["1"])[0]) if opts.get("-bm") else 1.0
    if key == "bump" and _looks_like_normals(tex):
        warn_note(notes, f"{where}: map_Bump {tex.source} holds a tangent-space normal map (its texels are unit "
                         "vectors): read as a normal map")
        key = "norm"
    if key == "norm":
        if tex.channels < 3:
            raise InputError(f"{where}: normal map {tex.source} has {tex.channels} channel(s) (a tangent-space "
                             "normal map needs three: x, y, z)")
        tex.role, tex.convention = "normal", "mitsuba"
        tex.set_factor([scale, scale, 1.0])
    else:
        tex.role, tex.convention = "bump", "mitsuba"
        tex.set_factor(scale)
    return tex


def read_obj(path: Path) -> Scene:
    """Read an OBJ with its MTL materials (see the module docstring)."""
    from trimesh.exchange.obj import parse_mtl

    path = Path(path)
    notes: list[str] = []
    materials: dict[str, dict[str, Any]] = {}
    maps: dict[str, tuple[Path, str, dict]] = {}
    for lib in _mtllibs(path):
        f = path.parent / lib
        if not f.exists():
            raise InputError(f"{path}: referenced file {lib} does not exist")
        text = f.read_text(encoding="utf-8", errors="replace")
        try:
            materials.update(parse_mtl(text))
        except Exception as exc:  # noqa: BLE001
            raise InputError(f"{f}: not a valid MTL file ({exc})") from None
        for k, entry in _mtl_maps(text).items():
            maps[k] = {key: (f.parent, name, opts) for key, (name, opts) in entry.items()}
    tscene = _load_trimesh_scene(path, group_material=True)

    def spec_of(geom, where):
        material = getattr(geom.visual, "material", None)
        name = getattr(material, "name", None)
        if name not in materials:
            warn_note(notes, f"{where}: no MTL material (give it one with --material)")
            return None, []
        own = maps.get(name, {})
        tex = _obj_texture(*own["map_kd"], f"{where}: map_Kd") if "map_kd" in own else None
        spec, textures = mtl_spec(materials[name], tex, notes, where)
        relief = _obj_relief(own, notes, where)
        return spec, textures + ([relief] if relief is not None else [])

    objects = _objects(tscene, spec_of, path, notes)
    return Scene(objects, source=str(path), notes=notes + [n for o in objects for n in o.mesh.notes])
