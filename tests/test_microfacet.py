"""``roughconductor`` (:mod:`allfreq.brdf.microfacet`) against Mitsuba 3's own (``mi.BSDF.eval``), anisotropic
included, and the sharp lights' compiled kernel of an anisotropic one against the model it evaluates."""

from __future__ import annotations

import numpy as np
import pytest

from allfreq import brdf, sharp
from test_plastic import MITSUBA_EVAL_RTOL, _close, _directions, _mitsuba_eval

#: A copper-like complex index (RGB), given to both sides as numbers.
ETA, K = [0.2, 0.92, 1.1], [3.9, 2.45, 2.14]
#: The compiled kernel (float64, fastmath) against the model's NumPy evaluation: rounding only.
KERNEL_RTOL = 1e-9


@pytest.mark.parametrize("distribution", ["ggx", "beckmann"])
@pytest.mark.parametrize("alphas", [(0.2, 0.2), (0.1, 0.3), (0.4, 0.05)])
def test_roughconductor_eval_is_mitsubas(distribution, alphas):
    """576 direction pairs, grazing ones included: α_u lies along the local x axis (the tangent) in both."""
    au, av = alphas
    wi, wo = _directions()
    pytest.importorskip("mitsuba")
    theirs = _mitsuba_eval({"type": "roughconductor", "distribution": distribution, "alpha_u": au, "alpha_v": av,
                            "eta": {"type": "rgb", "value": ETA}, "k": {"type": "rgb", "value": K},
                            "sample_visible": False}, wi, wo)
    ours = brdf.load({"type": "roughconductor", "distribution": distribution, "alpha_u": au, "alpha_v": av,
                      "eta": ETA, "k": K}).eval(wi, wo)
    assert _close(ours, theirs) <= MITSUBA_EVAL_RTOL, _close(ours, theirs)


@pytest.mark.parametrize("distribution", ["ggx", "beckmann"])
def test_the_anisotropic_sharp_lights_are_the_model(rng, distribution):
    """:func:`allfreq.sharp.shade_sharp_anisotropic` at random frames, views and lights is
    ``Σ_j v_j f(ω_j, ωo) max(0, n·ω_j) P_j`` with ``f`` the model's own eval in the point's (n, t) frame."""
    mat = brdf.load({"type": "roughconductor", "distribution": distribution, "alpha_u": 0.1, "alpha_v": 0.3,
                     "eta": ETA, "k": K, "specular_reflectance": [0.9, 0.8, 0.7]})
    assert sharp.anisotropic(mat) and not sharp.anisotropic(brdf.load("roughconductor:alpha=0.1"))
    p, j = 64, 5
    nrm = rng.normal(size=(p, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    tng = rng.normal(size=(p, 3))
    tng -= (tng * nrm).sum(1, keepdims=True) * nrm
    tng /= np.linalg.norm(tng, axis=1, keepdims=True)
    bit = np.cross(nrm, tng)
    wo = nrm + 0.8 * rng.normal(size=(p, 3))
    wo /= np.linalg.norm(wo, axis=1, keepdims=True)
    wo[(wo * nrm).sum(1) < 0.05] = nrm[(wo * nrm).sum(1) < 0.05]  # views above the horizon (no projection)
    dirs = rng.normal(size=(j, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    power = rng.uniform(0.5, 2.0, size=(j, 3))
    vis = rng.uniform(0.0, 1.0, size=(p, j)).astype(np.float32)
    out = np.zeros((p, 3))
    sharp.shade_sharp_anisotropic(vis, nrm, tng, wo, dirs, power, mat, out)
    local = lambda d: np.stack([d @ tng.T, d @ bit.T, d @ nrm.T], axis=-1)  # noqa: E731 (J, P, 3)
    lo = np.stack([(wo * tng).sum(1), (wo * bit).sum(1), (wo * nrm).sum(1)], axis=1)
    want = np.zeros((p, 3))
    for k, li in enumerate(local(dirs)):
        f = mat.eval(li, lo)
        want += (vis[:, k:k + 1] * np.maximum(li[:, 2:3], 0.0)) * f * power[k]
    assert want.max() > 0 and (want > 0).mean() > 0.3  # lights above most points' horizons
    np.testing.assert_allclose(out, want, rtol=KERNEL_RTOL, atol=KERNEL_RTOL * want.max())
