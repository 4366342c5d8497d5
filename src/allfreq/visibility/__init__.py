"""Occlusion and primary rays behind one small interface, so other engines can be added without touching callers.

A backend is built from a triangle soup and answers two questions:

- :meth:`RayBackend.occluded` — does a ray hit anything in ``(0, tfar)``? (shadow rays)
- :meth:`RayBackend.intersect` — the first hit: triangle index, distance and barycentrics (primary rays)

The family (one module each):

- :mod:`.embree` — :class:`EmbreeBackend`, Intel Embree through ``embreex``, batches split over threads;
- :mod:`.mitsuba` — :class:`MitsubaBackend`, Mitsuba 3's ``Scene.ray_test`` on Dr.Jit (LLVM on the CPU, CUDA on
  a GPU), optional (``pip install -e '.[fast]'`` and a shared libLLVM);
- :mod:`.bruteforce` — :class:`BruteForceBackend`, every ray against every triangle (numba): the slow,
  obviously-correct reference the tests hold the others to;
- :mod:`.cutout` — :class:`~allfreq.visibility.cutout.CutoutBackend`, any of them with rays that pass through the
  holes of cut-out textures (Mitsuba's ``mask``).

:func:`make_backend` builds one by name; ``auto`` is the fastest that works here (:func:`resolve`).

**Ray origin offset.** Shadow rays start at ``x + ε n`` with ``ε = RAY_EPSILON × (scene bounding-box
diagonal)``, ``RAY_EPSILON = 1e-4``. That is far above float32 round-off at the scene's scale (about 1e-7 of the
diagonal) and far below any feature a mesh resolves.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numba as nb
import numpy as np

__all__ = ["RayBackend", "EmbreeBackend", "BruteForceBackend", "MitsubaBackend", "Hits", "make_backend", "resolve",
           "interpolate", "RAY_EPSILON", "BACKENDS", "CHOICES"]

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
    return interpolate_corners(attr, faces[tri], u, v)


def interpolate_corners(attr: np.ndarray, corners: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``(n, ...)``: ``attr (V, ...)`` at the points ``(1 − u − v) a + u b + v c`` of the vertex triples
    ``corners (n, 3)`` ``(a, b, c)``, in the dtype numpy gives ``attr · u``. One pass over the points in a numba
    kernel: the numpy form made six ``(n, ...)`` temporaries and gathered each corner apart, 18–23 ms against
    1.2–1.5 ms for a 640 × 480 frame's 63k hits on a 470k-vertex knot's ``t`` and visibility (8.4 against 0.35 ms
    at 30k vertices; 2026-12-25)."""
    attr = np.asarray(attr)
    flat = np.ascontiguousarray(attr.reshape(attr.shape[0], -1))
    u = np.ascontiguousarray(u)
    out = np.empty((len(corners), flat.shape[1]), dtype=np.result_type(attr.dtype, u.dtype))
    if out.size:
        _interpolate(flat, np.ascontiguousarray(corners), u, np.ascontiguousarray(v), out)
    return out.reshape((len(corners),) + attr.shape[1:])


@nb.njit(parallel=True, cache=True, nogil=True)
def _interpolate(attr, corners, u, v, out):
    for p in nb.prange(corners.shape[0]):
        a, b, c = corners[p, 0], corners[p, 1], corners[p, 2]
        wb, wc = u[p], v[p]
        wa = 1 - wb - wc
        for j in range(attr.shape[1]):
            out[p, j] = attr[a, j] * wa + attr[b, j] * wb + attr[c, j] * wc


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


    @property
    def label(self) -> str:
        """What ran, for the progress bar, ``info`` and the benchmarks (``embree``, ``mitsuba (llvm)``, ...)."""
        return self.name


from .bruteforce import BruteForceBackend  # noqa: E402 - the family, after the interface it implements
from .embree import EmbreeBackend  # noqa: E402
from .mitsuba import MitsubaBackend  # noqa: E402 - imports Mitsuba only when built

BACKENDS = {"embree": EmbreeBackend, "mitsuba": MitsubaBackend, "bruteforce": BruteForceBackend}
#: What ``--backend`` accepts.
CHOICES = ("auto", "embree", "mitsuba", "bruteforce")


def resolve(name: str) -> str:
    """The backend ``name`` stands for: ``auto`` is ``mitsuba`` where a Mitsuba variant works (CUDA first, then
    LLVM; :func:`allfreq.visibility.mitsuba.available_variant`), else ``embree``."""
    if name not in CHOICES:
        from ..errors import SpecError

        raise SpecError(f"unknown ray backend {name!r} (allowed: {', '.join(CHOICES)})")
    if name != "auto":
        return name
    from .mitsuba import available_variant

    return "mitsuba" if available_variant() else "embree"


def make_backend(vertices: np.ndarray, faces: np.ndarray, name: str = "embree",
                 threads: int | None = None, cutouts=None) -> RayBackend:
    """A backend by name (:data:`CHOICES`; ``auto``: :func:`resolve`); with ``cutouts``
    (:class:`allfreq.visibility.cutout.Cutouts`) its rays pass through their holes."""
    backend = BACKENDS[resolve(name)](vertices, faces, threads)
    if cutouts is None:
        return backend
    from .cutout import CutoutBackend

    return CutoutBackend(backend, cutouts)
