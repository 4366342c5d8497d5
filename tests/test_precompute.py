"""Precomputation: analytic transport, references, the .prt file, resume, and bad input."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

from allfreq import factor, formats, prt, relight, transport, wavelet
from allfreq.precompute import Interrupted, Settings, precompute
from allfreq.visibility import BruteForceBackend, EmbreeBackend

from conftest import run_cli

#: Furnace / half-wall tolerance. The cube's texel-centre quadrature of ∫ cos dω over the hemisphere is exact to
#: ~1e-3 at 6×16×16 (the horizon falls on texel edges for a +Y normal); float16 storage adds ~1e-3 relative
#: per coefficient. 0.5% bounds both.
FURNACE_TOL = 5e-3
#: float16 keeps 11 significant bits: 2^-11 relative per stored value.
F16_RTOL = 2.0**-10


def _wall_scene(tmp_path: Path) -> Path:
    """A small Lambert floor whose centre vertex has a huge wall at x = 0.01 blocking its +X half."""
    wall = tmp_path / "wall.obj"
    wall.write_text("v 0.01 0 -100\nv 0.01 0 100\nv 0.01 100 100\nv 0.01 100 -100\nf 1 2 3\nf 1 3 4\n")
    toml = tmp_path / "wall.toml"
    toml.write_text(
        '[[objects]]\nmesh = "builtin:ground?vertices=9&size=1"\nmaterial = { type = "diffuse", reflectance = 0.8 }\n'
        '[[objects]]\nmesh = "wall.obj"\nmaterial = "diffuse"\n')
    return toml


def _radiance(o: prt.ObjectData, v: int, light_coeffs: np.ndarray, wo_local: np.ndarray) -> np.ndarray:
    """Σ_k G_k(ωo) (T_k · L) for vertex ``v`` of object ``o`` (dense light coefficients (6N², 3))."""
    vals = o.values_f32()[v]  # (K, N)
    t = np.einsum("kn,knc->kc", vals, light_coeffs[o.index[v].astype(np.int64)])
    return np.einsum("kc,kc->c", o.factorization.view(wo_local[None])[0], t)


def _uniform_coeffs(n: int, value: float = 1.0) -> np.ndarray:
    return np.moveaxis(wavelet.haar2d(np.full((3, 6, n, n), value)), 0, -1).reshape(-1, 3)


def test_furnace_lambert_plane(tmp_path):
    # An unoccluded Lambert vertex under L = 1 reflects ρ L in every direction.
    out = precompute("builtin:ground?vertices=9&size=1", tmp_path / "g.prt", Settings(cube=16, keep=128, bounces=0),
                     material="diffuse:reflectance=0.7", quiet=True)
    o = out.objects[0]
    assert o.terms == 1  # a Lambert-only object needs and uses one term
    centre = int(np.argmin(np.linalg.norm(out.vertices, axis=1)))
    for wo in ([0, 0, 1.0], [0.6, 0, 0.8], [0, -0.8, 0.6]):
        np.testing.assert_allclose(_radiance(o, centre, _uniform_coeffs(16), np.array(wo)), 0.7, rtol=FURNACE_TOL)


def test_half_blocked_hemisphere_gets_half(tmp_path):
    out = precompute(_wall_scene(tmp_path), tmp_path / "w.prt", Settings(cube=16, keep=6 * 16 * 16, bounces=0),
                     quiet=True)
    o = out.objects[0]
    centre = int(np.argmin(np.linalg.norm(out.vertices[:9], axis=1)))
    e = _radiance(o, centre, _uniform_coeffs(16), np.array([0, 0, 1.0]))
    np.testing.assert_allclose(e, 0.8 / 2, rtol=FURNACE_TOL)


@pytest.fixture(scope="module")
def knot():
    sc = formats.load_scene("builtin:torus_knot?vertices=400", "plastic:alpha=0.3,diffuse_reflectance=[0.5,0.3,0.2]")
    fac = factor.factorize(sc.objects[0].brdf, terms=3, resolution=16)
    return sc, fac


def test_kernel_equals_dense_reference(knot):
    sc, fac = knot
    be = EmbreeBackend(sc.vertices, sc.faces)
    sel = np.arange(0, sc.n_vertices, 23)
    n, eps = 8, 1e-4 * sc.diagonal
    args = (sc.vertices[sel], sc.normals[sel], sc.tangents[sel], fac, n)
    fast = transport.transport_chunk(be, *args, keep=6 * n * n, supersample=2, epsilon=eps)
    dense = transport.dense_transport(be, *args, supersample=2, epsilon=eps)
    coeffs = wavelet.haar2d(dense).reshape(len(sel), fac.terms, -1)
    got = np.zeros_like(coeffs)
    for v in range(len(sel)):
        for k in range(fac.terms):
            np.add.at(got[v, k], fast.indices[v, k], fast.values[v, k])
    # float32 accumulation in the kernel against float64 in numpy
    np.testing.assert_allclose(got, coeffs, atol=1e-6 * np.abs(coeffs).max())
    # Truncated: the kernel keeps the largest coefficients and reports exactly their energy fraction.
    trunc = transport.transport_chunk(be, *args, keep=40, supersample=2, epsilon=eps)
    kept = np.take_along_axis(coeffs, trunc.indices, axis=-1)
    np.testing.assert_allclose(kept, trunc.values, atol=1e-6 * np.abs(coeffs).max())
    total = (coeffs**2).sum(-1)
    np.testing.assert_allclose(trunc.energy_kept, (kept**2).sum(-1) / total, rtol=1e-5)
    best = np.sort(coeffs**2, axis=-1)[..., ::-1][..., :40].sum(-1) / total
    ci, cv = transport.compress_dense(dense, 40)  # the same rule (face averages + largest), with numpy
    # float32 (kernel) and float64 (numpy) may swap near-equal coefficients: compare what the choices keep.
    rule = (cv**2).sum(-1) / total
    assert (trunc.energy_kept >= rule * (1 - 1e-4)).all()  # the kernel never keeps less than the numpy rule
    np.testing.assert_allclose(trunc.energy_kept, rule, rtol=5e-3)
    dc = np.arange(6) * 64
    has = np.abs(coeffs[..., dc]) > 1e-6 * np.abs(coeffs).max()  # averages that are not round-off zeros
    assert all(set(dc[has[v, k]]) <= set(trunc.indices[v, k]) for v in range(len(sel)) for k in range(3))
    assert (trunc.energy_kept <= best * (1 + 1e-6)).all()  # plain top-40 is the energy optimum


def test_embree_equals_bruteforce(knot):
    sc, fac = knot
    sel = np.arange(0, sc.n_vertices, 37)
    args = (sc.vertices[sel], sc.normals[sel], sc.tangents[sel], fac, 8)
    a = transport.transport_chunk(EmbreeBackend(sc.vertices, sc.faces), *args, keep=384, epsilon=1e-4 * sc.diagonal)
    b = transport.transport_chunk(BruteForceBackend(sc.vertices, sc.faces), *args, keep=384,
                                  epsilon=1e-4 * sc.diagonal)
    np.testing.assert_allclose(a.values, b.values, atol=1e-6)


#: the reported energy is float16 as the file stores it (relative rounding up to 2⁻¹¹), on float32 sums (1e-5)
ENERGY_RTOL = 2.0 ** -11 + 1e-5


def test_energy_kept_is_at_least_reported(tmp_path, knot):
    sc, _ = knot
    out = precompute(sc, tmp_path / "k.prt", Settings(cube=8, terms=3, keep=48, brdf_resolution=16, bounces=0),
                     quiet=True)
    o = out.objects[0]
    fac = o.factorization
    sel = np.arange(0, sc.n_vertices, 41)
    dense = transport.dense_transport(EmbreeBackend(sc.vertices, sc.faces), sc.vertices[sel], sc.normals[sel],
                                      sc.tangents[sel], fac, 8, epsilon=out.settings["epsilon"])
    coeffs = wavelet.haar2d(dense).reshape(len(sel), fac.terms, -1)
    kept = np.take_along_axis(coeffs, o.index[sel].astype(np.int64), axis=-1)
    frac = (kept**2).sum(-1) / (coeffs**2).sum(-1)
    assert (frac >= o.energy[sel] * (1 - ENERGY_RTOL)).all()


def test_prt_round_trip_and_info(tmp_path, capsys, knot):
    sc, _ = knot
    path = tmp_path / "k.prt"
    out = precompute(sc, path, Settings(cube=8, terms=2, keep=32, brdf_resolution=16, refine="off"), quiet=True)
    back = prt.read_prt(path)
    np.testing.assert_array_equal(back.objects[0].index, out.objects[0].index)
    np.testing.assert_array_equal(back.objects[0].value, out.objects[0].value)
    np.testing.assert_array_equal(back.faces, sc.faces)
    np.testing.assert_allclose(back.vertices, sc.vertices, rtol=1e-6)
    assert back.objects[0].factorization.spec == sc.objects[0].brdf.spec
    assert back.attrs["scene"]["hash"] == sc.content_hash()
    assert back.stats["rays"] > 0 and back.stats["rays_per_s"] > 0
    assert back.objects[0].value.dtype == np.float16 and back.objects[0].index.dtype == np.uint16
    assert [p.name for p in tmp_path.iterdir()] == ["k.prt"]  # no temporary or partial files left behind
    code, text, _ = run_cli(["info", path], capsys)
    assert code == 0 and "400 vertices" in text and "K = 2" in text
    code, text, _ = run_cli(["info", path, "--json"], capsys)
    assert json.loads(text)["format"] == "allfreq.prt"


def _spheres(folder: Path, count: int) -> Path:
    """A TOML scene of ``count`` small spheres in a row, two glossy materials and a diffuse one in turn."""
    mats = ['"roughconductor:alpha=0.3"', '"plastic:alpha_u=0.2,alpha_v=0.2"', '"diffuse:reflectance=0.6"']
    lines = []
    for i in range(count):
        lines += ["[[objects]]", 'mesh = "builtin:sphere?vertices=30"', f"material = {mats[i % 3]}",
                  f"transform = {{ translate = [{0.3 * i:.2f}, 0.1, 0.0], scale = 0.1 }}", ""]
    path = folder / f"spheres{count}.toml"
    path.write_text("\n".join(lines))
    return path


def _stored_arrays(path: Path) -> set[str]:
    """The arrays a .prt's zip holds (each has a zarr.json of node type array)."""
    with zipfile.ZipFile(path) as zf:
        return {n[: -len("/zarr.json")] for n in zf.namelist() if n.endswith("/zarr.json")
                and json.loads(zf.read(n)).get("node_type") == "array"}


def test_many_objects_are_a_few_arrays_and_one_factorization_a_material(tmp_path):
    """Issue 41, item 8: the file holds a material's factorization and table once, however many objects wear it,
    and every object's per-vertex arrays packed into a few; the read-back objects are the written ones."""
    cfg = Settings(cube=8, terms=2, keep=32, brdf_resolution=16, refine="off", vis_cube=8)
    few = precompute(_spheres(tmp_path, 3), tmp_path / "few.prt", cfg, quiet=True)
    many = precompute(_spheres(tmp_path, 12), tmp_path / "many.prt", cfg, quiet=True)
    # the same materials, four times the objects: not one array more (each object had a dozen of its own)
    assert len(_stored_arrays(tmp_path / "many.prt")) == len(_stored_arrays(tmp_path / "few.prt"))
    back = prt.read_prt(tmp_path / "many.prt")
    assert back.objects[0].factorization is back.objects[3].factorization  # one material, one factorization
    assert back.objects[0].factorization is not back.objects[1].factorization
    for o, w in zip(back.objects, many.objects, strict=True):
        np.testing.assert_array_equal(o.index, w.index)
        np.testing.assert_array_equal(o.value, w.value)
        np.testing.assert_array_equal(o.energy, w.energy)
        assert (o.visibility is None) == (w.visibility is None)
        if o.visibility is not None:
            np.testing.assert_array_equal(o.visibility, w.visibility)
            np.testing.assert_array_equal(o.brdf_table, w.brdf_table)
        np.testing.assert_array_equal(o.tint, w.tint)
        np.testing.assert_array_equal(o.factorization.view_maps, w.factorization.view_maps)
    # a packed array's bytes tampered with (a valid zip CRC): its recorded hash sees it
    member = next(n for n in zipfile.ZipFile(tmp_path / "many.prt").namelist()
                  if n.startswith("packed/transport/value/") and "/c/" in n)
    bad = tmp_path / "bad.prt"
    with zipfile.ZipFile(tmp_path / "many.prt") as zin, zipfile.ZipFile(bad, "w") as zout:
        for info in zin.infolist():
            data = zin.read(info)
            zout.writestr(info, data[:-1] + bytes([data[-1] ^ 1]) if info.filename == member else data)
    with pytest.raises(prt.FormatError):
        prt.read_prt(bad)
    assert few.objects[0].factorization.terms == 2


def test_the_kept_coefficients_do_not_depend_on_how_a_chunk_is_cut(tmp_path):
    """The selection's candidates are pre-filtered by the previous vertex of a block: on a flat floor, where many
    coefficients tie, the kept ones are still the same as each vertex shaded alone (a total order on ties)."""
    sc = formats.load_scene("builtin:ground?vertices=64&size=1", material="roughconductor:alpha=0.3")
    fac = factor.factorize(sc.objects[0].brdf, terms=2, resolution=16)
    backend = EmbreeBackend(sc.vertices, sc.faces)
    v, nrm, tng = sc.vertices, sc.normals, sc.tangents
    whole = transport.transport_chunk(backend, v, nrm, tng, fac, 8, 48)
    for a in range(0, v.shape[0], 7):  # chunks of 7 vertices: blocks of one, each its own full scan
        part = transport.transport_chunk(backend, v[a:a + 7], nrm[a:a + 7], tng[a:a + 7], fac, 8, 48)
        np.testing.assert_array_equal(part.indices, whole.indices[a:a + 7])
        np.testing.assert_array_equal(part.values, whole.values[a:a + 7])


def test_q8_storage_error_is_measured(tmp_path, knot):
    sc, _ = knot
    # budget "add": both keep the same 32 coefficients (with "equal" a q8 coefficient is smaller, so q8 keeps more)
    cfg = dict(cube=8, terms=2, keep=32, brdf_resolution=16, budget="add", bounces=0, refine="off")
    f16 = precompute(sc, tmp_path / "a.prt", Settings(**cfg), quiet=True)
    q8 = precompute(sc, tmp_path / "b.prt", Settings(storage="q8", **cfg), quiet=True)
    e16, e8 = f16.stats["quantization_error"], q8.stats["quantization_error"]
    assert 0 < e16 < F16_RTOL and e16 < e8 < 0.01  # 8 bits with a per-row scale: ≲ 1/127 relative
    back = prt.read_prt(tmp_path / "b.prt")
    a, b = f16.objects[0].values_f32(), back.objects[0].values_f32()
    assert np.sqrt(((a - b) ** 2).sum() / (a**2).sum()) < 0.01


def _corrupt(src: Path, dst: Path, member_suffix: str, mutate) -> None:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for info in zin.infolist():
            data = zin.read(info)
            if info.filename.endswith(member_suffix):
                data = mutate(data)
            zout.writestr(info, data)


def test_corrupt_truncated_tampered(tmp_path, capsys, knot):
    sc, _ = knot
    good = tmp_path / "k.prt"
    precompute(sc, good, Settings(cube=8, terms=1, keep=16, brdf_resolution=16), quiet=True)
    data = good.read_bytes()
    (tmp_path / "trunc.prt").write_bytes(data[: len(data) // 2])
    _corrupt(good, tmp_path / "tamper.prt", "zarr.json",
             lambda d: d.replace(b'"format": "allfreq.prt"', b'"format": "allfreq.prt"'))
    # Change transport bytes with a valid zip CRC: only the recorded sha256 can notice.
    _corrupt(good, tmp_path / "tamper2.prt", "geometry/vertices/c/0/0", lambda d: d[:-1] + bytes([d[-1] ^ 1]))
    meta = json.loads(zipfile.ZipFile(good).read("zarr.json"))
    meta["attributes"]["version"] = 99
    _corrupt(good, tmp_path / "v99.prt", "zarr.json",
             lambda d: json.dumps(meta).encode() if json.loads(d).get("node_type") == "group"
             and "format" in json.loads(d).get("attributes", {}) else d)
    (tmp_path / "junk.prt").write_bytes(b"hello")
    cases = {"trunc.prt": "not a .prt file", "tamper2.prt": "", "v99.prt": "format version 99",
             "junk.prt": "not a .prt file", "missing.prt": "no such"}
    for name, match in cases.items():
        code, _, err = run_cli(["info", tmp_path / name], capsys)
        assert code == 2 and len(err.strip().splitlines()) == 1 and match in err, (name, err)
    code, _, err = run_cli(["info", tmp_path / "tamper2.prt"], capsys)
    assert "hash" in err or "damaged" in err or "not a readable" in err


def test_resume_after_interrupt(tmp_path, knot, monkeypatch):
    sc, _ = knot
    cfg = Settings(cube=8, terms=2, keep=32, brdf_resolution=16, chunk=64, refine="off")  # chunk counts below
    clean = precompute(sc, tmp_path / "clean.prt", cfg, quiet=True)
    import allfreq.precompute as pc

    real = pc.shade_chunk
    calls = {"n": 0}

    def flaky(*a, **k):
        calls["n"] += 1
        if calls["n"] == 4:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(pc, "shade_chunk", flaky)
    out = tmp_path / "r.prt"
    with pytest.raises(Interrupted, match="3 of 7 chunks are saved"):
        precompute(sc, out, cfg, quiet=True)
    assert not out.exists() and len(list((tmp_path / "r.prt.partial").glob("chunk_*.npz"))) == 3
    monkeypatch.setattr(pc, "shade_chunk", real)
    resumed = precompute(sc, out, cfg, quiet=True)
    assert resumed.stats["resumed"] and not (tmp_path / "r.prt.partial").exists()
    np.testing.assert_array_equal(resumed.objects[0].index, clean.objects[0].index)
    np.testing.assert_array_equal(resumed.objects[0].value, clean.objects[0].value)


def test_resume_after_kill(tmp_path):
    exe = Path(sys.executable).with_name("allfreq")
    out = tmp_path / "k.prt"
    args = [str(exe), "precompute", "builtin:torus_knot?vertices=3000", "--material", "diffuse", "--cube", "16",
            "--chunk", "100", "--refine", "off", "--quiet", "--out", str(out)]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    partial = tmp_path / "k.prt.partial"
    deadline = time.time() + 120
    while time.time() < deadline and len(list(partial.glob("chunk_*.npz"))) < 3 and proc.poll() is None:
        time.sleep(0.05)
    if proc.poll() is not None:
        pytest.skip("the run finished before it could be killed")
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    saved = len(list(partial.glob("chunk_*.npz")))
    assert saved >= 3 and not out.exists()
    assert subprocess.run(args).returncode == 0
    assert out.exists() and not partial.exists()
    back = prt.read_prt(out)
    expected = formats.load_scene("builtin:torus_knot?vertices=3000", "diffuse").n_vertices
    assert back.stats["resumed"] and back.objects[0].index.shape[0] == expected


@pytest.mark.parametrize("setup, args, match", [
    (None, ["missing.obj", "--material", "diffuse"], "no such mesh file"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\n", ["points.obj", "--material", "diffuse"], "no faces"),
    ("v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n", ["nan.obj", "--material", "diffuse"], "NaN or infinite"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", ["tri.obj"], "needs --material"),
    ('[[objects]]\nmesh = "builtin:sphere?vertices=100"\n', ["s.toml"], "no material"),
    ('[[objects]]\nmesh = "builtin:sphere?vertices=100"\nmaterial = "phong:exponent=abc"\n', ["s.toml"],
     "not a number"),
    ('[[objects]]\nmesh = "builtin:cube"\nmaterial = "diffuse"\n', ["s.toml"], "unknown built-in mesh"),
    ('[[objects]]\nmesh = "builtin:sphere"\nmaterial = "diffuse"\ncolour = 1\n', ["s.toml"], "unknown key 'colour'"),
    ("[[objects]\n", ["s.toml"], "not a valid TOML"),
    (None, ["builtin:demo", "--cube", "12"], "not allowed"),
    (None, ["builtin:demo", "--keep", "99999"], "out of range"),
])
def test_bad_scenes(tmp_path, capsys, monkeypatch, setup, args, match):
    monkeypatch.chdir(tmp_path)
    if setup is not None:
        Path(args[0]).write_text(setup)
    code, _, err = run_cli(["precompute", *args, "--out", "o.prt", "--quiet"], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and match in err, err
    assert not Path("o.prt").exists() and not Path("o.prt.partial").exists()


def test_degenerate_faces_are_skipped_and_reported(tmp_path):
    p = tmp_path / "d.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 2 0 0\nf 1 2 3\nf 1 2 4\nf 1 1 3\n")
    with pytest.warns(UserWarning, match="skipped 2 degenerate"):
        sc = formats.load_scene(p, "diffuse")
    assert sc.objects[0].mesh.n_faces == 1 and "skipped 2 degenerate face(s)" in sc.notes[0]


def test_transforms_and_memory_bound(tmp_path):
    toml = tmp_path / "t.toml"
    toml.write_text('[[objects]]\nmesh = "builtin:sphere?vertices=200"\nmaterial = "diffuse"\n'
                    'transform = { translate = [1, 2, 3], rotate = [0, 90, 0], scale = 0.5 }\n')
    sc = formats.load_scene(toml)
    np.testing.assert_allclose(sc.vertices.mean(axis=0), [1, 2, 3], atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(sc.vertices - [1, 2, 3], axis=1), 0.5, rtol=1e-9)
    np.testing.assert_allclose(np.sum(sc.normals * (sc.vertices - [1, 2, 3]), axis=1), 0.5, rtol=1e-2)
    out = precompute(sc, tmp_path / "t.prt", Settings(cube=8, memory_mb=16, keep=32), quiet=True)
    assert out.stats["chunk_memory_mb"] <= 16


def test_cli_interrupt_exits_130_and_names_the_partial_folder(tmp_path, capsys, monkeypatch):
    import allfreq.precompute as pc

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(pc, "shade_chunk", interrupted)
    code, _, err = run_cli(["precompute", "builtin:sphere?vertices=200", "--material", "diffuse", "--cube", "8",
                            "--out", tmp_path / "s.prt", "--quiet"], capsys)
    assert code == 130 and "s.prt.partial" in err and "run the same command again" in err
    assert not (tmp_path / "s.prt").exists()


def test_a_material_shared_by_many_objects_is_factored_once(tmp_path, monkeypatch):
    """Issue 41: six objects of two untextured materials make two factorizations, not six, and each object's
    stored factorization is its material's."""
    from allfreq import factor as factor_mod

    calls = []
    real = factor_mod.factorize

    def counted(model, *a, **k):
        calls.append(json.dumps(model.spec, sort_keys=True, default=str))
        return real(model, *a, **k)

    monkeypatch.setattr(factor_mod, "factorize", counted)
    objs = "".join(f'[[objects]]\nmesh = "builtin:blob?vertices=60"\nname = "b{i}"\n'
                   f'material = "{"roughconductor:alpha=0.3" if i % 2 else "diffuse:reflectance=0.5"}"\n'
                   f'transform = {{ translate = [{1.2 * i}, 0, 0], scale = 0.4 }}\n' for i in range(6))
    toml = tmp_path / "m.toml"
    toml.write_text(objs)
    out = tmp_path / "m.prt"
    precompute(toml, out, Settings(cube=8, keep=16, refine="off", bounces=0), quiet=True)
    assert len(calls) == 2, calls
    scene = relight.load(out)
    for i, o in enumerate(scene.objects):
        same = scene.objects[i % 2]
        np.testing.assert_array_equal(o.factorization.light_maps, same.factorization.light_maps)


def test_objects_relit_in_groups_are_the_objects_relit_alone(tmp_path):
    """The column layout relights the objects that meet the light alike as one group (one kernel call, the
    window's occluders gathered per group and material): every object's ``t``, visibility and occluder
    radiance equal the rows layout's, which relights object by object (float32 sums in another order)."""
    objs = "".join(f'[[objects]]\nmesh = "builtin:blob?vertices=80"\nname = "b{i}"\n'
                   f'material = "{"roughconductor:alpha=0.1" if i % 2 else "diffuse:reflectance=0.6"}"\n'
                   f'transform = {{ translate = [{0.9 * i - 1.4}, 0.35, 0], scale = 0.35 }}\n' for i in range(4))
    objs += '[[objects]]\nmesh = "builtin:ground?vertices=100&size=4"\nname = "floor"\nmaterial = "diffuse"\n'
    toml = tmp_path / "g.toml"
    toml.write_text(objs)
    out = tmp_path / "g.prt"
    precompute(toml, out, Settings(cube=8, keep=32, refine="off", bounce_rays=16), quiet=True)
    light = relight.Lighting("builtin:studio", 100)
    cols, rows = relight.load(out, layout="columns"), relight.load(out, layout="rows")
    assert any(w > 0 for w in cols.lobe_windows()) and cols.has_bounce
    assert len(cols.columns()) < len(cols.objects)  # grouped
    a, b = cols.relight(light), rows.relight(light)
    for ta, tb in zip(a.t, b.t, strict=True):
        np.testing.assert_allclose(ta, tb, rtol=1e-5, atol=1e-6)
    for va, vb in zip(a.vis, b.vis, strict=True):
        assert (va is None) == (vb is None)
        if va is not None:
            np.testing.assert_array_equal(va, vb)
    occ = [(x, y) for x, y in zip(a.occluder, b.occluder, strict=True) if x is not None]
    assert occ
    for x, y in occ:
        assert x.radiance.max() > 0
        np.testing.assert_allclose(x.radiance, y.radiance, rtol=1e-5, atol=1e-6)


#: The address space granted beyond the warmed-up process (tests/memory_cap_child.py): the 10k-vertex knot at
#: cube 16 in chunks of 256 needs about 11 MB of chunk buffers and 5 MB of rows beside it; in one chunk of the
#: whole mesh, 446 MB of buffers (:func:`allfreq.transport.bytes_per_vertex`).
CAP_MB = 300


def test_a_run_under_a_memory_cap_fits_in_chunks_and_not_in_one(tmp_path):
    """``RLIMIT_AS`` in a subprocess, set after the process is warm: the same mesh precomputes in chunks of 256
    vertices and runs out of memory (a MemoryError, exit 3) as one chunk, so the chunks bound the memory."""
    child = Path(__file__).with_name("memory_cap_child.py")
    env = os.environ | {"MALLOC_ARENA_MAX": "1"}  # glibc reserves 64 MB of address space an arena, one a thread
    runs = {c: subprocess.Popen([sys.executable, str(child), str(tmp_path / f"c{c}.prt"), str(c), str(CAP_MB)],
                                stderr=subprocess.PIPE, text=True, env=env) for c in (256, 10_000)}
    codes = {c: (p.wait(timeout=300), p.stderr.read()) for c, p in runs.items()}
    assert codes[256][0] == 0 and (tmp_path / "c256.prt").exists(), codes[256][1][-2000:]
    assert codes[10_000][0] == 3 and not (tmp_path / "c10000.prt").exists(), codes[10_000][1][-2000:]


def test_max_memory_refuses_up_front_in_one_line(tmp_path, capsys):
    """``--max-memory`` below :func:`allfreq.precompute.peak_memory`'s estimate: one line naming the estimate and
    the limit, exit 2, nothing written (no file, no partial folder); the estimate is recorded in a run that fits,
    and grows with the vertices."""
    from allfreq.precompute import peak_memory

    out = tmp_path / "m.prt"
    code, _, err = run_cli(["precompute", "builtin:torus_knot?vertices=2000", "--material", "diffuse", "--cube", "8",
                            "--out", out, "--quiet", "--max-memory", "200M"], capsys)
    assert code == 2 and err.count("\n") == 1 and "would need about" in err and "--max-memory is 0.2 GB" in err, err
    assert not out.exists() and not out.with_name("m.prt.partial").exists()
    code, _, err = run_cli(["precompute", "builtin:torus_knot?vertices=2000", "--material", "diffuse", "--cube", "8",
                            "--out", out, "--quiet", "--max-memory", "1.5x"], capsys)
    assert code == 2 and "is not a size" in err
    p = precompute("builtin:torus_knot?vertices=2000", out, Settings(cube=8, max_memory_mb=4000), material="diffuse",
                   quiet=True)
    assert p.stats["peak_memory_mb_estimate"] > 0
    cfg = Settings(cube=32, bounces=1).validate()
    small, large = (peak_memory(cfg, [(v, 4, 80, True)], 2048) for v in (10_000, 1_000_000))
    assert large["peak"] > small["peak"] and large["bounce"] == pytest.approx(100 * small["bounce"], rel=1e-6)
