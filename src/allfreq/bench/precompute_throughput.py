"""Precomputation table (Wang et al. 2006, Table I): builtin:torus_knot at about 25k, 36k, 50k and 100k vertices,
K = 1 and 4, 6×32×32, N = 128, S = 1 (quick mode: 6,000 vertices, K = 4), on every ray backend that runs here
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

import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from .. import transport
from ..precompute import Settings, precompute
from ..scene import load_scene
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


#: Mesh sizes of the table (Wang et al. 2006, Table I, on this machine) and the quick mode's.
SIZES = (25_000, 36_000, 50_000, 100_000)
QUICK_SIZES = (6_000,)


def prt_path(vertices: int, terms: int) -> Path:
    """Where the table's .prt files are kept (the run-time suite relights the same files)."""
    return cache_dir() / f"knot_{vertices}_k{terms}_split.prt"  # the default glossy mode (split)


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
    cfg_warm = Settings(cube=32, terms=4, keep=128, supersample=1, bounces=0)
    with tempfile.TemporaryDirectory() as tmp:  # warm the JIT caches outside the timed regions
        for b in backends():
            precompute(load_scene("builtin:torus_knot?vertices=500", MATERIAL), Path(tmp) / "w.prt",
                       replace(cfg_warm, backend=b), quiet=True)
    for vertices in QUICK_SIZES if quick else SIZES:
        scene = load_scene(f"builtin:torus_knot?vertices={vertices}", MATERIAL)
        for terms in (4,) if quick else (1, 4):
            for b in backends():
                cfg = Settings(cube=32, terms=terms, keep=128, supersample=1, bounces=0, backend=b)
                out = prt_path(vertices, terms)
                with tempfile.TemporaryDirectory(dir=out.parent) as tmp:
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
    # the first run of a fresh process, against raw embreex on the same rays (issue 13)
    vertices = QUICK_SIZES[0] if quick else SIZES[0]
    scene = load_scene(f"builtin:torus_knot?vertices={vertices}", MATERIAL)
    with tempfile.TemporaryDirectory() as tmp:
        for b in backends():
            wall = first_run(f"builtin:torus_knot?vertices={vertices}", Path(tmp) / "f.prt", b)
            raw_t, raw_rays = raw_throughput(scene, 32, 2048)
            rows.append({"benchmark": "precompute first run", "mesh": "torus_knot", "vertices": scene.n_vertices,
                         "K": 4, "N": 128, "backend": b, "process_wall_s": round(wall, 2),
                         "raw_embree_s": round(raw_t, 2), "ratio_to_raw_embree": round(raw_t / wall, 3)})
    return rows
