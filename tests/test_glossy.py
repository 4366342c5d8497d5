"""The split glossy representation (issue 11): non-negative terms, sharp lights, each against brute force."""

from __future__ import annotations

import math

import numpy as np
import pytest

from allfreq import brdf, brdftable, cubemap, envmap, factor, lights, relight, render, sharp, transport, viewside
from allfreq.errors import SpecError
from allfreq.formats import load_scene
from allfreq.precompute import Settings, precompute
from allfreq.visibility import make_backend

from conftest import blob_on_floor, run_cli

#: The tabulated BRDF against the model at random direction pairs (relative L2 of f cos θi). Measured 1.1–1.4%
#: at GGX α = 0.35 and 2.0% at α = 0.1, almost all of it at grazing views (θo > 78°) where f ∝ 1/cos θo.
TABLE_TOL = {0.35: 0.02, 0.1: 0.03}
#: The NMF fit is never much worse than the SVD's on the sampled matrix (measured: within 1% of it).
NMF_OVER_SVD = 1.03
#: ``split`` render against the brute-force reference (per pixel) on the small blob scene below: measured 2.3%
#: (``separable`` 40%); the margin covers the 48 × 48 frame's few pixels per highlight.
SPLIT_TOL = 0.06
#: The visibility bits against one shadow ray per pixel and light (the brute force), on the blob (little
#: self-shadowing): measured 0.13% apart.
BITS_VS_RAYS_TOL = 0.01
#: On the coarse floor (900 vertices, 0.13 apart) the bits are interpolated between vertices like every
#: per-vertex quantity: measured 5.0% from the per-pixel reference, against 1.45% with per-pixel shadow rays.
FLOOR_BITS_TOL, FLOOR_RAYS_TOL = 0.08, 0.03
#: Negative energy the final clamp may remove in split mode (wavelet truncation of transport and light).
CLAMP_TOL = 1e-3


@pytest.mark.parametrize("spec", ["roughconductor:alpha=0.35", "plastic:alpha=0.3"])
def test_nmf_terms_are_non_negative_and_fit_as_well_as_the_svd(spec):
    svd = factor.factorize(spec, terms=4, resolution=16)
    nmf = factor.factorize(spec, terms=4, resolution=16, method="nmf")
    assert nmf.light_maps.min() >= 0 and nmf.view_maps.min() >= 0
    assert nmf.matrix_error() <= NMF_OVER_SVD * svd.matrix_error()
    # the recorded fit error is the error of the stored maps (recomputed from them)
    assert nmf.matrix_error() == pytest.approx(factor._matrix_error_of(nmf), rel=1e-3)
    wi = factor.random_hemisphere(2000, np.random.default_rng(3))
    assert (nmf.reconstruct(wi, wi[::-1] * [1, 1, 1]) >= 0).all()


def test_nmf_of_lambert_is_one_exact_term():
    fac = factor.factorize("diffuse:reflectance=[0.8,0.5,0.2]", terms=4, resolution=16, method="nmf")
    assert fac.terms == 1 and fac.matrix_error() < 1e-6


@pytest.mark.parametrize("alpha", sorted(TABLE_TOL))
def test_brdf_table_matches_the_model(alpha):
    spec = f"roughconductor:alpha={alpha}"
    table, model = brdftable.tabulate(spec), brdf.load(spec)
    rng = np.random.default_rng(1)
    wi, wo = factor.random_hemisphere(100_000, rng), factor.random_hemisphere(100_000, rng)
    a = brdftable.lookup(table, wi, wo) * wi[:, 2:3]
    b = model.eval(wi, wo) * wi[:, 2:3]
    assert math.sqrt(((a - b) ** 2).sum() / (b**2).sum()) < TABLE_TOL[alpha]
    assert (brdftable.lookup(table, wi, wo) >= 0).all()


def test_brdf_table_is_exact_for_lambert_and_zero_below_the_horizon():
    table = brdftable.tabulate("diffuse:reflectance=0.5")
    wi = factor.random_hemisphere(1000, np.random.default_rng(2))
    np.testing.assert_allclose(brdftable.lookup(table, wi, wi[::-1]), 0.5 / np.pi, rtol=1e-6)
    below = wi * [1, 1, -1]
    assert (brdftable.lookup(table, below, wi) == 0).all()


#: ``_lookup_half`` against ``_lookup_one``: the same angles by another route (float64 rounding only).
HALF_LOOKUP_TOL = 1e-9


def test_the_half_vector_lookup_is_the_table_lookup():
    """The lobe window's lookup from its sampled half vector (``brdftable._lookup_half``) reads the same value as
    the lookup from the two directions, at GGX-sampled pairs about random views."""
    import numba as nb

    table = brdftable.as_parts(brdftable.tabulate("roughconductor:alpha=0.2"))
    beta = np.ones((1, 3))

    @nb.njit
    def both(table, beta, wo, u, out):
        for p in range(wo.shape[0]):
            t2 = 0.04 * u[p, 0] / (1.0 - u[p, 0])
            ch = 1.0 / math.sqrt(1.0 + t2)
            sh = math.sqrt(max(0.0, 1.0 - ch * ch))
            c, s = math.cos(2.0 * math.pi * u[p, 1]), math.sin(2.0 * math.pi * u[p, 1])
            ox, oy, oz = wo[p, 0], wo[p, 1], wo[p, 2]
            oh = ox * sh * c + oy * sh * s + oz * ch
            ix, iy, iz = 2.0 * oh * sh * c - ox, 2.0 * oh * sh * s - oy, 2.0 * oh * ch - oz
            out[p, 0:3] = brdftable._lookup_one(table, beta, ix, iy, iz, ox, oy, oz)
            out[p, 3:6] = brdftable._lookup_half(table, beta, c, s, sh, ch, oh, ix, iy, iz)
            out[p, 6] = 1.0 if oh > 0.0 and iz > 0.0 else 0.0

    rng = np.random.default_rng(5)
    wo = factor.random_hemisphere(20_000, rng)
    out = np.zeros((wo.shape[0], 7))
    both(table, beta, wo, rng.random((wo.shape[0], 2)), out)
    ok = out[:, 6] > 0  # the pairs the window keeps (wi above the horizon, h facing wo)
    assert ok.sum() > 10_000
    np.testing.assert_allclose(out[ok, 3:6], out[ok, 0:3], rtol=HALF_LOOKUP_TOL,
                               atol=HALF_LOOKUP_TOL * out[:, :3].max())


def _disc_env(radius=4.0, value=80.0):
    centre = np.array([0.3, 0.8, 0.2]) / np.linalg.norm([0.3, 0.8, 0.2])

    def fn(d):
        out = np.full(d.shape[:-1] + (3,), 0.2)
        out[(d @ centre) > math.cos(math.radians(radius))] = value
        return out

    return envmap.ProceduralEnvironment(fn, "disc"), centre


def test_sharp_lights_and_smooth_rest_add_up_to_the_environment():
    env, centre = _disc_env()
    sh = lights.extract(env)
    w = cubemap.texel_solid_angles(lights.EXTRACT_CUBE)[..., None]
    total = (np.asarray(env.to_cube(lights.EXTRACT_CUBE), np.float64) * w).reshape(-1, 3).sum(axis=0)
    np.testing.assert_allclose(sh.power.sum(axis=0) + sh.smooth.power(), total, rtol=1e-5)
    assert sh.count >= 1 and (sh.power >= 0).all()
    smooth = np.asarray(sh.smooth.to_cube(lights.EXTRACT_CUBE))
    assert smooth.min() >= 0 and envmap.luminance(smooth.reshape(-1, 3)).max() <= sh.threshold * (1 + 1e-5)
    # one light: at the disc's centre, within a texel (1.4°)
    one = lights.extract(env, max_lights=1)
    assert math.degrees(math.acos(min(1.0, float(one.directions[0] @ centre)))) < 1.4


#: The sharp lights seen along the normal from the BRDF's 1D profile (sharp.normal_profile, 512 samples in
#: √(1 − cos θ)) against the table's trilinear lookup: both interpolate the same table, so they part only where
#: the profile's linear steps cut the table's cells differently (measured on the total: 5e-5 at GGX α = 0.1,
#: where the lobe about the normal is sharpest, 3e-7 for plastic α = 0.3, 1e-16 for a Lambertian table, which is
#: flat); 1e-3 leaves room for other lights and normals and still fails a profile a sample off (θ 0.16°).
NORMAL_PROFILE_TOL = 1e-3


@pytest.mark.parametrize("spec", ["roughconductor:alpha=0.1", "plastic:alpha=0.3", "diffuse:reflectance=0.6"])
def test_the_normal_profile_shades_as_the_table_does_along_the_normal(spec):
    rng = np.random.default_rng(7)
    table = brdftable.tabulate(brdf.load(spec))
    n = rng.normal(size=(4000, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    tng = np.cross(n, rng.normal(size=(4000, 3)))
    d = n[:64] * 3.0 + rng.normal(size=(64, 3))  # lights near some normals: the lobe's peak is in play
    d = np.concatenate([d, rng.normal(size=(16, 3))])[:16]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    power = rng.uniform(0.5, 2.0, size=(16, 3))
    vis = rng.uniform(0.0, 1.0, size=(4000, 16)).astype(np.float32)
    want, got = np.zeros((4000, 3)), np.zeros((4000, 3))
    sharp.shade_sharp(vis, n, tng, n, d, power, table, want, viewside.HORIZON_Z)
    sharp.shade_sharp_normal(vis, n, d, power, sharp.normal_profile(table), got)
    assert want.sum() > 0
    err = np.abs(got - want).sum() / want.sum()
    assert err < NORMAL_PROFILE_TOL, err


def test_a_smooth_environment_gives_no_sharp_light():
    for name in ("builtin:uniform", "builtin:uniform?value=3"):
        assert lights.extract(envmap.load(name)).count == 0


def _panel_env(with_sun=True):
    """A dim sky (0.3), a 50° × 30° panel of radiance 4 and, with ``with_sun``, a 0.6° sun of 2×10⁴: the horizon
    map's shape (issue 42, item 4), small enough to cube quickly."""
    sun = np.array([0.56, 0.64, 0.53]) / np.linalg.norm([0.56, 0.64, 0.53])

    def fn(d):
        out = np.where(d[..., 1:2] > 0, 0.3, 0.03) * np.ones(3)
        elev = np.degrees(np.arcsin(np.clip(d[..., 1], -1, 1)))
        azim = np.degrees(np.arctan2(d[..., 0], d[..., 2]))
        out[(np.abs(azim + 70.0) < 25.0) & (elev > 5.0) & (elev < 35.0)] = 4.0
        if with_sun:
            out[(d @ sun) > math.cos(math.radians(0.3))] = 2.0e4
        return out

    return envmap.ProceduralEnvironment(fn, "panel")


#: The panel's power the wide rule takes into lights: all of it above τ = 2 × the mean (0.78 with the sun) is
#: 1 − τ / 4 = 80% (measured 80.2%); the narrow rule's τ is the panel's own radiance (its brightest 0.1 sr are
#: panel texels), so it takes none of it (0%). 0.5 splits them.
PANEL_SHARE = 0.5


def test_the_wide_rule_takes_an_extended_panel_and_the_narrow_one_leaves_it():
    env = _panel_env()
    d = cubemap.texel_directions(lights.EXTRACT_CUBE).reshape(-1, 3)
    w = cubemap.texel_solid_angles(lights.EXTRACT_CUBE).reshape(-1)
    y = envmap.luminance(np.asarray(env.to_cube(lights.EXTRACT_CUBE), np.float64).reshape(-1, 3))
    panel = (y > 3.0) & (y < 5.0)
    total = float((y * w)[panel].sum())
    share = {}
    for split in ("narrow", "wide"):
        sh = lights.extract(env, lights.MAX_LIGHTS, *lights.SPLITS[split])
        rest = envmap.luminance(np.asarray(sh.smooth.to_cube(lights.EXTRACT_CUBE), np.float64).reshape(-1, 3))
        share[split] = 1.0 - float((rest * w)[panel].sum()) / total
        assert sh.count <= lights.MAX_LIGHTS
        along = d[np.argmax(y)]  # the sun stays a light of its own under either rule
        assert float(np.max(sh.directions @ along)) > math.cos(math.radians(1.4))
    assert share["wide"] > PANEL_SHARE > share["narrow"], share
    # a smooth sky's gradient stays whole under the wide rule as well
    assert lights.extract(envmap.load("builtin:uniform?value=2"), 16, *lights.SPLITS["wide"]).count == 0


def test_a_scene_takes_the_narrow_rule_where_a_window_is_and_the_wide_one_elsewhere(blob, tmp_path):
    sc, split, _, _, _ = blob
    assert split.light_split == "wide" and max(split.lobe_windows()) == 0
    toml, _ = blob_on_floor(tmp_path, "roughconductor:alpha=0.1", "diffuse:reflectance=0.5")
    mirror = relight.load(precompute(load_scene(toml), tmp_path / "m.prt",
                                     Settings(bounces=0, cube=16, vis_cube=16, max_vertices=4000), quiet=True).path)
    assert max(mirror.lobe_windows()) > 0 and mirror.light_split == "narrow"
    env = _panel_env()
    light = relight.Lighting(env, 200)
    a = split.relight(light)
    assert light.split == "wide"
    b = mirror.relight(light)  # one Lighting between scenes of both rules: each gets its own lights
    assert light.split == "narrow"
    wide, narrow = (lights.extract_cached(env, 16, r) for r in ("wide", "narrow"))
    np.testing.assert_allclose(a.light_dirs, wide.directions)
    np.testing.assert_allclose(b.light_dirs, narrow.directions)
    split.light_split = "narrow"  # an override, for measurements
    try:
        np.testing.assert_allclose(split.relight(light).light_dirs, narrow.directions)
    finally:
        split.light_split = None
    with pytest.raises(SpecError):
        light.use_split("medium")


#: The blob (GGX α 0.3) under the panel map against the per-pixel reference (48 × 48): measured 4.4% with the
#: wide rule and 21.0% with the narrow one (the K terms blur the panel's reflection); 7% holds the first and
#: fails the second.
PANEL_TOL = 0.07


def test_a_rougher_lobe_under_a_panel_takes_it_as_lights(blob):
    sc, split, _, _, _ = blob
    light = relight.Lighting(_panel_env(), 200)
    ref = render.reference(sc, CAM, light, cube=64, per_pixel=True, light_rays=0, spp=1, background=False,
                           quiet=True, bounces=0)
    m = _mask(split, CAM)
    errs = {}
    for rule in ("narrow", "wide"):
        split.light_split = rule
        try:
            img = np.maximum(render.render_prt(split, CAM, split.relight(light), light, spp=1, background=False,
                                               clamp=False), 0.0)
        finally:
            split.light_split = None
        errs[rule] = math.sqrt(float(((img - ref)[m] ** 2).sum() / (ref[m] ** 2).sum()))
    print(errs)
    assert errs["wide"] < PANEL_TOL < errs["narrow"], errs


#: An anisotropic GGX near-mirror (α_u 0.1, α_v 0.3) under the panel map against the per-pixel reference (48 ×
#: 48, the defaults: sharp lights from the model, twice the terms): measured 3.8%; issue 42's bound is 8% (the
#: separable method of the paper, ``--glossy separable``, is 53% here).
ANISO_TOL = 0.08


def test_an_anisotropic_near_mirror_takes_sharp_lights_from_its_model(tmp_path):
    from conftest import blob_on_floor

    toml, _ = blob_on_floor(tmp_path, "roughconductor:alpha_u=0.1,alpha_v=0.3", "diffuse:reflectance=0.5")
    sc = load_scene(toml)
    light = relight.Lighting(_panel_env(), 200)
    ref = render.reference(sc, CAM, light, cube=64, per_pixel=True, light_rays=0, spp=1, background=False,
                           quiet=True, bounces=0)
    errs = {}
    for mode in ("lobe", "separable"):
        prt = relight.load(precompute(sc, tmp_path / f"{mode}.prt", Settings(glossy=mode, bounces=0),
                                      quiet=True).path)
        m = _mask(prt, CAM)
        if mode == "lobe":  # the defaults: sharp lights, no window, 2 K terms by the SVD
            o = prt.objects[0]
            assert o.sharp and prt.lobe_windows()[0] == 0 and o.terms == 2 * Settings().terms
        img = np.maximum(render.render_prt(prt, CAM, prt.relight(light), light, spp=1, background=False,
                                           clamp=False), 0.0)
        errs[mode] = math.sqrt(float(((img - ref)[m] ** 2).sum() / (ref[m] ** 2).sum()))
    print(errs)
    assert errs["lobe"] < ANISO_TOL < errs["separable"], errs


def test_sharp_lights_turn_with_the_environment():
    env, centre = _disc_env()
    r = envmap.rotation_matrix("y", 70.0)
    a = relight.Lighting(env, 50).sharp()
    b = relight.Lighting(env, 50, rotation=r).sharp()
    np.testing.assert_allclose(b.directions, a.directions @ r.T, atol=1e-12)
    np.testing.assert_allclose(b.power, a.power)


def test_visibility_bits_of_an_open_floor_are_its_upper_hemisphere():
    """A vertex on a floor with nothing above: the bits are exactly the coarse texels with rays above the horizon
    (side faces: the upper half of the rows; +Y all; -Y none)."""
    sc = load_scene("builtin:ground?vertices=100&size=2", "diffuse")
    be = make_backend(sc.vertices, sc.faces, "embree")
    pos, nrm = np.array([[0.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]])
    rays = transport.cast_chunk(be, pos, nrm, 32, 1, 1e-4)
    bits = np.unpackbits(transport.visibility_bits(rays, nrm, 32, 1, 16)[0], bitorder="little").reshape(6, 16, 16)
    want = np.zeros((6, 16, 16), dtype=np.uint8)
    want[[0, 1, 4, 5], :8] = 1  # rows on top of a side face look up (conventions: t grows downward)
    want[2] = 1
    np.testing.assert_array_equal(bits, want)


def test_visibility_bits_see_an_occluder_as_ray_casting_does():
    """Under a plate, each coarse texel whose direction cone is clearly inside (outside) the plate's shadow is 0
    (1), checked against rays cast straight along the coarse texels' corner and centre directions."""
    sc = load_scene("builtin:ground?vertices=100&size=1", "diffuse")
    verts = sc.vertices + np.array([0.0, 0.5, 0.0])  # a plate 0.5 above the vertex, 1 × 1
    be = make_backend(np.concatenate([verts, sc.vertices * 0.0 + [0, -5, 0]]),
                      np.concatenate([sc.faces, sc.faces[:1] + verts.shape[0]]), "embree")
    pos, nrm = np.array([[0.05, 0.0, -0.03]]), np.array([[0.0, 1.0, 0.0]])
    rays = transport.cast_chunk(be, pos, nrm, 32, 1, 1e-4)
    bits = np.unpackbits(transport.visibility_bits(rays, nrm, 32, 1, 16)[0], bitorder="little").reshape(-1)
    # the 32² fine texel directions of every coarse texel, cast from the vertex
    fine = cubemap.texel_directions(32).reshape(6, 16, 2, 16, 2, 3).transpose(0, 1, 3, 2, 4, 5).reshape(-1, 4, 3)
    up = fine @ nrm[0] > 0
    hit = be.occluded(np.broadcast_to(pos + 1e-4 * nrm, (fine.size // 3, 3)).astype(np.float32),
                      fine.reshape(-1, 3).astype(np.float32)).reshape(-1, 4)
    clear_vis = up.all(axis=1) & ~hit.any(axis=1)
    clear_occ = up.all(axis=1) & hit.all(axis=1)
    assert clear_vis.sum() > 100 and clear_occ.sum() > 50
    assert bits[clear_vis].all() and not bits[clear_occ].any()
    assert not bits[~up.any(axis=1)].any()


def test_light_visibility_lookup():
    vn = 16
    ones = np.full((2, 6 * vn * vn // 8), 255, dtype=np.uint8)
    nrm = np.array([[0.0, 1.0, 0.0], [0.0, -1.0, 0.0]])
    dirs = np.array([[0.0, 1.0, 0.0], [0.6, 0.8, 0.0], [0.0, -1.0, 0.0]])
    v = sharp.light_visibility(ones, vn, nrm, dirs)
    np.testing.assert_array_equal(v, [[1, 1, 0], [0, 0, 1]])
    zeros = np.zeros_like(ones)
    assert (sharp.light_visibility(zeros, vn, nrm, dirs) == 0).all()


def _random_bits(seed: int, vn: int, nv: int, lights: int):
    """Random visibility bits ``(nv, 6 vn² / 8)`` on a ``6 × vn × vn`` cube, random normals and ``lights`` unit
    light directions."""
    rng = np.random.default_rng(seed)
    bits = rng.integers(0, 256, size=(nv, 6 * vn * vn // 8), dtype=np.uint8)
    nrm = rng.normal(size=(nv, 3))
    dirs = rng.normal(size=(lights, 3))
    return bits, nrm, dirs / np.linalg.norm(dirs, axis=1, keepdims=True)


def test_texel_major_lookup_equals_the_stored_layout():
    """The relight's texel-major bits (transposed once, over more than one vertex block) are the stored bits'
    transpose, and looking lights up in them gives exactly what the lookup on the bits as stored gives."""
    vn = 32
    bits, nrm, dirs = _random_bits(7, vn, 2 * sharp.BLOCK + 123, 16)
    bt = sharp.texel_major(bits)
    np.testing.assert_array_equal(bt, bits.T)
    want = sharp.light_visibility(bits, vn, nrm, dirs)
    assert 0.2 < want.mean() < 0.4  # random bits, about half the lights below each horizon
    np.testing.assert_array_equal(sharp.light_visibility(bt, vn, nrm, dirs, layout="texel"), want)


def test_the_light_lookup_is_the_bilinear_taps_of_the_bits():
    """The kernel (a block's lights into padded rows, then written out) against numpy: each light's four bilinear
    taps read from the stored bits, weighted, zero below the vertex's horizon; over three vertex blocks. float32
    sums of four weights in [0, 1]: 1e-6."""
    vn = 16
    bits, nrm, dirs = _random_bits(11, vn, 2 * sharp.BLOCK + 77, 9)
    taps, w = sharp._taps(vn, dirs)
    on = (bits[:, taps >> 3] >> (taps & 7).astype(np.uint8)) & 1  # (V, J, 4)
    want = (on * w.astype(np.float64)).sum(axis=2) * (nrm @ dirs.T > 0)
    np.testing.assert_allclose(sharp.light_visibility(bits, vn, nrm, dirs), want, rtol=0, atol=1e-6)


@pytest.fixture(scope="module")
def blob(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("blob")
    toml, exr = blob_on_floor(tmp, "roughconductor:alpha=0.3", "diffuse:reflectance=0.5")
    sc = load_scene(toml)
    split = relight.load(precompute(sc, tmp / "split.prt", Settings(bounces=0), quiet=True).path)
    sep = relight.load(precompute(sc, tmp / "sep.prt", Settings(glossy="separable", bounces=0),
                                  quiet=True).path)
    return sc, split, sep, exr, tmp


CAM = render.Camera.look_at((0.0, 1.35, 3.1), (0.0, 0.6, 0.0), fov=45, size=(48, 48))


def _mask(scene, cam):
    d = cam.rays().reshape(-1, 3)
    tri = scene.backend.intersect(np.broadcast_to(cam.origin, d.shape), d).tri.reshape(cam.height, cam.width)
    f = scene.objects[0].meta["face_range"]
    return (tri >= f[0]) & (tri < f[1])


def test_split_render_is_close_to_brute_force_and_never_negative(blob):
    sc, split, sep, exr, _ = blob
    light = relight.Lighting(exr, 200)
    ref = render.reference(sc, CAM, light, cube=64, per_pixel=True, light_rays=0, spp=1, background=False,
                           quiet=True, bounces=0)
    m = _mask(split, CAM)

    def err(img):
        return math.sqrt(float(((img - ref)[m] ** 2).sum() / (ref[m] ** 2).sum()))

    t = split.relight(light)
    assert t.sharp_count > 0 and t.vis[0] is not None and t.vis[1] is not None  # the floor takes them too
    raw = render.render_prt(split, CAM, t, light, spp=1, background=False, clamp=False)
    assert -np.minimum(raw, 0).sum() <= CLAMP_TOL * raw.sum()
    e_split = err(np.maximum(raw, 0))
    e_sep = err(render.render_prt(sep, CAM, sep.relight(light), light, spp=1, background=False))
    print(f"split {e_split:.4f}, separable {e_sep:.4f}")
    assert e_split < SPLIT_TOL
    assert e_split < 0.5 * e_sep


def test_visibility_bits_against_shadow_rays(blob):
    sc, split, _, exr, _ = blob
    light = relight.Lighting(exr, 200)
    t = split.relight(light)
    bits = render.render_prt(split, CAM, t, light, spp=1, background=False)
    rays = render.render_prt(split, CAM, t, light, spp=1, background=False, exact_visibility=True)
    ref = render.reference(sc, CAM, light, cube=64, per_pixel=True, light_rays=0, spp=1, background=False,
                           quiet=True, bounces=0)
    obj = _mask(split, CAM)
    d = CAM.rays().reshape(-1, 3)
    tri = split.backend.intersect(np.broadcast_to(CAM.origin, d.shape), d).tri.reshape(CAM.height, CAM.width)
    floor = tri >= split.objects[1].meta["face_range"][0]

    def rel(a, b, m):
        return math.sqrt(float(((a - b)[m] ** 2).sum() / (b[m] ** 2).sum()))

    assert rel(bits, rays, obj) < BITS_VS_RAYS_TOL
    assert rel(rays, ref, floor) < FLOOR_RAYS_TOL
    assert rel(bits, ref, floor) < FLOOR_BITS_TOL


@pytest.mark.parametrize("spec", ["roughconductor:alpha=0.2", "plastic:alpha=0.3", "phong:exponent=30",
                                  "ward:alpha_x=0.12,alpha_y=0.4", "measured"])
def test_the_default_is_no_worse_than_separable(spec, blob, tmp_path):
    """Issue 11: on every material of the study the default (split) is at least as close to the reference as
    the separable mode (anisotropic Ward keeps the separable SVD: equal)."""
    from allfreq.brdf import measured

    _, _, _, exr, _ = blob
    if spec == "measured":
        merl = tmp_path / "m.binary"
        measured.write_binary(merl, measured.tabulate(brdf.load("roughconductor:alpha=0.25")))
        spec = f"measured:filename={merl}"
    toml = tmp_path / "s.toml"
    toml.write_text(f'[[objects]]\nmesh = "builtin:blob?vertices=800"\nname = "blob"\nmaterial = "{spec}"\n'
                    'transform = { translate = [0, 0.62, 0], scale = 0.7 }\n')
    sc = load_scene(toml)
    cam = render.Camera.look_at((0.0, 1.35, 3.1), (0.0, 0.6, 0.0), fov=30, size=(32, 32))
    light = relight.Lighting(exr, 200)
    ref = render.reference(sc, cam, light, cube=32, per_pixel=True, light_rays=0, spp=1, background=False,
                           quiet=True, bounces=0)
    errs = {}
    for mode in ("split", "separable"):  # the mesh as it is (refinement is not what this compares: 5× the time)
        prt = relight.load(precompute(sc, tmp_path / f"{mode}.prt", Settings(cube=16, glossy=mode, bounces=0,
                                                                               refine="off"),
                                      quiet=True).path)
        img = render.render_prt(prt, cam, prt.relight(light), light, spp=1, background=False)
        m = _mask(prt, cam)
        errs[mode] = math.sqrt(float(((img - ref)[m] ** 2).sum() / (ref[m] ** 2).sum()))
    print(spec, errs)
    assert errs["split"] <= errs["separable"] * (1 + 1e-6)


def test_separable_mode_is_the_seed_method(blob):
    """``--glossy separable``: the truncated SVD (Wang et al. 2004) exactly, no sharp light, no visibility bits."""
    sc, _, sep, exr, _ = blob
    obj = sep.objects[0]
    assert not obj.sharp and obj.visibility is None and sep.prt.settings["glossy"] == "separable"
    fac = factor.factorize(sc.objects[0].brdf, terms=4, resolution=32)
    np.testing.assert_array_equal(obj.factorization.light_maps, fac.light_maps)
    np.testing.assert_array_equal(obj.factorization.view_maps, fac.view_maps)
    light = relight.Lighting(exr, 200)
    a = sep.relight(light)
    b = sep.relight(light.sparse(sep.n))
    assert a.vis is None and a.sharp_count == 0
    for x, y in zip(a.t, b.t, strict=True):
        np.testing.assert_array_equal(x, y)


def test_split_with_a_smooth_environment_is_plain_prt(blob):
    _, split, _, _, _ = blob
    light = relight.Lighting("builtin:uniform", 50)
    t = split.relight(light)
    assert t.vis is None and t.sharp_count == 0
    np.testing.assert_array_equal(t.t[0], split.relight(light.sparse(split.n)).t[0])


def test_sharp_lights_off_puts_the_whole_map_through_prt(blob):
    _, split, _, exr, _ = blob
    light = relight.Lighting(exr, 200, sharp_lights=0)
    t = split.relight(light)
    assert t.sharp_count == 0
    assert (render.render_prt(split, CAM, t, light, spp=1, background=False) >= 0).all()


def test_vertex_colours_include_the_sharp_lights(blob):
    """The per-vertex path (viewer's coarse shading, bench) equals the per-pixel one at the vertices."""
    _, split, _, exr, _ = blob
    light = relight.Lighting(exr, 200)
    t = split.relight(light)
    eye = np.array([0.0, 1.35, 3.1])
    col = split.vertex_colors(t, eye)
    o = split.objects[0]
    a, b = o.meta["vertex_range"]
    p = split.prt
    wo = eye - p.vertices[a:b]
    wo /= np.linalg.norm(wo, axis=1, keepdims=True)
    want = np.zeros((b - a, 3))
    viewside.shade(t.t[0], p.normals[a:b].astype(np.float64), p.tangents[a:b].astype(np.float64), wo,
                   split.view_maps(t)[0], want)
    sharp.shade_sharp(t.vis[0], p.normals[a:b], p.tangents[a:b], wo, t.light_dirs, t.light_power, o.brdf_table,
                      want)
    np.testing.assert_allclose(col[a:b], np.maximum(want, 0), rtol=1e-4, atol=1e-5 * want.max())


def test_prt_file_keeps_the_visibility_and_table(blob):
    _, split, sep, _, tmp = blob
    again = relight.load(split.prt.path)
    o = again.objects[0]
    assert o.sharp and o.visibility.shape == (o.index.shape[0], 6 * 32 * 32 // 8)
    np.testing.assert_array_equal(o.brdf_table, split.objects[0].brdf_table)
    # --budget equal: the 768 bytes of bits come out of the coefficients (4 bytes each, K of them per vertex),
    # down to half of N = 128; beyond that floor they are added
    for a, b in zip(again.objects, sep.objects, strict=True):
        assert a.index.shape[2] == max(64, 128 - math.ceil(768 / (4 * a.terms)))
        mine = a.index.nbytes + a.value.nbytes + a.visibility.nbytes
        extra = a.index.shape[0] * max(0, 768 - 4 * a.terms * (128 - a.index.shape[2]))
        assert mine <= b.index.nbytes + b.value.nbytes + extra


def test_sharp_objects_glossy_keeps_lambertian_objects_in_prt(blob):
    sc, _, _, exr, tmp = blob
    prt = relight.load(precompute(sc, tmp / "g.prt", Settings(sharp_objects="glossy", budget="add", bounces=0),
                                  quiet=True).path)
    assert prt.objects[0].sharp and not prt.objects[1].sharp and prt.objects[0].index.shape[2] == 128
    t = prt.relight(relight.Lighting(exr, 200))
    assert t.vis[0] is not None and t.vis[1] is None


def test_cli_factor_method(tmp_path, capsys):
    code, out, _ = run_cli(["factor", "plastic:alpha=0.3", "--terms", "4", "--resolution", "16", "--method", "nmf",
                            "--out", str(tmp_path / "f.npz")], capsys)
    assert code == 0 and "K = 4" in out
    fac = factor.Factorization.load(tmp_path / "f.npz")
    assert fac.meta["method"] == "nmf" and fac.light_maps.min() >= 0
    code, _, err = run_cli(["factor", "plastic", "--method", "pca", "--out", str(tmp_path / "g.npz")], capsys)
    assert code == 2 and not (tmp_path / "g.npz").exists()


def test_cli_glossy_flags(tmp_path, capsys):
    code, _, err = run_cli(["precompute", "builtin:sphere?vertices=200", "--material", "plastic", "--out",
                            str(tmp_path / "x.prt"), "--glossy", "nope", "--quiet"], capsys)
    assert code == 2 and "glossy" in err
    code, _, err = run_cli(["precompute", "builtin:sphere?vertices=200", "--material", "plastic", "--out",
                            str(tmp_path / "x.prt"), "--vis-cube", "3", "--quiet"], capsys)
    assert code == 2 and "vis-cube" in err and not (tmp_path / "x.prt").exists()
    code, out, _ = run_cli(["precompute", "builtin:sphere?vertices=200", "--material", "plastic", "--cube", "16",
                            "--refine", "off", "--out", str(tmp_path / "x.prt")], capsys)
    assert code == 0 and "sharp lights" in out
    code, out, _ = run_cli(["render", str(tmp_path / "x.prt"), "--env", "builtin:studio", "--size", "32x24",
                            "--out", str(tmp_path / "x.exr")], capsys)
    assert code == 0 and "sharp lights 16" in out
    code, _, err = run_cli(["render", str(tmp_path / "x.prt"), "--env", "builtin:studio", "--sharp-lights", "-1",
                            "--out", str(tmp_path / "y.exr")], capsys)
    assert code == 2 and not (tmp_path / "y.exr").exists()


# ------------------------------------------------------------------ --glossy lobe (issue 29): the lobe's window
#: ``lobe`` against the per-pixel quadrature reference (6×32×32, pixel centres, ``render --spp 1``) on the small
#: blob at GGX α = 0.1 under a horizon map: measured 6.7% with the sampled window (16 samples, one shaded point a
#: pixel: their noise is not averaged here; the texel sum 5.4%; ``split`` 12.7%, with the wide sharp-light rule
#: that a file without a window takes since 2026-12-25 (the horizon's panel as lights; 47% before); on the 128 ×
#: 128 bench scene against Mitsuba 2.4% and 51% then). The margin covers the 48 × 48 frame; ``LOBE_OVER_SPLIT``
#: (measured 0.52) makes the test able to fail.
LOBE_TOL = 0.09
LOBE_OVER_SPLIT = 0.7


def test_lobe_tail_and_window_add_up_to_the_brdf_and_stay_reciprocal():
    from allfreq.precompute import LobeTail

    model = brdf.load("roughconductor:alpha=0.1")
    window = viewside.lobe_window(brdftable.tabulate(model))
    assert math.radians(30) < window < math.radians(32)  # twice the half-vector angle at 2% of the peak
    tail = LobeTail(model, window)
    rng = np.random.default_rng(5)
    wi, wo = factor.random_hemisphere(20_000, rng), factor.random_hemisphere(20_000, rng)
    w = viewside.lobe_weight(wi, wo, window)
    assert w.min() >= 0 and w.max() <= 1 and (w == 1).any() and (w == 0).any()
    np.testing.assert_allclose(tail.eval(wi, wo) + w[:, None] * model.eval(wi, wo), model.eval(wi, wo), rtol=1e-12)
    np.testing.assert_allclose(tail.eval(wi, wo), tail.eval(wo, wi), rtol=1e-12)
    # the mirror direction is inside, 90° from it outside
    mirror = wo * [-1, -1, 1]
    np.testing.assert_array_equal(viewside.lobe_weight(mirror, wo, window), 1.0)
    assert viewside.lobe_window(brdftable.tabulate("roughconductor:alpha=0.5")) == 0.0  # wide: no window


def _random_points(rng, nv: int, npt: int):
    """``npt`` random shading points on triangles of ``nv`` vertices: corners, barycentrics, unit normals and
    tangents."""
    nrm = rng.normal(size=(npt, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    tng = np.cross(nrm, rng.normal(size=(npt, 3)))
    tng /= np.linalg.norm(tng, axis=1, keepdims=True)
    return rng.integers(0, nv, size=(npt, 3)), rng.dirichlet([1, 1, 1], size=npt), nrm, tng


def test_shade_lobe_texels_is_the_sum_over_the_window_texels():
    """The brute-force window (compiled) against the same sum in numpy, texel by texel (random bits, light and
    frames)."""
    vn, nv, npt = 8, 5, 40
    rng = np.random.default_rng(2)
    table = brdftable.tabulate("roughconductor:alpha=0.1")
    window = math.radians(40)
    bits = rng.integers(0, 256, size=(nv, 6 * vn * vn // 8), dtype=np.uint8)
    radiance = rng.random((6 * vn * vn, 3))
    corners, bary, nrm, tng = _random_points(rng, nv, npt)
    wo = nrm * 0.8 + 0.6 * tng  # 37° from the normal
    out = np.zeros((npt, 3))
    viewside.shade_lobe_texels(corners, bary, bits, nrm, tng, wo, radiance, window, table, out)
    dirs = cubemap.texel_directions(vn).reshape(-1, 3)
    dw = cubemap.texel_solid_angles(vn).reshape(-1)
    flat = np.unpackbits(bits, axis=1, bitorder="little")[:, : 6 * vn * vn].astype(float)
    want = np.zeros_like(out)
    for i in range(npt):
        b = np.cross(nrm[i], tng[i])
        frame = np.stack([tng[i], b, nrm[i]])
        wi_l, wo_l = dirs @ frame.T, np.tile(frame @ wo[i], (dirs.shape[0], 1))
        vis = bary[i] @ flat[corners[i]]
        f = brdftable.lookup(table, wi_l, wo_l)
        w = viewside.lobe_weight(wi_l, wo_l, window) * np.maximum(wi_l[:, 2], 0) * vis * dw
        want[i] = (w[:, None] * radiance * f).sum(axis=0)
    assert (want > 0).any(axis=1).sum() > npt // 2  # most points see some of their window
    np.testing.assert_allclose(out, want, rtol=1e-5, atol=1e-9 * want.max())


#: The sampled window against the texel sum (6 × 32², a smooth light): at 4096 samples a point's error is the
#: texel sum's own quadrature, measured ≤ 0.1% at GGX α = 0.2 (``SAMPLED_POINT_TOL`` gives 10×); at the default 16
#: samples each point is 3–5% off (median) but the points' offsets of the sample set decorrelate them: the sum over
#: 400 points is within 0.2% (``SAMPLED_MEAN_TOL`` 1%), unoccluded and behind a horizon alike.
SAMPLED_POINT_TOL = 0.01
SAMPLED_MEAN_TOL = 0.01


@pytest.mark.parametrize("alpha", [0.1, 0.2])
def test_the_sampled_window_converges_to_the_texel_sum(alpha):
    vn, nv, npt = 32, 4, 400
    rng = np.random.default_rng(3)
    table = brdftable.tabulate(f"roughconductor:alpha={alpha}")
    assert abs(viewside.lobe_alpha(table) - alpha) < 0.01 * alpha + 0.002  # the lobe's roughness, from the table
    window = viewside.lobe_window(table)
    dirs = cubemap.texel_directions(vn).reshape(-1, 3)
    radiance = 1.0 + 0.5 * dirs**2 + 0.3 * dirs  # smooth and positive
    corners, bary, nrm, tng = _random_points(rng, nv, npt)
    c = rng.uniform(0.2, 1.0, (npt, 1))
    wo = nrm * c + np.sqrt(1 - c**2) * tng
    for horizon in (False, True):
        above = np.ones(dirs.shape[0], bool) if not horizon else dirs[:, 1] > 0
        bits = np.tile(np.packbits(above.astype(np.uint8), bitorder="little"), (nv, 1))
        ref = np.zeros((npt, 3))
        viewside.shade_lobe_texels(corners, bary, bits, nrm, tng, wo, radiance, window, table, ref)
        got = np.zeros((npt, 3))
        viewside.shade_lobe(corners, bary, bits, nrm, tng, wo, radiance, window, table, got)
        assert abs(got.sum() / ref.sum() - 1) < SAMPLED_MEAN_TOL, (horizon, got.sum() / ref.sum())
        if not horizon and alpha == 0.2:
            many = np.zeros((npt, 3))
            viewside.shade_lobe(corners, bary, bits, nrm, tng, wo, radiance, window, table, many, samples=4096)
            np.testing.assert_allclose(many, ref, rtol=SAMPLED_POINT_TOL, atol=1e-6 * ref.max())


def _near_mirror_on_a_floor(tmp_path):
    """The small blob at GGX α = 0.1 on its floor, and the horizon map (512 wide) as a 200-term light."""
    from allfreq import images
    from allfreq.bench.glossy_study import horizon_environment

    toml, _ = blob_on_floor(tmp_path, "roughconductor:alpha=0.1", "diffuse:reflectance=0.5")
    exr = tmp_path / "horizon.exr"
    images.write_image(exr, horizon_environment(512))
    return load_scene(toml), relight.Lighting(exr, 200)


def test_lobe_mode_renders_a_near_mirror_close_to_the_reference(tmp_path):
    sc, light = _near_mirror_on_a_floor(tmp_path)
    ref = render.reference(sc, CAM, light, cube=32, per_pixel=True, light_rays=0, spp=1, background=False,
                           quiet=True, bounces=0)
    errs = {}
    for mode in ("split", "lobe"):  # the meshes as they are (refined: the same errors, twice the time)
        prt = relight.load(precompute(sc, tmp_path / f"{mode}.prt", Settings(glossy=mode, bounces=0, refine="off"),
                                      quiet=True).path)
        m = _mask(prt, CAM)
        img = render.render_prt(prt, CAM, prt.relight(light), light, spp=1, background=False)
        errs[mode] = float(np.sqrt(((img - ref)[m] ** 2).sum() / (ref[m] ** 2).sum()))
        if mode == "lobe":
            assert prt.lobe_windows()[0] > 0 and prt.lobe_windows()[1] == 0  # the floor is Lambertian
            # the vertex path (benchmarks, the viewer's coarse shading) adds the window too
            vc = prt.vertex_colors(prt.relight(light), CAM.origin)
            assert vc[: prt.objects[0].meta["vertex_range"][1]].max() > 0
    assert errs["lobe"] < LOBE_TOL, errs
    assert errs["lobe"] < LOBE_OVER_SPLIT * errs["split"], errs


#: ``lobe`` with its bounce (the default ``--bounces 1``) against the per-pixel Monte Carlo reference with the
#: bounce (1024 light and 64 bounce rays a pixel over 4 samples) on the small blob at GGX α = 0.1 under the horizon
#: map: measured 4.3% (bias +0.6%); without the occluders' radiance in the window (``Transfer.occluder = None``,
#: what the bounce coefficients alone give) 20.8%, bias −21%: the floor's reflection, a bounce path inside the
#: window. On the 128 × 128 bench scene against Mitsuba ``path``: 2.4% and 18.6%.
LOBE_BOUNCE_TOL = 0.09
LOBE_BOUNCE_GAIN = 0.35


def test_the_lobe_window_meets_the_occluders_radiance_where_its_bits_are_blocked(tmp_path, monkeypatch):
    import dataclasses

    sc, light = _near_mirror_on_a_floor(tmp_path)
    ref = render.reference(sc, CAM, light, per_pixel=True, background=False, quiet=True, bounces=1, light_rays=1024,
                           bounce_rays=64, spp=4)
    prt = relight.load(precompute(sc, tmp_path / "lobe.prt", Settings(glossy="lobe", refine="off", cube=16),
                                  quiet=True).path)
    m = _mask(prt, CAM)
    t = prt.relight(light)
    occ = t.occluder[0]
    assert occ.tri.shape == (prt.objects[0].index.shape[0], 6 * prt.occluder_cube()**2) and t.occluder[1] is None
    assert prt.occluder_cube() == viewside.OCCLUDER_CUBE  # a small file: the full cube
    assert 0.05 < (occ.tri >= 0).mean() < 0.5  # the floor below: some of each vertex's rays hit it
    hit = np.unique(prt.prt.faces[occ.tri[occ.tri >= 0]])
    assert (occ.radiance[hit] > 0).any(axis=1).mean() > 0.5  # the hit vertices are shaded ...
    assert not np.delete(occ.radiance, hit, axis=0).any()  # ... and no others: a light change costs what they do
    # the rays go in batches (relight.OCCLUDER_CHUNK_RAYS): batches of 7 vertices and a bit make the same table
    monkeypatch.setattr(relight, "OCCLUDER_CHUNK_RAYS", 7 * occ.tri.shape[1] + 5)
    prt._occ_hits.clear()
    tri, u, v, _ = prt._occluder_hits(0, prt.occluder_cube())
    for got, want in ((tri, occ.tri), (u, occ.u), (v, occ.v)):
        np.testing.assert_array_equal(got, want)
    errs = {}
    for name, tr in (("occluders", t), ("none", dataclasses.replace(t, occluder=None))):
        img = render.render_prt(prt, CAM, tr, light, spp=4, background=False)
        errs[name] = float(np.sqrt(((img - ref)[m] ** 2).sum() / (ref[m] ** 2).sum()))
    assert errs["occluders"] < LOBE_BOUNCE_TOL, errs
    assert errs["occluders"] < LOBE_BOUNCE_GAIN * errs["none"], errs


#: window_albedo's GGX estimate (4,096 samples a bin) against a dense quadrature of its window: 1.5% (its noise at
#: α = 0.1, measured 0.3–0.6%, and the quadrature's 0.3° cells at the window's smooth edge).
WINDOW_ALBEDO_TOL = 0.015


def test_the_occluder_cube_is_the_finest_whose_tables_fit_the_budget():
    """The occluder tables (8 bytes a texel and near-mirror vertex) hold to OCCLUDER_TABLE_BYTES: the cube is
    the full OCCLUDER_CUBE for a small file, and for a large one the finest even size that fits; at the floor
    OCCLUDER_CUBE_MIN it stays there, over the budget (a table is needed to shade the bounce at all)."""
    full, cap, low = viewside.OCCLUDER_CUBE, viewside.OCCLUDER_TABLE_BYTES, viewside.OCCLUDER_CUBE_MIN
    assert viewside.occluder_cube(1000) == full
    for count in (10**5, 3 * 10**5, 6 * 10**5, 2 * 10**6, 10**8):
        n = viewside.occluder_cube(count)
        assert low <= n <= full and (n - full) % 2 == 0
        assert count * 6 * n * n * 8 <= cap or n == low
        assert n == full or count * 6 * (n + 2) ** 2 * 8 > cap  # the finest that fits
    assert viewside.occluder_cube(10**8) == low
    assert viewside.occluder_cube(3 * 10**5) < full


def test_the_window_albedo_is_the_windows_integral():
    """``ρ_w(θo) = ∫ w f cos θi dωi`` by a dense quadrature over a cap about the mirror direction."""
    table = brdftable.tabulate("roughconductor:alpha=0.1")
    window = viewside.lobe_window(table)
    alb = viewside.window_albedo(table, window, bins=8)
    for k in (2, 5, 7):
        c = (k + 0.5) / 8
        wo = np.array([math.sqrt(1 - c * c), 0.0, c])
        m = np.array([-wo[0], 0.0, c])  # the mirror direction
        u = np.cross(m, [0.0, 1.0, 0.0])
        u /= np.linalg.norm(u)
        v = np.cross(m, u)
        n_t, n_p = 400, 360  # the cap up to the window's edge, in rings about m: dω = sin t dt dp
        t = (np.arange(n_t) + 0.5) / n_t * window
        ph = (np.arange(n_p) + 0.5) / n_p * 2 * math.pi
        tt, pp = np.meshgrid(t, ph, indexing="ij")
        wi = (np.cos(tt)[..., None] * m + (np.sin(tt) * np.cos(pp))[..., None] * u
              + (np.sin(tt) * np.sin(pp))[..., None] * v).reshape(-1, 3)
        d_omega = (np.sin(tt) * (window / n_t) * (2 * math.pi / n_p)).reshape(-1)
        above = wi[:, 2] > 0
        f = brdftable.lookup(table, wi[above], np.repeat(wo[None], above.sum(), 0))
        w = viewside.lobe_weight(wi[above], np.repeat(wo[None], above.sum(), 0), window)
        exact = ((w * wi[above, 2] * d_omega[above])[:, None] * f).sum(axis=0)
        np.testing.assert_allclose(alb[k], exact, rtol=WINDOW_ALBEDO_TOL)


def test_a_window_blocked_by_a_near_mirror_takes_that_mirrors_own_window():
    """Closed form under a uniform unit light: a window blocked everywhere by a near-mirror (its normal facing
    back along the mirror direction, its own window open to the sky) reflects ``(R_n + ρ_B)`` times what the same
    window reflects of the sky, ``R_n`` the hit's radiance along its normal and ``ρ_B`` its window's albedo;
    with the hit's own window blocked too, ``R_n`` times it. The estimator is the same sample set both ways, so
    the ratios hold to rounding."""
    table = brdftable.tabulate("roughconductor:alpha=0.1")
    window = viewside.lobe_window(table)
    vn, on, samples = 8, viewside.OCCLUDER_CUBE, 256
    b = 6 * vn * vn // 8
    c = 21.5 / viewside.WINDOW_ALBEDO_BINS  # a bin centre
    wo = np.array([[math.sqrt(1 - c * c), 0.0, c]])
    m = np.array([-wo[0, 0], 0.0, c])
    nrm, tng = np.array([[0.0, 0.0, 1.0]]), np.array([[1.0, 0.0, 0.0]])
    corners, bary = np.zeros((1, 3), np.int64), np.array([[1.0, 0.0, 0.0]])
    uniform = np.ones((6 * vn * vn, 3), np.float32)

    def shade(bits, occluder=None):
        out = np.zeros((1, 3))
        viewside.shade_lobe(corners, bary, bits, nrm, tng, wo, uniform, window, table, out, samples=samples,
                            occluder=occluder)
        return out[0]

    sky = shade(np.full((1, b), 0xFF, np.uint8))  # the window open: ρ_A(θo) of the sky
    r_n, rho_b = 0.2, np.array([0.6, 0.5, 0.4], np.float32)
    tri = np.zeros((1, 6 * on * on), np.int32)  # every occluder ray hits triangle 0 (vertices 1, 2, 3) at its centre
    third = viewside.bary16(np.full((1, 6 * on * on), 1.0 / 3.0))
    rad = np.zeros((4, 3), np.float32)
    rad[1:] = r_n
    hit_n = np.tile(-m, (4, 1)).astype(np.float32)
    t_b = np.cross(hit_n[0], [0.0, 1.0, 0.0])

    def windows(open_: bool):
        return viewside.HitWindows(np.array([-1, 0, 1, 2], np.int32), np.zeros(3, np.int32),
                                   np.full((3, b), 0xFF if open_ else 0, np.uint8), hit_n,
                                   np.tile(rho_b, (1, viewside.WINDOW_ALBEDO_BINS, 1)), np.zeros(1),
                                   np.tile(t_b / np.linalg.norm(t_b), (4, 1)).astype(np.float32),
                                   table[None, None].astype(np.float32), np.zeros(3, np.int32))

    blocked = np.zeros((1, b), np.uint8)
    faces = np.array([[1, 2, 3]], np.int64)
    along_n = shade(blocked, viewside.Occluder(tri, third, third, faces, rad))
    np.testing.assert_allclose(along_n, r_n * sky, rtol=1e-5)  # the hit seen along its normal only
    seen = shade(blocked, viewside.Occluder(tri, third, third, faces, rad, windows(True)))
    np.testing.assert_allclose(seen, (r_n + rho_b) * sky, rtol=1e-5)
    dark = shade(blocked, viewside.Occluder(tri, third, third, faces, rad, windows(False)))
    np.testing.assert_allclose(dark, r_n * sky, rtol=1e-5)


def test_the_static_export_carries_a_lobe_file(tmp_path, capsys):
    """A static export makes its lights in the page (envlight.js), the lobe's smooth light on the bits' cube
    included (tests/test_viewer.py draws it on that side): the export writes the window's angle and roughness
    into its scene.json."""
    import json

    toml, _ = blob_on_floor(tmp_path, "roughconductor:alpha=0.1", "diffuse:reflectance=0.5")
    p = precompute(load_scene(toml), tmp_path / "lobe.prt", Settings(glossy="lobe", bounces=0, cube=16),
                   quiet=True).path
    code, _, err = run_cli(["export", p, "--out", tmp_path / "site"], capsys)
    assert code == 0, err
    info = json.loads((tmp_path / "site" / "data" / "scene.json").read_text())
    blob = info["objects"][0]
    assert blob["lobe_window"] > 0 and abs(blob["lobe_alpha"] - 0.1) < 0.01 and info["objects"][1]["lobe_window"] == 0


def test_the_window_limit_lets_wider_lobes_take_a_window():
    """``--lobe-limit``: by default GGX α 0.3 (its lobe 80° wide by the window's rule) takes none; at 85° it takes
    the widest window, LOBE_MAX_DEGREES; α 0.7 (88°) still none; a limit out of range is refused."""
    import math

    from allfreq import brdftable
    from allfreq.errors import SpecError

    t03, t07 = (brdftable.tabulate(f"roughconductor:alpha={a}") for a in (0.3, 0.7))
    assert viewside.lobe_window(t03) == 0.0
    assert viewside.lobe_window(t03, 85.0) == pytest.approx(math.radians(viewside.LOBE_MAX_DEGREES))
    assert viewside.lobe_window(t07, 85.0) == 0.0
    assert Settings().lobe_limit == viewside.LOBE_LIMIT_DEGREES
    for bad in (0.0, -5.0, 181.0, float("nan")):
        with pytest.raises(SpecError, match="--lobe-limit"):
            Settings(lobe_limit=bad).validate()
