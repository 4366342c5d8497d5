"""Separable factorization: exactness, optimality, colour stacking, lookups and persistence."""

from __future__ import annotations

import json

import numpy as np
import pytest

from allfreq import brdf, factor
from allfreq.errors import AllfreqError

from conftest import run_cli

#: float32 storage of the maps (eps 6e-8) times values of order 10: reconstructions agree to ~1e-6 relative.
MAP_F32_RTOL = 1e-6
#: Lambert is rank 1: its K=1 error is float32 round-off of the maps.
LAMBERT_TOL = 1e-6


def test_concentric_map_is_equal_area_and_invertible(rng):
    p, q = rng.uniform(-1, 1, 5000), rng.uniform(-1, 1, 5000)
    d = factor.concentric_to_dir(p, q)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1, atol=1e-12)
    assert (d[:, 2] >= 0).all()
    pp, qq = factor.dir_to_concentric(d)
    np.testing.assert_allclose(pp, p, atol=1e-10)
    np.testing.assert_allclose(qq, q, atol=1e-10)
    # Jacobian: |∂d/∂p × ∂d/∂q| is constant = 2π / 4 (the square [-1,1]² has area 4, the hemisphere 2π).
    h = 1e-6
    p, q = p * 0.98, q * 0.98  # stay off the square's diagonals and edges for the finite differences
    off = np.abs(np.abs(p) - np.abs(q)) > 1e-3
    dp = (factor.concentric_to_dir(p + h, q) - factor.concentric_to_dir(p - h, q)) / (2 * h)
    dq = (factor.concentric_to_dir(p, q + h) - factor.concentric_to_dir(p, q - h)) / (2 * h)
    jac = np.linalg.norm(np.cross(dp, dq), axis=1)[off]
    np.testing.assert_allclose(jac, np.pi / 2, rtol=1e-5)


def test_lambert_is_exact_at_k1():
    fac = factor.factorize("diffuse:reflectance=[0.8,0.5,0.2]", terms=1, resolution=32)
    assert fac.matrix_error(1) < LAMBERT_TOL
    dirs = factor.hemisphere_texel_dirs(32).reshape(-1, 3)
    wi = np.repeat(dirs[::7], 40, axis=0)
    wo = np.tile(dirs[::26], (dirs[::7].shape[0], 1))
    model = brdf.load("diffuse:reflectance=[0.8,0.5,0.2]")
    np.testing.assert_allclose(fac.reconstruct(wi, wo), factor.target(model, wi, wo), rtol=LAMBERT_TOL, atol=1e-9)


@pytest.mark.parametrize("spec", [
    "diffuse", "plastic:alpha=0.3", "roughconductor:alpha=0.3", "roughconductor:alpha=0.2,distribution=beckmann",
    "phong:exponent=10", "blinnphong:exponent=20", "ward:alpha_x=0.1,alpha_y=0.3",
    "ashikhmin_shirley:nu=20,nv=200,rs=0.5,rd=0.3",
])
def test_error_falls_monotonically_with_k(spec):
    fac = factor.factorize(spec, terms=8, resolution=16)
    model = fac.brdf()
    mat = [fac.matrix_error(k) for k in range(1, 9)]
    cont = [factor.relative_error_mc(fac, model, k=k, samples=40_000) for k in range(1, 9)]
    assert all(b <= a + 1e-12 for a, b in zip(mat, mat[1:], strict=False)), mat
    # The continuous error adds the (K-independent) resolution error: it falls too, to Monte Carlo noise.
    assert all(b <= a + 2e-3 for a, b in zip(cont, cont[1:], strict=False)), cont
    assert cont[-1] <= cont[0] + 1e-12


def test_maps_reproduce_the_truncated_matrix():
    # The error computed from the maps at the sample points equals the one the singular values promise.
    res = 12
    model = brdf.load("plastic:alpha=0.4")
    fac = factor.factorize(model, terms=5, resolution=res)
    a = factor.sample_matrix(model, res).reshape(3, res * res, res * res)
    approx = np.einsum("klm,kvwc->cvwlm", fac.light_maps, fac.view_maps).reshape(3, res * res, res * res)
    rel = np.sqrt(((approx - a) ** 2).sum() / (a**2).sum())
    np.testing.assert_allclose(rel, fac.matrix_error(5), rtol=1e-5)


def test_colour_costs_one_term():
    # A diffuse colour plus a white glossy lobe adds a rank-one term to the stacked matrix, so K+1 terms of the
    # coloured BRDF do at least as well (in absolute error) as K terms of the lobe alone.
    lobe = factor.factorize("plastic:alpha=0.3,diffuse_reflectance=0", terms=6, resolution=16)
    full = factor.factorize("plastic:alpha=0.3,diffuse_reflectance=[0.7,0.3,0.1]", terms=7, resolution=16)

    def abs_err(f, k):
        return np.sqrt(max(f.total_energy - np.sum(f.singular_values[:k] ** 2), 0))

    for k in range(1, 7):
        assert abs_err(full, k + 1) <= abs_err(lobe, k) * (1 + 1e-9) + 1e-12
    assert full.light_maps.shape == (7, 16, 16)  # K light maps shared by the channels
    assert full.view_maps.shape == (7, 16, 16, 3)  # the colour lives in the view maps


def test_grey_brdf_has_grey_view_maps():
    fac = factor.factorize("roughconductor:alpha=0.4", terms=3, resolution=12)
    np.testing.assert_allclose(fac.view_maps[..., 0], fac.view_maps[..., 2], rtol=1e-5, atol=1e-7)


def test_randomized_svd_matches_full():
    spec = "roughconductor:alpha=0.3"
    full = factor.factorize(spec, terms=4, resolution=24, randomized=False)
    rand = factor.factorize(spec, terms=4, resolution=24, randomized=True)
    np.testing.assert_allclose(rand.singular_values[:4], full.singular_values[:4], rtol=1e-6)
    rng = np.random.default_rng(2)
    wi, wo = factor.random_hemisphere(2000, rng), factor.random_hemisphere(2000, rng)
    np.testing.assert_allclose(rand.reconstruct(wi, wo), full.reconstruct(wi, wo), rtol=1e-4, atol=1e-5)


def test_full_rank_reconstructs_samples_exactly():
    res = 6
    model = brdf.load("ward:alpha_x=0.2,alpha_y=0.3")
    fac = factor.factorize(model, terms=res * res, resolution=res)
    dirs = factor.hemisphere_texel_dirs(res).reshape(-1, 3)
    wi = np.repeat(dirs, res * res, axis=0)
    wo = np.tile(dirs, (res * res, 1))
    ref = factor.target(model, wi, wo)
    np.testing.assert_allclose(fac.reconstruct(wi, wo), ref, rtol=1e-4, atol=1e-5 * ref.max())


def test_bilinear_lookup():
    res = 8
    c = 2 * (np.arange(res) + 0.5) / res - 1
    q, p = np.meshgrid(c, c, indexing="ij")
    maps = np.stack([3 * p - 2 * q + 1, p * 0 + 5])  # linear in (p, q): bilinear lookup is exact inside
    rng = np.random.default_rng(4)
    pp, qq = rng.uniform(c[0], c[-1], 300), rng.uniform(c[0], c[-1], 300)
    got = factor.bilinear(maps, factor.concentric_to_dir(pp, qq))
    np.testing.assert_allclose(got[:, 0], 3 * pp - 2 * qq + 1, atol=1e-9)
    np.testing.assert_allclose(got[:, 1], 5, atol=1e-12)


def test_save_load_round_trip(tmp_path):
    fac = factor.factorize("plastic:alpha=0.25,diffuse_reflectance=[0.5,0.4,0.3]", terms=3, resolution=16)
    fac.save(tmp_path / "f.npz")
    back = factor.Factorization.load(tmp_path / "f.npz")
    np.testing.assert_array_equal(back.light_maps, fac.light_maps)
    np.testing.assert_array_equal(back.view_maps, fac.view_maps)
    assert back.spec == fac.spec and back.brdf().spec == fac.spec
    arrays = fac.to_arrays()
    header = json.loads(bytes(arrays["header"]).decode())
    header["version"] = 99
    arrays["header"] = np.frombuffer(json.dumps(header).encode(), np.uint8)
    with pytest.raises(AllfreqError, match="format version 99"):
        factor.Factorization.from_arrays(arrays)
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(AllfreqError, match="not a readable"):
        factor.Factorization.load(tmp_path / "junk.npz")


def test_cli_report_plot_out(tmp_path, capsys):
    code, out, _ = run_cli(["factor", "diffuse", "phong:exponent=10", "--terms", "1,2", "--report",
                            "--resolution", "8", "--json"], capsys)
    rows = json.loads(out)
    assert code == 0 and len(rows) == 4 and rows[0]["matrix"] < LAMBERT_TOL
    code, out, _ = run_cli(["factor", "plastic:alpha=0.3", "--terms", "2", "--resolution", "12",
                            "--plot", tmp_path / "p.png", "--out", tmp_path / "f.npz"], capsys)
    assert code == 0 and (tmp_path / "p.png").stat().st_size > 10_000 and (tmp_path / "f.npz").exists()


@pytest.mark.parametrize("args, match", [
    (["roughconductor:alpha=-1", "--report"], "out of range"),
    (["phong:exponent=abc", "--report"], "is not a number"),
    (["nope", "--report"], "unknown BRDF type"),
    (["diffuse", "--terms", "x", "--plot", "a.png"], "not a comma-separated list"),
    (["diffuse", "--terms", "1,2", "--plot", "a.png"], "single K"),
    (["diffuse"], "nothing to do"),
])
def test_cli_bad_input(args, match, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, _, err = run_cli(["factor", *args], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and match in err
    assert not (tmp_path / "a.png").exists()


def test_cli_merl_wrong_size(tmp_path, capsys):
    p = tmp_path / "bad.binary"
    p.write_bytes(np.array([90, 90, 180], "<i4").tobytes() + bytes(16))
    code, _, err = run_cli(["factor", f"measured:filename={p}", "--report"], capsys)
    assert code == 2 and "truncated or wrong size" in err


def test_error_falls_monotonically_for_measured(tmp_path):
    # The MERL model too ("every model"): a file written from an analytic BRDF, factored like any other.
    from allfreq.brdf import measured

    path = tmp_path / "m.binary"
    measured.write_binary(path, measured.tabulate(brdf.load("plastic:alpha=0.35,diffuse_reflectance=0.4")))
    fac = factor.factorize({"type": "measured", "filename": str(path)}, terms=6, resolution=16)
    mat = [fac.matrix_error(k) for k in range(1, 7)]
    assert all(b <= a + 1e-12 for a, b in zip(mat, mat[1:], strict=False)), mat
    assert mat[-1] < mat[0]


def test_a_material_factored_again_is_the_same_and_its_own_copy():
    """The process's factorization cache (:data:`allfreq.factor.FACTOR_CACHE_SIZE`): the second factorization
    of a matrix is bit for bit the first's (the algorithm is deterministic), costs no NMF, and hands out copies
    (a caller that edits its maps does not edit the next caller's)."""
    from unittest import mock

    factor.clear_cache()
    first = factor.factorize("roughconductor:alpha=0.3", terms=3, resolution=12, method="nmf")
    with mock.patch.object(factor, "_nmf", side_effect=AssertionError("factored twice")):
        again = factor.factorize("roughconductor:alpha=0.3", terms=3, resolution=12, method="nmf")
    assert np.array_equal(first.light_maps, again.light_maps)
    assert np.array_equal(first.view_maps, again.view_maps) and first.meta == again.meta
    first.light_maps[...] = 0.0
    third = factor.factorize("roughconductor:alpha=0.3", terms=3, resolution=12, method="nmf")
    assert np.array_equal(third.light_maps, again.light_maps)
    factor.clear_cache()
    fresh = factor.factorize("roughconductor:alpha=0.3", terms=3, resolution=12, method="nmf")
    assert np.array_equal(fresh.light_maps, again.light_maps)
