"""Scene formats: Mitsuba 3 XML, glTF 2.0, OBJ + MTL, the TOML scene's environment and views, --material.

Every file is written by the test. The mapped parameters are checked against the values written; Mitsuba's own
emitter and sensor are the reference for the environment mapping and the camera rays.
"""

from __future__ import annotations

import base64
import json
import math
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest

from allfreq import brdf, formats
from allfreq.bench.mitsuba_check import _latlong
from allfreq.cli import main
from allfreq.envmap import load as load_env
from allfreq.errors import SpecError
from allfreq.formats.mitsuba import scalar_variant
from allfreq.images import read_image, write_image
from allfreq.render import Camera
from allfreq.scene import SceneWarning

#: Mitsuba holds its parameters in single precision; the reader gives them back as the decimals written.
SINGLE = 1e-6
#: The glTF camera's field of view goes through tan/atan in double precision.
ANGLE_TOL = 1e-9
#: Our bilinear lat-long lookup against Mitsuba's envmap.eval along u (longitude): the same texel centres, so
#: only float32 rounding is left.
ENV_RTOL = 1e-5
#: Along v Mitsuba puts the first and last rows' centres on the poles (row = v (H − 1)), we at (j + ½) / H
#: (conventions.md): at most half a row apart, so a map varying in v by dL/dv differs by at most
#: |dL/dv| · ½ / (H − 1) (docs/formats.md).
ENV_ROWS = 32


def run_cli(argv, capsys):
    code = main(argv)
    out = capsys.readouterr()
    return code, out.out, out.err


def mitsuba_scalar():
    mi = pytest.importorskip("mitsuba")
    if "scalar_rgb" not in mi.variants():
        pytest.skip("Mitsuba's scalar_rgb variant is missing")
    return mi


# --------------------------------------------------------------------------------------------- test files
def write_serialized(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    """One triangle mesh in Mitsuba's ``serialized`` format (version 4: a zlib stream, then the offset table)."""
    body = struct.pack("<I", 0x1000)  # single precision, no normals (Mitsuba computes them)
    body += b"mesh\0" + struct.pack("<QQ", len(vertices), len(faces))
    body += np.asarray(vertices, "<f4").tobytes() + np.asarray(faces, "<u4").tobytes()
    data = struct.pack("<HH", 0x041C, 4) + zlib.compress(body)
    path.write_bytes(data + struct.pack("<QI", 0, 1))


def write_ply(path: Path, vertices, faces) -> None:
    import trimesh

    path.write_bytes(trimesh.Trimesh(vertices=vertices, faces=faces, process=False).export(file_type="ply"))


TET_V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
TET_F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])


@pytest.fixture(scope="module")
def xml_scene(tmp_path_factory):
    """A Mitsuba scene with every supported shape, BSDF, emitter and sensor."""
    d = tmp_path_factory.mktemp("xml")
    write_ply(d / "tet.ply", TET_V, TET_F)
    (d / "tet.obj").write_text("".join(f"v {x} {y} {z}\n" for x, y, z in TET_V)
                               + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in TET_F))
    write_serialized(d / "tet.serialized", TET_V, TET_F)
    tex = np.zeros((8, 16, 3), np.float32)
    tex[:, :8] = 1.0
    write_image(d / "half.png", tex, 0.0)
    h, w = ENV_ROWS, 64
    v, u = np.meshgrid((np.arange(h) + 0.5) / h, (np.arange(w) + 0.5) / w, indexing="ij")
    env = np.stack([0.2 + u, 0.5 + 0.3 * np.cos(np.pi * v), 1.0 + 0 * u], -1).astype(np.float32)  # smooth
    write_image(d / "env.exr", env)
    (d / "scene.xml").write_text("""<scene version="3.0.0">
  <integrator type="path"/>
  <bsdf type="diffuse" id="white"><rgb name="reflectance" value="0.6, 0.5, 0.4"/></bsdf>
  <shape type="ply" id="plytet"><string name="filename" value="tet.ply"/>
    <transform name="to_world"><scale value="2"/><translate x="3"/></transform><ref id="white"/></shape>
  <shape type="obj" id="objtet"><string name="filename" value="tet.obj"/><boolean name="face_normals" value="true"/>
    <bsdf type="roughconductor"><string name="distribution" value="beckmann"/>
      <float name="alpha_u" value="0.1"/><float name="alpha_v" value="0.3"/>
      <rgb name="eta" value="0.2, 0.9, 1.1"/><rgb name="k" value="3.9, 2.4, 2.2"/></bsdf></shape>
  <shape type="serialized" id="sertet"><string name="filename" value="tet.serialized"/>
    <bsdf type="roughconductor"><string name="distribution" value="ggx"/><float name="alpha" value="0.25"/>
      <string name="material" value="Au"/></bsdf></shape>
  <shape type="cube" id="box"><transform name="to_world"><scale value="0.5"/><translate y="2"/></transform>
    <bsdf type="twosided"><bsdf type="roughplastic"><float name="alpha" value="0.2"/>
      <float name="int_ior" value="1.5"/><float name="ext_ior" value="1.0"/>
      <rgb name="diffuse_reflectance" value="0.2, 0.3, 0.4"/></bsdf></bsdf></shape>
  <shape type="rectangle" id="floor">
    <transform name="to_world"><rotate x="1" angle="-90"/><scale value="4"/></transform>
    <bsdf type="diffuse"><texture type="bitmap" name="reflectance"><string name="filename" value="half.png"/>
    </texture></bsdf></shape>
  <shape type="sphere" id="ball"><point name="center" x="-2" y="1" z="0.5"/><float name="radius" value="0.7"/>
    <boolean name="flip_normals" value="true"/><bsdf type="plastic"/></shape>
  <shape type="disk" id="lid"><transform name="to_world"><translate z="-3"/></transform><bsdf type="conductor"/></shape>
  <emitter type="envmap"><string name="filename" value="env.exr"/><float name="scale" value="2.5"/>
    <transform name="to_world"><rotate y="1" angle="70"/><rotate x="1" angle="20"/></transform></emitter>
  <sensor type="perspective" id="main"><float name="fov" value="30"/><string name="fov_axis" value="y"/>
    <transform name="to_world"><lookat origin="1.5, 2.2, 4.5" target="0.2, 0.4, 0" up="0, 1, 0"/></transform>
    <film type="hdrfilm"><integer name="width" value="160"/><integer name="height" value="120"/></film></sensor>
</scene>""")
    return d / "scene.xml"


@pytest.fixture(scope="module")
def xml_loaded(xml_scene):
    mitsuba_scalar()
    with pytest.warns(SceneWarning) as caught:
        sc = formats.load_scene(xml_scene)
    return sc, [str(w.message) for w in caught]


def by_name(sc):
    return {o.name: o for o in sc.objects}


# --------------------------------------------------------------------------------------------- Mitsuba XML
def test_xml_shapes_and_transforms(xml_loaded):
    sc, _ = xml_loaded
    o = by_name(sc)
    assert list(o) == ["plytet", "objtet", "sertet", "box", "floor", "ball", "lid"]
    # to_world = translate(3) · scale(2): the tetrahedron's corners
    np.testing.assert_allclose(np.sort(o["plytet"].mesh.vertices, axis=0), np.sort(TET_V * 2 + [3, 0, 0], axis=0),
                               atol=SINGLE)
    np.testing.assert_allclose(np.sort(o["sertet"].mesh.vertices, axis=0), np.sort(TET_V, axis=0), atol=SINGLE)
    # face_normals: each face gets its own three vertices, with the face's normal
    tet = o["objtet"].mesh
    assert tet.n_vertices == 3 * len(TET_F)
    fn = np.cross(tet.vertices[tet.faces[:, 1]] - tet.vertices[tet.faces[:, 0]],
                  tet.vertices[tet.faces[:, 2]] - tet.vertices[tet.faces[:, 0]])
    fn /= np.linalg.norm(fn, axis=1, keepdims=True)
    np.testing.assert_allclose(tet.normals[tet.faces[:, 0]], fn, atol=1e-9)
    # cube: Mitsuba's [-1, 1]³ scaled by 0.5 and lifted by 2
    lo, hi = o["box"].mesh.vertices.min(0), o["box"].mesh.vertices.max(0)
    np.testing.assert_allclose([lo, hi], [[-0.5, 1.5, -0.5], [0.5, 2.5, 0.5]], atol=SINGLE)
    # rectangle rotated -90° about x: the floor y = 0, facing +y, 8 × 8
    fl = o["floor"].mesh
    np.testing.assert_allclose(fl.vertices[:, 1], 0.0, atol=1e-12)
    np.testing.assert_allclose(np.ptp(fl.vertices[:, [0, 2]], axis=0), [8, 8], atol=1e-9)
    np.testing.assert_allclose(fl.normals, np.tile([0, 1, 0], (fl.n_vertices, 1)), atol=1e-12)
    # sphere: centre and radius, and flip_normals turns the normals inward
    b = o["ball"].mesh
    r = np.linalg.norm(b.vertices - [-2, 1, 0.5], axis=1)
    np.testing.assert_allclose(r, 0.7, rtol=1e-9)
    np.testing.assert_allclose(np.sum(b.normals * (b.vertices - [-2, 1, 0.5]), axis=1) / 0.7, -1.0, atol=1e-9)
    # disk at z = -3 facing +z
    lid = o["lid"].mesh
    np.testing.assert_allclose(lid.vertices[:, 2], -3.0)
    assert np.all(lid.normals[:, 2] > 0.999)


def test_xml_bsdfs_as_written(xml_loaded):
    sc, warned = xml_loaded
    o = {k: v.brdf.spec for k, v in by_name(sc).items()}
    np.testing.assert_allclose(o["plytet"]["reflectance"], [0.6, 0.5, 0.4], atol=SINGLE)
    assert o["plytet"]["type"] == "diffuse"
    rc = o["objtet"]
    assert rc["type"] == "roughconductor" and rc["distribution"] == "beckmann"
    assert (rc["alpha_u"], rc["alpha_v"]) == (0.1, 0.3)
    np.testing.assert_allclose([rc["eta"], rc["k"]], [[0.2, 0.9, 1.1], [3.9, 2.4, 2.2]], atol=SINGLE)
    # gold by name: Mitsuba resolves the preset; gold reflects red more than blue at normal incidence
    au = o["sertet"]
    assert au["distribution"] == "ggx" and au["alpha_u"] == 0.25
    eta, k = np.array(au["eta"]), np.array(au["k"])
    r0 = ((eta - 1) ** 2 + k**2) / ((eta + 1) ** 2 + k**2)
    assert r0[0] > 0.9 and r0[0] > r0[2] + 0.3
    rp = o["box"]  # twosided(roughplastic): the inner BSDF, int_ior / ext_ior = 1.5, Mitsuba's default beckmann
    assert rp["type"] == "plastic" and rp["distribution"] == "beckmann" and rp["alpha_u"] == 0.2
    assert abs(rp["int_ior"] - 1.5) < SINGLE
    np.testing.assert_allclose(rp["diffuse_reflectance"], [0.2, 0.3, 0.4], atol=SINGLE)
    # the textured floor (a rectangle: it has texture coordinates) is white, its texture applied per pixel; the
    # texture is half white, half black in sRGB: a linear mean of 0.5
    np.testing.assert_allclose(o["floor"]["reflectance"], [1.0, 1.0, 1.0], atol=1e-6)
    tex = by_name(sc)["floor"].texture("base_color")
    assert tex is not None and tex.source == "half.png" and tex.mode == "scale"
    np.testing.assert_allclose(tex.mean(), 0.5, atol=1e-6)
    assert not any("half.png" in w and "mean" in w for w in warned)
    # smooth plastic and conductor: the stand-in roughness, with warnings
    from allfreq.formats.mitsuba import SMOOTH_ALPHA

    assert o["ball"]["alpha_u"] == SMOOTH_ALPHA and o["lid"]["alpha_u"] == SMOOTH_ALPHA
    assert o["lid"]["eta"] == [0.0, 0.0, 0.0]  # Mitsuba's conductor default material "none": Fresnel 1
    assert sum("smooth" in w for w in warned) == 2


def test_xml_environment_matches_mitsubas_envmap(xml_scene, xml_loaded):
    """Our rotated, scaled lat-long lookup against Mitsuba's own ``envmap.eval`` along the same directions."""
    mi = mitsuba_scalar()
    sc, _ = xml_loaded
    assert sc.environment.scale == 2.5 and Path(sc.environment.spec).name == "env.exr"
    env = sc.environment.load()
    rng = np.random.default_rng(4)
    dirs = rng.normal(size=(200, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    dirs = dirs[np.abs(dirs[:, 1]) < 0.9]  # away from the poles, where bilinear filters differ in kind
    with scalar_variant():
        emitter = mi.load_file(str(xml_scene)).emitters()[0]
        theirs = []
        for d in dirs:
            si = mi.SurfaceInteraction3f()
            si.wi = mi.Vector3f(*(-d))
            theirs.append(np.array(emitter.eval(si)))
    ours, theirs = env.radiance(dirs), np.array(theirs)
    np.testing.assert_allclose(ours[:, [0, 2]], theirs[:, [0, 2]], rtol=ENV_RTOL)  # R varies in u, B is constant
    bound = 2.5 * 0.3 * np.pi * 0.5 / (ENV_ROWS - 1)  # scale · max |d(0.5 + 0.3 cos πv)/dv| · half a row
    assert np.abs(ours[:, 1] - theirs[:, 1]).max() <= bound
    assert np.abs(ours[:, 1] - theirs[:, 1]).max() > 1e-4  # the half-row difference is real, not a no-op


def test_xml_sensor_matches_mitsubas_rays(xml_scene, xml_loaded):
    """The view's camera casts Mitsuba's primary rays (fov_axis y converted to our horizontal field of view)."""
    mi = mitsuba_scalar()
    sc, _ = xml_loaded
    (view,) = sc.views
    assert view.name == "main" and (view.width, view.height) == (160, 120)
    assert math.isclose(view.fov, math.degrees(2 * math.atan(math.tan(math.radians(15)) * 160 / 120)), rel_tol=1e-6)
    cam = Camera.look_at(view.origin, view.target, view.up, view.fov, (view.width, view.height))
    ours = cam.rays()
    with scalar_variant():
        sensor = mi.load_file(str(xml_scene)).sensors()[0]
        for px, py in ((0, 0), (159, 0), (80, 60), (10, 119)):
            ray, _ = sensor.sample_ray(0.0, 0.5, mi.Point2f((px + 0.5) / 160, (py + 0.5) / 120), mi.Point2f(0.5))
            np.testing.assert_allclose(ours[py, px], np.array(ray.d), atol=1e-5)
            # Mitsuba starts the ray on the near plane: on our ray from the view's origin
            off = np.array(ray.o) - view.origin
            np.testing.assert_allclose(np.cross(off, ours[py, px]), 0.0, atol=1e-5)


def test_xml_constant_emitter_and_default_bsdf(tmp_path):
    mitsuba_scalar()
    p = tmp_path / "c.xml"
    p.write_text('<scene version="3.0.0"><emitter type="constant"><rgb name="radiance" value="0.5, 1, 2"/>'
                 '</emitter><shape type="cube"/></scene>')
    sc = formats.load_scene(p)
    assert sc.environment.spec == "builtin:uniform?value=0.5,1,2" and not sc.views
    assert sc.objects[0].brdf.spec == {"type": "diffuse", "reflectance": [0.5, 0.5, 0.5]}  # Mitsuba's default
    np.testing.assert_allclose(sc.environment.load().radiance(np.array([[0.0, 0, 1]])), [[0.5, 1, 2]])


BAD_XML = [
    ('<scene version="3.0.0"><shape type="cube"><bsdf type="dielectric"/></shape></scene>', "dielectric"),
    ('<scene version="3.0.0"><shape type="cube"><emitter type="area"/></shape></scene>', "'area'"),
    ('<scene version="3.0.0"><shape type="hair"><string name="filename" value="x.txt"/></shape></scene>', "'hair'"),
    ('<scene version="3.0.0"><shape type="ply"><string name="filename" value="missing.ply"/></shape></scene>',
     "missing.ply does not exist"),
    ('<scene version="3.0.0"><shape type="cube"></scene>', "not a valid Mitsuba scene"),
    ('<scene version="3.0.0"><emitter type="constant"/></scene>', "no shapes"),
    ('<scene version="3.0.0"><shape type="cube"/><emitter type="constant"/><emitter type="constant"/></scene>',
     "second environment"),
]


@pytest.mark.parametrize("text, match", BAD_XML)
def test_bad_xml_is_one_line_and_writes_nothing(tmp_path, capsys, monkeypatch, text, match):
    mitsuba_scalar()
    monkeypatch.chdir(tmp_path)
    Path("bad.xml").write_text(text)
    code, _, err = run_cli(["precompute", "bad.xml", "--out", "o.prt", "--quiet", "--cube", "8"], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and match in err, err
    assert not Path("o.prt").exists() and not Path("o.prt.partial").exists()


# --------------------------------------------------------------------------------------------- glTF
def quat_y(deg: float) -> list[float]:
    h = math.radians(deg) / 2
    return [0.0, math.sin(h), 0.0, math.cos(h)]


def gltf_doc(buffer_uri: str | None) -> tuple[dict, bytes]:
    """Two meshes (a quad, a box) with two materials under a node hierarchy, and a camera."""
    quad_v = np.array([[-1, 0, -1], [1, 0, -1], [1, 0, 1], [-1, 0, 1]], np.float32)
    quad_f = np.array([[0, 2, 1], [0, 3, 2]], np.uint16)
    box_v = np.array([[x, y, z] for x in (-.5, .5) for y in (0, 1.) for z in (-.5, .5)], np.float32)
    box_f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1], [2, 3, 7], [2, 7, 6],
                      [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]], np.uint16)
    blob, views, accessors, meshes = b"", [], [], []
    for i, (v, f) in enumerate(((quad_v, quad_f), (box_v, box_f))):
        for arr, target, kind, ctype in ((v, 34962, "VEC3", 5126), (f.reshape(-1), 34963, "SCALAR", 5123)):
            blob += b"\0" * (-len(blob) % 4)
            views.append({"buffer": 0, "byteOffset": len(blob), "byteLength": arr.nbytes, "target": target})
            blob += arr.tobytes()
            acc = {"bufferView": len(views) - 1, "componentType": ctype, "count": int(arr.shape[0]), "type": kind}
            if kind == "VEC3":
                acc |= {"min": v.min(0).tolist(), "max": v.max(0).tolist()}
            accessors.append(acc)
        meshes.append({"name": ["quad", "box"][i],
                       "primitives": [{"attributes": {"POSITION": 2 * i}, "indices": 2 * i + 1, "material": i}]})
    blob += b"\0" * (-len(blob) % 4)
    buffer = {"byteLength": len(blob)}
    if buffer_uri:
        buffer["uri"] = buffer_uri
    doc = {
        "asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0, 3]}],
        "nodes": [{"name": "root", "translation": [0, 0.1, 0], "rotation": quat_y(30), "children": [1, 2]},
                  {"name": "floor", "mesh": 0, "scale": [3, 1, 3]},
                  {"name": "crate", "mesh": 1, "translation": [0.5, 0, 0], "rotation": quat_y(45)},
                  {"name": "shot", "camera": 0, "translation": [0, 1, 5]}],
        "meshes": meshes,
        "materials": [
            {"name": "floor_mat", "pbrMetallicRoughness": {"baseColorFactor": [0.613, 0.5, 0.4, 1],
                                                           "metallicFactor": 0.0, "roughnessFactor": 0.9}},
            {"name": "crate_mat", "pbrMetallicRoughness": {"baseColorFactor": [0.9, 0.61, 0.2, 1],
                                                           "metallicFactor": 1.0, "roughnessFactor": 0.45}}],
        "cameras": [{"type": "perspective", "perspective": {"yfov": 0.7, "aspectRatio": 1.5, "znear": 0.1}}],
        "accessors": accessors, "bufferViews": views, "buffers": [buffer]}
    return doc, blob


def write_gltf(path: Path) -> None:
    doc, blob = gltf_doc(None)
    doc["buffers"][0]["uri"] = "data:application/octet-stream;base64," + base64.b64encode(blob).decode()
    path.write_text(json.dumps(doc))


def write_glb(path: Path) -> None:
    doc, blob = gltf_doc(None)
    js = json.dumps(doc).encode()
    js += b" " * (-len(js) % 4)
    body = struct.pack("<II", len(js), 0x4E4F534A) + js + struct.pack("<II", len(blob), 0x004E4942) + blob
    path.write_bytes(struct.pack("<III", 0x46546C67, 2, 12 + len(body)) + body)


def rot_y(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


@pytest.mark.parametrize("suffix", [".gltf", ".glb"])
def test_gltf_objects_materials_and_camera(tmp_path, suffix):
    p = tmp_path / f"s{suffix}"
    (write_gltf if suffix == ".gltf" else write_glb)(p)
    sc = formats.load_scene(p)
    o = by_name(sc)
    assert set(o) == {"floor", "crate"}
    # world = root (T 0.1 up, R 30° about y) · child (R 45°, T 0.5 along x): a corner of the box
    corner = np.array([0.5, 1.0, 0.5])
    expected = rot_y(30) @ (rot_y(45) @ corner + [0.5, 0, 0]) + [0, 0.1, 0]
    assert np.min(np.linalg.norm(o["crate"].mesh.vertices - expected, axis=1)) < SINGLE
    floor = o["floor"].mesh.vertices
    np.testing.assert_allclose(floor[:, 1], 0.1, atol=SINGLE)
    np.testing.assert_allclose(np.linalg.norm(floor[:, [0, 2]], axis=1), 3 * math.sqrt(2), rtol=SINGLE)
    # the factors exactly as written (not trimesh's 8-bit colours), α = roughness² inside the model
    assert o["floor"].brdf.spec == {"type": "pbr", "base_color": [0.613, 0.5, 0.4], "metallic": 0.0,
                                    "roughness": 0.9}
    assert o["crate"].brdf.spec == {"type": "pbr", "base_color": [0.9, 0.61, 0.2], "metallic": 1.0,
                                    "roughness": 0.45}
    assert math.isclose(o["crate"].brdf.alpha, 0.45**2)
    (view,) = sc.views
    assert view.name == "shot" and (view.width, view.height) == (640, round(640 / 1.5))
    assert math.isclose(view.fov, math.degrees(2 * math.atan(math.tan(0.35) * 1.5)), rel_tol=ANGLE_TOL)
    np.testing.assert_allclose(view.origin, [0, 1, 5])
    np.testing.assert_allclose(np.subtract(view.target, view.origin), [0, 0, -1])  # glTF cameras look down -z


def test_pbr_closed_form_at_normal_incidence():
    """wi = wo = n: h = n, F = F0, D = 1/(π α²), G = 1: f = (1 − F0)(1 − m) c / π + F0 / (4 π α²)."""
    c, m, r = np.array([0.9, 0.6, 0.2]), 0.3, 0.5
    f = brdf.load({"type": "pbr", "base_color": c.tolist(), "metallic": m, "roughness": r})
    f0 = 0.04 * (1 - m) + c * m
    a = r * r
    n = np.array([[0.0, 0, 1]])
    np.testing.assert_allclose(f.eval(n, n)[0], (1 - f0) * (1 - m) * c / np.pi + f0 / (4 * np.pi * a * a),
                               rtol=1e-12)


# --------------------------------------------------------------------------------------------- OBJ + MTL
def write_obj(d: Path, mtl: bool = True) -> Path:
    (d / "t.obj").write_text(("mtllib t.mtl\n" if mtl else "")
                             + "v -1 0 -1\nv 1 0 -1\nv 1 0 1\nv -1 0 1\nusemtl red\nf 1 3 2\nf 1 4 3\n"
                             "v 0 0.5 0\nv 1 0.5 0\nv 0 1.5 0\nusemtl shiny\nf 5 6 7\n")
    if mtl:
        (d / "t.mtl").write_text("newmtl red\nKd 0.7 0.2 0.1\nKs 0 0 0\n"
                                 "newmtl shiny\nKd 0.1 0.1 0.1\nKs 0.5 0.4 0.3\nNs 200\n")
    return d / "t.obj"


def test_obj_with_mtl(tmp_path):
    sc = formats.load_scene(write_obj(tmp_path))
    o = by_name(sc)
    assert o["red"].brdf.spec == {"type": "diffuse", "reflectance": [0.7, 0.2, 0.1]}
    assert o["shiny"].brdf.spec == {"type": "blinnphong", "exponent": 200.0, "kd": [0.1, 0.1, 0.1],
                                    "ks": [0.5, 0.4, 0.3]}
    assert o["red"].mesh.n_faces == 2 and o["shiny"].mesh.n_faces == 1


def test_obj_without_mtl_is_a_bare_mesh(tmp_path, capsys):
    p = write_obj(tmp_path, mtl=False)
    sc = formats.load_scene(p, "diffuse")
    assert len(sc.objects) == 1 and sc.objects[0].mesh.n_faces == 3


@pytest.mark.parametrize("kind", ["gltf-json", "gltf-buffer", "glb", "obj-mtl"])
def test_bad_gltf_and_obj(tmp_path, capsys, monkeypatch, kind):
    monkeypatch.chdir(tmp_path)
    if kind == "gltf-json":
        Path("s.gltf").write_text('{"asset": {"version": "2.0"}, "nodes": [')
        name, match = "s.gltf", "not a valid glTF"
    elif kind == "gltf-buffer":
        doc, _ = gltf_doc("missing.bin")
        Path("s.gltf").write_text(json.dumps(doc))
        name, match = "s.gltf", "missing.bin does not exist"
    elif kind == "glb":
        Path("s.glb").write_bytes(b"glTF" + b"\0" * 8)
        name, match = "s.glb", "not a valid glTF"
    else:
        write_obj(Path("."))
        Path("t.mtl").unlink()
        name, match = "t.obj", "t.mtl does not exist"
    code, _, err = run_cli(["precompute", name, "--out", "o.prt", "--quiet", "--cube", "8"], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and match in err, err
    assert not Path("o.prt").exists()


# --------------------------------------------------------------------------------------------- --material
def test_material_overrides(tmp_path, capsys):
    p = tmp_path / "s.gltf"
    write_gltf(p)
    sc = formats.load_scene(p, ["plastic:alpha=0.2", "crate=diffuse:reflectance=0.3"])
    o = by_name(sc)
    assert o["floor"].brdf.spec["type"] == "plastic" and o["crate"].brdf.spec["reflectance"] == [0.3] * 3
    assert o["crate"].material_source == "--material"
    with pytest.raises(SpecError, match="no object 'nope'"):
        formats.load_scene(p, "nope=diffuse")
    assert formats.parse_material_overrides(["diffuse:reflectance=0.5", "box=plastic:alpha=0.1", "diffuse"]) == [
        (None, "diffuse:reflectance=0.5"), ("box", "plastic:alpha=0.1"), (None, "diffuse")]
    # a TOML scene without a material takes one by name; without it, one line naming the object
    t = tmp_path / "t.toml"
    t.write_text('[[objects]]\nmesh = "builtin:sphere?vertices=100"\nname = "ball"\n')
    assert formats.load_scene(t, "ball=diffuse").objects[0].brdf.spec["type"] == "diffuse"
    code, _, err = run_cli(["precompute", str(t), "--out", str(tmp_path / "o.prt"), "--quiet"], capsys)
    assert code == 2 and "'ball' has no material" in err


# --------------------------------------------------------------------------------------------- the CLI
def test_xml_precompute_info_render_use_the_scenes_light_and_view(tmp_path, capsys):
    """``render FILE.prt`` with no --env and no camera flags: the scene's own environment and sensor."""
    mitsuba_scalar()
    write_image(tmp_path / "sky.exr", _latlong(load_env("builtin:sky"), 64))
    xml = tmp_path / "s.xml"
    xml.write_text('<scene version="3.0.0">'
                   '<shape type="sphere" id="ball"><bsdf type="diffuse"/></shape>'
                   '<emitter type="envmap"><string name="filename" value="sky.exr"/><float name="scale" value="2"/>'
                   '</emitter><sensor type="perspective"><float name="fov" value="45"/>'
                   '<transform name="to_world"><lookat origin="0, 0, 4" target="0, 0, 0" up="0, 1, 0"/></transform>'
                   '<film type="hdrfilm"><integer name="width" value="48"/><integer name="height" value="32"/></film>'
                   '</sensor></scene>')
    prt = tmp_path / "s.prt"
    code, _, err = run_cli(["precompute", str(xml), "--out", str(prt), "--quiet", "--cube", "8",
                            "--material", "ball=roughconductor:alpha=0.3"], capsys)
    assert code == 0, err
    code, out, _ = run_cli(["info", str(prt)], capsys)
    assert "ball             roughconductor:" in out and "(--material)" in out
    assert "sky.exr × 2" in out and "sensor0" in out
    a, b = tmp_path / "a.exr", tmp_path / "b.exr"
    assert run_cli(["render", str(prt), "--out", str(a), "--spp", "1"], capsys)[0] == 0
    assert run_cli(["render", str(prt), "--out", str(b), "--spp", "1", "--env", str(tmp_path / "sky.exr"),
                    "--light-exposure", "1", "--origin", "0,0,4", "--target", "0,0,0", "--fov", "45",
                    "--size", "48x32"], capsys)[0] == 0
    ia, ib = read_image(a), read_image(b)
    assert ia.shape == (32, 48, 3)
    np.testing.assert_allclose(ia, ib, rtol=1e-5, atol=1e-7)  # scale 2 = one stop of exposure
    code, _, err = run_cli(["render", str(prt), "--out", str(a), "--view", "nope"], capsys)
    assert code == 2 and "no such view" in err


def test_toml_environment_and_views(tmp_path):
    t = tmp_path / "t.toml"
    t.write_text('[[objects]]\nmesh = "builtin:sphere?vertices=100"\nmaterial = "diffuse"\n'
                 '[environment]\nfile = "builtin:sky"\nscale = 0.5\nrotate = [0, 90, 0]\n'
                 '[[views]]\nname = "front"\norigin = [0, 0, 4]\ntarget = [0, 0, 0]\nfov = 50\nsize = [64, 48]\n')
    sc = formats.load_scene(t)
    assert sc.environment.spec == "builtin:sky" and sc.environment.scale == 0.5
    np.testing.assert_allclose(sc.environment.rotation, rot_y(90), atol=1e-12)
    d = np.array([[0.3, 0.5, 0.8]]) / np.linalg.norm([0.3, 0.5, 0.8])
    raw = load_env("builtin:sky").radiance(d @ rot_y(90))  # L'(d) = s · L(Rᵀ d)
    np.testing.assert_allclose(sc.environment.load().radiance(d), 0.5 * raw, rtol=1e-6)
    assert [(v.name, v.width, v.height, v.fov) for v in sc.views] == [("front", 64, 48, 50.0)]


# --------------------------------------------------------------------------------------------- Mitsuba renders it
#: allfreq's brute-force reference of the XML against Mitsuba's render of the same XML (diffuse), relative L2 over
#: the interior pixels of the knot and the floor: the issue's limit. The reference reads the XML itself, so this
#: holds the reader to Mitsuba without the method's approximations (measured 2.1% on the TOML path's scene at
#: 160 × 120; here 96 × 72 at 512 samples adds Mitsuba's noise).
XML_CROSSCHECK_LIMIT = 0.05
#: The render of the .prt carries the method's approximations on top: measured 4.7% here (4.65% at 160 × 120 in
#: ``allfreq bench formats``, the issue's 5%; 6.8% there with the 6×16×16 visibility bits of before); the bound
#: leaves a point for Mitsuba's noise at 512 samples and for another LLVM's rounding.
XML_RENDER_LIMIT = 0.06


def test_render_of_xml_agrees_with_mitsuba(quick_rows):
    """``allfreq bench formats --quick``: the knot-on-a-grid XML, direct light (its one row; the run is shared
    with tests/test_bench.py)."""
    from allfreq.bench.mitsuba_check import load_mitsuba

    if load_mitsuba() is None:
        pytest.skip("Mitsuba's llvm_ad_rgb variant cannot run here (libLLVM missing)")
    (row,) = [r for r in quick_rows("formats") if r.get("scene") == "knot_grid" and r["allfreq_bounces"] == 0]
    assert row["reference_vs_mitsuba_rel_l2"] <= XML_CROSSCHECK_LIMIT, row
    assert abs(row["reference_vs_mitsuba_bias"]) <= 0.03, row  # the mean: as tests/test_mitsuba.py bounds it
    assert row["render_vs_mitsuba_rel_l2"] <= XML_RENDER_LIMIT, row


def test_gltf_one_object_per_primitive(tmp_path):
    """A mesh with two primitives of two materials gives two objects, each with its own material."""
    doc, blob = gltf_doc(None)
    doc["buffers"][0]["uri"] = "data:application/octet-stream;base64," + base64.b64encode(blob).decode()
    doc["meshes"][0]["primitives"].append(dict(doc["meshes"][1]["primitives"][0]))
    p = tmp_path / "two.gltf"
    p.write_text(json.dumps(doc))
    objs = formats.load_scene(p).objects
    assert len(objs) == 3
    under_floor = sorted((o.mesh.n_vertices, o.brdf.spec["roughness"]) for o in objs if o.name.startswith("floor"))
    assert under_floor == [(4, 0.9), (8, 0.45)]


def test_viewer_starts_at_the_scenes_view_with_its_light(tmp_path):
    from allfreq.viewer.server import Viewer

    t = tmp_path / "t.toml"
    t.write_text('[[objects]]\nmesh = "builtin:sphere?vertices=100"\nmaterial = "diffuse"\n'
                 '[environment]\nfile = "builtin:uniform?value=0.25"\n'
                 '[[views]]\nname = "side"\norigin = [4, 0, 0]\ntarget = [3, 0, 0]\nfov = 35\n')
    prt = tmp_path / "t.prt"
    assert main(["precompute", str(t), "--out", str(prt), "--quiet", "--cube", "8", "--bounces", "0"]) == 0
    v = Viewer(prt)
    try:
        info = v.scene_info()
        assert info["environments"][0].startswith("scene: builtin:uniform")
        np.testing.assert_allclose(v.environments[0][1].radiance(np.array([[0.0, 1, 0]])), [[0.25] * 3])
        cam = info["camera"]
        assert cam["fov"] == 35 and cam["origin"] == [4, 0, 0]
        np.testing.assert_allclose(cam["target"], [0, 0, 0], atol=1e-9)  # orbits the scene's centre on its axis
        assert v.background(0)[:4] == b"AFC1"  # the scene's light serves as a background and relights
        frames = v.transfer_frames({"seq": 1, "env": 0, "yaw": 0.0, "pitch": 0.0, "terms": 50, "k": 1,
                                    "inset": False}, 0)
        assert len(frames) == 1 and len(frames[0]) > 0
    finally:
        v.close()
