"""Every ray against every triangle (Möller–Trumbore, numba, parallel): the slow, obviously-correct reference
that the tests hold the other backends to."""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from . import Hits, RayBackend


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
