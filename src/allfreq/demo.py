"""``allfreq demo``: the main job on built-in data, written as a contact sheet (``index.html``).

Each stage writes its pictures into the output folder and adds a row to the summary table. The stages are
the most complete pipeline the package offers at this version.
"""

from __future__ import annotations

import html
import time
from pathlib import Path

from . import envmap, factor, plots
from ._fileutil import atomic_path
from .errors import AllfreqError

__all__ = ["run"]

ENVIRONMENTS = ("builtin:studio", "builtin:sky")
#: The glossy material of the demo object.
MATERIAL = "plastic:alpha=0.3,diffuse_reflectance=[0.55,0.22,0.08]"
TERMS = 4
SCENE = "builtin:demo"


def cached_precompute(out: Path, quiet: bool):
    """The demo scene's .prt in ``out``, reused when its scene hash and settings match (so a rerun is fast)."""
    from dataclasses import asdict

    from .precompute import Settings, precompute
    from .prt import read_prt
    from .scene import load_scene

    path = out / "demo.prt"
    sc = load_scene(SCENE)
    cfg = Settings(terms=TERMS)
    if path.exists():
        try:
            prt = read_prt(path)
            same = prt.attrs["scene"]["hash"] == sc.content_hash() and all(
                prt.settings.get(k) == v for k, v in asdict(cfg).items() if k not in ("chunk", "memory_mb"))
            if same:
                return prt, True
        except AllfreqError:
            pass  # damaged or stale: compute it again
    return precompute(sc, path, cfg, quiet=quiet), False


def _contact_sheet(out: Path, rows: list[dict[str, str]], images: list[tuple[str, str]]) -> Path:
    head = "".join(f"<th>{html.escape(k)}</th>" for k in rows[0]) if rows else ""
    body = "".join("<tr>" + "".join(f"<td>{html.escape(v)}</td>" for v in r.values()) + "</tr>" for r in rows)
    figs = "".join(
        f'<figure><img src="{html.escape(src)}" alt="{html.escape(cap)}"><figcaption>{html.escape(cap)}'
        "</figcaption></figure>" for src, cap in images
    )
    page = f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>allfreq demo</title>
<style>body{{font-family:system-ui,sans-serif;margin:2em;background:#111;color:#ddd}}
table{{border-collapse:collapse}}td,th{{border:1px solid #444;padding:4px 10px;text-align:left}}
figure{{display:inline-block;margin:1em}}img{{max-width:100%;background:#000}}</style></head>
<body><h1>allfreq demo</h1><table><tr>{head}</tr>{body}</table>{figs}</body></html>
"""
    path = out / "index.html"
    with atomic_path(path) as tmp:
        tmp.write_text(page, encoding="utf-8")
    return path


def run(out: Path, quiet: bool = False) -> int:
    """Run the demo into folder ``out``; returns the exit code."""
    out.mkdir(parents=True, exist_ok=True)
    rows: list[dict[str, str]] = []
    images: list[tuple[str, str]] = []
    for spec in ENVIRONMENTS:
        name = spec.split(":", 1)[1]
        t0 = time.perf_counter()
        env = envmap.load(spec)
        envmap.save(env, out / f"{name}_cross.exr", layout="cross", size=32)
        res = plots.envmap_preview(env, out / f"{name}_preview.png", n=32, terms=200)
        dt = time.perf_counter() - t0
        images.append((f"{name}_preview.png", f"{spec}: 6×32×32 cube and its 200-term Haar approximation"))
        rows.append({"stage": f"environment {spec}", "output": f"{name}_cross.exr, {name}_preview.png",
                     "result": f"200 terms: relative L2 {100 * res['relative_l2']:.2f}%", "time": f"{dt:.2f} s"})
    t0 = time.perf_counter()
    fac = factor.factorize(MATERIAL, terms=TERMS)
    plots.factor_plot(fac, out / "material_factors.png", title=MATERIAL)
    err = factor.relative_error_mc(fac, samples=100_000)
    images.append(("material_factors.png", f"{MATERIAL}: its {TERMS} light maps, view maps and lobe slices"))
    rows.append({"stage": f"BRDF factorization K={TERMS}", "output": "material_factors.png",
                 "result": f"relative L2 {100 * fac.matrix_error():.1f}% (continuous {100 * err:.1f}%)",
                 "time": f"{time.perf_counter() - t0:.2f} s"})
    t0 = time.perf_counter()
    prt, cached = cached_precompute(out, quiet)
    st = prt.stats
    rows.append({"stage": "precompute " + SCENE + (" (cached)" if cached else ""), "output": "demo.prt",
                 "result": f"{prt.vertices.shape[0]} vertices, {st['rays']:,} rays, {st['rays_per_s'] / 1e6:.2f} "
                           f"Mrays/s, energy kept {100 * st['energy_kept_mean']:.1f}%",
                 "time": f"{time.perf_counter() - t0:.2f} s" + ("" if cached else f" ({st['time_s']:.1f} s compute)")})
    sheet = _contact_sheet(out, rows, images)
    if not quiet:
        widths = [max(len(k), *(len(r[k]) for r in rows)) for k in rows[0]]
        line = "  ".join(k.ljust(w) for k, w in zip(rows[0], widths, strict=True))
        print(line)
        print("-" * len(line))
        for r in rows:
            print("  ".join(v.ljust(w) for v, w in zip(r.values(), widths, strict=True)))
        print(f"\ncontact sheet: {sheet}")
    return 0
