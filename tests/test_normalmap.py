"""Normal and bump maps (:mod:`allfreq.normalmap`): held to Mitsuba 3's own ``normalmap`` and ``bumpmap``
(``mi.BSDF.eval`` and renders), to closed forms (a constant tilt, a linear height), and across the readers (glTF
with and without ``TANGENT``, Mitsuba XML, OBJ)."""

from __future__ import annotations

import base64
import json
import math

import numpy as np
import pytest

from allfreq import brdf, normalmap, relight, render
from allfreq.bench import mitsuba_xml
from allfreq.formats import load_scene
from allfreq.images import write_png_u8
from allfreq.mesh import tangent_space
from allfreq.precompute import Settings, precompute
from allfreq.texture import Texture
from allfreq.visibility import interpolate, make_backend

from conftest import run_cli

mi = pytest.importorskip("mitsuba")

#: Our normal-mapped BRDF against Mitsuba's ``mi.BSDF.eval`` on random direction pairs: the same float64 model
#: against Mitsuba's float32 one (measured 2e-6 relative; the texel of the map is the same 8-bit value).
MAPPED_EVAL_RTOL = 1e-4
#: A plane under a sun alone against the closed form ``ρ/π E (n'·l) G``: render's sharp light (a diffuse BRDF's
#: table is its constant; the vertices' visibility bits are all set) and the reference's shadow ray are exact up
#: to float32 (measured 1e-6).
PLANE_RTOL = 1e-4
#: Perturbed normals read through glTF, OBJ and Mitsuba XML against each other and against Mitsuba's: the same
#: texel, bilinear at the same (u, v); float32 vertex data (measured 3e-7).
FRAME_ATOL = 1e-5
#: :func:`allfreq.normalmap.tail_factor`'s table against a Monte Carlo estimate of its integral (2·10⁶ uniform
#: directions: its standard error 1e-3).
TAIL_TOL = 5e-3


def _texel_map(path, texel, size=8):
    write_png_u8(path, np.tile(np.round(np.asarray(texel) * 255).astype(np.uint8), (size, size, 1)))


def _rectangle_eval(m, bsdf: dict, views: np.ndarray, lights: np.ndarray):
    """Mitsuba's ``eval`` (with its cosine) of ``bsdf`` on a rectangle (n = +z, dp/du = +x) at (0.1, 0.2), for each
    (view, light) pair (local), and that point's ``(uv, dp/du, dp/dv)``; ``m`` the module in its scalar variant."""
    scene = m.load_dict({"type": "scene", "s": {"type": "rectangle", "bsdf": bsdf}})
    si = scene.ray_intersect(m.Ray3f(m.Point3f(0.1, 0.2, 5.0), m.Vector3f(0.0, 0.0, -1.0)))
    b, ctx = si.bsdf(), m.BSDFContext()
    out = np.zeros(len(views))
    for i, (v, l) in enumerate(zip(views, lights, strict=True)):
        si.wi = m.Vector3f(*v)
        out[i] = b.eval(ctx, si, m.Vector3f(*l))[0]
    return out, np.array(si.uv, dtype=np.float64), np.array(si.dp_du, dtype=np.float64), \
        np.array(si.dp_dv, dtype=np.float64)


def _hemisphere(rng, n):
    d = rng.normal(size=(n, 3))
    d[:, 2] = np.abs(d[:, 2])
    return d / np.linalg.norm(d, axis=1, keepdims=True)


@pytest.mark.parametrize("kind", ["normalmap-diffuse", "normalmap-roughconductor", "bumpmap-diffuse"])
def test_mitsubas_normal_and_bump_maps_evaluate_as_ours(kind, rng):
    """Mitsuba 3.9's ``normalmap`` / ``bumpmap`` at 300 random (view, light) pairs, views facing away from the
    perturbed normal included: ``perturb`` (its frame, and the mirrored normal), the horizon cut and
    ``terminator`` around our BRDF are Mitsuba's BSDF."""
    from allfreq.formats.mitsuba import scalar_variant

    tilt = np.array([0.5, 0.3, 1.0])
    with scalar_variant() as m:
        if kind.startswith("normalmap"):
            texels = np.tile(normalmap.tilt_texel(tilt).astype(np.float32), (4, 4, 1))
            tex = {"type": "bitmap", "bitmap": m.Bitmap(texels), "raw": True}
            inner = {"type": "diffuse"} if kind.endswith("diffuse") else \
                {"type": "roughconductor", "distribution": "ggx", "alpha": 0.3}
            d = {"type": "normalmap", "normalmap": tex, "bsdf": inner}
            ours_tex = Texture(texels, srgb=False, role="normal", convention="mitsuba")
            ours = brdf.load("diffuse" if kind.endswith("diffuse") else "roughconductor:alpha=0.3")
        else:
            w = 8  # a linear height: h = 1.5 u + 0.7 v (bilinear reproduces it inside the image)
            h = (1.5 * (np.arange(w)[None, :] + 0.5) / w + 0.7 * (np.arange(w)[:, None] + 0.5) / w)
            texels = h[..., None].astype(np.float32)
            d = {"type": "bumpmap", "h": {"type": "bitmap", "bitmap": m.Bitmap(texels), "raw": True},
                 "bsdf": {"type": "diffuse"}}
            ours_tex = Texture(np.repeat(texels, 3, axis=2), srgb=False, role="bump", convention="mitsuba")
            ours = brdf.load("diffuse")
        views, lights = _hemisphere(rng, 300), _hemisphere(rng, 300)
        theirs, uv0, dpdu, dpdv = _rectangle_eval(m, d, views, lights)
    z = np.tile([0.0, 0.0, 1.0], (300, 1))
    uv = np.tile(uv0, (300, 1))
    dp = np.tile(np.stack([dpdu, dpdv]), (300, 1, 1))
    p, t = normalmap.perturb(ours_tex, uv, None, z, np.tile([1.0, 0.0, 0.0], (300, 1)), None, dp, z, views)
    frames = np.stack([t, np.cross(p, t), p], axis=1)
    wi, wo = np.einsum("pij,pj->pi", frames, views), np.einsum("pij,pj->pi", frames, lights)
    cos_d = p[:, 2]
    mine = ours.eval(wo, wi)[:, 0] * np.maximum(wo[:, 2], 0) * (wi[:, 2] > 0) \
        * normalmap.terminator(lights[:, 2], cos_d)
    assert (np.sum(p * views, axis=1) > 0).all()  # every view sees its (mirrored where needed) normal
    unmirrored = normalmap.perturb(ours_tex, uv, None, z, frames[:, 0], None, dp, z)[0]
    assert (np.sum(unmirrored * views, axis=1) <= 0).sum() > 20  # views it faces away from are in the set
    floor = 1e-3 * np.abs(theirs).max()
    err = np.abs(mine - theirs) / np.maximum(np.abs(theirs), floor)
    assert err.max() < MAPPED_EVAL_RTOL, err.max()


def _plane_scene(folder, bsdf, sun_dir, size=(48, 36)):
    """A 2 × 2 Mitsuba rectangle on the floor (y up), seen from above, lit by a directional sun alone."""
    sun = {"type": "directional", "direction": (-np.asarray(sun_dir)).tolist(),
           "irradiance": {"type": "rgb", "value": 2.0}}
    return mitsuba_xml.write_xml(folder / "plane.xml", {
        "type": "scene", "integrator": {"type": "direct"},
        "sensor": {"type": "perspective", "fov": 40.0, "fov_axis": "x",
                   "to_world": {"look_at": ((0.0, 3.0, 1.0), (0.0, 0.0, 0.0), (0, 1, 0))},
                   "film": {"type": "hdrfilm", "width": size[0], "height": size[1], "pixel_format": "rgb",
                            "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 16}},
        "sun": sun, "floor": {"type": "rectangle", "to_world": {"rotate": ("x", -90.0)}, "bsdf": bsdf}})


def _plane_renders(folder, xml, size=(48, 36)):
    sc = load_scene(xml)
    p = relight.load(precompute(sc, folder / "p.prt", Settings(cube=16, keep=64, refine="off"), quiet=True).path)
    light = relight.Lighting(sc.environment.load(), 200)
    cam = render.Camera.look_at((0.0, 3.0, 1.0), (0.0, 0.0, 0.0), (0, 1, 0), 40.0, size)
    d = cam.rays().reshape(-1, 3)
    hit = p.backend.intersect(np.broadcast_to(cam.origin, d.shape), d).tri.reshape(size[1], size[0]) >= 0
    for sh in ((0, 1), (0, -1), (1, 0), (-1, 0)):
        hit &= np.roll(hit, sh, axis=(0, 1))
    img = render.render_prt(p, cam, p.relight(light), light, background=False, spp=1)
    ref = render.reference(p, cam, light, per_pixel=True, background=False, quiet=True, bounces=0, spp=1)
    return img, ref, hit


@pytest.mark.parametrize("kind", ["tilt", "linear-height"])
def test_a_constant_tilt_and_a_linear_height_render_as_the_tilted_plane(tmp_path, kind):
    """A plane whose normal map holds one tilt, and one whose bump map is a linear height, under a sun alone:
    every pixel is ``ρ/π E max(0, n'·l)`` times Mitsuba's terminator term, ``n'`` the tilted normal (from the map's
    8-bit texel; from the height's gradient over the rectangle's ``dp/du = 2``), in ``render`` and ``reference``."""
    sun = np.array([0.35, 0.8, -0.3])
    sun /= np.linalg.norm(sun)
    if kind == "tilt":
        texel = normalmap.tilt_texel([0.5, 0.3, 1.0])
        _texel_map(tmp_path / "n.png", texel)
        q = np.round(texel * 255) / 255 * 2 - 1  # the stored texel, decoded (raw: linear)
        local = q / np.linalg.norm(q)
        bsdf = {"type": "normalmap", "normalmap": {"type": "bitmap", "filename": "n.png", "raw": True},
                "bsdf": {"type": "diffuse"}}
    else:
        w = 64  # h = 0.5 u (a ramp along u, float32 in an OpenEXR image)
        ramp = np.tile(((np.arange(w) + 0.5) / w * 0.5).astype(np.float32)[None, :, None], (w, 1, 3))
        from allfreq.images import write_image

        write_image(tmp_path / "h.exr", ramp)
        g = 0.5  # ∂h/∂u; Mitsuba's rectangle: dp/du = 2 x, dp/dv = 2 y (local), n = z
        du, dv = np.array([2.0, 0.0, g]), np.array([0.0, 2.0, 0.0])
        local = np.cross(du, dv) / np.linalg.norm(np.cross(du, dv))
        bsdf = {"type": "bumpmap", "h": {"type": "bitmap", "filename": "h.exr"}, "bsdf": {"type": "diffuse"}}
    xml = _plane_scene(tmp_path, bsdf, sun)
    img, ref, hit = _plane_renders(tmp_path, xml)
    # the rectangle turned onto the floor: local (x, y, z) -> world (x, z, -y)
    n_world = np.array([local[0], local[2], -local[1]])
    want = 0.5 / math.pi * 2.0 * max(0.0, float(n_world @ sun)) * normalmap.terminator(sun[1], local[2])
    assert want > 0.1
    if kind == "linear-height":  # away from the image's wrap, where the ramp's bilinear derivative jumps
        cols = np.arange(img.shape[1])
        hit &= (cols[None, :] > 8) & (cols[None, :] < img.shape[1] - 8)
    for name, got in (("render", img), ("reference", ref)):
        err = np.abs(got[hit] - want).max() / want
        assert err < PLANE_RTOL, (name, err)


def _quad_gltf(path, with_tangent: bool, mirrored: bool = False):
    """A 2 × 2 quad in the xz plane (normal +y), u = (x + 1)/2 and v = (z + 1)/2 (the image's up at −z: not
    mirrored seen from above), its normal map ``n.png``; ``mirrored``: u = (1 − x)/2, TANGENT (−1, 0, 0, −1)."""
    v = np.array([[-1, 0, -1], [1, 0, -1], [1, 0, 1], [-1, 0, 1]], np.float32)
    f = np.array([[0, 2, 1], [0, 3, 2]], np.uint32)
    n = np.tile([0, 1, 0], (4, 1)).astype(np.float32)
    u = (1 - v[:, 0]) / 2 if mirrored else (v[:, 0] + 1) / 2
    uv = np.stack([u, (v[:, 2] + 1) / 2], 1).astype(np.float32)
    blobs, attrs = [v.tobytes(), n.tobytes(), uv.tobytes(), f.tobytes()], {"POSITION": 0, "NORMAL": 1, "TEXCOORD_0": 2}
    acc = [{"bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3", "min": v.min(0).tolist(),
            "max": v.max(0).tolist()}, {"bufferView": 1, "componentType": 5126, "count": 4, "type": "VEC3"},
           {"bufferView": 2, "componentType": 5126, "count": 4, "type": "VEC2"},
           {"bufferView": 3, "componentType": 5125, "count": 6, "type": "SCALAR"}]
    if with_tangent:
        tg = np.tile([-1, 0, 0, -1] if mirrored else [1, 0, 0, 1], (4, 1)).astype(np.float32)
        blobs.append(tg.tobytes())
        attrs["TANGENT"] = 4
        acc.append({"bufferView": 4, "componentType": 5126, "count": 4, "type": "VEC4"})
    offs = np.cumsum([0] + [len(b) for b in blobs])
    data = b"".join(blobs)
    doc = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0, "name": "q"}],
           "meshes": [{"primitives": [{"attributes": attrs, "indices": 3, "material": 0}]}],
           "materials": [{"pbrMetallicRoughness": {"metallicFactor": 0, "roughnessFactor": 1},
                          "normalTexture": {"index": 0}}],
           "textures": [{"source": 0}], "images": [{"uri": "n.png"}], "accessors": acc,
           "bufferViews": [{"buffer": 0, "byteOffset": int(offs[i]), "byteLength": len(blobs[i])}
                           for i in range(len(blobs))],
           "buffers": [{"byteLength": len(data),
                        "uri": "data:application/octet-stream;base64," + base64.b64encode(data).decode()}]}
    path.write_text(json.dumps(doc))
    return v, f, uv


def _marked_map(path, size=64):
    """Left half tilted toward +x (the tangent), the top right quarter toward +y (the image's up), flat else."""
    img = np.full((size, size, 3), 0.5)
    img[..., 2] = 1.0
    img[:, : size // 2] = normalmap.tilt_texel([0.5, 0.0, 1.0])
    img[: size // 2, size // 2:] = normalmap.tilt_texel([0.0, 0.5, 1.0])
    write_png_u8(path, np.round(img * 255).astype(np.uint8))


def _perturbed_at(sc, xz):
    """Each reader's perturbed normals straight below the points ``xz (P, 2)`` above the quad."""
    be = make_backend(sc.vertices, sc.faces, "embree")
    org = np.stack([xz[:, 0], np.full(len(xz), 2.0), xz[:, 1]], 1)
    h = be.intersect(org, np.tile([0.0, -1.0, 0.0], (len(xz), 1)))
    assert (h.tri >= 0).all()
    uv = interpolate(sc.uvs, h.tri, sc.faces, h.u, h.v)
    nn = interpolate(sc.normals, h.tri, sc.faces, h.u, h.v)
    tt = interpolate(sc.tangents, h.tri, sc.faces, h.u, h.v)
    hand = None if sc.handedness is None else interpolate(sc.handedness[:, None], h.tri, sc.faces, h.u, h.v)[:, 0]
    dp = normalmap.face_derivatives(sc.vertices, sc.faces, sc.uvs)[h.tri]
    return normalmap.perturb(normalmap.frame_texture(sc.objects[0].textures), uv, None, nn, tt, hand, dp)[0]


def test_a_marked_normal_map_lands_as_mitsuba_puts_it_through_every_reader(tmp_path):
    """One marked normal map on one quad, through glTF (with ``TANGENT``, and without: MikkTSpace's rule),
    OBJ + MTL (``norm``) and Mitsuba XML (``normalmap`` around a PLY with the same ``(u, v)``): the perturbed
    normals agree with each other and with Mitsuba's own (the normal its BSDF is brightest along)."""
    _marked_map(tmp_path / "n.png")
    v, f, uv = _quad_gltf(tmp_path / "t.gltf", True)
    _quad_gltf(tmp_path / "m.gltf", False)
    (tmp_path / "q.obj").write_text(
        "mtllib q.mtl\nusemtl m\n" + "".join(f"v {a} {b} {c}\n" for a, b, c in v)
        + "".join(f"vt {a} {1 - b}\n" for a, b in uv) + "vn 0 1 0\n"
        + "".join("f " + " ".join(f"{i + 1}/{i + 1}/1" for i in t) + "\n" for t in f))
    (tmp_path / "q.mtl").write_text("newmtl m\nKd 0.5 0.5 0.5\nnorm n.png\n")
    from allfreq.bench.textured import _write_ply_uv

    _write_ply_uv(tmp_path / "q.ply", v, f, np.tile([0.0, 1.0, 0.0], (4, 1)), uv)
    xml = mitsuba_xml.write_xml(tmp_path / "q.xml", {
        "type": "scene", "q": {"type": "ply", "filename": "q.ply",
                               "bsdf": {"type": "normalmap", "normalmap": {"type": "bitmap", "filename": "n.png",
                                                                           "raw": True},
                                        "bsdf": {"type": "diffuse"}}}})
    rng = np.random.default_rng(3)
    xz = rng.uniform(-0.9, 0.9, (64, 2))
    xz = xz[np.all(np.abs(xz) > 0.06, axis=1)]  # away from the map's steps (bilinear there)
    got = {name: _perturbed_at(load_scene(tmp_path / name), xz) for name in ("t.gltf", "m.gltf", "q.obj", "q.xml")}
    left, top_right = xz[:, 0] < 0, (xz[:, 0] > 0) & (xz[:, 1] < 0)
    want = np.where(left[:, None], [0.5, 1.0, 0.0], np.where(top_right[:, None], [0.0, 1.0, -0.5], [0.0, 1.0, 0.0]))
    want /= np.linalg.norm(want, axis=1, keepdims=True)  # +x: the tangent; the image's up: −z here
    for name, p in got.items():
        assert np.abs(p - got["q.xml"]).max() < FRAME_ATOL, name
        assert np.abs(p - want).max() < 0.01, name  # 8-bit texels
    # Mitsuba's own: its diffuse normal-mapped BSDF at each hit, the normal fitted to eval ∝ max(0, n'·l)
    from allfreq.formats.mitsuba import scalar_variant

    with scalar_variant() as m:
        scene = m.load_file(str(xml))
        ctx = m.BSDFContext()
        dirs = _hemisphere(np.random.default_rng(4), 60)
        for k in range(0, len(xz), 8):
            si = scene.ray_intersect(m.Ray3f(m.Point3f(xz[k, 0], 2.0, xz[k, 1]), m.Vector3f(0, -1, 0)))
            bsdf = si.bsdf()
            local = np.array([[*d] for d in dirs])
            vals = np.array([bsdf.eval(ctx, si, m.Vector3f(*d))[0] for d in local]) * math.pi / 0.5
            keep = vals > 0.05
            fit = np.array([0.0, 0.0, 1.0])
            for _ in range(6):  # the terminator term depends on the tilt being fitted: a fixed point
                g = normalmap.terminator(local[keep, 2], fit[2])
                fit = np.linalg.lstsq(local[keep], vals[keep] / g, rcond=None)[0]
                fit /= np.linalg.norm(fit)
            world = np.array(si.to_world(m.Vector3f(*fit)), dtype=np.float64)
            assert np.abs(world - got["q.xml"][k]).max() < 1e-3, (k, world, got["q.xml"][k])


def test_mikktspace_tangents_follow_u_and_the_handedness_the_mapping(tmp_path):
    """:func:`allfreq.mesh.tangent_space` on a quad: the tangent along increasing ``u``, the handedness +1 for the
    unmirrored mapping and −1 for the mirrored one, whose bitangent still points up the image; a mirrored glTF
    quad with and without ``TANGENT`` then perturbs alike."""
    v = np.array([[-1, 0, -1], [1, 0, -1], [1, 0, 1], [-1, 0, 1]], float)
    f = np.array([[0, 2, 1], [0, 3, 2]])
    n = np.tile([0.0, 1.0, 0.0], (4, 1))
    for mirrored in (False, True):
        u = (1 - v[:, 0]) / 2 if mirrored else (v[:, 0] + 1) / 2
        t, w = tangent_space(v, f, n, np.stack([u, (v[:, 2] + 1) / 2], 1))
        np.testing.assert_allclose(t, np.tile([-1.0 if mirrored else 1.0, 0, 0], (4, 1)), atol=1e-12)
        np.testing.assert_array_equal(w, -1.0 if mirrored else 1.0)
        np.testing.assert_allclose(w[:, None] * np.cross(n, t), np.tile([0, 0, -1.0], (4, 1)), atol=1e-12)
    _marked_map(tmp_path / "n.png")
    _quad_gltf(tmp_path / "a.gltf", True, mirrored=True)
    _quad_gltf(tmp_path / "b.gltf", False, mirrored=True)
    xz = np.random.default_rng(5).uniform(-0.9, 0.9, (40, 2))
    xz = xz[np.all(np.abs(xz) > 0.06, axis=1)]
    a, b = (_perturbed_at(load_scene(tmp_path / x), xz) for x in ("a.gltf", "b.gltf"))
    np.testing.assert_allclose(a, b, atol=FRAME_ATOL)


def test_the_tails_mean_shadowing_and_the_irradiance_from_moments():
    """:func:`allfreq.normalmap.tail_factor` is its integral (Monte Carlo); :func:`allfreq.normalmap.irradiance`
    from a light's moments is the order-3 spherical-harmonic irradiance (:mod:`allfreq.sh`) and, for a uniform
    light, π."""
    from allfreq import envmap, sh

    rng = np.random.default_rng(6)
    w = _hemisphere(rng, 2_000_000)
    for cd in (1.0, 0.9, 0.6, 0.2):
        n2 = np.array([math.sqrt(1 - cd * cd), 0.0, cd])
        est = 2 * np.mean(np.maximum(w @ n2, 0) * normalmap.terminator(w[:, 2], cd))  # (2π / π) · mean
        assert abs(float(normalmap.tail_factor(cd)) - est) < TAIL_TOL, (cd, est)
    cube = envmap.load("builtin:sky").to_cube(16)
    m = normalmap.light_moments(cube)
    c = sh.project_cube(cube, 3)
    nrm = rng.normal(size=(20, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    bands = np.array([math.pi] + [2 * math.pi / 3] * 3 + [math.pi / 4] * 5)
    np.testing.assert_allclose(normalmap.irradiance(m, nrm), (sh.basis(nrm, 3) * bands) @ c, rtol=1e-9, atol=1e-12)
    ones = normalmap.light_moments(np.ones((6, 16, 16, 3)))
    np.testing.assert_allclose(normalmap.irradiance(ones, nrm), math.pi, rtol=1e-9)


@pytest.mark.parametrize("what, words", [("missing", "does not exist"), ("truncated", "truncated"),
                                         ("one channel", "needs three")])
@pytest.mark.parametrize("fmt", ["xml", "gltf", "obj"])
def test_a_bad_normal_map_is_one_line_and_exit_2_with_nothing_written(tmp_path, capsys, what, words, fmt):
    """A normal map that is missing, truncated or has one channel: ``precompute`` says so in one line, exits 2
    and writes no ``.prt``."""
    if what == "one channel":
        write_png_u8(tmp_path / "n.png", np.full((8, 8), 128, np.uint8))
    elif what == "truncated":
        _texel_map(tmp_path / "full.png", [0.5, 0.5, 1.0], 32)
        (tmp_path / "n.png").write_bytes((tmp_path / "full.png").read_bytes()[:60])
    if fmt == "xml":
        src = mitsuba_xml.write_xml(tmp_path / "s.xml", {"type": "scene", "r": {
            "type": "rectangle", "bsdf": {"type": "normalmap", "normalmap": {"type": "bitmap", "filename": "n.png",
                                                                             "raw": True},
                                          "bsdf": {"type": "diffuse"}}}})
    elif fmt == "gltf":
        src = tmp_path / "s.gltf"
        _quad_gltf(src, True)
    else:
        src = tmp_path / "s.obj"
        src.write_text("mtllib s.mtl\nusemtl m\nv -1 0 -1\nv 1 0 -1\nv 1 0 1\nvt 0 0\nvt 1 0\nvt 1 1\nvn 0 1 0\n"
                       "f 1/1/1 3/3/1 2/2/1\n")
        (tmp_path / "s.mtl").write_text("newmtl m\nKd 0.5 0.5 0.5\nnorm n.png\n")
    code, out, err = run_cli(["precompute", str(src), "--out", str(tmp_path / "s.prt"), "--quiet"], capsys)
    assert code == 2, (out, err)
    lines = [x for x in err.strip().splitlines() if x.startswith("allfreq:")]
    assert len(lines) == 1 and words in lines[0], err
    assert not (tmp_path / "s.prt").exists()


#: render's compiled frame pass against the numpy functions it fuses: the same float64 arithmetic in another
#: order (measured 4e-15).
KERNEL_ATOL = 1e-9


@pytest.mark.parametrize("role, convention", [("normal", "gltf"), ("normal", "mitsuba"), ("bump", "mitsuba")])
def test_renders_frame_pass_is_perturb_equivalent_view_and_tail_scales(rng, role, convention):
    """:func:`allfreq.normalmap.frame_terms` (one compiled pass at render's hits) against :func:`perturb`,
    :func:`equivalent_view`, :func:`tail_scales` and the sharp lights' terminator term, on a random sphere patch
    with a random map, a sky's moments and views from every side (mirrored normals included)."""
    from allfreq import envmap
    from allfreq.bench.textured import bumps_height, uv_sphere

    v, f, n, uv = uv_sphere(12, 24)
    t, w = tangent_space(v, f, n, uv)
    texels = normalmap.normal_map_from_height(bumps_height(32, 3), 0.08) if role == "normal" else \
        np.repeat(np.round(255 * bumps_height(32, 3)).astype(np.uint8)[..., None], 3, axis=2)
    tex = Texture(texels, srgb=False, role=role, convention=convention, factor=0.2 if role == "bump" else 1.0)
    m = 400
    tri = rng.integers(0, len(f), m)
    bu, bv = rng.uniform(0, 0.5, m), rng.uniform(0, 0.5, m)
    at = lambda a: interpolate(a, tri, f, bu, bv)  # noqa: E731
    nrm, tng, uvh = at(n), at(t), at(uv)
    views = rng.normal(size=(m, 3))
    views /= np.linalg.norm(views, axis=1, keepdims=True)
    views[np.sum(views * nrm, axis=1) < 0] *= -1  # the side the surface faces
    der = normalmap.face_derivatives(v, f, uv)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    fn /= np.linalg.norm(fn, axis=1, keepdims=True)
    mom = normalmap.light_moments(envmap.load("builtin:sky").to_cube(16))
    dirs = rng.normal(size=(5, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    vis = rng.uniform(0, 1, (m, 5))
    got_vis = vis.copy()
    fp = np.full(m, 0.01)
    p, tp, e, dif, glo = normalmap.frame_terms(tex, uvh, fp, nrm, tng, views, tri, bu, bv, f, w, der, fn, mom, dirs,
                                               got_vis)
    hand = at(w[:, None])[:, 0]
    p2, t2 = normalmap.perturb(tex, uvh, fp, nrm, tng, hand, der[tri], fn[tri], views)
    n0 = nrm / np.linalg.norm(nrm, axis=1, keepdims=True)
    d2, g2 = normalmap.tail_scales(tex, mom, n0, p2)
    np.testing.assert_allclose(p, p2, atol=KERNEL_ATOL)
    np.testing.assert_allclose(tp, t2, atol=KERNEL_ATOL)
    np.testing.assert_allclose(e, normalmap.equivalent_view(n0, p2, views), atol=KERNEL_ATOL)
    np.testing.assert_allclose(dif, d2, atol=KERNEL_ATOL)
    np.testing.assert_allclose(glo, g2, atol=KERNEL_ATOL)
    if convention == "mitsuba":
        c = n0 @ dirs.T
        want = vis * np.where(c > 0, normalmap.terminator(c, np.sum(p2 * n0, axis=1)[:, None]), 0.0)
        np.testing.assert_allclose(got_vis, want, atol=KERNEL_ATOL)
        assert (np.sum(p2 * views, axis=1) > 0).all()
    else:
        np.testing.assert_array_equal(got_vis, vis)


def test_the_moments_of_an_m_term_light_are_its_cubes():
    """:func:`allfreq.normalmap.sparse_moments` (Haar coefficients of the moments' functions, gathered) equals
    :func:`light_moments` of the M-term light's cube, and of the whole cube when every coefficient is kept."""
    from allfreq import envmap, wavelet

    cube = envmap.load("builtin:sky").to_cube(16)
    for m in (60, 6 * 16 * 16):
        sp = wavelet.select(cube, m)
        np.testing.assert_allclose(normalmap.sparse_moments(sp), normalmap.light_moments(sp.to_cube()), rtol=1e-5,
                                   atol=1e-6 * np.abs(normalmap.light_moments(cube)).max())
    np.testing.assert_allclose(normalmap.sparse_moments(wavelet.select(cube, 6 * 16 * 16)),
                               normalmap.light_moments(cube), rtol=1e-5, atol=1e-5)


#: The issue's bound on a normal-mapped object against Mitsuba 3 (object pixels, direct light).
MITSUBA_RELIEF_TOL = 0.06
#: The issue's bound on a glTF asset with base-colour, normal, metallic-roughness and occlusion maps against its
#: own ``reference --per-pixel``.
GLTF_ASSET_TOL = 0.05
#: A gold roughconductor with a textured alpha against Mitsuba (the issue names no number: the normal map's 6% at
#: full size, where it measured 4.6%; the quick run's 96 × 72 pixels at 256 samples measured 5.4%, and its
#: reference 3.6% from Mitsuba): the per-pixel terms exact, the tail's three roughness levels, no window for the
#: α 0.15 stripe.
ALPHA_QUICK_TOL = 0.07


def test_the_relief_suites_quick_rows_meet_the_issues_targets(quick_rows):
    """``allfreq bench relief --quick``: the textured diffuse and the rough conductor wrapped in ``normalmap``
    against Mitsuba 3 (the issue's 6%), the transport's bytes unchanged by the map; the glTF asset with all four
    maps against its own exact reference (the issue's 5%)."""
    rows = {r["case"]: r for r in quick_rows("relief") if "case" in r}
    if not rows:
        pytest.skip("Mitsuba's llvm variant does not run here")
    for case in ("normalmap around the textured diffuse", "normalmap around roughconductor GGX α 0.3"):
        assert rows[case]["object_rel_l2"] <= MITSUBA_RELIEF_TOL, rows[case]
        assert rows[case]["mitsuba_unmapped_vs_mapped"] > 3 * rows[case]["object_rel_l2"]  # the map matters
    assert rows["normalmap around the textured diffuse"]["bytes_per_vertex_mapped_over_plain"] <= 1.0
    asset = rows["glTF asset: base colour, normal, metallic-roughness and occlusion maps"]
    assert asset["render_vs_own_reference"] <= GLTF_ASSET_TOL, asset
    alpha = rows["roughconductor (gold) with a textured alpha"]
    assert alpha["object_rel_l2"] <= ALPHA_QUICK_TOL and alpha["reference_vs_mitsuba"] <= ALPHA_QUICK_TOL, alpha
