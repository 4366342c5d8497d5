"""Textured scenes against Mitsuba 3: a textured asset through each reader (Mitsuba XML, glTF 2.0, OBJ + MTL).

The scene, made here in code: a UV-mapped sphere (:func:`uv_sphere`, texture coordinates ``u = φ / 2π``,
``v = θ / π`` with a duplicated seam) standing on a floor, under the sky map with its sun, seen by one camera.
Its base-colour texture (:func:`feature_texture`, 512 × 512 sRGB PNG) is a bright body with small dark spots,
a differently coloured band and marked corners: the case where a mean colour loses what a viewer sees. The floor
is Mitsuba's ``rectangle`` with a ``checkerboard`` (``to_uv`` scaled 4 ×).

Rows (object pixels: those the camera sees of the sphere, eroded by one pixel; dark-feature pixels: the RMS error
over the pixels Mitsuba shows darker than a quarter of the object's mean, divided by the object's RMS radiance):

- ``xml``: ``allfreq precompute scene.xml`` (direct light: the XML's ``direct`` integrator) + ``render`` against
  ``mitsuba`` of the same file; floor pixels too;
- ``gltf``: the sphere alone as glTF (``pbr``, metallic 0, roughness 1: glTF's own BRDF) against Mitsuba's
  diffuse sphere alone, and against its own ``reference --per-pixel``;
- ``obj``: the sphere alone as OBJ + MTL (``map_Kd``) against Mitsuba's diffuse sphere alone;
- the render time of the textured XML scene against the same scene untextured (mean colours), and the light
  change (relight) of both.
"""

from __future__ import annotations

import base64
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from .. import envmap, relight, render
from ..images import write_image, write_png_u8
from . import mitsuba_xml
from .mitsuba_check import _latlong, _rel, load_mitsuba

__all__ = ["run", "uv_sphere", "feature_texture", "write_scene", "RADIUS", "CAMERA", "bumps_height", "suite_settings",
           "camera", "write_gltf"]

#: The sphere's radius; it stands on the floor (centre at y = RADIUS).
RADIUS = 0.8
#: The camera (Mitsuba's perspective sensor, horizontal field of view).
CAMERA = {"origin": (0.0, 1.6, 3.6), "target": (0.0, 0.7, 0.0), "fov": 42.0}


def uv_sphere(rings: int = 48, segments: int = 96, radius: float = RADIUS, centre=(0.0, RADIUS, 0.0)):
    """``(vertices, faces, normals, uvs)`` of a latitude–longitude sphere: ``u = φ / 2π`` (φ about +y from +x
    toward −z), ``v = θ / π`` (θ from +y), the seam's column and the poles' rows duplicated so that ``(u, v)`` is
    continuous on every triangle (conventions.md, "Texture coordinates": ``v`` grows downward in the image, so
    the top of the texture is the sphere's north pole)."""
    th = np.linspace(0.0, np.pi, rings + 1)
    ph = np.linspace(0.0, 2.0 * np.pi, segments + 1)
    t, p = np.meshgrid(th, ph, indexing="ij")
    n = np.stack([np.sin(t) * np.cos(p), np.cos(t), -np.sin(t) * np.sin(p)], axis=-1).reshape(-1, 3)
    uv = np.stack([p / (2 * np.pi), t / np.pi], axis=-1).reshape(-1, 2)
    idx = np.arange((rings + 1) * (segments + 1)).reshape(rings + 1, segments + 1)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    faces = np.concatenate([np.stack([a, c, b], -1).reshape(-1, 3), np.stack([b, c, d], -1).reshape(-1, 3)])
    v = n * radius + np.asarray(centre)
    area = np.linalg.norm(np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]]), axis=1)
    faces = faces[area > 1e-12]  # the poles' degenerate triangles
    return v, faces, n, uv


def feature_texture(size: int = 512) -> np.ndarray:
    """``(size, size, 3)`` uint8 sRGB: a bright cream body, an orange band across the middle, small dark spots,
    and marked corners (top left red, top right green, bottom left blue) to check the orientation."""
    img = np.empty((size, size, 3), np.uint8)
    img[:] = (235, 222, 196)
    y, x = np.mgrid[0:size, 0:size]
    img[(y > 0.42 * size) & (y < 0.56 * size)] = (225, 110, 35)
    step = size // 8
    cy, cx = (y % step) - step / 2, (x % step) - step / 2
    spots = (cy**2 + cx**2 < (0.14 * step) ** 2) & ((y < 0.40 * size) | (y > 0.58 * size))
    img[spots] = (22, 18, 16)
    m = size // 10
    img[:m, :m] = (220, 30, 30)
    img[:m, -m:] = (30, 200, 40)
    img[-m:, :m] = (30, 50, 220)
    return img


def bumps_height(size: int = 256, cells: int = 8) -> np.ndarray:
    """``(size, size)`` float64 in [0, 1]: rounded bumps, ``cells × cells`` of them, ``(1 + sin 2π c u · sin 2π c
    v) / 2`` at the texel centres (a height map for ``bumpmap``, or through
    :func:`allfreq.normalmap.normal_map_from_height` a normal map)."""
    y, x = (np.mgrid[0:size, 0:size] + 0.5) / size
    return 0.5 * (1.0 + np.sin(2 * np.pi * cells * x) * np.sin(2 * np.pi * cells * y))


def _write_ply_uv(path: Path, v, f, n, uv) -> None:
    head = ("ply\nformat binary_little_endian 1.0\n"
            f"element vertex {len(v)}\nproperty float x\nproperty float y\nproperty float z\n"
            "property float nx\nproperty float ny\nproperty float nz\nproperty float u\nproperty float v\n"
            f"element face {len(f)}\nproperty list uchar int vertex_indices\nend_header\n")
    verts = np.concatenate([v, n, uv], axis=1).astype("<f4")
    faces = np.empty(len(f), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    faces["n"], faces["i"] = 3, f
    path.write_bytes(head.encode() + verts.tobytes() + faces.tobytes())


def write_gltf(path: Path, v, f, n, uv, texture: str, maps: dict | None = None, tangents=None) -> None:
    """The sphere as glTF 2.0: one mesh, ``pbr`` metallic 0 roughness 1 with the base-colour texture; ``maps``:
    ``{"normalTexture" | "metallicRoughnessTexture" | "occlusionTexture": (image file, extra JSON)}`` beside it
    (the factors then 1 and 1), ``tangents (V, 4)`` its ``TANGENT`` attribute."""
    pos, nrm, tex = v.astype("<f4"), n.astype("<f4"), uv.astype("<f4")
    idx = f.astype("<u4")
    blobs = [pos.tobytes(), nrm.tobytes(), tex.tobytes(), idx.tobytes()]
    attrs = {"POSITION": 0, "NORMAL": 1, "TEXCOORD_0": 2}
    acc = [{"bufferView": 0, "componentType": 5126, "count": len(v), "type": "VEC3",
            "min": pos.min(axis=0).tolist(), "max": pos.max(axis=0).tolist()},
           {"bufferView": 1, "componentType": 5126, "count": len(v), "type": "VEC3"},
           {"bufferView": 2, "componentType": 5126, "count": len(v), "type": "VEC2"},
           {"bufferView": 3, "componentType": 5125, "count": idx.size, "type": "SCALAR"}]
    if tangents is not None:
        blobs.append(np.asarray(tangents, dtype="<f4").tobytes())
        attrs["TANGENT"] = 4
        acc.append({"bufferView": 4, "componentType": 5126, "count": len(v), "type": "VEC4"})
    offsets = np.cumsum([0] + [len(b) for b in blobs])
    data = b"".join(blobs)
    views = [{"buffer": 0, "byteOffset": int(offsets[i]), "byteLength": len(blobs[i])} for i in range(len(blobs))]
    images, material = [texture], {"baseColorTexture": {"index": 0}, "metallicFactor": 0.0, "roughnessFactor": 1.0}
    mat = {"name": "body", "pbrMetallicRoughness": material}
    for key, (image, extra) in (maps or {}).items():
        images.append(image)
        ref = {"index": len(images) - 1, **extra}
        if key == "metallicRoughnessTexture":
            material.update({key: ref, "metallicFactor": 1.0, "roughnessFactor": 1.0})
        else:
            mat[key] = ref
    doc = {"asset": {"version": "2.0", "generator": "allfreq bench textured"}, "scene": 0,
           "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0, "name": "sphere"}],
           "meshes": [{"primitives": [{"attributes": attrs, "indices": 3, "material": 0}]}],
           "materials": [mat],
           "textures": [{"source": i, "sampler": 0} for i in range(len(images))],
           "samplers": [{"magFilter": 9729, "minFilter": 9987}],
           "images": [{"uri": im} for im in images], "accessors": acc, "bufferViews": views,
           "buffers": [{"byteLength": len(data),
                        "uri": "data:application/octet-stream;base64," + base64.b64encode(data).decode()}]}
    path.write_text(json.dumps(doc))


def _write_obj(path: Path, v, f, n, uv, texture: str) -> None:
    """The sphere as OBJ + MTL (``map_Kd``; OBJ's ``vt`` have their origin at the image's bottom left)."""
    lines = ["mtllib sphere.mtl", "usemtl body"]
    lines += [f"v {a:.7g} {b:.7g} {c:.7g}" for a, b, c in v]
    lines += [f"vn {a:.7g} {b:.7g} {c:.7g}" for a, b, c in n]
    lines += [f"vt {a:.7g} {1.0 - b:.7g}" for a, b in uv]
    lines += ["f " + " ".join(f"{i + 1}/{i + 1}/{i + 1}" for i in tri) for tri in f]
    path.write_text("\n".join(lines) + "\n")
    path.with_name("sphere.mtl").write_text(f"newmtl body\nKd 1 1 1\nKs 0 0 0\nmap_Kd {texture}\n")


def write_scene(folder: Path, size=(160, 120), spp: int = 256, floor: bool = True, textured: bool = True,
                rings: int = 48, texture_size: int = 512, bsdf=None, name: str | None = None,
                emitters: dict | None = None) -> Path:
    """The textured scene as files in ``folder``: ``scene.xml`` (or ``sphere.xml`` without the floor), the PLY,
    ``body.png``, ``sky.exr``, ``sphere.gltf``, ``sphere.obj`` + ``sphere.mtl``. Returns the XML's path.
    ``textured=False``: the same scene with each texture replaced by its mean colour (the render-time baseline).
    ``bsdf``: a function of the body's colour (the bitmap, or its mean as an ``rgb``) to the sphere's BSDF dict
    (default: ``diffuse``); ``name`` the XML's file name; ``emitters`` replaces the sky map (name → emitter)."""
    folder.mkdir(parents=True, exist_ok=True)
    v, f, n, uv = uv_sphere(rings, 2 * rings)
    _write_ply_uv(folder / "sphere.ply", v, f, n, uv)
    write_png_u8(folder / "body.png", feature_texture(texture_size))
    if not (folder / "sky.exr").exists():
        write_image(folder / "sky.exr", _latlong(envmap.load("builtin:sky"), 512))
    write_gltf(folder / "sphere.gltf", v, f, n, uv, "body.png")
    _write_obj(folder / "sphere.obj", v, f, n, uv, "body.png")
    if textured:
        body = {"type": "bitmap", "filename": "body.png"}
        checks = {"type": "checkerboard", "color0": {"type": "rgb", "value": [0.7, 0.7, 0.7]},
                  "color1": {"type": "rgb", "value": [0.25, 0.25, 0.3]}, "to_uv": {"scale": (4.0, 4.0, 1.0)}}
    else:
        from ..texture import Texture

        mean = Texture(feature_texture(texture_size), srgb=True).mean()
        body = {"type": "rgb", "value": [float(x) for x in mean]}
        checks = {"type": "rgb", "value": [0.475, 0.475, 0.5]}
    scene = {"type": "scene", "integrator": {"type": "direct"},
             "sensor": {"type": "perspective", "fov": CAMERA["fov"], "fov_axis": "x",
                        "to_world": {"look_at": (CAMERA["origin"], CAMERA["target"], (0, 1, 0))},
                        "film": {"type": "hdrfilm", "width": size[0], "height": size[1], "pixel_format": "rgb",
                                 "rfilter": {"type": "box"}},
                        "sampler": {"type": "independent", "sample_count": spp}},
             **(emitters if emitters is not None else {"env": {"type": "envmap", "filename": "sky.exr"}}),
             "sphere": {"type": "ply", "filename": "sphere.ply",
                        "bsdf": ({"type": "diffuse", "reflectance": body} if bsdf is None else bsdf(body))}}
    if floor:
        scene["floor"] = {"type": "rectangle", "to_world": {"scale": 2.5, "rotate": ("x", -90.0)},
                          "bsdf": {"type": "diffuse", "reflectance": checks}}
    name = name or ("scene" if floor else "sphere") + ("" if textured else "_flat") + ".xml"
    return mitsuba_xml.write_xml(folder / name, scene)


def _masks(backend_scene, cam) -> tuple[np.ndarray, np.ndarray]:
    """Pixels whose centre sees the sphere (object 0) / the floor (object 1), eroded by one pixel."""
    d = cam.rays().reshape(-1, 3)
    hits = backend_scene.backend.intersect(np.broadcast_to(cam.origin, d.shape), d)
    fs = [o.meta["face_range"] for o in backend_scene.objects]
    out = []
    for a, b in fs:
        m = ((hits.tri >= a) & (hits.tri < b)).reshape(cam.height, cam.width)
        e = m.copy()
        for sh in ((0, 1), (0, -1), (1, 0), (-1, 0)):
            e &= np.roll(m, sh, axis=(0, 1))
        out.append(e)
    return out[0], out[1] if len(out) > 1 else np.zeros_like(out[0])


def _rel_l2(a, b, mask) -> float:
    return _rel(a, b, mask)[0]


def _dark_error(img, ref, mask) -> float:
    """RMS error over the pixels the reference shows darker than a quarter of the object's mean luminance,
    divided by the object's RMS radiance (relative L2 over near-black pixels alone is ill-posed)."""
    lum = ref @ np.array([0.2126, 0.7152, 0.0722])
    dark = mask & (lum < 0.25 * lum[mask].mean())
    if not dark.any():
        return float("nan")
    err = np.sqrt(np.mean(((img - ref)[dark].astype(np.float64)) ** 2))
    return float(err / np.sqrt(np.mean(ref[mask].astype(np.float64) ** 2)))


#: Frame pairs (textured, untextured) behind the time ratios of the full run.
PAIRS = 16


def camera(size: tuple[int, int]) -> render.Camera:
    """The scene's camera (:data:`CAMERA`) at ``size``."""
    return render.Camera.look_at(CAMERA["origin"], CAMERA["target"], (0, 1, 0), CAMERA["fov"], size)


def suite_settings(quick: bool) -> tuple[tuple[int, int], int, int, dict]:
    """``(image size, Mitsuba's samples per pixel, the sphere's rings, precompute overrides)`` of the suites on
    this scene (textures, materials, relief): --quick smaller everywhere, its floor refined to 5,000 vertices."""
    if quick:
        return (96, 72), 256, 24, {"max_vertices": 5000}
    return (200, 150), 1024, 48, {}


#: The per-pixel reference's light rays a pixel in --quick runs of the suites on this scene (textures, materials,
#: relief): a quarter of :data:`allfreq.render.PIXEL_LIGHT_RAYS`, twice its noise, for a quarter of its time.
QUICK_REFERENCE_RAYS = 512


def reference_rays(quick: bool) -> int:
    """The per-pixel reference's light rays a pixel in these suites (the render's default in a full run)."""
    return QUICK_REFERENCE_RAYS if quick else render.PIXEL_LIGHT_RAYS


def _precompute(src, out: Path, **kw):
    from ..precompute import Settings, precompute

    return relight.load(precompute(src, out, Settings(**kw), quiet=True).path)


def xml_case(folder: Path, name: str, bsdf, settings: tuple, ours: bool = True, textured: bool = True,
             emitters: dict | None = None, **cfg):
    """One case of the suites on this scene (materials, relief): the scene written with the sphere's ``bsdf``
    (``name.xml`` in ``folder``), Mitsuba's render of it and, with ``ours``, allfreq's (precomputed with the
    suite's budget and ``cfg``, relit by the scene's own light, rendered without a background).
    ``settings``: :func:`suite_settings`. Returns ``(scene, image, Mitsuba's image, sphere mask, light)``
    (``None`` but Mitsuba's image without ``ours``)."""
    from ..scene import SceneEnvironment

    size, spp, rings, budget = settings
    xml = write_scene(folder, size, spp, rings=rings, textured=textured, bsdf=bsdf, name=f"{name}.xml",
                      emitters=emitters)
    want = mitsuba_xml.render(xml)
    if not ours:
        return None, None, want, None, None
    p = _precompute(xml, folder / f"{name}.prt", **budget, **cfg)
    light = relight.Lighting(SceneEnvironment.from_dict(p.prt.attrs["scene"]["environment"]).load(), 200)
    cam = camera(size)
    img = render.render_prt(p, cam, p.relight(light), light, background=False)
    return p, img, want, _masks(p, cam)[0], light


def run(quick: bool = False, image_dir: Path | None = None) -> list[dict]:
    mi = load_mitsuba()
    if mi is None:
        return [{"benchmark": "textured scenes vs Mitsuba", "note": "skipped: mitsuba (llvm_ad_rgb) is not available"}]
    size, spp, rings, budget = suite_settings(quick)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        xml = write_scene(tmp, size, spp, rings=rings)
        alone = write_scene(tmp, size, spp, floor=False, rings=rings)
        flat = write_scene(tmp, size, spp, textured=False, rings=rings)
        cam = camera(size)
        light = relight.Lighting(tmp / "sky.exr", 200)
        img_mi = mitsuba_xml.render(xml)
        img_alone = mitsuba_xml.render(alone)
        # the defaults, but for --quick a smaller budget for the refined floor (the default adds 20,000 vertices)
        prt = _precompute(xml, tmp / "scene.prt", **budget)  # bounces from the XML's integrator: direct
        obj_mask, floor_mask = _masks(prt, cam)
        img = render.render_prt(prt, cam, prt.relight(light), light, background=False)
        row = {"benchmark": "textured scenes vs Mitsuba", "path": "Mitsuba XML (bitmap + checkerboard)",
               "size": f"{size[0]}x{size[1]}", "mitsuba_spp": spp, "bounces": int(prt.prt.settings["bounces"]),
               "object_rel_l2": round(_rel_l2(img, img_mi, obj_mask), 4),
               "dark_feature_error": round(_dark_error(img, img_mi, obj_mask), 4),
               "floor_rel_l2": round(_rel_l2(img, img_mi, floor_mask), 4)}
        # the same scene untextured (mean colours): the cost of the textures in render and relight
        prt_flat = _precompute(flat, tmp / "flat.prt", **budget)
        render.render_prt(prt_flat, cam, prt_flat.relight(light), light, background=False)  # both warm
        # pairs of frames, in alternating order, and the median of their ratios: on a shared machine the minimum
        # of a few frames each drifted between 1.08× and 1.21× for the same code (2026-12-19)
        pairs = {"render": [], "relight": []}
        for i in range(3 if quick else PAIRS):
            times = {}
            for tag, p in ((("flat", prt_flat), ("tex", prt)) if i % 2 else (("tex", prt), ("flat", prt_flat))):
                t0 = time.perf_counter()
                tr = p.relight(light)
                times[tag + "_relight"] = time.perf_counter() - t0
                t0 = time.perf_counter()
                render.render_prt(p, cam, tr, light, background=False)
                times[tag] = time.perf_counter() - t0
            pairs["render"].append(times["tex"] / times["flat"])
            pairs["relight"].append(times["tex_relight"] / times["flat_relight"])
        row["render_time_textured_over_untextured"] = round(float(np.median(pairs["render"])), 3)
        row["relight_time_textured_over_untextured"] = round(float(np.median(pairs["relight"])), 3)
        rows.append(row)
        if image_dir is not None:
            image_dir.mkdir(parents=True, exist_ok=True)
            write_image(image_dir / "textured_xml.png", np.concatenate([img_mi, img], axis=1), 0.0)
            row["image"], row["panels"] = "textured_xml.png", "Mitsuba 3 direct | allfreq render"
        for label, src in (("glTF 2.0 (pbr, metallic 0, roughness 1)", tmp / "sphere.gltf"),
                           ("OBJ + MTL (map_Kd)", tmp / "sphere.obj")):
            p = _precompute(src, tmp / (src.stem + src.suffix[1:] + ".prt"), bounces=0, **budget)
            m, _ = _masks(p, cam)
            im = render.render_prt(p, cam, p.relight(light), light, background=False)
            r = {"benchmark": "textured scenes vs Mitsuba", "path": label, "size": f"{size[0]}x{size[1]}",
                 "mitsuba_spp": spp, "bounces": 0, "object_rel_l2": round(_rel_l2(im, img_alone, m), 4),
                 "dark_feature_error": round(_dark_error(im, img_alone, m), 4)}
            if src.suffix == ".gltf":
                # the brute force at each pixel's own colour (--quick: a 6×32×32 light cube, a quarter of the work)
                ref = render.reference(p, cam, light, cube=32 if quick else 64, per_pixel=True, background=False,
                                       quiet=True, bounces=0, light_rays=reference_rays(quick))
                r["render_vs_own_reference"] = round(_rel_l2(im, ref, m), 4)
                r["reference_vs_mitsuba"] = round(_rel_l2(ref, img_alone, m), 4)
                rows.append(r)
                continue
            rows.append(r)
    return rows
