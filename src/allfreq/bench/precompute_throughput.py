"""Precomputation throughput (issue 4): builtin:torus_knot at ~36,000 vertices, 6×32×32, K = 4, N = 128, S = 1.

Reports wall time, rays/s end to end, and, measured in the same run, the raw throughput of the same backend
casting the same rays with nothing else to do (ray generation outside the timed region). Both sides are the
best of ``REPEAT`` runs, interleaved, since this machine is shared and noisy. Targets: end to end at least 75%
of raw, and the whole run under 60 s on the 2-core machine.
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

MATERIAL = "plastic:alpha=0.3,diffuse_reflectance=[0.55,0.22,0.08]"
TARGET_RATIO = 0.75
TARGET_WALL_S = 60.0
REPEAT = 2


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


def run(quick: bool = False) -> list[dict[str, object]]:
    vertices = 6000 if quick else 36000
    rows = []
    for terms in (1, 4) if not quick else (4,):
        scene = load_scene(f"builtin:torus_knot?vertices={vertices}", MATERIAL)
        cfg = Settings(cube=32, terms=terms, keep=128, supersample=1)
        wall, raw_t = float("inf"), float("inf")
        for _ in range(1 if quick else REPEAT):
            with tempfile.TemporaryDirectory() as tmp:
                out = Path(tmp) / "knot.prt"
                if terms == 1 or quick:  # warm the JIT caches outside the timed region
                    precompute(load_scene("builtin:torus_knot?vertices=500", MATERIAL), Path(tmp) / "w.prt", cfg,
                               quiet=True)
                t0 = time.perf_counter()
                prt = precompute(scene, out, cfg, quiet=True)
                wall = min(wall, time.perf_counter() - t0)
                size = out.stat().st_size
            t_raw, raw_rays = raw_throughput(scene, 32, int(prt.stats["chunk_vertices"]))
            raw_t = min(raw_t, t_raw)
        e2e = prt.stats["rays"] / wall
        raw = raw_rays / raw_t
        rows.append({
            "benchmark": "precompute", "mesh": f"torus_knot {scene.n_vertices} vtx", "cube": "6×32×32", "K": terms,
            "N": 128, "wall_s": round(wall, 2), "rays": prt.stats["rays"], "Mrays_s_end_to_end": round(e2e / 1e6, 2),
            "Mrays_s_raw": round(raw / 1e6, 2), "ratio_to_raw": round(e2e / raw, 3), "target_ratio": TARGET_RATIO,
            "file_MB": round(size / 1e6, 1),
        })
    return rows

