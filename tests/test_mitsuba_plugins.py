"""Mitsuba 3 plugins real scenes use: ``blendbsdf``, the ``directional`` sun, ``mask`` cut-outs, and the one-line
refusal of what allfreq cannot precompute (local lights, dielectrics). Each is held to Mitsuba's own evaluation."""

from __future__ import annotations

import numpy as np
import pytest

from allfreq import brdf, relight, render
from allfreq.bench import mitsuba_xml
from allfreq.formats import load_scene
from allfreq.images import write_png_u8
from allfreq.precompute import Settings, precompute
from allfreq.visibility import make_backend
from allfreq.visibility.cutout import CutoutBackend, Cutouts
from test_plastic import MITSUBA_EVAL_RTOL, _close, _directions, _mitsuba_eval

from conftest import run_cli

#: A sphere lit by a sun alone, object pixels against Mitsuba 3 ``direct``: the tabulated BRDF's error (1–2%), the
#: visibility bits at the terminator, Mitsuba's noise at 256 spp (under 1% for a sun: one light sample a path).
SUN_TOL = 0.03
#: The sphere under a cut-out plane, floor pixels against Mitsuba: the shadow's edges fall between the floor's
#: vertices (the visibility bits are interpolated), Mitsuba's noise; measured 5.6%.
CUTOUT_TOL = 0.10


def test_blend_eval_is_mitsubas():
    """``blendbsdf`` of a diffuse and a rough plastic at weight 0.3, on the eval grid of the plastic test."""
    wi, wo = _directions()
    theirs = _mitsuba_eval({"type": "blendbsdf", "weight": 0.3,
                            "bsdf_0": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.2, 0.5, 0.7]}},
                            "bsdf_1": {"type": "roughplastic", "distribution": "ggx", "alpha": 0.2, "int_ior": 1.5,
                                       "ext_ior": 1.0}}, wi, wo)
    ours = brdf.load({"type": "blendbsdf", "weight": 0.3, "bsdf_0": "diffuse:reflectance=[0.2,0.5,0.7]",
                      "bsdf_1": {"type": "plastic", "alpha": 0.2, "int_ior": 1.5}}).eval(wi, wo)
    assert _close(ours, theirs) <= MITSUBA_EVAL_RTOL


def test_blend_parts_at_any_weight(rng):
    """A blend's colour parts at a weight ``w`` and colour ``c`` are the blend built with that weight and colour."""
    spec = {"type": "blendbsdf", "weight": 0.4, "coloured": "bsdf_1", "bsdf_0": "roughconductor:alpha=0.3",
            "bsdf_1": "plastic:alpha=0.2,nonlinear=true"}
    model = brdf.load(spec)
    dec = model.colour_parts()
    assert dec.key == "bsdf_1.diffuse_reflectance"
    wi, wo = (np.abs(rng.normal(size=(500, 3))) for _ in range(2))
    wi /= np.linalg.norm(wi, axis=1, keepdims=True)
    wo /= np.linalg.norm(wo, axis=1, keepdims=True)
    for w, c in ((0.0, [0.9, 0.1, 0.4]), (0.7, [0.3, 0.3, 0.8])):
        want = brdf.load(spec | {"weight": w, "bsdf_1": spec["bsdf_1"] + f",diffuse_reflectance={c}".replace(" ", "")})
        np.testing.assert_allclose(dec.eval(wi, wo, np.array(c), np.array([w] * 500)), want.eval(wi, wo),
                                   rtol=1e-12, atol=1e-14)


def _sphere_scene(folder, bsdf, emitters, spp=256, size=(64, 48), extra=None):
    scene = {"type": "scene", "integrator": {"type": "direct"},
             "sensor": {"type": "perspective", "fov": 35.0, "fov_axis": "x",
                        "to_world": {"look_at": ((0.0, 1.2, 3.5), (0.0, 0.5, 0.0), (0, 1, 0))},
                        "film": {"type": "hdrfilm", "width": size[0], "height": size[1], "pixel_format": "rgb",
                                 "rfilter": {"type": "box"}},
                        "sampler": {"type": "independent", "sample_count": spp}},
             **emitters,
             "ball": {"type": "sphere", "center": (0.0, 0.6, 0.0), "radius": 0.6, "bsdf": bsdf}}
    scene.update(extra or {})
    return mitsuba_xml.write_xml(folder / "scene.xml", scene)


def _object_pixels(p, cam, k=0):
    d = cam.rays().reshape(-1, 3)
    tri = p.backend.intersect(np.broadcast_to(cam.origin, d.shape), d).tri.reshape(cam.height, cam.width)
    a, b = p.objects[k].meta["face_range"]
    m = (tri >= a) & (tri < b)
    for sh in ((0, 1), (0, -1), (1, 0), (-1, 0)):
        m &= np.roll((tri >= a) & (tri < b), sh, axis=(0, 1))
    return m


@pytest.mark.skipif(not mitsuba_xml.available(), reason="Mitsuba's llvm_ad_rgb variant does not run here")
def test_a_directional_sun_alone_renders_as_mitsuba(tmp_path):
    """A blend of a rough conductor and a rough plastic lit by a ``directional`` emitter alone: the sun is an
    exact sharp light (its own direction and irradiance), and ``render`` and ``reference`` match Mitsuba."""
    bsdf = {"type": "blendbsdf", "weight": 0.4, "bsdf_0": {"type": "roughconductor", "distribution": "ggx",
                                                           "alpha": 0.3},
            "bsdf_1": {"type": "roughplastic", "distribution": "ggx", "alpha": 0.3,
                       "diffuse_reflectance": {"type": "rgb", "value": [0.7, 0.3, 0.2]}}}
    sun = {"type": "directional", "direction": [-0.4, -0.8, -0.5], "irradiance": {"type": "rgb", "value": [3, 2.5, 2]}}
    xml = _sphere_scene(tmp_path, bsdf, {"sun": sun})
    want = mitsuba_xml.render(xml)
    sc = load_scene(xml)
    env = sc.environment
    assert len(env.suns) == 1 and np.allclose(env.suns[0][0], -np.array([-0.4, -0.8, -0.5]) / np.linalg.norm(
        [-0.4, -0.8, -0.5]))
    p = relight.load(precompute(sc, tmp_path / "s.prt", Settings(cube=16, keep=64, refine="off"), quiet=True).path)
    light = relight.Lighting(env.load(), 200)
    tr = p.relight(light)
    assert tr.sharp_count == 1 and np.allclose(tr.light_power[0], [3, 2.5, 2])
    cam = render.Camera.look_at((0.0, 1.2, 3.5), (0.0, 0.5, 0.0), (0, 1, 0), 35.0, (64, 48))
    img = render.render_prt(p, cam, tr, light, background=False)
    ref = render.reference(p, cam, light, per_pixel=True, background=False, quiet=True, bounces=0)
    m = _object_pixels(p, cam)
    for name, got in (("render", img), ("reference", ref)):
        err = np.linalg.norm(got[m] - want[m]) / np.linalg.norm(want[m])
        assert err < SUN_TOL, (name, err)


def _holes_texture(path, size=64):
    """A plate's opacity: 1 with a grid of round holes (0)."""
    y, x = np.mgrid[0:size, 0:size]
    step = size // 4
    holes = ((y % step - step / 2) ** 2 + (x % step - step / 2) ** 2) < (0.3 * step) ** 2
    write_png_u8(path, np.repeat(np.where(holes, 0, 255)[..., None], 3, axis=2).astype(np.uint8))


def test_cut_out_rays_pass_through_the_holes_as_brute_force_finds_them(tmp_path):
    """The cut-out wrapper against a brute-force answer: a plate with holes over a floor; rays straight down hit
    the floor exactly where the plate's opacity at their (u, v) is a hole, the plate elsewhere."""
    _holes_texture(tmp_path / "holes.png")
    xml = mitsuba_xml.write_xml(tmp_path / "p.xml", {
        "type": "scene",
        "plate": {"type": "rectangle", "to_world": {"translate": (0, 1, 0), "rotate": ("x", -90.0)},
                  "bsdf": {"type": "mask", "opacity": {"type": "bitmap", "filename": "holes.png", "raw": True,
                                                       "filter_type": "nearest"},
                           "nested": {"type": "diffuse"}}},
        "floor": {"type": "rectangle", "to_world": {"scale": 3.0, "rotate": ("x", -90.0)},
                  "bsdf": {"type": "diffuse"}}})
    sc = load_scene(xml)
    cut = Cutouts.of(sc.faces, sc.uvs, [(o.face_range, o.textures) for o in sc.objects])
    assert cut is not None and cut.face_texture[:2].tolist() == [0, 0] and (cut.face_texture[2:] == -1).all()
    be = make_backend(sc.vertices, sc.faces, "embree", cutouts=cut)
    assert isinstance(be, CutoutBackend)
    rng = np.random.default_rng(1)
    xz = rng.uniform(-0.95, 0.95, (4000, 2))
    o = np.stack([xz[:, 0], np.full(4000, 2.0), xz[:, 1]], axis=1)
    d = np.tile([0.0, -1.0, 0.0], (4000, 1))
    hits = be.intersect(o, d)
    # the plate's (u, v) at x, z (Mitsuba's rectangle: u = (x + 1) / 2, v = (y + 1) / 2 before the rotation)
    uv = np.stack([(xz[:, 0] + 1) / 2, (-xz[:, 1] + 1) / 2], axis=1)
    tex = sc.objects[0].textures[0]
    hole = tex.sample(uv)[:, 0] < 0.5
    on_floor = hits.tri >= sc.objects[1].face_range[0]
    assert 0.1 < hole.mean() < 0.5
    np.testing.assert_array_equal(on_floor, hole)
    np.testing.assert_allclose(hits.t, np.where(hole, 2.0, 1.0), atol=1e-5)
    occ = be.occluded(np.stack([xz[:, 0], np.full(4000, 0.5), xz[:, 1]], 1), -d)  # upward from under the plate
    np.testing.assert_array_equal(occ, ~hole)


@pytest.mark.skipif(not mitsuba_xml.available(), reason="Mitsuba's llvm_ad_rgb variant does not run here")
def test_a_cut_out_plate_casts_its_holes_shadows_as_mitsuba(tmp_path):
    """A ``mask`` plate with holes between a sun and the floor: the floor's light comes through the holes, as in
    Mitsuba's render of the same file with ``volpath`` (max_depth 2: direct light). Mitsuba's ``direct`` and
    ``path`` integrators let camera rays through a mask but not shadow rays (their shadow of the plate is solid; its
    documentation recommends ``volpath`` for masks)."""
    _holes_texture(tmp_path / "holes.png")
    sun = {"type": "directional", "direction": [0.0, -1.0, -0.2], "irradiance": {"type": "rgb", "value": 2.0}}
    plate = {"type": "rectangle", "to_world": {"translate": (0, 0.8, 0), "scale": 0.8, "rotate": ("x", -90.0)},
             "bsdf": {"type": "mask", "opacity": {"type": "bitmap", "filename": "holes.png", "raw": True},
                      "nested": {"type": "diffuse"}}}
    floor = {"type": "rectangle", "to_world": {"scale": 2.0, "rotate": ("x", -90.0)}, "bsdf": {"type": "diffuse"}}
    xml = mitsuba_xml.write_xml(tmp_path / "c.xml", {
        "type": "scene", "integrator": {"type": "volpath", "max_depth": 2},
        "sensor": {"type": "perspective", "fov": 50.0, "fov_axis": "x",
                   "to_world": {"look_at": ((0.0, 2.6, 1.6), (0.0, 0.0, 0.0), (0, 1, 0))},
                   "film": {"type": "hdrfilm", "width": 64, "height": 48, "pixel_format": "rgb",
                            "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 256}},
        "sun": sun, "plate": plate, "floor": floor})
    want = mitsuba_xml.render(xml)
    sc = load_scene(xml)
    p = relight.load(precompute(sc, tmp_path / "c.prt", Settings(cube=32, keep=64, max_vertices=12000),
                                quiet=True).path)
    light = relight.Lighting(sc.environment.load(), 200)
    cam = render.Camera.look_at((0.0, 2.6, 1.6), (0.0, 0.0, 0.0), (0, 1, 0), 50.0, (64, 48))
    img = render.render_prt(p, cam, p.relight(light), light, background=False)
    m = _object_pixels(p, cam, 1)
    assert m.sum() > 200
    err = np.linalg.norm(img[m] - want[m]) / np.linalg.norm(want[m])
    assert err < CUTOUT_TOL, err
    # the holes' light is there: the floor under the plate is not one uniform shadow
    under = m & (np.abs(np.arange(64)[None, :] - 32) < 12) & (np.abs(np.arange(48)[:, None] - 24) < 10)
    assert np.ptp(img[under].sum(axis=1)) > 0.5 * want[under].sum(axis=1).max()


#: A checker cut-out's shadow on a diffuse floor under a sun alone, against its closed form ``ρ/π E cos θ · lit``:
#: the reference's shadow rays are exact away from the squares' edges (float32 rays; measured 2e-8 of the peak).
CHECKER_REFERENCE_RTOL = 1e-4
#: ``render`` reads the sun's visibility from each vertex's bits on the ``vis_cube`` (a texel of 90° / 32): its
#: shadow edges are soft over the texel's footprint on the floor (measured beyond it: 4.8%, 3.4%, 3.4%, 2.8% from
#: the closed form at 8k, 14k (here), 20k and 80k floor vertices; 17–29% within 1–2 pixels of an edge), and its
#: energy is the closed form's (measured 0.9998×).
CHECKER_RENDER_TOL = 0.05
CHECKER_ENERGY_TOL = 0.02


def test_a_checker_cut_out_casts_the_checkers_projection(tmp_path):
    """A plate at y = 0.8 cut out by Mitsuba's ``checkerboard`` (4 × 4 squares a unit of uv, the odd ones holes)
    above a diffuse floor, lit by a tilted sun alone; a camera between them looks down at the floor. A floor point
    is lit where the ray toward the sun passes a hole or misses the plate: its radiance is ``ρ/π E cos θ``, else 0."""
    sun_to = np.array([0.35, 1.0, 0.25])
    sun_to /= np.linalg.norm(sun_to)
    e, rho = 2.0, 0.5
    plate = {"type": "rectangle", "to_world": {"translate": (0, 0.8, 0), "scale": 0.8, "rotate": ("x", -90.0)},
             "bsdf": {"type": "mask", "opacity": {"type": "checkerboard", "color0": 1.0, "color1": 0.0,
                                                  "to_uv": {"scale": 4.0}},
                      "nested": {"type": "diffuse"}}}
    floor = {"type": "rectangle", "to_world": {"scale": 2.0, "rotate": ("x", -90.0)},
             "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": rho}}}
    sun = {"type": "directional", "direction": (-sun_to).tolist(), "irradiance": {"type": "rgb", "value": e}}
    xml = mitsuba_xml.write_xml(tmp_path / "c.xml", {"type": "scene", "integrator": {"type": "direct"},
                                                      "sun": sun, "plate": plate, "floor": floor})
    sc = load_scene(xml)
    p = relight.load(precompute(sc, tmp_path / "c.prt", Settings(max_vertices=14000),
                                quiet=True).path)
    light = relight.Lighting(sc.environment.load(), 200)
    cam = render.Camera.look_at((0.0, 0.5, 0.0), (0.0, 0.0, 0.0), (0, 0, -1), 60.0, (64, 64))
    d = cam.rays().reshape(-1, 3)
    hit = p.backend.intersect(np.broadcast_to(cam.origin, d.shape), d)
    assert (hit.tri >= p.objects[1].meta["face_range"][0]).all()  # the floor fills the frame
    pts = cam.origin + hit.t[:, None] * d
    q = pts + (0.8 / sun_to[1]) * sun_to  # where the ray toward the sun meets the plate's plane

    def lit_at(q):
        u, v = 4 * (q[:, 0] / 0.8 + 1) / 2, 4 * (-q[:, 2] / 0.8 + 1) / 2  # the rectangle's uv, × to_uv's 4
        inside = (np.abs(q[:, 0]) < 0.8) & (np.abs(q[:, 2]) < 0.8)
        opaque = ((u % 1.0) < 0.5) == ((v % 1.0) < 0.5)
        return ~(inside & opaque)

    lit = lit_at(q).reshape(64, 64)
    want = np.where(lit, rho / np.pi * e * sun_to[1], 0.0)
    assert 0.3 < lit.mean() < 0.7  # the checker's shadow is in the frame
    from scipy import ndimage

    edge = ndimage.distance_transform_edt(lit) + ndimage.distance_transform_edt(~lit)  # pixels to a shadow edge
    interior = edge > 1.5
    ref = render.reference(p, cam, light, per_pixel=True, spp=1, background=False, quiet=True, bounces=0)
    err = np.abs(ref[..., 0] - want)[interior].max() / want.max()
    print(f"checker shadow: reference max error {err:.1e}; lit fraction {lit.mean():.3f}")
    assert err < CHECKER_REFERENCE_RTOL, err
    img = render.render_prt(p, cam, p.relight(light), light, spp=1, background=False)[..., 0]
    texel = np.tan(np.pi / 2 / Settings().vis_cube) * 0.8 / sun_to[1]  # the bits' texel, on the floor
    pixel = 2 * 0.5 * np.tan(np.radians(30)) / 64
    away = edge > texel / pixel
    rel = np.linalg.norm((img - want)[away]) / np.linalg.norm(want[away])
    energy = img.mean() / want.mean()
    print(f"checker shadow: render {rel:.2%} from the closed form beyond {texel / pixel:.1f} pixels of an edge, "
          f"energy {energy:.4f}x")
    assert away.mean() > 0.2 and rel < CHECKER_RENDER_TOL, rel
    assert abs(energy - 1.0) < CHECKER_ENERGY_TOL, energy


@pytest.mark.parametrize("plugin, tag, words", [("point", "emitter", "distant"), ("spot", "emitter", "distant"),
                                                ("dielectric", "bsdf", "transmits")])
def test_what_cannot_be_precomputed_is_one_line_and_exit_2(tmp_path, capsys, plugin, tag, words):
    """A local light or a dielectric: one line that says why, exit 2, nothing written."""
    inner = f'<{tag} type="{plugin}"/>'
    body = inner if tag == "emitter" else f'<shape type="rectangle">{inner}</shape>'
    xml = tmp_path / "x.xml"
    xml.write_text(f'<scene version="3.0.0"><shape type="rectangle"/>{body}</scene>')
    out = tmp_path / "x.prt"
    code, _, err = run_cli(["precompute", str(xml), "--out", str(out)], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and words in err and plugin in err
    assert not out.exists() and not list(tmp_path.glob("*.prt*"))


def test_a_see_through_mask_is_refused(tmp_path, capsys):
    xml = tmp_path / "m.xml"
    xml.write_text('<scene version="3.0.0"><shape type="rectangle"><bsdf type="mask"><float name="opacity" '
                   'value="0.4"/><bsdf type="diffuse"/></bsdf></shape></scene>')
    code, _, err = run_cli(["precompute", str(xml), "--out", str(tmp_path / "m.prt")], capsys)
    assert code == 2 and "see-through" in err
