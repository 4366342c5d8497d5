"""Normal and bump maps against Mitsuba 3 (issue 40): the textured sphere of :mod:`allfreq.bench.textured` on its
floor under the sky map with its sun, the sphere's BSDF wrapped in Mitsuba's ``normalmap`` (a map of rounded bumps
made here from a height field, :func:`allfreq.normalmap.normal_map_from_height`) or ``bumpmap`` (the height
itself), against Mitsuba 3 ``direct`` of the same XML file, and against allfreq's own ``reference --per-pixel``
(exact at every pixel: what is left is the tail's approximation, :mod:`allfreq.normalmap`).

Rows (object pixels: the sphere's, eroded by one pixel):

- ``normalmap`` around the textured ``diffuse``; ``normalmap`` around ``roughconductor`` GGX α 0.3; ``bumpmap``
  around the textured ``diffuse``; each with Mitsuba's render of the unwrapped BSDF against the wrapped one (how
  much the map changes the picture);
- the costs, on the same mesh and settings: the render time, the light change and the transport's bytes per
  vertex with the normal map over without (the median of back-to-back pairs);
- a gold ``roughconductor`` with a textured ``alpha`` (:data:`ALPHA_STRIPES`), against Mitsuba and the reference;
- the sphere as a glTF asset with all four maps (base colour, normal, metallic-roughness: metal stripes and a
  roughness ramp, occlusion) under the same sky, ``render`` against its own ``reference --per-pixel``.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from .. import render
from ..images import write_image, write_png_u8
from ..normalmap import normal_map_from_height
from . import textured
from .materials import _bytes_per_vertex, _relight_ratio
from .mitsuba_check import load_mitsuba

__all__ = ["run", "NORMAL_SCALE", "BUMP_SCALE", "write_asset_maps", "ALPHA_STRIPES", "write_alpha_stripes"]

BENCH = "normal and bump maps vs Mitsuba"
#: The normal map's height scale (over the texture coordinates): bumps tilted up to about 20°.
NORMAL_SCALE = 0.015
#: The bump map's ``scale`` (Mitsuba's: the height per unit of (u, v), here over the sphere's dp/du of 2π r).
BUMP_SCALE = 0.1
#: Pairs of renders (with the map, without) behind the render-time ratio.
PAIRS = 7


def _wrap(kind: str, inner):
    def bsdf(body):
        nested = inner(body)
        if kind == "normalmap":
            return {"type": "normalmap", "normalmap": {"type": "bitmap", "filename": "bumps.png", "raw": True},
                    "bsdf": nested}
        return {"type": "bumpmap", "scale": BUMP_SCALE,
                "height": {"type": "bitmap", "filename": "height.png", "raw": True}, "bsdf": nested}
    return bsdf


def _diffuse(body):
    return {"type": "diffuse", "reflectance": body}


def _conductor(_body):
    return {"type": "roughconductor", "distribution": "ggx", "alpha": 0.3}


#: The glTF asset's roughness ramp (its metallic-roughness map's green channel, over v): glTF roughness 0.3–0.9
#: (GGX α 0.09–0.81). Below about 0.3 the tail's roughness levels leave the near-mirror's sharp reflections out
#: (no window with a per-pixel roughness: docs/textures.md).
ROUGHNESS_RAMP = (0.3, 0.9)


#: The textured alpha's stripes (8 across u, these three values in turn): GGX α from a near-mirror to rough.
ALPHA_STRIPES = (0.15, 0.375, 0.6)


def write_alpha_stripes(path: Path, size: int = 128) -> None:
    """A linear (``raw``) 8-bit map of :data:`ALPHA_STRIPES` in vertical stripes, for a textured ``alpha``."""
    x = (np.arange(size) + 0.5) / size
    a = np.asarray(ALPHA_STRIPES)[(x * 8).astype(int) % len(ALPHA_STRIPES)]
    write_png_u8(path, np.repeat(np.tile(np.round(255 * a).astype(np.uint8), (size, 1))[..., None], 3, axis=2))


def _alpha_conductor(_body):
    return {"type": "roughconductor", "distribution": "ggx", "material": "Au",
            "alpha": {"type": "bitmap", "filename": "alpha.png", "raw": True}}


def write_asset_maps(folder: Path, size: int = 256) -> dict:
    """The glTF asset's maps as PNGs in ``folder``, for :func:`allfreq.bench.textured.write_gltf`: a normal map of
    rounded bumps, a metallic-roughness map (metal on every other of 8 vertical stripes, :data:`ROUGHNESS_RAMP`
    down the image) and an occlusion map (0.4 in the bumps' hollows to 1 on their tops, ``strength`` 0.8)."""
    y, x = (np.mgrid[0:size, 0:size] + 0.5) / size
    mr = np.zeros((size, size, 3), np.uint8)
    mr[..., 2] = np.where((x * 8).astype(int) % 2 == 0, 255, 0)
    lo, hi = ROUGHNESS_RAMP
    mr[..., 1] = np.round(255 * (lo + (hi - lo) * y)).astype(np.uint8)
    write_png_u8(folder / "asset_normal.png", normal_map_from_height(textured.bumps_height(size, 8), NORMAL_SCALE))
    write_png_u8(folder / "asset_mr.png", mr)
    occ = np.round(255 * (0.4 + 0.6 * textured.bumps_height(size, 8))).astype(np.uint8)
    write_png_u8(folder / "asset_occlusion.png", np.repeat(occ[..., None], 3, axis=2))
    return {"normalTexture": ("asset_normal.png", {}), "metallicRoughnessTexture": ("asset_mr.png", {}),
            "occlusionTexture": ("asset_occlusion.png", {"strength": 0.8})}


def _render_ratio(a, b, cam, light) -> float:
    """The median over :data:`PAIRS` back-to-back pairs of ``a``'s render time over ``b``'s (relit once each)."""
    ta, tb = a.relight(light), b.relight(light)
    render.render_prt(a, cam, ta, light, background=False)
    render.render_prt(b, cam, tb, light, background=False)
    ratios = []
    for i in range(PAIRS):
        times = {}
        for tag, p, t in ((("b", b, tb), ("a", a, ta)) if i % 2 else (("a", a, ta), ("b", b, tb))):
            t0 = time.perf_counter()
            render.render_prt(p, cam, t, light, background=False)
            times[tag] = time.perf_counter() - t0
        ratios.append(times["a"] / times["b"])
    return round(float(np.median(ratios)), 3)


def run(quick: bool = False, image_dir: Path | None = None) -> list[dict]:
    mi = load_mitsuba()
    if mi is None:
        return [{"benchmark": BENCH, "note": "skipped: mitsuba (llvm_ad_rgb) is not available"}]
    size, spp, rings, budget = textured.suite_settings(quick)
    rows: list[dict] = []
    pictures = []
    cam = textured.camera(size)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        height = textured.bumps_height(256 if quick else 512, 8)
        write_png_u8(tmp / "bumps.png", normal_map_from_height(height, NORMAL_SCALE))
        write_png_u8(tmp / "height.png", np.repeat(np.round(255 * height).astype(np.uint8)[..., None], 3, axis=2))

        def case(name, bsdf, ours=True):  # without ours: Mitsuba's picture alone (an unmapped twin)
            return textured.xml_case(tmp, name, bsdf, (size, spp, rings, budget), ours=ours)

        cases = [("normalmap", "diffuse", _diffuse, "normalmap around the textured diffuse"),
                 ("normalmap", "conductor", _conductor, "normalmap around roughconductor GGX α 0.3")]
        if not quick:
            cases.append(("bumpmap", "diffuse", _diffuse, "bumpmap around the textured diffuse"))
        plain = {}
        for kind, inner_name, inner, label in cases:
            name = f"{kind}_{inner_name}"
            p, img, want, mask, light = case(name, _wrap(kind, inner))
            if inner_name not in plain:  # ours too where the cost rows need it
                plain[inner_name] = case(f"plain_{inner_name}", inner, ours=inner_name == "diffuse")
            p0, img0, want0, mask0, _ = plain[inner_name]
            row = {"benchmark": BENCH, "case": label, "size": f"{size[0]}x{size[1]}", "mitsuba_spp": spp,
                   "object_rel_l2": round(textured._rel_l2(img, want, mask), 4),
                   "mitsuba_unmapped_vs_mapped": round(textured._rel_l2(want0, want, mask), 4)}
            ref = None
            if not (quick and inner_name == "conductor"):  # --quick: the diffuse case's reference only
                ref = render.reference(p, cam, light, cube=32 if quick else 64, per_pixel=True, background=False,
                                       quiet=True, bounces=0, light_rays=textured.reference_rays(quick))
                row["reference_vs_mitsuba"] = round(textured._rel_l2(ref, want, mask), 4)
                row["render_vs_own_reference"] = round(textured._rel_l2(img, ref, mask), 4)
            if kind == "normalmap" and inner_name == "diffuse":
                row["render_time_mapped_over_plain"] = _render_ratio(p, p0, cam, light)
                row["light_change_mapped_over_plain"] = _relight_ratio(p, p0, light)
                row["bytes_per_vertex_mapped_over_plain"] = round(_bytes_per_vertex(p) / _bytes_per_vertex(p0), 3)
            rows.append(row)
            pictures.append((name, want, img, img if ref is None else ref))
        # Mitsuba's textured alpha (the per-pixel terms exact, the tail's roughness levels)
        write_alpha_stripes(tmp / "alpha.png")
        p, img, want, mask, light = case("alpha_conductor", _alpha_conductor)
        ref = render.reference(p, cam, light, cube=32 if quick else 64, per_pixel=True, background=False,
                               quiet=True, bounces=0, light_rays=textured.reference_rays(quick))
        rows.append({"benchmark": BENCH, "case": "roughconductor (gold) with a textured alpha",
                     "size": f"{size[0]}x{size[1]}", "mitsuba_spp": spp,
                     "object_rel_l2": round(textured._rel_l2(img, want, mask), 4),
                     "reference_vs_mitsuba": round(textured._rel_l2(ref, want, mask), 4),
                     "render_vs_own_reference": round(textured._rel_l2(img, ref, mask), 4)})
        pictures.append(("alpha_conductor", want, img, ref))
        # the glTF asset with all its maps against its own exact reference (no Mitsuba: glTF is not its format)
        v, f, n, uv = textured.uv_sphere(rings, 2 * rings)
        textured.write_gltf(tmp / "asset.gltf", v, f, n, uv, "body.png", write_asset_maps(tmp, 256 if quick else 512))
        p = textured._precompute(tmp / "asset.gltf", tmp / "asset.prt", bounces=0, **budget)
        m, _ = textured._masks(p, cam)
        img = render.render_prt(p, cam, p.relight(light), light, background=False)
        ref = render.reference(p, cam, light, cube=32 if quick else 64, per_pixel=True, background=False,
                               quiet=True, bounces=0, light_rays=textured.reference_rays(quick))
        rows.append({"benchmark": BENCH, "case": "glTF asset: base colour, normal, metallic-roughness and occlusion "
                     "maps", "size": f"{size[0]}x{size[1]}", "render_vs_own_reference": round(
                         textured._rel_l2(img, ref, m), 4)})
        pictures.append(("gltf_asset", ref, img, ref))
    if image_dir is not None and pictures:
        image_dir.mkdir(parents=True, exist_ok=True)
        write_image(image_dir / "relief.png", np.concatenate(
            [np.concatenate([w, i, r], axis=1) for _, w, i, r in pictures], axis=0), 0.0)
        rows[0]["image"] = "relief.png"
        rows[0]["panels"] = ("Mitsuba 3 direct | allfreq render | allfreq reference --per-pixel, one row a case "
                             "(the glTF asset's first panel its reference): "
                             + ", ".join(n for n, _, _, _ in pictures))
    return rows
