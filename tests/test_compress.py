"""The compressed transport (allfreq.compress): the kernel against its numpy reference, the full-rank round trip,
the file, the error it adds, and the errors on bad settings."""

from __future__ import annotations

import numpy as np
import pytest

from allfreq import compress, relight
from allfreq.formats import load_scene
from allfreq.precompute import Settings, _cluster_ordered, precompute
from allfreq.prt import read_prt

from conftest import run_cli

#: float32 sums of at most (B + 1) × J = 5 × 64 float16 products against the float64 reference
KERNEL_RTOL = 1e-5
#: every weight and vector entry is stored in 8 bits (compress.QUANT_MAX): a weight within half a step, 1/254 of its
#: cluster's largest weight on that vector, a value within half a step of its square root (a relative error of
#: about 1/q, q up to 127). On these Gaussian rows a rebuilt row of 17 vectors is then off by about 1%: measured
#: 0.9% (1.4% with linear steps for the values); bound with a 3× margin
ROUND_TRIP_RTOL = 0.03
#: The weights pass reads the weights as the file stores them, ``q · scale`` (compress.CPCA.cluster_weights_q8);
#: the numpy references, the rows kernel and the page read their float16 roundings, each within 2⁻¹² of it
#: (relative), and a vertex's t sums B of them with its cluster's mean. Relative to the largest |t|: measured up
#: to 2.8e-4 on these knots and rows (1.8e-4 on the 1M knot); bound with a 3.5× margin.
HALF_WEIGHTS_RTOL = 1e-3


def _close(got, want, rtol):
    """``got`` against ``want`` within ``rtol`` of ``want``'s largest magnitude (printed: the measured share)."""
    dev = float(np.abs(np.asarray(got, np.float64) - want).max() / np.abs(want).max())
    print(f"max |got - want| / max |want| = {dev:.2e}")
    assert dev <= rtol, dev


def _rows(v=400, k=2, n=24, size=6 * 8 * 8, seed=0):
    """Random sparse rows over a 6 × 8 × 8 cube with bounce coefficients (indices up to 2 size), ascending."""
    rng = np.random.default_rng(seed)
    index = np.sort(np.stack([[rng.choice(2 * size, n, replace=False) for _ in range(k)] for _ in range(v)]),
                    axis=2).astype(np.uint16)
    value = rng.standard_normal((v, k, n)).astype(np.float16)
    pos = rng.uniform(-1, 1, (v, 3))
    nrm = rng.standard_normal((v, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    return index, value, pos, nrm, size


def test_kernel_matches_reference():
    index, value, pos, nrm, size = _rows()
    cp = compress.fit(index, value.astype(np.float32), pos, nrm, size, cluster=64, basis=4, keep=64)
    assert cp.clusters == -(-400 // 64) and np.all(np.diff(cp.starts) >= 57)  # ⌈V / 64⌉ clusters of equal size
    rng = np.random.default_rng(1)
    light, blur = rng.uniform(0, 2, (size, 3)).astype(np.float32), rng.uniform(0, 1, (size, 3)).astype(np.float32)
    tint = rng.uniform(0.2, 1, (400, 2, 3)).astype(np.float32)
    got = compress.relight_cpca(cp, light, blur, tint)
    ref = compress.relight_reference(cp, light, blur, tint)
    np.testing.assert_allclose(got, ref, rtol=KERNEL_RTOL, atol=KERNEL_RTOL * np.abs(ref).max())


def test_the_stored_arrays_are_8_bit_and_read_back_as_fitted():
    """The file's arrays are 8-bit numbers and scales that give back the fitted float16 weights and values bit for
    bit; a version 8 file's float16 arrays (no scales) are read as they are."""
    index, value, pos, nrm, size = _rows()
    cp = compress.fit(index, value.astype(np.float32), pos, nrm, size, cluster=64, basis=4, keep=64)
    arrays = cp.to_arrays()
    assert arrays["weights"].dtype == np.int8 and arrays["basis_value"].dtype == np.int8
    assert np.abs(arrays["basis_value"]).max() == compress.QUANT_MAX  # each vector's largest value: a full step
    back = compress.CPCA.from_arrays(arrays, size, cp.meta)
    np.testing.assert_array_equal(back.weights.view(np.uint16), cp.weights.view(np.uint16))
    np.testing.assert_array_equal(back.basis_value.view(np.uint16), cp.basis_value.view(np.uint16))
    assert back.stored_nbytes == cp.stored_nbytes < cp.nbytes
    v8 = {"labels": arrays["labels"], "weights": cp.weights, "basis_index": cp.basis_index,
          "basis_value": cp.basis_value}
    old = compress.CPCA.from_arrays(v8, size, cp.meta)
    assert old.weight_scale is None and np.array_equal(old.weights, cp.weights)
    with pytest.raises(ValueError, match="without their scales"):
        compress.CPCA.from_arrays(v8 | {"weights": arrays["weights"]}, size, cp.meta)
    # the weights pass on either: the version 8 file's float16 weights as the numpy reference reads them, the
    # version 9 file's 8-bit ones (q · scale) to their float16 rounding
    light = np.random.default_rng(3).uniform(0, 1, (size, 3))
    j = cp.basis_index.shape[-1]
    idx, val = cp.basis_index.reshape(-1, j).astype(np.int64), cp.basis_value.reshape(-1, j).astype(np.float64)
    pd = np.einsum("rj,rjc->rc", val * (idx < size), light[np.minimum(idx, size - 1)])  # the direct halves
    pb = np.einsum("rj,rjc->rc", val * (idx >= size), light[np.maximum(idx - size, 0)])  # the bounce halves
    ref = compress.relight_reference(cp, light)  # the bounce half meets the same light here
    _close(compress.combine(old, pd, pb), ref, KERNEL_RTOL)
    _close(compress.combine(back, pd, pb), ref, HALF_WEIGHTS_RTOL)


def test_full_rank_round_trip():
    """With as many vectors as a cluster has rows and every coefficient kept, the rows come back."""
    index, value, pos, nrm, size = _rows(v=96, n=12)
    cp = compress.fit(index, value.astype(np.float32), pos, nrm, size, cluster=16, basis=16, keep=2 * size)
    dense = np.zeros((96, 2, 2 * size))
    np.put_along_axis(dense, index.astype(np.int64), value.astype(np.float64), axis=2)
    for k in range(2):
        rebuilt = compress.reconstruct(cp, np.arange(96), k, 2 * size)
        err = np.linalg.norm(rebuilt - dense[:, k]) / np.linalg.norm(dense[:, k])
        assert err < ROUND_TRIP_RTOL, err


@pytest.fixture(scope="module")
def knot_files(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("cpca")
    cfg = dict(cube=16, terms=2, keep=48, brdf_resolution=16, refine="off", vis_cube=16, bounce_rays=64)
    scene = "builtin:torus_knot?vertices=3000"
    material = "roughconductor:alpha=0.3"
    packed = precompute(scene, tmp / "cpca.prt", Settings(**cfg, compress="cpca", cpca_cluster=64),
                        material=material, quiet=True)
    # the uncompressed twin of the same scene renumbered as --compress cpca renumbers it: the same chunks, so the
    # bounce's rays (seeded by the chunk) are the same
    renumbered, _ = _cluster_ordered(load_scene(scene, material), Settings(**cfg, cpca_cluster=64), [False],
                                     [True])
    plain = precompute(renumbered, tmp / "plain.prt", Settings(**cfg), quiet=True)
    return plain.path, packed.path


def test_the_file_holds_the_input_vertices_cluster_by_cluster(knot_files):
    """--compress cpca renumbers an object's vertices so that each cluster's are consecutive: the same vertices
    (matched by position: the knot's are distinct) and frames, the same triangles in the same order."""
    _, packed = knot_files
    p = read_prt(packed)
    mesh = load_scene("builtin:torus_knot?vertices=3000", "roughconductor:alpha=0.3").objects[0].mesh
    a, b = mesh.vertices.astype(np.float32), p.vertices
    ia, ib = np.lexsort(a.T[::-1]), np.lexsort(b.T[::-1])
    np.testing.assert_array_equal(a[ia], b[ib])
    perm = np.empty(len(b), dtype=np.int64)  # file vertex -> input vertex
    perm[ib] = ia
    np.testing.assert_array_equal(perm[p.faces], mesh.faces)
    np.testing.assert_array_equal(p.normals, mesh.normals[perm].astype(np.float32))
    np.testing.assert_array_equal(p.objects[0].cpca.order, np.arange(len(perm)))
    assert np.all(np.diff(p.objects[0].cpca.labels()) >= 0)


def test_file_round_trip(knot_files):
    """The file holds what compress_prt makes of the same rows, and relights as it does."""
    plain, packed = knot_files
    p = read_prt(packed)
    o = p.objects[0]
    assert o.cpca is not None and o.index.shape[2] == 0 and o.meta["compress"]["clusters"] == -(-2992 // 64)
    mem = relight.PRTScene(compress.compress_prt(read_prt(plain), 64, compress.BASIS, compress.KEEP))
    light = relight.Lighting("builtin:studio", terms=200)
    a, b = relight.PRTScene(p).relight(light), mem.relight(light)
    np.testing.assert_array_equal(a.t[0], b.t[0])
    assert any("compressed (cpca)" in line for line in p.summary())
    # relight_dense (the rows' reference) follows the compressed object
    sl = light.sparse(p.cube)
    dense = relight.relight_dense(o, sl)
    t = relight.PRTScene(p).relight(sl).t[0]
    _close(t, dense, HALF_WEIGHTS_RTOL)


def test_the_column_layout_relights_as_the_cluster_kernel(knot_files):
    """The default layout reads only the light's columns of the cluster vectors (PRTScene._cpca_projections, then
    compress.combine); the rows layout every vector entry against the dense light (compress.relight_cpca). The same
    float16 vector values summed in another order, with the bounce half and its tint; the weights as stored (q ·
    scale) against their float16 roundings (HALF_WEIGHTS_RTOL)."""
    _, packed = knot_files
    p = read_prt(packed)
    assert p.objects[0].tint is not None and int(p.objects[0].cpca.basis_index.max()) >= 6 * p.cube ** 2
    for spec in ("builtin:studio", "builtin:sky?elevation=30"):
        light = relight.Lighting(spec, terms=200, rotation=relight.rotation("y:40"))
        rows = relight.PRTScene(p, layout="rows").relight(light).t[0]
        cols = relight.PRTScene(p, layout="columns").relight(light).t[0]
        _close(cols, rows, HALF_WEIGHTS_RTOL)


@pytest.mark.parametrize("tint", ["none", "untinted bounce", "one tint", "tint by vertex"])
def test_the_folded_projections_sum_back_to_the_combined_t(tint):
    """What the viewer's server side sends a page that holds the weights (compress.fold: the bounce half folded
    into the direct one where the tint is one value for the object) and what the page sums from it
    (compress.expand, in float64) give :func:`compress.combine`'s t: the same products in another order, float32
    round-off. Folding halves the bytes where it can; a tint that varies by vertex keeps both halves."""
    index, value, pos, nrm, size = _rows()
    cp = compress.fit(index, value.astype(np.float32), pos, nrm, size, cluster=64, basis=4, keep=64)
    nc, kk, nb1, _ = cp.basis_index.shape
    rng = np.random.default_rng(2)
    pd = rng.uniform(-1, 2, (nc * kk * nb1, 3)).astype(np.float32)
    pb = None if tint == "none" else rng.uniform(-1, 1, pd.shape).astype(np.float32)
    t = {"none": None, "untinted bounce": None,
         "one tint": np.broadcast_to(rng.uniform(0.2, 1, (1, kk, 3)), (400, kk, 3)).astype(np.float32),
         "tint by vertex": rng.uniform(0.2, 1, (400, kk, 3)).astype(np.float32)}[tint]
    want = compress.combine(cp, pd, pb, t)
    folded = compress.fold(cp, pd, pb, t)
    assert folded.shape == (nc, kk, nb1, 2 if tint == "tint by vertex" else 1, 3)
    assert (compress.one_tint(t) is not None) == (tint == "one tint")
    got = compress.expand(cp.labels(), cp.weights, folded, t)  # the float16 weights the page holds
    _close(got, want, HALF_WEIGHTS_RTOL)
    got1 = compress.expand(cp.labels(), cp.weights, folded[:, :1], t)  # the first K' terms alone
    _close(got1, want[:, :1], HALF_WEIGHTS_RTOL)


@pytest.mark.parametrize("tint", ["one tint", "tint by vertex"])
def test_the_8bit_projections_stay_within_half_a_step(tint):
    """The projections the server side sends in 8 bits (compress.quantize_projections, each cluster's weight scales
    folded in) and the 8-bit weights the page sums them with (CPCA.weights_q8): every number is within half a
    step of its scale's (its cluster, term and half: the mean's and the vectors'), and each vertex's t is within
    the sum of its terms' half steps of combine's t, ``½ (step_0 + Σ_b |q_b| step_1)`` per half, the bounce
    half's times the tint (a bound, not a tolerance: the error of rounding each number once), plus float32
    round-off."""
    index, value, pos, nrm, size = _rows()
    cp = compress.fit(index, value.astype(np.float32), pos, nrm, size, cluster=64, basis=4, keep=64)
    nc, kk, nb1, _ = cp.basis_index.shape
    rng = np.random.default_rng(3)
    pd = rng.uniform(-1, 2, (nc * kk * nb1, 3)).astype(np.float32)
    pb = rng.uniform(-1, 1, pd.shape).astype(np.float32)
    pd[: kk * nb1] *= 1e-3  # a dim cluster: its own scales keep its numbers' relative steps
    t = rng.uniform(0.2, 1, (400, kk, 3)).astype(np.float32)
    if tint == "one tint":
        t[:] = t[:1]
    folded = compress.fold(cp, pd, pb, t)
    ws = cp.weight_scales()
    base, scales, q = compress.quantize_projections(folded, ws)
    assert scales.shape == (nc, kk, folded.shape[3], 2) and q.dtype == np.int8
    got = compress.dequantize_projections(base, scales, q)
    exact = folded.astype(np.float64)
    exact[:, :, 1:] *= ws[:, :, :, None, None]
    step = compress._projection_steps(scales, base, nb1).astype(np.float64)
    assert np.all(np.abs(got - exact) <= 0.5 * step * (1 + 1e-5) + 1e-30)
    assert np.all(compress.QUANT_MAX * step[:, :, 0, :, 0] >= np.abs(exact[:, :, 0]).max(axis=-1))  # none clipped
    dim = np.abs(got[0] - exact[0]).max() / np.abs(exact[0]).max()
    assert dim <= (1 + 2.0 ** -9) / (2 * compress.QUANT_MAX), dim  # the dim cluster keeps 8 bits of its own
    wq = cp.weights_q8()
    # the stored weights, q times their scale, as held in float16
    np.testing.assert_allclose(wq.astype(np.float32) * ws[cp.labels()], cp.weights.astype(np.float32), rtol=2.0 ** -11)
    page = compress.expand(cp.labels(), wq, got, t)
    want = compress.combine(cp, pd, pb, t)
    lab = cp.labels()
    s = step[lab]  # (V, K, B + 1, H, 1)
    halves = 0.5 * (s[:, :, 0, :, 0] + np.einsum("vkb,vkh->vkh", np.abs(wq).astype(np.float64), s[:, :, 1, :, 0]))
    bound = halves[:, :, :1] if folded.shape[3] == 1 else halves[:, :, :1] + t * halves[:, :, 1:]
    assert np.all(np.abs(page - want) <= bound * (1 + 1e-4) + 1e-6 * np.abs(want).max())


def test_auto_compresses_the_objects_from_its_threshold_on(tmp_path, monkeypatch):
    """``--compress auto`` (the default) stores an object of at least ``AUTO_VERTICES`` vertices as clusters and
    keeps the rows of the others, in one file (the threshold lowered here from 150,000, so that the demo's
    1,500-vertex knot is past it and its 400-vertex floor is not). The floor's t is the uncompressed run's (the
    same rows: the knot's renumbering moves only its own vertices, float32 round-off), the knot's within the
    error the compression reports (relative L2 under the studio's smooth rest: what ``info`` prints)."""
    monkeypatch.setattr(compress, "AUTO_VERTICES", 1000)
    cfg = dict(cube=16, terms=2, keep=48, refine="off", bounces=0, cpca_cluster=64, cpca_basis=4, cpca_keep=64)
    scene = "builtin:demo?vertices=1500&floor=400"
    auto = read_prt(precompute(scene, tmp_path / "auto.prt", Settings(**cfg), quiet=True).path)
    plain = read_prt(precompute(scene, tmp_path / "none.prt", Settings(**cfg, compress="none"), quiet=True).path)
    assert [o.cpca is not None for o in auto.objects] == [True, False]
    assert all(o.cpca is None for o in plain.objects)
    said = "\n".join(auto.summary())  # info: the compressed object's clusters, the other's reason for its rows
    assert "compressed (cpca)" in said and "rows, not compressed (--compress auto compresses objects from 1,000" in said
    assert "not compressed" not in "\n".join(plain.summary())
    light = relight.Lighting("builtin:studio", terms=200, rotation=relight.rotation("y:30"))
    ta, tp = relight.PRTScene(auto).relight(light).t, relight.PRTScene(plain).relight(light).t
    _close(ta[1], tp[1], 1e-5)
    knot = auto.objects[0]
    order = np.argsort(np.argsort(auto.vertices[: ta[0].shape[0]].view("V12").ravel()))
    back = np.argsort(plain.vertices[: tp[0].shape[0]].view("V12").ravel())[order]  # the knot's renumbering
    err = np.linalg.norm(ta[0] - tp[0][back]) / np.linalg.norm(tp[0][back])
    assert 0 < err < max(0.15, 3 * knot.meta["compress"]["error"]), err


def test_the_clis_compress_choices_are_the_librarys():
    """``precompute --compress`` offers :data:`allfreq.compress.CHOICES` with the library's default (the CLI
    names them without importing the numba module) and its help gives the threshold of ``auto``."""
    from allfreq.cli import build_parser

    sub = next(a for a in build_parser()._actions if hasattr(a, "choices") and isinstance(a.choices, dict))
    pre = sub.choices["precompute"]
    opt = next(a for a in pre._actions if "--compress" in a.option_strings)
    assert tuple(opt.choices) == compress.CHOICES and opt.default == Settings().compress == "auto"
    assert f"{compress.AUTO_VERTICES:,}" in opt.help


def test_a_kept_transfer_is_not_written_over_by_the_next_light_change(knot_files):
    """A light change writes a compressed object's t and the sharp lights' visibility into arrays kept from the
    light change before (relight._Scratch: no fresh 48–64 MB to page in at 1M vertices), but never into one a
    caller still holds: transfers kept side by side keep their own numbers, and an array let go is used again."""
    _, packed = knot_files
    sc = relight.PRTScene(packed)
    l1, l2 = (relight.Lighting("builtin:studio", terms=200, rotation=relight.rotation(f"y:{a}")) for a in (10, 70))
    a = sc.relight(l1)
    assert a.vis is not None and a.vis[0].shape[1] > 0  # the sharp lights' visibility comes from the pool too
    a_t, a_vis = a.t[0].copy(), a.vis[0].copy()
    b = sc.relight(l2)
    c = sc.relight(l1)
    for x, y in ((a, b), (a, c), (b, c)):
        assert not np.shares_memory(x.t[0], y.t[0]) and not np.shares_memory(x.vis[0], y.vis[0])
    np.testing.assert_array_equal(a.t[0], a_t)
    np.testing.assert_array_equal(a.vis[0], a_vis)
    np.testing.assert_array_equal(c.t[0], a_t)  # the same light, the same numbers, in another array
    assert not np.array_equal(b.t[0], a_t)
    where = c.t[0].__array_interface__["data"][0]
    del c, x, y
    d = sc.relight(l2)
    assert d.t[0].__array_interface__["data"][0] == where  # c's array, let go, is d's
    np.testing.assert_array_equal(d.t[0], b.t[0])


#: The compression's added error in t under the studio on this 3,000-vertex knot, 64 vertices a cluster: measured
#: 11.6% (studio) and 10.9% (sky) since the wide sharp-light rule (coarse clusters: each holds 2% of the surface;
#: the 25k knot at 128 is 5%). The rule takes the studio's fill light out of the transport too, so ``t`` holds
#: only the dim rest and its relative error is larger (9.5% under the narrow rule); the picture's error, which
#: the sharp lights' exact part dilutes, is what issue 41 bounds. Bound with a margin
COARSE_T_ERROR = 0.13


def test_added_error_is_bounded(knot_files):
    """Compressed against uncompressed t under two lights (the recorded error is the first's)."""
    plain, packed = knot_files
    a, b = relight.load(plain), relight.load(packed)
    recorded = b.objects[0].meta["compress"]["error"]
    for spec in ("builtin:studio", "builtin:sky?elevation=30"):
        light = relight.Lighting(spec, terms=200)
        ta, tb = a.relight(light).t[0], b.relight(light).t[0]
        err = np.linalg.norm(ta - tb) / np.linalg.norm(ta)
        assert err < COARSE_T_ERROR, (spec, err)
        if spec == "builtin:studio":  # the record meets the bounce half with the unblurred light: 0.088 vs 0.095
            assert err == pytest.approx(recorded, rel=0.2)


@pytest.mark.parametrize("flags", [["--compress", "zip"], ["--compress", "cpca", "--cpca", "1,8,256"],
                                   ["--compress", "cpca", "--cpca", "64,8"]])
def test_bad_settings(capsys, tmp_path, flags):
    out = tmp_path / "x.prt"
    code, _, err = run_cli(["precompute", "builtin:sphere?vertices=200", "--out", str(out)] + flags, capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert not out.exists()


def test_a_refined_floor_keeps_its_order_and_the_rest_is_renumbered(tmp_path):
    """A receiver the refinement splits (a 2-triangle floor) keeps its vertex order and gets its clusters from its
    refined mesh; the sphere above it is numbered cluster by cluster. Both relight as their clusters say."""
    toml = tmp_path / "s.toml"
    toml.write_text('[[objects]]\nmesh = "builtin:ground?vertices=4&size=4"\nname = "floor"\n'
                    'material = "diffuse:reflectance=0.5"\n'
                    '[[objects]]\nmesh = "builtin:sphere?vertices=2000&radius=0.5"\nname = "ball"\n'
                    'material = "roughconductor:alpha=0.3"\n')
    p = precompute(toml, tmp_path / "s.prt", Settings(cube=8, terms=2, keep=32, brdf_resolution=16, bounces=0,
                                                       vis_cube=8, max_vertices=4000, compress="cpca",
                                                       cpca_cluster=32), quiet=True)
    back = read_prt(p.path)
    floor, ball = back.objects
    assert floor.meta["vertex_count"] > 4  # refined
    assert np.all(np.diff(ball.cpca.labels()) >= 0) and not np.all(np.diff(floor.cpca.labels()) >= 0)
    light = relight.Lighting("builtin:sky?elevation=30", terms=200)
    sc = relight.PRTScene(back)
    got = sc.relight(light, visibility=False).t
    for i, o in enumerate(back.objects):
        sl = light.sparse_smooth(back.cube) if o.sharp else light.sparse(back.cube)
        ref = compress.relight_reference(o.cpca, sl.dense().reshape(-1, 3))
        _close(got[i], ref, HALF_WEIGHTS_RTOL)


def test_the_principal_directions_are_the_svds():
    """``compress._principal`` (the Gram matrix's eigenvectors, the fit's fast path) gives the right singular
    vectors of the centred rows that ``np.linalg.svd`` gives, up to sign, to round-off for well separated
    singular values; a rank-3 cluster gets three directions, not noise ones (PRINCIPAL_FLOOR)."""
    rng = np.random.default_rng(4)
    x = rng.normal(size=(60, 5)) @ np.diag([50, 20, 8, 3, 1.0]) @ rng.normal(size=(5, 700))
    x += 1e-3 * rng.normal(size=x.shape)
    x -= x.mean(axis=0)
    got = compress._principal(x, 4)
    want = np.linalg.svd(x, full_matrices=False)[2][:4]
    assert got.shape == want.shape
    np.testing.assert_allclose(np.abs(np.sum(got * want, axis=1)), 1.0, atol=1e-9)
    low = rng.normal(size=(40, 3)) @ rng.normal(size=(3, 300))
    low -= low.mean(axis=0)
    assert compress._principal(low, 8).shape[0] == 3
    assert compress._principal(np.zeros((10, 30)), 8).shape == (0, 30)
