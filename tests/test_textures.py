"""Textured materials (issue 26): closed forms under a uniform light, the uv orientation of every reader (and of
Mitsuba where it runs), mip-mapping, sRGB decoding, the exact colour split of the reference, the .prt's own copy
of its textures, and bad texture files."""

from __future__ import annotations

import json
import math
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest

from allfreq import relight, render
from allfreq import texture as tx
from allfreq.bench import mitsuba_xml, textured
from allfreq.brdf import load as load_brdf
from allfreq.formats import load_scene
from allfreq.images import write_png_u8
from allfreq.mesh import from_arrays
from allfreq.precompute import Settings, precompute
from allfreq.scene import Scene, SceneObject

from conftest import run_cli

#: Radiance of a white Lambertian surface under the uniform unit light, after the method: the light's face
#: averages are always kept (exact), the transport's values are float16 (relative 2^-11) summed over the face
#: averages of six faces, and the final clamp. Measured below 0.3% on these scenes; 1% bounds it.
UNIFORM_TOL = 0.01
#: Pixels whose centre lies within this distance in (u, v) of a checker edge are left out of a closed-form
#: comparison: the bilinear filter and the pixel's footprint blend the two colours there.
EDGE_MARGIN = 0.03
#: A checkerboard minified to many squares per pixel: the spread of its pixels around the mean (relative). A
#: point-sampled lookup gives the two colours themselves (a spread near 0.55 for 0.7 / 0.2); the pyramid's box
#: filter leaves the samples' own estimate of the mean, measured below 3% here.
MINIFIED_SPREAD = 0.08
C0, C1 = (0.7, 0.6, 0.5), (0.2, 0.25, 0.3)


def _quad(size: float = 2.0, y: float = 0.0):
    """A square at height ``y`` facing +y, uv = ((x + s/2) / s, (z + s/2) / s)."""
    h = size / 2
    v = np.array([[-h, y, -h], [h, y, -h], [h, y, h], [-h, y, h]])
    f = np.array([[0, 2, 1], [0, 3, 2]])
    uv = (v[:, [0, 2]] + h) / size
    return from_arrays(v, f, "quad", normals=np.tile([0.0, 1.0, 0.0], (4, 1)), uvs=uv)


def _checker(scale: float = 2.0, filt: str = "nearest"):
    return tx.Texture(tx.checkerboard(C0, C1), srgb=False, filter=filt, transform=np.diag([scale, scale, 1.0]),
                      source="checkerboard")


def _checker_value(uv: np.ndarray, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """The checkerboard's colour at ``uv`` (Mitsuba's rule) and the distance to the nearest edge."""
    s = (uv * scale) % 1.0
    same = (s[:, 0] < 0.5) == (s[:, 1] < 0.5)
    edge = np.min(np.abs(((s + 0.25) % 0.5) - 0.25), axis=1) / scale
    return np.where(same[:, None], C0, C1), edge


def _prt(tmp_path, objects, name="t.prt", **kw):
    cfg = dict(cube=16, keep=64, bounces=0, refine="off", backend="embree") | kw
    return relight.load(precompute(Scene(objects), tmp_path / name, Settings(**cfg), quiet=True).path)


def test_a_checkerboard_plane_under_a_uniform_light_is_its_texels(tmp_path):
    """A white-transported textured Lambertian plane under L = 1: each pixel's radiance is the texel colour (the
    irradiance π L times 1 / π), checked at the pixel centres' analytic ray-plane hits."""
    tex = _checker(3.0)
    scene = _prt(tmp_path, [SceneObject("floor", _quad(), load_brdf("diffuse:reflectance=1"), textures=[tex])])
    cam = render.Camera.look_at((0.0, 2.0, 0.6), (0.0, 0.0, 0.0), (0, 1, 0), 50, (64, 48))
    light = relight.Lighting("builtin:uniform?value=1", 200)
    img = render.render_prt(scene, cam, scene.relight(light), light, spp=1, background=False).reshape(-1, 3)
    d = cam.rays().reshape(-1, 3)
    t = -cam.origin[1] / d[:, 1]
    p = cam.origin + d * t[:, None]
    uv = (p[:, [0, 2]] + 1.0) / 2.0
    inside = (uv >= 0.01).all(axis=1) & (uv <= 0.99).all(axis=1)
    want, edge = _checker_value(uv, 3.0)
    keep = inside & (edge > EDGE_MARGIN)
    assert keep.sum() > 500
    np.testing.assert_allclose(img[keep], want[keep], rtol=UNIFORM_TOL)


def test_a_textured_sphere_under_a_uniform_light_is_its_texels(tmp_path):
    """The same on a convex sphere (nothing occluded: ∫ cos / π = 1 over each vertex's hemisphere)."""
    v, f, n, uv = textured.uv_sphere(24, 48, 1.0, (0.0, 0.0, 0.0))
    mesh = from_arrays(v, f, "sphere", normals=n, uvs=uv)
    tex = _checker(4.0)
    scene = _prt(tmp_path, [SceneObject("sphere", mesh, load_brdf("diffuse:reflectance=1"), textures=[tex])])
    cam = render.Camera.look_at((0.0, 0.0, 4.0), (0.0, 0.0, 0.0), (0, 1, 0), 35, (64, 64))
    light = relight.Lighting("builtin:uniform?value=1", 200)
    img = render.render_prt(scene, cam, scene.relight(light), light, spp=1, background=False).reshape(-1, 3)
    d = cam.rays().reshape(-1, 3)
    b = d @ cam.origin
    disc = b * b - (cam.origin @ cam.origin - 1.0)
    hit = disc > 0.05  # off the silhouette
    t = -b - np.sqrt(np.maximum(disc, 0.0))
    p = cam.origin + d * t[:, None]
    theta = np.arccos(np.clip(p[:, 1], -1, 1))
    phi = np.mod(np.arctan2(-p[:, 2], p[:, 0]), 2 * math.pi)
    want, edge = _checker_value(np.stack([phi / (2 * math.pi), theta / math.pi], 1), 4.0)
    keep = hit & (edge > EDGE_MARGIN) & (np.abs(p[:, 1]) < 0.9)  # the facets' uv error grows near the poles
    assert keep.sum() > 400  # of the 1,500 the sphere covers: enough to see any misplaced square
    np.testing.assert_allclose(img[keep], want[keep], rtol=UNIFORM_TOL)


def test_a_minified_checkerboard_converges_to_its_mean(tmp_path):
    """256 squares a side on a plane seen from afar: without mip-maps every pixel shows one square's colour; the
    pyramid (bilinear lookups at each sample's footprint) gives the mean, without moiré."""
    tex = _checker(128.0, filt="bilinear")
    scene = _prt(tmp_path, [SceneObject("floor", _quad(), load_brdf("diffuse:reflectance=1"), textures=[tex])])
    cam = render.Camera.look_at((0.0, 6.0, 3.0), (0.0, 0.0, 0.0), (0, 1, 0), 20, (48, 36))
    light = relight.Lighting("builtin:uniform?value=1", 200)
    img = render.render_prt(scene, cam, scene.relight(light), light, spp=4, background=False).reshape(-1, 3)
    hit = (img.sum(axis=1) > 0).reshape(cam.height, cam.width)
    for sh in ((0, 1), (0, -1), (1, 0), (-1, 0)):  # away from the quad's outline (pixels it covers in part)
        hit &= np.roll(hit, sh, axis=(0, 1))
    hit = hit.reshape(-1)
    mean = 0.5 * (np.array(C0) + np.array(C1))
    spread = np.abs(img[hit] - mean) / mean
    assert hit.sum() > 300 and float(np.percentile(spread, 99)) < MINIFIED_SPREAD
    point = tx.Texture(tx.checkerboard(C0, C1), srgb=False, mipmap=False, transform=np.diag([128.0, 128.0, 1.0]))
    rng = np.random.default_rng(1)
    samples = point.sample(rng.random((2000, 2)))  # the same texture point-sampled: the two colours, no mean
    assert float(np.median(np.abs(samples - mean) / mean)) > 0.4


def _numpy_trilinear(tex: tx.Texture, uv: np.ndarray, footprint: np.ndarray) -> np.ndarray:
    """The obviously-correct lookup the compiled one is held to: every sample's two levels, bilinear in numpy."""
    levels = tex.levels()
    w, h = tex.size
    lam = np.clip(np.log2(np.maximum(footprint * max(w, h), 1e-30)), 0, len(levels) - 1)
    out = np.zeros((uv.shape[0], 3))
    for p in range(uv.shape[0]):
        lo = int(lam[p])
        for lv, wt in ((lo, 1 - (lam[p] - lo)), (lo + 1, lam[p] - lo)):
            if lv >= len(levels) or wt <= 0:
                continue
            img = levels[lv]
            x, y = uv[p, 0] * img.shape[1] - 0.5, uv[p, 1] * img.shape[0] - 0.5
            x0, y0 = int(np.floor(x)), int(np.floor(y))
            fx, fy = x - x0, y - y0
            c = 0.0
            for dy, wy in ((0, 1 - fy), (1, fy)):
                for dx, wx in ((0, 1 - fx), (1, fx)):
                    c = c + wy * wx * img[(y0 + dy) % img.shape[0], (x0 + dx) % img.shape[1]]
            out[p] += wt * c
    return out


def test_the_compiled_lookup_is_the_numpy_one(rng):
    """Random coordinates (outside [0, 1) too: repeat wrapping) and footprints from a texel to the whole image,
    on an odd-sized image (its pyramid pads the last row and column): the same values to float32 round-off."""
    tex = tx.Texture(rng.random((37, 53, 3)).astype(np.float32), srgb=False)
    uv = rng.uniform(-1.5, 2.5, (400, 2))
    fp = np.exp(rng.uniform(np.log(1e-3), np.log(2.0), 400))
    np.testing.assert_allclose(tex.sample(uv, fp), _numpy_trilinear(tex, uv, fp), rtol=1e-5, atol=1e-6)
    # with a transform (scale, rotation, offset: KHR_texture_transform's T · R · S), applied inside the kernel:
    # the coordinates through it, the footprint times its scale
    c, s = math.cos(0.4), math.sin(0.4)
    xf = np.array([[1.0, 0.0, 0.3], [0.0, 1.0, -0.2], [0.0, 0.0, 1.0]]) @ np.array(
        [[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]]) @ np.diag([2.5, 1.5, 1.0])
    moved = tx.Texture(tex.texels, srgb=False, transform=xf)
    want = _numpy_trilinear(moved, moved.image_uv(uv), fp * math.sqrt(abs(np.linalg.det(xf[:2, :2]))))
    np.testing.assert_allclose(moved.sample(uv, fp), want, rtol=1e-5, atol=1e-6)


def test_srgb_and_linear_texels():
    grey = np.full((2, 2, 3), 128, np.uint8)
    np.testing.assert_allclose(tx.Texture(grey, srgb=True).mean(), ((128 / 255 + 0.055) / 1.055) ** 2.4, rtol=1e-6)
    np.testing.assert_allclose(tx.Texture(grey, srgb=False).mean(), 128 / 255, rtol=1e-6)
    np.testing.assert_allclose(tx.Texture(grey.astype(np.float32) / 255, srgb=True).mean(), 128 / 255, rtol=1e-6)


def test_wrap_modes_and_the_transform():
    ramp = np.arange(4, dtype=np.float32)[None, :, None].repeat(3, axis=2)  # texel i holds i
    u = np.array([[1.125, 0.5], [-0.125, 0.5]])  # a quarter-texel past either edge, at texel centres
    assert tx.Texture(ramp, filter="nearest", wrap=("repeat", "repeat")).sample(u)[:, 0].tolist() == [0.0, 3.0]
    assert tx.Texture(ramp, filter="nearest", wrap=("mirror", "mirror")).sample(u)[:, 0].tolist() == [3.0, 0.0]
    assert tx.Texture(ramp, filter="nearest", wrap=("clamp", "clamp")).sample(u)[:, 0].tolist() == [3.0, 0.0]
    shifted = tx.Texture(ramp, filter="nearest", transform=[[1, 0, 0.25], [0, 1, 0], [0, 0, 1]])
    assert shifted.sample(np.array([[0.125, 0.5]]))[0, 0] == 1.0


def test_the_reference_colour_split_is_exact():
    """A ``ratio`` material (glTF pbr at a fractional metallic has a c² term, a nonlinear plastic c / (1 − F̄ c))
    evaluated through its colour parts equals the material made at that colour, for random colours and
    directions."""
    rng = np.random.default_rng(3)
    wi = rng.normal(size=(64, 3))
    wo = rng.normal(size=(64, 3))
    wi[:, 2], wo[:, 2] = np.abs(wi[:, 2]), np.abs(wo[:, 2])
    wi /= np.linalg.norm(wi, axis=1, keepdims=True)
    wo /= np.linalg.norm(wo, axis=1, keepdims=True)
    for spec in ("pbr:base_color=[0.5,0.5,0.5],metallic=0.4,roughness=0.5",
                 "plastic:alpha=0.3,diffuse_reflectance=0.5", "plastic:alpha=0.2,nonlinear=true",
                 "blinnphong:exponent=20,kd=0.4,ks=0.3"):
        brdf = load_brdf(spec)
        tb = tx.TexturedBRDF(brdf, tx.Texture(np.ones((1, 1, 3), np.float32), mode="ratio"))
        for _ in range(3):
            c = rng.uniform(0, 0.7 if "blinnphong" in spec else 1.0, 3)
            key = tx.COLOUR_KEYS[brdf.spec["type"]]
            exact = load_brdf(brdf.spec | {key: c.tolist()}).eval(wi, wo)
            np.testing.assert_allclose(tb.eval(wi, wo, c), exact, rtol=1e-7, atol=1e-9)


def _marked_quad_files(folder: Path) -> dict[str, Path]:
    """A quad facing +z with the 2 × 2 marked texture (top left red, top right green, bottom left blue, bottom
    right white) through every reader, all mapped alike: Mitsuba's rectangle, a PLY with u, v, glTF's
    TEXCOORD_0 (the same top-left origin) and an OBJ's vt (bottom-left origin: v flipped)."""
    img = np.array([[[255, 0, 0], [0, 255, 0]], [[0, 0, 255], [255, 255, 255]]], np.uint8)
    write_png_u8(folder / "mark.png", np.repeat(np.repeat(img, 8, axis=0), 8, axis=1))
    v = np.array([[-1.0, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]])
    f = np.array([[0, 1, 2], [0, 2, 3]])
    n = np.tile([0.0, 0.0, 1.0], (4, 1))
    uv = (v[:, :2] + 1) / 2
    textured._write_ply_uv(folder / "quad.ply", v, f, n, uv)
    textured.write_gltf(folder / "quad.gltf", v, f, n, uv, "mark.png")
    textured._write_obj(folder / "sphere.obj", v, f, n, uv, "mark.png")
    base = {"type": "scene", "integrator": {"type": "direct"},
            "sensor": {"type": "perspective", "fov": 60.0, "fov_axis": "x",
                       "to_world": {"look_at": ((0, 0, 3), (0, 0, 0), (0, 1, 0))},
                       "film": {"type": "hdrfilm", "width": 32, "height": 32, "rfilter": {"type": "box"}},
                       "sampler": {"type": "independent", "sample_count": 16}},
            "env": {"type": "constant"}}
    bsdf = {"type": "diffuse", "reflectance": {"type": "bitmap", "filename": "mark.png", "filter_type": "nearest"}}
    return {"rectangle": mitsuba_xml.write_xml(folder / "rect.xml", base | {"q": {"type": "rectangle",
                                                                                  "bsdf": bsdf}}),
            "ply": mitsuba_xml.write_xml(folder / "ply.xml", base | {"q": {"type": "ply", "filename": "quad.ply",
                                                                            "bsdf": bsdf}}),
            "gltf": folder / "quad.gltf", "obj": folder / "sphere.obj"}


#: The quad's quadrants as the camera sees them (row, column of a 32 × 32 image) and the texel colour Mitsuba
#: shows there: (u, v) = (0, 0) at the quad's corner (-1, -1), the bottom left on screen, shows the image's
#: top-left texel (conventions.md, "Texture coordinates").
QUADRANTS = {(21, 10): (1, 0, 0), (21, 21): (0, 1, 0), (10, 10): (0, 0, 1), (10, 21): (1, 1, 1)}


def _quadrant_colours(img: np.ndarray) -> dict:
    return {k: tuple(np.round(img[k] / max(float(img[k].max()), 1e-9), 1)) for k in QUADRANTS}


def test_every_reader_puts_the_marked_corner_where_mitsuba_does(tmp_path):
    files = _marked_quad_files(tmp_path)
    cam = render.Camera.look_at((0, 0, 3), (0, 0, 0), (0, 1, 0), 60, (32, 32))
    light = relight.Lighting("builtin:uniform?value=1", 64)
    for name, f in files.items():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            prt = relight.load(precompute(f, tmp_path / f"{name}.prt", Settings(cube=16, keep=32, bounces=0,
                                                                                 refine="off", backend="embree"),
                                          quiet=True).path)
        img = render.render_prt(prt, cam, prt.relight(light), light, spp=1, background=False)
        got = _quadrant_colours(img)
        assert got == {k: tuple(float(x) for x in c) for k, c in QUADRANTS.items()}, (name, got)
    if mitsuba_xml.available():
        for name in ("rectangle", "ply"):
            got = _quadrant_colours(mitsuba_xml.render(files[name]))
            assert got == {k: tuple(float(x) for x in c) for k, c in QUADRANTS.items()}, ("mitsuba", name, got)


def test_a_moved_prt_renders_its_own_textures(tmp_path, capsys):
    """The .prt holds its texels: moved to another folder, with the image files gone, it renders the same."""
    files = _marked_quad_files(tmp_path)
    prt = tmp_path / "q.prt"
    code, _, _ = run_cli(["precompute", files["gltf"], "--out", prt, "--quiet", "--cube", "16", "--keep", "32",
                          "--bounces", "0", "--refine", "off"], capsys)
    assert code == 0
    cam = ["--origin", "0,0,3", "--target", "0,0,0", "--size", "32x32", "--fov", "60", "--spp", "1",
           "--env", "builtin:uniform?value=1"]
    assert run_cli(["render", prt, "--out", tmp_path / "a.exr", *cam], capsys)[0] == 0
    other = tmp_path / "elsewhere"
    other.mkdir()
    shutil.move(prt, other / "q.prt")
    (tmp_path / "mark.png").unlink()
    assert run_cli(["render", other / "q.prt", "--out", other / "b.exr", *cam], capsys)[0] == 0
    from allfreq.images import read_image

    np.testing.assert_array_equal(read_image(tmp_path / "a.exr"), read_image(other / "b.exr"))
    code, out, _ = run_cli(["info", other / "q.prt"], capsys)
    assert code == 0 and "mark.png 16x16 sRGB uint8" in out and "base colour" in out


@pytest.mark.parametrize("damage", ["missing", "truncated", "ktx2"])
def test_a_bad_texture_file_is_one_line_and_exit_2(tmp_path, capsys, damage):
    files = _marked_quad_files(tmp_path)
    png = tmp_path / "mark.png"
    if damage == "missing":
        png.unlink()
    elif damage == "truncated":
        png.write_bytes(png.read_bytes()[:60])
    else:
        png.write_bytes(b"\xabKTX 20\xbb\r\n\x1a\n" + bytes(64))
    for f in (files["gltf"], files["obj"], files["ply"]):
        out = tmp_path / f"bad_{f.stem}.prt"
        code, _, err = run_cli(["precompute", f, "--out", out, "--quiet"], capsys)
        lines = [x for x in err.strip().splitlines() if x.startswith("allfreq: error")]
        assert code == 2 and len(lines) == 1 and "Traceback" not in err, (f, err)
        assert not out.exists() and not out.with_name(out.name + ".partial").exists()
        if damage == "ktx2" and f.suffix != ".xml":  # Mitsuba's own loader refuses it first in an XML scene
            assert "KTX2" in lines[0]


def _xml_with_integrator(folder: Path, integrator: dict | None) -> Path:
    scene = {"type": "scene", "q": {"type": "rectangle"}}
    if integrator is not None:
        scene["integrator"] = integrator
    return mitsuba_xml.write_xml(folder / "i.xml", scene)


def test_the_xml_integrator_sets_the_bounces(tmp_path):
    cases = [({"type": "direct"}, 0, None), ({"type": "path", "max_depth": 2}, 0, None),
             ({"type": "path", "max_depth": 3}, 1, None), ({"type": "volpath", "max_depth": 3}, 1, None),
             ({"type": "path", "max_depth": -1}, 1, "only one bounce"), (None, 1, "only one bounce"),
             ({"type": "path", "max_depth": 8}, 1, "only one bounce")]
    for integrator, bounces, note in cases:
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            sc = load_scene(_xml_with_integrator(tmp_path, integrator))
        assert sc.bounces == bounces, integrator
        said = [str(x.message) for x in w if "bounce" in str(x.message)]
        assert (len(said) == 1 and note in said[0]) if note else not said, (integrator, said)
    from allfreq.errors import SpecError

    with pytest.raises(SpecError, match="max_depth 1"):
        load_scene(_xml_with_integrator(tmp_path, {"type": "path", "max_depth": 1}))


def test_a_direct_xml_precomputes_without_a_bounce_and_an_explicit_flag_wins(tmp_path, capsys):
    xml = _xml_with_integrator(tmp_path, {"type": "direct"})
    for extra, want in (([], 0), (["--bounces", "1"], 1)):
        out = tmp_path / f"d{len(extra)}.prt"
        code, _, _ = run_cli(["precompute", xml, "--out", out, "--quiet", "--cube", "16", "--keep", "16",
                              "--material", "diffuse", "--refine", "off", *extra], capsys)
        assert code == 0
        from allfreq.prt import read_prt

        assert read_prt(out).settings["bounces"] == want


def test_the_bounce_off_a_textured_floor_takes_its_colour(tmp_path):
    """A white card standing on a floor that is red on the card's side: the light the card receives from the floor
    is red. The bounce's per-vertex colours (texture around each vertex) against the Monte Carlo reference, which
    reads the texel under every hit (its footprint: none)."""
    half = np.zeros((4, 4, 3), np.float32)
    half[:, :2] = (0.8, 0.1, 0.1)  # u < 1/2 (x < 0): red
    half[:, 2:] = (0.1, 0.1, 0.8)
    floor = SceneObject("floor", _quad(4.0), load_brdf("diffuse:reflectance=1"),
                        textures=[tx.Texture(half, srgb=False, filter="nearest")])
    cv = np.array([[-0.05, 0.0, -1.0], [-0.05, 0.0, 1.0], [-0.05, 1.5, 1.0], [-0.05, 1.5, -1.0]])
    card = from_arrays(cv, np.array([[0, 1, 2], [0, 2, 3]]), "card", normals=np.tile([-1.0, 0, 0], (4, 1)))
    objects = [floor, SceneObject("card", card, load_brdf("diffuse:reflectance=0.8"))]
    scene = _prt(tmp_path, objects, bounces=1, refine="auto", max_vertices=3000, bounce_rays=64)
    cam = render.Camera.look_at((-3.0, 1.0, 0.0), (0.0, 0.6, 0.0), (0, 1, 0), 40, (32, 24))
    light = relight.Lighting("builtin:sky", 200)
    img = render.render_prt(scene, cam, scene.relight(light), light, spp=1, background=False)
    noff = relight.load(precompute(Scene(objects), tmp_path / "n.prt",
                                   Settings(cube=16, keep=64, bounces=0, refine="auto", max_vertices=3000,
                                            backend="embree"), quiet=True).path)
    direct = render.render_prt(noff, cam, noff.relight(light), light, spp=1, background=False)
    d = cam.rays().reshape(-1, 3)
    hits = scene.backend.intersect(np.broadcast_to(cam.origin, d.shape), d)
    on_card = (hits.tri >= scene.objects[1].meta["face_range"][0]).reshape(cam.height, cam.width)
    bounce = (img - direct)[on_card].sum(axis=0)
    assert bounce[0] > 3.0 * bounce[2], bounce  # red from the red half of the floor, not the mean (purple)


#: ``allfreq bench textures --quick`` (96 × 72, Mitsuba at 256 samples per pixel, a 5,000-vertex budget) held
#: to the issue's targets with room for Mitsuba's noise at 256 samples: measured 3.8% (object, XML), 0.014 (dark
#: features), 5.7% (the checkerboard floor: its edges are where the noise and the filters differ most), 4.2%
#: (glTF against Mitsuba's diffuse), 2.7% (glTF against its own reference, 6×32×32), 3.6% (OBJ). The full run
#: (200 × 150, 1,024 samples) gives 2.0%, 0.011, 2.7%, 2.9%, 2.6% and 2.0% (docs/textures.md).
TEXTURED_BOUNDS = {"object_rel_l2": 0.06, "dark_feature_error": 0.10, "floor_rel_l2": 0.08}
GLTF_BOUNDS = {"object_rel_l2": 0.08, "render_vs_own_reference": 0.04}


def test_textured_assets_render_like_mitsuba(quick_rows):
    rows = quick_rows("textures")
    if "note" in rows[0]:
        pytest.skip(rows[0]["note"])
    xml = rows[0]
    gltf, obj = (next(r for r in rows if r["path"].startswith(p)) for p in ("glTF 2.0", "OBJ"))
    for key, bound in TEXTURED_BOUNDS.items():
        assert xml[key] <= bound, (key, xml)
    for key, bound in GLTF_BOUNDS.items():
        assert gltf[key] <= bound, (key, gltf)
    assert obj["object_rel_l2"] <= TEXTURED_BOUNDS["object_rel_l2"] and obj["dark_feature_error"] <= 0.10, obj


def test_mitsuba_sphere_and_disk_carry_mitsubas_texture_coordinates(tmp_path):
    """A textured Mitsuba ``sphere`` and ``disk`` are tessellated as parameter grids: at their vertices (away from
    the seam, where either side's value is right) the (u, v) are those Mitsuba's own analytic shapes give."""
    from allfreq.formats.mitsuba import scalar_variant

    write_png_u8(tmp_path / "t.png", np.full((4, 4, 3), 128, np.uint8))
    bsdf = {"type": "diffuse", "reflectance": {"type": "bitmap", "filename": "t.png"}}
    xml = mitsuba_xml.write_xml(tmp_path / "s.xml", {"type": "scene", "integrator": {"type": "direct"},
                                                      "ball": {"type": "sphere", "bsdf": bsdf},
                                                      "lid": {"type": "disk", "bsdf": bsdf}})
    objs = {o.name: o for o in load_scene(xml).objects}
    rng = np.random.default_rng(5)
    with scalar_variant() as mi:
        for name, kind in (("ball", "sphere"), ("lid", "disk")):
            mesh = objs[name].mesh
            assert objs[name].texture("base_color") is not None and mesh.uvs is not None
            shape = mi.load_dict({"type": kind})
            inner = np.flatnonzero((mesh.uvs[:, 0 if kind == "sphere" else 1] % 1.0 > 0.02)
                                   & (mesh.uvs[:, 0 if kind == "sphere" else 1] % 1.0 < 0.98)
                                   & (np.abs(mesh.vertices[:, 2]) < 0.95 if kind == "sphere"
                                      else np.linalg.norm(mesh.vertices[:, :2], axis=1) > 0.05))
            for i in rng.choice(inner, 40, replace=False):
                p = mesh.vertices[i]
                o = 3.0 * p if kind == "sphere" else p + [0.0, 0.0, 1.0]
                si = shape.ray_intersect(mi.Ray3f(mi.Point3f(*o), mi.Vector3f(*(p - o) / np.linalg.norm(p - o))))
                np.testing.assert_allclose(np.array(si.uv), mesh.uvs[i], atol=1e-5, err_msg=f"{kind} vertex {i}")


def _glb(doc: dict, binary: bytes) -> bytes:
    """A GLB container of a glTF JSON and one binary chunk (glTF 2.0, section 4.4)."""
    import struct

    js = json.dumps(doc).encode()
    js += b" " * (-len(js) % 4)
    binary += b"\0" * (-len(binary) % 4)
    body = struct.pack("<II", len(js), 0x4E4F534A) + js + struct.pack("<II", len(binary), 0x004E4942) + binary
    return struct.pack("<III", 0x46546C67, 2, 12 + len(body)) + body


def test_a_glb_with_its_texture_in_a_buffer_view_and_a_texture_transform(tmp_path):
    """The marked quad as a GLB whose PNG lives in the binary chunk (a buffer view with a MIME type), drawn
    twice: as it is (the four quadrants where Mitsuba puts them), and with ``KHR_texture_transform`` scaling uv
    by 1/2 (the image's top-left quarter, red, over the whole quad)."""
    import base64

    files = _marked_quad_files(tmp_path)
    doc = json.loads(files["gltf"].read_text())
    data = base64.b64decode(doc["buffers"][0]["uri"].split(",", 1)[1])
    png = (tmp_path / "mark.png").read_bytes()
    pad = -len(data) % 4
    doc["bufferViews"].append({"buffer": 0, "byteOffset": len(data) + pad, "byteLength": len(png)})
    doc["images"] = [{"bufferView": len(doc["bufferViews"]) - 1, "mimeType": "image/png"}]
    doc["buffers"] = [{"byteLength": len(data) + pad + len(png)}]
    doc["samplers"] = [{"magFilter": 9728, "minFilter": 9728}]  # nearest: the quadrants' colours exactly
    cam = render.Camera.look_at((0, 0, 3), (0, 0, 0), (0, 1, 0), 60, (32, 32))
    light = relight.Lighting("builtin:uniform?value=1", 64)
    want = {k: tuple(float(x) for x in c) for k, c in QUADRANTS.items()}
    for name, transform, expect in (("plain", None, want), ("half", {"scale": [0.5, 0.5]},
                                                             {k: (1.0, 0.0, 0.0) for k in QUADRANTS})):
        d = json.loads(json.dumps(doc))
        if transform:
            d["materials"][0]["pbrMetallicRoughness"]["baseColorTexture"]["extensions"] = {
                "KHR_texture_transform": transform}
            d["extensionsUsed"] = ["KHR_texture_transform"]
        glb = tmp_path / f"{name}.glb"
        glb.write_bytes(_glb(d, data + b"\0" * pad + png))
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            sc = load_scene(glb)
        assert not [x for x in w if "KHR_texture_transform" in str(x.message)]  # read, not ignored
        (obj,) = sc.objects
        assert obj.texture("base_color").size == (16, 16)
        prt = relight.load(precompute(sc, tmp_path / f"{name}.prt", Settings(cube=16, keep=32, bounces=0,
                                                                              refine="off", backend="embree"),
                                      quiet=True).path)
        got = _quadrant_colours(render.render_prt(prt, cam, prt.relight(light), light, spp=1, background=False))
        assert got == expect, (name, got)


def test_the_pages_texture_uniforms_are_the_cpus_base_factor(rng):
    """The viewer multiplies a decoded texel (without its factor) by ``mul`` and adds ``add``: for a ``scale`` and
    a ``ratio`` texture (one channel's mean at zero), that is :func:`allfreq.texture.base_factor`."""
    from allfreq.viewer.server import _texture_info

    texels = rng.integers(0, 256, (8, 8, 3)).astype(np.uint8)
    texels[..., 2] = 0  # a channel whose mean is zero: the CPU leaves it unscaled in ratio mode
    uv = (np.stack(np.meshgrid(np.arange(8), np.arange(8)), -1).reshape(-1, 2) + 0.5) / 8  # texel centres
    for mode in ("scale", "ratio"):
        tex = tx.Texture(texels, srgb=True, filter="nearest", factor=[0.9, 0.7, 0.5], mode=mode)
        info = _texture_info(tex)
        decoded = tx.Texture(texels, srgb=True, filter="nearest").sample(uv)  # the GPU's sRGB-decoded texel
        np.testing.assert_allclose(decoded * info["mul"] + info["add"], tx.base_factor(tex, uv), rtol=1e-5,
                                   atol=1e-7)


def test_the_compiled_hit_coordinates_are_the_numpy_ones(rng):
    """The fused uv interpolation and footprint of primary hits against the numpy path beside it."""
    from allfreq.visibility import interpolate

    v = rng.normal(size=(30, 3))
    faces = np.stack([rng.choice(30, 3, replace=False) for _ in range(40)])  # no degenerate triangle
    uvs = rng.random((30, 2))
    fn = np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]])
    fn /= np.linalg.norm(fn, axis=1, keepdims=True)
    upw = tx.uv_footprint_per_world(v, faces, uvs)
    tri = rng.integers(0, 40, 500)
    u, w = rng.random(500) * 0.5, rng.random(500) * 0.5
    d = rng.normal(size=(500, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t = rng.uniform(0.5, 5.0, 500)
    uv, fp = tx.hit_coordinates(tx.face_table(v, faces, uvs), tri, u, w, d, t, 0.01, 4)
    np.testing.assert_allclose(uv, interpolate(uvs, tri, faces, u, w), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(fp, tx.sample_footprints(t, d, fn[tri], upw[tri], 0.01, 4), rtol=1e-12)


# --------------------------------------------------------------------------------------------- glTF COLOR_0, TEXCOORD_1
#: The per-pixel factor of the vertex colours against the same scene without them (its material at their mean):
#: both renders share every transport value, so what is left is float32 interpolation round-off.
COLOUR_FACTOR_TOL = 1e-3
#: A pbr plane seen from 20 units through a 6.5° field: the view direction varies by ±3.3°, the specular part of
#: glTF's BRDF (F0 = 0.04 at roughness 1) by well under 1% of the radiance over the picture.
NARROW_VIEW_TOL = 0.01


def _coloured_quad_gltf(path: Path, colours: np.ndarray | None, factor=(1.0, 1.0, 1.0)) -> None:
    """The 2 × 2 quad of :func:`_quad` as glTF: its checkerboard base colour read through ``TEXCOORD_1`` (set 0 is
    all zeros, so reading it would make the texture one colour), ``COLOR_0`` as normalized uint8 RGBA."""
    import base64

    from allfreq.images import write_png_u8

    q = _quad()
    png = path.with_suffix(".png")
    write_png_u8(png, np.round(tx.checkerboard((0.9, 0.9, 0.9), (0.3, 0.3, 0.3), 8) * 255).astype(np.uint8))
    arrays = [(q.vertices.astype(np.float32), 5126, "VEC3", False), (q.normals.astype(np.float32), 5126, "VEC3", False),
              (np.zeros((4, 2), np.float32), 5126, "VEC2", False), (q.uvs.astype(np.float32), 5126, "VEC2", False),
              (q.faces.reshape(-1).astype(np.uint16), 5123, "SCALAR", False)]
    if colours is not None:
        arrays.append((np.concatenate([colours, np.full((4, 1), 255)], 1).astype(np.uint8), 5121, "VEC4", True))
    blob, views, accs = b"", [], []
    for arr, ctype, kind, norm in arrays:
        blob += b"\0" * (-len(blob) % 4)
        views.append({"buffer": 0, "byteOffset": len(blob), "byteLength": arr.nbytes})
        blob += arr.tobytes()
        accs.append({"bufferView": len(views) - 1, "componentType": ctype, "count": int(arr.shape[0]), "type": kind}
                    | ({"normalized": True} if norm else {}))
    attrs = {"POSITION": 0, "NORMAL": 1, "TEXCOORD_0": 2, "TEXCOORD_1": 3} | ({"COLOR_0": 5} if colours is not None
                                                                            else {})
    doc = {"asset": {"version": "2.0"}, "scenes": [{"nodes": [0]}], "nodes": [{"name": "quad", "mesh": 0}],
           "meshes": [{"primitives": [{"attributes": attrs, "indices": 4, "material": 0}]}],
           "materials": [{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0, "texCoord": 1},
                                                   "baseColorFactor": list(factor) + [1.0], "metallicFactor": 0.0,
                                                   "roughnessFactor": 1.0}}],
           "textures": [{"source": 0, "sampler": 0}], "samplers": [{"magFilter": 9728, "minFilter": 9728}],
           "images": [{"uri": png.name}], "accessors": accs, "bufferViews": views,
           "buffers": [{"byteLength": len(blob),
                        "uri": "data:application/octet-stream;base64," + base64.b64encode(blob).decode()}]}
    path.write_text(json.dumps(doc))


def test_gltf_vertex_colours_and_the_second_texture_coordinates_per_pixel(tmp_path):
    """COLOR_0 multiplies the base colour per pixel (barycentric between the vertices' colours, against the same
    quad at their mean, both with ``--textured-tail ratio``: under a uniform light, which has no sharp lights, the
    two share every transport value and their ratio is the colour's factor), the base colour is read through
    TEXCOORD_1, and the PRT render at the defaults (colour parts, split tail) stays within the glTF bound of its own
    brute-force reference (exact colours at every pixel); ``info`` says so."""
    from allfreq.images import srgb_to_linear

    colours = np.array([[255, 64, 64], [64, 255, 64], [64, 64, 255], [255, 255, 255]])
    lin = colours / 255.0  # COLOR_0 is linear
    mean = lin.mean(axis=0)
    _coloured_quad_gltf(tmp_path / "c.gltf", colours)
    _coloured_quad_gltf(tmp_path / "w.gltf", None, factor=mean)
    cam = render.Camera.look_at((0.0, 20.0, 0.0), (0.0, 0.0, 0.0), (0, 0, -1), 6.5, (64, 64))
    light = relight.Lighting("builtin:uniform?value=1", 200)
    imgs, prts = {}, {}
    for name, tail in (("c", "ratio"), ("w", "ratio"), ("cs", "split")):
        sc = load_scene(tmp_path / f"{name[0]}.gltf")
        prts[name] = precompute(sc, tmp_path / f"{name}.prt", Settings(cube=16, keep=64, bounces=0, refine="off",
                                                                       backend="embree", textured_tail=tail),
                                quiet=True).path
        scene = relight.load(prts[name])
        imgs[name] = render.render_prt(scene, cam, scene.relight(light), light, spp=1,
                                       background=False).reshape(-1, 3)
    assert load_scene(tmp_path / "c.gltf").objects[0].mesh.colors is not None
    d = cam.rays().reshape(-1, 3)
    p = cam.origin + d * (-cam.origin[1] / d[:, 1])[:, None]
    uv = (p[:, [0, 2]] + 1.0) / 2.0
    inside = (uv >= 0.02).all(axis=1) & (uv <= 0.98).all(axis=1)
    # barycentrics on the quad's triangles (0, 2, 1) below the diagonal u = v and (0, 3, 2) above it
    x, z = uv[:, 0], uv[:, 1]
    lower = x >= z
    w = np.where(lower[:, None], np.stack([1 - x, x - z, z, 0 * x], 1), np.stack([1 - z, 0 * x, x, z - x], 1))
    want = w @ (lin / mean)
    keep = inside & (np.abs(x - z) > 0.02)
    np.testing.assert_allclose(imgs["c"][keep] / imgs["w"][keep], want[keep], rtol=COLOUR_FACTOR_TOL)
    # TEXCOORD_1: the white quad is the checkerboard (2 × 2 squares, Mitsuba's rule) times one radiance
    s = uv % 1.0
    light_square = (s[:, 0] < 0.5) == (s[:, 1] < 0.5)
    texel = srgb_to_linear(np.where(light_square, round(0.9 * 255), round(0.3 * 255)) / 255.0)[:, None]
    edge = np.min(np.abs(((s + 0.25) % 0.5) - 0.25), axis=1)
    keep2 = inside & (edge > EDGE_MARGIN)
    ratio = imgs["w"][keep2] / texel[keep2]
    assert np.ptp(ratio[:, 0]) / ratio[:, 0].mean() < 2 * NARROW_VIEW_TOL
    # against the brute-force reference (the exact material at each pixel's colour)
    scene = relight.load(prts["cs"])
    ref = render.reference(scene, cam, light, cube=16, per_pixel=True, light_rays=0, spp=1, background=False,
                           quiet=True).reshape(-1, 3)
    rel = np.linalg.norm(imgs["cs"][inside] - ref[inside]) / np.linalg.norm(ref[inside])
    assert rel <= GLTF_BOUNDS["render_vs_own_reference"], rel
    flat = np.linalg.norm(imgs["w"][inside] - ref[inside]) / np.linalg.norm(ref[inside])
    assert flat > 5 * GLTF_BOUNDS["render_vs_own_reference"], flat  # the colours are far from their mean
    assert any("vertex colours (COLOR_0)" in line for line in scene.prt.summary())


def _alpha_quad_gltf(path: Path, mode: str, cutoff: float | None = None) -> np.ndarray:
    """A 2 × 2 quad (:func:`_quad`) as glTF whose base-colour PNG is RGBA with an alpha ramp along u (0 to 1 over
    16 texels, nearest filtering); returns the alpha texels (float, 0 to 1)."""
    import base64

    import imagecodecs

    q = _quad()
    alpha = np.tile(np.linspace(0.0, 1.0, 16), (16, 1))
    rgba = np.concatenate([np.full((16, 16, 3), 200, np.uint8), np.round(alpha * 255).astype(np.uint8)[..., None]],
                          axis=2)
    path.with_suffix(".png").write_bytes(imagecodecs.png_encode(rgba))
    arrays = [(q.vertices.astype(np.float32), 5126, "VEC3"), (q.normals.astype(np.float32), 5126, "VEC3"),
              (q.uvs.astype(np.float32), 5126, "VEC2"), (q.faces.reshape(-1).astype(np.uint16), 5123, "SCALAR")]
    blob, views, accs = b"", [], []
    for arr, ctype, kind in arrays:
        blob += b"\0" * (-len(blob) % 4)
        views.append({"buffer": 0, "byteOffset": len(blob), "byteLength": arr.nbytes})
        blob += arr.tobytes()
        accs.append({"bufferView": len(views) - 1, "componentType": ctype, "count": int(arr.shape[0]), "type": kind})
    mat = {"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}, "metallicFactor": 0.0}, "alphaMode": mode}
    if cutoff is not None:
        mat["alphaCutoff"] = cutoff
    doc = {"asset": {"version": "2.0"}, "scenes": [{"nodes": [0]}], "nodes": [{"name": "leaf", "mesh": 0}],
           "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "NORMAL": 1, "TEXCOORD_0": 2}, "indices": 3,
                                       "material": 0}]}],
           "materials": [mat], "textures": [{"source": 0, "sampler": 0}],
           "samplers": [{"magFilter": 9728, "minFilter": 9728}], "images": [{"uri": path.with_suffix(".png").name}],
           "accessors": accs, "bufferViews": views,
           "buffers": [{"byteLength": len(blob),
                        "uri": "data:application/octet-stream;base64," + base64.b64encode(blob).decode()}]}
    path.write_text(json.dumps(doc))
    return (np.round(alpha * 255) / 255.0)


@pytest.mark.parametrize("mode, cutoff", [("MASK", 0.3), ("MASK", 0.7), ("MASK", None), ("BLEND", None)])
def test_a_gltf_alpha_mask_lets_rays_through_below_its_cutoff(tmp_path, mode, cutoff):
    """glTF ``alphaMode`` MASK: rays pass where the base colour's alpha is below ``alphaCutoff`` (default 0.5);
    BLEND is MASK at 0.5, with a warning. Rays straight down onto the quad pass exactly at the texels below it."""
    from allfreq.visibility import make_backend
    from allfreq.visibility.cutout import Cutouts

    alpha = _alpha_quad_gltf(tmp_path / "leaf.gltf", mode, cutoff)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sc = load_scene(tmp_path / "leaf.gltf")
    assert any("BLEND" in str(w.message) for w in caught) == (mode == "BLEND")
    assert [t.role for t in sc.objects[0].textures] == ["base_color", "opacity"]
    cut = Cutouts.of(sc.faces, sc.uvs, [(o.face_range, o.textures) for o in sc.objects])
    be = make_backend(sc.vertices, sc.faces, "embree", cutouts=cut)
    col = (np.arange(16) + 0.5) / 16  # texel centres along u
    o = np.stack([col * 2 - 1, np.full(16, 1.0), np.zeros(16)], axis=1)  # the quad is y = 0, u = (x + 1) / 2
    hits = be.intersect(o, np.tile([0.0, -1.0, 0.0], (16, 1)))
    np.testing.assert_array_equal(hits.tri < 0, alpha[0] < (0.5 if cutoff is None else cutoff))
