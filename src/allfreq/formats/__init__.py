"""Scene readers: every format returns the same :class:`allfreq.scene.Scene`.

======================  ==========================================================================
input                   reader
======================  ==========================================================================
``.toml``               :mod:`allfreq.formats.toml` (allfreq's own scenes), also ``builtin:demo``
``.xml``                :mod:`allfreq.formats.mitsuba` (Mitsuba 3 scenes, through Mitsuba's parser)
``.gltf``, ``.glb``     :mod:`allfreq.formats.gltf` (glTF 2.0 through trimesh, cameras from the JSON)
``.obj`` with ``mtllib`` :mod:`allfreq.formats.gltf` (one object per MTL material)
a bare mesh             ``.ply``, ``.stl``, ``.off``, an ``.obj`` without materials, ``builtin:NAME``:
                        one object, whose material ``--material`` gives
======================  ==========================================================================

``material`` overrides what a file says (:func:`apply_materials`): ``SPEC`` for every object, ``NAME=SPEC`` for
the objects called ``NAME`` (``allfreq info`` and :attr:`Scene.objects` list the names).

>>> from allfreq.formats import load_scene
>>> sc = load_scene("builtin:sphere?vertices=100", "diffuse:reflectance=0.5")
>>> [(o.name, o.brdf.spec["type"]) for o in sc.objects]
[('sphere', 'diffuse')]
"""

from __future__ import annotations

import os
import re
from collections.abc import Sequence
from pathlib import Path

from .. import brdf as brdf_mod
from .._spec import is_builtin, parse_builtin
from ..errors import InputError, SpecError
from ..scene import Scene, SceneObject
from . import toml
from .toml import BUILTIN_SCENES, DEMO_MATERIAL

__all__ = ["load_scene", "apply_materials", "parse_material_overrides", "BUILTIN_SCENES", "DEMO_MATERIAL",
           "SCENE_SUFFIXES", "MESH_SUFFIXES"]

#: Suffixes read as whole scenes (several objects, their materials, lights and cameras).
SCENE_SUFFIXES = (".toml", ".xml", ".gltf", ".glb")
#: Suffixes read as one bare mesh (an ``.obj`` with an ``mtllib`` line is a scene).
MESH_SUFFIXES = (".ply", ".stl", ".off", ".obj")

_NAMED = re.compile(r"^([^:=\[\]{},]+)=(.+)$")

MaterialArg = str | dict | Sequence[str | dict] | None


def parse_material_overrides(material: MaterialArg) -> list[tuple[str | None, str | dict]]:
    """``--material`` values as ``(object name or None for all, spec)`` pairs, in the order given.

    ``NAME=SPEC`` names an object when the text before the first ``=`` has no ``:`` (a spec's keys come after
    its ``type:``), so ``box=diffuse`` is by name and ``diffuse:reflectance=0.5`` is for every object.
    """
    if material is None:
        return []
    items = [material] if isinstance(material, (str, dict)) else list(material)
    out: list[tuple[str | None, str | dict]] = []
    for item in items:
        if isinstance(item, dict):
            out.append((None, item))
            continue
        text = str(item).strip()
        m = _NAMED.match(text)
        if m and ":" not in m.group(1) and m.group(1).strip() not in brdf_mod.models():
            out.append((m.group(1).strip(), m.group(2).strip()))
        else:
            out.append((None, text))
    return out


def apply_materials(scene: Scene, material: MaterialArg, bare: bool = False) -> Scene:
    """``scene`` with the ``--material`` overrides applied; every object must end with a material.

    Raises
    ------
    SpecError
        A bad spec, a name that no object has, or an object left without a material.
    """
    names = [o.name for o in scene.objects]
    for name, spec in parse_material_overrides(material):
        try:
            brdf = brdf_mod.load(spec)
        except SpecError as exc:
            raise SpecError(f"--material {spec if name is None else f'{name}={spec}'}: {exc}") from None
        hit = [o for o in scene.objects if name is None or o.name == name]
        if not hit:
            raise SpecError(f"--material {name}=…: the scene has no object {name!r} (objects: {', '.join(names)})")
        for o in hit:
            o.brdf = brdf
            o.material_source = "--material"
    missing = [o.name for o in scene.objects if o.brdf is None]
    if missing and bare:
        raise SpecError(f"{scene.source}: a bare mesh needs --material SPEC (e.g. --material plastic:alpha=0.3)")
    if missing:
        raise SpecError(f"{scene.source}: object {missing[0]!r} has no material (give it one in the file, or pass "
                        f"--material {missing[0]}=SPEC or --material SPEC for every object)")
    return scene


def _unique_names(scene: Scene) -> None:
    """Make object names unique (``box``, ``box_1``, ...) so that ``--material NAME=`` is unambiguous."""
    seen: dict[str, int] = {}
    for o in scene.objects:
        base = o.name or "object"
        k = seen.get(base, 0)
        seen[base] = k + 1
        if k:
            o.name = f"{base}_{k}"


def _read(text: str) -> tuple[Scene, bool]:
    """The scene of ``text`` and whether it is a bare mesh (no materials of its own)."""
    from ..mesh import load_mesh

    if is_builtin(text):
        name, _ = parse_builtin(text)
        if name in BUILTIN_SCENES:
            return toml.builtin_scene(text), False
        mesh = load_mesh(text)
        return Scene([SceneObject(name, mesh, None)], source=text, notes=list(mesh.notes)), True  # type: ignore
    path = Path(text)
    suffix = path.suffix.lower()
    if not path.exists():
        kind = "scene" if suffix in SCENE_SUFFIXES else "mesh"
        raise InputError(f"{path}: no such {kind} file")
    if path.is_dir():
        raise InputError(f"{path}: is a folder, expected a scene or mesh file")
    if suffix == ".toml":
        return toml.read(path), False
    if suffix == ".xml":
        from . import mitsuba

        return mitsuba.read(path), False
    if suffix in (".gltf", ".glb"):
        from . import gltf

        return gltf.read(path), False
    if suffix == ".obj":
        from . import gltf

        if gltf.obj_has_materials(path):
            return gltf.read_obj(path), False
    if suffix not in MESH_SUFFIXES:
        raise InputError(f"{path}: unknown scene or mesh type {path.suffix!r} (allowed: "
                         f"{', '.join(SCENE_SUFFIXES + MESH_SUFFIXES)})")
    mesh = load_mesh(path.resolve())
    return Scene([SceneObject(path.stem, mesh, None)], source=str(path),  # type: ignore[arg-type]
                 notes=list(mesh.notes)), True


def load_scene(spec: str | os.PathLike, material: MaterialArg = None) -> Scene:
    """Load a scene file, a ``builtin:`` scene, or a bare mesh, and apply the ``material`` overrides.

    Parameters
    ----------
    spec : str or path
        A ``.toml``, ``.xml`` (Mitsuba 3), ``.gltf``/``.glb``, ``.obj`` (with its MTL) scene, ``builtin:demo``, or a
        bare mesh (``.ply``, ``.stl``, ``.off``, ``.obj``, ``builtin:NAME``).
    material : str, dict or list of them, optional
        ``SPEC`` (every object) or ``NAME=SPEC`` (one object by name); a bare mesh needs one.

    Raises
    ------
    InputError, SpecError
        With a one-line message naming the file, the object or the plugin at fault.
    """
    scene, bare = _read(str(spec))
    _unique_names(scene)
    return apply_materials(scene, material, bare)
