"""Glossy fidelity study (issue 11): the glossy representations against the reference and Mitsuba 3.

Scenes: a bumpy sphere (``builtin:blob``, 10,242 vertices) resting on a diffuse floor, under a lat-long map with a
dim sky and two small bright discs (the case of the issue: small sources, glossy highlights) and under
``builtin:sky`` (a sun and a smooth sky), and, for near-mirror GGX (issue 29), under a map with a horizon, a
window and a sun (:func:`horizon_environment`); and a 30,000-vertex torus knot over a floor (self-shadowing of
the sun) under ``builtin:sky``. Materials: GGX ``roughconductor`` at α ∈ {0.1, 0.2, 0.35, 0.5} (K = 1, 4, 8, 16 at
α = 0.35), ``plastic`` α = 0.3, an anisotropic ``ward``, a measured (MERL-format) BRDF written by this study,
a Lambertian knot, and an anisotropic GGX (α_u = 0.1, α_v = 0.3) under the horizon map.

Every row gives the relative L2 error over the object pixels (eroded by one pixel: silhouettes are partly
covered in Mitsuba's box-filtered pixels) of ``allfreq render`` against ``allfreq reference --per-pixel
--light-rays 2048`` (the method's own error; Monte Carlo over each pixel's area), and, where Mitsuba 3 is
installed, of both against Mitsuba's ``direct`` integrator; the number of negative pixels before the final clamp;
the relight time, the stored bytes per object vertex, and the seconds of the reference and of Mitsuba.

The full run adds issue 42's near-mirror that sees itself (:func:`self_reflection`): a GGX torus on a floor under
the horizon map with the bounce, against Mitsuba's ``path`` at max_depth 3, with the hits' own windows and
without.
"""

from __future__ import annotations

import math
import tempfile
import time
from pathlib import Path

import numpy as np

from .. import cubemap, envmap, relight, render
from ..formats import load_scene
from ..images import write_image
from ..precompute import Settings, precompute
from .error_study import relative_l2

#: The study's two scenes: the object, its vertex count, the floor, and the camera.
SCENES = {
    "blob": dict(mesh="builtin:blob", vertices=10242, transform="translate = [0.0, 0.62, 0.0], scale = 0.7",
                 floor=6400, floor_size=4, origin=(0.0, 1.35, 3.1), target=(0.0, 0.6, 0.0), fov=45.0),
    "knot": dict(mesh="builtin:torus_knot", vertices=30000, transform="translate = [0.0, 0.75, 0.0]",
                 floor=10000, floor_size=5, origin=(0.0, 2.3, 4.4), target=(0.0, 0.65, 0.0), fov=40.0),
}
CAMERA = {k: SCENES["blob"][k] for k in ("origin", "target", "fov")}
GGX_ALPHAS = (0.1, 0.2, 0.35, 0.5)


def discs_environment(width: int = 512) -> np.ndarray:
    """A lat-long map ``(width/2, width, 3)``: a dim sky (0.04 at the nadir to 0.28 at the zenith) and two
    small bright discs (radius 6° at radiance 60, radius 4° at 90)."""
    h = width // 2
    v, u = np.meshgrid((np.arange(h) + 0.5) / h, (np.arange(width) + 0.5) / width, indexing="ij")
    d = cubemap.latlong_to_dir(u, v)
    sky = 0.04 + 0.24 * (0.5 + 0.5 * d[..., 1])
    img = np.stack([sky * 0.8, sky * 0.9, sky * 1.0], axis=-1)
    for elev, azim, radius, value in ((35.0, 40.0, 6.0, 60.0), (55.0, 200.0, 4.0, 90.0)):
        e, a = math.radians(elev), math.radians(azim)
        c = np.array([math.cos(e) * math.sin(a), math.sin(e), math.cos(e) * math.cos(a)])
        img[(d @ c) > math.cos(math.radians(radius))] = value
    return img.astype(np.float32)


def horizon_environment(width: int = 2048) -> np.ndarray:
    """A lat-long map ``(width/2, width, 3)`` for near-mirror materials (issue 29): a sky gradient (0.35 at the
    horizon to 0.12 blue at the zenith), a dark ground (0.03) below a hard horizon, a warm window panel (radiance
    4, 50° wide, 5°–35° high) and a sun of 0.6° diameter at 40° elevation (radiance 2×10⁴: 1.7 of irradiance)."""
    h = width // 2
    v, u = np.meshgrid((np.arange(h) + 0.5) / h, (np.arange(width) + 0.5) / width, indexing="ij")
    d = cubemap.latlong_to_dir(u, v)
    up = np.clip(d[..., 1], 0.0, 1.0)[..., None]
    sky = (1 - up) * np.array([0.35, 0.36, 0.38]) + up * np.array([0.06, 0.10, 0.22])
    img = np.where(d[..., 1:2] > 0, sky, np.array([0.03, 0.028, 0.025]))
    elev = np.degrees(np.arcsin(np.clip(d[..., 1], -1, 1)))
    azim = np.degrees(np.arctan2(d[..., 0], d[..., 2]))
    img[(np.abs(azim + 70.0) < 25.0) & (elev > 5.0) & (elev < 35.0)] = (4.0, 3.2, 2.2)
    e, a = math.radians(40.0), math.radians(30.0)
    c = np.array([math.cos(e) * math.sin(a), math.sin(e), math.cos(e) * math.cos(a)])
    img[(d @ c) > math.cos(math.radians(0.3))] = 2.0e4
    return img.astype(np.float32)


def scene_file(folder: Path, material: str, shape: str = "blob", scale: float = 1.0) -> Path:
    """The study scene ``shape`` (:data:`SCENES`) with ``material`` on the object, vertex counts × ``scale``."""
    sc = SCENES[shape]
    path = folder / "scene.toml"
    path.write_text(
        "[[objects]]\n"
        f'mesh = "{sc["mesh"]}?vertices={int(sc["vertices"] * scale)}"\nname = "object"\n'
        f'material = "{material}"\ntransform = {{ {sc["transform"]} }}\n\n'
        "[[objects]]\n"
        f'mesh = "builtin:ground?vertices={int(sc["floor"] * scale)}&size={sc["floor_size"]}"\nname = "floor"\n'
        'material = "diffuse:reflectance=0.5"\n')
    return path


def _mitsuba_bsdf(spec: str):
    from ..brdf import parse_spec

    d = parse_spec(spec)
    if d["type"] == "roughconductor" and "alpha" in d:  # anisotropic: Mitsuba's tangents are not ours
        return {"type": "roughconductor", "distribution": "ggx", "alpha": float(d["alpha"]), "material": "none"}
    if d["type"] == "diffuse":
        r = d.get("reflectance", 0.5)
        return {"type": "diffuse", "reflectance": {"type": "rgb", "value": r if isinstance(r, list) else [r] * 3}}
    return None  # no Mitsuba equivalent in this study


def _inner_mask(backend, cam: render.Camera, object_faces: tuple[int, int]) -> np.ndarray:
    _, hits = render._hits(backend, cam, None)
    tri = hits.tri.reshape(cam.height, cam.width)
    mask = (tri >= object_faces[0]) & (tri < object_faces[1])
    inner = mask.copy()
    for sh in ((0, 1), (0, -1), (1, 0), (-1, 0)):
        inner &= np.roll(mask, sh, axis=(0, 1))
    return inner


#: The cases of the full study: (scene, material, maps, K values[, glossy modes]). Ward is anisotropic (no sharp
#: lights); ``measured`` is a MERL file this study writes (GGX α = 0.2 tabulated at MERL's bins); ``horizon``
#: (:func:`horizon_environment`) is issue 29's near-mirror case, in the split and lobe modes (the separable mode
#: is 60–90% off at α ≤ 0.2 under the other maps); ``lobe`` where a material has a window (α ≤ 0.2). The
#: anisotropic GGX there takes sharp lights from its model and no window (the defaults, ``lobe``: twice the terms,
#: ``precompute.ANISO_TERMS``), against the separable method; it has no Mitsuba row here (the blob has no UVs, and
#: Mitsuba's frame without them is not ours): ``allfreq bench materials`` holds it to Mitsuba on the UV sphere.
CASES = (
    [("blob", f"roughconductor:alpha={a}", ("discs", "builtin:sky"), (4,),
      ("split", "separable") + (("lobe",) if a <= 0.2 else ())) for a in GGX_ALPHAS]
    + [("blob", f"roughconductor:alpha={a}", ("horizon",), (4,), ("split", "lobe")) for a in (0.1, 0.2, 0.5)]
    # issue 42, item 4 (between the window and the split): the window let past 60° (--lobe-limit 85), and K = 8
    # (α 0.5's lobe is 92° by the window's rule: 95 lets it take one)
    + [("blob", f"roughconductor:alpha={a}", ("horizon",), (4,), ("lobe",), {"lobe_limit": lim})
       for a, lim in ((0.3, 85.0), (0.5, 95.0))]
    + [("blob", "roughconductor:alpha=0.3", ("horizon",), (4, 8), ("split",)),
       ("blob", "roughconductor:alpha=0.5", ("horizon",), (8,), ("split",))]
    + [("blob", "roughconductor:alpha_u=0.1,alpha_v=0.3", ("horizon",), (4,), ("lobe", "separable"))]
    + [("blob", "roughconductor:alpha=0.35", ("discs",), (1, 8, 16)),
       ("blob", "plastic:alpha=0.3", ("discs", "builtin:sky"), (4,)),
       ("blob", "ward:alpha_x=0.12,alpha_y=0.4,kd=[0.15,0.2,0.3],ks=0.6", ("discs",), (4,)),
       ("blob", "measured", ("discs",), (4,)),
       ("knot", "roughconductor:alpha=0.2", ("builtin:sky",), (4,)),
       ("knot", "roughconductor:alpha=0.5", ("builtin:sky",), (4,)),
       ("knot", "diffuse:reflectance=[0.6,0.5,0.4]", ("builtin:sky",), (4,))])
#: Mitsuba's samples on the horizon map × the study's: its own noise there is ~3% at 2048 (2048 against 8192:
#: 3.3% apart at α = 0.1), so the reference's 3% target needs 8192.
HORIZON_SPP_FACTOR = 4
#: Frames a row's render time is the best of (a single frame on this shared machine: ±20%; the lobe rows' ratio to
#: the split rows is issue 29's render-time row).
RENDER_ROUNDS = 3
#: Back-to-back frame pairs of a lobe row's ``render_over_split`` (the median ratio).
RATIO_PAIRS = 7
QUICK_CASES = (("blob", "roughconductor:alpha=0.35", ("discs",), (4,)),)


def _mitsuba_image(mi, scene, spec, exr: Path, shape: str, size, spp: int, tmp: Path):
    if _mitsuba_bsdf(spec) is None:
        return None
    return _mitsuba_render(scene, spec, exr, SCENES[shape], size, spp, tmp, {"type": "direct"})


def _mitsuba_render(scene, spec: str, exr: Path, cam: dict, size, spp: int, tmp: Path, integrator: dict):
    """Mitsuba's image of a study scene (objects ``object`` and ``floor``) under the map ``exr``, through the
    camera ``cam`` (``origin``, ``target``, ``fov``), rendered in a child process (a native abort fails this call
    only)."""
    from . import mitsuba_xml
    from .mitsuba_check import _write_ply

    meshes = {}
    for o in scene.objects:
        (a, b), (fa, fb) = o.vertex_range, o.face_range
        meshes[o.name] = tmp / f"{o.name}.ply"
        _write_ply(meshes[o.name], scene.vertices[a:b], scene.normals[a:b], scene.faces[fa:fb] - a)
    xml = mitsuba_xml.write_xml(tmp / "scene.xml", {
        "type": "scene", "integrator": integrator,
        "sensor": {"type": "perspective", "fov": float(cam["fov"]), "fov_axis": "x",
                   "to_world": {"look_at": (cam["origin"], cam["target"], (0, 1, 0))},
                   "film": {"type": "hdrfilm", "width": size[0], "height": size[1], "pixel_format": "rgb",
                            "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": spp}},
        "env": {"type": "envmap", "filename": str(exr)},
        "object": {"type": "ply", "filename": str(meshes["object"]), "bsdf": _mitsuba_bsdf(spec)},
        "floor": {"type": "ply", "filename": str(meshes["floor"]),
                  "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.5, 0.5, 0.5]}}}})
    return mitsuba_xml.render(xml)


def _interleaved_ratio(lobe, tl, split, cam, light) -> float:
    """The lobe frame's time over the split frame's (issue 29's render-time row): the median over
    :data:`RATIO_PAIRS` pairs, each the two frames back to back (timed apart, a row's best of 3 frames drifted
    1.37–1.56× between two runs at α = 0.2); ``tl`` is the lobe file's transfer, the row's own."""
    ts = split.relight(light)
    ratios = []
    for _ in range(RATIO_PAIRS):
        t0 = time.perf_counter()
        render.render_prt(split, cam, ts, light, background=False, clamp=False)
        t1 = time.perf_counter()
        render.render_prt(lobe, cam, tl, light, background=False, clamp=False)
        ratios.append((time.perf_counter() - t1) / (t1 - t0))
    return round(float(np.median(ratios)), 3)


#: Issue 42's scene of a near-mirror that sees itself: a torus (major radius 0.55, tube 0.28, 14,400 vertices)
#: tilted 25° and resting on a 5,000-vertex floor, seen from above; the horizon map; against Mitsuba ``path``
#: max_depth 3 (direct light and one bounce, as ``--bounces 1``) at :data:`SELF_SPP` samples a pixel.
SELF_CAMERA = dict(origin=(0.0, 1.9, 2.4), target=(0.0, 0.3, 0.0), fov=40.0)
SELF_ALPHAS = (0.1, 0.2)
SELF_SPP = 8192


def _torus_scene(folder: Path, spec: str, sections: tuple[int, int] = (200, 72), floor: int = 5000) -> Path:
    """Issue 42's torus (``sections`` around and across its tube) on a floor of ``floor`` vertices, as a scene
    TOML in ``folder``."""
    import trimesh

    m = trimesh.creation.torus(major_radius=0.55, minor_radius=0.28, major_sections=sections[0],
                               minor_sections=sections[1])
    m.apply_transform(trimesh.transformations.rotation_matrix(math.radians(-65.0), [1, 0, 0]))
    m.apply_translation([0.0, 0.002 - float(m.vertices[:, 1].min()), 0.0])
    m.export(folder / "torus.obj")
    path = folder / "torus.toml"
    path.write_text('[[objects]]\nmesh = "torus.obj"\nname = "object"\n'
                    f'material = "{spec}"\n\n'
                    f'[[objects]]\nmesh = "builtin:ground?vertices={floor}&size=5"\nname = "floor"\n'
                    'material = "diffuse:reflectance=0.5"\n')
    return path


def self_reflection(tmp: Path, exr: Path, size=(128, 128), spp: int = SELF_SPP) -> list[dict]:
    """Issue 42's rows: the torus at each of :data:`SELF_ALPHAS` with ``--bounces 1`` (the default), ``render``
    against Mitsuba ``path`` max_depth 3, with the hits' own windows (the default, 6 × 12 × 12 occluder rays) and
    without them (the code of before: seen along their normals, 6 × 4 × 4), and the light change and render time
    of each against the other."""
    from .. import viewside

    cam = render.Camera.look_at(SELF_CAMERA["origin"], SELF_CAMERA["target"], (0, 1, 0), SELF_CAMERA["fov"], size)
    rows = []
    for a in SELF_ALPHAS:
        spec = f"roughconductor:alpha={a}"
        scene = load_scene(_torus_scene(tmp, spec))
        t0 = time.perf_counter()
        img_mi = _mitsuba_render(scene, spec, exr, SELF_CAMERA, size, spp, tmp, {"type": "path", "max_depth": 3})
        t_mi = time.perf_counter() - t0
        prt = relight.load(precompute(scene, tmp / "torus.prt", Settings(), quiet=True).path)
        mask = _inner_mask(prt.backend, cam, tuple(prt.objects[0].meta["face_range"]))
        light = relight.Lighting(exr, 200)
        row = {"benchmark": "glossy study", "scene": "torus (sees itself)", "material": spec, "env": "horizon",
               "glossy": "lobe", "bounces": 1, "mitsuba": f"path max_depth 3, {spp} spp", "mitsuba_s": round(t_mi, 1)}
        keep = viewside.OCCLUDER_CUBE, relight.HIT_WINDOWS
        try:
            for name, cube, on in (("", keep[0], True), ("_before", 4, False)):
                viewside.OCCLUDER_CUBE, relight.HIT_WINDOWS = cube, on
                t = prt.relight(light)
                img = np.maximum(render.render_prt(prt, cam, t, light, background=False, clamp=False), 0.0)
                row["render_vs_mitsuba_path" + name] = round(relative_l2(img, img_mi, mask), 4)
                row["bias" + name] = round(float(img[mask].sum() / max(float(img_mi[mask].sum()), 1e-30) - 1), 4)
        finally:
            viewside.OCCLUDER_CUBE, relight.HIT_WINDOWS = keep
        rows.append(row)
    return rows


def run(quick: bool = False, image_dir: Path | None = None, cases=None, mitsuba_spp: int | None = None,
        size=(128, 128)) -> list:
    """The study's rows (see the module docstring), 128 × 128 pixels (160 × 160 until 2026-12-19: issue 28's
    hour for the whole run); ``cases`` overrides :data:`CASES`."""
    from ..brdf import load as load_brdf
    from ..brdf import measured
    from .mitsuba_check import _latlong, load_mitsuba

    mi = load_mitsuba()
    full = cases is None and not quick  # the full run adds issue 42's rows (self_reflection)
    cases = cases or (QUICK_CASES if quick else CASES)
    if quick:
        size = (64, 64)
    spp = mitsuba_spp or (64 if quick else 2048)
    light_rays = 256 if quick else None  # None: the per-pixel reference's default (render.PIXEL_LIGHT_RAYS)
    scale = 0.25 if quick else 1.0
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        env_files: dict[str, Path] = {}
        for e in sorted({e for c in cases for e in c[2]}):
            img = (discs_environment() if e == "discs" else horizon_environment() if e == "horizon"
                   else _latlong(envmap.load(e), 1024))
            env_files[e] = tmp / f"env_{len(env_files)}.exr"
            write_image(env_files[e], img)
        seen: dict[tuple, tuple] = {}  # (scene, material, map) → the reference and Mitsuba's image (the K sweep)
        for shape, spec, envs, ks, *rest in cases:
            modes = rest[0] if rest else ("split", "separable")
            over = rest[1] if len(rest) > 1 else {}  # Settings overrides (a row says them)
            if spec == "measured":
                merl = tmp / "ggx02.binary"
                if not merl.exists():
                    measured.write_binary(merl, measured.tabulate(load_brdf("roughconductor:alpha=0.2")))
                spec = f"measured:filename={merl}"
            sc = SCENES[shape]
            cam = render.Camera.look_at(sc["origin"], sc["target"], (0, 1, 0), sc["fov"], size)
            scene = load_scene(scene_file(tmp, spec, shape, scale))
            prts = {(m, k): relight.load(precompute(scene, tmp / f"{m}_{k}.prt",
                                                    Settings(terms=k, glossy=m, bounces=0, **over), quiet=True).path)
                    for k in ks for m in modes}
            first = next(iter(prts.values()))
            mask = _inner_mask(first.backend, cam, tuple(first.objects[0].meta["face_range"]))
            for e in envs:
                light = relight.Lighting(env_files[e], 200)
                if (shape, spec, e) not in seen:
                    # Monte Carlo over each pixel's area (Mitsuba's box filter) and the full-resolution map
                    t0 = time.perf_counter()
                    ref = render.reference(scene, cam, light, per_pixel=True, background=False, quiet=True,
                                           bounces=0, light_rays=light_rays)
                    t_ref = time.perf_counter() - t0
                    n_mi = spp * (HORIZON_SPP_FACTOR if e == "horizon" else 1)
                    t0 = time.perf_counter()
                    img_mi = (_mitsuba_image(mi, scene, spec, env_files[e], shape, size, n_mi, tmp)
                              if mi is not None else None)
                    seen[(shape, spec, e)] = ref, img_mi, n_mi, t_ref, time.perf_counter() - t0
                ref, img_mi, n_mi, t_ref, t_mi = seen[(shape, spec, e)]
                for (m, k), prt in prts.items():
                    prt.relight(light)  # warm
                    t0 = time.perf_counter()
                    t = prt.relight(light)
                    dt = time.perf_counter() - t0
                    t_render = math.inf
                    for _ in range(RENDER_ROUNDS):
                        t0 = time.perf_counter()
                        raw = render.render_prt(prt, cam, t, light, background=False, clamp=False)  # default spp
                        t_render = min(t_render, time.perf_counter() - t0)
                    img = np.maximum(raw, 0.0)
                    o = prt.objects[0]
                    nbytes = o.index.nbytes + o.value.nbytes + (o.visibility.nbytes if o.sharp else 0)
                    label = spec.split("/")[-1] if spec.startswith("measured") else spec
                    row = {"benchmark": "glossy study", "scene": shape, "material": label, "env": e, "glossy": m,
                           "K": int(o.terms), "sharp_lights": int(t.sharp_count if o.sharp else 0),
                           **over,
                           "render_vs_reference": round(relative_l2(img, ref, mask), 4),
                           "negative_pixels": int((raw[mask] < 0).any(axis=-1).sum()),
                           "clamped_energy": round(float(np.maximum(-raw[mask], 0).sum()
                                                         / max(float(img[mask].sum()), 1e-30)), 5),
                           "relight_ms": round(1e3 * dt, 2), "bytes_per_vertex": round(nbytes / o.index.shape[0], 1),
                           "render_s": round(t_render, 3), "reference_s": round(t_ref, 1)}
                    if img_mi is not None:
                        row["render_vs_mitsuba"] = round(relative_l2(img, img_mi, mask), 4)
                        row["reference_vs_mitsuba"] = round(relative_l2(ref, img_mi, mask), 4)
                        row["mitsuba_spp"] = n_mi
                        row["mitsuba_s"] = round(t_mi, 1)
                    if m == "lobe" and ("split", k) in prts and prt.lobe_windows()[0] > 0:
                        row["render_over_split"] = _interleaved_ratio(prt, t, prts[("split", k)], cam, light)
                    rows.append(row)
                    if image_dir is not None and k == 4:
                        image_dir.mkdir(parents=True, exist_ok=True)
                        name = label.split(":")[0] + "_" + "_".join(x.split("=")[-1] for x in label.split(":")[1:]
                                                                  )[:12].replace(",", "_")
                        tag = f"glossy_{shape}_{name}_{e.split(':')[-1]}_{m}"
                        tag = "".join(ch for ch in tag if ch.isalnum() or ch in "_-")
                        err = np.abs(img - ref).sum(-1, keepdims=True) * mask[..., None] * np.array([1.0, 0.3, 0.1])
                        panels = [img, ref, err] + ([img_mi * mask[..., None]] if img_mi is not None else [])
                        write_image(image_dir / f"{tag}.png", np.concatenate(panels, axis=1), 0.0)
                        row["image"] = f"{tag}.png"
                        row["panels"] = ("allfreq render | allfreq reference | |render − reference| on the object"
                                         + (" | Mitsuba 3 direct" if img_mi is not None else ""))
        # issue 42: a near-mirror that sees itself (the test of `cases` came after they were filled in, so
        # until 2026-12-25 these rows never ran in the full suite; docs/glossy.md's torus rows are probes')
        if mi is not None and full:
            horizon = env_files.get("horizon")
            if horizon is None:
                horizon = tmp / "env_horizon.exr"
                write_image(horizon, horizon_environment())
            rows += self_reflection(tmp, horizon, size)
    return rows

