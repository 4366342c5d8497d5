"""Scenes: objects with meshes, materials and transforms (every object shadows every other), the scene's own
environment and its named views.

The readers of scene files (allfreq TOML, Mitsuba 3 XML, glTF 2.0, OBJ + MTL) live in :mod:`allfreq.formats`;
each returns a :class:`Scene`.
"""

from __future__ import annotations

import hashlib
import math
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import brdf as brdf_mod
from .errors import SpecError
from .mesh import Mesh


class SceneWarning(UserWarning):
    """Something in a scene file was approximated or ignored (a texture by its mean, a light, ...)."""


def warn_note(notes: list[str], text: str) -> None:
    """Record what a scene reader approximated in ``notes`` (kept in the .prt) and warn with it."""
    notes.append(text)
    warnings.warn(text, SceneWarning, stacklevel=3)

__all__ = ["Scene", "SceneObject", "SceneEnvironment", "View", "transform_matrix", "SceneWarning", "warn_note",
           "keep_texture", "place_textures", "load_material"]


def place_textures(textures: list, spec: dict[str, Any] | None, mesh: Mesh, notes: list[str],
                   where: str) -> tuple[list, dict[str, Any] | None]:
    """``(the textures kept, the material)``: each texture the mesh has texture coordinates for is kept; the others
    are folded into the material as their mean (:func:`allfreq.texture.fold_texture`), with a note."""
    from .texture import fold_texture

    kept = []
    for tex in textures:
        if keep_texture(tex, mesh, notes, where) is not None:
            kept.append(tex)
        elif spec is not None:
            spec = fold_texture(spec, tex)
    return kept, spec


def load_material(spec: dict[str, Any] | None, where: str):
    """The BRDF of a reader's material ``spec`` (None stays None), its errors prefixed by ``where``."""
    if spec is None:
        return None
    try:
        return brdf_mod.load(spec)
    except SpecError as exc:
        raise SpecError(f"{where}: {exc}") from None


def keep_texture(tex, mesh: Mesh, notes: list[str], where: str):
    """``tex`` when ``mesh`` has texture coordinates for it, else None with a note (the caller then folds the
    texture's mean into the material, as before textures were read)."""
    if mesh.uvs is None and tex.role in ("normal", "bump"):
        warn_note(notes, f"{where}: the {tex.role} map ({tex.source}) is ignored: the mesh has no texture coordinates")
        return None
    if mesh.uvs is None:
        warn_note(notes, f"{where}: the {tex.role.replace('_', ' ')} texture ({tex.source}) is taken as its mean "
                         f"{np.round(tex.mean(), 4).tolist()}: the mesh has no texture coordinates")
        return None
    if tex.uv_set != 0:
        warn_note(notes, f"{where}: the {tex.role.replace('_', ' ')} texture ({tex.source}) reads texture "
                         f"coordinates {tex.uv_set}, which are not read: set 0 is used")
    return tex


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
    #: where the material came from: "" (the scene file) or "--material" (an override)
    material_source: str = ""
    vertex_range: tuple[int, int] = (0, 0)
    face_range: tuple[int, int] = (0, 0)
    #: the object's textures (:class:`allfreq.texture.Texture`): at most one of each role (a ``normal`` or a
    #: ``bump`` map, not both)
    textures: list = field(default_factory=list)

    def texture(self, role: str):
        """The object's texture of ``role`` (``base_color``, ``emission``) or None."""
        from .texture import first

        return first(self.textures, role)


@dataclass
class SceneEnvironment:
    """The scene's own light: an environment ``spec`` (an image path or ``builtin:NAME``), scaled and rotated.

    The radiance seen along the world direction ``d`` is ``scale · L(Rᵀ d)``, with ``L`` the map in the lat-long
    mapping of conventions.md (Mitsuba's ``envmap`` with its ``to_world`` rotation ``R``).
    """

    spec: str
    scale: float = 1.0
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    #: distant delta lights (Mitsuba's ``directional``): ``(direction toward the light (3,), irradiance (3,))``
    #: each, in world space (:class:`allfreq.envmap.SunEnvironment`)
    suns: list = field(default_factory=list)

    def __post_init__(self) -> None:
        self.rotation = np.asarray(self.rotation, dtype=np.float64).reshape(3, 3)
        if not (math.isfinite(self.scale) and self.scale >= 0.0):
            raise SpecError(f"environment {self.spec}: scale {self.scale} must be finite and >= 0")
        self.suns = [(np.asarray(d, dtype=np.float64).reshape(3), np.broadcast_to(np.asarray(e, np.float64), 3).copy())
                     for d, e in self.suns]

    def to_dict(self) -> dict[str, Any]:
        out = {"spec": self.spec, "scale": float(self.scale), "rotation": self.rotation.tolist()}
        if self.suns:
            out["suns"] = [{"direction": d.tolist(), "irradiance": e.tolist()} for d, e in self.suns]
        return out

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SceneEnvironment:
        return cls(str(d["spec"]), float(d.get("scale", 1.0)), np.asarray(d.get("rotation", np.eye(3))),
                   [(s["direction"], s["irradiance"]) for s in d.get("suns", [])])

    def load(self, clamp: bool = False):
        """The :class:`allfreq.envmap.Environment` (file read now; a missing file is an InputError), with its suns
        (:class:`allfreq.envmap.SunEnvironment`)."""
        from . import envmap

        env = envmap.load(self.spec, clamp=clamp)
        if self.scale != 1.0:
            env = envmap.ScaledEnvironment(env, self.scale)
        if not np.allclose(self.rotation, np.eye(3), atol=1e-12):
            env = env.rotated(self.rotation)
        if self.suns:
            env = envmap.SunEnvironment(env, np.array([d for d, _ in self.suns]), np.array([e for _, e in self.suns]))
        return env

    def describe(self) -> str:
        rot = "" if np.allclose(self.rotation, np.eye(3), atol=1e-9) else ", rotated"
        suns = "".join(f" + a sun along {np.round(d, 3).tolist()} at {np.round(e, 4).tolist()} W/m²"
                       for d, e in self.suns)
        return f"{self.spec}" + (f" × {self.scale:g}" if self.scale != 1.0 else "") + rot + suns


@dataclass
class View:
    """A named camera of the scene: look-at, horizontal field of view (degrees), image size (conventions.md)."""

    name: str
    origin: tuple[float, float, float]
    target: tuple[float, float, float]
    up: tuple[float, float, float] = (0.0, 1.0, 0.0)
    fov: float = 40.0
    width: int = 640
    height: int = 480

    def __post_init__(self) -> None:
        self.origin = tuple(float(x) for x in self.origin)  # type: ignore[assignment]
        self.target = tuple(float(x) for x in self.target)  # type: ignore[assignment]
        self.up = tuple(float(x) for x in self.up)  # type: ignore[assignment]
        self.fov, self.width, self.height = float(self.fov), int(self.width), int(self.height)
        fwd = np.subtract(self.target, self.origin)
        if not (np.isfinite(fwd).all() and np.linalg.norm(fwd) > 0):
            raise SpecError(f"view {self.name!r}: origin and target must be finite and differ")
        if not 0.0 < self.fov < 180.0:
            raise SpecError(f"view {self.name!r}: field of view {self.fov:g} must be between 0 and 180 degrees")
        if self.width < 1 or self.height < 1:
            raise SpecError(f"view {self.name!r}: image size {self.width}x{self.height} must be at least 1x1")

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "origin": list(self.origin), "target": list(self.target), "up": list(self.up),
                "fov": self.fov, "width": self.width, "height": self.height}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> View:
        return cls(str(d["name"]), d["origin"], d["target"], d.get("up", (0, 1, 0)), d.get("fov", 40.0),
                   d.get("width", 640), d.get("height", 480))

    @classmethod
    def from_frame(cls, name: str, origin, forward, up, fov: float, width: int, height: int) -> View:
        """A view from a camera frame: position, viewing direction and up (any lengths)."""
        f = np.asarray(forward, dtype=np.float64)
        f = f / np.linalg.norm(f)
        o = np.asarray(origin, dtype=np.float64)
        return cls(name, tuple(o), tuple(o + f), tuple(np.asarray(up, dtype=np.float64)), fov, width, height)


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
        What was repaired or approximated while loading.
    environment : SceneEnvironment or None
        The scene's own light (a Mitsuba ``envmap`` or ``constant`` emitter), the default of ``render``.
    views : list of View
        The scene's cameras (a Mitsuba sensor, glTF cameras); the first is the default of ``render``.
    bounces : int or None
        The light paths the scene file asks for (a Mitsuba integrator: 0 for ``direct``, 1 for ``path``), the
        default of ``precompute --bounces``; None: the file does not say (1).
    """

    objects: list[SceneObject]
    source: str = "scene"
    notes: list[str] = field(default_factory=list)
    environment: SceneEnvironment | None = None
    views: list[View] = field(default_factory=list)
    bounces: int | None = None

    def __post_init__(self) -> None:
        if not self.objects:
            raise SpecError(f"{self.source}: the scene has no objects")
        v0 = f0 = 0
        for obj in self.objects:
            obj.vertex_range = (v0, v0 + obj.mesh.n_vertices)
            obj.face_range = (f0, f0 + obj.mesh.n_faces)
            v0 += obj.mesh.n_vertices
            f0 += obj.mesh.n_faces
        if len(self.objects) == 1:  # a lone object's own arrays, shared (a 2M mesh: 240 MB not copied)
            m = self.objects[0].mesh
            self.vertices, self.normals, self.tangents, self.faces = m.vertices, m.normals, m.tangents, m.faces
            return
        self.vertices = np.concatenate([o.mesh.vertices for o in self.objects])
        self.normals = np.concatenate([o.mesh.normals for o in self.objects])
        self.tangents = np.concatenate([o.mesh.tangents for o in self.objects])
        self.faces = np.concatenate([o.mesh.faces + o.vertex_range[0] for o in self.objects])

    @property
    def n_vertices(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def uvs(self) -> np.ndarray | None:
        """``(V, 2)`` every object's texture coordinates (zeros for those without), where an object is textured;
        else None."""
        if not any(o.textures for o in self.objects):
            return None
        return np.concatenate([o.mesh.uvs if o.mesh.uvs is not None else np.zeros((o.mesh.n_vertices, 2))
                               for o in self.objects])

    @property
    def colors(self) -> np.ndarray | None:
        """``(V, 3)`` every object's vertex-colour factors (:attr:`allfreq.mesh.Mesh.colors`; ones for those
        without), where an object has vertex colours; else None."""
        if all(o.mesh.colors is None for o in self.objects):
            return None
        return np.concatenate([o.mesh.colors if o.mesh.colors is not None else np.ones((o.mesh.n_vertices, 3))
                               for o in self.objects])

    @property
    def handedness(self) -> np.ndarray | None:
        """``(V,)`` every object's normal-map handedness (:attr:`allfreq.mesh.Mesh.handedness`; +1 for those
        without), where an object has one; else None."""
        if all(o.mesh.handedness is None for o in self.objects):
            return None
        return np.concatenate([o.mesh.handedness if o.mesh.handedness is not None else np.ones(o.mesh.n_vertices)
                               for o in self.objects])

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
            for t in o.textures:
                h.update(t.content_hash().encode())
            if o.textures and o.mesh.uvs is not None:
                h.update(np.ascontiguousarray(o.mesh.uvs).tobytes())
            if o.mesh.colors is not None:
                h.update(b"colors" + np.ascontiguousarray(o.mesh.colors).tobytes())
            if o.mesh.handedness is not None:
                h.update(b"handedness" + np.ascontiguousarray(o.mesh.handedness).tobytes())
            if o.textures:
                h.update(b"tangents" + np.ascontiguousarray(o.mesh.tangents).tobytes())
        return h.hexdigest()


