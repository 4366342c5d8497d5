"""Glossy fidelity study (issue 11): the glossy representations against the reference and Mitsuba 3.

Scenes: a bumpy sphere (``builtin:blob``) resting on a diffuse floor, once under a lat-long map with a dim sky
and two small bright discs (the case of the issue: small sources, glossy highlights) and once under
``builtin:sky`` (a sun and a smooth sky). Materials: GGX ``roughconductor`` at α ∈ {0.1, 0.2, 0.35, 0.5},
``plastic`` α = 0.3, an anisotropic ``ward`` and a measured (MERL-format) BRDF written by this study.

Every row gives the relative L2 error over the object pixels (eroded by one pixel: silhouettes are partly
covered in Mitsuba's box-filtered pixels) of ``allfreq render`` against ``allfreq reference --per-pixel`` (the
method's own error), and, where Mitsuba 3 is installed, of both against Mitsuba's ``direct`` integrator; the
number of negative pixels before the final clamp; the relight time and the stored bytes per object vertex.
"""

from __future__ import annotations

import math
import tempfile
import time
from pathlib import Path

import numpy as np

from .. import cubemap, envmap, relight, render
from ..images import write_image
from ..precompute import Settings, precompute
from ..scene import load_scene

CAMERA = dict(origin=(0.0, 1.35, 3.1), target=(0.0, 0.6, 0.0), fov=45.0)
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


def scene_file(folder: Path, material: str, blob: int, floor: int) -> Path:
    path = folder / "scene.toml"
    path.write_text(
        "[[objects]]\n"
        f'mesh = "builtin:blob?vertices={blob}"\nname = "blob"\nmaterial = "{material}"\n'
        "transform = { translate = [0.0, 0.62, 0.0], scale = 0.7 }\n\n"
        "[[objects]]\n"
        f'mesh = "builtin:ground?vertices={floor}&size=4"\nname = "floor"\nmaterial = "diffuse:reflectance=0.5"\n')
    return path


def _mitsuba_bsdf(spec: str, tmp: Path):
    from ..brdf import parse_spec

    d = parse_spec(spec)
    if d["type"] == "roughconductor":
        return {"type": "roughconductor", "distribution": "ggx", "alpha": float(d["alpha"]), "material": "none"}
    if d["type"] == "diffuse":
        return {"type": "diffuse", "reflectance": {"type": "rgb", "value": d.get("reflectance", 0.5)}}
    return None  # no Mitsuba equivalent in this study


def rel_l2(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> float:
    d = (a - b)[mask].astype(np.float64)
    return float(np.sqrt((d**2).sum() / max((b[mask].astype(np.float64) ** 2).sum(), 1e-30)))


def _inner_mask(backend, cam: render.Camera, object_faces: tuple[int, int]) -> np.ndarray:
    _, hits = render._hits(backend, cam, None)
    tri = hits.tri.reshape(cam.height, cam.width)
    mask = (tri >= object_faces[0]) & (tri < object_faces[1])
    inner = mask.copy()
    for sh in ((0, 1), (0, -1), (1, 0), (-1, 0)):
        inner &= np.roll(mask, sh, axis=(0, 1))
    return inner


def run(quick: bool = False, image_dir: Path | None = None, materials=None, modes=("split", "separable"),
        envs=("discs", "builtin:sky"), mitsuba_spp: int | None = None, size=(160, 160), terms: int = 4) -> list:
    from .mitsuba_check import _write_ply, load_mitsuba

    mi = load_mitsuba()
    if materials is None:
        materials = [f"roughconductor:alpha={a}" for a in GGX_ALPHAS] + ["plastic:alpha=0.3"]
        if quick:
            materials = ["roughconductor:alpha=0.35"]
    if quick:
        size, envs = (64, 64), envs[:1]
    spp = mitsuba_spp or (64 if quick else 512)
    blob, floor = (2500, 900) if quick else (10242, 6400)
    cam = render.Camera.look_at(CAMERA["origin"], CAMERA["target"], (0, 1, 0), CAMERA["fov"], size)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        env_files = {}
        for e in envs:
            img = discs_environment() if e == "discs" else _latlong(envmap.load(e), 512)
            env_files[e] = tmp / f"env_{len(env_files)}.exr"
            write_image(env_files[e], img)
        for spec in materials:
            scene = load_scene(scene_file(tmp, spec, blob, floor))
            prts = {m: relight.load(precompute(scene, tmp / f"{m}.prt", Settings(terms=terms, glossy=m),
                                               quiet=True).path) for m in modes}
            any_prt = prts[modes[0]]
            faces = tuple(any_prt.objects[0].meta["face_range"])
            mask = _inner_mask(any_prt.backend, cam, faces)
            for e, exr in env_files.items():
                light = relight.Lighting(exr, 200)
                ref = render.reference(scene, cam, light, cube=64, per_pixel=True, background=False, quiet=True)
                img_mi = None
                mb = _mitsuba_bsdf(spec, tmp) if mi is not None else None
                if mb is not None:
                    meshes = {}
                    for o in scene.objects:
                        (a, b), (fa, fb) = o.vertex_range, o.face_range
                        meshes[o.name] = tmp / f"{o.name}.ply"
                        _write_ply(meshes[o.name], scene.vertices[a:b], scene.normals[a:b], scene.faces[fa:fb] - a)
                    ms = mi.load_dict({
                        "type": "scene", "integrator": {"type": "direct"},
                        "sensor": {"type": "perspective", "fov": CAMERA["fov"], "fov_axis": "x",
                                   "to_world": mi.ScalarTransform4f().look_at(
                                       origin=list(CAMERA["origin"]), target=list(CAMERA["target"]), up=[0, 1, 0]),
                                   "film": {"type": "hdrfilm", "width": size[0], "height": size[1],
                                            "pixel_format": "rgb", "rfilter": {"type": "box"}},
                                   "sampler": {"type": "independent", "sample_count": spp}},
                        "env": {"type": "envmap", "filename": str(exr)},
                        "blob": {"type": "ply", "filename": str(meshes["blob"]), "bsdf": mb},
                        "floor": {"type": "ply", "filename": str(meshes["floor"]),
                                  "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.5}}}})
                    img_mi = np.array(mi.render(ms), dtype=np.float32)[..., :3]
                for m, prt in prts.items():
                    t = prt.relight(light)
                    t0 = time.perf_counter()
                    t = prt.relight(light)
                    dt = time.perf_counter() - t0
                    raw = prt.render(cam, t, light, spp=4, background=False, clamp=False)
                    img = np.maximum(raw, 0.0)
                    o = prt.objects[0]
                    nbytes = o.index.nbytes + o.value.nbytes + (o.visibility.nbytes if o.visibility is not None
                                                                  else 0)
                    row = {"benchmark": "glossy study", "material": spec, "env": e, "glossy": m,
                           "K": int(o.terms), "render_vs_reference": round(rel_l2(img, ref, mask), 4),
                           "negative_pixels": int((raw[mask] < 0).any(axis=-1).sum()),
                           "clamped_energy": round(float(-np.minimum(raw[mask], 0).sum() / max(raw[mask].sum(), 1e-30)),
                                                   5),
                           "relight_ms": round(1e3 * dt, 2), "bytes_per_vertex": round(nbytes / o.index.shape[0], 1)}
                    if img_mi is not None:
                        row["render_vs_mitsuba"] = round(rel_l2(img, img_mi, mask), 4)
                        row["reference_vs_mitsuba"] = round(rel_l2(ref, img_mi, mask), 4)
                    rows.append(row)
                    if image_dir is not None:
                        image_dir.mkdir(parents=True, exist_ok=True)
                        tag = f"glossy_{spec.split(':')[0]}_{spec.split('=')[-1]}_{'sky' if 'sky' in e else e}_{m}"
                        err = np.abs(img - ref).sum(-1, keepdims=True) * np.array([1.0, 0.3, 0.1])
                        write_image(image_dir / f"{tag}.png", np.concatenate([img, ref, err], axis=1), 0.0)
                        row["image"] = f"{tag}.png"
                        row["panels"] = "allfreq render | allfreq reference | |error|"
    return rows


def _latlong(env: envmap.Environment, width: int) -> np.ndarray:
    h = width // 2
    v, u = np.meshgrid((np.arange(h) + 0.5) / h, (np.arange(width) + 0.5) / width, indexing="ij")
    return env.radiance(cubemap.latlong_to_dir(u, v)).astype(np.float32)
