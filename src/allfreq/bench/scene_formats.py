"""Scene formats against Mitsuba 3: ``allfreq render`` of a Mitsuba XML scene against ``mitsuba`` of the same file.

The command-line path a user takes, end to end: ``allfreq precompute scene.xml`` (the XML read by Mitsuba's
parser, the floor a Mitsuba ``rectangle`` of 2 triangles that refinement splits), then ``allfreq render
scene.prt`` with no ``--env`` and no camera flags (the scene's ``envmap`` and ``perspective`` sensor), and
``allfreq reference scene.xml --per-pixel`` (the brute force, read from the XML: the reader without the method's
approximations), against Mitsuba rendering the XML with the integrator the file names. Three scenes:

- ``knot_grid``: the cross-check's standing torus knot (a PLY the bench writes) on the TOML cross-check's
  10,000-vertex floor (a PLY), the sky map with an ``envmap`` ``to_world`` rotation and ``scale``, the sensor with
  ``fov_axis = y``: the XML path on the TOML path's triangles;
- ``knot``: the same on a 5 × 5 ``rectangle`` (2 triangles, refined);
- ``primitives``: a Mitsuba ``sphere`` and a ``cube`` (``twosided``) on an 8 × 8 ``rectangle``: hard sun shadows
  on a large floor, the harder case for the visibility bits of the sharp lights.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from .. import envmap, relight, render
from ..formats import load_scene
from ..images import write_image
from ..precompute import Settings, precompute
from . import mitsuba_xml
from .error_study import object_mask
from .mitsuba_check import _latlong, _rel, _write_ply, load_mitsuba

__all__ = ["run", "xml_crosscheck", "write_knot_xml", "write_primitives_xml"]

_ENV = """  <emitter type="envmap"><string name="filename" value="sky.exr"/><float name="scale" value="1.5"/>
    <transform name="to_world"><rotate y="1" angle="70"/></transform></emitter>"""


def _sensor(origin, target, fov_y: float, size: tuple[int, int], spp: int) -> str:
    o, t = ", ".join(f"{x:g}" for x in origin), ", ".join(f"{x:g}" for x in target)
    return f"""  <sensor type="perspective"><float name="fov" value="{fov_y:g}"/><string name="fov_axis" value="y"/>
    <transform name="to_world"><lookat origin="{o}" target="{t}" up="0, 1, 0"/></transform>
    <sampler type="independent"><integer name="sample_count" value="{spp}"/></sampler>
    <film type="hdrfilm"><integer name="width" value="{size[0]}"/><integer name="height" value="{size[1]}"/>
      <string name="pixel_format" value="rgb"/><rfilter type="box"/></film></sensor>"""


def _integrator(bounces: int) -> str:
    return ('<integrator type="direct"/>' if bounces == 0 else
            '<integrator type="path"><integer name="max_depth" value="3"/></integrator>')


def write_knot_xml(folder: Path, size: tuple[int, int], spp: int, bounces: int, knot: int = 20000,
                   floor: str = "rectangle") -> Path:
    """The standing knot (diffuse 0.6/0.5/0.4) on a 5 × 5 diffuse floor, as Mitsuba XML.

    ``floor``: ``rectangle`` (Mitsuba's, 2 triangles) or ``grid`` (a PLY of the TOML cross-check's 10,000-vertex
    ground, so that the XML and TOML paths see the same triangles).
    """
    from ..mesh import load_mesh

    m = load_mesh(f"builtin:torus_knot?vertices={knot}")
    lift = -float(m.vertices[:, 1].min())
    _write_ply(folder / "knot.ply", m.vertices + [0.0, lift, 0.0], m.normals, m.faces)
    grey = '<bsdf type="diffuse"><rgb name="reflectance" value="0.6, 0.6, 0.6"/></bsdf>'
    if floor == "grid":
        g = load_mesh("builtin:ground?vertices=10000&size=5")
        _write_ply(folder / "floor.ply", g.vertices, g.normals, g.faces)
        floor_xml = f'<shape type="ply" id="floor"><string name="filename" value="floor.ply"/>{grey}</shape>'
    else:
        floor_xml = ('<shape type="rectangle" id="floor"><transform name="to_world"><rotate x="1" angle="-90"/>'
                     f'<scale value="2.5"/></transform>{grey}</shape>')
    path = folder / f"knot_{floor}.xml"
    path.write_text(f"""<scene version="3.0.0">
  {_integrator(bounces)}
  <shape type="ply" id="knot"><string name="filename" value="knot.ply"/>
    <bsdf type="diffuse"><rgb name="reflectance" value="0.6, 0.5, 0.4"/></bsdf></shape>
  {floor_xml}
{_ENV}
{_sensor((0, 2.3, 4.4), (0, 0.65, 0), 30.5, size, spp)}
</scene>
""")
    return path


def write_primitives_xml(folder: Path, size: tuple[int, int], spp: int, bounces: int) -> Path:
    """A diffuse Mitsuba sphere and cube on an 8 × 8 rectangle, as Mitsuba XML."""
    path = folder / "primitives.xml"
    path.write_text(f"""<scene version="3.0.0">
  {_integrator(bounces)}
  <bsdf type="diffuse" id="grey"><rgb name="reflectance" value="0.6, 0.6, 0.6"/></bsdf>
  <shape type="rectangle" id="floor"><transform name="to_world"><rotate x="1" angle="-90"/><scale value="4"/>
    </transform><ref id="grey"/></shape>
  <shape type="sphere" id="ball"><point name="center" x="0" y="0.6" z="0"/><float name="radius" value="0.6"/>
    <bsdf type="diffuse"><rgb name="reflectance" value="0.7, 0.4, 0.2"/></bsdf></shape>
  <shape type="cube" id="box"><transform name="to_world"><scale value="0.3"/><rotate y="1" angle="30"/>
    <translate x="1.1" y="0.3" z="0.4"/></transform>
    <bsdf type="twosided"><bsdf type="diffuse"><rgb name="reflectance" value="0.3, 0.5, 0.7"/></bsdf></bsdf></shape>
{_ENV}
{_sensor((1.5, 2.2, 4.5), (0.2, 0.4, 0), 30.0, size, spp)}
</scene>
""")
    return path


def _file_light(prt: relight.PRTScene) -> relight.Lighting:
    """The light ``allfreq render FILE.prt`` takes without ``--env``: the file's own environment (the XML's
    ``envmap``, rotated and scaled), at the command line's defaults (:class:`allfreq.relight.Lighting`'s)."""
    from ..scene import SceneEnvironment

    env = prt.prt.attrs.get("scene", {}).get("environment")
    if env is None:
        raise RuntimeError("the XML's .prt has no environment of its own")
    return relight.Lighting(SceneEnvironment.from_dict(env).load())


def xml_crosscheck(folder: Path, quick: bool = False, scene: str = "knot", bounces: int = 1,
                   image_dir: Path | None = None) -> dict[str, object]:
    """One row: ``allfreq precompute`` + ``render`` of an XML scene against Mitsuba rendering the same file.

    ``scene``: ``knot`` (on the rectangle), ``knot_grid`` (on the TOML cross-check's grid) or ``primitives``.
    """
    mi = load_mitsuba()
    size = (96, 72) if quick else (160, 120)
    spp = 512 if quick else 2048
    folder = Path(folder)
    write_image(folder / "sky.exr", _latlong(envmap.load("builtin:sky"), 512 if quick else 1024))
    if scene.startswith("knot"):
        xml = write_knot_xml(folder, size, spp, bounces, 6000 if quick else 20000,
                             "grid" if scene == "knot_grid" else "rectangle")
    else:
        xml = write_primitives_xml(folder, size, spp, bounces)
    img_mi = mitsuba_xml.render(xml)  # in a child process: a native abort fails this call only
    # what `allfreq precompute scene.xml` and `allfreq render scene.prt` (no --env, no camera flags) run, through
    # the Python API: the XML read by Mitsuba's parser, the command line's defaults, the file's own light and view
    src = load_scene(xml)
    prt = folder / f"{scene}.prt"
    precompute(src, prt, Settings(bounces=bounces), quiet=True)
    scene_prt = relight.load(prt)
    view = src.views[0]
    cam = render.Camera.look_at(view.origin, view.target, view.up, view.fov, (view.width, view.height))
    light = _file_light(scene_prt)
    t = scene_prt.relight(light)
    img = np.maximum(render.render_prt(scene_prt, cam, t, light, spp=render.DEFAULT_SPP, clamp=False), 0.0)
    # the brute force straight from the XML (`allfreq reference scene.xml --per-pixel`): the reader alone
    ref = render.reference(src, cam, relight.Lighting(src.environment.load(), 1), per_pixel=True, quiet=True,
                           bounces=bounces, spp=render.DEFAULT_SPP)
    mask = object_mask(scene_prt.backend, cam)
    inner = mask.copy()
    for sh in ((0, 1), (0, -1), (1, 0), (-1, 0)):  # silhouettes are partly covered in Mitsuba's box filter
        inner &= np.roll(mask, sh, axis=(0, 1))
    l2, bias = _rel(img, img_mi, inner)
    l2_ref, bias_ref = _rel(ref, img_mi, inner)
    # the first object alone (the knot, or the sphere): the floor's long sun-shadow edges left out
    _, hits = render._hits(scene_prt.backend, cam, None)
    fa, fb = scene_prt.objects[0].meta["face_range"]
    first = ((hits.tri >= fa) & (hits.tri < fb)).reshape(mask.shape) & inner
    l2_obj, _ = _rel(img, img_mi, first)
    info = scene_prt.prt
    row: dict[str, object] = {
        "benchmark": "Mitsuba XML: allfreq render vs mitsuba", "scene": scene,
        "mitsuba_integrator": "direct" if bounces == 0 else "path max_depth 3", "allfreq_bounces": bounces,
        "size": f"{size[0]}x{size[1]}", "mitsuba_spp": spp, "vertices": int(info.vertices.shape[0]),
        "input_vertices": int(info.stats.get("input_vertices", info.vertices.shape[0])),
        "reference_vs_mitsuba_rel_l2": round(l2_ref, 4), "reference_vs_mitsuba_bias": round(bias_ref, 4),
        "render_vs_mitsuba_rel_l2": round(l2, 4), "render_vs_mitsuba_bias": round(bias, 4),
        "render_vs_mitsuba_object_only": round(l2_obj, 4),
        "precompute_s": round(float(info.stats["time_s"]), 2), "mitsuba": mi.__version__}
    if image_dir is not None:
        image_dir.mkdir(parents=True, exist_ok=True)
        name = f"xml_{scene}{'' if bounces == 0 else '_path'}.png"
        write_image(image_dir / name, np.concatenate([img_mi * mask[..., None], ref * mask[..., None],
                                                      img * mask[..., None]], axis=1), 0.0)
        row["image"] = name
        row["panels"] = "Mitsuba 3 of the XML | allfreq reference of the XML | allfreq render of the .prt"
    return row


def run(quick: bool = False, image_dir: Path | None = None) -> list[dict[str, object]]:
    if load_mitsuba() is None:
        return [{"benchmark": "Mitsuba XML: allfreq render vs mitsuba",
                 "note": "skipped: mitsuba (llvm_ad_rgb) is not available"}]
    rows = []
    cases = [("knot_grid", 0)] if quick else [(s, b) for s in ("knot_grid", "knot", "primitives") for b in (0, 1)]
    with tempfile.TemporaryDirectory() as tmp:
        for scene, bounces in cases:
            rows.append(xml_crosscheck(Path(tmp), quick, scene, bounces, image_dir))
    return rows
