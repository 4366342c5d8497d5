"""Intel Embree through ``embreex``: the default CPU ray engine (batches split over Python threads, since
embreex releases the GIL)."""

from __future__ import annotations

import math
import threading

import numpy as np

from . import Hits, RayBackend


class EmbreeBackend(RayBackend):
    """Intel Embree through ``embreex``; batches are split over ``threads`` Python threads."""

    name = "embree"

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, threads: int | None = None) -> None:
        super().__init__(vertices, faces, threads)
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh

        self._scene = rtcore_scene.EmbreeScene()
        TriangleMesh(self._scene, self.vertices, self.faces)

    def _split(self, fn, n: int, min_batch: int = 65536) -> None:
        parts = min(self.threads, max(1, n // min_batch))
        if parts == 1:
            fn(0, n)
            return
        bounds = np.linspace(0, n, parts + 1).astype(np.int64)
        errors: list[BaseException] = []

        def run(a: int, b: int) -> None:
            try:
                fn(a, b)
            except BaseException as exc:  # noqa: BLE001 - re-raised in the caller's thread
                errors.append(exc)

        threads = [threading.Thread(target=run, args=(int(bounds[i]), int(bounds[i + 1]))) for i in range(parts)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        if errors:
            raise errors[0]

    def occluded(self, origins: np.ndarray, directions: np.ndarray, tfar: float = math.inf) -> np.ndarray:
        o = np.ascontiguousarray(origins, dtype=np.float32)
        d = np.ascontiguousarray(directions, dtype=np.float32)
        out = np.empty(o.shape[0], dtype=np.int32)
        dist = None if not math.isfinite(tfar) else np.full(o.shape[0], tfar, dtype=np.float32)

        def work(a: int, b: int) -> None:
            kw = {} if dist is None else {"dists": dist[a:b]}
            out[a:b] = self._scene.run(o[a:b], d[a:b], query="OCCLUDED", **kw)

        self._split(work, o.shape[0])
        return out == 0  # embreex: 0 = occluded, -1 = free

    def intersect(self, origins: np.ndarray, directions: np.ndarray) -> Hits:
        o = np.ascontiguousarray(origins, dtype=np.float32)
        d = np.ascontiguousarray(directions, dtype=np.float32)
        n = o.shape[0]
        tri = np.empty(n, dtype=np.int64)
        t = np.empty(n, dtype=np.float32)
        u = np.empty(n, dtype=np.float32)
        v = np.empty(n, dtype=np.float32)

        def work(a: int, b: int) -> None:
            res = self._scene.run(o[a:b], d[a:b], query="INTERSECT", output=1)
            tri[a:b] = res["primID"]
            t[a:b] = res["tfar"]
            u[a:b] = res["u"]
            v[a:b] = res["v"]

        self._split(work, n)
        miss = tri < 0
        tri[miss] = -1
        return Hits(tri, t.astype(np.float64), u.astype(np.float64), v.astype(np.float64))
