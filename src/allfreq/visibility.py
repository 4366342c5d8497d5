"""Occlusion and primary rays behind one small interface, so other engines can be added without touching callers.

A backend is built from a triangle soup and answers two questions:

- :meth:`RayBackend.occluded` — does a ray hit anything in ``(0, tfar)``? (shadow rays)
- :meth:`RayBackend.intersect` — the first hit: triangle index, distance and barycentrics (primary rays)

:class:`EmbreeBackend` (``embreex``) is the default and splits every batch over threads, since embreex releases
the GIL. :class:`BruteForceBackend` tests every ray against every triangle (numba, parallel). It is the slow,
obviously-correct reference that the tests hold Embree to.

**Ray origin offset.** Shadow rays start at ``x + ε n`` with ``ε = RAY_EPSILON × (scene bounding-box
diagonal)``, ``RAY_EPSILON = 1e-4``. That is far above float32 round-off at the scene's scale (about 1e-7 of the
diagonal) and far below any feature a mesh resolves.
"""

from __future__ import annotations

import math
import os
import threading
from dataclasses import dataclass

import numba as nb
import numpy as np

__all__ = ["RayBackend", "EmbreeBackend", "BruteForceBackend", "Hits", "make_backend", "interpolate", "RAY_EPSILON",
           "BACKENDS"]

#: Shadow-ray origin offset along the normal, as a fraction of the scene's bounding-box diagonal.
RAY_EPSILON = 1e-4


@dataclass
class Hits:
    """First hits of a batch of rays: ``tri (n,) int64`` (-1 = miss), ``t (n,)``, barycentrics ``u, v (n,)``."""

    tri: np.ndarray
    t: np.ndarray
    u: np.ndarray
    v: np.ndarray


def interpolate(attr: np.ndarray, tri: np.ndarray, faces: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """A per-vertex attribute ``(V, ...)`` at hit points: triangles ``tri (n,)`` of ``faces``, barycentrics
    ``(1 − u − v, u, v)`` on their three corners (Embree's convention, :class:`Hits`)."""
    f = faces[tri]
    w0 = (1.0 - u - v)[:, None]
    return attr[f[:, 0]] * w0 + attr[f[:, 1]] * u[:, None] + attr[f[:, 2]] * v[:, None]


class RayBackend:
    """Interface of a ray engine over a static triangle mesh."""

    name = "abstract"

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, threads: int | None = None) -> None:
        self.vertices = np.ascontiguousarray(vertices, dtype=np.float32)
        self.faces = np.ascontiguousarray(faces, dtype=np.int32)
        self.threads = max(1, threads or os.cpu_count() or 1)

    def occluded(self, origins: np.ndarray, directions: np.ndarray, tfar: float = math.inf) -> np.ndarray:
        """``(n,) bool``: whether each ray ``origin + t·direction`` hits a triangle for ``0 < t < tfar``."""
        raise NotImplementedError

    def intersect(self, origins: np.ndarray, directions: np.ndarray) -> Hits:
        """The closest hit of each ray."""
        raise NotImplementedError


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


@nb.njit(parallel=True, cache=True)
def _brute(origins, dirs, verts, faces, tfar, want_closest):
    n = origins.shape[0]
    m = faces.shape[0]
    tri = np.full(n, -1, dtype=np.int64)
    tt = np.full(n, np.inf)
    uu = np.zeros(n)
    vv = np.zeros(n)
    for r in nb.prange(n):
        ox, oy, oz = origins[r, 0], origins[r, 1], origins[r, 2]
        dx, dy, dz = dirs[r, 0], dirs[r, 1], dirs[r, 2]
        best = tfar
        for f in range(m):
            a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
            # Möller–Trumbore
            e1x, e1y, e1z = verts[b, 0] - verts[a, 0], verts[b, 1] - verts[a, 1], verts[b, 2] - verts[a, 2]
            e2x, e2y, e2z = verts[c, 0] - verts[a, 0], verts[c, 1] - verts[a, 1], verts[c, 2] - verts[a, 2]
            px, py, pz = dy * e2z - dz * e2y, dz * e2x - dx * e2z, dx * e2y - dy * e2x
            det = e1x * px + e1y * py + e1z * pz
            if abs(det) < 1e-20:
                continue
            inv = 1.0 / det
            sx, sy, sz = ox - verts[a, 0], oy - verts[a, 1], oz - verts[a, 2]
            u = (sx * px + sy * py + sz * pz) * inv
            if u < 0.0 or u > 1.0:
                continue
            qx, qy, qz = sy * e1z - sz * e1y, sz * e1x - sx * e1z, sx * e1y - sy * e1x
            v = (dx * qx + dy * qy + dz * qz) * inv
            if v < 0.0 or u + v > 1.0:
                continue
            t = (e2x * qx + e2y * qy + e2z * qz) * inv
            if t > 0.0 and t < best:
                best = t
                tri[r] = f
                tt[r] = t
                uu[r] = u
                vv[r] = v
                if not want_closest:
                    break
    return tri, tt, uu, vv


class BruteForceBackend(RayBackend):
    """Every ray against every triangle (Möller–Trumbore, numba): the reference for small test scenes."""

    name = "bruteforce"

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, threads: int | None = None) -> None:
        super().__init__(vertices, faces, threads)
        self._v = np.ascontiguousarray(vertices, dtype=np.float64)
        self._f = np.ascontiguousarray(faces, dtype=np.int64)

    def occluded(self, origins: np.ndarray, directions: np.ndarray, tfar: float = math.inf) -> np.ndarray:
        tri, *_ = _brute(np.ascontiguousarray(origins, dtype=np.float64),
                         np.ascontiguousarray(directions, dtype=np.float64), self._v, self._f, float(tfar), False)
        return tri >= 0

    def intersect(self, origins: np.ndarray, directions: np.ndarray) -> Hits:
        tri, t, u, v = _brute(np.ascontiguousarray(origins, dtype=np.float64),
                              np.ascontiguousarray(directions, dtype=np.float64), self._v, self._f, math.inf, True)
        return Hits(tri, t, u, v)


BACKENDS = {"embree": EmbreeBackend, "bruteforce": BruteForceBackend}


def make_backend(vertices: np.ndarray, faces: np.ndarray, name: str = "embree",
                 threads: int | None = None) -> RayBackend:
    """A backend by name (``embree`` or ``bruteforce``)."""
    try:
        cls = BACKENDS[name]
    except KeyError:
        from .errors import SpecError

        raise SpecError(f"unknown ray backend {name!r} (allowed: {', '.join(BACKENDS)})") from None
    return cls(vertices, faces, threads)
