"""``allfreq precompute``: scene → factorizations → streamed, resumable transport → ``.prt`` file.

The vertices of every object are processed in chunks. While the numba kernel shades chunk ``i`` (light maps,
Haar, selection), a worker thread generates and casts the rays of chunk ``i + 1``. Both stages release the GIL
and use every core. Each finished chunk is saved atomically in ``OUT.prt.partial/``. Interrupting the run
(Ctrl-C, a kill) loses at most the chunks in flight: rerunning the same command continues from the saved ones
(the settings and the scene's content hash must match). The final file is assembled, written to a temporary
name and renamed; then the partial folder is removed.
"""

from __future__ import annotations

import concurrent.futures as cf
import hashlib
import json
import math
import os
import shutil
import sys
import threading
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from . import bounce as bounce_mod
from . import brdf as brdf_mod
from . import brdftable
from . import compress as compress_mod
from . import factor as factor_mod
from . import refine as refine_mod
from . import sharp as sharp_mod
from . import texture as texture_mod
from ._fileutil import atomic_path
from ._version import __version__
from .brdf.parts import ColourParts
from .envmap import check_cube_size
from .errors import AllfreqError, SpecError
from .formats import load_scene
from .prt import PRT_VERSION, ObjectData, PRTFile, dequantize, write_prt
from .scene import Scene, SceneObject
from .transport import RayBuffers, bytes_per_vertex, cast_chunk, quantize_q8, shade_chunk, visibility_bits
from .viewside import LOBE_LIMIT_DEGREES, lobe_weight, lobe_window
from .visibility import CHOICES as BACKEND_CHOICES
from .visibility import RAY_EPSILON, make_backend, resolve
from .visibility.cutout import Cutouts

__all__ = ["Settings", "precompute", "Interrupted", "effective_terms"]

#: Fewest coefficients an object keeps when its visibility bits come out of the budget (``--budget equal``).
MIN_KEEP = 8
#: ... and the share of ``--keep`` it keeps at least: the bits come out of the budget down to half of N and are
#: added beyond that (a Lambertian object at K = 1 keeps 64 of 128 with 6 × 32 × 32 bits, docs/glossy.md).
MIN_KEEP_FRACTION = 0.5
#: The glossy representations (docs/glossy.md); ``lobe`` is ``split`` with a per-pixel window for near-mirror
#: lobes (:func:`allfreq.viewside.shade_lobe`).
GLOSSY_MODES = ("split", "separable", "lobe")
#: The light under which ``--compress cpca`` measures the error it adds (``meta["compress"]["error"]``) and its
#: wavelet terms (the run time's default M)
COMPRESS_CHECK_LIGHT = "builtin:studio"
COMPRESS_CHECK_TERMS = 200
#: :func:`peak_memory`'s terms, measured 2026-12-24 on the glossy knot (30k to 470k vertices, cube 32, K = 4,
#: one bounce, this machine's Mitsuba LLVM engine): the interpreter, its libraries and JIT caches; per vertex, the
#: scene's meshes, their copies and the ray engine's hierarchy; per vertex in the bounce pass, the kernel's
#: frames, faces, albedo and face normals beside its transport rows (float32 and int32 since 2026-12-25: 650 → 160
#: bytes, a 470k knot's bounce phase at 1.17 GB); the file's write, a compressed copy of each array beside the
#: arrays (a factor on the stored bytes).
PROCESS_BYTES = 420_000_000
GEOMETRY_BYTES = 450
BOUNCE_VERTEX_BYTES = 160
#: The compression's error check (``_compress``): the exact and compressed ``t`` and the tint, ``(V, K, 3)`` in
#: float64, float32 and float32, bytes a vertex and term; and its blocks of 4,096 rows gathered against the light
#: (four ``(4096, K, N, 3)`` float64 temporaries), bytes a coefficient of a row. Measured: a 200k knot's compression
#: peaked at 1.06 GB, 10 MB over the estimate without them.
COMPRESS_VERTEX_BYTES = 48
COMPRESS_BLOCK_BYTES = 4 * 4096 * 3 * 8
WRITE_FACTOR = 1.1
#: ``--max-memory``'s default: this share of the machine's physical memory (the rest for the system and what
#: else runs).
MEMORY_SHARE = 0.75
#: How a texture through a material's colour parts meets the transport (:attr:`Settings.textured_tail`).
TEXTURED_TAILS = ("split", "ratio")


class LobeTail(brdf_mod.BRDF):
    """A BRDF's tail outside its lobe's window, ``(1 − w) f`` (:func:`allfreq.viewside.lobe_weight`): what the
    transport of a ``--glossy lobe`` object holds; the window's part is shaded per pixel."""

    type_name = "lobe_tail"

    def __init__(self, model: brdf_mod.BRDF, window: float) -> None:
        self.model, self.window = model, float(window)
        self.spec = dict(model.spec)
        self.reciprocal = model.reciprocal  # w is symmetric in ωi, ωo

    @property
    def isotropic(self) -> bool:
        return self.model.isotropic  # w depends on the angle to the mirror direction alone

    def eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        wi, wo = np.asarray(wi, np.float64), np.asarray(wo, np.float64)
        return self.model.eval(wi, wo) * (1.0 - lobe_weight(wi, wo, self.window))[..., None]


#: The default refinement budget adds at most max(REFINE_EXTRA, a quarter of the input) vertices.
REFINE_EXTRA = 20_000

#: Singular values below this fraction of the first add nothing: such terms are dropped (Lambert keeps one).
RANK_TOL = 1e-6

#: An anisotropic ``roughconductor`` with sharp lights takes this many times ``--terms``: its lobe has no window
#: (the three-angle table, which sizes and samples one, fits isotropic models only), so the terms carry its sharp
#: lobe under the smooth rest of the light. Issue 42's blob (α_u 0.1, α_v 0.3) under the horizon map against
#: ``reference --per-pixel`` (2026-12-25): 8.5% at K = 4, 8.4% at 6, 5.0% at 8 (target 8%); its transport's
#: bytes and light change double.
ANISO_TERMS = 2
#: ... but not beyond this many (the page's vertex attributes hold 8 ``t_k``, viewer.js ``MAX_K``), unless
#: ``--terms`` asks for more itself.
ANISO_MAX_TERMS = 8


class Interrupted(AllfreqError):
    """The run was interrupted; the finished chunks are kept for a resume (CLI exit code 130, as for Ctrl-C)."""

    exit_code = 130
    prefix = "allfreq: "


@dataclass
class Settings:
    """Precomputation settings (the CLI flags), with the defaults of issue 4."""

    cube: int = 32
    terms: int = 4
    keep: int = 128
    supersample: int = 1
    storage: str = "f16"
    #: the ray engine (:data:`allfreq.visibility.CHOICES`): ``auto`` is Mitsuba 3 where a variant works (CUDA, then
    #: LLVM), else Embree; the file records the one that ran
    backend: str = "auto"
    brdf_resolution: int = 32
    #: ``lobe`` (default: ``split`` plus, for near-mirror lobes, a per-pixel window about the mirror direction,
    #: :func:`allfreq.viewside.shade_lobe`; objects with wider lobes are exactly ``split``), ``split``
    #: (non-negative factorization + sharp lights, docs/glossy.md) or ``separable`` (the K-term SVD of Wang et al.
    #: 2004 alone)
    glossy: str = "lobe"
    #: ``lobe``: lobes wider than this (degrees, by :func:`allfreq.viewside.lobe_window`'s rule) take no window
    #: (default :data:`allfreq.viewside.LOBE_LIMIT_DEGREES`, 60: GGX α up to about 0.22). 85 gives GGX α 0.3 a
    #: window too: 18% -> 5% from Mitsuba under a high-contrast map, at the window's costs (docs/glossy.md)
    lobe_limit: float = LOBE_LIMIT_DEGREES
    #: face resolution of the visibility bits stored for the sharp lights (``split`` only; at most ``cube``).
    #: 32: the sun-shadow edges of 6 × 16 × 16 bits were most of the error against Mitsuba (docs/glossy.md)
    vis_cube: int = 32
    #: which objects take the sharp lights (``split`` only): ``glossy`` (isotropic, non-Lambertian materials) or
    #: ``all`` (Lambertian ones too: their sun then leaves the transport for the visibility bits)
    sharp_objects: str = "all"
    #: ``equal`` (default): an object with visibility bits keeps that many fewer transport coefficients per term,
    #: so a vertex stores no more bytes than with ``--glossy separable``; ``add``: the bits come on top
    budget: str = "equal"
    #: one-bounce interreflection (allfreq.bounce): 0 = direct light only, 1 = direct + one bounce; None: what the
    #: scene file asks for (a Mitsuba integrator, :attr:`allfreq.scene.Scene.bounces`), 1 where it does not say
    bounces: int | None = None
    #: bounce rays per vertex (a square number: a stratified m × m grid)
    bounce_rays: int = bounce_mod.DEFAULT_RAYS
    #: weight of a bounce coefficient against a direct one in the joint top-N selection of an object with sharp
    #: lights (its direct part meets only the smooth rest of the light, its bounce part all of it)
    bounce_weight: float = bounce_mod.DEFAULT_WEIGHT
    #: receiver refinement (allfreq.refine): ``auto`` splits the edges of coarse objects where the transport
    #: changes, ``off`` keeps the input meshes
    refine: str = "auto"
    #: total vertex budget with refinement; 0: the input's count plus max(20,000, a quarter of it)
    max_vertices: int = 0
    #: relative transport difference along an edge above which it is split
    refine_threshold: float = refine_mod.DEFAULT_THRESHOLD
    chunk: int = 2048
    memory_mb: int = 1024
    #: the bound on the whole run's peak memory in MB (:func:`peak_memory`), refused up front where the estimate
    #: exceeds it; 0: :data:`MEMORY_SHARE` of this machine
    max_memory_mb: int = 0
    #: how the transport of a material textured through its colour parts (``plastic``, glTF's ``pbr``,
    #: :mod:`allfreq.brdf.parts`) holds the texture: ``split`` (every part its own view maps over shared light
    #: maps: exact per colour, the bytes of an untextured object) or ``ratio`` (the material at the texture's mean,
    #: scaled per pixel by texel / mean); the per-pixel terms sum the parts either way (docs/textures.md)
    textured_tail: str = "split"
    #: the transport as stored (:mod:`allfreq.compress`): ``none`` (every vertex its rows), ``cpca`` (clustered
    #: PCA: each cluster's mean and principal vectors, each vertex its weights) or ``auto`` (cpca for the objects
    #: of at least :data:`allfreq.compress.AUTO_VERTICES` vertices, where it adds under half a point of error)
    compress: str = "auto"
    #: ``cpca``: vertices per cluster, principal vectors per cluster and term, coefficients kept per vector
    cpca_cluster: int = compress_mod.CLUSTER
    cpca_basis: int = compress_mod.BASIS
    cpca_keep: int = compress_mod.KEEP

    def validate(self) -> Settings:
        check_cube_size(self.cube, "--cube")
        if not 1 <= self.terms <= 64:
            raise SpecError(f"--terms {self.terms} is out of range (allowed: 1 to 64)")
        if not 1 <= self.keep <= 6 * self.cube * self.cube:
            raise SpecError(f"--keep {self.keep} is out of range (allowed: 1 to {6 * self.cube ** 2} at --cube "
                            f"{self.cube})")
        if not 1 <= self.supersample <= 8:
            raise SpecError(f"--supersample {self.supersample} is out of range (allowed: 1 to 8)")
        if self.storage not in ("f16", "q8"):
            raise SpecError(f"--storage {self.storage!r} is not allowed (allowed: f16, q8)")
        if not 8 <= self.brdf_resolution <= 64:
            raise SpecError(f"--brdf-resolution {self.brdf_resolution} is out of range (allowed: 8 to 64)")
        if self.glossy not in GLOSSY_MODES:
            raise SpecError(f"--glossy {self.glossy!r} is not allowed (allowed: {', '.join(GLOSSY_MODES)})")
        if not (math.isfinite(self.lobe_limit) and 0.0 < self.lobe_limit <= 180.0):
            raise SpecError(f"--lobe-limit {self.lobe_limit} is out of range (allowed: above 0, up to 180 degrees)")
        if self.budget not in ("equal", "add"):
            raise SpecError(f"--budget {self.budget!r} is not allowed (allowed: equal, add)")
        if self.sharp_objects not in ("glossy", "all"):
            raise SpecError(f"--sharp-objects {self.sharp_objects!r} is not allowed (allowed: glossy, all)")
        if self.vis_cube not in (4, 8, 16, 32, 64):
            raise SpecError(f"--vis-cube {self.vis_cube} is not allowed (allowed: 4, 8, 16, 32, 64)")
        self.vis_cube = min(self.vis_cube, self.cube)  # never finer than the transport's own rays
        if self.bounces not in (None, 0, 1):
            raise SpecError(f"--bounces {self.bounces} is not allowed (allowed: 0, 1)")
        if self.backend not in BACKEND_CHOICES:
            raise SpecError(f"--backend {self.backend!r} is not allowed (allowed: {', '.join(BACKEND_CHOICES)})")
        m = math.isqrt(max(self.bounce_rays, 0))
        if m * m != self.bounce_rays or not 16 <= self.bounce_rays <= 4096:
            raise SpecError(f"--bounce-rays {self.bounce_rays} must be a square number from 16 to 4096 "
                            "(a stratified m × m grid)")
        if not (math.isfinite(self.bounce_weight) and 1.0 <= self.bounce_weight <= 1000.0):
            raise SpecError(f"--bounce-weight {self.bounce_weight} is out of range (allowed: 1 to 1000)")
        if self.textured_tail not in TEXTURED_TAILS:
            raise SpecError(f"--textured-tail {self.textured_tail!r} is not allowed (allowed: "
                            f"{', '.join(TEXTURED_TAILS)})")
        if self.compress not in compress_mod.CHOICES:
            raise SpecError(f"--compress {self.compress!r} is not allowed (allowed: {', '.join(compress_mod.CHOICES)})")
        if not (2 <= self.cpca_cluster <= 65536 and 1 <= self.cpca_basis <= 64
                and 1 <= self.cpca_keep <= 12 * self.cube ** 2):
            raise SpecError(f"--cpca {self.cpca_cluster},{self.cpca_basis},{self.cpca_keep} is out of range (allowed: "
                            f"2 to 65536 vertices a cluster, 1 to 64 vectors, 1 to {12 * self.cube ** 2} coefficients)")
        if self.refine not in ("auto", "off"):
            raise SpecError(f"--refine {self.refine!r} is not allowed (allowed: auto, off)")
        if self.max_vertices < 0:
            raise SpecError(f"--max-vertices {self.max_vertices} must be positive (0: automatic)")
        if not (math.isfinite(self.refine_threshold) and self.refine_threshold > 0):
            raise SpecError(f"--refine-threshold {self.refine_threshold} must be a positive number")
        if self.chunk < 1 or self.memory_mb < 16:
            raise SpecError("--chunk must be at least 1 and --memory at least 16 MB")
        if self.max_memory_mb < 0:
            raise SpecError(f"--max-memory {self.max_memory_mb} MB must be positive (0: automatic)")
        return self


def effective_terms(fac: factor_mod.Factorization, k: int) -> int:
    """How many of the first ``k`` terms carry energy (singular value above ``RANK_TOL`` of the first)."""
    s = fac.singular_values
    if s.size == 0 or s[0] <= 0:
        return 1
    return max(1, min(k, int(np.sum(s[:k] > RANK_TOL * s[0]))))


def _object_keep(cfg: Settings, terms: int, bits: bool) -> int:
    """Coefficients kept per transport vector of an object: ``--keep`` (at most 6 n²), less, with ``--budget
    equal``, the coefficients whose bytes its visibility bits take (so a vertex's storage does not grow)."""
    keep = min(cfg.keep, 6 * cfg.cube * cfg.cube)
    if not bits or cfg.budget == "add":
        return keep
    per_coef = _index_dtype(cfg.cube, cfg.bounces).itemsize + (2 if cfg.storage == "f16" else 1)
    bits_bytes = max(1, 6 * cfg.vis_cube * cfg.vis_cube // 8)
    return max(min(keep, MIN_KEEP), int(keep * MIN_KEEP_FRACTION), keep - math.ceil(bits_bytes / (terms * per_coef)))


def physical_memory() -> int:
    """This machine's physical memory in bytes (0 where the system does not say)."""
    try:
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return 0


def peak_memory(cfg: Settings, objects: list[tuple[int, int, int, bool]], chunk: int) -> dict[str, int]:
    """The precompute's peak resident memory in bytes, by phase, from its settings and sizes alone.

    ``objects``: per object ``(vertices, K, N, sharp)`` after refinement (N the coefficients kept a term,
    ``sharp`` whether it stores visibility bits). With ``V`` the vertices, ``R = K N (i + v)`` a vertex's rows
    (``i`` the index's bytes, 2 or 4; ``v`` the value's, 2 for f16, 1 + a float32 scale a term for q8),
    ``B = 6 n_vis² / 8`` its visibility bits, ``E = 4 K`` its energies, ``T = 12 K`` its bounce tint and ``P`` a
    compressed object's clusters (:func:`allfreq.compress.memory_bytes`); "packed" are the objects
    ``--compress`` stores as clusters, whose rows are read from their chunk files a cluster at a time::

        direct   2 · chunk · bytes_per_vertex(n, S, K, keep)     (two chunks in flight; the rows go to files)
        bounce   V (K N (i + 1) + 8 K + BOUNCE_VERTEX_BYTES)      (the kernel's copy: 8-bit values, a step and a
                                                                   response a row; the bits wait in their files)
        compress Σ_packed V (E + T + COMPRESS_VERTEX_BYTES K) + P + Σ_other V (R + B + E + T)
                 + COMPRESS_BLOCK_BYTES · K N                       (the fit, its error check, its blocks)
        write    WRITE_FACTOR · (Σ_packed V (E + T) + P + Σ_other V (R + B + E + T)) + Σ_packed V B
                 (the file's arrays; a packed object's bits stream into it from their files, and are read whole
                 for the returned file after it)
        peak     PROCESS_BYTES + GEOMETRY_BYTES · V + max(phases)

    The direct pass, the refinement and the assembly keep no chunk in memory (each is read back from its file),
    so only the bounce, the compression and the write grow with the mesh. With a Dask cluster the rows are
    gathered in memory, as ``Σ_other`` counts them.
    """
    idx_b = _index_dtype(cfg.cube, cfg.bounces or 0).itemsize
    val_b = 2 if cfg.storage == "f16" else 1
    total = sum(v for v, _, _, _ in objects)
    kmax = max(k for _, k, _, _ in objects)
    nmax = max(nk for _, _, nk, _ in objects)
    bits = 6 * cfg.vis_cube * cfg.vis_cube // 8
    tint = 12 if cfg.bounces else 0

    def rows(k, nk):
        return k * nk * (idx_b + val_b) + (4 * k if cfg.storage == "q8" else 0)

    def packs(v):
        return compress_mod.compresses(cfg.compress, v)

    phases = {"direct": 2 * chunk * bytes_per_vertex(cfg.cube, cfg.supersample, kmax, min(cfg.keep, 6 * cfg.cube ** 2))}
    if cfg.bounces:
        phases["bounce"] = total * (kmax * nmax * (idx_b + 1) + 8 * kmax + BOUNCE_VERTEX_BYTES)
    other = sum(v * (rows(k, nk) + (bits if sharp else 0) + (4 + tint) * k)
                for v, k, nk, sharp in objects if not packs(v))
    clusters = sum(compress_mod.memory_bytes(v, k, cfg.cpca_cluster, cfg.cpca_basis, cfg.cpca_keep)
                   for v, k, _, _ in objects if packs(v))
    packed = [(v, k, nk, sharp) for v, k, nk, sharp in objects if packs(v)]
    if packed:  # the fit's clusters, its error check's t and blocks (the rows stay in their files)
        phases["compress"] = (other + clusters + COMPRESS_BLOCK_BYTES * kmax * nmax
                              + sum(v * (4 + tint + COMPRESS_VERTEX_BYTES) * k for v, k, _, _ in packed))
    # a packed object's bits stream from their files into the file, then are read whole for the returned file
    # (when the write's copies are gone)
    phases["write"] = int(WRITE_FACTOR * (other + clusters + sum(v * (4 + tint) * k for v, k, _, _ in packed))
                          + sum(v * bits for v, _, _, sharp in packed if sharp))
    phases = {k: int(v) for k, v in phases.items()}
    phases["peak"] = PROCESS_BYTES + GEOMETRY_BYTES * total + max(phases.values())
    return phases


def _memory_limit(cfg: Settings) -> int:
    """``--max-memory`` in bytes: the setting, else :data:`MEMORY_SHARE` of the machine (0: no limit known)."""
    if cfg.max_memory_mb:
        return cfg.max_memory_mb * 1_000_000
    return int(MEMORY_SHARE * physical_memory())


def _index_dtype(cube: int, bounces: int = 0) -> np.dtype:
    """uint16 while every index fits: ``6 n²`` direct coefficients, twice that with bounce coefficients."""
    return np.dtype(np.uint16) if (1 + min(bounces, 1)) * 6 * cube * cube <= 65536 else np.dtype(np.uint32)


def _encode(values: np.ndarray, storage: str) -> tuple[np.ndarray, np.ndarray | None, float, float]:
    """Stored values (+ per-row scale for q8) and the squared error / squared norm of the encoding."""
    if storage == "f16":
        stored = values.astype(np.float16)
        back = stored.astype(np.float32)
        scale = None
    else:
        stored, scale = quantize_q8(values)
        back = dequantize(stored, scale)
    diff = (back - values).reshape(-1)
    flat = values.reshape(-1)
    return stored, scale, float(np.dot(diff, diff)), float(np.dot(flat, flat))


#: The resume manifest's elapsed time is written at most this often (seconds): once a chunk cost 1 ms of 26 for a
#: scene of 1,000 small objects; a resume then counts at most this much less time.
MANIFEST_SECONDS = 2.0


def _save_chunk(path: Path, data: dict[str, np.ndarray]) -> None:
    """One finished chunk's arrays, written atomically (a resume never sees half a file)."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, **data)


class _ChunkStore:
    """Takes each finished chunk, from this process or a worker: saves it at once (a resume starts from it; the
    assembly reads it back, so no chunk stays in memory: :func:`peak_memory`), counts its rays, records the time
    and moves the progress bar."""

    def __init__(self, chunk_file, save_manifest, bar, rate=None) -> None:
        self.chunk_file, self.save_manifest, self.bar, self.rate = chunk_file, save_manifest, bar, rate
        self.rays = 0
        self.t0 = time.perf_counter()
        self._saved = -math.inf  # when the manifest's time was last written

    def __call__(self, w: tuple[int, int, int], data: dict[str, np.ndarray]) -> None:
        _save_chunk(self.chunk_file(w), data)
        self.rays += int(data["rays"])
        elapsed = time.perf_counter() - self.t0
        if elapsed - self._saved >= MANIFEST_SECONDS:
            self.save_manifest(elapsed)
            self._saved = elapsed
        self.bar.update(w[2] - w[1])
        if self.rate is not None:
            self.bar.set_postfix_str(self.rate(self.rays, elapsed))


class _TimedRays:
    """A ray backend that adds up the seconds its casts take (``stats["ray_s"]``, this process's only): the
    precompute's wall time against its ray casting says what the rest costs (issue 41: a scene of many small
    objects took 10× its rays)."""

    def __init__(self, backend, seconds: float = 0.0) -> None:
        self._backend, self.seconds = backend, seconds
        self._lock = threading.Lock()

    def __getattr__(self, name: str):
        if name.startswith("_"):  # (not there yet while unpickling)
            raise AttributeError(name)
        return getattr(self._backend, name)

    def _timed(self, call, *args, **kwargs):
        t0 = time.perf_counter()
        try:
            return call(*args, **kwargs)
        finally:
            with self._lock:
                self.seconds += time.perf_counter() - t0

    def occluded(self, *args, **kwargs):
        return self._timed(self._backend.occluded, *args, **kwargs)

    def intersect(self, *args, **kwargs):
        return self._timed(self._backend.intersect, *args, **kwargs)


def _ranges(i: int, start: int, stop: int, chunk: int) -> list[tuple[int, int, int]]:
    """Work items ``(object, a, b)`` covering object ``i``'s vertices ``start:stop`` in chunks."""
    return [(i, a, min(a + chunk, stop)) for a in range(start, stop, chunk)]


def _with_meshes(sc: Scene, meshes: list) -> Scene:
    """``sc`` with its objects' meshes replaced (refined): the merged arrays and ranges rebuilt."""
    objs = [SceneObject(o.name, m, o.brdf, o.material_source, textures=list(o.textures))
            for o, m in zip(sc.objects, meshes, strict=True)]
    return Scene(objs, sc.source, list(sc.notes), sc.environment, list(sc.views), sc.bounces)


def _object_array(work: list, i: int, chunk_file, name: str) -> np.ndarray:
    """Object ``i``'s array ``name``, its chunks' rows read from their files one at a time into one array (no list
    of parts beside the whole: one copy in memory, :func:`peak_memory`)."""
    mine = [w for w in work if w[0] == i]
    out = None
    row = 0
    for w in mine:
        with np.load(chunk_file(w)) as z:
            part = z[name]
        if out is None:
            out = np.empty((sum(b - a for _, a, b in mine),) + part.shape[1:], part.dtype)
        out[row:row + part.shape[0]] = part
        row += part.shape[0]
    return out


def _object_parts(work: list, i: int, chunk_file, names: tuple[str, ...] | None = None) -> list[dict[str, np.ndarray]]:
    """Object ``i``'s chunks in order, read from their files (only the arrays ``names``, default all)."""
    parts = []
    for w in work:
        if w[0] == i:
            with np.load(chunk_file(w)) as z:
                parts.append({k: z[k] for k in (z.files if names is None else names) if k in z.files})
    return parts


def _direct_blocks(work: list, i: int, chunk_file, storage: str) -> bounce_mod.DirectBlocks:
    """Object ``i``'s direct rows as :class:`allfreq.bounce.DirectBlocks`: its chunk files read in order, values
    dequantized to float32."""
    mine = [w for w in work if w[0] == i]
    with np.load(chunk_file(mine[0])) as z:
        first = z["index"]

    def blocks():
        for w in mine:
            yield (w[1], *_chunk_rows(chunk_file(w), storage))

    return bounce_mod.DirectBlocks((sum(b - a for _, a, b in mine),) + first.shape[1:], first.dtype, blocks)


class _ChunkRows:
    """One object's transport rows left in its chunk files (``index`` or ``value``; 8-bit values come dequantized
    to float32), read a block at a time: ``shape (V, K, N)``, ``dtype``, ``nbytes`` (as stored), and
    ``rows[sel, k]`` (``sel`` a sorted index array, as :func:`allfreq.compress.fit` reads a cluster) or
    ``rows[a:b]``. The files last read stay open in memory (:data:`ROW_FILES_HELD`), so a cluster that straddles
    two chunks, read once a term, loads each once. :func:`_compress` reads a cluster-ordered object's rows this
    way and so never holds them whole (:func:`peak_memory`)."""

    def __init__(self, spans: list[tuple[int, int, Path]], name: str, storage: str, shape: tuple, dtype,
                 cache: dict) -> None:
        self.spans, self.name, self.storage, self.cache = spans, name, storage, cache
        self.starts = np.array([a for a, _, _ in spans] + [spans[-1][1] if spans else 0], np.int64)
        self.shape, self.dtype = tuple(shape), np.dtype(dtype)
        stored = 1 if name == "value" and storage == "q8" else self.dtype.itemsize
        self.nbytes = int(np.prod(self.shape)) * stored

    def _chunk(self, j: int) -> np.ndarray:
        key = (j, self.name)
        if key not in self.cache:
            while len(self.cache) >= 2 * ROW_FILES_HELD:
                self.cache.pop(next(iter(self.cache)))
            with np.load(self.spans[j][2]) as z:
                arr = z[self.name]
                if self.name == "value":
                    arr = dequantize(arr, z["scale"] if self.storage == "q8" else None)
            self.cache[key] = arr
        return self.cache[key]

    def _block(self, a: int, b: int) -> np.ndarray:
        j0 = int(np.searchsorted(self.starts, a, side="right")) - 1
        parts = []
        j = j0
        while j < len(self.spans) and self.spans[j][0] < b:
            s0 = self.spans[j][0]
            parts.append(self._chunk(j)[max(a, s0) - s0:min(b, self.spans[j][1]) - s0])
            j += 1
        return parts[0] if len(parts) == 1 else np.concatenate(parts)

    def __getitem__(self, key):
        if isinstance(key, slice):
            a, b, _ = key.indices(self.shape[0])
            return self._block(a, b)
        sel, k = key
        sel = np.asarray(sel, np.int64)
        if not sel.size:
            return np.zeros((0,) + self.shape[2:], self.dtype)
        a = int(sel.min())
        return self._block(a, int(sel.max()) + 1)[sel - a, k]


#: Chunk files a :class:`_ChunkRows` pair keeps in memory (their index and values).
ROW_FILES_HELD = 2


def _lazy_rows(work: list, i: int, chunk_file, storage: str) -> tuple[_ChunkRows, _ChunkRows]:
    """Object ``i``'s ``index`` and ``value`` as :class:`_ChunkRows` over its chunk files (one cache for both)."""
    cache: dict = {}
    return (_lazy_array(work, i, chunk_file, "index", storage, cache),
            _lazy_array(work, i, chunk_file, "value", storage, cache))


def _lazy_array(work: list, i: int, chunk_file, name: str, storage: str = "f16",
                cache: dict | None = None) -> _ChunkRows:
    """Object ``i``'s per-vertex array ``name`` over its chunk files (:class:`_ChunkRows`; 8-bit values read as
    float32)."""
    spans = [(w[1], w[2], chunk_file(w)) for w in work if w[0] == i]
    with np.load(spans[0][2]) as z:
        shape, dt = z[name].shape[1:], z[name].dtype
    if name == "value" and storage == "q8":
        dt = np.dtype(np.float32)
    return _ChunkRows(spans, name, storage, (spans[-1][1] - spans[0][0],) + shape, dt, {} if cache is None else cache)


def _chunk_rows(path: Path, storage: str) -> tuple[np.ndarray, np.ndarray]:
    """A chunk file's ``(index, values as float32)``."""
    with np.load(path) as z:
        return z["index"], dequantize(z["value"], z["scale"] if storage == "q8" else None)


@dataclass
class _PassContext:
    """What a chunk of one pass needs, wherever it runs: broadcast once to every Dask worker (allfreq.cluster).

    ``vertices``/``faces`` are the triangles the ray engine is built on; ``meshes`` each object's
    ``(vertices, normals, tangents)``. The bounce pass adds its light maps and every object's direct transport
    as stored (``(index, value, scale)``: the compact form travels; each worker builds the bounce kernel's scene
    arrays from it once, :func:`allfreq.bounce.scene_arrays`).
    """

    token: str
    vertices: np.ndarray
    faces: np.ndarray
    meshes: list[tuple[np.ndarray, np.ndarray, np.ndarray]]
    facs: list
    sharp: list[bool]
    keep_of: list[int]
    cfg: Settings
    eps: float
    idx_dtype: str
    lmaps: list | None = None
    direct: list | None = None
    #: the bounce pass: ``(V, P, 3)`` per-vertex weights of the view maps (textured surfaces, colour parts:
    #: :func:`allfreq.bounce.vertex_albedo`), or None
    albedo: np.ndarray | None = None
    #: the cut-outs of ``faces`` (:class:`allfreq.visibility.cutout.Cutouts`), or None
    cutouts: Any = None
    #: this process's ``(ray engine, scene arrays)``, when the chunks run here (never sent to a worker)
    local: Any = None
    #: where the scene arrays were made from the chunk files: ``(object, start, stop)`` → that direct chunk's
    #: ``(index, float32 values)`` as stored (the scene arrays hold them rounded to 8 bits)
    chunk_rows: Any = None

    def __getstate__(self) -> dict[str, Any]:
        return {k: v for k, v in self.__dict__.items() if k not in ("local", "chunk_rows")} | {"local": None,
                                                                                              "chunk_rows": None}

    def values(self, i: int, a: int, b: int) -> np.ndarray:
        """Object ``i``'s direct transport values of vertices ``a:b``, dequantized (float32)."""
        _, value, scale = self.direct[i]
        return dequantize(value[a:b], None if scale is None else scale[a:b])

    def direct_rows(self, i: int, a: int, b: int) -> tuple[np.ndarray, np.ndarray]:
        """Object ``i``'s direct ``(index, float32 values)`` of vertices ``a:b``: from the stored rows, or, where
        this process's scene arrays were made from the chunk files, from that chunk's file."""
        if self.direct is not None:
            return self.direct[i][0][a:b], self.values(i, a, b)
        return self.chunk_rows((i, a, b))

    def scene_arrays(self, blocks: list | None = None) -> dict:
        """The bounce kernel's scene arrays from the stored direct rows, or from ``blocks`` (one
        :class:`allfreq.bounce.DirectBlocks` an object, read from the chunk files: then :meth:`direct_rows`
        reads a chunk's rows back from the arrays)."""
        ranges, v0 = [], 0
        for vertices, _, _ in self.meshes:
            ranges.append((v0, v0 + vertices.shape[0]))
            v0 += vertices.shape[0]
        if blocks is None:  # the stored rows, dequantized a block at a time
            blocks = [bounce_mod.DirectBlocks(d[0].shape, d[0].dtype, lambda i=i, d=d: (
                (c, d[0][c:c + 65536], self.values(i, c, c + 65536)) for c in range(0, d[0].shape[0], 65536)))
                for i, d in enumerate(self.direct)]
        direct = [(r, f, bl, None) for r, f, bl in zip(ranges, self.facs, blocks, strict=True)]
        return bounce_mod.scene_arrays(np.concatenate([m[0] for m in self.meshes]),
                                       np.concatenate([m[1] for m in self.meshes]),
                                       np.concatenate([m[2] for m in self.meshes]), self.faces, direct, self.cfg.cube,
                                       self.albedo)

    def resources(self) -> tuple[Any, dict | None]:
        """``(ray engine, bounce scene arrays or None)``: this process's, or built once per worker process."""
        if self.local is not None:
            return self.local
        from .cluster import worker_context

        return worker_context(self.token, lambda: (make_backend(self.vertices, self.faces, self.cfg.backend,
                                                                cutouts=self.cutouts),
                                                   self.scene_arrays() if self.direct is not None else None))


def _direct_context(token: str, sc: Scene, geometry, facs, tables, keep_of, cfg: Settings, eps: float,
                    idx_dtype) -> _PassContext:
    """The direct pass's context: ``geometry`` is the ``(vertices, faces)`` this process's ray engine holds (the
    chunks here cast with that engine directly, not through :meth:`_PassContext.resources`)."""
    return _PassContext(token, geometry[0], geometry[1],
                        [(o.mesh.vertices, o.mesh.normals, o.mesh.tangents) for o in sc.objects], facs,
                        [t is not None for t in tables], keep_of, cfg, eps, np.dtype(idx_dtype).name,
                        cutouts=geometry[2] if len(geometry) > 2 else None)


def _cutouts(sc: Scene):
    """The scene's cut-out triangles (objects with an ``opacity`` texture, :mod:`allfreq.visibility.cutout`)."""
    return Cutouts.of(sc.faces, sc.uvs, [(o.face_range, o.textures) for o in sc.objects])


def _shade_direct(ctx: _PassContext, w: tuple[int, int, int], rays) -> dict[str, np.ndarray]:
    """A direct chunk's stored arrays from its cast rays: the transport kernel, the encoding, the visibility bits."""
    i, a, b = w
    cfg, n = ctx.cfg, ctx.cfg.cube
    _, normals, tangents = ctx.meshes[i]
    res = shade_chunk(rays, normals[a:b], tangents[a:b], ctx.facs[i], n, ctx.keep_of[i], cfg.supersample)
    stored, scale, err, norm = _encode(res.values, cfg.storage)
    vis = (visibility_bits(rays, normals[a:b], n, cfg.supersample, cfg.vis_cube)
           if ctx.sharp[i] else np.zeros((0, 0), np.uint8))
    return {"index": res.indices.astype(ctx.idx_dtype), "value": stored, "vis": vis,
            "scale": scale if scale is not None else np.zeros(0, np.float32),
            "energy": res.energy_kept, "rays": np.int64(res.rays), "err": np.float64(err), "norm": np.float64(norm)}


def _direct_task(ctx: _PassContext, w: tuple[int, int, int]) -> dict[str, np.ndarray]:
    """One direct chunk on a Dask worker: cast its rays on the worker's engine, then shade it."""
    i, a, b = w
    vertices, normals, _ = ctx.meshes[i]
    rays = cast_chunk(ctx.resources()[0], vertices[a:b], normals[a:b], ctx.cfg.cube, ctx.cfg.supersample, ctx.eps)
    return _shade_direct(ctx, w, rays)


def _bounce_task(ctx: _PassContext, w: tuple[int, int, int]) -> dict[str, np.ndarray]:
    """One bounce chunk (the same wherever it runs: its rays are seeded by the chunk)."""
    i, a, b = w
    cfg = ctx.cfg
    vertices, normals, tangents = ctx.meshes[i]
    rng = np.random.default_rng([cfg.bounce_rays, i, a])  # per chunk: a resume draws the same rays
    backend, arrays = ctx.resources()
    d_index, d_value = ctx.direct_rows(i, a, b)
    res = bounce_mod.bounce_chunk(backend, vertices[a:b], normals[a:b], tangents[a:b], ctx.lmaps[i],
                                  d_index, d_value, arrays, cfg.cube,
                                  ctx.keep_of[i], cfg.bounce_rays, ctx.eps, rng,
                                  cfg.bounce_weight if ctx.sharp[i] else 1.0)
    stored, scale, _, _ = _encode(res["value"], cfg.storage)
    return {"index": res["index"].astype(ctx.idx_dtype), "value": stored,
            "scale": scale if scale is not None else np.zeros(0, np.float32), "energy": res["energy"],
            "tint": res["tint"].astype(np.float16), "rays": res["rays"]}


_CASTER: list = []


def _caster() -> cf.ThreadPoolExecutor:
    """The one thread that casts the next chunk's rays while this one is shaded, made once per process: Dr.Jit (the
    Mitsuba engine) keeps state per thread, and a new thread for each pass (each refinement pass, each file) once
    crashed the LLVM backend in the suite (a segmentation fault in ``ray_intersect_preliminary``, 2026-12-24)."""
    if not _CASTER:
        _CASTER.append(cf.ThreadPoolExecutor(max_workers=1, thread_name_prefix="allfreq-cast"))
    return _CASTER[0]


def _engine(backend, runner) -> str:
    """What traces the rays, for the progress bar: the ray engine, and the Dask workers when there are any."""
    return backend.label if runner is None else f"{backend.label}, {runner.label()}"


def _progress(total: int, quiet: bool, initial: int, desc: str = "precompute"):
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, unit="vtx", desc=desc, disable=quiet, file=sys.stderr,
                dynamic_ncols=True, smoothing=0.1)


def precompute(scene: str | os.PathLike | Scene, out: str | os.PathLike, settings: Settings | None = None,
               material: str | dict | None = None, quiet: bool = False, scheduler: str | None = None,
               workers: int = 0) -> PRTFile:
    """Precompute the transport of ``scene`` into the ``.prt`` file ``out``.

    Parameters
    ----------
    scene : path, ``builtin:`` name or Scene
        A TOML scene, a built-in scene, or a mesh with ``material``.
    out : path
        The ``.prt`` file to write (atomically).
    settings : Settings
    material : str or dict, optional
        ``--material``: the material of a bare mesh, or overrides (``SPEC`` for every object, ``NAME=SPEC``
        for one; a list of them), :func:`allfreq.formats.load_scene`.
    quiet : bool
        No progress bar.
    scheduler : str, optional
        ``tcp://HOST:PORT`` of a Dask scheduler: the chunks run on its workers (:mod:`allfreq.cluster`).
    workers : int
        Start a local Dask cluster of this many processes instead. Neither: the single-process path. The file is
        the same either way, and a run interrupted on one resumes on the other.

    Returns
    -------
    PRTFile
        The file just written (read back with verification).

    Raises
    ------
    Interrupted
        On Ctrl-C; the finished chunks stay in ``OUT.prt.partial/`` for a resume.
    """
    from .cluster import DaskRunner, parse_workers

    where = parse_workers(scheduler, workers)
    runners: list = []

    def make_runner():  # started once the scene is read and planned: a bad input fails before any cluster starts
        if where is not None and not runners:
            runners.append(DaskRunner(*where))
        return runners[0] if runners else None

    try:
        return _precompute(scene, out, settings, material, quiet, make_runner)
    finally:
        for r in runners:
            r.close()


# --------------------------------------------------------------------------------------------- stages
def _check_output(out) -> Path:
    """The output path, once it names a ``.prt`` file in an existing folder."""
    out = Path(out)
    if out.suffix.lower() != ".prt":
        raise SpecError(f"{out}: the output must be a .prt file")
    if not (out.parent if str(out.parent) else Path(".")).is_dir():
        raise AllfreqError(f"{out}: output folder {out.parent} does not exist")
    return out


def _factor_objects(sc: Scene, cfg: Settings) -> tuple[list, list, list[str], list]:
    """Every object's factorization, its BRDF table (objects that take the sharp lights, else None), the method
    (``nmf`` or ``svd``) and its colour parts (:func:`allfreq.texture.colour_parts`: a dict of the weights, the
    parts' tables and the tail, or None). Terms that carry no energy are dropped (a Lambert object keeps one)."""
    facs, tables, methods, colour = [], [], [], []
    memo: dict[str, tuple] = {}  # an untextured material's results, made once however many objects share it
    for obj in sc.objects:
        key = None
        if not obj.textures and obj.mesh.colors is None:
            key = json.dumps(obj.brdf.spec, sort_keys=True, default=str)
            if key in memo:
                fac, method, table = memo[key]
                facs.append(fac)
                methods.append(method)
                tables.append(table)
                colour.append(None)
                continue
        # split: an isotropic material takes the sharp lights and non-negative terms; the other anisotropic models
        # (Ward, Ashikhmin–Shirley) cannot be tabulated (docs/glossy.md) and keep the separable SVD, which fits
        # them better than the NMF (measured on Ward α = 0.12 / 0.4: 62.9% against 64.5%); its few negative
        # pixels go to the final clamp
        cp = texture_mod.colour_parts(obj.brdf, obj.textures, obj.mesh.colors)
        # an untextured anisotropic roughconductor takes the sharp lights too, evaluated from the model itself
        # (sharp.shade_sharp_anisotropic), ANISO_TERMS times the terms, by the SVD (8.5% / 5.0% at K = 4 / 8
        # against the NMF's 9.6% / 6.5%), and no window; its table is the isotropic stand-in at α = √(α_u α_v),
        # for what reads a table (the bounce's hits seen along the normal)
        split = cfg.glossy in ("split", "lobe")
        aniso = split and cp is None and sharp_mod.anisotropic(obj.brdf)
        eligible = split and (brdftable.eligible(obj.brdf) or aniso)
        method = "nmf" if eligible and not aniso else "svd"
        part_tables = None
        if cp is not None and eligible and not cp.roughens:  # the material's table: its parts' at its colour
            part_tables = brdftable.tabulate_parts(cp.decomposition.parts)
            table = np.einsum("pc,phdqc->hdqc", cp.nominal, part_tables).astype(np.float32)
        elif aniso:
            prm = obj.brdf.params
            table = brdftable.tabulate(obj.brdf.with_alpha(math.sqrt(prm["alpha_u"] * prm["alpha_v"])))
        else:  # (a roughness per pixel: the sharp lights evaluate glTF's model at each pixel, no part tables)
            table = brdftable.tabulate(obj.brdf) if eligible else None
        # the near-mirror window is sized by one lobe: none where the roughness varies per pixel (its tail holds it)
        window = lobe_window(_lobe_table(obj.brdf, table, part_tables, None if cp is None else cp.decomposition),
                             cfg.lobe_limit) \
            if cfg.glossy == "lobe" and table is not None and not (cp is not None and cp.roughens) and not aniso \
            else 0.0
        terms = min(max(cfg.terms, min(cfg.terms * ANISO_TERMS, ANISO_MAX_TERMS)) if aniso else cfg.terms,
                    cfg.brdf_resolution ** 2)
        # a blend's textured weight mixes its materials per pixel: only each part's own view maps hold that
        tail = "split" if cp is not None and cp.mixes else cfg.textured_tail
        if cp is not None and tail == "split":
            tails = [p if window == 0 else LobeTail(p, window) for p in cp.decomposition.parts]
            fac = factor_mod.factorize_parts(tails, cp.scales, cp.nominal, obj.brdf.spec, terms=terms,
                                             resolution=cfg.brdf_resolution, method=method)
        else:
            fac = factor_mod.factorize(obj.brdf if window == 0 else LobeTail(obj.brdf, window), terms=terms,
                                       resolution=cfg.brdf_resolution, method=method)
        fac.meta["lobe_window"] = window
        facs.append(fac.truncated(effective_terms(fac, terms)) if method == "svd" else fac)
        methods.append(method)
        sv = fac.singular_values
        lambertian = sv.size < 2 or sv[1] <= RANK_TOL * sv[0]  # rank 1: exact with one term, whatever K is
        sharp = eligible and (not lambertian or cfg.sharp_objects == "all")
        tables.append(table if sharp else None)
        colour.append(None if cp is None else {"meta": cp.meta(tail),
                                               "tables": part_tables if sharp else None})
        if key is not None and cp is None:
            memo[key] = (facs[-1], method, tables[-1])
    return facs, tables, methods, colour


def _lobe_table(model, table: np.ndarray, part_tables: np.ndarray | None, dec=None) -> np.ndarray:
    """The table whose lobe the near-mirror window is sized by (:func:`allfreq.viewside.lobe_window`): the
    material's colour-independent parts where it has colour parts (its specular lobe: a plastic's diffuse part,
    seen through its coating, falls off with the angles and is no flat floor to subtract), else its own table.
    ``dec``: the decomposition the ``part_tables`` are of (default: the material's own); glTF's per-pixel
    metallic parts (:meth:`allfreq.brdf.microfacet.MetallicRoughness.textured_parts`) make their lobe of the two
    ``s lobe`` and ``(1 − s) lobe`` parts."""
    dec = model.colour_parts() if dec is None else dec
    if dec is None:
        return table
    own = [p for p, w in enumerate(dec.weights) if w.colour in ("one", "f0") and w.mix == "one"] \
        if any(w.colour == "f0" for w in dec.weights) else \
        [p for p, w in enumerate(dec.weights) if w.colour == "one" and w.mix == "one"]
    if not own:
        return table
    if part_tables is not None:
        return part_tables[own].sum(axis=0)
    return np.sum([brdftable.tabulate(dec.parts[p]) for p in own], axis=0)


def _run_key(scene_hash: str, cfg: Settings, chunk: int, eps: float) -> str:
    """What a partial folder must match to be resumed: the input scene, the settings, the chunking, the format."""
    return hashlib.sha256(json.dumps({"scene": scene_hash, "settings": asdict(cfg) | {"chunk": chunk},
                                     "prt": PRT_VERSION, "eps": eps}, sort_keys=True).encode()).hexdigest()


def _presplit(sc: Scene, coarse: list[bool], budget: int) -> Scene:
    """The uniform split of the coarse objects' long edges (geometry only, before any transport)."""
    meshes, total, diagonal = [], sc.n_vertices, sc.diagonal
    for o, c in zip(sc.objects, coarse, strict=True):
        m = refine_mod.presplit(o.mesh, diagonal, budget - total) if c else o.mesh
        total += m.n_vertices - o.mesh.n_vertices
        meshes.append(m)
    return _with_meshes(sc, meshes)


def _open_partial(out: Path, key: str) -> tuple[Path, float]:
    """The run's partial folder (``OUT.prt.partial``) and the time already spent in it: kept when its manifest
    has this run's key, emptied when it is stale (another scene or other settings)."""
    partial = out.with_name(out.name + ".partial")
    previous_time = 0.0
    if partial.is_dir():
        try:
            manifest = json.loads((partial / "manifest.json").read_text())
        except (OSError, ValueError):
            manifest = {}
        if manifest.get("key") != key:
            shutil.rmtree(partial)
        else:
            previous_time = float(manifest.get("time_s", 0.0))
    partial.mkdir(exist_ok=True)
    return partial, previous_time


def _refinement_step(sc: Scene, cfg: Settings, coarse: list[bool], budget: int, chunk: int,
                     array_of) -> tuple[list, list]:
    """One refinement pass: every coarse object's mesh split where its transport (``array_of(i, name)``, object
    ``i``'s array from its chunks) changes along an edge, within the vertex budget. Returns the meshes and the new
    vertices' work ranges (none: the refinement has converged)."""
    n = cfg.cube
    meshes, added, total, diagonal = [], [], sc.n_vertices, sc.diagonal
    for i, obj in enumerate(sc.objects):
        if not coarse[i] or total >= budget:
            meshes.append(obj.mesh)
            continue
        index = array_of(i, "index")
        value = dequantize(array_of(i, "value"), array_of(i, "scale") if cfg.storage == "q8" else None)
        m = refine_mod.refine_step(obj.mesh, index, value, 6 * n * n, diagonal, cfg.refine_threshold,
                                   budget - total)
        total += m.n_vertices - obj.mesh.n_vertices
        added += _ranges(i, obj.mesh.n_vertices, m.n_vertices, chunk)
        meshes.append(m)
    return meshes, added


def _assemble(sc: Scene, cfg: Settings, facs: list, tables: list, methods: list[str], keep_of: list[int],
              input_counts: list[int], parts_of, array_of, colour: list,
              rows: bool = True, lazy_rows=None) -> tuple[list[dict], int, float, float]:
    """The per-object arrays of the file from their chunks (``array_of(i, name)``; ``parts_of(i, names)`` for the
    chunks' counts) and colour parts (``colour``, of :func:`_factor_objects`), and the rays, quantisation error and
    norm summed over the chunks.

    Without ``rows`` (the bounce pass follows here and replaces them), the transport rows and energies are left in
    their files for that pass to read. ``lazy_rows(i)`` (None: assembled) gives an object's rows read from its
    files a block at a time (:class:`_ChunkRows`, for the compression). The visibility bits wait in the files
    (``visibility_later``) where either holds: :func:`_load_later` reads them for the file."""
    objects = []
    rays_all = 0
    err_sum = norm_sum = 0.0
    for i, obj in enumerate(sc.objects):
        parts = parts_of(i, ("rays", "err", "norm"))
        rays_all += sum(int(p["rays"]) for p in parts)
        err_sum += sum(float(p["err"]) for p in parts)
        norm_sum += sum(float(p["norm"]) for p in parts)
        a, b = obj.vertex_range
        lazy = lazy_rows(i) if rows and lazy_rows is not None else None
        later = tables[i] is not None and (not rows or lazy is not None)
        objects.append({
            "meta": {"name": obj.name, "mesh": obj.mesh.name, "mesh_hash": obj.mesh.content_hash,
                     "material": obj.brdf.spec, "material_source": obj.material_source or "scene",
                     "vertex_range": [a, b], "face_range": list(obj.face_range),
                     "vertex_count": b - a, "terms": facs[i].terms,
                     "factor_error": facs[i].matrix_error(), "factor_method": methods[i],
                     "sharp": tables[i] is not None, "keep": keep_of[i], "input_vertices": input_counts[i],
                     "lobe_window": float(facs[i].meta.get("lobe_window", 0.0)) if tables[i] is not None else 0.0,
                     "textures": [t.meta() for t in obj.textures]}
            | ({"parts": colour[i]["meta"]} if colour[i] is not None else {}),
            "factorization": facs[i],
            "textures": list(obj.textures),
            "index": (array_of(i, "index") if lazy is None else lazy[0]) if rows else None,
            "value": (array_of(i, "value") if lazy is None else lazy[1]) if rows else None,
            "scale": array_of(i, "scale") if cfg.storage == "q8" and rows and lazy is None else None,
            "energy": array_of(i, "energy") if rows else None,
            "visibility": array_of(i, "vis") if tables[i] is not None and not later else None,
            "visibility_later": later,
            "brdf_table": tables[i],
            "part_tables": None if colour[i] is None else colour[i]["tables"],
            "tint": None,
        })
    return objects, rays_all, err_sum, norm_sum


def _stats(objects: list[dict], facs: list, cfg: Settings, runner, backend, *, time_s: float, wall_s: float,
           rays: int, chunk: int, chunk_memory_mb: float, resumed: bool, input_vertices: int, refine_passes: int,
           quantization_error: float, peak_memory_mb: float = 0.0) -> dict[str, Any]:
    """The file's ``stats`` attribute (what ``allfreq info`` shows of the run)."""
    tbytes = sum(o["index"].nbytes + o["value"].nbytes + (0 if o["scale"] is None else o["scale"].nbytes)
                 + (0 if o.get("cpca") is None else o["cpca"].nbytes)
                 + (0 if o["visibility"] is None else o["visibility"].nbytes) for o in objects)
    energy = np.concatenate([o["energy"].reshape(-1) for o in objects])
    stats: dict[str, Any] = {
        "time_s": time_s, "wall_s": wall_s, "rays": rays, "ray_s": float(getattr(backend, "seconds", 0.0)),
        "rays_per_s": rays / max(time_s, 1e-9), "transport_bytes": tbytes,
        "chunk_vertices": chunk, "chunk_memory_mb": chunk_memory_mb, "peak_memory_mb_estimate": peak_memory_mb,
        "energy_kept_mean": float(np.mean(energy)), "energy_kept_min": float(np.min(energy)),
        "resumed": resumed,
        "bounces": cfg.bounces,
        "backend": backend.label,
        "input_vertices": input_vertices, "refine_passes": refine_passes,
    }
    if runner is not None:  # what the cluster did (allfreq.cluster): contexts sent once per pass, chunks back
        stats["cluster"] = {"scheduler": runner.address, "workers": runner.n_workers, "chunks": runner.chunks,
                            "bytes_sent": runner.bytes_sent, "bytes_back": runner.bytes_back}
    if cfg.bounces:
        stats["bounce_energy"] = _bounce_fraction(objects, facs, cfg.cube)
    stats["quantization_error"] = quantization_error
    return stats


# --------------------------------------------------------------------------------------------- driver
def _precompute(scene, out, settings: Settings | None, material, quiet: bool, make_runner) -> PRTFile:
    """The stages in order: read and factor, presplit coarse receivers, the direct pass (resumable chunks),
    the refinement passes, the bounce pass, then the file."""
    t_start = time.perf_counter()
    cfg = (settings or Settings()).validate()
    cfg = replace(cfg, backend=resolve(cfg.backend))  # the one that runs: the same file key for auto and its choice
    out = _check_output(out)
    sc = scene if isinstance(scene, Scene) else load_scene(scene, material)
    if cfg.bounces is None:  # as the scene file asks (a Mitsuba integrator), one bounce where it does not say
        cfg = replace(cfg, bounces=1 if sc.bounces is None else int(sc.bounces))
    n, keep = cfg.cube, cfg.keep
    diagonal = sc.diagonal  # (a property over every vertex: once, not once an object)
    eps = RAY_EPSILON * max(diagonal, 1e-12)
    scene_hash = sc.content_hash()  # of the input scene, before any renumbering or refinement
    # a lone object is not refined (refine.LONE_OBJECTS: its own shadows gained nothing for 3.4-9x the time)
    coarse = [cfg.refine == "auto" and (len(sc.objects) > 1 or refine_mod.LONE_OBJECTS)
              and refine_mod.is_coarse(o.mesh, diagonal) for o in sc.objects]
    clusters: dict[int, np.ndarray] = {}
    packed = [compress_mod.compresses(cfg.compress, o.mesh.n_vertices) for o in sc.objects]  # as given
    if any(packed):  # each cluster's vertices consecutive, before anything is traced
        sc, clusters = _cluster_ordered(sc, cfg, coarse, packed)
    facs, tables, methods, colour = _factor_objects(sc, cfg)
    keep_of = [_object_keep(cfg, f.terms, t is not None) for f, t in zip(facs, tables, strict=True)]
    cut = _cutouts(sc)
    backend = _TimedRays(make_backend(sc.vertices, sc.faces, cfg.backend, cutouts=cut))
    ray_geometry = (sc.vertices, sc.faces, cut)  # the direct passes trace the input triangles (the same surface)
    per_vertex = bytes_per_vertex(n, cfg.supersample, max(f.terms for f in facs), keep)
    chunk = max(1, min(cfg.chunk, (cfg.memory_mb * 1_000_000) // (2 * per_vertex)))  # two chunks in flight
    key = _run_key(scene_hash, cfg, chunk, eps)
    input_counts = [o.mesh.n_vertices for o in sc.objects]
    budget = cfg.max_vertices or sc.n_vertices + max(REFINE_EXTRA, sc.n_vertices // 4)
    if any(coarse):  # the uniform split of long edges: geometry only, before any transport
        sc = _presplit(sc, coarse, budget)
    work = []  # (object index, start, stop) in object-local vertex indices
    for i, obj in enumerate(sc.objects):
        work += _ranges(i, 0, obj.mesh.n_vertices, chunk)
    final = [o.mesh.n_vertices for o in sc.objects]  # the vertices after refinement, at most the budget:
    if any(coarse):  # the whole extra counted on the coarse object with the most coefficients (an upper bound)
        top = max((i for i, c in enumerate(coarse) if c), key=lambda i: facs[i].terms * keep_of[i])
        final[top] += max(0, budget - sum(final))
    need = peak_memory(cfg, [(v, f.terms, k, t is not None) for v, f, k, t in zip(final, facs, keep_of, tables,
                                                                                  strict=True)], chunk)
    limit = _memory_limit(cfg)
    if limit and need["peak"] > limit:
        phase = max((p for p in need if p != "peak"), key=need.get)
        raise SpecError(f"precompute would need about {need['peak'] / 1e9:.1f} GB ({sum(final):,} vertices; its "
                        f"{phase} phase the largest) but --max-memory is {limit / 1e9:.1f} GB: lower --chunk, "
                        "--cube, --keep or --max-vertices, or raise --max-memory")
    runner = make_runner()  # before anything is written: an unreachable cluster leaves no partial folder
    partial, previous_time = _open_partial(out, key)
    manifest_path = partial / "manifest.json"
    idx_dtype = _index_dtype(n, cfg.bounces)

    def chunk_file(w: tuple[int, int, int]) -> Path:
        return partial / f"chunk_{w[0]:03d}_{w[1]:09d}.npz"

    def save_manifest(extra_time: float) -> None:
        with atomic_path(manifest_path) as tmp:
            tmp.write_text(json.dumps({"key": key, "time_s": previous_time + extra_time}))

    save_manifest(0.0)
    todo = [w for w in work if not chunk_file(w).exists()]
    done_vertices = sum(b - a for _, a, b in work) - sum(b - a for _, a, b in todo)
    engine = _engine(backend, runner)
    bar = _progress(sc.n_vertices, quiet, done_vertices, f"precompute [{engine}]")
    if done_vertices and not quiet:
        bar.write(f"resuming: {len(work) - len(todo)} of {len(work)} chunks already done in {partial}")

    pool = [RayBuffers(), RayBuffers()]  # two chunks in flight: the one being cast and the one before it

    def cast(w, j):
        i, a, b = w
        obj = sc.objects[i]
        return cast_chunk(backend, obj.mesh.vertices[a:b], obj.mesh.normals[a:b], n, cfg.supersample, eps,
                          buffers=pool[j % 2])

    def rate(rays: int, elapsed: float) -> str:
        return f"{rays / max(elapsed, 1e-9) / 1e6:.2f} Mrays/s" + ("" if runner is None else f", {runner.label()}")

    store = _ChunkStore(chunk_file, save_manifest, bar, rate)

    def direct(items: list) -> None:
        """Cast and shade the chunks ``items`` (the next one's rays cast while this one is shaded), saving each."""
        if not items:
            return
        ctx = _direct_context(f"{key}/direct", sc, ray_geometry, facs, tables, keep_of, cfg, eps,
                              idx_dtype)
        if runner is not None:
            runner.map(_direct_task, ctx, items, store)
            return
        workers = _caster()
        future = workers.submit(cast, items[0], 0)
        try:
            for j, w in enumerate(items):
                rays = future.result()
                future = workers.submit(cast, items[j + 1], j + 1) if j + 1 < len(items) else None
                store(w, _shade_direct(ctx, w, rays))
        finally:
            if future is not None:
                future.cancel()
                cf.wait([future])

    def parts_of(i: int, names: tuple[str, ...] | None = None) -> list[dict[str, np.ndarray]]:  # object i's chunks
        return _object_parts(work, i, chunk_file, names)

    def array_of(i: int, name: str) -> np.ndarray:  # object i's array, its chunks read into one
        return _object_array(work, i, chunk_file, name)

    t_run = store.t0 = time.perf_counter()
    passes = 0  # refinement passes that added vertices
    try:
        direct(todo)
        for _ in range(refine_mod.MAX_PASSES if any(coarse) else 0):  # refinement passes
            meshes, added = _refinement_step(sc, cfg, coarse, budget, chunk, array_of)
            if not added:
                break
            passes += 1
            sc = _with_meshes(sc, meshes)
            work += added
            bar.total = sc.n_vertices
            bar.set_description(f"precompute [{engine}] refine {passes}")
            bar.update(sum(w[2] - w[1] for w in added if chunk_file(w).exists()))  # resumed
            direct([w for w in added if not chunk_file(w).exists()])
    except KeyboardInterrupt:
        bar.close()
        saved = len([w for w in work if chunk_file(w).exists()])
        raise Interrupted(f"interrupted: {saved} of {len(work)} chunks are saved in {partial}; "
                          "run the same command again to continue") from None
    bar.close()
    pool.clear()  # the casts' ray buffers (two chunks' worth) go before the bounce pass
    run_time = time.perf_counter() - t_run
    # a compressed, cluster-ordered object's rows stay in their files, read a cluster at a time (peak_memory)
    lazy = [runner is None and packed[i] and i in clusters for i in range(len(sc.objects))]
    objects, rays_all, err_sum, norm_sum = _assemble(
        sc, cfg, facs, tables, methods, keep_of, input_counts, parts_of, array_of, colour,
        rows=not (cfg.bounces and runner is None),
        lazy_rows=lambda i: _lazy_rows(work, i, chunk_file, cfg.storage) if lazy[i] else None)
    if cfg.bounces and sc.n_vertices != sum(input_counts):
        # the bounce reads the hit triangles' corners
        backend = _TimedRays(make_backend(sc.vertices, sc.faces, cfg.backend, cutouts=_cutouts(sc)), backend.seconds)
    if cfg.bounces:
        b_time, b_rays = _bounce_pass(sc, cfg, facs, keep_of, objects, work, partial, backend, eps, idx_dtype,
                                      quiet, lambda t: save_manifest(run_time + t), runner, key, chunk_file, lazy)
        run_time += b_time
        rays_all += b_rays
    if any(packed):
        _compress(sc, cfg, objects, quiet, clusters, packed)
    _load_later(objects, lambda i: _lazy_array(work, i, chunk_file, "vis"))
    total_time = previous_time + run_time
    stats = _stats(objects, facs, cfg, runner, backend, time_s=total_time, wall_s=time.perf_counter() - t_start,
                   rays=rays_all, chunk=chunk, chunk_memory_mb=2 * chunk * per_vertex / 1e6,
                   peak_memory_mb=need["peak"] / 1e6,
                   resumed=bool(done_vertices), input_vertices=sum(input_counts), refine_passes=passes,
                   quantization_error=math.sqrt(err_sum / norm_sum) if norm_sum > 0 else 0.0)
    attrs = {
        "library": __version__,
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "settings": asdict(cfg) | {"keep_effective": min(keep, 6 * n * n), "epsilon": eps,
                                   "index_dtype": idx_dtype.name},
        "stats": stats,
        "scene": {"source": sc.source, "hash": scene_hash, "diagonal": sc.diagonal,
                  "environment": sc.environment.to_dict() if sc.environment is not None else None,
                  "views": [v.to_dict() for v in sc.views], "notes": list(sc.notes)},
    }
    geometry = {"vertices": sc.vertices, "normals": sc.normals, "tangents": sc.tangents, "faces": sc.faces}
    if sc.uvs is not None:  # every object's (u, v), zeros for those without
        geometry["uvs"] = sc.uvs
    if sc.colors is not None:  # every object's vertex-colour factors, ones for those without
        geometry["colors"] = sc.colors
    if sc.handedness is not None:  # normal maps' bitangent signs, +1 for objects without
        geometry["handedness"] = sc.handedness
    written = write_prt(out, attrs, geometry, objects, chunk_vertices=chunk)
    for i, o in enumerate(objects):  # the bits the write streamed, read whole for the returned file
        if isinstance(o["visibility"], _ChunkRows):
            o["visibility"] = array_of(i, "vis")
    shutil.rmtree(partial, ignore_errors=True)
    uvs, colors = geometry.get("uvs"), geometry.get("colors")
    return PRTFile(out, written, sc.vertices.astype(np.float32), sc.normals.astype(np.float32),
                   sc.tangents.astype(np.float32), sc.faces.astype(np.int32),
                   [ObjectData(o["meta"], o["factorization"], o["index"], o["value"], o["scale"],
                               np.asarray(o["energy"], np.float16).astype(np.float32),  # as stored
                               o["visibility"], o["brdf_table"], o["tint"], o["textures"], o["part_tables"],
                               o.get("cpca"))
                    for o in objects],
                   None if uvs is None else uvs.astype(np.float32),
                   None if colors is None else colors.astype(np.float32),
                   None if geometry.get("handedness") is None else geometry["handedness"].astype(np.float32))


def _cluster_ordered(sc: Scene, cfg: Settings, coarse: list[bool],
                     packed: list[bool]) -> tuple[Scene, dict[int, np.ndarray]]:
    """``--compress``: ``sc`` with each compressed (``packed``) object's vertices renumbered cluster by cluster
    (:func:`allfreq.compress.cluster_vertices`, :meth:`allfreq.mesh.Mesh.permuted`), and each renumbered object's
    sorted cluster labels. A light change then writes a cluster's ``t`` rows front to back (at 1M vertices
    ``compress.combine`` took 33 ms in the input's order and 24 ms in this one). Objects that the refinement may
    split keep their order (their clusters are made from the refined mesh, :func:`_compress`)."""
    meshes, labels = [], {}
    for i, obj in enumerate(sc.objects):
        m = obj.mesh
        if packed[i] and not coarse[i] and m.n_vertices:
            lab = compress_mod.cluster_vertices(m.vertices, m.normals, cfg.cpca_cluster)
            order = np.argsort(lab, kind="stable")
            m = m.permuted(order)
            labels[i] = lab[order]
        meshes.append(m)
    return (_with_meshes(sc, meshes) if labels else sc), labels


def _compress(sc: Scene, cfg: Settings, objects: list[dict], quiet: bool,
              clusters: dict[int, np.ndarray] | None = None, packed: list[bool] | None = None) -> None:
    """``--compress``: every compressed object's (``packed``, default all) rows become its clusters' vectors and
    its vertices' weights
    (:func:`allfreq.compress.fit`; ``clusters``: the labels of the objects :func:`_cluster_ordered` renumbered),
    in place; ``meta["compress"]`` records the settings, the clusters and the error
    the compression adds to ``t`` under ``builtin:studio`` (:data:`COMPRESS_CHECK_LIGHT`; for an object with
    sharp lights, the smooth rest that its transport meets)."""
    from .envmap import load as load_env
    from .lights import extract_cached, split_for
    from .wavelet import select

    n = cfg.cube
    size = 6 * n * n
    env = load_env(COMPRESS_CHECK_LIGHT)
    # the rule the file's scene will take its sharp lights by (PRTScene.light_split: narrow where a window is)
    split = split_for(o["meta"].get("lobe_window", 0.0) for o in objects)
    checks = {sharp: select((extract_cached(env, split=split).smooth if sharp else env).to_cube(n),
                            COMPRESS_CHECK_TERMS).dense().reshape(size, 3).astype(np.float32) for sharp in (0, 1)}
    # the bounce half meets the whole environment blurred, as a relight's does (the wide rule leaves the direct
    # half a dim rest, so the record would otherwise weigh the bounce rows by the wrong light)
    from .relight import BOUNCE_BLUR_DEGREES, BOUNCE_LIGHT_TERMS

    bounce_check = select(env.blurred(n, BOUNCE_BLUR_DEGREES), min(COMPRESS_CHECK_TERMS, BOUNCE_LIGHT_TERMS)
                          ).dense().reshape(size, 3).astype(np.float32)
    packed = packed or [True] * len(objects)
    bar = _progress(sum(o.mesh.n_vertices for o, p in zip(sc.objects, packed, strict=True) if p), quiet, 0,
                    "compress [cpca]")
    for i, (obj, o) in enumerate(zip(sc.objects, objects, strict=True)):
        if not packed[i]:
            continue
        check = checks[int(bool(o["meta"]["sharp"]))]  # what its transport meets: the smooth rest, or all
        a, b = obj.vertex_range
        # float16 rows as they are (fit and the check read them a cluster or a block at a time, in float64):
        # a float32 copy of every row was 4 K N bytes a vertex more, the run's peak with the bounce (2.49 GB
        # against 2.13 without the compression at 470k vertices); 8-bit rows need their scales
        vals = o["value"] if o["scale"] is None else dequantize(o["value"], o["scale"])
        cp = compress_mod.fit(o["index"], vals, sc.vertices[a:b], sc.normals[a:b], size, cfg.cpca_cluster,
                              cfg.cpca_basis, cfg.cpca_keep, labels=(clusters or {}).get(i))
        tint = None if o["tint"] is None else o["tint"].astype(np.float32)
        exact = _rows_product(o["index"], vals, check, tint, bounce_check)
        approx = compress_mod.relight_cpca(cp, check, bounce_check, tint)
        norm = float(np.linalg.norm(exact))
        cp.meta["error"] = float(np.linalg.norm(approx - exact) / norm) if norm > 0 else 0.0
        cp.meta["rows_bytes"] = int(o["index"].nbytes + o["value"].nbytes)
        o["cpca"] = cp
        o["meta"]["compress"] = dict(cp.meta)
        v, k = o["index"].shape[:2]
        o["index"] = np.zeros((v, k, 0), dtype=o["index"].dtype)
        o["value"] = np.zeros((v, k, 0), dtype=np.float16)
        o["scale"] = None
        bar.update(b - a)
    bar.close()


def _rows_product(index: np.ndarray, values: np.ndarray, light: np.ndarray, tint: np.ndarray | None,
                  bounce_light: np.ndarray | None = None) -> np.ndarray:
    """``(V, K, 3)``: the rows against the dense ``light (6 n², 3)`` (the bounce half against ``bounce_light``,
    default the same light, tinted): the uncompressed side of :func:`_compress`'s error."""
    size = light.shape[0]
    both = np.concatenate([light, light if bounce_light is None else bounce_light]).astype(np.float64)
    out = np.zeros(index.shape[:2] + (3,))
    for a in range(0, index.shape[0], 4096):  # (chunk, K, N, 3) gathers at a time
        ib = np.asarray(index[a:a + 4096])
        g = both[ib.astype(np.int64)]
        w = np.asarray(values[a:a + 4096]).astype(np.float64)[..., None]
        direct = ib[..., None] < size
        out[a:a + 4096] = (np.where(direct, w, 0.0) * g).sum(axis=2)
        if tint is not None:
            out[a:a + 4096] += tint[a:a + 4096] * (np.where(direct, 0.0, w) * g).sum(axis=2)
    return out


def _bounce_pass(sc: Scene, cfg: Settings, facs: list, keep_of: list[int], objects: list[dict], work: list,
                 partial: Path, backend, eps: float, idx_dtype: np.dtype, quiet: bool, save_manifest,
                 runner=None, key: str = "", direct_file=None, lazy: list[bool] | None = None) -> tuple:
    """Second pass (``--bounces 1``): every vertex's direct + one-bounce transport, jointly compressed.

    Needs every vertex's direct transport (the first pass: its chunk files, or with a ``runner`` the rows
    assembled in ``objects``). Chunks are saved in the partial folder as they finish (``bounce_*.npz``) and
    skipped on a resume. Replaces each object's ``index``, ``value``, ``scale`` and ``energy`` in place and adds
    its ``tint``; where ``lazy[i]``, its rows stay in the bounce chunks' files (:class:`_ChunkRows`). Returns
    (seconds, rays).
    """
    lmaps = [f.light_maps_over_cos() for f in facs]

    def chunk_file(w):
        return partial / f"bounce_{w[0]:03d}_{w[1]:09d}.npz"

    todo = [w for w in work if not chunk_file(w).exists()]
    done = sum(b - a for _, a, b in work) - sum(b - a for _, a, b in todo)
    bar = _progress(sc.n_vertices, quiet, done, f"bounce [{_engine(backend, runner)}]")
    ctx = _PassContext(f"{key}/bounce", sc.vertices, sc.faces,
                       [(o.mesh.vertices, o.mesh.normals, o.mesh.tangents) for o in sc.objects], facs,
                       [bool(o["meta"]["sharp"]) for o in objects], keep_of, cfg, eps, np.dtype(idx_dtype).name,
                       lmaps=lmaps, cutouts=_cutouts(sc),
                       direct=None if runner is None else [(o["index"], o["value"], o["scale"]) for o in objects],
                       albedo=bounce_mod.vertex_albedo([(o.mesh.vertices, o.mesh.faces, o.mesh.uvs, o.mesh.colors)
                                                        for o in sc.objects], [o.textures for o in sc.objects],
                                                       [ColourParts.from_meta(o["meta"]["parts"])
                                                        if "parts" in o["meta"] else None for o in objects]))
    if runner is None and todo:  # the scene arrays are built where the chunks run, and only if some are left:
        # here from the direct chunks' files, a chunk at a time (the rows are never whole beside them)
        ctx.local = (backend, ctx.scene_arrays([_direct_blocks(work, i, direct_file, cfg.storage)
                                                for i in range(len(sc.objects))]))
        ctx.chunk_rows = lambda w: _chunk_rows(direct_file(w), cfg.storage)

    store = _ChunkStore(chunk_file, save_manifest, bar)
    t0 = store.t0
    try:
        if runner is not None:
            runner.map(_bounce_task, ctx, todo, store)
        else:
            for w in todo:
                store(w, _bounce_task(ctx, w))
    except KeyboardInterrupt:
        bar.close()
        raise Interrupted(f"interrupted in the bounce pass: the finished chunks are saved in {partial}; "
                          "run the same command again to continue") from None
    bar.close()
    ctx.local = ctx.direct = None  # the kernel's scene arrays go before the joint rows come in
    for i in range(len(sc.objects)):  # one object's direct rows replaced by its joint ones at a time
        o = objects[i]
        rows = _lazy_rows(work, i, chunk_file, cfg.storage) if lazy is not None and lazy[i] else None
        for name in ("index", "value", "scale", "energy", "tint"):
            o[name] = None
            if rows is not None and name in ("index", "value", "scale"):
                o[name] = None if name == "scale" else rows[name == "value"]
            elif name != "scale" or cfg.storage == "q8":
                o[name] = _object_array(work, i, chunk_file, name)
        o["meta"]["bounces"] = 1
        o["meta"]["bounce_rays"] = cfg.bounce_rays
    return time.perf_counter() - t0, store.rays


def _load_later(objects: list[dict], rows_of) -> None:
    """The visibility bits that :func:`_assemble` left in the direct chunks' files, as rows read a block at a
    time (``rows_of(i)``, :class:`_ChunkRows`): the file's write streams them from there (at 2M vertices they are
    1.5 GB, held whole beside the write's own arrays before: a 3.97 GB peak)."""
    for i, o in enumerate(objects):
        if o.pop("visibility_later", False):
            o["visibility"] = rows_of(i)


def _bounce_fraction(objects: list[dict], facs: list, n: int) -> float:
    """Energy the bounce adds under a uniform white environment, as a fraction of the direct light's: the
    responses ``T · 1`` of the direct and of the bounce coefficients (bounce ones tinted, luminance), each term
    weighted by the mean luminance of its view map (a view-averaged radiance)."""
    size = 6 * n * n
    direct = bounce = 0.0
    for o, fac in zip(objects, facs, strict=True):
        g = np.asarray(fac.view_maps, dtype=np.float64) @ bounce_mod.LUMINANCE  # (K, R, R)
        gm = g.reshape(g.shape[0], -1).mean(axis=1)
        for a in range(0, o["index"].shape[0], 16384):  # a block of vertices at a time (:func:`peak_memory`)
            idx = o["index"][a:a + 16384]
            val = dequantize(o["value"][a:a + 16384], None if o["scale"] is None else o["scale"][a:a + 16384])
            bounced = idx >= size
            resp_d = bounce_mod.uniform_response(idx, np.where(bounced, 0.0, val), n)
            resp_b = bounce_mod.uniform_response(idx, np.where(bounced, val, 0.0), n)
            direct += float(np.sum(resp_d * gm[None]))
            bounce += float(np.sum(resp_b * gm[None]))
    return bounce / direct if direct > 0 else 0.0
