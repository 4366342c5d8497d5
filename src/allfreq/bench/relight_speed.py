"""Run-time table (Wang et al. 2006, Table II): the precompute table's meshes, K = 1 and 4, N = 128, M = 200, RGB.

Measures, in the same run, for every mesh and K:

- light change: milliseconds and frames per second of the sparse relight (column layout);
- view change: the view-map lookups of every vertex with the cached t;
- for each, the memory-bandwidth bound: bytes it must read / read bandwidth measured here (a parallel streaming
  sum over 512 MB, numba);
- a naive baseline: scipy.sparse CSR (rows × dense light) on the same data;
- with the split glossy mode's sharp lights (the default): the whole relight of a :class:`Lighting` (the
  transport products with the smooth part of the map, plus every vertex's visibility of the J sharp lights),
  against the same products alone, and the bytes stored per vertex (transport and visibility bits).

and, on the largest mesh, the two transport layouts (``rows``, ``columns``) side by side.
Targets on 2 cores at 100k vertices, K = 4: at most 10 ms per relight and within 2× of the bound; view change
at most 2 ms. The .prt files come from the precompute suite's cache (made here when missing): setup, outside
every timed region.
"""

from __future__ import annotations

import math
from pathlib import Path

import numba as nb
import numpy as np

from .. import relight
from ..precompute import Settings, precompute
from ._harness import best_time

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


def _prt(vertices: int, terms: int = 4, refine: str = "auto") -> Path:
    from .precompute_throughput import prt_path

    path = prt_path(vertices, terms)
    # the default settings: one bounce (the throughput rows: none), named by its selection weight and its
    # visibility cube so that a cache made under an earlier default is not taken for today's
    d = Settings()
    path = path.with_name(f"{path.stem}_b1w{d.bounce_weight:g}v{d.vis_cube}{'' if refine == 'auto' else '_r0'}.prt")
    if not path.exists():
        precompute(f"builtin:torus_knot?vertices={vertices}", path,
                   Settings(cube=32, terms=terms, keep=128, refine=refine), material=MATERIAL, quiet=True)
    return path


def _scipy_baseline(scene: relight.PRTScene, light_dense: np.ndarray):
    import scipy.sparse as sp

    mats = []
    both = np.concatenate([light_dense, light_dense])  # bounce coefficients (index 6 n² + j) see the same light
    for o in scene.objects:
        v, k, m = o.index.shape
        rows = np.repeat(np.arange(v * k), m)
        width = light_dense.shape[0] * (1 + o.bounces)
        mats.append((sp.csr_matrix((o.values_f32().reshape(-1), (rows, o.index.reshape(-1).astype(np.int64))),
                                   shape=(v * k, width)), light_dense if o.bounces == 0 else both))
    return lambda: [mat @ li for mat, li in mats]


def _column_bytes(scene: relight.PRTScene, sl) -> int:
    """Bytes of transport the column kernel reads for the light ``sl``: its M columns in every tile."""
    nbytes = 0
    for col in scene.columns():
        for p in range(col.parts):
            counts = col.ptr[p, sl.indices + 1] - col.ptr[p, sl.indices]
            nbytes += int(counts.sum()) * (col.row.itemsize + col.val.itemsize)
    return nbytes


def _layouts(path: Path, sparse, bw: float, quick: bool) -> list[dict[str, object]]:
    """Rows against columns (and scipy) on one file: the layout comparison of issue 5."""
    rows = []
    for layout in ("rows", "columns"):
        scene = relight.load(path, layout=layout)
        if layout == "columns":
            scene.columns()  # build the column copy outside the timed region
        it = iter(range(10**9))

        def relit(scene=scene, it=it):
            return scene.relight(sparse[next(it) % len(sparse)])

        relit()
        t = best_time(relit, repeat=5 if quick else 20)
        nbytes = (sum(o.index.nbytes + o.value.nbytes for o in scene.objects) if layout == "rows"
                  else _column_bytes(scene, sparse[0]))
        nv = scene.prt.vertices.shape[0]
        rows.append({"benchmark": "layouts", "layout": layout, "vertices": nv, "K": 4, "N": 128, "M": 200,
                     "ms": round(1e3 * t, 2), "target_ms": 10.0, "MB_read": round(nbytes / 1e6, 1),
                     "bound_ms": round(1e3 * nbytes / bw, 2), "ratio_to_bound": round(t / (nbytes / bw), 2)})
    return rows


def run(quick: bool = False) -> list[dict[str, object]]:
    """The run-time table (Wang et al. 2006, Table II): light and view changes per mesh size and K."""
    from .precompute_throughput import QUICK_SIZES, SIZES

    bw = read_bandwidth(128 if quick else 512)
    env = relight.Lighting("builtin:studio").base
    # --quick: 4 lights and the knot unrefined (refinement makes its 2,000 vertices 22,000: 25 s of its 36)
    angles = np.linspace(0, 90, 4 if quick else 16)
    lights = [relight.Lighting(env, 200, relight.rotation(f"y:{a:.3f}")) for a in angles]
    refine = "off" if quick else "auto"
    sparse = [light.sparse(32) for light in lights]  # setup: the light side is benchmarked in bench envmap
    for light in lights:  # setup too: the sharp lights' extraction, the smooth part's and the bounce's wavelets
        light.sharp()
        light.sparse_smooth(32)
        light.sparse_bounce(32)
    eyes = [np.array([3 * np.cos(a), 1.5, 3 * np.sin(a)]) for a in np.linspace(0, 6.28, 50)]
    rows = []
    for vertices in QUICK_SIZES if quick else SIZES:
        for terms in (4,) if quick else (1, 4):
            scene = relight.load(_prt(vertices, terms, refine), layout="columns")
            scene.columns()
            nv = scene.prt.vertices.shape[0]
            it = iter(range(10**9))

            def relit(scene=scene, it=it):
                return scene.relight(sparse[next(it) % len(sparse)])

            relit()
            t_light = best_time(relit, repeat=5 if quick else 15)
            il = iter(range(10**9))

            def relit_split(scene=scene, il=il):
                return scene.relight(lights[next(il) % len(lights)])

            relit_split()
            t_split = best_time(relit_split, repeat=5 if quick else 15)
            stored = sum(o.index.nbytes + o.value.nbytes + (0 if o.visibility is None else o.visibility.nbytes)
                         for o in scene.objects)
            light_bytes = _column_bytes(scene, sparse[0])
            naive = _scipy_baseline(scene, sparse[0].dense().reshape(-1, 3))
            t_naive = best_time(naive, repeat=2 if quick else 4, warmup=1)
            t = scene.relight(lights[0])  # with the sharp lights: a view change shades them too
            ie = iter(range(10**9))
            t_view = best_time(lambda scene=scene, t=t, ie=ie: scene.vertex_colors(t, eyes[next(ie) % len(eyes)]),
                               repeat=5 if quick else 15)
            # a view change reads t (V, K, 3) and the vertex frames and positions (V, 12) float32, writes (V, 3)
            view_bytes = nv * 4 * (3 * terms + 12 + 3)
            rows.append({
                "benchmark": "run time", "vertices": nv, "K": terms, "N": 128, "M": 200,
                "light_ms": round(1e3 * t_light, 2), "light_fps": round(1 / t_light, 1),
                "light_split_ms": round(1e3 * t_split, 2), "split_over_products": round(t_split / t_light, 2),
                "sharp_lights": int(scene.relight(lights[0]).sharp_count),
                "bytes_per_vertex": round(stored / nv, 1),
                "light_bound_ms": round(1e3 * light_bytes / bw, 2),
                "light_ratio_to_bound": round(t_light / (light_bytes / bw), 2),
                "scipy_ms": round(1e3 * t_naive, 1), "speedup_vs_scipy": round(t_naive / t_light, 1),
                "view_ms": round(1e3 * t_view, 2), "view_fps": round(1 / t_view, 1),
                "view_bound_ms": round(1e3 * view_bytes / bw, 2),
                "view_ratio_to_bound": round(t_view / (view_bytes / bw), 2),
                "bandwidth_GB_s": round(bw / 1e9, 1)})
    big = max(QUICK_SIZES if quick else SIZES)
    rows += _layouts(_prt(big, 4, refine), sparse, bw, quick)
    rows.append(_readme_pattern(_prt(big, 4, refine), env, 6 if quick else 15))
    if not quick:
        rows.append(_many_objects(lights))
    for vertices in QUICK_SIZES if quick else SIZES:
        rows += _compression(_prt(vertices, 4, refine), lights, bw, sweep=not quick and vertices == SIZES[0])
    return rows


#: The compressed transports the full run sweeps on its smaller knot, (vertices per cluster, vectors, coefficients
#: a vector), beside the default (allfreq.compress), and the other way to fewer bytes: every row cut to its N
#: largest coefficients.
CPCA_SWEEP = ((64, 4, 128), (128, 4, 256), (256, 8, 256), (128, 16, 256), (64, 8, 256), (128, 16, 512))
ROWS_SWEEP = (16, 32, 48)
#: The frame the compression's image error is measured on (object pixels, every light of the run's first four).
COMPRESSION_FRAME = (160, 120)


def _cut_rows(prt, n: int):
    """A copy of ``prt`` whose rows keep their ``n`` largest-magnitude coefficients (float16 as stored)."""
    from dataclasses import replace

    objects = []
    for o in prt.objects:
        order = np.argsort(-np.abs(o.values_f32()), axis=2, kind="stable")[..., :n]
        objects.append(replace(o, index=np.ascontiguousarray(np.take_along_axis(o.index, order, 2)),
                               value=np.ascontiguousarray(np.take_along_axis(o.value, order, 2)), scale=None))
    return replace(prt, objects=objects)


def _compression(path: Path, lights, bw: float, sweep: bool) -> list[dict[str, object]]:
    """The compressed transport (``--compress cpca``, :mod:`allfreq.compress`) against the rows it came from, in
    the same run: bytes a vertex, the error it adds to the object's pixels (relative L2 against the uncompressed
    render, four lights) and to ``t``, and, for the default, the light change against the uncompressed one and
    against the bandwidth bound of the bytes it reads. With ``sweep``, the error-against-bytes curve."""
    import time

    from .. import compress
    from ..render import default_camera, render_prt

    base = relight.load(path)
    base.columns()
    nv = int(base.prt.vertices.shape[0])
    cam = default_camera(base.prt.vertices, size=COMPRESSION_FRAME)
    use = lights[:4]
    ref_t = [base.relight(li) for li in use]
    ref_img = [render_prt(base, cam, t, li, spp=4, background=False) for t, li in zip(ref_t, use, strict=True)]
    rows_bytes = sum(o.index.nbytes + o.value.nbytes for o in base.objects)

    def measure(scene, scheme: str, nbytes: int, extra: dict) -> dict[str, object]:
        num = den = tn = td = 0.0
        for li, t0, img0 in zip(use, ref_t, ref_img, strict=True):
            t = scene.relight(li)
            img = render_prt(scene, cam, t, li, spp=4, background=False)
            m = img0.sum(-1) > 0
            num += float(np.sum((img - img0)[m] ** 2))
            den += float(np.sum(img0[m] ** 2))
            tn += sum(float(np.sum((a - b) ** 2)) for a, b in zip(t.t, t0.t, strict=True))
            td += sum(float(np.sum(b ** 2)) for b in t0.t)
        return {"benchmark": "compression", "vertices": nv, "scheme": scheme,
                "bytes_per_vertex": round(nbytes / nv, 1), "rows_bytes_per_vertex": round(rows_bytes / nv, 1),
                "image_error_pct": round(100 * math.sqrt(num / den), 3),
                "t_error_pct": round(100 * math.sqrt(tn / td), 2)} | extra

    out = []
    configs = [(compress.CLUSTER, compress.BASIS, compress.KEEP)] + (list(CPCA_SWEEP) if sweep else [])
    for j, (c, b, k) in enumerate(configs):
        t0 = time.perf_counter()
        scene = relight.PRTScene(compress.compress_prt(base.prt, c, b, k))
        fit_s = time.perf_counter() - t0
        nbytes = sum(o.cpca.nbytes for o in scene.objects)
        extra: dict[str, object] = {"fit_s": round(fit_s, 2)}
        if j == 0:  # the default: its light change against the rows' in the same run, and its bound
            it = iter(range(10**9))
            times = {}
            for tag, sc in (("cpca", scene), ("rows", base), ("cpca", scene), ("rows", base)):
                sc.relight(use[0])
                t = best_time(lambda sc=sc, it=it: sc.relight(lights[next(it) % len(lights)]), repeat=7)
                times[tag] = min(times.get(tag, t), t)
            extra |= {"light_ms": round(1e3 * times["cpca"], 2),
                      "uncompressed_light_ms": round(1e3 * times["rows"], 2),
                      "light_over_uncompressed": round(times["cpca"] / times["rows"], 3),
                      "bound_ms": round(1e3 * nbytes / bw, 2),
                      "ratio_to_bound": round(times["cpca"] / (nbytes / bw), 2)}
        out.append(measure(scene, f"cpca {c}/{b}/{k}" + (" (default)" if j == 0 else ""), nbytes, extra))
    for n in ROWS_SWEEP if sweep else ():
        cut = relight.PRTScene(_cut_rows(base.prt, n))
        out.append(measure(cut, f"rows N = {n}", sum(o.index.nbytes + o.value.nbytes for o in cut.objects), {}))
    return out


#: The many-objects row: small spheres of six materials on a floor (issue 41's 179 boxes, 6 materials).
MANY_OBJECTS, MANY_MATERIALS = 179, ("diffuse:reflectance=0.5", "roughconductor:alpha=0.3", "plastic:alpha=0.2",
                                     "roughconductor:alpha=0.5", "diffuse:reflectance=[0.7,0.3,0.2]",
                                     "plastic:alpha=0.4,diffuse_reflectance=[0.2,0.5,0.7]")


def _many_objects(lights) -> dict[str, object]:
    """The light change of a scene of :data:`MANY_OBJECTS` small objects (130-vertex spheres, six materials, on a
    floor; refined as the defaults do) against one knot of about the same vertex count, in the same run: the
    objects are relit in groups (:meth:`allfreq.relight.PRTScene.columns`), so the ratio should stay near 1."""
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        objs = "".join(f'[[objects]]\nmesh = "builtin:sphere?vertices=130"\nname = "s{i}"\n'
                       f'material = "{MANY_MATERIALS[i % len(MANY_MATERIALS)]}"\n'
                       f'transform = {{ translate = [{(i % 15) * 0.5}, 0.2, {(i // 15) * 0.5}], scale = 0.2 }}\n'
                       for i in range(MANY_OBJECTS))
        objs += '[[objects]]\nmesh = "builtin:ground?vertices=400&size=10"\nname = "floor"\nmaterial = "diffuse"\n'
        (tmp / "many.toml").write_text(objs)
        many = relight.load(precompute(tmp / "many.toml", tmp / "many.prt", Settings(), quiet=True).path)
        nv = int(many.prt.vertices.shape[0])
        (tmp / "one.toml").write_text(f'[[objects]]\nmesh = "builtin:torus_knot?vertices={nv}"\nname = "knot"\n'
                                      f'material = "{MANY_MATERIALS[1]}"\n')
        one = relight.load(precompute(tmp / "one.toml", tmp / "one.prt", Settings(refine="off"), quiet=True).path)
        out = {}
        for tag, scene in (("many", many), ("one", one)):
            scene.relight(lights[0])
            it = iter(range(10**9))
            out[tag] = best_time(lambda scene=scene, it=it: scene.relight(lights[next(it) % len(lights)]), repeat=15)
        return {"benchmark": "many objects", "objects": len(many.objects), "vertices": nv,
                "one_object_vertices": int(one.prt.vertices.shape[0]),
                "light_ms": round(1e3 * out["many"], 2), "one_object_light_ms": round(1e3 * out["one"], 2),
                "light_over_one_object": round(out["many"] / out["one"], 3)}


def _readme_pattern(path: Path, env, count: int) -> dict[str, object]:
    """The README's Python pattern, a new ``Lighting("builtin:studio", rotation=…)`` for each light change,
    against the same change through one loaded environment (issue 41: the base cubes of a name or a file are
    reused, :data:`allfreq.envmap.LOAD_CACHE`): the median of ``count`` back-to-back pairs of whole changes
    (the ``Lighting`` made and the scene relit)."""
    import time

    scene = relight.load(path)
    ratios, fresh, kept = [], [], []
    for i in range(count + 1):
        r = relight.rotation(f"y:{7.0 * i + 3.0:.1f}")
        times = {}
        for tag in (("name", "env") if i % 2 else ("env", "name")):  # alternating which goes first
            t0 = time.perf_counter()
            scene.relight(relight.Lighting("builtin:studio" if tag == "name" else env, 200, rotation=r))
            times[tag] = time.perf_counter() - t0
        if i:  # the first pair warms both
            fresh.append(times["name"])
            kept.append(times["env"])
            ratios.append(times["name"] / times["env"])
    return {"benchmark": "README pattern", "vertices": int(scene.prt.vertices.shape[0]),
            "by_name_ms": round(1e3 * float(np.median(fresh)), 2),
            "one_environment_ms": round(1e3 * float(np.median(kept)), 2),
            "by_name_over_one_environment": round(float(np.median(ratios)), 3)}
