"""Direction parameterisations: cube maps, lat-long maps and angular light probes.

Every formula here is written down in ``docs/conventions.md``; this module is its implementation.
Cube-map arrays are shaped ``(..., 6, N, N[, C])`` with axes ``[face, t (row), s (column)]`` and face order
+X, -X, +Y, -Y, +Z, -Z, in the per-face orientation of the OpenGL cube-map specification.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

__all__ = [
    "FACE_NAMES",
    "face_st_to_dir",
    "dir_to_face_st",
    "dir_to_texel",
    "texel_directions",
    "texel_solid_angles",
    "latlong_to_dir",
    "dir_to_latlong",
    "latlong_solid_angles",
    "probe_to_dir",
    "dir_to_probe",
    "cube_to_cross",
    "cross_to_cube",
    "blur",
    "blur_matrix",
    "CROSS_CELLS",
]

#: Face names in storage order.
FACE_NAMES = ("+X", "-X", "+Y", "-Y", "+Z", "-Z")


def face_st_to_dir(face: np.ndarray, s: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Directions of points ``(s, t)`` in ``[0, 1]²`` on cube faces.

    Parameters
    ----------
    face : (...) int
        Face index 0..5.
    s, t : (...) float
        Face coordinates (``s`` along columns, ``t`` along rows).

    Returns
    -------
    (..., 3) float64
        Unit directions.
    """
    face = np.asarray(face)
    a = 2.0 * np.asarray(s, dtype=np.float64) - 1.0
    b = 2.0 * np.asarray(t, dtype=np.float64) - 1.0
    face, a, b = np.broadcast_arrays(face, a, b)
    one = np.ones_like(a)
    # Rows of the table in conventions.md ("The inverse (texel centre to direction)").
    x = np.select([face == 0, face == 1, face == 2, face == 3, face == 4, face == 5], [one, -one, a, a, a, -a])
    y = np.select([face == 0, face == 1, face == 2, face == 3, face == 4, face == 5], [-b, -b, one, -one, -b, -b])
    z = np.select([face == 0, face == 1, face == 2, face == 3, face == 4, face == 5], [-a, a, b, -b, one, -one])
    d = np.stack([x, y, z], axis=-1)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def dir_to_face_st(d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Face index and ``(s, t)`` coordinates of directions (OpenGL major-axis rule).

    Parameters
    ----------
    d : (..., 3) float
        Directions (need not be normalised, must be non-zero).

    Returns
    -------
    face : (...) int64
    s, t : (...) float64, in [0, 1]
    """
    d = np.asarray(d, dtype=np.float64)
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    ax, ay, az = np.abs(x), np.abs(y), np.abs(z)
    # Ties go to x before y before z.
    use_x = (ax >= ay) & (ax >= az)
    use_y = ~use_x & (ay >= az)
    face = np.where(use_x, np.where(x >= 0, 0, 1), np.where(use_y, np.where(y >= 0, 2, 3), np.where(z >= 0, 4, 5)))
    ma = np.where(use_x, ax, np.where(use_y, ay, az))
    sc = np.select([face == 0, face == 1, face == 2, face == 3, face == 4, face == 5], [-z, z, x, x, x, -x])
    tc = np.select([face == 0, face == 1, face == 2, face == 3, face == 4, face == 5], [-y, -y, z, -z, -y, -y])
    with np.errstate(invalid="ignore", divide="ignore"):
        s = 0.5 * (sc / ma + 1.0)
        t = 0.5 * (tc / ma + 1.0)
    return face.astype(np.int64), np.clip(s, 0.0, 1.0), np.clip(t, 0.0, 1.0)


def dir_to_texel(d: np.ndarray, n: int) -> np.ndarray:
    """Flat texel index ``face * n² + row * n + col`` of the texel holding each direction.

    Parameters
    ----------
    d : (..., 3) float
    n : int
        Face resolution.

    Returns
    -------
    (...) int64
    """
    face, s, t = dir_to_face_st(d)
    i = np.minimum((s * n).astype(np.int64), n - 1)
    j = np.minimum((t * n).astype(np.int64), n - 1)
    return face * n * n + j * n + i


@lru_cache(maxsize=16)
def _texel_directions(n: int) -> np.ndarray:
    c = (np.arange(n) + 0.5) / n
    t, s = np.meshgrid(c, c, indexing="ij")
    faces = np.arange(6)[:, None, None]
    d = face_st_to_dir(faces, s[None], t[None])
    d.setflags(write=False)
    return d


def texel_directions(n: int) -> np.ndarray:
    """Unit directions of the texel centres of a ``6 × n × n`` cube, shape ``(6, n, n, 3)`` float64.

    The array is cached and read-only.
    """
    return _texel_directions(int(n))


def _rect_solid_angle(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Solid angle of the face rectangle [0, x] × [0, y] at unit distance (signed)."""
    return np.arctan2(x * y, np.sqrt(x * x + y * y + 1.0))


@lru_cache(maxsize=16)
def _texel_solid_angles(n: int) -> np.ndarray:
    e = np.linspace(-1.0, 1.0, n + 1)
    y0, x0 = np.meshgrid(e[:-1], e[:-1], indexing="ij")
    y1, x1 = np.meshgrid(e[1:], e[1:], indexing="ij")
    w = _rect_solid_angle(x1, y1) - _rect_solid_angle(x0, y1) - _rect_solid_angle(x1, y0) + _rect_solid_angle(x0, y0)
    # Every face has the same texel solid angles (the table is symmetric).
    out = np.broadcast_to(w, (6, n, n)).copy()
    out.setflags(write=False)
    return out


def texel_solid_angles(n: int) -> np.ndarray:
    """Exact solid angle (sr) of every texel of a ``6 × n × n`` cube, shape ``(6, n, n)`` float64.

    Uses the closed form ``A(x, y) = atan2(xy, sqrt(x² + y² + 1))`` of conventions.md; the values sum to 4π.
    """
    return _texel_solid_angles(int(n))


@lru_cache(maxsize=8)
def _blur_matrix(n: int, sigma_degrees: float):
    from scipy import sparse
    from scipy.spatial import cKDTree

    d = texel_directions(n).reshape(-1, 3)
    w = texel_solid_angles(n).reshape(-1)
    sigma = np.radians(sigma_degrees)
    reach = min(3.0 * sigma, np.pi)
    pairs = cKDTree(d).query_pairs(2.0 * np.sin(reach / 2.0), output_type="ndarray")  # chord of 3σ
    own = np.arange(d.shape[0])
    i = np.concatenate([pairs[:, 0], pairs[:, 1], own])
    j = np.concatenate([pairs[:, 1], pairs[:, 0], own])
    angle = np.arccos(np.clip(np.einsum("ij,ij->i", d[i], d[j]), -1.0, 1.0))
    m = sparse.csr_matrix((np.exp(-0.5 * (angle / sigma) ** 2) * w[j], (i, j)), shape=(d.shape[0],) * 2)
    return sparse.diags(1.0 / np.asarray(m.sum(axis=1)).ravel()) @ m


def blur_matrix(n: int, sigma_degrees: float):
    """The spherical Gaussian blur of a ``6 × n × n`` cube as a sparse ``(6n², 6n²)`` matrix (scipy CSR).

    Row ``i`` holds ``exp(-θ_ij² / 2σ²) dω_j`` for the texels ``j`` within ``3σ`` of texel ``i`` (``θ_ij`` the
    angle between their centres, ``dω_j`` texel ``j``'s solid angle), normalised to sum to 1: a constant map is
    kept exactly, across face seams as inside a face. Cached per ``(n, σ)``; do not modify it.
    """
    if not (np.isfinite(sigma_degrees) and sigma_degrees > 0):
        raise ValueError(f"the blur's sigma must be a positive angle in degrees, got {sigma_degrees}")
    return _blur_matrix(int(n), float(sigma_degrees))


def blur(cube: np.ndarray, sigma_degrees: float) -> np.ndarray:
    """A cube map ``(6, n, n[, C])`` blurred on the sphere by a Gaussian of ``sigma_degrees`` (:func:`blur_matrix`),
    same shape, float32 (accumulated in float64). ``sigma_degrees = 0`` returns it unchanged."""
    cube = np.asarray(cube)
    if sigma_degrees == 0:
        return cube.astype(np.float32, copy=False)
    n = cube.shape[1]
    flat = cube.reshape(6 * n * n, -1).astype(np.float64)
    return np.asarray(blur_matrix(n, sigma_degrees) @ flat, dtype=np.float32).reshape(cube.shape)


# --------------------------------------------------------------------------------------------- lat-long
def latlong_to_dir(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Direction of lat-long coordinates ``(u, v)`` in ``[0, 1]²`` (Mitsuba 3 ``envmap`` mapping).

    ``d = (sin θ sin φ, cos θ, -sin θ cos φ)`` with ``φ = 2πu``, ``θ = πv``.

    Returns
    -------
    (..., 3) float64
    """
    phi = 2.0 * np.pi * np.asarray(u, dtype=np.float64)
    theta = np.pi * np.asarray(v, dtype=np.float64)
    st = np.sin(theta)
    return np.stack(np.broadcast_arrays(st * np.sin(phi), np.cos(theta), -st * np.cos(phi)), axis=-1)


def dir_to_latlong(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lat-long coordinates ``(u, v)`` of directions: ``u = atan2(x, -z) / 2π`` wrapped to [0, 1), ``v = acos(y)/π``."""
    d = np.asarray(d, dtype=np.float64)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    u = np.arctan2(d[..., 0], -d[..., 2]) / (2.0 * np.pi)
    u = np.where(u < 0.0, u + 1.0, u)
    u = np.where(u >= 1.0, 0.0, u)
    v = np.arccos(np.clip(d[..., 1], -1.0, 1.0)) / np.pi
    return u, v


def latlong_solid_angles(width: int, height: int) -> np.ndarray:
    """Exact solid angle of each pixel row of a ``width × height`` lat-long map, shape ``(height,)``.

    Row ``j`` subtends ``(2π / width)(cos θ_j - cos θ_{j+1})`` with ``θ_j = π j / height``.
    """
    th = np.pi * np.arange(height + 1) / height
    return (2.0 * np.pi / width) * (np.cos(th[:-1]) - np.cos(th[1:]))


# --------------------------------------------------------------------------------------------- probe
def probe_to_dir(u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Direction of angular-probe coordinates ``(u, v)`` in ``[0, 1]²`` (Debevec's format, centre = +Z).

    Returns
    -------
    d : (..., 3) float64
        Unit directions (arbitrary outside the disc).
    inside : (...) bool
        ``r <= 1``.
    """
    a = 2.0 * np.asarray(u, dtype=np.float64) - 1.0
    b = 1.0 - 2.0 * np.asarray(v, dtype=np.float64)
    a, b = np.broadcast_arrays(a, b)
    r = np.hypot(a, b)
    theta = np.pi * np.minimum(r, 1.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.where(r > 0.0, np.sin(theta) / r, 0.0)
    d = np.stack([k * a, k * b, np.cos(theta)], axis=-1)
    return d, r <= 1.0


def dir_to_probe(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Angular-probe coordinates ``(u, v)`` of directions (inverse of :func:`probe_to_dir`)."""
    d = np.asarray(d, dtype=np.float64)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    rho = np.hypot(d[..., 0], d[..., 1])
    theta = np.arccos(np.clip(d[..., 2], -1.0, 1.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.where(rho > 0.0, (theta / np.pi) / rho, 0.0)
    a = k * d[..., 0]
    b = k * d[..., 1]
    return 0.5 * (a + 1.0), 0.5 * (1.0 - b)


# --------------------------------------------------------------------------------------------- crosses
#: Cell (row, column) of each face in the two cross layouts, and whether the face is rotated by 180°.
CROSS_CELLS = {
    "hcross": {"grid": (3, 4), 0: (1, 2, False), 1: (1, 0, False), 2: (0, 1, False), 3: (2, 1, False),
               4: (1, 1, False), 5: (1, 3, False)},
    "vcross": {"grid": (4, 3), 0: (1, 2, False), 1: (1, 0, False), 2: (0, 1, False), 3: (2, 1, False),
               4: (1, 1, False), 5: (3, 1, True)},
}


def cube_to_cross(faces: np.ndarray, layout: str = "hcross", fill: float = 0.0) -> np.ndarray:
    """Unfold a cube ``(6, N, N, C)`` into a cross image ``(3N, 4N, C)`` (hcross) or ``(4N, 3N, C)`` (vcross)."""
    cells = CROSS_CELLS[layout]
    n = faces.shape[1]
    rows, cols = cells["grid"]
    out = np.full((rows * n, cols * n) + faces.shape[3:], fill, dtype=faces.dtype)
    for f in range(6):
        r, c, rot = cells[f]
        img = faces[f][::-1, ::-1] if rot else faces[f]
        out[r * n:(r + 1) * n, c * n:(c + 1) * n] = img
    return out


def cross_to_cube(img: np.ndarray, layout: str) -> np.ndarray:
    """Cut a cross image into a cube ``(6, N, N, C)``; the inverse of :func:`cube_to_cross`."""
    cells = CROSS_CELLS[layout]
    rows, cols = cells["grid"]
    n = img.shape[0] // rows
    faces = []
    for f in range(6):
        r, c, rot = cells[f]
        face = img[r * n:(r + 1) * n, c * n:(c + 1) * n]
        faces.append(face[::-1, ::-1] if rot else face)
    return np.stack(faces)
