"""Mitsuba 3 / Dr.Jit as the ray engine: ``Scene.ray_test`` and ``Scene.ray_intersect_preliminary`` on large
batches, the LLVM variant on the CPU (``llvm_ad_rgb``) or the CUDA one on a GPU (``cuda_ad_rgb``).

The Mitsuba ``Scene`` is built from the same triangles as every other backend, in memory (a ``Mesh`` whose
``vertex_positions`` and ``faces`` are set through ``mi.traverse``): no file round trip. Dr.Jit's LLVM variant
needs a shared libLLVM. :func:`find_libllvm` locates one (``DRJIT_LIBLLVM_PATH``, else the newest Debian
``libLLVM`` under ``/usr/lib``) before Mitsuba is imported.

Barycentrics: Mitsuba's ``prim_uv`` are the weights of the triangle's second and third vertices, as Embree's
``(u, v)`` (:class:`allfreq.visibility.Hits`); the tests hold the two backends to the same hits.
"""

from __future__ import annotations

import glob
import math
import os
import re

import numpy as np

from ..errors import AllfreqError
from . import Hits, RayBackend

#: Variants in the order ``auto`` tries them: the GPU first, then the CPU.
VARIANTS = ("cuda_ad_rgb", "llvm_ad_rgb")
#: Rays per Dr.Jit call: large enough to amortise the kernel launch, small enough for the arrays (7 floats a ray
#: in, 28 bytes) to stay a few hundred MB.
BATCH = 1 << 22

_loaded: dict[str, object] = {}


#: The oldest libLLVM that Dr.Jit is given. Measured: libLLVM 15 (Debian's libllvm15) compiles the ray-casting
#: kernels but aborts the process on Mitsuba's render kernels (``LLVM ERROR: Cannot select: f32 = fmaximum``:
#: its x86 back end cannot lower the ``llvm.maximum`` intrinsic); libLLVM 19 (libllvm19, which ``make``
#: installs) renders them. 16 to 18 were not measured.
MIN_LLVM = 16


def _llvm_version(path: str) -> int:
    m = re.search(r"libLLVM(?:-|\.so\.)(\d+)", os.path.basename(path))
    return int(m.group(1)) if m else 0


def find_libllvm() -> str | None:
    """``DRJIT_LIBLLVM_PATH``, or the newest Debian libLLVM of at least :data:`MIN_LLVM` (None when none is)."""
    if os.environ.get("DRJIT_LIBLLVM_PATH"):
        return os.environ["DRJIT_LIBLLVM_PATH"]
    found = [p for p in glob.glob("/usr/lib/*/libLLVM-*.so*") + glob.glob("/usr/lib/*/libLLVM.so.*")
             if _llvm_version(p) >= MIN_LLVM]
    return max(found, key=lambda p: (_llvm_version(p), p)) if found else None


def load_mitsuba(variant: str = "llvm_ad_rgb"):
    """The ``mitsuba`` module with ``variant`` set, or None when that variant cannot run here (Mitsuba not
    installed, no libLLVM for ``llvm_*``, no CUDA device for ``cuda_*``)."""
    if variant in _loaded:
        mi = _loaded[variant]
        if mi is not None:
            mi.set_variant(variant)
        return mi
    lib = find_libllvm()
    if lib:
        os.environ.setdefault("DRJIT_LIBLLVM_PATH", lib)
    elif variant.startswith("llvm"):  # Dr.Jit's own search could find an older libLLVM, which aborts (MIN_LLVM)
        _loaded[variant] = None
        return None
    try:
        import mitsuba as mi

        mi.set_variant(variant)
        # a variant can be set and still fail at the first kernel (no device, no LLVM): run one
        import drjit as dr

        dr.eval(mi.Float(1.0) + 1.0)
    except (ImportError, AttributeError, RuntimeError, ValueError):
        mi = None
    _loaded[variant] = mi
    return mi


def available_variant() -> str | None:
    """The first of :data:`VARIANTS` that works here, or None."""
    for v in VARIANTS:
        if load_mitsuba(v) is not None:
            return v
    return None


class MitsubaBackend(RayBackend):
    """Mitsuba 3 ``Scene.ray_test`` / ``ray_intersect_preliminary`` (Dr.Jit, LLVM or CUDA).

    Parameters
    ----------
    vertices : (V, 3) float
    faces : (F, 3) int
    threads : int, optional
        Unused: Dr.Jit runs its own thread pool (LLVM) or the GPU.
    variant : str, optional
        ``cuda_ad_rgb`` or ``llvm_ad_rgb``; default the first that works (:func:`available_variant`).
    """

    name = "mitsuba"

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, threads: int | None = None,
                 variant: str | None = None) -> None:
        super().__init__(vertices, faces, threads)
        variant = variant or available_variant()
        mi = load_mitsuba(variant) if variant else None
        if mi is None:
            raise AllfreqError(f"--backend mitsuba: Mitsuba 3 cannot run here ({variant or 'no variant works'}); "
                               "it needs Debian's libllvm19 (make installs it) or a CUDA GPU; or use "
                               "--backend embree")
        self.variant = variant
        self._mi = mi
        mesh = mi.Mesh("allfreq", self.vertices.shape[0], self.faces.shape[0], has_vertex_normals=False,
                       has_vertex_texcoords=False)
        params = mi.traverse(mesh)
        params["vertex_positions"] = mi.Float(self.vertices.reshape(-1))
        params["faces"] = mi.UInt32(self.faces.astype(np.uint32).reshape(-1))
        params.update()
        self._scene = mi.load_dict({"type": "scene", "mesh": mesh})

    @property
    def label(self) -> str:
        return f"mitsuba ({self.variant.split('_')[0]})"

    def _ray(self, o: np.ndarray, d: np.ndarray, tfar: float):
        mi = self._mi
        ray = mi.Ray3f(mi.Point3f(mi.Float(o[:, 0]), mi.Float(o[:, 1]), mi.Float(o[:, 2])),
                       mi.Vector3f(mi.Float(d[:, 0]), mi.Float(d[:, 1]), mi.Float(d[:, 2])))
        if math.isfinite(tfar):
            ray.maxt = mi.Float(np.float32(tfar))
        return ray

    def occluded(self, origins: np.ndarray, directions: np.ndarray, tfar: float = math.inf) -> np.ndarray:
        self._mi.set_variant(self.variant)
        o = np.ascontiguousarray(origins, dtype=np.float32)
        d = np.ascontiguousarray(directions, dtype=np.float32)
        out = np.empty(o.shape[0], dtype=bool)
        for a in range(0, o.shape[0], BATCH):
            b = min(a + BATCH, o.shape[0])
            out[a:b] = np.asarray(self._scene.ray_test(self._ray(o[a:b], d[a:b], tfar)))
        return out

    def intersect(self, origins: np.ndarray, directions: np.ndarray) -> Hits:
        self._mi.set_variant(self.variant)
        o = np.ascontiguousarray(origins, dtype=np.float32)
        d = np.ascontiguousarray(directions, dtype=np.float32)
        n = o.shape[0]
        tri = np.empty(n, dtype=np.int64)
        t = np.empty(n)
        u = np.empty(n)
        v = np.empty(n)
        for a in range(0, n, BATCH):
            b = min(a + BATCH, n)
            pi = self._scene.ray_intersect_preliminary(self._ray(o[a:b], d[a:b], math.inf))
            hit = np.asarray(pi.is_valid())
            tt = np.asarray(pi.t, dtype=np.float64)
            tri[a:b] = np.where(hit, np.asarray(pi.prim_index, dtype=np.int64), -1)
            t[a:b] = np.where(hit, tt, np.inf)
            uv = np.asarray(pi.prim_uv)
            uv = uv.reshape(2, -1) if uv.shape[0] == 2 else uv.reshape(-1, 2).T
            u[a:b] = np.where(hit, uv[0], 0.0)
            v[a:b] = np.where(hit, uv[1], 0.0)
        return Hits(tri, t, u, v)
