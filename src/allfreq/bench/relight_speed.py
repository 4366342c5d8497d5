"""Run-time relighting (issue 5): 100,000 vertices, K = 4, N = 128, M = 200, RGB.

Measures, in the same run:

- milliseconds per relight (light change) for both transport layouts (``rows``, ``columns``);
- the memory-bandwidth bound of each: bytes of transport the kernel must read / read bandwidth measured here
  (a parallel streaming sum over 512 MB, numba);
- a naive baseline: scipy.sparse CSR (rows × dense light) on the same data;
- milliseconds per view change (view-map lookups for every vertex, the cached t reused).

Targets on 2 cores: at most 10 ms per relight and within 2× of the bound; view change at most 2 ms.
The 100k-vertex .prt is precomputed once into the cache folder (``$ALLFREQ_CACHE``, default
``~/.cache/allfreq``): setup, outside every timed region.
"""

from __future__ import annotations

from pathlib import Path

import numba as nb
import numpy as np

from .. import relight
from ..precompute import Settings, precompute
from ._harness import best_time, cache_dir

MATERIAL = "plastic:alpha=0.3,diffuse_reflectance=[0.55,0.22,0.08]"


@nb.njit(parallel=True, cache=True, fastmath=True)
def _stream_sum(a):
    parts = 64
    n = a.size
    acc = np.zeros(parts, dtype=np.float32)
    for p in nb.prange(parts):
        s = np.float32(0.0)
        for i in range(p * n // parts, (p + 1) * n // parts):
            s += a[i]
        acc[p] = s
    return acc.sum()


def read_bandwidth(megabytes: int = 512) -> float:
    """Bytes per second of a streaming read over an array far larger than the caches: the faster of a
    vectorised parallel float32 sum (numba) and numpy's own sum."""
    a = np.ones(megabytes * 1_000_000 // 4, dtype=np.float32)
    _stream_sum(a[:1000])
    t = min(best_time(lambda: _stream_sum(a), repeat=5, warmup=1), best_time(lambda: a.sum(), repeat=5, warmup=1))
    return a.nbytes / t


def _prt(vertices: int) -> Path:
    path = cache_dir() / f"knot_{vertices}_k4.prt"
    if not path.exists():
        precompute(f"builtin:torus_knot?vertices={vertices}", path, Settings(cube=32, terms=4, keep=128),
                   material=MATERIAL, quiet=True)
    return path


def _scipy_baseline(scene: relight.PRTScene, light_dense: np.ndarray):
    import scipy.sparse as sp

    mats = []
    for o in scene.objects:
        v, k, m = o.index.shape
        rows = np.repeat(np.arange(v * k), m)
        mats.append(sp.csr_matrix((o.values_f32().reshape(-1), (rows, o.index.reshape(-1).astype(np.int64))),
                                  shape=(v * k, light_dense.shape[0])))
    return lambda: [mat @ light_dense for mat in mats]


def run(quick: bool = False) -> list[dict[str, object]]:
    vertices = 20_000 if quick else 100_000
    path = _prt(vertices)
    bw = read_bandwidth(128 if quick else 512)
    rows = []
    base = relight.load(path, layout="rows")
    nv = base.prt.vertices.shape[0]
    env = relight.Lighting("builtin:studio").base
    lights = [relight.Lighting(env, 200, relight.rotation(f"y:{a:.3f}")) for a in np.linspace(0, 90, 16)]
    sparse = [light.sparse(32) for light in lights]  # setup: the light side is benchmarked in bench_envmap
    for layout in ("rows", "columns"):
        scene = relight.load(path, layout=layout)
        if layout == "columns":
            scene.columns()  # build the column copy outside the timed region
        it = iter(range(10**9))

        def relit(scene=scene, it=it):
            return scene.relight(sparse[next(it) % len(sparse)])

        relit()
        t = best_time(relit, repeat=5 if quick else 20)
        if layout == "rows":
            nbytes = sum(o.index.nbytes + o.value.nbytes for o in scene.objects)
        else:
            sl = sparse[0]
            nbytes = 0
            for col in scene.columns():
                for p in range(col.parts):
                    counts = col.ptr[p, sl.indices + 1] - col.ptr[p, sl.indices]
                    nbytes += int(counts.sum()) * (col.row.itemsize + col.val.itemsize)
        bound = nbytes / bw
        rows.append({"benchmark": "relight (light change)", "layout": layout, "vertices": nv, "K": 4, "N": 128,
                     "M": 200, "ms": round(1e3 * t, 2), "target_ms": 10.0, "MB_read": round(nbytes / 1e6, 1),
                     "bandwidth_GB_s": round(bw / 1e9, 1), "bound_ms": round(1e3 * bound, 2),
                     "ratio_to_bound": round(t / bound, 2)})
    naive = _scipy_baseline(base, sparse[0].dense().reshape(-1, 3))
    t_naive = best_time(naive, repeat=3 if quick else 5)
    best = min(r["ms"] for r in rows)
    rows.append({"benchmark": "relight (light change)", "layout": "scipy.sparse CSR (naive)", "vertices": nv,
                 "K": 4, "N": 128, "M": 200, "ms": round(1e3 * t_naive, 2), "target_ms": "",
                 "MB_read": "", "bandwidth_GB_s": "", "bound_ms": "",
                 "ratio_to_bound": f"fastest kernel is {t_naive / (best / 1e3):.1f}× faster"})
    t0 = base.relight(sparse[0])
    eyes = [np.array([3 * np.cos(a), 1.5, 3 * np.sin(a)]) for a in np.linspace(0, 6.28, 50)]
    ie = iter(range(10**9))
    tv = best_time(lambda: base.vertex_colors(t0, eyes[next(ie) % len(eyes)]), repeat=5 if quick else 20)
    rows.append({"benchmark": "view change (per-vertex view maps)", "layout": "rows", "vertices": nv, "K": 4,
                 "N": "", "M": "", "ms": round(1e3 * tv, 2), "target_ms": 2.0, "MB_read": "",
                 "bandwidth_GB_s": "", "bound_ms": "", "ratio_to_bound": ""})
    return rows

