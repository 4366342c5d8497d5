"""Mitsuba's materials as Mitsuba defines them (issue 39): the textured sphere of :mod:`allfreq.bench.textured`
with Mitsuba's own dielectrics, blends and suns, against Mitsuba 3 ``direct`` of the same XML file.

Rows (object pixels: the sphere's, eroded by one pixel; *dark features*: the RMS error over the pixels the
reference shows darker than a quarter of the object's mean, over the object's RMS radiance; *highlight*: each
channel's mean over the brightest 3% of the reference's object pixels, ours over the reference's):

- ``roughplastic`` GGX α 0.2 with a constant diffuse colour (the texture's mean), then with the texture (the
  default, its colour parts over shared light maps: the bytes and light change over the constant one are measured
  on the same mesh), with ``--textured-tail ratio``, ``nonlinear``, and at α 0.1 (the near-mirror window);
- glTF's pbr at metallic 0, roughness 0.3 with the texture, and at metallic 0.5, roughness 0.4 (the ``c (1 − c)``
  part), each ``render`` against its own ``reference --per-pixel`` (the exact material at every pixel's colour);
- ``blendbsdf`` of a rough conductor and the textured rough plastic with a striped ``weight`` texture, under the
  sky map at 0.3 and a ``directional`` sun;
- an anisotropic gold ``roughconductor`` (GGX α_u 0.1 along the tangent, α_v 0.3): the lobe's orientation in
  Mitsuba's frame (∂p/∂u) and ours (the UVs' u) alike;
- ``principled`` (roughness 0.4, metallic 0.2, a clearcoat) with the texture as its ``base_color``.
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

import numpy as np

from .. import render
from ..images import write_image, write_png_u8
from . import textured
from .mitsuba_check import load_mitsuba

__all__ = ["run", "HIGHLIGHT_SHARE"]

#: The highlight's pixels: this brightest share of the reference's object pixels.
HIGHLIGHT_SHARE = 0.03
#: Pairs of relights (textured, constant colour) behind the light change's ratio.
PAIRS = 9

BENCH = "Mitsuba's materials vs Mitsuba"


def _roughplastic(alpha: float, nonlinear: bool = False):
    return lambda body: {"type": "roughplastic", "distribution": "ggx", "alpha": alpha, "nonlinear": nonlinear,
                         "diffuse_reflectance": body}


def _blend(body):
    return {"type": "blendbsdf", "weight": {"type": "bitmap", "filename": "stripes.png"},
            "bsdf_0": {"type": "roughconductor", "distribution": "ggx", "alpha": 0.3},
            "bsdf_1": _roughplastic(0.3)(body)}


def _principled(body):
    return {"type": "principled", "base_color": body, "roughness": 0.4, "metallic": 0.2, "clearcoat": 0.3,
            "clearcoat_gloss": 0.4}


def _anisotropic(body):
    return {"type": "roughconductor", "distribution": "ggx", "material": "Au", "alpha_u": 0.1, "alpha_v": 0.3}


def _highlight(img: np.ndarray, ref: np.ndarray, mask: np.ndarray) -> list[float]:
    lum = ref @ np.array([0.2126, 0.7152, 0.0722])
    cut = np.quantile(lum[mask], 1.0 - HIGHLIGHT_SHARE)
    top = mask & (lum >= cut)
    return [round(float(x), 3) for x in img[top].mean(axis=0) / np.maximum(ref[top].mean(axis=0), 1e-12)]


def _row(label: str, img, ref, mask, against: str, **extra) -> dict:
    return {"benchmark": BENCH, "material": label, "against": against,
            "object_rel_l2": round(textured._rel_l2(img, ref, mask), 4),
            "dark_feature_error": round(textured._dark_error(img, ref, mask), 4),
            "highlight_over_reference": _highlight(img, ref, mask), **extra}


def _stripes(path: Path) -> None:
    """A blend weight: vertical stripes of 1 and 0 (the conductor's and the plastic's), 8 of each around u."""
    x = np.arange(256)
    w = np.where((x // 16) % 2 == 0, 255, 0).astype(np.uint8)
    write_png_u8(path, np.repeat(np.tile(w, (128, 1))[..., None], 3, axis=2))


def _relight_ratio(a, b, light) -> float:
    """The median over :data:`PAIRS` back-to-back pairs of ``a``'s light change over ``b``'s (both warm)."""
    a.relight(light), b.relight(light)
    ratios = []
    for i in range(PAIRS):
        times = {}
        for tag, p in ((("b", b), ("a", a)) if i % 2 else (("a", a), ("b", b))):
            t0 = time.perf_counter()
            p.relight(light)
            times[tag] = time.perf_counter() - t0
        ratios.append(times["a"] / times["b"])
    return round(float(np.median(ratios)), 3)


def _bytes_per_vertex(p) -> float:
    return sum(o.index.nbytes + o.value.nbytes + (0 if o.visibility is None else o.visibility.nbytes)
               for o in p.objects) / p.prt.vertices.shape[0]


def run(quick: bool = False, image_dir: Path | None = None) -> list[dict]:
    mi = load_mitsuba()
    if mi is None:
        return [{"benchmark": BENCH, "note": "skipped: mitsuba (llvm_ad_rgb) is not available"}]
    size, spp, rings, budget = textured.suite_settings(quick)
    rows: list[dict] = []
    pictures = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        cam = textured.camera(size)

        def xml_case(name, bsdf, tex=True, emitters=None, **cfg):
            p, img, want, mask, light = textured.xml_case(tmp, name, bsdf, (size, spp, rings, budget),
                                                          textured=tex, emitters=emitters, **cfg)
            pictures.append((name, want, img))
            return p, img, want, mask, light

        p_flat, img, want, mask, sky = xml_case("roughplastic_flat", _roughplastic(0.2), tex=False)
        rows.append(_row("roughplastic α 0.2, constant colour (the texture's mean)", img, want, mask,
                         "Mitsuba direct", channel_means_over_mitsuba=[round(float(x), 3) for x in
                                                                       img[mask].mean(0) / want[mask].mean(0)]))
        p_tex, img, want, mask, _ = xml_case("roughplastic_tex", _roughplastic(0.2))
        rows.append(_row("roughplastic α 0.2, textured (colour parts, tail split: the default)", img, want, mask,
                         "Mitsuba direct",
                         bytes_per_vertex_over_constant=round(_bytes_per_vertex(p_tex) / _bytes_per_vertex(p_flat), 3),
                         light_change_over_constant=_relight_ratio(p_tex, p_flat, sky)))
        if not quick:
            _, img, want, mask, _ = xml_case("roughplastic_ratio", _roughplastic(0.2), textured_tail="ratio")
            rows.append(_row("roughplastic α 0.2, textured, --textured-tail ratio", img, want, mask,
                             "Mitsuba direct"))
            _, img, want, mask, _ = xml_case("roughplastic_nonlinear", _roughplastic(0.2, True))
            rows.append(_row("roughplastic α 0.2, textured, nonlinear", img, want, mask, "Mitsuba direct"))
            _, img, want, mask, _ = xml_case("roughplastic_mirror", _roughplastic(0.1))
            rows.append(_row("roughplastic α 0.1, textured (the near-mirror window)", img, want, mask,
                             "Mitsuba direct"))
        # glTF against its own per-pixel reference (the exact BRDF at each pixel's colour)
        gltf_cases = [("pbr metallic 0, roughness 0.3", {"metallicFactor": 0.0, "roughnessFactor": 0.3})]
        if not quick:
            gltf_cases.append(("pbr metallic 0.5, roughness 0.4", {"metallicFactor": 0.5, "roughnessFactor": 0.4}))
        src = tmp / "sphere.gltf"
        for label, factors in gltf_cases:
            doc = json.loads(src.read_text())
            doc["materials"][0]["pbrMetallicRoughness"].update(factors)
            g = tmp / f"g{len(rows)}.gltf"
            g.write_text(json.dumps(doc))
            ref = None
            for tail in ("split",) if quick else ("split", "ratio"):
                p = textured._precompute(g, tmp / f"g{len(rows)}_{tail}.prt", bounces=0, textured_tail=tail,
                                         **budget)
                m, _ = textured._masks(p, cam)
                img = render.render_prt(p, cam, p.relight(sky), sky, background=False)
                if ref is None:
                    ref = render.reference(p, cam, sky, cube=32 if quick else 64, per_pixel=True, background=False,
                                           quiet=True, bounces=0, light_rays=textured.reference_rays(quick))
                rows.append(_row(f"glTF {label}, textured" + (", --textured-tail ratio" if tail == "ratio" else ""),
                                 img, ref, m, "its own reference --per-pixel"))
        _stripes(tmp / "stripes.png")
        sun = {"type": "directional", "direction": [-0.5, -0.8, -0.4], "irradiance": {"type": "rgb",
                                                                                      "value": [3.0, 2.8, 2.4]}}
        emitters = {"env": {"type": "envmap", "filename": "sky.exr", "scale": 0.3}, "sun": sun}
        _, img, want, mask, _ = xml_case("blend_sun", _blend, emitters=emitters)
        rows.append(_row("blendbsdf (textured weight: rough conductor | textured roughplastic) + directional sun",
                         img, want, mask, "Mitsuba direct"))
        if not quick:
            # an anisotropic near-mirror: Mitsuba's shading frame is dp/du's, as ours from the sphere's UVs
            # (docs/conventions.md), so the lobe's orientation is held to Mitsuba's too (α_u, α_v swapped: 84% off)
            _, img, want, mask, _ = xml_case("aniso", _anisotropic, tex=False)
            rows.append(_row("roughconductor GGX α_u 0.1, α_v 0.3 (gold; sharp lights from the model)", img, want,
                             mask, "Mitsuba direct"))
            _, img, want, mask, _ = xml_case("principled", _principled)
            rows.append(_row("principled (roughness 0.4, metallic 0.2, clearcoat 0.3), textured base colour", img,
                             want, mask, "Mitsuba direct"))
    for r in rows:
        r["size"] = f"{size[0]}x{size[1]}"
        r["mitsuba_spp"] = spp
    if image_dir is not None and pictures:
        image_dir.mkdir(parents=True, exist_ok=True)
        write_image(image_dir / "materials.png", np.concatenate(
            [np.concatenate([w, i], axis=1) for _, w, i in pictures], axis=0), 0.0)
        rows[0]["image"] = "materials.png"
        rows[0]["panels"] = "Mitsuba 3 direct | allfreq render, one row a case: " + ", ".join(n for n, _, _ in pictures)
    return rows
