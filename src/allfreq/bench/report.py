"""``docs/results.md`` from the benchmark JSON: tables and matplotlib plots (``allfreq bench --report``).

Everything here reads the JSON only (and the pictures the suites wrote beside it), so the page can be made
again from a saved run without measuring anything.
"""

from __future__ import annotations

import json
import math
from collections import defaultdict
from pathlib import Path

from .._fileutil import atomic_path
from ._harness import markdown_table

__all__ = ["write_report", "headline"]

INTRO = {
    "precompute": ("Precomputation (Wang et al. 2006, Table I)",
                   "builtin:torus_knot, 6×32×32, N = 128, supersample 1, Embree. *ratio_to_raw* is rays/s end to "
                   "end over the raw Embree throughput on the same rays, measured right after in the same run "
                   "(target 0.75). *precompute local cluster*: the same run on a local Dask cluster (`--workers 1` "
                   "and `2`, issue 15) against the threaded single process, with the bytes of the pass contexts "
                   "sent to each worker and of the chunks sent back; the last row measures the heavy setting "
                   "(6×64×64, 2 × 2 rays per texel, one bounce) on a smaller knot. *precompute estimate*: a "
                   "10M-vertex scene on 1, 10 and 100 machines like this one, from those per-vertex costs and "
                   "bytes: compute = vertices × measured seconds per vertex / machines; network = vertices × "
                   "(context × (1 + ⌈log₂ machines⌉) + chunks) bytes over 1 Gbit/s links, since each pass's "
                   "context leaves the driver once and Dask's broadcast copies it among the workers in a binary "
                   "tree, and every chunk comes back to the driver. The larger of the two bounds the run."),
    "relight": ("Run time (Wang et al. 2006, Table II)",
                "M = 200 wavelet terms of builtin:studio, column layout. Each time is set against the memory-"
                "bandwidth bound (bytes the kernel must read / streaming-read bandwidth measured in the same run) "
                "and, for the light, against scipy.sparse CSR products on the same data. The *compression* rows: "
                "`--compress cpca` (allfreq.compress) against the rows it came from, in the same run: bytes a "
                "vertex, the error it adds to the object's pixels (relative L2 against the uncompressed render, "
                "four lights) and to t, and the default's light change against the rows' and its bound; on the "
                "smaller knot, the sweep (docs/compression.md)."),
    "viewer": ("Interactive viewer", "`allfreq view` of the demo scene in headless Chromium (SwiftShader: software "
               "WebGL on the same 2 cores as the server). Latency: from sending a light request to its float16 t "
               "being on the GPU."),
    "envmap": ("Light change: rotate + cube + Haar + top-M", "6×32×32, against a naive resampling baseline."),
    "errors": ("Error study", "Relative L2 image error against `allfreq reference` (full BRDF, 6×64×64 lighting, "
               "every texel's visibility), over the pixels that see the objects. One parameter varies at a time "
               "around K = 4, N = 128, 6×32×32, M = 200. The study's scene is the demo's layout at 5,000 knot and "
               "1,600 floor vertices, 200×150 pixels."),
    "sh": ("Spherical harmonics against wavelets (diffuse)",
           "Both on the same visibility rays (6×32×32); the wavelet transport keeps N = 256 per vertex. Error "
           "against the reference as a function of the number of lighting coefficients. Where the wavelet curve "
           "flattens, the lighting is no longer the limit: the N = 256 transport terms and the 6×32×32 cube are. "
           "SH keeps falling slowly, as a smooth basis does with sharp shadows and a sun."),
    "glossy": ("Glossy materials: split, lobe and separable (issues 11 and 29)",
               "The split representation (non-negative K terms under the smooth part of the map, sharp lights "
               "with the tabulated BRDF and the vertices' visibility bits; docs/glossy.md), its `lobe` variant "
               "(near-mirror lobes: the transport holds the BRDF's tail, a window about each pixel's mirror "
               "direction is shaded per pixel) and the separable one of Wang et al. 2004, on a bumpy sphere on "
               "a floor (`blob`) and a torus knot on a floor (`knot`, more self-shadowing), and near-mirror GGX "
               "under a map with a horizon, a window and a sun (`horizon`, issue 29; Mitsuba at 4 × the samples "
               "there). Relative L2 over the object's interior pixels against `allfreq reference --per-pixel "
               "--light-rays 2048` (Monte Carlo over each pixel) and, where installed, Mitsuba 3 `direct`. "
               "*negative_pixels* are counted before the final clamp; *clamped_energy* is the share of the energy "
               "the clamp removed; *render_s* is the frame's time, best of 3 (128 × 128, 16 samples at most); "
               "*render_over_split* (lobe rows with a window) is the lobe frame over the split frame, the median of "
               "7 back-to-back pairs."),
    "mitsuba": ("External cross-check: Mitsuba 3", "Mitsuba 3's `direct` integrator (against allfreq "
                "`--bounces 0`) and `path` with `max_depth` 3 (against `--bounces 1`) on the same meshes, "
                "materials, lat-long EXR and camera; allfreq's reference is Monte Carlo over each pixel (2048 light "
                "rays and 256 bounce rays a pixel, over 16 sub-pixel samples). "
                "Relative L2 and relative mean (bias) over the objects' interior pixels, Mitsuba as the "
                "reference."),
    "textures": ("Textured materials (issue 26)",
                 "A sphere with a 512 × 512 base-colour texture (a bright body, small dark features, a differently "
                 "coloured part) on a checkerboard floor under a sun-and-sky lat-long map, 200 × 150 pixels, the "
                 "defaults everywhere (`precompute` with no flags, `render` at 16 adaptive samples per pixel, M = "
                 "200), against Mitsuba 3 `direct` at 1024 samples per pixel: through the Mitsuba XML (`bitmap` and "
                 "`checkerboard`), glTF 2.0 (its own pbr BRDF at metallic 0, roughness 1, against Mitsuba's "
                 "diffuse) and OBJ + MTL (`map_Kd`) readers. *dark_feature_error*: the RMS error over the "
                 "texture's dark features over the object's RMS radiance. The time ratios are medians over pairs "
                 "of frames of the textured scene and the same scene with its textures' means, in alternating "
                 "order. Textured dielectrics (colour parts) are the materials suite's."),
    "materials": ("Mitsuba's materials as Mitsuba defines them (issue 39)",
                  "The textured sphere of the textures suite (its floor a checkerboard, the sun-and-sky map) with "
                  "Mitsuba's own BSDFs in the XML: `roughplastic` (a constant colour, the texture, `nonlinear`, the "
                  "near-mirror window at α 0.1, and `--textured-tail ratio` beside the default split), `blendbsdf` "
                  "with a striped weight texture under a `directional` sun, `principled`; and glTF's pbr against its "
                  "own `reference --per-pixel`. Defaults everywhere (`render` at 16 adaptive samples per pixel); "
                  "Mitsuba 3 `direct`. *highlight_over_reference*: each channel's mean over the reference's "
                  "brightest 3% of object pixels, ours over the reference's (a white highlight tinted by the "
                  "texture shows here). *bytes_per_vertex_over_constant* and *light_change_over_constant*: the "
                  "textured file against the same scene with the texture's mean (the light change the median of 9 "
                  "back-to-back pairs)."),
    "relief": ("Normal and bump maps, per-pixel roughness and occlusion (issue 40)",
               "The textured sphere of the textures suite on its floor under the sun-and-sky map, its BSDF wrapped "
               "in Mitsuba's `normalmap` (a map of rounded bumps made in code, tilts up to about 20°) or `bumpmap` "
               "(the same height), or a gold `roughconductor` with a textured `alpha` (stripes of α 0.15, 0.375 "
               "and 0.6), against Mitsuba 3 `direct` of the same XML and against allfreq's own "
               "`reference --per-pixel` (the exact model at every pixel: *render_vs_own_reference* is the tail's "
               "approximation alone). *mitsuba_unmapped_vs_mapped*: Mitsuba's render without the map against "
               "with it (what ignoring the map would cost). The cost ratios are medians of back-to-back pairs "
               "of the mapped scene and the same scene without its map, on the same mesh and settings. The glTF "
               "asset (base colour, normal, metallic-roughness and occlusion maps) is held to its own reference."),
    "scale": ("Scale: one mesh from 30k to 2M vertices, and a thousand objects (issue 41)",
              "builtin:torus_knot at each size (and 1,000 spheres of 30 vertices on a grid), "
              "`roughconductor:alpha=0.3`, precomputed with the defaults in a fresh process; `make results` "
              "leaves the 2M mesh to `allfreq bench scale` alone (its precompute is 32 min: docs/scale.md). "
              "*peak_memory_MB*: that process's peak resident set (VmHWM); *peak_estimate_MB*: the estimate "
              "`info` prints (docs/memory.md). *light_ms*: one Environment rotated, best of 7. *render_first_s* / "
              "*render_next_s*: a 640 × 480 `render_prt` at the default camera. *page_upload_MB*: the transport "
              "payloads the page downloads for its own light side; *page_own_light_side*: whether their "
              "coefficients fit 256 layers of 8192² texels (the page's array texture). The ratios are to the "
              "smallest mesh in the same run."),
    "formats": ("Scene formats: a Mitsuba XML scene, rendered by allfreq and by Mitsuba (issue 14)",
                "The command-line path: `allfreq precompute scene.xml` (read through Mitsuba's parser; the floor "
                "is a Mitsuba `rectangle` of 2 triangles that refinement splits) and `allfreq render scene.prt` "
                "with no `--env` and no camera flags (the XML's `envmap`, rotated and scaled, and its "
                "`perspective` sensor with `fov_axis` y), against Mitsuba rendering the same file with the "
                "integrator it names. Relative L2 and mean over the objects' interior pixels. *knot*: the "
                "cross-check's standing torus knot (a PLY); *primitives*: a Mitsuba `sphere` and `cube` on an "
                "8 × 8 floor (hard sun shadows)."),
}


def _plot_errors(rows: list[dict], img: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = []
    combos = sorted({(r["material"], r["env"]) for r in rows})
    styles = {e: s for e, s in zip(sorted({r["env"] for r in rows}), ("-", "--", ":"), strict=False)}
    colours = {m: f"C{i}" for i, m in enumerate(sorted({r["material"] for r in rows}))}
    for sweep, xlabel, log in (("M", "M, wavelet lighting terms", True), ("N", "N, transport terms per vector", True),
                               ("K", "K, BRDF terms", True), ("cube", "cube face resolution", True)):
        sel = [r for r in rows if r["sweep"] == sweep]
        if not sel:
            continue
        fig, ax = plt.subplots(figsize=(5.2, 3.6), dpi=110)
        for m, e in combos:
            pts = sorted((r[sweep], r["rel_l2"]) for r in sel if r["material"] == m and r["env"] == e)
            ax.plot(*zip(*pts, strict=True), styles[e], marker="o", ms=3, color=colours[m],
                    label=f"{m}, {e.split(':')[-1]}")
        if log:
            ax.set_xscale("log", base=2)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("relative L2 error")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        fig.tight_layout()
        name = f"error_vs_{sweep}.png"
        fig.savefig(img / name)
        plt.close(fig)
        out.append(name)
    # error against storage: every (K, N, cube) configuration at M = 200
    fig, ax = plt.subplots(figsize=(5.2, 3.6), dpi=110)
    for m, e in combos:
        pts = sorted({(r["bytes_per_vertex"], r["rel_l2"], r["sweep"]) for r in rows
                      if r["material"] == m and r["env"] == e and r["sweep"] in ("K", "N")})
        for sweep, mk in (("K", "s"), ("N", "o")):
            p = [(b, v) for b, v, s in pts if s == sweep]
            if p:
                ax.plot(*zip(*p, strict=True), styles[e], marker=mk, ms=3, color=colours[m], alpha=0.85,
                        label=f"{m}, {e.split(':')[-1]} ({sweep} varies)")
    ax.set_xscale("log", base=2)
    ax.set_xlabel("transport storage per vertex (bytes)")
    ax.set_ylabel("relative L2 error")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(img / "error_vs_storage.png")
    plt.close(fig)
    out.append("error_vs_storage.png")
    return out


def _plot_compression(rows: list[dict], img: Path) -> list[str]:
    """The compressed transport's error against its bytes (``bench relight``'s compression rows, the swept knot)."""
    sel = [r for r in rows if r.get("benchmark") == "compression"]
    sizes = [r["vertices"] for r in sel if not r["scheme"].endswith("(default)")]
    if not sizes:
        return []
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    nv = max(set(sizes), key=sizes.count)
    fig, ax = plt.subplots(figsize=(5.2, 3.6), dpi=110)
    for kind, mk in (("cpca", "o"), ("rows", "s")):
        pts = sorted((r["bytes_per_vertex"], r["image_error_pct"], r["scheme"]) for r in sel
                     if r["vertices"] == nv and r["scheme"].startswith(kind))
        if pts:
            ax.plot([p[0] for p in pts], [p[1] for p in pts], marker=mk, ls="none",
                    label="clustered PCA" if kind == "cpca" else "rows cut to N coefficients")
            for b, e, name in pts:
                ax.annotate(name.replace(" (default)", "*").split(" ", 1)[1], (b, e), fontsize=6,
                            xytext=(3, 3), textcoords="offset points")
    ax.set_xlabel("transport bytes per vertex (in memory)")
    ax.set_ylabel("error added to the object's pixels (%)")
    ax.set_title(f"{nv:,}-vertex glossy knot, K = 4, one bounce", fontsize=8)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(img / "compression_error_vs_bytes.png")
    plt.close(fig)
    return ["compression_error_vs_bytes.png"]


def _plot_scale(rows: list[dict], img: Path) -> list[str]:
    """``bench scale``: each measure against the vertices, log-log (the knots; the many-objects scene marked)."""
    sel = [r for r in rows if r.get("benchmark") == "scale" and "vertices" in r]
    if not sel:
        return []
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    measures = (("precompute_s", "precompute (s)"), ("peak_memory_MB", "peak memory (MB)"),
                ("prt_bytes_per_vertex", ".prt bytes / vertex"), ("light_ms", "light change (ms)"),
                ("render_next_s", "640 × 480 render_prt (s)"), ("page_upload_MB", "page upload (MB)"))
    fig, axes = plt.subplots(2, 3, figsize=(9.6, 5.6), dpi=100)
    knots = sorted((r for r in sel if r["objects"] == 1), key=lambda r: r["vertices"])
    many = [r for r in sel if r["objects"] > 1]
    for ax, (key, label) in zip(axes.flat, measures, strict=True):
        ax.plot([r["vertices"] for r in knots], [r[key] for r in knots], marker="o", label="one mesh")
        if many:
            ax.plot([r["vertices"] for r in many], [r[key] for r in many], marker="s", ls="none",
                    label="many objects")
        if key == "peak_memory_MB":
            ax.plot([r["vertices"] for r in knots], [r["peak_estimate_MB"] for r in knots], ls="--",
                    label="estimate")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("vertices", fontsize=7)
        ax.set_title(label, fontsize=8)
        ax.tick_params(labelsize=6)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(img / "scale.png")
    plt.close(fig)
    return ["scale.png"]


def _plot_sh(rows: list[dict], img: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.2, 3.6), dpi=110)
    for i, env in enumerate(sorted({r["env"] for r in rows})):
        for method, style in (("spherical harmonics", "-"), ("wavelets (Haar)", "--")):
            pts = sorted((r["coefficients"], r["rel_l2"]) for r in rows if r["env"] == env and r["method"] == method)
            if pts:
                ax.plot(*zip(*pts, strict=True), style, marker="o", ms=3, color=f"C{i}",
                        label=f"{method}, {env.split(':')[-1]}")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("lighting coefficients (SH: order², wavelets: M)")
    ax.set_ylabel("relative L2 error")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(img / "sh_vs_wavelet.png")
    plt.close(fig)
    return ["sh_vs_wavelet.png"]


def _pivot_errors(rows: list[dict]) -> str:
    """One table per sweep: the swept value down, material × environment across."""
    combos = sorted({(r["material"], r["env"].split(":")[-1]) for r in rows})
    parts = []
    for sweep in ("K", "M", "N", "cube"):
        sel = [r for r in rows if r["sweep"] == sweep]
        if not sel:
            continue
        table = defaultdict(dict)
        for r in sel:
            table[r[sweep]][(r["material"], r["env"].split(":")[-1])] = r["rel_l2"]
        head = [sweep] + [f"{m}, {e}" for m, e in combos]
        if sweep in ("K", "N"):
            head.append("bytes/vertex")
        lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for v in sorted(table):
            cells = [str(v)] + [f"{100 * table[v].get(c, math.nan):.1f}%" for c in combos]
            if sweep in ("K", "N"):
                cells.append(str(next(r["bytes_per_vertex"] for r in sel if r[sweep] == v)))
            lines.append("| " + " | ".join(cells) + " |")
        parts.append(f"Varying **{sweep}**:\n\n" + "\n".join(lines))
    return "\n\n".join(parts)


def _by_benchmark(rows: list[dict]) -> str:
    groups = defaultdict(list)
    for r in rows:
        groups[r.get("benchmark", "")].append({k: v for k, v in r.items() if k not in ("image", "panels")})
    return "\n\n".join(markdown_table(g) for g in groups.values())


def headline(doc: dict) -> list[str]:
    """The few numbers the README quotes."""
    res = doc["results"]
    lines = []
    pre = [r for r in res.get("precompute", []) if "ratio_to_raw" in r]
    for backend in sorted({r.get("backend", "embree") for r in pre}):
        big = max((r for r in pre if r.get("backend", "embree") == backend), key=lambda r: (r["vertices"], r["K"]))
        lines.append(f"precompute {big['vertices']:,} vertices, K = {big['K']}, {backend}: {big['wall_s']} s, "
                     f"{big.get('ratio_to_raw_embree', big['ratio_to_raw']):.2f} × raw Embree")
    for r in res.get("precompute", []):
        if r.get("benchmark") == "precompute local cluster" and "ratio_to_threaded" in r:
            lines.append(f"precompute on a local Dask cluster ({r['path']}): {r['ratio_to_threaded']} × the threaded "
                         f"single process on this 2-core machine, {r['context_MB_per_worker']} MB of context per "
                         f"worker, {r['bytes_per_vertex']:.0f} bytes per vertex back")
    est = [r for r in res.get("precompute", []) if r.get("benchmark") == "precompute estimate"]
    for setting in dict.fromkeys(r["setting"] for r in est):
        rows = [r for r in est if r["setting"] == setting]
        lines.append(f"10M vertices ({setting}), estimated: "
                     + ", ".join(f"{r['estimate_h']} h on {r['machines']}" for r in rows))
    rt = [r for r in res.get("relight", []) if r.get("benchmark") == "run time"]
    if rt:
        big = max(rt, key=lambda r: (r["vertices"], r["K"]))
        lines.append(f"run time {big['vertices']:,} vertices, K = {big['K']}: light {big['light_ms']} ms "
                     f"({big['speedup_vs_scipy']}× scipy), view {big['view_ms']} ms")
    err = [r for r in res.get("errors", []) if r["sweep"] == "M" and r["M"] == 200]
    if err:
        lines.append("error at the defaults (K 4, N 128, 32², M 200): "
                     + ", ".join(f"{r['material']}/{r['env'].split(':')[-1]} {100 * r['rel_l2']:.1f}%" for r in err))
    shr = res.get("sh", [])
    for env in sorted({r["env"] for r in shr}):
        w = [r for r in shr if r["env"] == env and r["method"].startswith("wavelet") and r["coefficients"] == 200]
        s = [r for r in shr if r["env"] == env and r["method"].startswith("spherical")]
        if w and s:
            best = min(s, key=lambda r: r["rel_l2"])
            lines.append(f"{env.split(':')[-1]}: wavelets M = 200 {100 * w[0]['rel_l2']:.1f}% vs SH "
                         f"{best['coefficients']} coefficients {100 * best['rel_l2']:.1f}%")
    # lobe (the default) and split: the separable rows stay in the table; where a material has no window the
    # study runs split alone, which is then the default exactly
    windowed = {(r["scene"], r["material"], r["env"]) for r in res.get("glossy", [])
                if r.get("glossy") == "lobe" and "lobe_limit" not in r}
    for r in res.get("glossy", []):
        if r.get("glossy") in ("split", "lobe") and r.get("K") == 4 and "render_vs_mitsuba" in r:
            old_mode = r["glossy"] == "split" and (r["scene"], r["material"], r["env"]) in windowed
            lines.append(f"glossy {r['scene']} {r['material']} / {r['env'].split(':')[-1]}"
                         + (" (`--glossy split`)" if old_mode else "")
                         + (f" (`--lobe-limit {r['lobe_limit']:g}`)" if "lobe_limit" in r else "") + ": "
                         f"render {100 * r['render_vs_mitsuba']:.1f}%, reference "
                         f"{100 * r['reference_vs_mitsuba']:.1f}% from Mitsuba ({r['negative_pixels']} negative "
                         "pixels)")
    for r in res.get("textures", []):
        if "object_rel_l2" in r:
            lines.append(f"textured sphere, {r['path']}: object {100 * r['object_rel_l2']:.1f}% from Mitsuba, "
                         f"dark features {r['dark_feature_error']:.3f}"
                         + (f", floor {100 * r['floor_rel_l2']:.1f}%" if "floor_rel_l2" in r else "")
                         + (f", render {r['render_time_textured_over_untextured']}× the untextured frame"
                            if "render_time_textured_over_untextured" in r else ""))
    for r in res.get("materials", []):
        if "object_rel_l2" in r:
            lines.append(f"{r['material']}: {100 * r['object_rel_l2']:.1f}% from {r['against']}, dark features "
                         f"{r['dark_feature_error']:.3f}, highlight blue {r['highlight_over_reference'][2]:.2f}×")
    for r in res.get("formats", []):
        if "render_vs_mitsuba_rel_l2" in r:
            lines.append(f"Mitsuba XML ({r['scene']}, {r['mitsuba_integrator']}): allfreq reference "
                         f"{100 * r['reference_vs_mitsuba_rel_l2']:.1f}%, render "
                         f"{100 * r['render_vs_mitsuba_rel_l2']:.1f}% from Mitsuba of the same file")
    for r in res.get("mitsuba", []):
        if "reference_vs_mitsuba_rel_l2" in r:
            lines.append(f"Mitsuba 3 {r.get('mitsuba_integrator', 'direct')}, {r['material']}: reference "
                         f"{100 * r['reference_vs_mitsuba_rel_l2']:.1f}% "
                         f"(bias {100 * r['reference_vs_mitsuba_bias']:+.1f}%), render "
                         f"{100 * r['render_vs_mitsuba_rel_l2']:.1f}%")
    return lines


def write_report(doc: dict, out: Path, img_rel: str = "img/results") -> Path:
    """Write the markdown page ``out`` (and its plots under ``out.parent / img_rel``) from a bench JSON ``doc``."""
    out = Path(out)
    img = out.parent / img_rel
    img.mkdir(parents=True, exist_ok=True)
    meta = doc["meta"]
    took = meta.get("seconds", {})
    total = f", {sum(took.values()) / 60:.0f} min in all" if took else ""
    commit = f", commit {meta['commit']}" if meta.get("commit") else ""
    md = ["# Results", "",
          f"Generated in one run of `allfreq bench{' --quick' if meta.get('quick') else ''} --results {out}` "
          f"on {meta['date']} (allfreq {meta['allfreq']}{commit}, Python {meta['python']}, {meta['machine']}, "
          f"{meta.get('cores', '?')} cores{total}). Regenerate the page from the JSON alone with "
          f"`allfreq bench --report {out.with_suffix('.json')}`. Times on this shared 2-core machine drift "
          "by 15–40% between runs: every speed is a ratio to a limit or to a baseline measured in the same run."
          + "".join(f" The `{name}` suite was run again on {r['date']} (commit {r['commit']}, {r['seconds'] / 60:.0f} "
                    "min) after a change to what it measures; its rows here are that run's."
                    for name, r in sorted(meta.get("reruns", {}).items())),
          "", "Headline numbers (today's defaults, `--glossy lobe` among them; the rows marked `--glossy split` are "
          "that mode's, the default before 2026-12-20, where a material has a lobe window):", ""]
    md += [f"- {line}" for line in headline(doc)] + [""]
    res = doc["results"]
    for suite in ("precompute", "relight", "viewer", "envmap", "errors", "sh", "glossy", "mitsuba", "formats",
                  "textures", "materials", "relief", "scale"):
        rows = res.get(suite)
        if not rows:
            continue
        title, text = INTRO[suite]
        if suite in took:
            text += f" ({took[suite] / 60:.1f} min in this run.)"
        md += [f"## {title}", "", text, ""]
        if suite == "errors" and "sweep" in rows[0]:
            md += [_pivot_errors(rows), ""]
            md += [f"![{n}]({img_rel}/{n})" for n in _plot_errors(rows, img)] + [""]
        elif suite == "sh" and "method" in rows[0]:
            md += [_by_benchmark(rows), ""]
            md += [f"![{n}]({img_rel}/{n})" for n in _plot_sh(rows, img)] + [""]
            ng = ("Ng et al. (2003) report 2.2% for 200 wavelet terms where SH needed 20,000 terms to reach 2%. "
                  "On these scenes:")
            md += [ng, ""] + [f"- {line}" for line in headline({"results": {"sh": rows}})] + [""]
        else:
            md += [_by_benchmark(rows), ""]
        if suite == "relight":
            md += [f"![{n}]({img_rel}/{n})" for n in _plot_compression(rows, img)] + [""]
        if suite == "scale":
            md += [f"![{n}]({img_rel}/{n})" for n in _plot_scale(rows, img)] + [""]
        for r in rows:
            if r.get("image"):
                what = " ".join(str(r.get(k, "")) for k in ("env", "material", "scene", "mitsuba_integrator")).strip()
                md += [f"*{r['panels']}* ({what}):", "",
                       f"![{r['image']}]({img_rel}/{r['image']})", ""]
    with atomic_path(out) as tmp:
        tmp.write_text("\n".join(md))
    return out


def load(path: Path) -> dict:
    return json.loads(Path(path).read_text())
