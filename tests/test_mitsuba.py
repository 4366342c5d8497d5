"""External cross-check against Mitsuba 3 (optional: skipped when mitsuba or libLLVM is missing).

Mitsuba 3 is a dependency; its LLVM variant needs Debian's ``libllvm19`` (``make`` installs it).
"""

from __future__ import annotations

import pytest

from allfreq.bench import mitsuba_check

#: Relative mean of allfreq's reference against Mitsuba over the interior pixels. The Monte Carlo noise of a mean
#: over ~1,500 pixels × 64 samples is far below 1%; what remains is the 6×64×64 cube's area filtering of the
#: lighting and the ray offsets: "a few percent" (measured: under 1%).
BIAS_TOLERANCE = 0.03
#: Relative L2 at 64 samples per pixel is dominated by Mitsuba's per-pixel noise, and ``--quick``'s reference
#: shades one point per pixel where Mitsuba box-filters its pixel (measured 11–17% on 2026-12-18; 7–9% with the
#: full run's 2 × 2 points a pixel).
L2_TOLERANCE = 0.25
#: Relative mean of the PRT render against Mitsuba: the method's approximations (M = 200 light terms, N
#: coefficients, the visibility bits, the bounce's share of the slots) on top of the reference's. Measured within
#: 1% in the full benchmark (docs/results.md, "mitsuba": −0.8% to +0.3%).
RENDER_BIAS_TOLERANCE = 0.05


@pytest.fixture(scope="module")
def rows(quick_rows):
    """``allfreq bench mitsuba --quick``'s rows (shared with tests/test_bench.py: one run per session)."""
    if mitsuba_check.load_mitsuba() is None:
        pytest.skip("mitsuba (llvm_ad_rgb) cannot run here: it needs Debian's libllvm19 (make installs it)")
    return quick_rows("mitsuba")


def test_reference_agrees_with_mitsuba(rows):
    """Both integrators: ``direct`` against ``--bounces 0``, ``path`` (max_depth 3) against ``--bounces 1``."""
    assert len(rows) == 4 and {r["allfreq_bounces"] for r in rows} == {0, 1}
    for r in rows:
        assert abs(r["reference_vs_mitsuba_bias"]) < BIAS_TOLERANCE, r
        assert r["reference_vs_mitsuba_rel_l2"] < L2_TOLERANCE, r


def test_the_render_agrees_with_mitsuba(rows):
    """The PRT render, with the method's approximations, held to Mitsuba as the reference is. At 64 samples per
    pixel both are dominated by Mitsuba's noise, so which of the two is closer is not a fact to test: it tipped
    with the 6×32×32 visibility bits (render 7.2%, reference 7.4%), and the sharp lights keep the sun's own
    direction where the reference's lighting cube moves it to a texel centre (docs/glossy.md). A lost bounce
    (11–16% of the energy, docs/interreflection.md) fails the bias."""
    for r in rows:
        assert abs(r["render_vs_mitsuba_bias"]) < RENDER_BIAS_TOLERANCE, r
        assert r["render_vs_mitsuba_rel_l2"] < L2_TOLERANCE, r
