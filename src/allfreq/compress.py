"""Compressed transport: clustered PCA of each object's transport vectors in the Haar domain.

The layer between :mod:`allfreq.transport` (per-vertex rows of ``N`` Haar coefficients) and
:mod:`allfreq.relight`. After Sloan et al. 2003 (clustered PCA) and Liu et al. 2004 (its all-frequency glossy
form): the vertices of an object are cut into clusters of about :data:`CLUSTER` neighbours (position and normal),
and in each cluster, for each BRDF term ``k``, the rows ``T_k(x, ·)`` are approximated by the cluster's mean and
``B`` principal vectors:

    T_k(x, ·) ≈ μ_ck + Σ_b w_k,b(x) β_ck,b

Each of those ``B + 1`` vectors keeps its :data:`KEEP` largest coefficients, and the weights are refitted to the
truncated vectors (least squares). Per vertex only the ``K × B`` weights remain. The file stores values and
weights in 8 bits (:data:`QUANT_MAX` steps either side of zero), each vector's values and each cluster's weights
on a vector with a scale of their own, the values on a square-root scale (:func:`_quantize`): half the bytes of
float16, for 0.007 points of pixel error on the glossy knot of :data:`CLUSTER` (0.591 → 0.598% against the
uncompressed render). In memory both are the stored numbers in float16. A light change projects the light once
per cluster onto its ``B + 1`` vectors and then, per vertex, sums ``B`` products:

    t_k(x) = μ_ck · L + Σ_b w_k,b(x) (β_ck,b · L)

Bounce coefficients (indices from ``6 n²`` on, :mod:`allfreq.bounce`) are compressed with the direct ones in one
vector; the light is projected onto the two halves apart (the direct light and the blurred full one) and the
bounce half is scaled by the vertex's tint, as the uncompressed kernels do. The visibility bits of the sharp
lights and everything the view side reads stay as they are.

:func:`relight_reference` (numpy, float64, every cluster's rows rebuilt densely) is the reference the kernel is
held to; with as many vectors as a cluster has rows and every coefficient kept, the reconstruction is the
uncompressed transport (tests). ``allfreq bench relight`` plots the error against the bytes (docs/results.md).

``--compress auto``, the default, compresses the objects of at least :data:`AUTO_VERTICES` vertices, where the
measured error it adds to the pixels is under half a point (:func:`compresses`).

>>> from allfreq.compress import CHOICES, compresses
>>> CHOICES
('auto', 'none', 'cpca')
>>> compresses("auto", 470_000), compresses("auto", 30_000), compresses("cpca", 30_000)
(True, False, True)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numba as nb
import numpy as np

from .errors import SpecError
from .transport import HALF_TABLE, NO_TINT

__all__ = ["CHOICES", "CLUSTER", "BASIS", "KEEP", "QUANT_MAX", "CPCA", "fit", "cluster_vertices", "relight_cpca",
           "combine", "relight_reference", "reconstruct", "compress_prt", "fold", "expand", "one_tint",
           "quantize_projections", "dequantize_projections", "AUTO_VERTICES", "compresses", "memory_bytes"]

CHOICES = ("auto", "none", "cpca")
#: ``--compress auto`` compresses an object of at least this many vertices (as given, before any refinement). The
#: error the defaults (128 / 8 / 256) add to the object's pixels against its uncompressed render, one bounce,
#: four rotations of the studio, 160 × 120 (2026-12-25, docs/compression.md "The default"): glossy knot
#: (``roughconductor:alpha=0.3``) 0.81 / 0.51 / 0.41% at 30k / 100k / 200k vertices, diffuse 0.60 / 0.36%
#: at 30k / 100k. Issue 41 allows 0.5 points; below 150k the rows stay (and are fast enough: 13.6 ms at 30k).
AUTO_VERTICES = 150_000


def compresses(choice: str, vertices: int) -> bool:
    """Whether ``--compress choice`` stores an object of ``vertices`` vertices as clusters: ``cpca`` always,
    ``none`` never, ``auto`` from :data:`AUTO_VERTICES` on."""
    return choice == "cpca" or (choice == "auto" and vertices >= AUTO_VERTICES)
#: Vertices per cluster (about: ``⌈V / CLUSTER⌉`` clusters of equal size). On the 25k-vertex glossy knot
#: (K = 4, one bounce) under the studio: 128 vertices, 8 vectors, 256 coefficients added 0.50% to the object's
#: pixels at 339 bytes a vertex in memory; 256 / 8 / 256: 0.76% at 206; 64 / 4 / 128: 0.80% at 192
#: (``allfreq bench relight``'s compression rows).
CLUSTER = 128
#: Principal vectors per cluster and term (B).
BASIS = 8
#: Coefficients kept of each of a cluster's B + 1 vectors (J).
KEEP = 256


def memory_bytes(vertices: int, terms: int, cluster: int = CLUSTER, basis: int = BASIS, keep: int = KEEP) -> int:
    """Bytes a :class:`CPCA` of ``vertices`` and K = ``terms`` holds in memory, as :func:`fit` makes it (float16
    weights and values, uint16 indices; the clusters full): the order and weights a vertex, each cluster's
    vectors and scales (``allfreq.precompute.peak_memory``)."""
    clusters = -(-int(vertices) // max(1, int(cluster)))
    return (int(vertices) * (4 + 2 * terms * basis)
            + clusters * (4 * terms * (basis + 1) * keep + 4 * terms * (2 * basis + 1) + 8))


#: Steps either side of zero of the stored 8-bit values and weights (int8, -127..127): a weight is ``q · scale``
#: (its cluster's largest weight on that vector over QUANT_MAX), a vector's value ``sign(q) (q / QUANT_MAX)² ·
#: scale`` (the vector's largest magnitude).
QUANT_MAX = 127
#: Weight of the unit normal against the position (over the object's largest extent) in the cluster features:
#: 0.05 / 0.15 / 0.5 / 1.0 gave 0.83 / 0.76 / 0.85 / 1.16% on the knot above (256 / 8 / 256).
NORMAL_WEIGHT = 0.15


@dataclass
class CPCA:
    """One object's transport, clustered and compressed.

    Attributes
    ----------
    order : (V,) int32
        The object's vertices sorted by cluster; cluster ``c`` holds ``order[starts[c]:starts[c+1]]``.
    starts : (C + 1,) int64
    weights : (V, K, B) float16
        Each vertex's weights on its cluster's vectors (vertex order, not cluster order): ``q · weight_scale`` of
        its cluster, ``q`` an 8-bit integer, where the scales are given.
    basis_index : (C, K, B + 1, J) uint16 or uint32
        Flat Haar indices of every cluster's mean (vector 0) and principal vectors; unused slots hold index 0 and
        value 0.
    basis_value : (C, K, B + 1, J) float16
        ``sign(q) (q / QUANT_MAX)² · value_scale`` of its vector, where the scales are given.
    size : int
        ``6 n²``: indices at or above it are bounce coefficients.
    meta : dict
        ``cluster``, ``basis``, ``keep``, ``clusters`` and ``error`` (:func:`fit`).
    weight_scale : (C, K, B) float32 or None
        Each cluster's scale of its weights on each vector (None: float16 weights, a version 8 file).
    value_scale : (C, K, B + 1) float32 or None
        Each vector's scale of its values (None: float16 values, a version 8 file).
    """

    order: np.ndarray
    starts: np.ndarray
    weights: np.ndarray
    basis_index: np.ndarray
    basis_value: np.ndarray
    size: int
    meta: dict[str, Any] = field(default_factory=dict)
    weight_scale: np.ndarray | None = None
    value_scale: np.ndarray | None = None
    _lengths: np.ndarray | None = field(default=None, init=False, repr=False, compare=False)
    _wc: np.ndarray | None = field(default=None, init=False, repr=False, compare=False)
    _wq: np.ndarray | None = field(default=None, init=False, repr=False, compare=False)
    _ws8: np.ndarray | None = field(default=None, init=False, repr=False, compare=False)

    def lengths(self) -> np.ndarray:
        """``(C, K, B + 1)`` int32: each vector's entries up to its last nonzero value (the slots beyond it are the
        padding of a vector with fewer than J coefficients; 30% of them on the 100k glossy knot). Made once."""
        if self._lengths is None:
            nz = self.basis_value != 0
            last = nz.shape[-1] - np.argmax(nz[..., ::-1], axis=-1) if nz.shape[-1] else np.zeros(nz.shape[:-1])
            self._lengths = np.where(nz.any(axis=-1), last, 0).astype(np.int32)
        return self._lengths

    def cluster_weights(self) -> np.ndarray:
        """``(V K B,)`` float32: the weights cluster by cluster, each cluster's block ``[k][b][q]`` (its ``n``
        vertices ``order[starts[c]:]`` innermost) at ``starts[c] K B``, made once: what :func:`combine` reads,
        front to back (``4 K B`` bytes a vertex in memory). At 1M vertices the float16 weights gathered a vertex
        at a time took 65 ms of a 120 ms light change, and a ``(K, B, V)`` layout 37 ms (32 strided streams)."""
        if self._wc is None:
            self._wc = self._by_cluster(np.float32, lambda c, w: w.astype(np.float32))
        return self._wc

    def cluster_weights_q8(self) -> np.ndarray | None:
        """``(V K B,)`` int8: the stored 8-bit weights ``q`` laid out as :meth:`cluster_weights` (``q ·
        weight_scale`` of the cluster is the weight), made once; None without scales (float16 weights, a version 8
        file). A quarter of the float32 layout's bytes, which is what the weights pass reads: at 1M vertices
        12.5 against 17–26 ms (2026-12-25)."""
        if self.weight_scale is None:
            return None
        if self._wq is None:
            self._wq = self._by_cluster(np.int8, lambda c, w: _requantize(w, self.weight_scale[c]))
        return self._wq

    def weight_scales(self) -> np.ndarray:
        """``(C, K, B)`` float32: each cluster's scale of its weights on each vector, ``q · scale`` the weight: the
        file's own (version 9), or, for float16 weights (a version 8 file), each cluster's largest over
        :data:`QUANT_MAX`, made once. What :meth:`weights_q8` and :func:`quantize_projections` take."""
        if self.weight_scale is not None:
            return self.weight_scale
        if self._ws8 is None:
            top = np.stack([np.abs(self.weights[self.order[a:b]]).max(axis=0, initial=0).astype(np.float32)
                            for a, b in zip(self.starts[:-1], self.starts[1:], strict=True)])
            self._ws8 = np.where(top > 0, top / np.float32(QUANT_MAX), np.float32(1.0)).astype(np.float32)
        return self._ws8

    def weights_q8(self) -> np.ndarray:
        """``(V, K, B)`` int8: each vertex's 8-bit weights ``q`` in vertex order, on :meth:`weight_scales` (the
        numbers the file stores, for a version 9 file)."""
        return _per_vertex(_requantize, self.weights, self.weight_scales(), self.labels(), np.int8)

    def values_q8(self) -> np.ndarray:
        """``(C, K, B + 1, J)`` int8: the vectors' 8-bit numbers on their :attr:`value_scale` (what the file
        stores), :data:`CLUSTER_BLOCK` clusters at a time (whole, its temporaries were 20 bytes a value: 2.9 GB of a 2M
        mesh's write)."""
        out = np.empty(self.basis_value.shape, np.int8)
        step = CLUSTER_BLOCK
        for a in range(0, out.shape[0], step):
            out[a:a + step] = _requantize(self.basis_value[a:a + step], self.value_scale[a:a + step, ..., None],
                                          root=True)
        return out

    def _by_cluster(self, dtype, convert) -> np.ndarray:
        """``(V K B,)``: ``convert(c, weights of cluster c (n, K, B))`` of every cluster, each as its block
        ``[k][b][q]`` at ``starts[c] K B``."""
        v, kk, nb = self.weights.shape
        out = np.empty(v * kk * nb, dtype=dtype)
        for c in range(self.clusters):
            a, b = int(self.starts[c]), int(self.starts[c + 1])
            out[a * kk * nb:b * kk * nb] = convert(c, self.weights[self.order[a:b]]).transpose(1, 2, 0).ravel()
        return out

    @property
    def clusters(self) -> int:
        return int(self.starts.size - 1)

    @property
    def nbytes(self) -> int:
        return int(self.order.nbytes + self.starts.nbytes + self.weights.nbytes + self.basis_index.nbytes
                   + self.basis_value.nbytes)

    def labels(self) -> np.ndarray:
        """``(V,)`` int32: each vertex's cluster."""
        lab = np.empty(self.order.size, dtype=np.int32)
        lab[self.order] = np.repeat(np.arange(self.clusters, dtype=np.int32), np.diff(self.starts))
        return lab

    @property
    def stored_nbytes(self) -> int:
        """The bytes of :meth:`to_arrays` (before the file's lossless compression), from the shapes."""
        if self.weight_scale is None or self.value_scale is None:  # float16, as held
            return int(self.order.nbytes + self.weights.nbytes + self.basis_index.nbytes + self.basis_value.nbytes)
        return int(self.order.nbytes + self.weights.size + self.basis_index.nbytes + self.basis_value.size
                   + self.weight_scale.nbytes + self.value_scale.nbytes)

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The arrays the file stores: labels, the 8-bit weights and values with their scales (float16 ones
        where the scales are None)."""
        out = {"labels": self.labels(), "basis_index": self.basis_index}
        if self.weight_scale is None or self.value_scale is None:
            return out | {"weights": self.weights, "basis_value": self.basis_value}
        return out | {"weights": self.weights_q8(),
                      "weight_scale": self.weight_scale,
                      "basis_value": self.values_q8(),
                      "value_scale": self.value_scale}

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], size: int, meta: dict[str, Any]) -> CPCA:
        lab = np.asarray(arrays["labels"], dtype=np.int32)
        nc = int(arrays["basis_index"].shape[0])
        if lab.size and (lab.min() < 0 or lab.max() >= nc):
            raise ValueError(f"cluster labels beyond the {nc} clusters")
        order = np.argsort(lab, kind="stable").astype(np.int32)
        starts = np.concatenate([[0], np.cumsum(np.bincount(lab, minlength=nc))]).astype(np.int64)
        w, v = np.asarray(arrays["weights"]), np.asarray(arrays["basis_value"])
        ws, vs = arrays.get("weight_scale"), arrays.get("value_scale")
        if (ws is None) != (w.dtype != np.int8) or (vs is None) != (v.dtype != np.int8):
            raise ValueError("8-bit weights or values without their scales")
        if ws is not None:  # version 9: 8-bit numbers and their scales
            ws, vs = np.asarray(ws, np.float32), np.asarray(vs, np.float32)
            if ws.shape != (nc,) + w.shape[1:] or vs.shape != v.shape[:-1]:
                raise ValueError("scales of the wrong shape")
            w, v = _per_vertex(_dequantize, w, ws, lab, np.float16), _dequantize(v, vs[..., None], root=True)
        return cls(order, starts, np.asarray(w, dtype=np.float16), np.asarray(arrays["basis_index"]),
                   np.asarray(v, dtype=np.float16), int(size), dict(meta), ws, vs)


def _scale(x: np.ndarray, axis: int, root: bool = False) -> np.ndarray:
    """float32 scales of ``x`` along ``axis`` (1 where all zero): its largest magnitude over :data:`QUANT_MAX`
    (the weights' linear steps), or, with ``root``, the largest magnitude itself (the values' root steps)."""
    s = (np.abs(x).max(axis=axis) / (1 if root else QUANT_MAX)).astype(np.float32)
    return np.where(s > 0, s, np.float32(1.0))


#: Vertices a block where the weights meet their clusters' scales (:func:`_per_vertex`): a few MB of temporaries,
#: not a float32 copy of every vertex's weights and scales (256 MB at 1M vertices, K = 4, B = 8).
BLOCK = 1 << 16
#: Clusters a block where their vectors are requantized for the file (:meth:`CPCA.values_q8`): 512 clusters'
#: float32 temporaries are about 60 MB at K = 4, B = 8, J = 256.
CLUSTER_BLOCK = 512


def _per_vertex(fn, x: np.ndarray, scale: np.ndarray, labels: np.ndarray, dtype) -> np.ndarray:
    """``fn(x, scale[labels])`` for the ``(V, K, B)`` weights ``x`` and the ``(C, K, B)`` scales, in blocks of
    :data:`BLOCK` vertices."""
    out = np.empty(x.shape, dtype)
    for a in range(0, x.shape[0], BLOCK):
        out[a:a + BLOCK] = fn(x[a:a + BLOCK], scale[labels[a:a + BLOCK]])
    return out


def _to_int8(x: np.ndarray, scale: np.ndarray, root: bool) -> np.ndarray:
    u = np.asarray(x) / scale  # float64 from fit, float32 from _requantize
    if root:  # q = ±QUANT_MAX √|u|
        u = np.sign(u) * QUANT_MAX * np.sqrt(np.abs(u))
    return np.clip(np.rint(u), -QUANT_MAX, QUANT_MAX).astype(np.int8)


def _quantize(x: np.ndarray, scale: np.ndarray, root: bool = False) -> np.ndarray:
    """``x`` as stored, in float16: 8-bit numbers ``q`` times ``scale`` (broadcast), or, with ``root``,
    ``sign(q) (q / QUANT_MAX)² scale``. The root steps are finer near zero, where most of a vector's kept
    coefficients lie: on the 25k glossy knot the linear ones added 0.08 points to the pixels' error against
    float16 (0.591 → 0.672%), the root ones 0.007 (0.598%; a power of 0.4 in place of the root, 0.014)."""
    return _dequantize(_to_int8(x, scale, root), scale, root)


def _dequantize(q: np.ndarray, scale: np.ndarray, root: bool = False) -> np.ndarray:
    f = q.astype(np.float32)
    if root:  # sign(q) (q / QUANT_MAX)²
        f = f * np.abs(f) / np.float32(QUANT_MAX * QUANT_MAX)
    return (f * scale).astype(np.float16)


def _requantize(x: np.ndarray, scale: np.ndarray, root: bool = False) -> np.ndarray:
    """The 8-bit numbers of values :func:`_quantize` made (its float16 rounding, 2⁻¹¹, moves ``q`` by at most
    127 · 2⁻¹¹ linearly and half that through the root: each rounds back to its ``q``)."""
    return _to_int8(x.astype(np.float32), scale, root)


def cluster_vertices(positions: np.ndarray, normals: np.ndarray, cluster: int = CLUSTER) -> np.ndarray:
    """``⌈V / cluster⌉`` clusters of about ``cluster`` vertices each by recursive splits of the features
    ``(position / largest extent, NORMAL_WEIGHT · normal)`` along their widest axis: deterministic, balanced and
    ``O(V log V)`` (k-means over a million vertices and thousands of clusters is not).

    Returns
    -------
    (V,) int32 cluster labels, clusters numbered in split order.
    """
    pos = np.asarray(positions, dtype=np.float64)
    ext = float(np.ptp(pos, axis=0).max()) if len(pos) else 1.0
    feat = np.hstack([pos / max(ext, 1e-30), NORMAL_WEIGHT * np.asarray(normals, dtype=np.float64)])
    labels = np.zeros(len(pos), dtype=np.int32)
    stack = [(np.arange(len(pos)), max(1, -(-len(pos) // cluster)))]  # (vertices, clusters they make)
    nxt = 0
    while stack:
        idx, leaves = stack.pop()
        if leaves == 1:
            labels[idx] = nxt
            nxt += 1
            continue
        f = feat[idx]
        axis = int(np.argmax(f.max(axis=0) - f.min(axis=0)))
        left = leaves // 2
        cut = len(idx) * left // leaves  # the clusters keep about V / ⌈V / cluster⌉ vertices each
        part = np.argpartition(f[:, axis], cut)
        stack += [(idx[part[cut:]], leaves - left), (idx[part[:cut]], left)]
    return labels


def _top(vec: np.ndarray, keep: int) -> np.ndarray:
    """The ``keep`` largest-magnitude entries' positions of ``vec`` (all where it has fewer), ascending."""
    if vec.size <= keep:
        return np.arange(vec.size)
    return np.sort(np.argpartition(-np.abs(vec), keep - 1)[:keep])


def fit(index: np.ndarray, values: np.ndarray, positions: np.ndarray, normals: np.ndarray, size: int,
        cluster: int = CLUSTER, basis: int = BASIS, keep: int = KEEP, labels: np.ndarray | None = None) -> CPCA:
    """Clustered PCA of one object's rows.

    Parameters
    ----------
    index, values : (V, K, N) arrays
        The object's transport rows (:mod:`allfreq.transport`; values as float16 or float32, read a cluster at a
        time in float64).
    positions, normals : (V, 3) arrays
    size : int
        ``6 n²`` (bounce coefficients sit at ``size + j``).
    cluster, basis, keep : int
        Vertices per cluster (at most), principal vectors B, coefficients J kept per vector.
    labels : (V,) int array, optional
        The clusters, where they are made already (:func:`cluster_vertices` of the same vertices); else made
        here.
    """
    if cluster < 2 or basis < 1 or keep < 1:
        raise SpecError(f"--cpca {cluster},{basis},{keep}: clusters need 2 vertices or more, and at least one "
                        "vector and one coefficient")
    v, kk, _ = index.shape
    labels = cluster_vertices(positions, normals, cluster) if labels is None else np.asarray(labels, np.int32)
    order = np.argsort(labels, kind="stable").astype(np.int32)
    nc = int(labels.max()) + 1 if v else 0
    starts = np.concatenate([[0], np.cumsum(np.bincount(labels, minlength=nc))]).astype(np.int64)
    idx_dtype = np.uint16 if 2 * size <= 65536 else np.uint32
    b_idx = np.zeros((nc, kk, basis + 1, keep), dtype=idx_dtype)
    b_val = np.zeros((nc, kk, basis + 1, keep), dtype=np.float16)
    v_scale = np.ones((nc, kk, basis + 1), dtype=np.float32)
    weights = np.zeros((v, kk, basis), dtype=np.float16)
    w_scale = np.ones((nc, kk, basis), dtype=np.float32)
    for c in range(nc):
        rows = order[starts[c]:starts[c + 1]]
        for k in range(kk):
            idx = index[rows, k].astype(np.int64)
            val = np.asarray(values[rows, k], dtype=np.float64)
            sup, inv = np.unique(idx, return_inverse=True)
            x = np.zeros((len(rows), sup.size))
            np.add.at(x, (np.repeat(np.arange(len(rows)), idx.shape[1]), inv.reshape(-1)), val.reshape(-1))
            mu = x.mean(axis=0)
            vecs = [mu] + list(_principal(x - mu, basis))
            trunc = np.zeros((len(vecs), sup.size))
            for b, vec in enumerate(vecs):
                j = _top(vec, keep)
                b_idx[c, k, b, :j.size] = sup[j]
                v_scale[c, k, b] = _scale(vec[j], 0, root=True) if j.size else 1.0
                b_val[c, k, b, :j.size] = _quantize(vec[j], v_scale[c, k, b], root=True)
                trunc[b, j] = b_val[c, k, b, :j.size].astype(np.float64)  # as stored
            if len(vecs) > 1:  # weights refitted to the vectors as stored, then stored in 8 bits
                w = np.linalg.lstsq(trunc[1:].T, (x - trunc[0]).T, rcond=None)[0].T
                w_scale[c, k, :len(vecs) - 1] = _scale(w, 0)
                weights[rows, k, :len(vecs) - 1] = _quantize(w, w_scale[c, k, :len(vecs) - 1])
    return CPCA(order, starts, weights, b_idx, b_val, int(size),
                {"scheme": "cpca", "cluster": int(cluster), "basis": int(basis), "keep": int(keep),
                 "clusters": nc}, w_scale, v_scale)


#: Principal directions whose variance is below this share of the largest are left out (:func:`_principal`): the
#: Gram matrix's eigenvalues are exact to about 1e-16 of the largest, and a direction this weak carries 1e-12 of
#: the cluster's variance.
PRINCIPAL_FLOOR = 1e-12


def _principal(x: np.ndarray, basis: int) -> np.ndarray:
    """``(≤ basis, S)`` float64: the unit principal directions of the centred rows ``x (n, S)``, strongest first,
    from the eigenvectors ``u`` of the ``n × n`` Gram matrix ``x xᵀ`` (``xᵀ u`` normalised): what
    ``np.linalg.svd(x)``'s first rows of ``vt`` span (up to sign), where a cluster has far fewer rows (at most
    :data:`CLUSTER`) than coefficients in its support (about 2,000): 1.3 against 2.7 ms a cluster and term on the
    100k knot, a 470k knot's fit 41.9 → 30.6 s (2026-12-25). Directions under :data:`PRINCIPAL_FLOOR` of the
    largest variance are left out."""
    w, u = np.linalg.eigh(x @ x.T)
    order = np.argsort(w)[::-1][:basis]
    w, u = w[order], u[:, order]
    if not w.size or w[0] <= 0:
        return np.zeros((0, x.shape[1]))
    vt = u[:, w > PRINCIPAL_FLOOR * w[0]].T @ x
    return vt / np.linalg.norm(vt, axis=1, keepdims=True)


def reconstruct(cp: CPCA, rows: np.ndarray, k: int, width: int) -> np.ndarray:
    """The dense ``(len(rows), width)`` float64 reconstruction of term ``k`` of the vertices ``rows`` (brute
    force: tests and :func:`relight_reference`)."""
    lab = cp.labels()[rows]
    out = np.zeros((len(rows), width))
    for c in np.unique(lab):
        sel = np.flatnonzero(lab == c)
        vecs = np.zeros((cp.basis_index.shape[2], width))
        for b in range(vecs.shape[0]):
            np.add.at(vecs[b], cp.basis_index[c, k, b].astype(np.int64), cp.basis_value[c, k, b].astype(np.float64))
        w = cp.weights[rows[sel], k].astype(np.float64)
        out[sel] = vecs[0] + w @ vecs[1:]
    return out


def relight_reference(cp: CPCA, light: np.ndarray, bounce_light: np.ndarray | None = None,
                      tint: np.ndarray | None = None) -> np.ndarray:
    """``(V, K, 3)`` float64: every vertex's rebuilt rows against the dense ``light (6 n², 3)`` (and the bounce
    half against ``bounce_light``, tinted by ``tint (V, K, 3)``), in numpy."""
    v, kk, _ = cp.weights.shape
    size = cp.size
    full = np.concatenate([light, light if bounce_light is None else bounce_light]).astype(np.float64)
    out = np.zeros((v, kk, 3))
    rows = np.arange(v)
    for k in range(kk):
        x = reconstruct(cp, rows, k, 2 * size)
        direct = x[:, :size] @ full[:size]
        bounce = x[:, size:] @ full[size:]
        out[:, k] = direct + (bounce if tint is None else tint[:, k].astype(np.float64) * bounce)
    return out


@nb.njit(parallel=True, cache=True, nogil=True, fastmath=True)
def _relight_cpca(order, starts, weights, b_idx, b_val, lengths, half, light, size, tint, out):
    """The kernel of :func:`relight_cpca`: per cluster, the light's projections on its vectors (direct and bounce
    halves apart), then per vertex ``B`` products. ``weights`` and ``b_val`` are float16 bit patterns (uint16)
    read through ``half``; ``light (2 size, 3)`` is the direct light then the blurred full one; a vector's entries
    are read up to ``lengths`` (its last nonzero one)."""
    nc = starts.size - 1
    kk, nb1 = b_idx.shape[1], b_idx.shape[2]
    tinted = tint.shape[0] == weights.shape[0]
    for c in nb.prange(nc):
        proj = np.zeros((kk, nb1, 6), dtype=np.float32)
        for k in range(kk):
            for b in range(nb1):
                r = np.float32(0.0)
                g = np.float32(0.0)
                bl = np.float32(0.0)
                rb = np.float32(0.0)
                gb = np.float32(0.0)
                bb = np.float32(0.0)
                for j in range(lengths[c, k, b]):
                    x = half[b_val[c, k, b, j]]
                    i = b_idx[c, k, b, j]
                    if i < size:
                        r += x * light[i, 0]
                        g += x * light[i, 1]
                        bl += x * light[i, 2]
                    else:
                        rb += x * light[i, 0]
                        gb += x * light[i, 1]
                        bb += x * light[i, 2]
                proj[k, b, 0] = r
                proj[k, b, 1] = g
                proj[k, b, 2] = bl
                proj[k, b, 3] = rb
                proj[k, b, 4] = gb
                proj[k, b, 5] = bb
        for q in range(starts[c], starts[c + 1]):
            v = order[q]
            for k in range(kk):  # scalar sums (a small array here was a heap allocation a vertex and term)
                a0 = proj[k, 0, 0]
                a1 = proj[k, 0, 1]
                a2 = proj[k, 0, 2]
                a3 = proj[k, 0, 3]
                a4 = proj[k, 0, 4]
                a5 = proj[k, 0, 5]
                for b in range(1, nb1):
                    w = half[weights[v, k, b - 1]]
                    a0 += w * proj[k, b, 0]
                    a1 += w * proj[k, b, 1]
                    a2 += w * proj[k, b, 2]
                    a3 += w * proj[k, b, 3]
                    a4 += w * proj[k, b, 4]
                    a5 += w * proj[k, b, 5]
                if tinted:
                    out[v, k, 0] = a0 + tint[v, k, 0] * a3
                    out[v, k, 1] = a1 + tint[v, k, 1] * a4
                    out[v, k, 2] = a2 + tint[v, k, 2] * a5
                else:
                    out[v, k, 0] = a0 + a3
                    out[v, k, 1] = a1 + a4
                    out[v, k, 2] = a2 + a5


@nb.njit(parallel=True, cache=True, nogil=True, fastmath=True)
def _combine_cpca(order, starts, wq, wscale, proj_d, proj_b, kk, nb1, tint, out):
    """The second half of :func:`_relight_cpca` from projections made elsewhere: ``proj_d``, ``proj_b``
    ``(C K (B + 1), 3)`` float32, vector ``(c K + k)(B + 1) + b``'s dot product with the direct and bounce
    lights; ``wq`` the weights cluster by cluster (:meth:`CPCA.cluster_weights_q8`, int8, or
    :meth:`CPCA.cluster_weights`, float32), so that the innermost loop runs over a cluster's vertices, front to
    back; each cluster's scale on a vector ``wscale (C, K, B)`` (ones for float32 weights) is folded into that
    vector's projection once, so that loop reads one byte a weight where the file's 8-bit weights are held.
    With ``tint (V, K, 3)`` the bounce half is summed apart and tinted per vertex; with an empty ``tint`` the
    caller has folded it into ``proj_d`` (:func:`combine`) and ``proj_b`` is not read: half the sums, and no
    tint to read (48 MB at 1M vertices)."""
    nc = starts.size - 1
    nbv = nb1 - 1
    tinted = tint.shape[0] == out.shape[0]
    nh = 6 if tinted else 3
    for c in nb.prange(nc):
        s0 = starts[c]
        n = starts[c + 1] - s0
        acc = np.empty((kk, nh, n), dtype=np.float32)
        for k in range(kk):
            r = (c * kk + k) * nb1
            for ch in range(3):
                acc[k, ch, :] = proj_d[r, ch]
                if tinted:
                    acc[k, 3 + ch, :] = proj_b[r, ch]
            for b in range(1, nb1):
                base = (s0 * kk + k * n) * nbv + (b - 1) * n  # block [k][b - 1][q] of cluster c
                w = wq[base:base + n]
                s = wscale[c, k, b - 1]
                for ch in range(3):
                    pd = proj_d[r + b, ch] * s
                    if tinted:
                        pb = proj_b[r + b, ch] * s
                        for q in range(n):
                            x = np.float32(w[q])
                            acc[k, ch, q] += x * pd
                            acc[k, 3 + ch, q] += x * pb
                    else:
                        for q in range(n):
                            acc[k, ch, q] += np.float32(w[q]) * pd
        for q in range(n):
            v = order[s0 + q]
            for k in range(kk):
                if tinted:
                    for ch in range(3):
                        out[v, k, ch] = acc[k, ch, q] + tint[v, k, ch] * acc[k, 3 + ch, q]
                else:
                    for ch in range(3):
                        out[v, k, ch] = acc[k, ch, q]


def combine(cp: CPCA, proj_d: np.ndarray, proj_b: np.ndarray | None = None, tint: np.ndarray | None = None,
            out: np.ndarray | None = None) -> np.ndarray:
    """``t (V, K, 3)`` float32 from the light's projections on every cluster vector: ``proj_d`` on their direct
    halves and ``proj_b`` on their bounce halves (zero where None), ``(C K (B + 1), 3)`` in the order of
    :attr:`CPCA.basis_index` (the column layout of :class:`allfreq.relight.PRTScene` makes them). Its result is
    :func:`relight_cpca`'s summed in another order, with the weights as the file stores them (``q ·
    weight_scale``, :meth:`CPCA.cluster_weights_q8`) where :func:`relight_cpca` reads their float16 roundings
    (2⁻¹² apart, relative). ``tint`` is ``(V, K, 3)``, or its one value ``(K, 3)`` (:func:`one_tint`): one value
    (or none) is folded into the direct projections, ``proj_d + tint · proj_b``, and the vertices sum one half."""
    v, kk, _ = cp.weights.shape
    nb1 = cp.basis_index.shape[2]
    if out is None:
        out = np.empty((v, kk, 3), dtype=np.float32)
    folded = fold(cp, proj_d, proj_b, tint)  # one tint (or none) folded into the direct half: one half summed
    if folded.shape[3] == 1:
        pd = pb = np.ascontiguousarray(folded.reshape(-1, 3))
        tn = NO_TINT
    else:  # a tint by vertex: both halves, tinted per vertex
        pd, pb = (np.ascontiguousarray(x, dtype=np.float32) for x in (proj_d, proj_b))
        tn = np.ascontiguousarray(tint, np.float32)
    wq = cp.cluster_weights_q8()
    if wq is not None:
        _combine_cpca(cp.order, cp.starts, wq, np.ascontiguousarray(cp.weight_scale, np.float32), pd, pb, kk, nb1,
                      tn, out)
    else:  # float16 weights (a version 8 file): their float32 copy, unscaled
        _combine_cpca(cp.order, cp.starts, cp.cluster_weights(), np.ones((cp.clusters, kk, nb1 - 1), np.float32),
                      pd, pb, kk, nb1, tn, out)
    return out


def one_tint(tint: np.ndarray | None) -> np.ndarray | None:
    """``(K, 3)``: the bounce tint where it is one value for the whole object (an untextured material: every
    vertex's ``tint (V, K, 3)`` row alike), else None (no tint, or one that varies by vertex)."""
    if tint is None or not len(tint):
        return None
    first = tint[0]
    if not np.array_equal(tint[:64], np.broadcast_to(first, tint[:64].shape)):  # most varying tints end here
        return None
    return np.array(first, dtype=np.float32) if bool(np.all(tint == first)) else None


def fold(cp: CPCA, proj_d: np.ndarray, proj_b: np.ndarray | None = None,
         tint: np.ndarray | None = None) -> np.ndarray:
    """The light's projections as a client that holds the weights sums them (the viewer's server side):
    ``(C, K, B + 1, H, 3)`` float32, ``H = 1`` where the bounce half folds into the direct one (no bounce half, no
    tint, or one tint for the whole object: ``proj_d + tint · proj_b``), ``H = 2`` (direct, bounce) where the tint
    varies by vertex. ``proj_d``, ``proj_b`` as :func:`combine` takes them; :func:`expand` sums them back.
    ``tint`` is ``(V, K, 3)``, looked through for one value (:func:`one_tint`), or that value ``(K, 3)`` itself
    (a caller that relights often finds it once)."""
    nc, kk, nb1, _ = cp.basis_index.shape
    pd = np.asarray(proj_d, dtype=np.float32).reshape(nc, kk, nb1, 1, 3)
    if proj_b is None:
        return np.ascontiguousarray(pd)
    pb = np.asarray(proj_b, dtype=np.float32).reshape(nc, kk, nb1, 1, 3)
    if tint is None:
        return pd + pb
    same = tint if tint.ndim == 2 else one_tint(tint)
    if same is not None:
        return pd + same[None, :, None, None, :] * pb
    return np.concatenate([pd, pb], axis=3)


def expand(labels: np.ndarray, weights: np.ndarray, folded: np.ndarray,
           tint: np.ndarray | None = None) -> np.ndarray:
    """``t (V, K', 3)`` float64 from :func:`fold`'s projections ``(C, K', B + 1, H, 3)`` (K' ≤ K terms), each
    vertex's ``labels (V,)`` and ``weights (V, K, B)``, and with ``H = 2`` the ``tint (V, K, 3)``: in numpy, what
    the page computes from the server's projections (tests)."""
    kk = folded.shape[1]
    p = folded[np.asarray(labels)].astype(np.float64)  # (V, K', B + 1, H, 3)
    w = np.asarray(weights, dtype=np.float64)[:, :kk]
    halves = p[:, :, 0] + np.einsum("vkb,vkbhc->vkhc", w, p[:, :, 1:])
    if folded.shape[3] == 1:
        return halves[:, :, 0]
    return halves[:, :, 0] + np.asarray(tint, dtype=np.float64)[:, :kk] * halves[:, :, 1]


def quantize_projections(folded: np.ndarray, weight_scale: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """:func:`fold`'s projections in 8 bits, for a client that sums the 8-bit weights ``q`` the file stores (the
    viewer's server side: 1 byte a number where float16 took 2, so a light change at 1M vertices sends 0.97 MB,
    1.94 MB with ``H = 2``).

    Each cluster's weight scale on a vector is folded into that vector's projection, ``P'_b = P_b · s_b``
    (``s``: :attr:`CPCA.weight_scale`), so that ``t = P'_0 + Σ_b q_b P'_b``. Then, per cluster, term and half,
    the mean's projection ``P'_0`` and the vectors' ``P'_1..B`` each get a scale, their largest magnitude, and
    :data:`QUANT_MAX` linear steps either side of zero. The vectors' ``P'_b`` share one scale because each meets
    a weight of at most :data:`QUANT_MAX` steps: ``q_b P'_b`` is a share of ``t`` like ``P'_0``.

    Parameters
    ----------
    folded : (C, K', B + 1, H, 3) float32
        :func:`fold`'s projections (``K' ≤ K``).
    weight_scale : (C, K, B) float32
        The clusters' weight scales.

    Returns
    -------
    base : float
        The largest of the scales (1 where all are zero).
    scales : (C, K', H, 2) float16
        The mean's and the vectors' scales over ``base``, rounded up, so that no number exceeds its scale.
    q : (C, K', B + 1, H, 3) int8
        ``P'`` in steps of ``scale · base / QUANT_MAX``: each within half a step of it.
    """
    p = np.ascontiguousarray(folded, dtype=np.float32)
    ws = np.ascontiguousarray(np.asarray(weight_scale, np.float32)[:, : p.shape[1]])
    top = np.zeros(p.shape[:2] + (p.shape[3], 2), dtype=np.float32)  # (C, K', H, 2)
    _projection_tops(p, ws, top)
    base = float(top.max(initial=0.0)) or 1.0
    scales = (top / base * np.float32(1 + 2.0 ** -10)).astype(np.float16)  # rounded up past float16's 2^-11
    q = np.empty(p.shape, dtype=np.int8)
    # a scale below float16's smallest (2^-24 of the largest) is zero: its numbers are then zero too
    _quantize_projections(p, ws, _projection_steps(scales, base, p.shape[2])[..., 0], q)
    return base, scales, q


@nb.njit(parallel=True, cache=True, nogil=True)
def _projection_tops(p, ws, top):
    """``top (C, K', H, 2)``: the largest ``|P'_0|`` and ``|P'_b| = |P_b| s_b`` of each cluster, term and half."""
    for c in nb.prange(p.shape[0]):
        for k in range(p.shape[1]):
            for b in range(p.shape[2]):
                s = np.float32(1.0) if b == 0 else ws[c, k, b - 1]
                j = 0 if b == 0 else 1
                for h in range(p.shape[3]):
                    for ch in range(3):
                        a = abs(p[c, k, b, h, ch] * s)
                        if a > top[c, k, h, j]:
                            top[c, k, h, j] = a


@nb.njit(parallel=True, cache=True, nogil=True)
def _quantize_projections(p, ws, step, q):
    """``q``: ``P'`` (``P_b s_b``, the mean's unscaled) in ``step (C, K', B + 1, H)``, rounded and clipped to
    :data:`QUANT_MAX` (0 where the step is)."""
    for c in nb.prange(p.shape[0]):
        for k in range(p.shape[1]):
            for b in range(p.shape[2]):
                s = np.float32(1.0) if b == 0 else ws[c, k, b - 1]
                for h in range(p.shape[3]):
                    st = step[c, k, b, h]
                    for ch in range(3):
                        x = 0.0 if st <= 0 else np.rint(p[c, k, b, h, ch] * s / st)
                        q[c, k, b, h, ch] = max(-QUANT_MAX, min(QUANT_MAX, x))


def _projection_steps(scales: np.ndarray, base: float, nb1: int) -> np.ndarray:
    """``(C, K', B + 1, H, 1)`` float32: the step of each number of :func:`quantize_projections`, the mean's
    (vector 0) and the vectors' scales over :data:`QUANT_MAX`."""
    s = scales.astype(np.float32) * np.float32(base / QUANT_MAX)  # (C, K', H, 2)
    step = np.empty(s.shape[:2] + (nb1,) + s.shape[2:3] + (1,), dtype=np.float32)
    step[:, :, 0, :, 0] = s[..., 0]
    step[:, :, 1:, :, 0] = s[:, :, None, :, 1]
    return step


def dequantize_projections(base: float, scales: np.ndarray, q: np.ndarray) -> np.ndarray:
    """``P' (C, K', B + 1, H, 3)`` float32 of :func:`quantize_projections` (each cluster's weight scales folded
    in): :func:`expand` with the 8-bit weights ``q`` gives ``t``, as the page sums it."""
    return q.astype(np.float32) * _projection_steps(scales, base, q.shape[2])


def relight_cpca(cp: CPCA, light: np.ndarray, bounce_light: np.ndarray | None = None,
                 tint: np.ndarray | None = None, out: np.ndarray | None = None) -> np.ndarray:
    """``t (V, K, 3)`` float32 of a compressed object under the dense ``light (6 n², 3)`` float32; the bounce
    half meets ``bounce_light`` (default ``light``) and is scaled by ``tint (V, K, 3)`` where given."""
    v, kk, _ = cp.weights.shape
    both = np.ascontiguousarray(np.concatenate([light, light if bounce_light is None else bounce_light]),
                                dtype=np.float32)
    if out is None:
        out = np.empty((v, kk, 3), dtype=np.float32)
    _relight_cpca(cp.order, cp.starts, cp.weights.view(np.uint16), cp.basis_index, cp.basis_value.view(np.uint16),
                  cp.lengths(), HALF_TABLE, both, cp.size,
                  NO_TINT if tint is None else np.ascontiguousarray(tint, np.float32), out)
    return out


def compress_prt(prt, cluster: int = CLUSTER, basis: int = BASIS, keep: int = KEEP):
    """A copy of ``prt`` (:class:`allfreq.prt.PRTFile`) whose objects hold their transport compressed, in memory
    (the rows of the copy are ``(V_i, K_i, 0)``; the arrays they share are not copied): what ``precompute
    --compress cpca`` writes, from a file made without it (benchmarks and the Python API)."""
    from dataclasses import replace

    size = 6 * prt.cube * prt.cube
    objects = []
    for o in prt.objects:
        if o.cpca is not None:
            objects.append(o)
            continue
        a, b = o.meta["vertex_range"]
        cp = fit(o.index, o.values_f32(), prt.vertices[a:b], prt.normals[a:b], size, cluster, basis, keep)
        v, k = o.index.shape[:2]
        objects.append(replace(o, meta=o.meta | {"compress": dict(cp.meta)}, index=np.zeros((v, k, 0), np.uint16),
                               value=np.zeros((v, k, 0), np.float16), scale=None, cpca=cp))
    return replace(prt, objects=objects)
