"""Ray backends (allfreq.visibility): Embree, Mitsuba 3 (LLVM / CUDA) and the brute force agree on the same rays
and on the stored transport; ``--backend auto`` and its errors."""

from __future__ import annotations

import numpy as np
import pytest

from allfreq import transport, visibility
from allfreq.mesh import load_mesh
from allfreq.precompute import Settings, precompute
from allfreq.visibility import mitsuba as mitsuba_backend

from conftest import run_cli

#: Rays whose occlusion may differ between two float32 tracers: grazing rays through a shared edge or vertex,
#: where each engine's watertight test decides alone. Measured 8e-8 between Embree and Mitsuba (LLVM) on 12M
#: rays of a 25k-vertex torus knot; the bound leaves three orders of magnitude.
OCCLUSION_DISAGREE_TOL = 1e-4
#: The same for the closest hit's triangle, and the distance and barycentrics where the triangle agrees (float32
#: arithmetic of two different intersection routines: measured 2e-6 in t, 1.4e-4 in u at grazing angles).
HIT_DISAGREE_TOL = 1e-3
HIT_VALUE_TOL = 1e-3

needs_mitsuba = pytest.mark.skipif(mitsuba_backend.load_mitsuba("llvm_ad_rgb") is None,
                                   reason="Mitsuba 3 (llvm_ad_rgb) cannot run here: pip install mitsuba and "
                                          "Debian's libllvm19 (make test installs both)")
needs_cuda = pytest.mark.skipif(mitsuba_backend.load_mitsuba("cuda_ad_rgb") is None,
                                reason="no CUDA device for Mitsuba's cuda_ad_rgb (the GPU path)")


@pytest.fixture(scope="module")
def rays():
    """The occlusion rays of 300 vertices of a 3,000-vertex torus knot (6×16×16, upper hemispheres)."""
    m = load_mesh("builtin:torus_knot?vertices=3000")
    sel = slice(0, 3000, 10)
    pos, nrm = m.vertices[sel].astype(np.float64), m.normals[sel].astype(np.float64)
    sub_d, _ = transport.sub_directions(16, 1)
    counts = transport._count_rays(nrm, sub_d)
    off = np.zeros(counts.size + 1, dtype=np.int64)
    np.cumsum(counts, out=off[1:])
    o, d = np.empty((int(off[-1]), 3), np.float32), np.empty((int(off[-1]), 3), np.float32)
    transport._fill_rays(pos, nrm, 1e-4 * 3.0, sub_d, off, o, d)
    return m, o, d


def _agree(a: visibility.RayBackend, b: visibility.RayBackend, o, d) -> None:
    occ_a, occ_b = a.occluded(o, d), b.occluded(o, d)
    assert 0.05 < occ_a.mean() < 0.95  # the knot shadows itself: a test that can fail
    assert (occ_a != occ_b).mean() <= OCCLUSION_DISAGREE_TOL
    # primary-style rays from outside, toward the knot's centre region
    rng = np.random.default_rng(3)
    origins = rng.normal(size=(20000, 3))
    origins = 4.0 * origins / np.linalg.norm(origins, axis=1, keepdims=True)
    dirs = rng.normal(scale=0.3, size=(20000, 3)) - origins
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    ha, hb = a.intersect(origins, dirs), b.intersect(origins, dirs)
    assert 0.1 < (ha.tri >= 0).mean() < 0.9
    same = ha.tri == hb.tri
    assert 1 - same.mean() <= HIT_DISAGREE_TOL
    both = same & (ha.tri >= 0)
    for x, y in ((ha.t, hb.t), (ha.u, hb.u), (ha.v, hb.v)):
        assert np.abs(x[both] - y[both]).max() < HIT_VALUE_TOL
    assert (hb.tri[hb.tri < 0] == -1).all()


@needs_mitsuba
def test_mitsuba_llvm_agrees_with_embree(rays):
    m, o, d = rays
    _agree(visibility.make_backend(m.vertices, m.faces, "embree"),
           visibility.MitsubaBackend(m.vertices, m.faces, variant="llvm_ad_rgb"), o, d)


@needs_cuda
def test_mitsuba_cuda_agrees_with_embree(rays):
    m, o, d = rays
    _agree(visibility.make_backend(m.vertices, m.faces, "embree"),
           visibility.MitsubaBackend(m.vertices, m.faces, variant="cuda_ad_rgb"), o, d)


def test_embree_agrees_with_the_brute_force(rays):
    m, o, d = rays
    sub = slice(0, o.shape[0], 7)  # the brute force tests every triangle: a subset of the rays
    _agree(visibility.make_backend(m.vertices, m.faces, "bruteforce"),
           visibility.make_backend(m.vertices, m.faces, "embree"), o[sub], d[sub])


@needs_mitsuba
def test_stored_transport_is_the_same_on_mitsuba(tmp_path, capsys):
    """Both passes (direct and bounce) on Mitsuba against Embree: the same indices, values within float16's
    rounding, the same visibility bits; the file and ``info`` say which backend ran."""
    sc = "builtin:torus_knot?vertices=1500"
    kw = dict(cube=16, keep=64, bounce_rays=64, refine="off")  # a refined mesh follows the transport's last bits
    a = precompute(sc, tmp_path / "e.prt", Settings(backend="embree", **kw), material="roughconductor:alpha=0.3",
                   quiet=True)
    b = precompute(sc, tmp_path / "m.prt", Settings(backend="mitsuba", **kw), material="roughconductor:alpha=0.3",
                   quiet=True)
    oa, ob = a.objects[0], b.objects[0]
    assert oa.bounces == ob.bounces == 1
    assert (oa.index == ob.index).mean() > 0.999
    va, vb = oa.values_f32(), ob.values_f32()
    same = oa.index == ob.index
    np.testing.assert_allclose(vb[same], va[same], atol=1e-3 * np.abs(va).max())  # f16 rounding, a ray or two
    assert (oa.visibility != ob.visibility).mean() < 1e-4
    assert a.stats["backend"] == "embree" and b.stats["backend"].startswith("mitsuba (")
    code, out, _ = run_cli(["info", tmp_path / "m.prt"], capsys)
    assert code == 0 and "backend mitsuba (" in out


def test_auto_picks_mitsuba_where_it_runs_else_embree(monkeypatch):
    expect = "mitsuba" if mitsuba_backend.available_variant() else "embree"
    assert visibility.resolve("auto") == expect
    monkeypatch.setattr(mitsuba_backend, "available_variant", lambda: None)
    assert visibility.resolve("auto") == "embree"
    assert visibility.resolve("bruteforce") == "bruteforce"


def test_backend_errors(tmp_path, capsys, monkeypatch):
    code, _, err = run_cli(["precompute", "builtin:sphere?vertices=100", "--material", "diffuse", "--out",
                            tmp_path / "x.prt", "--backend", "optix"], capsys)
    assert code == 2 and "optix" in err
    monkeypatch.setattr(mitsuba_backend, "load_mitsuba", lambda variant="llvm_ad_rgb": None)
    monkeypatch.setattr(mitsuba_backend, "available_variant", lambda: None)
    code, _, err = run_cli(["precompute", "builtin:sphere?vertices=100", "--material", "diffuse", "--out",
                            tmp_path / "x.prt", "--backend", "mitsuba", "--quiet"], capsys)
    assert code == 2 and "Mitsuba 3 cannot run here" in err and "--backend embree" in err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "x.prt").exists()


def test_libllvm_older_than_the_minimum_is_never_picked(monkeypatch):
    """libLLVM 15 aborts the process on Mitsuba's render kernels (``LLVM ERROR: Cannot select ... fmaximum``,
    benchmarks/mitsuba_render_loop.py): the search takes the newest of at least MIN_LLVM, numerically (19 over
    a lexically later 15), none when only older ones are there, and an explicit DRJIT_LIBLLVM_PATH as it is."""
    from allfreq.visibility import mitsuba as vm

    found = {"/usr/lib/*/libLLVM-*.so*": ["/usr/lib/x/libLLVM-14.so", "/usr/lib/x/libLLVM-15.so.1",
                                          "/usr/lib/x/libLLVM-19.so"],
             "/usr/lib/*/libLLVM.so.*": ["/usr/lib/x/libLLVM.so.19.1"]}
    monkeypatch.delenv("DRJIT_LIBLLVM_PATH", raising=False)
    monkeypatch.setattr(vm.glob, "glob", lambda pattern: found[pattern])
    assert vm._llvm_version(vm.find_libllvm()) == 19
    found = {"/usr/lib/*/libLLVM-*.so*": ["/usr/lib/x/libLLVM-14.so", "/usr/lib/x/libLLVM-15.so.1"],
             "/usr/lib/*/libLLVM.so.*": []}
    assert vm.find_libllvm() is None and vm.MIN_LLVM > 15
    monkeypatch.setenv("DRJIT_LIBLLVM_PATH", "/opt/llvm/libLLVM.so")
    assert vm.find_libllvm() == "/opt/llvm/libLLVM.so"


@pytest.mark.parametrize("shape, dtype", [((50, 4, 3), np.float32), ((50, 3), np.float64), ((50, 16), np.float32)])
def test_interpolate_corners_is_the_barycentric_sum(shape, dtype):
    """The numba kernel the renderer interpolates ``t``, the visibility and the frames with holds to the
    barycentric sum written in numpy (its three gathered corners), in numpy's dtype for ``attr · u``: float64
    barycentrics make float64 sums, so the two agree to float64 round-off."""
    from allfreq.visibility import interpolate, interpolate_corners

    rng = np.random.default_rng(5)
    attr = rng.normal(size=shape).astype(dtype)
    corners = rng.integers(0, shape[0], (200, 3))
    u = rng.uniform(0, 0.5, 200)
    v = rng.uniform(0, 0.5, 200)
    w = (1 - u - v).reshape((-1,) + (1,) * (len(shape) - 1))
    uu, vv = (x.reshape(w.shape) for x in (u, v))
    want = attr[corners[:, 0]] * w + attr[corners[:, 1]] * uu + attr[corners[:, 2]] * vv
    got = interpolate_corners(attr, corners, u, v)
    assert got.dtype == want.dtype and got.shape == want.shape
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    faces = corners[::2]  # interpolate: the corners of triangles 0..99 of a face list
    np.testing.assert_allclose(interpolate(attr, np.arange(100), faces, u[::2], v[::2]), want[::2], rtol=1e-12,
                               atol=1e-12)
    assert interpolate_corners(attr, corners[:0], u[:0], v[:0]).shape == (0,) + shape[1:]
