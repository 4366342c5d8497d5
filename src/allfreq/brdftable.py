"""A tabulated isotropic BRDF in half/difference angles, for the sharp lights of the ``split`` glossy mode.

The sharp lights (:mod:`allfreq.lights`) are shaded with the full BRDF, per pixel, in ``allfreq render`` and in
the viewer's fragment shader. One table serves both (and every model, measured ones included): ``f`` (no
cosine) sampled on a vertex-centred grid over Rusinkiewicz's angles

- ``u = sqrt(θh / (π/2))`` in ``[0, 1]``, :data:`N_HALF` samples (the square root puts samples where glossy
  lobes are: at α = 0.1 the lobe's half width holds about 15 of them),
- ``θd`` in ``[0, π/2]``, :data:`N_DIFF` samples (64: with 32, grazing views of GGX α = 0.1 were 7% off),
- ``φd`` in ``[0, π]``, :data:`N_PHI` samples (``φd`` and ``-φd`` are mirror images: isotropic models, and
  MERL's measurements, are symmetric under that mirror),

looked up trilinearly. Grid points whose directions fall below a horizon (no value there) take the value of
the nearest valid point along ``θd`` (then ``θh``), so the interpolation does not pull values down toward zero
near grazing angles. The table's error against the model is measured in tests/test_glossy.py.

Only isotropic models are tabulated; an anisotropic material keeps the plain PRT path (docs/glossy.md).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from . import brdf as brdf_mod
from .transport import _atan_unit

__all__ = ["tabulate", "tabulate_parts", "lookup", "as_parts", "UNIT_WEIGHTS", "N_HALF", "N_DIFF", "N_PHI",
           "eligible"]

N_HALF = 64
N_DIFF = 64
N_PHI = 32


def eligible(model: brdf_mod.BRDF) -> bool:
    """Whether a model can be tabulated here (isotropic)."""
    return bool(model.isotropic)


def grid_directions() -> tuple[np.ndarray, np.ndarray]:
    """Local ``wi, wo`` of every grid point, each ``(N_HALF, N_DIFF, N_PHI, 3)`` (``φh = 0``)."""
    u = np.linspace(0.0, 1.0, N_HALF)
    th = u * u * (math.pi / 2)
    td = np.linspace(0.0, math.pi / 2, N_DIFF)
    pd = np.linspace(0.0, math.pi, N_PHI)
    th, td, pd = np.meshgrid(th, td, pd, indexing="ij")
    d = np.stack([np.sin(td) * np.cos(pd), np.sin(td) * np.sin(pd), np.cos(td)], axis=-1)
    ct, st = np.cos(th), np.sin(th)
    wi = np.stack([ct * d[..., 0] + st * d[..., 2], d[..., 1], -st * d[..., 0] + ct * d[..., 2]], axis=-1)
    h = np.stack([st, np.zeros_like(st), ct], axis=-1)
    wo = 2.0 * np.sum(wi * h, axis=-1, keepdims=True) * h - wi
    return wi, wo


def tabulate(spec) -> np.ndarray:
    """The table ``(N_HALF, N_DIFF, N_PHI, 3)`` float32 of an isotropic BRDF (spec, dict or BRDF)."""
    model = brdf_mod.load(spec)
    wi, wo = grid_directions()
    valid = (wi[..., 2] > 0) & (wo[..., 2] > 0)
    vals = np.zeros(wi.shape[:-1] + (3,))
    vals[valid] = model.eval(wi[valid], wo[valid])
    # fill the invalid points from the nearest valid one along θd (axis 1), then along θh (axis 0)
    for axis in (1, 0):
        moved_v = np.moveaxis(valid, axis, 0).copy()
        moved = np.moveaxis(vals, axis, 0).copy()
        for i in range(1, moved.shape[0]):
            take = ~moved_v[i] & moved_v[i - 1]
            moved[i][take] = moved[i - 1][take]
            moved_v[i] |= take
        for i in range(moved.shape[0] - 2, -1, -1):
            take = ~moved_v[i] & moved_v[i + 1]
            moved[i][take] = moved[i + 1][take]
            moved_v[i] |= take
        vals = np.moveaxis(moved, 0, axis)
        valid = np.moveaxis(moved_v, 0, axis)
    return np.ascontiguousarray(vals, dtype=np.float32)


@nb.njit(inline="always", cache=True, fastmath=True)
def _acos(x):
    """acos(x) for |x| <= 1: Abramowitz & Stegun 4.4.46, |error| <= 2e-8 rad (libm's acos costs several times
    more here, and the lookups are per pixel and light)."""
    a = min(abs(x), 1.0)
    r = math.sqrt(1.0 - a) * (1.5707963050 + a * (-0.2145988016 + a * (0.0889789874 + a * (-0.0501743046 + a * (
        0.0308918810 + a * (-0.0170881256 + a * (0.0066700901 + a * -0.0012624911)))))))
    return r if x >= 0.0 else math.pi - r


@nb.njit(inline="always", cache=True, fastmath=True)
def _atan2_upper(y, x):
    """atan2(y, x) for y >= 0, in [0, π], from the unit-range polynomial of allfreq.transport (|error| 2e-8)."""
    ax = abs(x)
    if y == 0.0 and ax == 0.0:
        return 0.0
    a = _atan_unit(y / ax) if y <= ax else 0.5 * math.pi - _atan_unit(ax / y)
    return a if x >= 0.0 else math.pi - a


@nb.njit(inline="always", cache=True, fastmath=True)
def _lookup_one(tables, beta, ix, iy, iz, ox, oy, oz):
    """``Σ_p β_p f_p(wi, wo)`` (RGB, no cosine) of local unit directions from the tables ``(P, N_HALF, N_DIFF,
    N_PHI, 3)`` and one point's weights ``beta (P, 3)`` (:mod:`allfreq.brdf.parts`; one part of weight 1 for a
    material without parts), trilinear."""
    hx, hy, hz = ix + ox, iy + oy, iz + oz
    hn = math.sqrt(hx * hx + hy * hy + hz * hz)
    if hn < 1e-12:
        return 0.0, 0.0, 0.0
    hx, hy, hz = hx / hn, hy / hn, hz / hn
    th = _acos(hz)
    st = math.sqrt(hx * hx + hy * hy)  # sin θh; (cos φh, sin φh) = (hx, hy) / sin θh (no trigonometry)
    if st > 1e-12:
        c, s = hx / st, hy / st
    else:
        c, s = 1.0, 0.0
    x = c * ix + s * iy  # rotate wi by -φh about z
    y = -s * ix + c * iy
    ct = hz
    dx = ct * x - st * iz  # then by -θh about y
    dz = st * x + ct * iz
    td = _acos(dz)
    pd = _atan2_upper(abs(y), dx)  # |atan2(y, dx)|
    return _trilinear(tables, beta, th, td, pd)


@nb.njit(inline="always", cache=True, fastmath=True)
def _lookup_half(tables, beta, c, s, sh, ch, cd, ix, iy, iz):
    """:func:`_lookup_one` where the half vector is known, as a sampler of it has it: ``h = (sh c, sh s, ch)``
    (``sh = sin θh``, ``ch = cos θh``, ``(c, s) = (cos φh, sin φh)``), ``cd = wi·h = wo·h`` (cos θd) and ``wi``.
    It saves the half vector's normalisation and one arc cosine's argument; the same value (tests)."""
    fu, fv, fw = _half_grid(tables, c, s, sh, ch, cd, ix, iy, iz)
    return _trilinear_at(tables, beta, fu, fv, fw)


@nb.njit(inline="always", cache=True, fastmath=True)
def _half_grid(tables, c, s, sh, ch, cd, ix, iy, iz):
    """The tables' fractional grid coordinates ``(θh, θd, φd)`` of :func:`_lookup_half`'s arguments (no reads: a
    sampler computes them for all its samples first, then reads the tables)."""
    x = c * ix + s * iy  # rotate wi by -φh about z, then by -θh about y: its x there
    y = -s * ix + c * iy
    dx = ch * x - sh * iz
    return _grid(tables, _acos(ch), _acos(cd), _atan2_upper(abs(y), dx))


@nb.njit(inline="always", cache=True, fastmath=True)
def _grid(tables, th, td, pd):
    """Rusinkiewicz angles ``θh, θd, φd`` (``φd`` in [0, π]) as fractional indices of the tables' grid."""
    nh, nd, npp = tables.shape[1], tables.shape[2], tables.shape[3]
    fu = min(max(math.sqrt(max(th, 0.0) * (2.0 / math.pi)) * (nh - 1), 0.0), nh - 1.0)
    fv = min(max(td * (2.0 / math.pi) * (nd - 1), 0.0), nd - 1.0)
    fw = min(max(pd * (1.0 / math.pi) * (npp - 1), 0.0), npp - 1.0)
    return fu, fv, fw


@nb.njit(inline="always", cache=True, fastmath=True)
def _trilinear(tables, beta, th, td, pd):
    """The tables trilinear at Rusinkiewicz angles ``θh, θd, φd`` (``φd`` folded into [0, π]), summed over the
    parts with the weights ``beta (P, 3)``: RGB."""
    fu, fv, fw = _grid(tables, th, td, pd)
    return _trilinear_at(tables, beta, fu, fv, fw)


@nb.njit(inline="always", cache=True, fastmath=True)
def _trilinear_at(tables, beta, fu, fv, fw):
    """:func:`_trilinear` at fractional grid indices (:func:`_grid`)."""
    nh, nd, npp = tables.shape[1], tables.shape[2], tables.shape[3]
    i0 = min(int(fu), nh - 2)
    j0 = min(int(fv), nd - 2)
    k0 = min(int(fw), npp - 2)
    a, b, g = fu - i0, fv - j0, fw - k0
    g0 = 1.0 - g
    b0 = 1.0 - b
    a0 = 1.0 - a
    w000, w001, w010, w011 = a0 * b0 * g0, a0 * b0 * g, a0 * b * g0, a0 * b * g
    w100, w101, w110, w111 = a * b0 * g0, a * b0 * g, a * b * g0, a * b * g
    r = 0.0
    gg = 0.0
    bb = 0.0
    for p in range(tables.shape[0]):
        # the eight corners, unrolled: (1 - g, g) along φd, then θd, then θh
        t = tables[p, i0, j0]
        t1 = tables[p, i0, j0 + 1]
        u = tables[p, i0 + 1, j0]
        u1 = tables[p, i0 + 1, j0 + 1]
        r += beta[p, 0] * (w000 * t[k0, 0] + w001 * t[k0 + 1, 0] + w010 * t1[k0, 0] + w011 * t1[k0 + 1, 0]
                           + w100 * u[k0, 0] + w101 * u[k0 + 1, 0] + w110 * u1[k0, 0] + w111 * u1[k0 + 1, 0])
        gg += beta[p, 1] * (w000 * t[k0, 1] + w001 * t[k0 + 1, 1] + w010 * t1[k0, 1] + w011 * t1[k0 + 1, 1]
                            + w100 * u[k0, 1] + w101 * u[k0 + 1, 1] + w110 * u1[k0, 1] + w111 * u1[k0 + 1, 1])
        bb += beta[p, 2] * (w000 * t[k0, 2] + w001 * t[k0 + 1, 2] + w010 * t1[k0, 2] + w011 * t1[k0 + 1, 2]
                            + w100 * u[k0, 2] + w101 * u[k0 + 1, 2] + w110 * u1[k0, 2] + w111 * u1[k0 + 1, 2])
    return r, gg, bb


@nb.njit(parallel=True, cache=True, fastmath=True)
def _lookup(tables, beta, wi, wo, out):
    step = 1 if beta.shape[0] > 1 else 0  # one row of weights a point, or one for all
    for p in nb.prange(wi.shape[0]):
        if wi[p, 2] <= 0.0 or wo[p, 2] <= 0.0:
            out[p, 0] = 0.0
            out[p, 1] = 0.0
            out[p, 2] = 0.0
            continue
        r, g, b = _lookup_one(tables, beta[p * step], wi[p, 0], wi[p, 1], wi[p, 2], wo[p, 0], wo[p, 1],
                              wo[p, 2])
        out[p, 0] = r
        out[p, 1] = g
        out[p, 2] = b


#: The weights of a material without parts: one part of weight 1 (the kernels' ``beta (1, 1, 3)``).
UNIT_WEIGHTS = np.ones((1, 1, 3))


def as_parts(table: np.ndarray) -> np.ndarray:
    """A table ``(N_HALF, N_DIFF, N_PHI, 3)`` or tables ``(P, ...)`` as the kernels' ``(P, ..., 3)`` float32."""
    t = np.asarray(table, dtype=np.float32)
    return np.ascontiguousarray(t[None] if t.ndim == 4 else t)


def lookup(table: np.ndarray, wi: np.ndarray, wo: np.ndarray, beta: np.ndarray | None = None) -> np.ndarray:
    """``f(wi, wo)`` ``(n, 3)`` from a table at local unit directions ``(n, 3)``; zero below either horizon. With
    tables of parts ``(P, ...)``, ``beta`` holds the weights ``(P, 3)`` or one row a direction ``(n, P, 3)``."""
    wi = np.ascontiguousarray(np.atleast_2d(wi), dtype=np.float64)
    wo = np.ascontiguousarray(np.atleast_2d(wo), dtype=np.float64)
    tables = as_parts(table)
    b = np.ones((1, tables.shape[0], 3)) if beta is None else np.asarray(beta, dtype=np.float64)
    b = np.ascontiguousarray(b[None] if b.ndim == 2 else b)
    out = np.empty((wi.shape[0], 3))
    _lookup(tables, b, wi, wo, out)
    return out


def tabulate_parts(parts: list) -> np.ndarray:
    """The tables ``(P, N_HALF, N_DIFF, N_PHI, 3)`` float32 of a material's colour parts
    (:class:`allfreq.brdf.parts.Decomposition`)."""
    return np.ascontiguousarray(np.stack([tabulate(p) for p in parts]))
