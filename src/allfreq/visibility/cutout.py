"""Cut-outs: rays pass through a surface where its opacity texture says so (Mitsuba 3's ``mask`` BSDF).

An object whose material is wrapped in a ``mask`` with a textured ``opacity`` lets light through where the opacity
is below :data:`THRESHOLD` (leaves, fences, perforated metal): its holes cast their shadows and show what is
behind them. :class:`CutoutBackend` wraps any ray engine (:class:`allfreq.visibility.RayBackend`): a hit on such
a triangle reads the opacity at the hit's texture coordinates (the luminance of the texel, nearest level 0, as
Mitsuba's ``eval_1`` reads an RGB texture) and, where it is a hole, the ray goes on from just beyond it, up to
:data:`MAX_LAYERS` holes deep. Every pass of the method that casts rays (the transport and its visibility bits,
the refinement, the bounce, ``render``'s primary rays, the reference) goes through it.

Mitsuba lets a ray through with probability ``1 − opacity``; for the binary opacity of a cut-out the two agree,
and at a hole's bilinear rim allfreq's threshold makes the edge sharp where Mitsuba's is stochastic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import Hits, RayBackend

__all__ = ["Cutouts", "CutoutBackend", "THRESHOLD", "MAX_LAYERS"]

#: A surface point lets rays through where its opacity is below this.
THRESHOLD = 0.5
#: Holes a ray passes through at most (its hit after that many is kept, opaque).
MAX_LAYERS = 16
#: How far beyond a hole a ray goes on, as a fraction of the scene's bounding-box diagonal
#: (:data:`allfreq.visibility.RAY_EPSILON`'s scale).
STEP = 1e-5


@dataclass
class Cutouts:
    """The cut-out triangles of a scene: ``texture[face_texture[f]]`` is triangle ``f``'s opacity texture (-1:
    opaque), read at the texture coordinates ``uvs (V, 2)`` of its corners ``faces (F, 3)``."""

    faces: np.ndarray
    uvs: np.ndarray
    face_texture: np.ndarray
    textures: list

    @classmethod
    def of(cls, faces: np.ndarray, uvs: np.ndarray | None, objects: list) -> Cutouts | None:
        """From ``objects`` ``(face_range, textures)`` each (an ``opacity`` texture makes an object a cut-out);
        None where no object is (or nothing has texture coordinates)."""
        from ..texture import first

        if uvs is None:
            return None
        tex, owner = [], np.full(len(faces), -1, dtype=np.int64)
        for (a, b), textures in objects:
            t = first(textures, "opacity")
            if t is not None:
                owner[a:b] = len(tex)
                tex.append(t)
        if not tex:
            return None
        return cls(np.asarray(faces, dtype=np.int64), np.asarray(uvs, dtype=np.float64), owner, tex)

    def holes(self, tri: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``(n,) bool``: which hits (triangles ``tri``, -1 a miss, barycentrics ``u, v``) fall in a hole."""
        out = np.zeros(tri.shape[0], dtype=bool)
        hit = tri >= 0
        owner = np.where(hit, self.face_texture[np.maximum(tri, 0)], -1)
        from ..texture import luminance

        for k in np.unique(owner[owner >= 0]):
            sel = np.flatnonzero(owner == k)
            f = self.faces[tri[sel]]
            w0 = 1.0 - u[sel] - v[sel]
            uv = (self.uvs[f[:, 0]] * w0[:, None] + self.uvs[f[:, 1]] * u[sel, None]
                  + self.uvs[f[:, 2]] * v[sel, None])
            out[sel] = luminance(self.textures[int(k)].sample(uv)) < THRESHOLD
        return out


class CutoutBackend(RayBackend):
    """A ray engine whose rays pass through the holes of :class:`Cutouts` (module docstring)."""

    def __init__(self, base: RayBackend, cutouts: Cutouts) -> None:
        self.base, self.cutouts = base, cutouts
        self.vertices, self.faces, self.threads = base.vertices, base.faces, base.threads
        self.name = base.name
        lo, hi = base.vertices.min(axis=0), base.vertices.max(axis=0)
        self.step = STEP * max(float(np.linalg.norm(hi.astype(np.float64) - lo)), 1e-12)

    @property
    def label(self) -> str:
        return self.base.label + " (with cut-outs)"

    def intersect(self, origins: np.ndarray, directions: np.ndarray) -> Hits:
        o = np.asarray(origins, dtype=np.float64)
        d = np.asarray(directions, dtype=np.float64)
        hits = self.base.intersect(o, d)
        tri, t, u, v = hits.tri.copy(), hits.t.copy(), hits.u.copy(), hits.v.copy()
        todo = np.flatnonzero(self.cutouts.holes(tri, u, v))
        for _ in range(MAX_LAYERS):
            if todo.size == 0:
                break
            start = t[todo] + self.step
            h = self.base.intersect(o[todo] + d[todo] * start[:, None], d[todo])
            tri[todo], u[todo], v[todo] = h.tri, h.u, h.v
            t[todo] = np.where(h.tri >= 0, start + h.t, math.inf)
            todo = todo[self.cutouts.holes(h.tri, h.u, h.v)]
        return Hits(tri, t, u, v)

    def occluded(self, origins: np.ndarray, directions: np.ndarray, tfar: float = math.inf) -> np.ndarray:
        occ = self.base.occluded(origins, directions, tfar)
        idx = np.flatnonzero(occ)
        if idx.size:  # blocked by something: by an opaque point, or only by holes?
            h = self.intersect(np.asarray(origins)[idx], np.asarray(directions)[idx])
            occ[idx] = (h.tri >= 0) & (h.t < tfar)
        return occ
