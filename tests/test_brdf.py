"""Every BRDF model through one generic harness, plus closed-form values."""

from __future__ import annotations

import numpy as np
import pytest

from allfreq import brdf
from allfreq.brdf import measured, microfacet
from allfreq.errors import AllfreqError
from allfreq.factor import concentric_to_dir

#: Directional albedo is estimated with one jittered sample in each of 512² equal-area strata of the hemisphere
#: (stratified Monte Carlo). For the sharpest lobes below (Phong exponent 50, GGX α = 0.1) the estimate moves by
#: < 0.3% between seeds, so 1% bounds the Monte Carlo error with margin.
ALBEDO_TOL = 0.01
#: Reciprocity is exact algebra for the analytic models: only float64 round-off remains.
RECIPROCITY_RTOL = 1e-9
#: Tabulated (MERL) BRDFs: swapping ωi and ωo maps φd to φd + π, folded back exactly; the rare pair that falls on
#: a bin boundary may round to a neighbouring bin.
TABLE_OUTLIER_FRACTION = 0.01

#: One or more specs per model; the harness runs over all of them.
SPECS = [
    "diffuse:reflectance=[0.9,0.5,0.1]",
    "roughconductor:alpha=0.1",
    "roughconductor:alpha=0.4,distribution=beckmann",
    "roughconductor:alpha_u=0.1,alpha_v=0.4,eta=[0.2,0.9,1.1],k=[3.9,2.4,2.2]",
    "plastic:alpha=0.2",
    "plastic:alpha=0.3,distribution=beckmann,diffuse_reflectance=[0.6,0.2,0.1]",
    "phong:exponent=50,kd=0.2,ks=0.8",
    "phong:exponent=5,kd=0,ks=1",
    "blinnphong:exponent=50,kd=0.1,ks=0.9",
    "ward:alpha_x=0.1,alpha_y=0.3,kd=0.2,ks=0.8",
    "ward:alpha=0.2,kd=0,ks=1",
    "ashikhmin_shirley:nu=10,nv=1000,rs=1,rd=0",
    "ashikhmin_shirley:nu=100,nv=100,rs=0.05,rd=0.9",
    "pbr:base_color=[0.9,0.6,0.2],metallic=0.3,roughness=0.5",
    "pbr:base_color=0.6,metallic=0,roughness=0.2",
    "pbr",
    "plastic:alpha=0.2,nonlinear=true,diffuse_reflectance=[0.9,0.5,0.1]",
    "plastic:alpha=0.05,coating=smooth,int_ior=1.9",
    "principled:roughness=0.4,metallic=0.2,base_color=[0.8,0.5,0.2]",
    {"type": "blendbsdf", "weight": 0.3, "bsdf_0": "diffuse:reflectance=0.8", "bsdf_1": "roughconductor:alpha=0.2"},
]


def _hemi(n, rng):
    d = rng.normal(size=(n, 3))
    d[:, 2] = np.abs(d[:, 2])
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def directional_albedo(model, theta_o, rng, res=512):
    """∫ f(ωi, ωo) cos θi dωi by stratified sampling of the equal-area concentric map."""
    c = (np.arange(res) + rng.random((2, res))) / res * 2 - 1
    p, q = np.meshgrid(c[0], c[1])
    wi = concentric_to_dir(p.ravel(), q.ravel())
    wo = np.broadcast_to([np.sin(theta_o), 0.0, np.cos(theta_o)], wi.shape)
    return (model.eval(wi, wo) * wi[:, 2:3]).mean(axis=0) * 2 * np.pi


@pytest.fixture(scope="module")
def merl_file(tmp_path_factory):
    """A MERL file written by the test from an analytic isotropic model (tabulated at the bin centres)."""
    model = brdf.load("plastic:alpha=0.3,diffuse_reflectance=[0.5,0.3,0.2]")
    path = tmp_path_factory.mktemp("merl") / "plastic.binary"
    measured.write_binary(path, measured.tabulate(model))
    return path, model


@pytest.fixture(params=SPECS + ["measured"])
def model(request, merl_file):
    if request.param == "measured":
        return brdf.load({"type": "measured", "filename": str(merl_file[0])})
    return brdf.load(request.param)


def test_shape_sign_and_horizon(model, rng):
    wi, wo = _hemi(2000, rng), _hemi(2000, rng)
    f = model.eval(wi, wo)
    assert f.shape == (2000, 3) and np.isfinite(f).all() and (f >= 0).all()
    below = wi * np.array([1, 1, -1])
    assert not model.eval(below, wo).any() and not model.eval(wi, below).any()


def test_reciprocity(model, rng):
    if not model.reciprocal:
        pytest.skip("model is not reciprocal")
    wi, wo = _hemi(5000, rng), _hemi(5000, rng)
    a, b = model.eval(wi, wo), model.eval(wo, wi)
    close = np.isclose(a, b, rtol=RECIPROCITY_RTOL, atol=1e-12).all(axis=1)
    allowed = TABLE_OUTLIER_FRACTION if model.type_name == "measured" else 0.0
    assert 1 - close.mean() <= allowed


@pytest.mark.parametrize("theta_deg", [0, 30, 60, 80])
def test_energy_conservation(model, theta_deg, rng):
    a = directional_albedo(model, np.radians(theta_deg), rng)
    assert (a <= 1 + ALBEDO_TOL).all(), a


def test_lambert_value():
    f = brdf.load({"type": "diffuse", "reflectance": [0.8, 0.5, 0.2]})
    v = f.eval([[0.3, 0.1, 0.9]], [[0, 0, 1]])
    np.testing.assert_allclose(v, [[0.8 / np.pi, 0.5 / np.pi, 0.2 / np.pi]], rtol=1e-15)
    rng = np.random.default_rng(3)
    np.testing.assert_allclose(directional_albedo(f, 0.7, rng), [0.8, 0.5, 0.2], rtol=1e-3)


def test_ggx_closed_forms():
    a = 0.3
    # D at the normal: 1 / (π α²); at m with tan²θ = α²: D = 1 / (π α² cos⁴θ (1 + 1)²)
    np.testing.assert_allclose(microfacet.ggx_d(np.array([[0, 0, 1.0]]), a, a), 1 / (np.pi * a * a))
    t = np.arctan(a)
    m = np.array([[np.sin(t), 0, np.cos(t)]])
    np.testing.assert_allclose(microfacet.ggx_d(m, a, a), 1 / (np.pi * a * a * np.cos(t) ** 4 * 4))
    # G1 for v at 60° with m = n: 2 / (1 + sqrt(1 + α² tan² 60°))
    v = np.array([[np.sin(np.pi / 3), 0, 0.5]])
    n = np.array([[0, 0, 1.0]])
    np.testing.assert_allclose(microfacet.smith_g1(v, n, a, a, "ggx"), 2 / (1 + np.sqrt(1 + a * a * 3)))
    # D is normalised: ∫ D(m) cos θm dωm = 1 (midpoint rule in (θ, φ))
    th = (np.arange(4000) + 0.5) / 4000 * np.pi / 2
    ms = np.stack([np.sin(th), 0 * th, np.cos(th)], -1)
    integral = np.sum(microfacet.ggx_d(ms, a, a) * np.cos(th) * np.sin(th)) * (np.pi / 2 / 4000) * 2 * np.pi
    np.testing.assert_allclose(integral, 1.0, rtol=1e-4)


def test_roughconductor_eval_matches_formula():
    f = brdf.load("roughconductor:alpha=0.25,eta=[0.2,0.9,1.1],k=[3.9,2.4,2.2]")
    wi = np.array([[0.4, 0.1, np.sqrt(1 - 0.17)]])
    wo = np.array([[-0.5, 0.2, np.sqrt(1 - 0.29)]])
    m = (wi + wo) / np.linalg.norm(wi + wo)
    d = microfacet.ggx_d(m, 0.25, 0.25)
    g = microfacet.smith_g1(wi, m, 0.25, 0.25, "ggx") * microfacet.smith_g1(wo, m, 0.25, 0.25, "ggx")
    fr = microfacet.fresnel_conductor(np.sum(wi * m, -1), np.array([0.2, 0.9, 1.1]), np.array([3.9, 2.4, 2.2]))
    np.testing.assert_allclose(f.eval(wi, wo), fr * (d * g / (4 * wi[:, 2] * wo[:, 2]))[:, None], rtol=1e-12)


def test_fresnel_closed_forms():
    eta, k = np.array([0.2, 1.5, 3.0]), np.array([3.9, 0.0, 1.0])
    normal = microfacet.fresnel_conductor(np.array([1.0]), eta, k)
    np.testing.assert_allclose(normal[0], ((eta - 1) ** 2 + k**2) / ((eta + 1) ** 2 + k**2), rtol=1e-12)
    np.testing.assert_allclose(microfacet.fresnel_conductor(np.array([0.0]), eta, k)[0], 1.0, atol=1e-12)
    # With k = 0 the conductor formula reduces to the dielectric one.
    c = np.linspace(0.05, 1, 20)
    np.testing.assert_allclose(microfacet.fresnel_conductor(c, np.full(3, 1.5), np.zeros(3))[:, 0],
                               microfacet.fresnel_dielectric(c, 1.5), rtol=1e-10)
    np.testing.assert_allclose(microfacet.fresnel_dielectric(np.array([1.0]), 1.5), 0.04, rtol=1e-12)


def test_phong_peak_value():
    f = brdf.load("phong:exponent=20,kd=0,ks=1")
    wi = np.array([[0.6, 0, 0.8]])
    wo = np.array([[-0.6, 0, 0.8]])  # the mirror direction: cos α = 1
    np.testing.assert_allclose(f.eval(wi, wo), 22 / (2 * np.pi), rtol=1e-14)


def test_merl_round_trip(merl_file, rng):
    path, model = merl_file
    table = measured.read_binary(path)
    assert table.shape == (3, 90, 90, 180)
    np.testing.assert_allclose(table, measured.tabulate(model), rtol=1e-12)  # the file holds what was written
    m = brdf.load({"type": "measured", "filename": str(path)})
    # At bin centres the lookup returns the analytic value exactly.
    th, td, pd = [a.reshape(-1)[::997] for a in measured.bin_centres()]
    idx = measured.merl_index(th, td, pd)
    np.testing.assert_allclose(m.table[:, idx], table.reshape(3, -1)[:, idx])
    # Elsewhere, nearest-bin lookup tracks the smooth analytic model (median relative error below 5%).
    wi, wo = _hemi(4000, rng), _hemi(4000, rng)
    ref, got = model.eval(wi, wo), m.eval(wi, wo)
    ok = ref[:, 1] > 1e-3
    assert np.median(np.abs(got[ok] - ref[ok]) / ref[ok]) < 0.05


def test_merl_half_diff_is_consistent():
    # Rebuilding (wi, wo) from the half/difference angles of random pairs gives the pairs back.
    rng = np.random.default_rng(5)
    wi, wo = _hemi(500, rng), _hemi(500, rng)
    th, ph, td, pd = measured.half_diff(wi, wo)
    d = np.stack([np.sin(td) * np.cos(pd), np.sin(td) * np.sin(pd), np.cos(td)], -1)
    ct, st = np.cos(th), np.sin(th)
    x = ct * d[:, 0] + st * d[:, 2]
    z = -st * d[:, 0] + ct * d[:, 2]
    cp, sp = np.cos(ph), np.sin(ph)
    back = np.stack([cp * x - sp * d[:, 1], sp * x + cp * d[:, 1], z], -1)
    np.testing.assert_allclose(back, wi, atol=1e-10)


@pytest.mark.parametrize("spec, match", [
    ("roughconductor:alpha=-1", "roughconductor.alpha=-1.0 is out of range"),
    ("phong:exponent=abc", "phong.exponent='abc' is not a number"),
    ("velvet:sheen=1", "unknown BRDF type 'velvet'"),
    ("diffuse:albedo=0.5", "unknown key 'albedo' (allowed: reflectance)"),
    ("roughconductor:distribution=phong", "not allowed (allowed: ggx, beckmann)"),
    ("roughconductor:alpha=0.1,alpha_u=0.2", "not both"),
    ("phong:kd=0.5,ks=0.8", "at most 1"),
    ("diffuse:reflectance=[1,2]", "one or three numbers"),
    ("measured", "missing key 'filename'"),
    ("diffuse:reflectance", "is not key=value"),
])
def test_bad_specs(spec, match):
    with pytest.raises(AllfreqError, match=match.replace("(", r"\(").replace(")", r"\)").replace("[", r"\[")):
        brdf.load(spec)


def test_merl_wrong_size(tmp_path):
    p = tmp_path / "short.binary"
    p.write_bytes(np.array([90, 90, 180], "<i4").tobytes() + bytes(800))
    with pytest.raises(AllfreqError, match="truncated or wrong size"):
        brdf.load({"type": "measured", "filename": str(p)})
    p.write_bytes(np.array([1, 2, 3], "<i4").tobytes())
    with pytest.raises(AllfreqError, match="not a MERL BRDF file"):
        brdf.load({"type": "measured", "filename": str(p)})


def test_spec_shorthand_equals_dict():
    a = brdf.load("roughconductor:alpha=0.3,distribution=beckmann")
    b = brdf.load_dict({"type": "roughconductor", "alpha": 0.3, "distribution": "beckmann"})
    assert a.spec == b.spec
    assert brdf.parse_spec("diffuse:reflectance=[0.1,0.2,0.3]") == {"type": "diffuse", "reflectance": [0.1, 0.2, 0.3]}


def test_user_registry():
    @brdf.register("test_constant")
    class Constant(brdf.BRDF):
        PARAMS = {"value": brdf.Param("float", 0.1, lo=0, hi=1 / np.pi)}

        def _eval(self, wi, wo):
            return np.full((wi.shape[0], 3), self.params["value"])

    f = brdf.load("test_constant:value=0.2")
    assert f.eval([[0, 0, 1]], [[0, 0, 1]])[0, 0] == 0.2
    assert "test_constant" in brdf.models()
