"""Precomputation table (Wang et al. 2006, Table I): builtin:torus_knot at about 25k, 36k, 50k and 100k vertices,
K = 1 and 4, 6×32×32, N = 128, S = 1 (quick mode: 6,000 vertices, K = 4).

Reports wall time, rays/s end to end, and, measured in the same run, the raw throughput of the same backend
casting the same rays with nothing else to do (ray generation outside the timed region), and the file size.
The raw run follows each precompute at once, so both see the same load on this shared machine. Targets: end to
end at least 75% of raw, and a 36k-vertex run under 60 s on the 2-core machine. The files are kept in the
cache folder for the run-time suite.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from .. import transport
from ..precompute import Settings, precompute
from ..scene import load_scene
from ..visibility import RAY_EPSILON, make_backend
from ._harness import cache_dir

MATERIAL = "plastic:alpha=0.3,diffuse_reflectance=[0.55,0.22,0.08]"
TARGET_RATIO = 0.75
TARGET_WALL_S = 60.0


def raw_throughput(scene, n: int, chunk: int) -> tuple[float, int]:
    """Seconds and ray count for the backend alone on exactly the precompute's rays (same chunks)."""
    backend = make_backend(scene.vertices, scene.faces, "embree")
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


def run(quick: bool = False) -> list[dict[str, object]]:
    rows = []
    cfg_warm = Settings(cube=32, terms=4, keep=128, supersample=1, bounces=0)
    with tempfile.TemporaryDirectory() as tmp:  # warm the JIT caches outside the timed regions
        precompute(load_scene("builtin:torus_knot?vertices=500", MATERIAL), Path(tmp) / "w.prt", cfg_warm, quiet=True)
    for vertices in QUICK_SIZES if quick else SIZES:
        scene = load_scene(f"builtin:torus_knot?vertices={vertices}", MATERIAL)
        for terms in (4,) if quick else (1, 4):
            cfg = Settings(cube=32, terms=terms, keep=128, supersample=1, bounces=0)
            out = prt_path(vertices, terms)
            with tempfile.TemporaryDirectory(dir=out.parent) as tmp:
                t0 = time.perf_counter()
                prt = precompute(scene, Path(tmp) / out.name, cfg, quiet=True)
                wall = time.perf_counter() - t0
                (Path(tmp) / out.name).replace(out)
            size = out.stat().st_size
            raw_t, raw_rays = raw_throughput(scene, 32, int(prt.stats["chunk_vertices"]))
            e2e = prt.stats["rays"] / wall
            raw = raw_rays / raw_t
            rows.append({
                "benchmark": "precompute", "mesh": "torus_knot", "vertices": scene.n_vertices, "cube": "6×32×32",
                "K": terms, "N": 128, "wall_s": round(wall, 2), "rays": prt.stats["rays"],
                "Mrays_s_end_to_end": round(e2e / 1e6, 2), "Mrays_s_raw": round(raw / 1e6, 2),
                "ratio_to_raw": round(e2e / raw, 3), "target_ratio": TARGET_RATIO, "file_MB": round(size / 1e6, 1),
            })
    return rows
