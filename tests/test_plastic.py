"""``plastic`` against Mitsuba 3's own ``roughplastic`` and ``plastic`` (``mi.BSDF.eval``), and its energy."""

from __future__ import annotations

import numpy as np
import pytest

from allfreq import brdf
from allfreq.brdf import plastic
from allfreq.factor import concentric_to_dir

mi = pytest.importorskip("mitsuba")

#: The issue's bound on the eval against Mitsuba's (issue 39). What is left: Mitsuba integrates the rough
#: interface's albedo with 32² (η) and 128² (1/η) Gauss–Legendre nodes over its visible-normal sampler, we with
#: :data:`allfreq.brdf.plastic.ALBEDO_NODES`² over the normals' CDF: GGX 0.39% at most, Beckmann 0.65% (Mitsuba's
#: Beckmann sampler of visible normals is approximate; 512² nodes here give the same 0.64%).
MITSUBA_EVAL_RTOL = 0.01
#: Values far below the largest of a grid (grazing pairs of a sharp lobe) are compared absolutely at this share of it.
MITSUBA_EVAL_FLOOR = 1e-3
#: The directional albedo's stratified estimate (512² strata) moves by < 0.3% between seeds.
ALBEDO_TOL = 0.01


def _directions():
    out = []
    for th in np.radians([0.0, 20.0, 45.0, 65.0, 80.0, 88.0]):
        for ph in np.radians([0.0, 70.0, 150.0, 200.0]):
            out.append([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)])
    d = np.array(out)
    return np.repeat(d, len(d), axis=0), np.tile(d, (len(d), 1))


def _mitsuba_eval(d: dict, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
    """``f`` (no cosine) of a Mitsuba BSDF dict at local direction pairs, by ``mi.BSDF.eval`` (scalar_rgb)."""
    from allfreq.formats.mitsuba import scalar_variant

    with scalar_variant() as m:
        b = m.load_dict(d)
        ctx = m.BSDFContext()
        out = np.zeros((len(wi), 3))
        for i, (a, c) in enumerate(zip(wi, wo, strict=True)):
            si = m.SurfaceInteraction3f()
            si.wi = m.Vector3f(*a)
            out[i] = np.array(b.eval(ctx, si, m.Vector3f(*c))) / c[2]  # Mitsuba's eval carries cos θo
    return out


def _close(ours: np.ndarray, theirs: np.ndarray) -> float:
    floor = MITSUBA_EVAL_FLOOR * np.abs(theirs).max()
    return float((np.abs(ours - theirs) / np.maximum(np.abs(theirs), floor)).max())


COLOUR = [0.8, 0.4, 0.1]


@pytest.mark.parametrize("distribution", ["ggx", "beckmann"])
@pytest.mark.parametrize("alpha", [0.05, 0.2, 0.5])
@pytest.mark.parametrize("eta", [1.3, 1.5, 1.9])
def test_roughplastic_eval_is_mitsubas(distribution, alpha, eta):
    """The whole BRDF (lobe and diffuse part) on a grid of 576 direction pairs, grazing ones included, with and
    without ``nonlinear``."""
    wi, wo = _directions()
    for nonlinear in (False, True):
        theirs = _mitsuba_eval({"type": "roughplastic", "distribution": distribution, "alpha": alpha,
                                "int_ior": eta, "ext_ior": 1.0, "nonlinear": nonlinear,
                                "diffuse_reflectance": {"type": "rgb", "value": COLOUR}}, wi, wo)
        ours = brdf.load({"type": "plastic", "distribution": distribution, "alpha": alpha, "int_ior": eta,
                          "nonlinear": nonlinear, "diffuse_reflectance": COLOUR}).eval(wi, wo)
        assert _close(ours, theirs) <= MITSUBA_EVAL_RTOL, (nonlinear, _close(ours, theirs))


@pytest.mark.parametrize("eta", [1.3, 1.5, 1.9])
def test_smooth_plastic_diffuse_part_is_mitsubas(eta):
    """Mitsuba's ``plastic`` evaluates its diffuse part alone (the specular lobe is a delta): ours with the smooth
    coating is the same function."""
    wi, wo = _directions()
    for nonlinear in (False, True):
        theirs = _mitsuba_eval({"type": "plastic", "int_ior": eta, "ext_ior": 1.0, "nonlinear": nonlinear,
                                "diffuse_reflectance": {"type": "rgb", "value": COLOUR}}, wi, wo)
        m = brdf.load({"type": "plastic", "alpha": 0.05, "coating": "smooth", "int_ior": eta,
                       "nonlinear": nonlinear, "diffuse_reflectance": COLOUR})
        ours = m.unit_diffuse(wi, wo)[:, None] * m.effective_colour(np.array(COLOUR))
        assert _close(ours, theirs) <= MITSUBA_EVAL_RTOL


def test_the_xml_reader_gives_mitsubas_plastic(tmp_path):
    """``roughplastic`` / ``plastic`` in a scene file become the coatings of the same names, ``nonlinear`` kept."""
    from allfreq.formats import load_scene

    shape = '<shape type="rectangle"><bsdf type="{}">{}</bsdf></shape>'
    body = (shape.format("roughplastic", '<float name="alpha" value="0.3"/><boolean name="nonlinear" value="true"/>'
                         '<string name="distribution" value="ggx"/>')
            + shape.format("plastic", '<float name="int_ior" value="1.7"/>'))
    xml = tmp_path / "p.xml"
    xml.write_text(f'<scene version="3.0.0">{body}</scene>')
    with pytest.warns(UserWarning):
        sc = load_scene(xml)
    rough, smooth = (o.brdf.spec for o in sc.objects)
    assert rough["coating"] == "rough" and rough["nonlinear"] == "true" and rough["alpha_u"] == 0.3
    assert smooth["coating"] == "smooth" and abs(smooth["int_ior"] - 1.7 / 1.000277) < 1e-5


def _albedo(model, theta, res=512, seed=0):
    rng = np.random.default_rng(seed)
    c = (np.arange(res) + rng.random((2, res))) / res * 2 - 1
    p, q = np.meshgrid(c[0], c[1])
    wi = concentric_to_dir(p.ravel(), q.ravel())
    wo = np.broadcast_to([np.sin(theta), 0.0, np.cos(theta)], wi.shape)
    return float((model.eval(wi, wo) * wi[:, 2:3]).mean(axis=0)[0] * 2 * np.pi)


@pytest.mark.parametrize("alpha", [0.1, 0.3])
def test_a_white_rough_plastic_never_creates_light(alpha):
    """White furnace: a white ``rough`` plastic reflects at most what it receives at every incidence (what its
    rough interface's masking loses stays lost, as in Mitsuba), where the Lambertian ``none`` part of allfreq's
    plastic before 2026-12-24 reflects more than 1.1 toward grazing."""
    white = brdf.load({"type": "plastic", "alpha": alpha, "diffuse_reflectance": 1.0})
    old = brdf.load({"type": "plastic", "alpha": alpha, "diffuse_reflectance": 1.0, "coating": "none"})
    for deg in (0, 30, 60, 80, 89):
        assert _albedo(white, np.radians(deg)) <= 1.0 + ALBEDO_TOL
    assert _albedo(old, np.radians(89)) > 1.1


def test_transmittance_closed_forms():
    """The smooth coating's ``t`` is ``1 − F``; the rough coating's tends to it as α → 0 (α = 10⁻³ within 0.2% at
    every cosine above 0.1), and at normal incidence of a smooth interface ``1 − ((η − 1) / (η + 1))²``."""
    eta = 1.5
    mu = np.linspace(0.1, 1.0, 10)
    smooth = brdf.load({"type": "plastic", "alpha": 0.05, "coating": "smooth", "int_ior": eta})
    np.testing.assert_allclose(smooth.transmittance(np.array([1.0])), 1 - ((eta - 1) / (eta + 1)) ** 2, rtol=1e-12)
    t, _ = plastic.rough_interface("ggx", 1e-3, eta)
    np.testing.assert_allclose(np.interp(mu, np.linspace(0, 1, plastic.TRANSMITTANCE_RES), t),
                               smooth.transmittance(mu), rtol=2e-3)
    # F̄ of the smooth interface by the fits is the cosine-weighted mean of its Fresnel reflectance from inside
    m = np.linspace(0.0, 1.0, 200001)[1:]
    fbar_int = 2 * np.trapezoid(plastic.fresnel_dielectric_full(m, 1 / eta)[0] * m, m)
    assert abs(plastic.fresnel_diffuse_reflectance(1 / eta) - fbar_int) < 0.01


#: The materials suite's quick rows (96 × 72, Mitsuba at 256 spp: its own noise is 2–3% of these pixels) against
#: the issue's targets with that noise as margin: object pixels 4% / 5% (textured) + 2 points, the dark features
#: 0.10, the highlight's blue channel within 10% of Mitsuba's (the texel / mean of before gave 0.18×), the textured
#: transport's bytes per vertex at most 1.1× the untextured file's.
QUICK_OBJECT = {"constant": 0.06, "textured": 0.07, "glTF": 0.04, "blend": 0.07}


def test_mitsubas_materials_render_as_mitsuba(quick_rows):
    rows = {r["material"].split(",")[0] + (" textured" if "textured" in r["material"] else ""): r
            for r in quick_rows("materials") if "object_rel_l2" in r}
    flat = rows["roughplastic α 0.2"]
    tex = rows["roughplastic α 0.2 textured"]
    gltf = next(r for k, r in rows.items() if k.startswith("glTF"))
    blend = next(r for k, r in rows.items() if k.startswith("blendbsdf"))
    assert flat["object_rel_l2"] < QUICK_OBJECT["constant"], flat
    assert tex["object_rel_l2"] < QUICK_OBJECT["textured"] and tex["dark_feature_error"] < 0.10, tex
    assert abs(tex["highlight_over_reference"][2] - 1.0) < 0.10, tex
    assert tex["bytes_per_vertex_over_constant"] <= 1.1, tex
    assert gltf["object_rel_l2"] < QUICK_OBJECT["glTF"] and gltf["dark_feature_error"] < 0.10, gltf
    assert blend["object_rel_l2"] < QUICK_OBJECT["blend"], blend
