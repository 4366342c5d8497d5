"""``principled``: Mitsuba's own evaluation, tabulated once, against ``mi.BSDF.eval``; its colour parts."""

from __future__ import annotations

import numpy as np
import pytest

from allfreq import brdf
from allfreq.factor import random_hemisphere
from allfreq.formats import load_scene
from test_plastic import _mitsuba_eval

from conftest import run_cli

pytest.importorskip("mitsuba")

#: The table (64 × 64 × 32 in half/difference angles, trilinear) against Mitsuba's eval at random direction pairs,
#: relative L2 of f cos θi: measured 2.5% at roughness 0.3 (the GGX lobe of α 0.09 over ~15 θh samples) and 2.4%
#: with a clearcoat of gloss 0.5 (GTR1 α 0.05), 0.5–0.6% on rough ones.
TABLE_L2 = 0.04


@pytest.mark.parametrize("params", [{"roughness": 0.3}, {"roughness": 0.5, "metallic": 0.5},
                                    {"roughness": 0.25, "clearcoat": 0.6, "clearcoat_gloss": 0.5},
                                    {"roughness": 0.7, "sheen": 0.5, "spec_tint": 0.3, "sheen_tint": 0.5}])
def test_the_table_is_mitsubas_principled(params, rng):
    wi, wo = random_hemisphere(2000, rng), random_hemisphere(2000, rng)
    c = [0.7, 0.4, 0.2]
    theirs = _mitsuba_eval({"type": "principled", "base_color": {"type": "rgb", "value": c}, **params}, wi, wo)
    ours = brdf.load({"type": "principled", "base_color": c, **params}).eval(wi, wo)
    cos = wi[:, 2:3]
    assert np.linalg.norm((ours - theirs) * cos) / np.linalg.norm(theirs * cos) < TABLE_L2


def test_its_colour_parts_are_the_table_at_each_colour(rng):
    """Without a tint the two tables f(0), f(1) − f(0) give the material at any colour: the table Mitsuba makes
    at that colour, to float32 rounding; with a tint there are no parts (a texture counts as its mean)."""
    model = brdf.load({"type": "principled", "roughness": 0.4, "metallic": 0.3, "base_color": 0.5})
    dec = model.colour_parts()
    wi, wo = random_hemisphere(2000, rng), random_hemisphere(2000, rng)
    c = np.array([0.9, 0.2, 0.6])
    want = brdf.load(model.spec | {"base_color": c.tolist()}).eval(wi, wo)
    np.testing.assert_allclose(dec.eval(wi, wo, c), want, rtol=1e-5, atol=1e-6 * want.max())
    assert brdf.load({"type": "principled", "spec_tint": 0.2}).colour_parts() is None


def test_the_reader_maps_principled_and_refuses_transmission(tmp_path, capsys):
    xml = tmp_path / "p.xml"
    xml.write_text('<scene version="3.0.0"><shape type="rectangle"><bsdf type="principled">'
                   '<rgb name="base_color" value="0.8,0.2,0.1"/><float name="roughness" value="0.35"/>'
                   '<float name="eta" value="1.5"/><float name="clearcoat" value="0.2"/></bsdf></shape></scene>')
    with pytest.warns(UserWarning):
        spec = load_scene(xml).objects[0].brdf.spec
    assert spec["type"] == "principled" and abs(spec["roughness"] - 0.35) < 1e-6
    assert abs(spec["specular"] - 0.5) < 1e-6 and abs(spec["clearcoat"] - 0.2) < 1e-6  # eta 1.5 is specular 0.5
    xml.write_text('<scene version="3.0.0"><shape type="rectangle"><bsdf type="principled">'
                   '<float name="spec_trans" value="0.5"/></bsdf></shape></scene>')
    code, _, err = run_cli(["precompute", str(xml), "--out", str(tmp_path / "p.prt")], capsys)
    assert code == 2 and "spec_trans" in err and not (tmp_path / "p.prt").exists()
