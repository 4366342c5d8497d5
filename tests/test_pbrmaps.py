"""glTF's per-pixel PBR maps (issue 40): a ``metallicRoughnessTexture`` renders as the materials it mixes, an
``occlusionTexture`` darkens the environment's light and not the sharp lights (as glTF viewers apply it), and
``info`` says both."""

from __future__ import annotations

import numpy as np
import pytest

from allfreq import relight, render
from allfreq.bench import textured
from allfreq.envmap import ConstantEnvironment, SunEnvironment
from allfreq.images import write_png_u8
from allfreq.precompute import Settings, precompute
from allfreq.texture import first

from conftest import run_cli

#: The settings of these small scenes: a 16-ring sphere, a 16² cube, 16² BRDF maps, no refinement, no bounce.
SETTINGS = dict(cube=16, terms=4, keep=64, refine="off", bounces=0, brdf_resolution=16)
SIZE = (96, 72)
#: The occlusion identity ``img(occ; sky + sun) = occ · img(sky + sun) + (1 − occ) · img(sun)`` holds to float32
#: arithmetic: the occlusion is one factor on the environment's light (the tail and the window), the sun's term
#: is untouched.
OCCLUSION_RTOL = 1e-4
#: A half-metal, half-dielectric texture against the two uniform materials, each on its own half's pixels (away
#: from the seam's bilinear band): the textured object's tail is a sum of colour parts over light maps shared by
#: the parts, the uniform ones each their own factorization; both against their exact references are a few %,
#: so the two differ by about as much (measured 1.3% on the metal part, 1.9% on the dielectric part).
HALVES_TOL = 0.05


def _sphere(folder, maps: dict, factors: dict | None = None, name: str = "a"):
    """The bench's textured sphere as glTF with ``maps`` (``{key: (array, extra)}``, written as PNGs), its
    material's factors updated with ``factors``; the loaded scene."""
    import json

    write_png_u8(folder / "body.png", textured.feature_texture(64))
    files = {}
    for key, (img, extra) in maps.items():
        write_png_u8(folder / f"{name}_{key}.png", img)
        files[key] = (f"{name}_{key}.png", extra)
    v, f, n, uv = textured.uv_sphere(16, 32)
    src = folder / f"{name}.gltf"
    textured.write_gltf(src, v, f, n, uv, "body.png", files)
    if factors:
        doc = json.loads(src.read_text())
        doc["materials"][0]["pbrMetallicRoughness"].update(factors)
        src.write_text(json.dumps(doc))
    out = folder / f"{name}.prt"
    precompute(src, out, Settings(**SETTINGS), quiet=True)
    return relight.load(out), out


def _camera():
    return render.Camera.look_at([0.0, 1.2, 2.4], [0.0, 0.8, 0.0], (0, 1, 0), 40.0, SIZE)


def _sphere_pixels(p, cam):
    d = cam.rays().reshape(-1, 3)
    tri = p.backend.intersect(np.broadcast_to(cam.origin, d.shape), d).tri.reshape(SIZE[1], SIZE[0])
    m = tri >= 0
    for dy, dx in ((0, 1), (0, -1), (1, 0), (-1, 0)):
        m &= np.roll(m, (dy, dx), axis=(0, 1))
    return m


def _grey(value: float, s: int = 16) -> np.ndarray:
    return np.full((s, s, 3), round(255 * value), np.uint8)


def _render(p, light, cam):
    return render.render_prt(p, cam, p.relight(light), light, spp=1, background=False)


@pytest.mark.parametrize("roughness", [0.6, 0.3])
def test_occlusion_darkens_the_environments_light_and_not_the_sun(tmp_path, capsys, roughness):
    """A constant occlusion texel ``o`` (strength 1) under a uniform sky and a sun: the picture is ``o`` times the
    unoccluded one plus ``1 − o`` times the sun's own, on every pixel; and ``info`` says the occlusion meets the
    environment's light only. Roughness 0.3 (GGX α 0.09) has the near-mirror window: its light is the
    environment's too."""
    o = 0.4
    mr = _grey(roughness)
    mr[..., 2] = 0  # metallic 0
    plain, _ = _sphere(tmp_path, {"metallicRoughnessTexture": (mr, {})}, name="plain")
    occl, out = _sphere(tmp_path, {"metallicRoughnessTexture": (mr, {}), "occlusionTexture": (_grey(o), {})},
                        name="occl")
    assert first(occl.objects[0].textures, "occlusion") is not None
    assert first(plain.objects[0].textures, "occlusion") is None
    cam = _camera()
    sky = ConstantEnvironment((0.3, 0.35, 0.45))
    sun = relight.Lighting(SunEnvironment(sky, [[0.4, 0.8, 0.5]], [[2.0, 1.8, 1.5]]), 200)
    alone = relight.Lighting(SunEnvironment(ConstantEnvironment((0.0, 0.0, 0.0)), [[0.4, 0.8, 0.5]],
                                            [[2.0, 1.8, 1.5]]), 200)
    a, b, c = _render(occl, sun, cam), _render(plain, sun, cam), _render(plain, alone, cam)
    assert (plain.lobe_windows()[0] > 0) == (roughness < 0.5)
    m = _sphere_pixels(plain, cam)
    o_read = round(o * 255) / 255
    want = o_read * b + (1.0 - o_read) * c
    assert 0.2 * b[m].mean() < c[m].mean() < 0.8 * b[m].mean()  # the sun and the sky both matter
    err = np.abs(a - want)[m].max() / b[m].max()
    print(f"occlusion identity: max error {err:.2e} of the picture's peak")
    assert err < OCCLUSION_RTOL, err
    code, text, _ = run_cli(["info", str(out)], capsys)
    assert code == 0 and "occlusion" in text and "sharp lights" in text, text


def test_a_half_metal_texture_renders_as_the_two_materials(tmp_path):
    """Metal where u < ¾, a dielectric beyond (the camera sees u from about ½ to 1), roughness 0.5 everywhere:
    each part's pixels against the uniform material (metallicFactor 1 or 0) under the same light."""
    s = 64
    mr = _grey(0.5, s)
    mr[:, : 3 * s // 4, 2] = 255
    mr[:, 3 * s // 4:, 2] = 0
    mixed, _ = _sphere(tmp_path, {"metallicRoughnessTexture": (mr, {})}, name="mixed")
    metal, _ = _sphere(tmp_path, {}, {"metallicFactor": 1.0, "roughnessFactor": 0.5}, name="metal")
    dielectric, _ = _sphere(tmp_path, {}, {"metallicFactor": 0.0, "roughnessFactor": 0.5}, name="dielectric")
    cam = _camera()
    light = relight.Lighting("builtin:studio", 200)
    img = _render(mixed, light, cam)
    m = _sphere_pixels(mixed, cam)
    d = cam.rays().reshape(-1, 3)
    hit = mixed.backend.intersect(np.broadcast_to(cam.origin, d.shape), d)
    # u of the hit point from its position on the sphere (textured.uv_sphere: φ about +y from +x toward −z)
    pos = cam.origin + hit.t[:, None] * d
    u = (np.arctan2(-(pos[:, 2]), pos[:, 0]) / (2 * np.pi)) % 1.0
    u = u.reshape(SIZE[1], SIZE[0])
    band = 2.0 / s  # the seams' bilinear band (and the wrap at u = 0)
    for name, other, half in (("metal", metal, (u > 0.5) & (u < 0.75 - band)),
                              ("dielectric", dielectric, (u > 0.75 + band) & (u < 1.0 - band))):
        sel = m & half
        assert sel.sum() > 200, (name, sel.sum())
        want = _render(other, light, cam)
        err = float(np.sqrt(((img - want)[sel] ** 2).sum() / (want[sel] ** 2).sum()))
        print(f"{name} half vs the uniform {name}: {err:.2%}")
        assert err < HALVES_TOL, (name, err)


def test_occlusion_strength_zero_is_no_occlusion(tmp_path):
    """glTF's ``strength``: ``1 + s (texel − 1)``; at 0 the map does nothing, at 1 it darkens the picture."""
    plain, _ = _sphere(tmp_path, {}, name="p")
    cam = _camera()
    light = relight.Lighting("builtin:studio", 200)
    b = _render(plain, light, cam)
    m = _sphere_pixels(plain, cam)
    for strength in (0.0, 1.0):
        occl, _ = _sphere(tmp_path, {"occlusionTexture": (_grey(0.25), {"strength": strength})},
                          name=f"s{strength}")
        a = _render(occl, light, cam)
        if strength == 0.0:
            assert np.abs(a - b)[m].max() <= OCCLUSION_RTOL * b[m].max()
        else:
            assert a[m].mean() < 0.9 * b[m].mean()


#: Our rough conductor at a texel's α against Mitsuba's ``roughconductor`` with that textured ``alpha``
#: (``mi.BSDF.eval``, RGB): the same model, float64 against float32, the texel decoded from sRGB by both
#: (measured 1.5e-6 with GGX, 7.7e-6 with Beckmann).
ALPHA_EVAL_RTOL = 1e-4


@pytest.mark.parametrize("distribution", ["ggx", "beckmann"])
def test_a_textured_alpha_evaluates_as_mitsubas(tmp_path, rng, distribution):
    """A gold ``roughconductor`` whose ``alpha`` is an 8-bit sRGB bitmap (Mitsuba decodes it: ``raw`` false),
    read by our XML reader: the object's roughness texture at the hit's (u, v), and the conductor evaluated at
    that α (:meth:`allfreq.brdf.microfacet.RoughConductor.eval_alpha`), against Mitsuba's ``eval`` at 200 random
    direction pairs."""
    from allfreq.bench import mitsuba_xml
    from allfreq.formats import load_scene
    from allfreq.formats.mitsuba import scalar_variant
    from allfreq.texture import TexturedBRDF

    write_png_u8(tmp_path / "alpha.png", np.full((4, 4, 3), 160, np.uint8))
    bsdf = {"type": "roughconductor", "distribution": distribution, "material": "Au",
            "alpha": {"type": "bitmap", "filename": "alpha.png"}}
    xml = mitsuba_xml.write_xml(tmp_path / "a.xml", {"type": "scene", "s": {"type": "rectangle", "bsdf": bsdf}})
    sc = load_scene(xml)
    obj = sc.objects[0]
    rough = first(obj.textures, "roughness")
    assert rough is not None
    mat = TexturedBRDF(obj.brdf, None, False, None, rough)
    d = rng.normal(size=(400, 3))
    d[:, 2] = np.abs(d[:, 2])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    views, lights = d[:200], d[200:]
    with scalar_variant() as m:
        scene = m.load_file(str(xml))
        si = scene.ray_intersect(m.Ray3f(m.Point3f(0.1, 0.2, 5.0), m.Vector3f(0.0, 0.0, -1.0)))
        b, ctx = si.bsdf(), m.BSDFContext()
        theirs = np.zeros((200, 3))
        for i, (v, lt) in enumerate(zip(views, lights, strict=True)):
            si.wi = m.Vector3f(*v)
            theirs[i] = np.array(b.eval(ctx, si, m.Vector3f(*lt)))
        uv = np.array(si.uv, dtype=np.float64)
    colour = mat.colour(np.tile(uv, (200, 1)), None, None, 200)
    mine = mat.eval(lights, views, colour) * lights[:, 2:3]
    floor = 1e-3 * np.abs(theirs).max()
    err = np.abs(mine - theirs) / np.maximum(np.abs(theirs), floor)
    print(f"{distribution}: α {colour[0, 4]:.4f}, max relative error {err.max():.2e}")
    assert err.max() < ALPHA_EVAL_RTOL, err.max()
