"""Triangle meshes: built-in procedural meshes, loading with trimesh, validation, normals and tangents.

A :class:`Mesh` holds ``vertices (V, 3)``, ``faces (F, 3)``, per-vertex shading ``normals (V, 3)`` and
``tangents (V, 3)`` (conventions.md, "Local shading frame"), and optional ``uvs (V, 2)``.

Built-ins, usable wherever a mesh path is accepted (``builtin:NAME?key=value``):

- ``sphere`` — a cube-sphere of radius ``radius`` (default 1), ``vertices`` ≈ V;
- ``torus_knot`` — a (p, q) = (2, 3) torus knot tube lying in the x–z plane, ``vertices`` ≈ V (rich
  self-shadowing);
- ``blob`` — a bumpy sphere, ``vertices`` ≈ V;
- ``ground`` — a square floor at y = 0 facing +Y, side ``size`` (default 6), ``vertices`` ≈ V.
"""

from __future__ import annotations

import hashlib
import math
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ._spec import as_float, as_int, is_builtin, resolve_builtin
from .errors import InputError

__all__ = ["Mesh", "load_mesh", "from_arrays", "BUILTIN_MESHES", "vertex_normals", "vertex_tangents",
           "tangent_space", "face_derivatives", "MeshWarning",
           "unweld"]


class MeshWarning(UserWarning):
    """Something about a mesh was repaired (degenerate faces skipped, ...)."""


@dataclass
class Mesh:
    """A triangle mesh with shading frames.

    Attributes
    ----------
    vertices : (V, 3) float64
    faces : (F, 3) int64
    normals : (V, 3) float64, unit
    tangents : (V, 3) float64, unit, orthogonal to ``normals``
    uvs : (V, 2) float64 or None
    colors : (V, 3) float64 or None
        Vertex colours (glTF ``COLOR_0``) as the factor they multiply the material's colour by, relative to the
        colour the material was precomputed at (:mod:`allfreq.texture`, "vertex colours"); None for none.
    name : str
    content_hash : str
        sha256 of the input (file bytes, or the built-in's canonical name).
    notes : list of str
        What was repaired on loading.
    """

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    tangents: np.ndarray
    uvs: np.ndarray | None = None
    name: str = "mesh"
    content_hash: str = ""
    notes: list[str] = field(default_factory=list)
    colors: np.ndarray | None = None
    #: ``(V,)`` ±1: the sign of a normal map's bitangent, ``b = w · n × t`` (glTF's ``TANGENT.w``, or
    #: :func:`tangent_space`'s); None: +1 everywhere
    handedness: np.ndarray | None = None

    @property
    def n_vertices(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])

    def permuted(self, order: np.ndarray) -> Mesh:
        """The same surface with its vertices renumbered: new vertex ``i`` is old vertex ``order[i]`` (every
        per-vertex array follows, the faces are renumbered, the triangles and their order stay).

        >>> import numpy as np
        >>> m = Mesh(np.eye(3), np.array([[0, 1, 2]]), np.tile([0.0, 0, 1], (3, 1)), np.tile([1.0, 0, 0], (3, 1)))
        >>> p = m.permuted(np.array([2, 0, 1]))
        >>> bool(np.array_equal(p.vertices[p.faces], m.vertices[m.faces]))
        True
        """
        order = np.asarray(order, dtype=np.int64)
        if order.shape != (self.n_vertices,) or not np.array_equal(np.sort(order), np.arange(self.n_vertices)):
            raise ValueError(f"a permutation of the {self.n_vertices} vertices is needed")
        new_of = np.empty_like(order)
        new_of[order] = np.arange(order.size)

        def pick(a):
            return None if a is None else a[order]

        return Mesh(self.vertices[order], new_of[self.faces], self.normals[order], self.tangents[order],
                    pick(self.uvs), self.name, self.content_hash, list(self.notes), pick(self.colors),
                    pick(self.handedness))

    def transformed(self, matrix: np.ndarray) -> Mesh:
        """The mesh under the affine ``matrix`` (4×4): normals by the inverse transpose, tangents by the matrix."""
        m = np.asarray(matrix, dtype=np.float64)
        lin, t = m[:3, :3], m[:3, 3]
        v = self.vertices @ lin.T + t
        n = self.normals @ np.linalg.inv(lin)
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        tg = self.tangents @ lin.T
        tg = tg - np.sum(tg * n, axis=1, keepdims=True) * n
        tg = _normalize_or(tg, _fallback_tangents(n))
        mirror = np.linalg.det(lin) < 0
        faces = self.faces[:, ::-1].copy() if mirror else self.faces
        hand = None if self.handedness is None else (-self.handedness if mirror else self.handedness)
        return Mesh(v, faces, n, tg, self.uvs, self.name, self.content_hash, list(self.notes), self.colors, hand)


def _normalize_or(v: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(v, axis=1, keepdims=True)
    ok = norm[:, 0] > 1e-12
    out = fallback.copy()
    out[ok] = v[ok] / norm[ok]
    return out


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals ``(V, 3)`` (sum of face cross products, normalised)."""
    v0, v1, v2 = (vertices[faces[:, i]] for i in range(3))
    fn = np.cross(v1 - v0, v2 - v0)  # 2 × area × unit normal
    acc = np.zeros_like(vertices)
    for i in range(3):
        np.add.at(acc, faces[:, i], fn)
    norm = np.linalg.norm(acc, axis=1, keepdims=True)
    return acc / np.where(norm > 0, norm, 1.0)


def _fallback_tangents(n: np.ndarray) -> np.ndarray:
    """The smooth tangent field of the conventions: Gram–Schmidt of world X (world Z where |n·X| > 0.99)."""
    a = np.where((np.abs(n[:, 0]) > 0.99)[:, None], np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]))
    t = a - np.sum(a * n, axis=1, keepdims=True) * n
    return t / np.linalg.norm(t, axis=1, keepdims=True)


def vertex_tangents(vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray,
                    uvs: np.ndarray | None = None) -> np.ndarray:
    """Unit tangents ``(V, 3)``: the direction of increasing ``u`` where UVs exist, else the smooth field."""
    fallback = _fallback_tangents(normals)
    if uvs is None:
        return fallback
    ft = face_derivatives(vertices, faces, uvs)[:, 0]
    acc = np.zeros_like(vertices)
    for i in range(3):
        np.add.at(acc, faces[:, i], ft)
    acc -= np.sum(acc * normals, axis=1, keepdims=True) * normals
    return _normalize_or(acc, fallback)


def face_derivatives(vertices: np.ndarray, faces: np.ndarray, uvs: np.ndarray) -> np.ndarray:
    """``(F, 2, 3)`` each face's ``∂p/∂u`` and ``∂p/∂v`` (world length per unit of texture coordinate), zero where
    its ``(u, v)`` triangle is degenerate (Mitsuba's rule for a mesh's ``dp_du``, ``dp_dv``)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    w = np.asarray(uvs, dtype=np.float64)
    e1, e2 = v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]
    du1, dv1 = (w[f[:, 1]] - w[f[:, 0]]).T
    du2, dv2 = (w[f[:, 2]] - w[f[:, 0]]).T
    det = du1 * dv2 - du2 * dv1
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(np.abs(det) > 1e-20, 1.0 / det, 0.0)[:, None]
    dpdu = (e1 * dv2[:, None] - e2 * dv1[:, None]) * r
    dpdv = (e2 * du1[:, None] - e1 * du2[:, None]) * r
    return np.ascontiguousarray(np.stack([dpdu, dpdv], axis=1))


def tangent_space(vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray,
                  uvs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(tangents (V, 3), handedness (V,))``: a normal map's tangent frame per vertex made as MikkTSpace makes it
    (what glTF asks for where a mesh has no ``TANGENT``): each face's ``∂p/∂u`` and image-up direction ``−∂p/∂v``
    (conventions.md, "Texture coordinates") projected onto the vertex's tangent plane, normalized and weighted by
    the face's angle at the vertex; the tangent is their mean, the handedness ``w = ±1`` the side of ``n × t`` the
    mean image-up lies on (the bitangent is ``w · n × t``). MikkTSpace also splits a vertex whose faces disagree
    in handedness or frame (a UV seam); a welded vertex here keeps one mean."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    n = np.asarray(normals, dtype=np.float64)
    p = v[f]  # (F, 3, 3)
    dp = face_derivatives(v, f, uvs)
    dpdu, up = dp[:, 0], -dp[:, 1]  # −∂p/∂v: the image's up
    t_acc, b_acc = np.zeros_like(v), np.zeros_like(v)
    for c in range(3):
        a, b = p[:, (c + 1) % 3] - p[:, c], p[:, (c + 2) % 3] - p[:, c]
        cosang = np.sum(a * b, axis=1) / np.maximum(np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-300)
        angle = np.arccos(np.clip(cosang, -1.0, 1.0))[:, None]
        nc = n[f[:, c]]
        for vec, acc in ((dpdu, t_acc), (up, b_acc)):
            proj = vec - np.sum(vec * nc, axis=1, keepdims=True) * nc
            proj = _normalize_or(proj, np.zeros_like(proj))
            np.add.at(acc, f[:, c], angle * proj)
    tangents = _normalize_or(t_acc - np.sum(t_acc * n, axis=1, keepdims=True) * n, _fallback_tangents(n))
    side = np.sum(np.cross(n, tangents) * b_acc, axis=1)
    return tangents, np.where(side < 0.0, -1.0, 1.0)


def _finish(vertices: np.ndarray, faces: np.ndarray, name: str, content_hash: str,
            uvs: np.ndarray | None = None, normals: np.ndarray | None = None,
            tangents: np.ndarray | None = None, colors: np.ndarray | None = None,
            handedness: np.ndarray | None = None) -> Mesh:
    """Validate, drop degenerate faces, compute normals and tangents."""
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or vertices.shape[0] == 0:
        raise InputError(f"{name}: no vertices")
    if faces.ndim != 2 or faces.shape[0] == 0:
        raise InputError(f"{name}: no faces (a point cloud or an empty mesh cannot be relit)")
    if faces.shape[1] != 3:
        raise InputError(f"{name}: faces must be triangles, got {faces.shape[1]} indices per face")
    if not np.isfinite(vertices).all():
        bad = int(np.count_nonzero(~np.isfinite(vertices).all(axis=1)))
        raise InputError(f"{name}: {bad} vertex position(s) are NaN or infinite")
    if faces.min() < 0 or faces.max() >= vertices.shape[0]:
        raise InputError(f"{name}: face indices out of range (0 to {vertices.shape[0] - 1})")
    notes = []
    v0, v1, v2 = (vertices[faces[:, i]] for i in range(3))
    area2 = np.linalg.norm(np.cross(v1 - v0, v2 - v0), axis=1)
    scale = float(np.max(np.ptp(vertices, axis=0))) or 1.0
    degenerate = (area2 <= 1e-14 * scale * scale) | (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) \
        | (faces[:, 0] == faces[:, 2])
    if degenerate.any():
        k = int(degenerate.sum())
        faces = faces[~degenerate]
        notes.append(f"skipped {k} degenerate face(s)")
        warnings.warn(f"{name}: skipped {k} degenerate face(s) of zero area", MeshWarning, stacklevel=3)
        if faces.shape[0] == 0:
            raise InputError(f"{name}: every face is degenerate")
    used = np.zeros(vertices.shape[0], dtype=bool)
    used[faces.reshape(-1)] = True
    if not used.all():
        # Drop unreferenced vertices so that every vertex has a surface (and a normal).
        remap = np.cumsum(used) - 1
        vertices = vertices[used]
        uvs = None if uvs is None else uvs[used]
        normals = None if normals is None else normals[used]
        tangents = None if tangents is None else tangents[used]
        colors = None if colors is None else colors[used]
        handedness = None if handedness is None else handedness[used]
        faces = remap[faces]
        notes.append(f"dropped {int((~used).sum())} unreferenced vertex(es)")
    if normals is None or not np.isfinite(normals).all() or (np.linalg.norm(normals, axis=1) < 1e-8).any():
        normals = vertex_normals(vertices, faces)
    else:
        normals = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    if tangents is None:
        tangents = vertex_tangents(vertices, faces, normals, uvs)
    else:
        tangents = tangents - np.sum(tangents * normals, axis=1, keepdims=True) * normals
        tangents = _normalize_or(tangents, _fallback_tangents(normals))
    return Mesh(vertices, faces, normals, tangents, uvs, name, content_hash, notes,
                None if colors is None else np.asarray(colors, dtype=np.float64),
                None if handedness is None else np.where(np.asarray(handedness) < 0, -1.0, 1.0))


def from_arrays(vertices: np.ndarray, faces: np.ndarray, name: str, normals: np.ndarray | None = None,
                uvs: np.ndarray | None = None, tangents: np.ndarray | None = None,
                colors: np.ndarray | None = None, handedness: np.ndarray | None = None) -> Mesh:
    """A :class:`Mesh` from arrays (a scene reader's geometry), validated like a loaded file.

    Parameters
    ----------
    vertices : (V, 3) float
    faces : (F, 3) int
    name : str
        Used in messages and as the mesh's name.
    normals, uvs, tangents : (V, 3), (V, 2), (V, 3), optional
        Computed (area-weighted normals, tangents from the UVs or the smooth field) when absent.
    colors : (V, 3), optional
        Vertex colours as factors of the material's colour (:attr:`Mesh.colors`).
    handedness : (V,), optional
        A normal map's bitangent sign (:attr:`Mesh.handedness`).

    The content hash is the sha256 of the vertex and face bytes.
    """
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int64)
    digest = hashlib.sha256(v.tobytes() + f.tobytes()).hexdigest()
    return _finish(v, f, name, digest, uvs=uvs, normals=normals, tangents=tangents, colors=colors,
                   handedness=handedness)


def unweld(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Flat shading: three vertices of its own per face, each with the face's unit normal.

    Returns ``(vertices (3F, 3), faces (F, 3), normals (3F, 3))``.
    """
    v = np.asarray(vertices, dtype=np.float64)[np.asarray(faces).reshape(-1)]
    f = np.arange(v.shape[0], dtype=np.int64).reshape(-1, 3)
    fn = np.cross(v[1::3] - v[0::3], v[2::3] - v[0::3])
    norm = np.linalg.norm(fn, axis=1, keepdims=True)
    fn = np.divide(fn, norm, out=np.zeros_like(fn), where=norm > 0)
    return v, f, np.repeat(fn, 3, axis=0)


# --------------------------------------------------------------------------------------------- built-ins
def _grid_faces(nu: int, nv: int, wrap_u: bool, wrap_v: bool) -> np.ndarray:
    """Two triangles per cell of an ``nu × nv`` vertex grid (index ``i * nv + j``), optionally wrapping."""
    cu = nu if wrap_u else nu - 1
    cv = nv if wrap_v else nv - 1
    i, j = np.meshgrid(np.arange(cu), np.arange(cv), indexing="ij")
    i, j = i.ravel(), j.ravel()
    a = i * nv + j
    b = ((i + 1) % nu) * nv + j
    c = ((i + 1) % nu) * nv + (j + 1) % nv
    d = i * nv + (j + 1) % nv
    return np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])


def _orient_outward(vertices: np.ndarray, faces: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """Flip the winding if the face normals point toward ``centres`` (per-vertex reference points) on average."""
    n = vertex_normals(vertices, faces)
    if np.mean(np.sum(n * (vertices - centres), axis=1)) < 0:
        return faces[:, ::-1].copy()
    return faces


def _cube_sphere(target: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit-sphere vertices and faces from six projected cube-face grids (seams merged)."""
    m = max(2, round(math.sqrt(max(target, 26) / 6.0)) + 1)
    g = np.linspace(-1.0, 1.0, m)
    a, b = np.meshgrid(g, g, indexing="ij")
    a, b = a.ravel(), b.ravel()
    one = np.ones_like(a)
    blocks = [np.stack(x, 1) for x in (
        (one, a, b), (-one, a, b), (a, one, b), (a, -one, b), (a, b, one), (a, b, -one))]
    verts = np.concatenate(blocks)
    faces = np.concatenate([_grid_faces(m, m, False, False) + k * m * m for k in range(6)])
    # Merge the duplicated seam vertices (exact grid coordinates on shared edges).
    key = np.round(verts * (m - 1) * 2).astype(np.int64)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    verts = verts[first]
    faces = inverse.reshape(-1)[faces]
    verts = verts / np.linalg.norm(verts, axis=1, keepdims=True)
    # The six blocks have different handedness: orient every face outward on the unit sphere (exact there).
    v0, v1, v2 = (verts[faces[:, i]] for i in range(3))
    inward = np.sum(np.cross(v1 - v0, v2 - v0) * (v0 + v1 + v2), axis=1) < 0
    faces[inward] = faces[inward][:, ::-1]
    return verts, faces


def _sphere(p: dict, where: str) -> tuple[np.ndarray, np.ndarray, None]:
    """Returns (vertices, faces, tangents or None); the generators below follow the same contract."""
    r = as_float(p["radius"], "radius", 1e-6, 1e6, where)
    v, f = _cube_sphere(as_int(p["vertices"], "vertices", 26, 5_000_000, where))
    return v * r, f, None


def _blob(p: dict, where: str) -> tuple[np.ndarray, np.ndarray, None]:
    d, f = _cube_sphere(as_int(p["vertices"], "vertices", 26, 5_000_000, where))
    amp = as_float(p["bumps"], "bumps", 0.0, 0.5, where)
    x, y, z = d.T
    r = 1.0 + amp * (np.sin(5 * x + 1.0) * np.sin(4 * y + 0.5) * np.sin(6 * z + 2.0)
                     + 0.5 * np.sin(9 * x * y + 3 * z) * np.cos(7 * z - 2 * x))
    return d * r[:, None], f, None  # winding was set on the unit sphere, before the bumps


def _torus_knot(p: dict, where: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n = as_int(p["vertices"], "vertices", 64, 5_000_000, where)
    kp, kq = as_int(p["p"], "p", 1, 20, where), as_int(p["q"], "q", 1, 20, where)
    tube = as_float(p["tube"], "tube", 0.01, 1.0, where)
    nv = max(8, round(math.sqrt(n / 10.0)))
    nu = max(8, round(n / nv))
    phi = 2 * np.pi * np.arange(nu) / nu
    theta = 2 * np.pi * np.arange(nv) / nv

    def centre(t):
        r = 2.0 + np.cos(kq * t)
        return np.stack([r * np.cos(kp * t), r * np.sin(kp * t), np.sin(kq * t)], -1)

    c = centre(phi)
    tang = centre(phi + 1e-4) - centre(phi - 1e-4)
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    # Frame from the underlying torus: the radial direction away from the torus core circle (smooth, periodic).
    core = np.stack([2.0 * np.cos(kp * phi), 2.0 * np.sin(kp * phi), 0 * phi], -1)
    nn = c - core
    nn -= np.sum(nn * tang, axis=1, keepdims=True) * tang
    nn /= np.linalg.norm(nn, axis=1, keepdims=True)
    bb = np.cross(tang, nn)
    ring = np.cos(theta)[None, :, None] * nn[:, None, :] + np.sin(theta)[None, :, None] * bb[:, None, :]
    v = (c[:, None, :] + tube * ring).reshape(-1, 3)
    centres = np.repeat(c, nv, axis=0)
    f = _orient_outward(v, _grid_faces(nu, nv, True, True), centres)
    # Unit size, lying in the x–z plane: rotate -90° about x ((x, y, z) -> (x, z, -y)), scale to radius ~1.
    v = np.stack([v[:, 0], v[:, 2], -v[:, 1]], -1) / 3.2
    # Tangents follow the tube (brushed along it for anisotropic BRDFs), taken from the curve itself: UVs
    # would wrap at the seam.
    t = np.repeat(tang, nv, axis=0)
    return v, f, np.stack([t[:, 0], t[:, 2], -t[:, 1]], -1)


def _ground(p: dict, where: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A floor grid; its tangents are world +X."""
    size = as_float(p["size"], "size", 1e-6, 1e6, where)
    m = max(2, round(math.sqrt(as_int(p["vertices"], "vertices", 4, 5_000_000, where))))
    g = np.linspace(-size / 2, size / 2, m)
    x, z = np.meshgrid(g, g, indexing="ij")
    v = np.stack([x.ravel(), np.zeros(m * m), z.ravel()], 1)
    # Cell (i along x, j along z): (i,j) -> (i,j+1) -> (i+1,j) has normal z × x = +y.
    i, j = np.meshgrid(np.arange(m - 1), np.arange(m - 1), indexing="ij")
    a = (i * m + j).ravel()
    b = (i * m + j + 1).ravel()
    c = ((i + 1) * m + j).ravel()
    d = ((i + 1) * m + j + 1).ravel()
    f = np.concatenate([np.stack([a, b, c], 1), np.stack([c, b, d], 1)])
    return v, f, np.tile([1.0, 0.0, 0.0], (m * m, 1))


BUILTIN_MESHES: dict[str, tuple] = {
    "sphere": (_sphere, {"vertices": 10000, "radius": 1.0}, "cube-sphere"),
    "torus_knot": (_torus_knot, {"vertices": 20000, "p": 2, "q": 3, "tube": 0.45}, "(2,3) torus knot tube"),
    "blob": (_blob, {"vertices": 10000, "bumps": 0.12}, "bumpy sphere"),
    "ground": (_ground, {"vertices": 10000, "size": 6.0}, "floor at y = 0 facing +Y"),
}


def _canonical(name: str, params: dict) -> str:
    return f"builtin:{name}?" + "&".join(f"{k}={params[k]}" for k in sorted(params))


def _file_normals(path: Path, suffix: str, n: int) -> np.ndarray | None:
    """Shading normals stored in the file (PLY ``nx ny nz``, OBJ ``vn``), or None."""
    try:
        from trimesh.exchange.load import mesh_loaders

        with open(path, "rb") as fh:
            kw = mesh_loaders[suffix](fh, file_type=suffix)
        if "geometry" in kw:  # OBJ: one entry per object
            geoms = list(kw["geometry"].values())
            kw = geoms[0] if len(geoms) == 1 else {}
        vn = kw.get("vertex_normals")
        if vn is not None and len(vn) == n:
            return np.asarray(vn, dtype=np.float64)
    except Exception:  # noqa: BLE001 - normals are optional: fall back to computed ones
        return None
    return None


def load_mesh(spec: str | os.PathLike) -> Mesh:
    """Load a mesh file (OBJ, PLY, STL, OFF, GLB via trimesh) or a ``builtin:NAME?key=value`` mesh.

    Raises
    ------
    InputError, SpecError
        Missing file, unreadable file, no faces, NaN or infinite vertices, bad indices, unknown built-in.
    """
    if is_builtin(spec):
        name, make, full, where = resolve_builtin(str(spec), BUILTIN_MESHES, "mesh")
        v, f, tangents = make(full, where)
        canon = _canonical(name, full)
        return _finish(v, f, canon, hashlib.sha256(canon.encode()).hexdigest(), tangents=tangents)
    path = Path(spec)
    if not path.exists():
        raise InputError(f"{path}: no such mesh file")
    if path.is_dir():
        raise InputError(f"{path}: is a folder, expected a mesh file")
    import trimesh

    data = path.read_bytes()
    digest = hashlib.sha256(data).hexdigest()
    suffix = path.suffix.lower().lstrip(".")
    if suffix not in ("obj", "ply", "stl", "off", "glb", "gltf"):
        raise InputError(f"{path}: unknown mesh type {path.suffix!r} (allowed: .obj, .ply, .stl, .off, .glb)")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            loaded = trimesh.load(str(path), force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types for bad files
        raise InputError(f"{path}: cannot read mesh ({type(exc).__name__}: {exc})") from None
    faces = getattr(loaded, "faces", None)
    verts = getattr(loaded, "vertices", None)
    if verts is None or faces is None or len(faces) == 0:
        raise InputError(f"{path}: no faces (a point cloud or an empty mesh cannot be relit)")
    uvs = None
    visual = getattr(loaded, "visual", None)
    if visual is not None and getattr(visual, "uv", None) is not None and len(visual.uv) == len(verts):
        uvs = np.asarray(visual.uv, dtype=np.float64)
    normals = _file_normals(path, suffix, len(verts))
    return _finish(np.asarray(verts), np.asarray(faces), str(path), digest, uvs=uvs, normals=normals)


def parametric_sphere(rings: int = 48, segments: int = 96) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(vertices, faces, uvs)`` of the unit sphere as a latitude–longitude grid about +z, with Mitsuba 3's
    ``sphere`` parameterisation: ``u = φ / 2π`` (φ from +x toward +y), ``v = θ / π`` (θ from +z). The seam's column
    and the poles' rows are their own vertices so that ``(u, v)`` is continuous on every triangle; the poles'
    degenerate triangles are dropped."""
    th = np.linspace(0.0, np.pi, rings + 1)
    ph = np.linspace(0.0, 2.0 * np.pi, segments + 1)
    t, p = np.meshgrid(th, ph, indexing="ij")
    v = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], axis=-1).reshape(-1, 3)
    uv = np.stack([p / (2 * np.pi), t / np.pi], axis=-1).reshape(-1, 2)
    return v, _param_grid_faces(rings, segments, v), uv


def parametric_disk(rings: int = 16, segments: int = 64) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(vertices, faces, uvs)`` of the unit disk at z = 0 facing +z as a polar grid, with Mitsuba 3's ``disk``
    parameterisation ``(u, v) = (r, φ / 2π)``; the seam's column is its own vertices."""
    r = np.linspace(0.0, 1.0, rings + 1)
    ph = np.linspace(0.0, 2.0 * np.pi, segments + 1)
    rr, p = np.meshgrid(r, ph, indexing="ij")
    v = np.stack([rr * np.cos(p), rr * np.sin(p), 0.0 * rr], axis=-1).reshape(-1, 3)
    uv = np.stack([rr, p / (2 * np.pi)], axis=-1).reshape(-1, 2)
    return v, _param_grid_faces(rings, segments, v), uv


def _param_grid_faces(rows: int, cols: int, v: np.ndarray) -> np.ndarray:
    """Two counter-clockwise (seen from outside / from +z) triangles per cell of a ``(rows + 1) × (cols + 1)``
    grid, the degenerate ones (at a pole or the centre) dropped."""
    idx = np.arange((rows + 1) * (cols + 1)).reshape(rows + 1, cols + 1)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    f = np.concatenate([np.stack([a, c, b], -1).reshape(-1, 3), np.stack([b, c, d], -1).reshape(-1, 3)])
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    keep = np.linalg.norm(n, axis=1) > 1e-12
    out = np.sum(n * (v[f[:, 0]] + v[f[:, 1]] + v[f[:, 2]]), axis=1) if np.ptp(v[:, 2]) > 0 else n[:, 2]
    f = f[keep]
    return np.where((out[keep] < 0)[:, None], f[:, ::-1], f)
