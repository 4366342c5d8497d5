"""Materials as colour parts (allfreq.brdf.parts): the decomposition is the model, the shared light maps fit every
part, and a textured dielectric's highlight keeps its own colour on any texel."""

from __future__ import annotations

import numpy as np
import pytest

from allfreq import bounce, brdf, factor, relight, render
from allfreq import texture as tx
from allfreq.brdf.parts import ColourParts, Weight, evaluate
from allfreq.mesh import from_arrays
from allfreq.precompute import Settings, precompute
from allfreq.scene import Scene, SceneObject

#: The decomposition is algebra: float64 round-off only.
PARTS_RTOL = 1e-12
#: A pixel lit by one sharp light, against the analytic ``f cos θ P`` of the BRDF at the pixel's colour: the
#: tabulated BRDF's trilinear error (1.1–2.0% of the model on the glossy lobes, tests/test_glossy.py) and the
#: smooth rest of a one-texel light (0.2% of its power) left in the transport. 4% bounds them.
HIGHLIGHT_TOL = 0.04

MODELS = ["plastic:alpha=0.2", "plastic:alpha=0.3,nonlinear=true,distribution=beckmann",
          "plastic:alpha=0.05,coating=smooth,int_ior=1.9,nonlinear=true", "plastic:alpha=0.2,coating=none",
          "pbr:metallic=0.3,roughness=0.5", "pbr:metallic=0,roughness=0.3", "pbr:metallic=1,roughness=0.4",
          "blinnphong:exponent=30,kd=0.1,ks=0.6"]


def _hemi(rng, n):
    d = rng.normal(size=(n, 3))
    d[:, 2] = np.abs(d[:, 2])
    return d / np.linalg.norm(d, axis=1, keepdims=True)


@pytest.mark.parametrize("spec", MODELS)
def test_the_parts_sum_to_the_model_at_any_colour(spec, rng):
    """``Σ_p β_p(c) f_p(ωi, ωo)`` is the model built at colour ``c``, for colours over [0, 1] (black and white
    channels included)."""
    model = brdf.load(spec)
    dec = model.colour_parts()
    wi, wo = _hemi(rng, 3000), _hemi(rng, 3000)
    top = 0.4 if spec.startswith("blinnphong") else 1.0  # kd + ks <= 1
    for c in ([0.0, 0.5 * top, top], rng.uniform(0, top, 3)):
        want = brdf.load(model.spec | {dec.key: [float(x) for x in c]}).eval(wi, wo)
        np.testing.assert_allclose(dec.eval(wi, wo, np.asarray(c)), want, rtol=PARTS_RTOL,
                                   atol=PARTS_RTOL * want.max())


def test_every_part_is_non_negative_and_so_are_its_weights(rng):
    """The NMF of the split glossy mode needs non-negative parts; weights are non-negative on [0, 1]."""
    wi, wo = _hemi(rng, 3000), _hemi(rng, 3000)
    c = rng.uniform(0, 1, (500, 3))
    for spec in MODELS:
        dec = brdf.load(spec).colour_parts()
        assert all((p.eval(wi, wo) >= 0).all() for p in dec.parts), spec
        assert (dec.at(c) >= 0).all(), spec


def test_weights_round_trip_and_closed_forms():
    ws = [Weight(), Weight((2.0, 1.0, 0.5), "c"), Weight(colour="c_over", fbar=0.6), Weight(colour="c_c", mix="w"),
          Weight(mix="1-w")]
    assert [Weight.from_dict(w.to_dict()) for w in ws] == ws
    b = evaluate(ws, np.array([[0.5, 0.5, 0.5]]), np.array([0.25]))[0]
    np.testing.assert_allclose(b, [[1, 1, 1], [1.0, 0.5, 0.25], [0.5 / 0.7] * 3, [0.0625] * 3, [0.75] * 3])
    cp = ColourParts(ws[:2], [0.2, 0.4, 0.8], "ratio")
    assert ColourParts.from_meta(cp.meta()).meta() == cp.meta()
    np.testing.assert_allclose(cp.at(np.ones((1, 3)))[0], cp.nominal)


def test_one_part_factors_as_the_material_itself():
    """The stacked factorization of one part of weight 1 is :func:`allfreq.factor.factorize` of it."""
    one = factor.factorize_parts([brdf.load("plastic:alpha=0.3")], [1.0], np.ones((1, 3)), {"type": "plastic"},
                                 terms=3, resolution=16)
    ref = factor.factorize("plastic:alpha=0.3", terms=3, resolution=16)
    np.testing.assert_allclose(one.light_maps, ref.light_maps, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(one.part_view_maps[0], ref.view_maps, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(one.view_maps, ref.view_maps, rtol=1e-4, atol=1e-5)


def test_shared_light_maps_fit_the_material_at_every_colour():
    """The parts' view maps over shared light maps reconstruct the plastic at a dark, a mid and a bright colour
    about as well as a factorization made for that colour alone (the same K): within 1.3× its error."""
    model = brdf.load("plastic:alpha=0.3,diffuse_reflectance=0.4")
    dec = model.colour_parts()
    fac = factor.factorize_parts(dec.parts, [1.0, 0.8], dec.at(np.full((1, 3), 0.4))[0], model.spec, terms=4,
                                 resolution=16)
    rng = np.random.default_rng(2)
    wi, wo = factor.random_hemisphere(40000, rng), factor.random_hemisphere(40000, rng)
    for c in (0.05, 0.4, 0.9):
        at = brdf.load(model.spec | {"diffuse_reflectance": c})
        beta = dec.at(np.full((1, 3), c))[0]
        approx = np.einsum("nk,pnkc,pc->nc", fac.light(wi), np.stack([
            factor.bilinear(g, wo) for g in fac.part_view_maps]), beta)
        want = factor.target(at, wi, wo)
        err = np.linalg.norm(approx - want) / np.linalg.norm(want)
        own = factor.relative_error_mc(factor.factorize(at, terms=4, resolution=16), samples=40000, seed=2)
        assert err <= 1.3 * own + 1e-3, (c, err, own)


def _half_black_quad():
    """A square facing +y, uv over [0, 1]², with a 2 × 1 texture: black on the left (u < 1/2), 0.8 on the right."""
    v = np.array([[-1.0, 0, -1], [1, 0, -1], [1, 0, 1], [-1, 0, 1]])
    uv = (v[:, [0, 2]] + 1.0) / 2.0
    mesh = from_arrays(v, np.array([[0, 2, 1], [0, 3, 2]]), "quad", normals=np.tile([0.0, 1.0, 0.0], (4, 1)), uvs=uv)
    texels = np.array([[[0.0, 0.0, 0.0], [0.8, 0.8, 0.8]]], np.float32)
    return mesh, tx.Texture(texels, srgb=False, filter="nearest", mode="ratio", source="half")


@pytest.mark.parametrize("alpha", [0.3, 0.1])
def test_a_white_highlight_on_a_black_texel(tmp_path, alpha):
    """A textured plastic under one sharp light: on the black half every pixel is the specular part alone (the
    highlight keeps the coating's white; the texel / mean of before made it black), on the 0.8 half the specular
    part plus the diffuse part at 0.8, each the analytic ``f cos θ P`` within :data:`HIGHLIGHT_TOL`. At α = 0.1
    the highlight comes from the near-mirror window's samples (``--glossy lobe``), at 0.3 from the sharp light."""
    mesh, tex = _half_black_quad()
    model = brdf.load({"type": "plastic", "alpha": alpha, "diffuse_reflectance": tex.mean().tolist()})
    sc = Scene([SceneObject("quad", mesh, model, textures=[tex])])
    p = relight.load(precompute(sc, tmp_path / "q.prt", Settings(cube=16, keep=64, bounces=0, refine="off",
                                                                 backend="embree"), quiet=True).path)
    assert p.objects[0].parts is not None and p.objects[0].part_tables.shape[0] == 2
    light = relight.Lighting("builtin:point?dir=0.3,1,0&power=2", 200)
    tr = p.relight(light)  # the one texel's light, resampled, can come out as a few lights side by side
    eye = np.array([-0.3, 1.0, 0.0]) * 2.5  # the mirror direction of the light about the quad's normal
    cam = render.Camera.look_at(tuple(eye), (0.0, 0.0, 0.0), (0, 0, 1), 40, (48, 48))
    img = render.render_prt(p, cam, tr, light, spp=1, background=False).reshape(-1, 3)
    rays = cam.rays().reshape(-1, 3)
    t = -cam.origin[1] / rays[:, 1]
    hit = cam.origin + rays * t[:, None]
    u = (hit[:, 0] + 1.0) / 2.0
    inside = (np.abs(hit[:, [0, 2]]) < 0.9).all(axis=1)
    wo = cam.origin - hit
    wo /= np.linalg.norm(wo, axis=1, keepdims=True)
    to_local = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # (x, y, z) world -> a frame with z = +y
    wo_l = wo @ to_local.T
    spec, diffuse = np.zeros_like(wo), np.zeros_like(wo)
    for d, power in zip(tr.light_dirs, tr.light_power, strict=True):
        wi_l = np.broadcast_to(to_local @ d, wo.shape)
        spec += model.specular(wi_l, wo_l) * d[1] * power
        diffuse += (model.unit_diffuse(wi_l, wo_l) * d[1])[:, None] * model.effective_colour(np.full(3, 0.8)) * power
    bright = spec[:, 1] > 0.3 * spec[:, 1].max()  # the highlight's pixels
    for half, want in (((u < 0.45), spec), ((u > 0.55), spec + diffuse)):
        sel = inside & half & bright
        assert sel.sum() > 20
        np.testing.assert_allclose(img[sel], want[sel], rtol=HIGHLIGHT_TOL, atol=HIGHLIGHT_TOL * want[sel].max())


def test_the_bounce_takes_each_parts_weight(rng):
    """A vertex of an object with colour parts reflects toward the bounce's receivers with the parts' weights at
    its own colour: ``β(colour ⊙ texel / mean)``."""
    mesh, tex = _half_black_quad()
    cp = ColourParts(brdf.load("plastic:alpha=0.2").colour_parts().weights, tex.mean())
    w = bounce.vertex_albedo([(mesh.vertices, mesh.faces, mesh.uvs, None)], [[tex]], [cp])
    colours = tex.mean() * tx.base_factor(tex, mesh.uvs, tx.vertex_footprints(mesh.faces, mesh.uvs, 4))
    np.testing.assert_allclose(w, evaluate(cp.weights, colours), rtol=1e-12)
    assert w.shape == (4, 2, 3)
