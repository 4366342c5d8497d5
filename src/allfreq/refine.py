"""Receiver refinement: split mesh edges where the transport changes, so that shadows are as sharp as the light.

Transport lives on vertices; a shadow can only be as sharp as the mesh under it. :func:`split_edges` splits the
marked edges of a triangle mesh at their midpoints and re-triangulates every face around them (red refinement:
a face with three split edges becomes four, with one split edge two; a face with two is closed to three, so no
long sliver appears), which keeps the mesh conforming (no T-junctions). The input vertices keep their indices
and attributes; new vertices are appended. New positions lie on the input triangles (linear midpoints), so the
surface, and every ray cast against it, is unchanged: only where it is sampled changes. Normals, tangents and
UVs are interpolated.

:func:`edge_differences` is the light-independent measure that drives it: for every edge, the relative L2
distance between the transport vectors at its two ends, in the Haar domain (orthonormal, so the same as the
energy of the difference of the directional transport ``V · F · cos · dω`` over the cube), over every term,
relative to the larger end's norm. ``allfreq precompute`` (``--refine auto``) splits the edges above
``--refine-threshold`` longest-difference first, computes the transport of the new vertices only, and repeats
(docs/refinement.md).
"""

from __future__ import annotations

import numba as nb
import numpy as np

from .mesh import Mesh

__all__ = ["unique_edges", "split_edges", "closure", "edge_differences", "is_coarse", "presplit", "refine_step",
           "DEFAULT_THRESHOLD", "MAX_PASSES", "MAX_EDGE_FRACTION", "MIN_EDGE_FRACTION", "COARSE_EDGE_FRACTION"]

#: Edges whose ends' transport differs by more than this (relative L2) are split (``--refine-threshold``).
DEFAULT_THRESHOLD = 0.05
#: Refinement passes at most (each halves the edges it splits).
MAX_PASSES = 8
#: Before any transport is computed, edges longer than this fraction of the scene's bounding-box diagonal are
#: split (uniformly), so that the first measurement sees the shadows at all.
MAX_EDGE_FRACTION = 1.0 / 40
#: Edges shorter than this fraction of the diagonal are never split (a discontinuity stays one edge wide).
MIN_EDGE_FRACTION = 1.0 / 2000
#: ``--refine auto`` refines no object of a scene of one: against Mitsuba ``path`` (max_depth 3) under the sky,
#: ``roughconductor`` α 0.3, the defaults, 2026-12-24: a lone 7,350-vertex knot refined to 27,344 vertices was
#: 4.87% off against 4.96% unrefined, in 3.9× the time; a 7,400-vertex bumpy sphere 3.25% either way (3.4×); a
#: 2,000-vertex knot 4.97% against 4.96% (9×), a 2,000-vertex bumpy sphere 3.24% against 3.23% (8×). The
#: refinement's gains are shadows cast on a coarse receiver by another object (docs/refinement.md).
LONE_OBJECTS = False
#: An object is refined (``--refine auto``) when its median edge is longer than this fraction of the diagonal.
#: Dense meshes are left alone: on a curved, finely tessellated object the transport changes from vertex to
#: vertex with the normal, and linear interpolation already follows that. Measured on a torus knot standing on
#: a 5 × 5 floor (docs/refinement.md): a 2-triangle floor (0.70) goes from 51% to 4.8% of Mitsuba for 20,000
#: vertices; a 10,000-vertex floor (0.0071) only from 5.1% to 4.7% at 1.8× the time, so it is left alone, as is
#: a 20,000-vertex knot (0.0028 in that scene, 0.0068 on its own).
COARSE_EDGE_FRACTION = 1.0 / 100


def unique_edges(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(edges (E, 2) int64, sorted pairs; face_edges (F, 3))``: edge ``j`` of face ``f`` joins corners ``j`` and
    ``j + 1`` (mod 3)."""
    f = np.asarray(faces, dtype=np.int64)
    pairs = np.stack([f, np.roll(f, -1, axis=1)], axis=-1).reshape(-1, 2)
    pairs.sort(axis=1)
    edges, inverse = np.unique(pairs, axis=0, return_inverse=True)
    return edges, inverse.reshape(-1, 3)


def long_edges(mesh: Mesh, edges: np.ndarray, max_length: float) -> np.ndarray:
    """``(E,) bool``: edges longer than ``max_length``."""
    d = mesh.vertices[edges[:, 0]] - mesh.vertices[edges[:, 1]]
    return np.einsum("ij,ij->i", d, d) > max_length * max_length


def edge_lengths(mesh: Mesh, edges: np.ndarray) -> np.ndarray:
    return np.linalg.norm(mesh.vertices[edges[:, 0]] - mesh.vertices[edges[:, 1]], axis=1)


def closure(face_edges: np.ndarray, marked: np.ndarray) -> np.ndarray:
    """``marked`` with the third edge of every face that has two marked edges marked too, until none has two."""
    marked = np.asarray(marked, dtype=bool).copy()
    while True:
        two = marked[face_edges].sum(axis=1) == 2
        if not two.any():
            return marked
        marked[face_edges[two].reshape(-1)] = True


def split_edges(mesh: Mesh, edges: np.ndarray, face_edges: np.ndarray, marked: np.ndarray) -> Mesh:
    """The mesh with the ``marked (E,)`` edges split at their midpoints, conforming (module docstring).

    Faces with two marked edges get the third marked too (red closure, repeated until stable), so every face
    is left whole, halved (one marked edge) or quartered (three). Input vertices keep their indices; the new
    ones follow in edge order. Orientation is kept.
    """
    marked = closure(face_edges, marked)
    nv = mesh.n_vertices
    new_id = np.full(edges.shape[0], -1, dtype=np.int64)
    sel = np.flatnonzero(marked)
    new_id[sel] = nv + np.arange(sel.size)
    a, b = edges[sel, 0], edges[sel, 1]
    verts = np.concatenate([mesh.vertices, 0.5 * (mesh.vertices[a] + mesh.vertices[b])])
    nrm = mesh.normals[a] + mesh.normals[b]
    length = np.linalg.norm(nrm, axis=1, keepdims=True)
    nrm = np.where(length > 1e-12, nrm / np.maximum(length, 1e-30), mesh.normals[a])
    tng = mesh.tangents[a] + mesh.tangents[b]
    tng -= np.sum(tng * nrm, axis=1, keepdims=True) * nrm
    tl = np.linalg.norm(tng, axis=1, keepdims=True)
    fallback = mesh.tangents[a] - np.sum(mesh.tangents[a] * nrm, axis=1, keepdims=True) * nrm
    tng = np.where(tl > 1e-9, tng / np.maximum(tl, 1e-30), fallback / np.maximum(
        np.linalg.norm(fallback, axis=1, keepdims=True), 1e-30))
    uvs = None if mesh.uvs is None else np.concatenate([mesh.uvs, 0.5 * (mesh.uvs[a] + mesh.uvs[b])])
    colors = None if mesh.colors is None else np.concatenate([mesh.colors, 0.5 * (mesh.colors[a] + mesh.colors[b])])
    f = mesh.faces
    m = new_id[face_edges]  # (F, 3): the midpoint of edge j (corners j, j+1) or -1
    count = (m >= 0).sum(axis=1)
    out = [f[count == 0]]
    q = count == 3
    if q.any():
        c0, c1, c2 = f[q, 0], f[q, 1], f[q, 2]
        m01, m12, m20 = m[q, 0], m[q, 1], m[q, 2]
        out += [np.stack(t, axis=1) for t in ((c0, m01, m20), (m01, c1, m12), (m20, m12, c2), (m01, m12, m20))]
    h = np.flatnonzero(count == 1)
    if h.size:
        j = np.argmax(m[h] >= 0, axis=1)  # the split edge joins corners j and j+1; the opposite corner is j+2
        cj, cj1, cj2 = f[h, j], f[h, (j + 1) % 3], f[h, (j + 2) % 3]
        mid = m[h, j]
        out += [np.stack((cj, mid, cj2), axis=1), np.stack((mid, cj1, cj2), axis=1)]
    faces = np.concatenate(out)
    nrm_all = np.concatenate([mesh.normals, nrm])
    tng_all = np.concatenate([mesh.tangents, tng])
    hand = None if mesh.handedness is None else np.concatenate([mesh.handedness, mesh.handedness[a]])
    return Mesh(verts, faces, nrm_all, tng_all, uvs, mesh.name, mesh.content_hash, list(mesh.notes), colors, hand)


@nb.njit(parallel=True, cache=True, nogil=True)
def _edge_differences(edges, index, value, size, out):
    """Relative L2 difference of the sparse transport rows ``(V, K, N)`` at the two ends of every edge."""
    e = edges.shape[0]
    kk, n = index.shape[1], index.shape[2]
    nblocks = (e + 255) // 256
    for blk in nb.prange(nblocks):
        dense = np.zeros(size, dtype=np.float64)
        for q in range(blk * 256, min(e, blk * 256 + 256)):
            a, b = edges[q, 0], edges[q, 1]
            na = nb_ = diff = 0.0
            for k in range(kk):
                for s in range(n):
                    x = np.float64(value[a, k, s])
                    dense[index[a, k, s]] += x
                    na += x * x
                for s in range(n):
                    y = np.float64(value[b, k, s])
                    dense[index[b, k, s]] -= y
                    nb_ += y * y
                for s in range(n):  # every nonzero of the difference sits at one of the two rows' indices
                    j = index[a, k, s]
                    diff += dense[j] * dense[j]
                    dense[j] = 0.0
                for s in range(n):
                    j = index[b, k, s]
                    diff += dense[j] * dense[j]
                    dense[j] = 0.0
            ref = max(na, nb_)
            out[q] = np.sqrt(diff / ref) if ref > 0.0 else 0.0


def edge_differences(edges: np.ndarray, index: np.ndarray, value: np.ndarray, size: int) -> np.ndarray:
    """``(E,)``: ``||T_a − T_b|| / max(||T_a||, ||T_b||)`` over all terms, for the rows ``index``/``value``
    ``(V, K, N)`` (flat Haar indices below ``size``; padding slots hold value 0)."""
    out = np.empty(edges.shape[0])
    _edge_differences(np.ascontiguousarray(edges, dtype=np.int64), np.ascontiguousarray(index, dtype=np.int64),
                      np.ascontiguousarray(value, dtype=np.float32), int(size), out)
    return out


def is_coarse(mesh: Mesh, diagonal: float) -> bool:
    """Whether ``--refine auto`` refines this mesh (:data:`COARSE_EDGE_FRACTION`)."""
    edges, _ = unique_edges(mesh.faces)
    return bool(np.median(edge_lengths(mesh, edges)) > COARSE_EDGE_FRACTION * diagonal)


def _split_within(mesh: Mesh, edges: np.ndarray, face_edges: np.ndarray, score: np.ndarray, budget: int) -> Mesh:
    """Split the edges (:func:`unique_edges` of ``mesh``) with ``score > 0``, highest first, as many as ``budget``
    new vertices allow (after the closure)."""
    cand = np.flatnonzero(score > 0)
    if cand.size == 0 or budget <= 0:
        return mesh
    cand = cand[np.argsort(-score[cand], kind="stable")]
    m = min(cand.size, budget)
    while m > 0:
        marked = np.zeros(edges.shape[0], dtype=bool)
        marked[cand[:m]] = True
        count = int(closure(face_edges, marked).sum())
        if count <= budget:
            return split_edges(mesh, edges, face_edges, marked)
        m = min(m - 1, int(m * budget / count))
    return mesh


def presplit(mesh: Mesh, diagonal: float, budget: int) -> Mesh:
    """Split edges longer than :data:`MAX_EDGE_FRACTION` of the diagonal, longest first, until none is left or
    ``budget`` new vertices are spent."""
    start = mesh.n_vertices
    for _ in range(64):
        edges, face_edges = unique_edges(mesh.faces)
        length = edge_lengths(mesh, edges)
        score = np.where(length > MAX_EDGE_FRACTION * diagonal, length, 0.0)
        left = budget - (mesh.n_vertices - start)
        nxt = _split_within(mesh, edges, face_edges, score, left)
        if nxt is mesh:
            return mesh
        mesh = nxt
    return mesh


def refine_step(mesh: Mesh, index: np.ndarray, value: np.ndarray, size: int, diagonal: float, threshold: float,
                budget: int) -> Mesh:
    """One refinement pass: split the edges whose transport difference (:func:`edge_differences`) exceeds
    ``threshold`` and that are longer than :data:`MIN_EDGE_FRACTION` of the diagonal, largest difference first,
    within ``budget`` new vertices. ``index``/``value`` ``(V, K, N)`` are the mesh's transport rows."""
    edges, face_edges = unique_edges(mesh.faces)
    diff = edge_differences(edges, index, value, size)
    score = np.where((diff > threshold) & (edge_lengths(mesh, edges) > MIN_EDGE_FRACTION * diagonal), diff, 0.0)
    return _split_within(mesh, edges, face_edges, score, budget)
