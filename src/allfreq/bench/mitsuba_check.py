"""External cross-check against Mitsuba 3 (an independent renderer), optional: skipped when it is not installed.

The same scene goes to both renderers: a torus knot standing on a diffuse floor (20k and 10k vertices; 1.5k and
400 with ``--quick``; written as PLY with the vertex normals allfreq shades with), a lat-long EXR of
``builtin:sky`` written here (read back by both), the same camera (Mitsuba's ``perspective`` sensor with a
horizontal field of view, which allfreq's camera copies). The knot is Lambertian, then a GGX ``roughconductor``
at α = 0.3 and 0.5 (``material = "none"``: Fresnel 1, the model allfreq implements after Mitsuba's; ``--quick``:
α = 0.3 only). Mitsuba renders with its ``direct`` integrator (MIS of emitter and BSDF samples) and with ``path``
at ``max_depth`` 3 (direct + one bounce), at many samples per pixel; they are
compared with ``--bounces 0`` and ``--bounces 1`` respectively:

- ``allfreq reference --per-pixel --light-rays 2048`` (full BRDF, the map's own radiance along every ray, exact
  visibility; Monte Carlo over each pixel's 16 samples, box-filtered as Mitsuba's pixels are; the bounce with 256
  rays a pixel): expected to agree to a few percent, the rest being both renderers' Monte Carlo noise;
- ``allfreq render`` (the PRT method: K = 4, N = 128, 6×32×32, M = 200): the method's own error comes on top.

Mitsuba 3's ``llvm_ad_rgb`` variant needs libLLVM: Debian's ``libllvm19``, with ``DRJIT_LIBLLVM_PATH`` set to it
(:func:`allfreq.visibility.mitsuba.find_libllvm` looks in the usual places when the variable is unset).
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from .. import cubemap, envmap, relight, render
from ..formats import load_scene
from ..images import write_image
from ..precompute import Settings, precompute
from ..visibility.mitsuba import load_mitsuba as _load_variant
from . import mitsuba_xml
from .error_study import CAMERA, object_mask

MATERIALS = {"diffuse": ("diffuse:reflectance=[0.6,0.5,0.4]",
                         {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.6, 0.5, 0.4]}}),
             "roughconductor GGX α=0.3": ("roughconductor:alpha=0.3",
                                          {"type": "roughconductor", "distribution": "ggx", "alpha": 0.3,
                                           "material": "none"}),
             "roughconductor GGX α=0.5": ("roughconductor:alpha=0.5",
                                          {"type": "roughconductor", "distribution": "ggx", "alpha": 0.5,
                                           "material": "none"})}
QUICK_MATERIALS = ("diffuse", "roughconductor GGX α=0.3")
FLOOR = {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.6, 0.6, 0.6]}}


def standing_scene(folder: Path, material: str, knot: int, floor: int) -> Path:
    """The torus knot *standing* on the 5×5 floor (its lowest point at y = 0, where the bounce matters most:
    the floor's light under it), the error study's camera."""
    from ..mesh import load_mesh

    lift = -float(load_mesh(f"builtin:torus_knot?vertices={knot}").vertices[:, 1].min())
    path = folder / "standing.toml"
    path.write_text(
        "[[objects]]\n"
        f'mesh = "builtin:torus_knot?vertices={knot}"\nname = "knot"\nmaterial = "{material}"\n'
        f"transform = {{ translate = [0.0, {lift:.6f}, 0.0] }}\n\n"
        "[[objects]]\n"
        f'mesh = "builtin:ground?vertices={floor}&size=5"\nname = "floor"\nmaterial = "diffuse:reflectance=0.6"\n')
    return path


def load_mitsuba():
    """The ``mitsuba`` module with the ``llvm_ad_rgb`` variant set, or None when it cannot run here."""
    return _load_variant("llvm_ad_rgb")


def _write_ply(path: Path, vertices, normals, faces) -> None:
    import trimesh

    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, vertex_normals=normals, process=False)
    path.write_bytes(mesh.export(file_type="ply", vertex_normal=True))


def _latlong(env: envmap.Environment, width: int) -> np.ndarray:
    h = width // 2
    v, u = np.meshgrid((np.arange(h) + 0.5) / h, (np.arange(width) + 0.5) / width, indexing="ij")
    return env.radiance(cubemap.latlong_to_dir(u, v)).astype(np.float32)


def _rel(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> tuple[float, float]:
    d = (a - b)[mask].astype(np.float64)
    ref = b[mask].astype(np.float64)
    return float(np.sqrt((d**2).sum() / (ref**2).sum())), float(d.mean() / ref.mean())


def run(quick: bool = False, image_dir: Path | None = None) -> list[dict[str, object]]:
    mi = load_mitsuba()
    if mi is None:
        return [{"benchmark": "mitsuba cross-check", "note": "skipped: mitsuba (llvm_ad_rgb) is not available"}]
    size = (64, 48) if quick else (160, 120)
    spp = 64 if quick else 2048
    # None: the per-pixel reference's defaults (render.PIXEL_LIGHT_RAYS, PIXEL_BOUNCE_RAYS; measured there)
    light_rays, bounce_rays = (256, 16) if quick else (None, None)
    knot, floor = (1500, 400) if quick else (20000, 10000)
    materials = {k: v for k, v in MATERIALS.items() if not quick or k in QUICK_MATERIALS}
    cam = render.Camera.look_at(CAMERA["origin"], CAMERA["target"], (0, 1, 0), CAMERA["fov"], size)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        exr = tmp / "sky.exr"
        write_image(exr, _latlong(envmap.load("builtin:sky"), 512 if quick else 1024))
        env = envmap.load(exr)
        for name, (spec, mi_bsdf) in materials.items():
            scene = load_scene(standing_scene(tmp, spec, knot, floor))
            meshes = {}
            for o in scene.objects:
                (a, b), (fa, fb) = o.vertex_range, o.face_range
                path = tmp / f"{o.name}.ply"
                _write_ply(path, scene.vertices[a:b], scene.normals[a:b], scene.faces[fa:fb] - a)
                meshes[o.name] = path
            # --quick: the floor's refinement within 4,000 added vertices (the default adds up to 20,000)
            budget = scene.n_vertices + 4000 if quick else 0
            prts = {b: relight.load(precompute(scene, tmp / f"x{b}.prt", Settings(cube=32, terms=4, keep=128,
                                                                               bounces=b, max_vertices=budget),
                                               quiet=True).path)
                    for b in (0, 1)}
            light = relight.Lighting(env, 200)
            mask = object_mask(prts[0].backend, cam)
            # erode: silhouette pixels are partly covered in Mitsuba's box-filtered pixels, a point sample here
            inner = mask.copy()
            for sh in ((0, 1), (0, -1), (1, 0), (-1, 0)):
                inner &= np.roll(mask, sh, axis=(0, 1))
            for bounces, integrator in ((0, {"type": "direct"}), (1, {"type": "path", "max_depth": 3})):
                xml = mitsuba_xml.write_xml(tmp / f"scene_{bounces}.xml", {
                    "type": "scene",
                    "integrator": integrator,
                    "sensor": {"type": "perspective", "fov": float(CAMERA["fov"]), "fov_axis": "x",
                               "to_world": {"look_at": (CAMERA["origin"], CAMERA["target"], (0, 1, 0))},
                               "film": {"type": "hdrfilm", "width": size[0], "height": size[1],
                                        "pixel_format": "rgb", "rfilter": {"type": "box"}},
                               "sampler": {"type": "independent", "sample_count": spp}},
                    "env": {"type": "envmap", "filename": str(exr)},
                    "knot": {"type": "ply", "filename": str(meshes["knot"]), "bsdf": mi_bsdf},
                    "floor": {"type": "ply", "filename": str(meshes["floor"]), "bsdf": FLOOR},
                })
                img_mi = mitsuba_xml.render(xml)  # in a child process: a native abort fails this call only
                prt = prts[bounces]
                # Monte Carlo over each pixel's area, box-filtered like Mitsuba's pixels (16 samples a pixel)
                ref = render.reference(scene, cam, light, per_pixel=True, background=False, quiet=True,
                                       bounces=bounces, light_rays=light_rays, bounce_rays=bounce_rays)
                img_prt = render.render_prt(prt, cam, prt.relight(light), light, background=False)  # default spp
                l2_ref, bias_ref = _rel(ref, img_mi, inner)
                l2_prt, bias_prt = _rel(img_prt, img_mi, inner)
                label = "direct" if bounces == 0 else "path max_depth 3"
                rows.append({"benchmark": "mitsuba cross-check", "material": name, "mitsuba_integrator": label,
                             "allfreq_bounces": bounces, "env": "builtin:sky (lat-long EXR)",
                             "size": f"{size[0]}x{size[1]}", "mitsuba_spp": spp,
                             "reference_vs_mitsuba_rel_l2": round(l2_ref, 4),
                             "reference_vs_mitsuba_bias": round(bias_ref, 4),
                             "render_vs_mitsuba_rel_l2": round(l2_prt, 4),
                             "render_vs_mitsuba_bias": round(bias_prt, 4),
                             "precompute_s": round(float(prt.prt.stats["time_s"]), 2),
                             "mitsuba": mi.__version__})
                if bounces:
                    rows[-1]["bounce_over_direct_precompute"] = round(
                        float(prt.prt.stats["time_s"]) / max(float(prts[0].prt.stats["time_s"]), 1e-9), 2)
                if image_dir is not None:
                    image_dir.mkdir(parents=True, exist_ok=True)
                    tag = name.split()[0] + ("" if bounces == 0 else "_path")
                    shown = img_mi * mask[..., None]  # Mitsuba shows the environment where rays miss; allfreq black
                    write_image(image_dir / f"mitsuba_{tag}.png", np.concatenate([shown, ref, img_prt], axis=1), 0.0)
                    rows[-1]["image"] = f"mitsuba_{tag}.png"
                    rows[-1]["panels"] = f"Mitsuba 3 {label} | allfreq reference | allfreq render"
    return rows
