"""Precomputation table (after Wang et al. 2006, Table I): builtin:torus_knot at about 25k and 100k vertices,
K = 1 and 4, 6×32×32, N = 128, S = 1 (quick mode: 2,000 vertices, K = 4), on every ray backend that runs here
(Embree; Mitsuba 3 on LLVM or CUDA where it is installed).

Reports wall time, rays/s end to end, and, measured in the same run, the raw throughput of raw embreex casting
the same rays with nothing else to do (ray generation outside the timed region; issue 13's baseline) and of the
row's own backend, and the file size. The raw runs follow each precompute at once, so all see the same load on
this shared machine. Targets: end to end at least 75% of the row's raw backend; with Mitsuba, 1.6× raw embreex
(issue 13). The ``first run`` rows time a fresh ``allfreq precompute`` process (imports, the backend's start-up,
numba's cache loaded), after ``python -m allfreq._warmup`` compiled the kernels as ``make`` does. The files are
kept in the cache folder for the run-time suite.
"""

from __future__ import annotations

import math
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from .. import factor, transport
from ..formats import load_scene
from ..precompute import Settings, precompute
from ..visibility import RAY_EPSILON, make_backend, resolve
from ._harness import cache_dir

MATERIAL = "plastic:alpha=0.3,diffuse_reflectance=[0.55,0.22,0.08]"
TARGET_RATIO = 0.75
TARGET_WALL_S = 60.0


def raw_throughput(scene, n: int, chunk: int, backend: str = "embree") -> tuple[float, int]:
    """Seconds and ray count for ``backend`` alone on exactly the precompute's rays (same chunks)."""
    backend = make_backend(scene.vertices, scene.faces, backend)
    eps = RAY_EPSILON * scene.diagonal
    sub_d, _ = transport.sub_directions(n, 1)
    total_t, total_rays = 0.0, 0
    for a in range(0, scene.n_vertices, chunk):
        nrm = np.ascontiguousarray(scene.normals[a:a + chunk])
        pos = np.ascontiguousarray(scene.vertices[a:a + chunk])
        counts = transport._count_rays(nrm, sub_d)
        off = np.zeros(counts.size + 1, dtype=np.int64)
        np.cumsum(counts, out=off[1:])
        o = np.empty((int(off[-1]), 3), np.float32)
        d = np.empty((int(off[-1]), 3), np.float32)
        transport._fill_rays(pos, nrm, eps, sub_d, off, o, d)
        t0 = time.perf_counter()
        backend.occluded(o, d)
        total_t += time.perf_counter() - t0
        total_rays += int(off[-1])
    return total_t, total_rays


#: Mesh sizes of the table (Wang et al. 2006, Table I, on this machine) and the quick mode's. The time is linear
#: in the vertex count (0.66–0.76 × raw Embree at all four of 25k–100k in earlier runs, docs/CHANGELOG.md), so
#: the two ends of the range stand for it: 36k and 50k cost 10 of the run's minutes (issue 28: 60 in all).
SIZES = (25_000, 100_000)
QUICK_SIZES = (2_000,)  # a smoke test of the table, the cluster rows and the first run (about a minute)


def prt_path(vertices: int, terms: int) -> Path:
    """Where the table's .prt files are kept (the run-time suite relights the same files)."""
    return cache_dir() / f"knot_{vertices}_k{terms}_split.prt"  # plastic α = 0.3: no lobe window, lobe = split


def backends() -> list[str]:
    """The backends this machine runs: embree, and mitsuba where a variant works."""
    return ["embree"] + (["mitsuba"] if resolve("auto") == "mitsuba" else [])


def first_run(scene_spec: str, out: Path, backend: str) -> float:
    """Wall seconds of a fresh ``allfreq precompute`` process (K = 4, no bounce) on ``scene_spec``."""
    cmd = [sys.executable, "-m", "allfreq", "precompute", scene_spec, "--material", MATERIAL, "--out", str(out),
           "--bounces", "0", "--backend", backend, "--quiet"]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True)
    return time.perf_counter() - t0


def run(quick: bool = False) -> list[dict[str, object]]:
    rows = []
    # --quick: a smoke test of the table's code, the mesh as it is (the full run keeps the default refinement)
    refine = {"refine": "off"} if quick else {}
    # (--quick warms unrefined too: refined, the 500-vertex warm-up knot is 20,496 vertices and 15 s a backend)
    cfg_warm = Settings(cube=32, terms=4, keep=128, supersample=1, bounces=0, **refine)
    with tempfile.TemporaryDirectory() as tmp:  # warm the JIT caches outside the timed regions
        for b in backends():
            precompute(load_scene("builtin:torus_knot?vertices=500", MATERIAL), Path(tmp) / "w.prt",
                       replace(cfg_warm, backend=b), quiet=True)
    for vertices in QUICK_SIZES if quick else SIZES:
        scene = load_scene(f"builtin:torus_knot?vertices={vertices}", MATERIAL)
        for terms in (4,) if quick else (1, 4):
            for b in backends():
                cfg = Settings(cube=32, terms=terms, keep=128, supersample=1, bounces=0, backend=b, **refine)
                out = prt_path(vertices, terms)
                with tempfile.TemporaryDirectory(dir=out.parent) as tmp:
                    factor.clear_cache()  # end to end: the material factored as a user's first run factors it
                    t0 = time.perf_counter()
                    prt = precompute(scene, Path(tmp) / out.name, cfg, quiet=True)
                    wall = time.perf_counter() - t0
                    (Path(tmp) / out.name).replace(out)
                size = out.stat().st_size
                chunk = int(prt.stats["chunk_vertices"])
                raw_t, raw_rays = raw_throughput(scene, 32, chunk)
                own_t, own_rays = (raw_t, raw_rays) if b == "embree" else raw_throughput(scene, 32, chunk, b)
                e2e = prt.stats["rays"] / wall
                rows.append({
                    "benchmark": "precompute", "mesh": "torus_knot", "vertices": scene.n_vertices,
                    "cube": "6×32×32", "K": terms, "N": 128, "backend": prt.stats["backend"], "wall_s": round(wall, 2),
                    "rays": prt.stats["rays"], "Mrays_s_end_to_end": round(e2e / 1e6, 2),
                    "Mrays_s_raw_embree": round(raw_rays / raw_t / 1e6, 2),
                    "Mrays_s_raw_backend": round(own_rays / own_t / 1e6, 2),
                    "ratio_to_raw": round(e2e / (own_rays / own_t), 3), "target_ratio": TARGET_RATIO,
                    "ratio_to_raw_embree": round(e2e / (raw_rays / raw_t), 3), "file_MB": round(size / 1e6, 1),
                })
    rows += cluster_rows(quick)
    # the first run of a fresh process, against raw embreex on the same rays (issue 13)
    vertices = QUICK_SIZES[0] if quick else SIZES[0]
    scene = load_scene(f"builtin:torus_knot?vertices={vertices}", MATERIAL)
    with tempfile.TemporaryDirectory() as tmp:
        for b in backends()[:1] if quick else backends():  # --quick: one fresh process (embree), a smoke test
            wall = first_run(f"builtin:torus_knot?vertices={vertices}", Path(tmp) / "f.prt", b)
            raw_t, raw_rays = raw_throughput(scene, 32, 2048)
            rows.append({"benchmark": "precompute first run", "mesh": "torus_knot", "vertices": scene.n_vertices,
                         "K": 4, "N": 128, "backend": b, "process_wall_s": round(wall, 2),
                         "raw_embree_s": round(raw_t, 2), "ratio_to_raw_embree": round(raw_t / wall, 3)})
    return rows


#: The estimate's scene (issue 15): a production asset, and the link that carries the chunks back to the driver.
ESTIMATE_VERTICES = 10_000_000
LINK_BYTES_S = 125e6  # 1 Gbit/s


def cluster_rows(quick: bool = False) -> list[dict[str, object]]:
    """The local Dask cluster (1 and 2 worker processes) against the threaded single process, on one scene, and
    the estimate for :data:`ESTIMATE_VERTICES` vertices on 1, 10 and 100 machines like this one."""
    try:
        import distributed  # noqa: F401
    except ImportError:
        return [{"benchmark": "precompute local cluster", "note": "skipped: distributed is not installed"}]
    vertices = QUICK_SIZES[0] if quick else SIZES[0]
    scene = load_scene(f"builtin:torus_knot?vertices={vertices}", MATERIAL)
    cfg = Settings(cube=32, terms=4, keep=128, supersample=1, bounces=0, **({"refine": "off"} if quick else {}))
    rows, base = [], None
    for workers in (0, 1) if quick else (0, 1, 2):  # --quick: one cluster started, not two
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            prt = precompute(scene, Path(tmp) / "c.prt", cfg, quiet=True, workers=workers)
            wall = time.perf_counter() - t0  # includes starting the local cluster
        st, nv = prt.stats, prt.vertices.shape[0]
        row: dict[str, object] = {"benchmark": "precompute local cluster", "mesh": "torus_knot",
                                  "vertices": nv, "K": 4, "N": 128, "backend": st["backend"],
                                  "path": "threaded, one process" if not workers else f"dask, {workers} process(es)",
                                  "wall_s": round(wall, 2), "compute_s": round(float(st["time_s"]), 2)}
        if workers:
            c = st["cluster"]
            row |= {"ratio_to_threaded": round(base / wall, 3), "chunks": c["chunks"],
                    "context_MB_per_worker": round(c["bytes_sent"] / 1e6, 2),
                    "KB_back_per_chunk": round(c["bytes_back"] / max(c["chunks"], 1) / 1e3, 1),
                    "bytes_per_vertex": round(c["bytes_back"] / nv, 1)}
        else:
            base = wall
            per_vertex_s = float(st["time_s"]) / nv
        rows.append(row)
    ctx_per_vertex = rows[-1]["context_MB_per_worker"] * 1e6 / nv
    back_per_vertex = float(rows[-1]["bytes_per_vertex"])
    # the heavy setting of issue 15 (6×64×64, 2×2 rays per texel, one bounce), its cost per vertex measured here on
    # a smaller knot; its bounce pass also sends every vertex's direct transport to every worker
    settings = [("6×32×32, S = 1, no bounce", per_vertex_s, ctx_per_vertex, back_per_vertex)]
    if quick:  # a smoke test: the heavy setting's cluster run (a second cluster start) is left to the full run
        return rows + [r for s in settings for r in estimate_rows(*s)]
    small = load_scene("builtin:torus_knot?vertices=4000", MATERIAL)
    heavy = Settings(cube=64, terms=4, keep=128, supersample=2, bounces=1, refine="off")  # the knot as it is
    with tempfile.TemporaryDirectory() as tmp:
        prt = precompute(small, Path(tmp) / "h.prt", heavy, quiet=True, workers=1)
    st, nv = prt.stats, prt.vertices.shape[0]
    heavy_per_vertex = float(st["time_s"]) / nv
    heavy_ctx = st["cluster"]["bytes_sent"] / nv
    heavy_back = st["cluster"]["bytes_back"] / nv
    rows.append({"benchmark": "precompute local cluster", "mesh": "torus_knot", "vertices": nv,
                 "K": 4, "N": 128, "backend": st["backend"], "path": "dask, 1 process: 6×64×64, S = 2, 1 bounce",
                 "compute_s": round(float(st["time_s"]), 2), "chunks": st["cluster"]["chunks"],
                 "context_MB_per_worker": round(st["cluster"]["bytes_sent"] / 1e6, 2),
                 "bytes_per_vertex": round(heavy_back, 1)})
    settings.append(("6×64×64, S = 2, 1 bounce", heavy_per_vertex, heavy_ctx, heavy_back))
    return rows + [r for s in settings for r in estimate_rows(*s)]


def estimate_rows(setting: str, per_vertex_s: float, context_bytes: float, back_bytes: float,
                  vertices: int = ESTIMATE_VERTICES) -> list[dict[str, object]]:
    """Estimated hours for ``vertices`` on 1, 10 and 100 machines like this one, from measured per-vertex costs.

    compute = vertices × seconds per vertex / machines. network = vertices × (context × (1 + ⌈log₂ M⌉) + chunks)
    bytes / link: each pass's context goes once from the driver and is then copied among the workers in a binary
    tree (Dask's broadcast scatter replicates it), and every chunk comes back to the driver.
    """
    rows = []
    for machines in (1, 10, 100):
        compute = vertices * per_vertex_s / machines
        rounds = 1 + math.ceil(math.log2(machines))
        network = vertices * (context_bytes * rounds + back_bytes) / LINK_BYTES_S
        rows.append({"benchmark": "precompute estimate", "vertices": vertices, "machines": machines,
                     "setting": setting, "compute_h": round(compute / 3600, 2), "network_h": round(network / 3600, 2),
                     "estimate_h": round(max(compute, network) / 3600, 2),
                     "assumes": f"2-core machines like this one ({per_vertex_s * 1e3:.2f} ms per vertex measured), "
                                f"{context_bytes:.0f} B of context and {back_bytes:.0f} B of chunks per vertex, "
                                "1 Gbit/s links"})
    return rows
