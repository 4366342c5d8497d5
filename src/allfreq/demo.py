"""``allfreq demo``: the main job on built-in data, written as a contact sheet (``index.html``).

With no files at all: the built-in scene (a 36,000-vertex glossy plastic torus knot over a diffuse floor that
catches its sharp shadows) under ``builtin:studio``. The demo precomputes it (cached in the output folder, so
a second run is fast), renders a turntable of the light (MP4) and two views, renders the brute-force reference
of one frame (cached too) and its error heat map, and writes ``index.html`` with the images, timings and
error figures. A summary table is printed at the end.
"""

from __future__ import annotations

import hashlib
import html
import json
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from . import envmap, factor, metrics, plots
from ._fileutil import atomic_path
from .errors import AllfreqError
from .formats import DEMO_MATERIAL
from .images import write_image

__all__ = ["run", "SCENE", "ENV"]

SCENE = "builtin:demo"
ENV = "builtin:studio"
#: The glossy material of the demo object (the same as builtin:demo's knot).
MATERIAL = DEMO_MATERIAL
TERMS = 4
LIGHT_TERMS = 200
#: Views: (name, origin, target, fov).
VIEWS = (("front", (0.0, 2.1, 3.6), (0.0, 0.55, 0.0), 42.0), ("high", (2.6, 3.2, 1.6), (0.0, 0.4, 0.0), 42.0))
#: Image sizes and counts: the full demo, and the quick one the test suite runs (a smaller scene, tiny images).
FULL = dict(scene=SCENE, size=(640, 480), spp=16, frames=36, turntable=(480, 360), fps=12, reference=(320, 240),
            reference_cube=64, refine="auto")
#: The turntable's samples per pixel: every pixel takes them, none refined (36 frames; the views take the default).
TURNTABLE_SPP = 4
# --quick: a smoke test of the stages, the mesh unrefined (refined, its 2,900 vertices are 22,902 and the
# precompute 24 s; tests/test_refine.py tests refinement)
QUICK = dict(scene="builtin:demo?vertices=2000&floor=900", size=(96, 72), spp=1, frames=4, turntable=(64, 48), fps=4,
             reference=(48, 36), reference_cube=16, refine="off")


def _contact_sheet(out: Path, rows: list[dict[str, str]], images: list[tuple[str, str]],
                   videos: list[tuple[str, str]]) -> Path:
    head = "".join(f"<th>{html.escape(k)}</th>" for k in rows[0]) if rows else ""
    body = "".join("<tr>" + "".join(f"<td>{html.escape(v)}</td>" for v in r.values()) + "</tr>" for r in rows)
    figs = "".join(
        f'<figure><img src="{html.escape(src)}" alt="{html.escape(cap)}"><figcaption>{html.escape(cap)}'
        "</figcaption></figure>" for src, cap in images
    )
    vids = "".join(
        f'<figure><video src="{html.escape(src)}" controls loop autoplay muted></video>'
        f"<figcaption>{html.escape(cap)}</figcaption></figure>" for src, cap in videos
    )
    page = f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>allfreq demo</title>
<style>body{{font-family:system-ui,sans-serif;margin:2em;background:#111;color:#ddd}}
table{{border-collapse:collapse}}td,th{{border:1px solid #444;padding:4px 10px;text-align:left}}
figure{{display:inline-block;margin:1em;vertical-align:top}}img,video{{max-width:100%;background:#000}}
figcaption{{max-width:640px}}</style></head>
<body><h1>allfreq demo</h1>
<p>All-frequency relighting of a glossy object (Wang, Tran and Luebke 2004): {html.escape(SCENE)} under
{html.escape(ENV)}, K = {TERMS} non-negative BRDF terms, N = 128 transport and M = {LIGHT_TERMS} light wavelet
coefficients for the smooth part of the map, and its bright sources as sharp lights shaded with the full BRDF;
the knot's near-mirror lobe adds a window about each pixel's mirror direction, sampled per pixel (the default
<code>lobe</code> glossy mode, docs/glossy.md).</p>
<table><tr>{head}</tr>{body}</table>{vids}{figs}</body></html>
"""
    path = out / "index.html"
    with atomic_path(path) as tmp:
        tmp.write_text(page, encoding="utf-8")
    return path


def cached_precompute(out: Path, quiet: bool, scene: str = SCENE, refine: str = "auto"):
    """The demo scene's .prt in ``out``, reused when its scene hash and settings match (so a rerun is fast)."""
    from .formats import load_scene
    from .precompute import Settings, precompute
    from .prt import read_prt

    path = out / "demo.prt"
    sc = load_scene(scene)
    cfg = Settings(terms=TERMS, bounces=1, refine=refine)  # explicit: the cache compares it with the file's
    if path.exists():
        try:
            prt = read_prt(path)
            same = prt.attrs["scene"]["hash"] == sc.content_hash() and all(
                prt.settings.get(k) == v for k, v in asdict(cfg).items() if k not in ("chunk", "memory_mb", "backend"))
            if same:
                return prt, True
        except AllfreqError:
            pass  # damaged or stale: compute it again
    return precompute(sc, path, cfg, quiet=quiet), False


def _cached_reference(out: Path, prt, camera, light, quiet: bool, cube: int = 64) -> tuple[np.ndarray, bool]:
    """The reference frame (the light on a ``6 × cube²`` cube), reused when the scene, camera and light are
    unchanged."""
    from .images import read_image
    from .render import DEFAULT_SPP, reference

    key = hashlib.sha256(json.dumps({
        "scene": prt.attrs["scene"]["hash"], "origin": camera.origin.tolist(), "target": camera.target.tolist(),
        "fov": camera.fov, "size": [camera.width, camera.height], "env": ENV, "cube": cube, "spp": DEFAULT_SPP,
    }).encode()).hexdigest()
    path, keyfile = out / "reference.exr", out / "reference.key"
    if path.exists() and keyfile.exists() and keyfile.read_text() == key:
        return read_image(path), True
    img = reference(prt, camera, light, cube=cube, quiet=quiet)
    write_image(path, img)
    with atomic_path(keyfile) as tmp:
        tmp.write_text(key)
    return img, False


def run(out: Path, quiet: bool = False, quick: bool = False) -> int:
    """Run the demo into folder ``out`` (``quick``: a small scene and tiny images); returns the exit code."""
    from .relight import Lighting, PRTScene
    from .render import Camera, render_prt, write_animation

    cfg = QUICK if quick else FULL
    t_all = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    rows: list[dict[str, str]] = []
    images: list[tuple[str, str]] = []
    videos: list[tuple[str, str]] = []

    def row(stage: str, output: str, result: str, seconds: float) -> None:
        rows.append({"stage": stage, "output": output, "result": result, "time": f"{seconds:.2f} s"})

    # 1. The lighting and the material, as a user would check them first.
    t0 = time.perf_counter()
    env = envmap.load(ENV)
    res = plots.envmap_preview(env, out / "env_preview.png", n=32, terms=LIGHT_TERMS)
    images.append(("env_preview.png", f"{ENV}: 6×32×32 cube and its {LIGHT_TERMS}-term Haar approximation"))
    row(f"environment {ENV}", "env_preview.png", f"{LIGHT_TERMS} terms: relative L2 {100 * res['relative_l2']:.2f}%",
        time.perf_counter() - t0)
    t0 = time.perf_counter()
    fac = factor.factorize(MATERIAL, terms=TERMS, method="nmf")
    plots.factor_plot(fac, out / "material_factors.png", title=MATERIAL)
    images.append(("material_factors.png", f"{MATERIAL}: non-negative light maps, view maps and lobe slices "
                   f"(K = {TERMS}); these terms light the smooth part of the map, the sharp lights use the full "
                   "BRDF, so the highlight the K terms cannot hold survives in the renders"))
    # the K terms hold only the lobe's broad part (the sharp lights shade the rest with the full BRDF), so their
    # own fit error says nothing about the picture: the frame against the reference (below) does
    row(f"material {MATERIAL}", "material_factors.png",
        f"{fac.terms} non-negative terms for the map's smooth part, the full BRDF for the sharp lights",
        time.perf_counter() - t0)

    # 2. Precompute (cached).
    t0 = time.perf_counter()
    prt, cached = cached_precompute(out, quiet, cfg["scene"], cfg["refine"])
    st = prt.stats
    row("precompute " + cfg["scene"] + (" (cached)" if cached else ""), "demo.prt",
        f"{prt.vertices.shape[0]} vertices, {st['rays']:,} rays, {st['rays_per_s'] / 1e6:.2f} Mrays/s, "
        f"energy kept {100 * st['energy_kept_mean']:.1f}%, {prt.path.stat().st_size / 1e6:.0f} MB",
        time.perf_counter() - t0)
    scene = PRTScene(prt)
    base = envmap.load(ENV)
    t0 = time.perf_counter()
    probe = Lighting(env, LIGHT_TERMS)
    probe.use_split(scene.light_split)  # the rule this scene's objects take the lights by
    sharp = probe.sharp()
    row(f"sharp lights ({scene.light_split} rule)", "-",
        f"{sharp.count} directional lights carry {100 * sharp.fraction(env.power()):.0f}% of the map's power",
        time.perf_counter() - t0)

    # 3. Turntable of the light.
    t0 = time.perf_counter()
    cam_t = Camera.look_at(VIEWS[0][1], VIEWS[0][2], fov=VIEWS[0][3], size=cfg["turntable"])
    light_times: list[float] = []

    def frames():
        for ang in np.linspace(0.0, 360.0, cfg["frames"], endpoint=False):
            t1 = time.perf_counter()
            light = Lighting(base, LIGHT_TERMS, envmap.rotation_matrix("y", float(ang)))
            t = scene.relight(light)
            light_times.append(time.perf_counter() - t1)
            yield render_prt(scene, cam_t, t, light, spp=TURNTABLE_SPP)

    write_animation(frames(), out / "turntable.mp4", fps=cfg["fps"])
    videos.append(("turntable.mp4", f"the light turning 360° about +Y ({cfg['frames']} frames)"))
    row("turntable of the light", "turntable.mp4",
        f"{cfg['frames']} frames, light change {1e3 * float(np.median(light_times)):.1f} ms median "
        "(rotate + cube + Haar + top-M + relight)", time.perf_counter() - t0)

    # 4. Two views under the same light (a view change reuses t).
    light = Lighting(base, LIGHT_TERMS)
    t = scene.relight(light)
    for name, origin, target, fov in VIEWS:
        t0 = time.perf_counter()
        cam = Camera.look_at(origin, target, fov=fov, size=cfg["size"])
        img = render_prt(scene, cam, t, light, spp=cfg["spp"])
        write_image(out / f"view_{name}.exr", img)
        write_image(out / f"view_{name}.png", img)
        images.append((f"view_{name}.png", f"view '{name}': PRT render, {cfg['size'][0]}×{cfg['size'][1]}, "
                       f"{cfg['spp']} spp"))
        row(f"view {name}", f"view_{name}.png / .exr", f"relight {1e3 * t.seconds:.1f} ms", time.perf_counter() - t0)

    # 5. Brute-force reference of one frame and the error.
    t0 = time.perf_counter()
    cam_r = Camera.look_at(VIEWS[0][1], VIEWS[0][2], fov=VIEWS[0][3], size=cfg["reference"])
    ref, ref_cached = _cached_reference(out, prt, cam_r, light, quiet, cfg["reference_cube"])
    prt_img = render_prt(scene, cam_r, t, light)
    write_image(out / "reference.png", ref)
    write_image(out / "prt_frame.png", prt_img)
    write_image(out / "prt_frame.exr", prt_img)
    d = cam_r.rays().reshape(-1, 3)
    mask = (scene.backend.intersect(np.broadcast_to(cam_r.origin, d.shape), d).tri >= 0).reshape(ref.shape[:2])
    err = metrics.compare(prt_img, ref, mask)
    metrics.heatmap(prt_img, ref, out / "error_flip.png", mask)
    images += [("prt_frame.png", "PRT render of the reference frame"),
               ("reference.png", f"brute-force reference: full BRDF, 6×{cfg['reference_cube']}² lighting, ray-cast "
                                 "visibility"),
               ("error_flip.png", "HDR-FLIP error of the PRT frame against the reference (object pixels)")]
    row("reference frame" + (" (cached)" if ref_cached else ""), "reference.png, error_flip.png",
        f"relative RMSE {100 * err['relative_rmse']:.1f}%, bias {100 * err['mean_relative_bias']:+.1f}%, "
        f"PSNR {err['psnr_db']:.1f} dB, FLIP {err['flip']:.3f} (object pixels)", time.perf_counter() - t0)
    with atomic_path(out / "summary.json") as tmp:
        tmp.write_text(json.dumps({"rows": rows, "error": err, "total_s": time.perf_counter() - t_all}, indent=2))
    sheet = _contact_sheet(out, rows, images, videos)
    if not quiet:
        widths = [max(len(k), *(len(r[k]) for r in rows)) for k in rows[0]]
        line = "  ".join(k.ljust(w) for k, w in zip(rows[0], widths, strict=True))
        print(line)
        print("-" * len(line))
        for r in rows:
            print("  ".join(v.ljust(w) for v, w in zip(r.values(), widths, strict=True)))
        print(f"\nthe frame against the brute-force reference: relative RMSE {100 * err['relative_rmse']:.1f}%, "
              f"FLIP {err['flip']:.3f}; a light change takes {1e3 * float(np.median(light_times)):.1f} ms "
              f"({1.0 / max(float(np.median(light_times)), 1e-9):.0f} per second)")
        print(f"total {time.perf_counter() - t_all:.1f} s — contact sheet: {sheet}")
    return 0
