"""Measured BRDFs in the MERL database's ``.binary`` format (Matusik et al. 2003).

File layout: a header of three int32 ``(90, 90, 180)`` (θh, θd, φd resolutions), then ``3 × 1,458,000``
float64 values, channel-planar R, G, B. The value for half/difference angles (Rusinkiewicz 1998) is at
``φd_index + 180 · θd_index + 180 · 90 · θh_index`` with

- ``θh_index = int(90 · sqrt(θh / (π/2)))`` (non-linear, denser near the specular peak),
- ``θd_index = int(90 · θd / (π/2))``,
- ``φd_index = int(180 · φd / π)`` after folding ``φd`` into ``[0, π)`` by reciprocity,

each clamped into range, and scaled per channel by ``1/1500``, ``1.15/1500``, ``1.66/1500``. Negative entries
mark invalid measurements and read as 0.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from .._fileutil import atomic_path, require_file
from ..errors import FormatError
from .base import BRDF, Param, register

__all__ = ["Measured", "half_diff", "merl_index", "write_binary", "read_binary", "MERL_SHAPE", "MERL_SCALE"]

MERL_SHAPE = (90, 90, 180)
MERL_SCALE = np.array([1.0 / 1500.0, 1.15 / 1500.0, 1.66 / 1500.0])
_COUNT = 90 * 90 * 180
_NBYTES = 12 + 3 * _COUNT * 8


def half_diff(wi: np.ndarray, wo: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Rusinkiewicz half/difference angles ``(θh, φh, θd, φd)`` of local directions ``(n, 3)``.

    ``d`` is ``wi`` expressed in the frame of the half vector: rotated by ``-φh`` about z, then by ``-θh``
    about y.
    """
    h = wi + wo
    h = h / np.linalg.norm(h, axis=-1, keepdims=True)
    th = np.arccos(np.clip(h[:, 2], -1.0, 1.0))
    ph = np.arctan2(h[:, 1], h[:, 0])
    c, s = np.cos(-ph), np.sin(-ph)
    x = c * wi[:, 0] - s * wi[:, 1]
    y = s * wi[:, 0] + c * wi[:, 1]
    z = wi[:, 2]
    ct, st = np.cos(-th), np.sin(-th)
    dx = ct * x + st * z
    dz = -st * x + ct * z
    td = np.arccos(np.clip(dz, -1.0, 1.0))
    pd = np.arctan2(y, dx)
    return th, ph, td, pd


def merl_index(th: np.ndarray, td: np.ndarray, pd: np.ndarray) -> np.ndarray:
    """Flat table index of half/difference angles (module docstring); ``φd`` is folded into ``[0, π)``."""
    pd = np.where(pd < 0.0, pd + np.pi, pd)
    ih = np.where(th <= 0.0, 0, (90.0 * np.sqrt(np.maximum(th, 0.0) / (np.pi / 2))).astype(np.int64))
    ih = np.clip(ih, 0, 89)
    idd = np.clip((90.0 * td / (np.pi / 2)).astype(np.int64), 0, 89)
    ip = np.clip((180.0 * pd / np.pi).astype(np.int64), 0, 179)
    return ip + 180 * idd + 180 * 90 * ih


def bin_centres() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Angles ``(θh, θd, φd)`` at the centre of every table bin, each shaped ``(90, 90, 180)``."""
    ih = (np.arange(90) + 0.5) / 90.0
    th = (ih**2) * (np.pi / 2)  # inverse of the square-root index
    td = (np.arange(90) + 0.5) / 90.0 * (np.pi / 2)
    pd = (np.arange(180) + 0.5) / 180.0 * np.pi
    return np.meshgrid(th, td, pd, indexing="ij")


def read_binary(path: str | os.PathLike) -> np.ndarray:
    """Read a MERL ``.binary`` file as a scaled RGB table ``(3, 90, 90, 180)`` float64 (invalid entries 0)."""
    p = require_file(path, "MERL file")
    size = p.stat().st_size
    with open(p, "rb") as fh:
        head = np.frombuffer(fh.read(12), dtype="<i4")
        if head.size != 3 or tuple(int(x) for x in head) != MERL_SHAPE:
            raise FormatError(f"{p}: not a MERL BRDF file (header {head.tolist()}, expected [90, 90, 180])")
        if size != _NBYTES:
            raise FormatError(f"{p}: a MERL file holds {_NBYTES} bytes, this one {size} (truncated or wrong size)")
        data = np.frombuffer(fh.read(), dtype="<f8").reshape(3, *MERL_SHAPE)
    table = np.where(data < 0.0, 0.0, data) * MERL_SCALE[:, None, None, None]
    if not np.isfinite(table).all():
        raise FormatError(f"{p}: the table holds NaN or Inf values")
    return table


def write_binary(path: str | os.PathLike, table: np.ndarray) -> Path:
    """Write a scaled RGB table ``(3, 90, 90, 180)`` (BRDF values) as a MERL ``.binary`` file, atomically."""
    table = np.asarray(table, dtype=np.float64)
    if table.shape != (3, *MERL_SHAPE):
        raise ValueError(f"expected a (3, 90, 90, 180) table, got {table.shape}")
    raw = table / MERL_SCALE[:, None, None, None]
    p = Path(path)
    with atomic_path(p) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(np.asarray(MERL_SHAPE, dtype="<i4").tobytes())
            fh.write(np.ascontiguousarray(raw, dtype="<f8").tobytes())
    return p


def tabulate(brdf: BRDF) -> np.ndarray:
    """Tabulate an isotropic BRDF at the MERL bin centres, ``(3, 90, 90, 180)`` (for writing test files)."""
    th, td, pd = bin_centres()
    th, td, pd = th.reshape(-1), td.reshape(-1), pd.reshape(-1)
    # d in the half frame, then back to the local frame (φh = 0)
    d = np.stack([np.sin(td) * np.cos(pd), np.sin(td) * np.sin(pd), np.cos(td)], axis=-1)
    ct, st = np.cos(th), np.sin(th)
    wi = np.stack([ct * d[:, 0] + st * d[:, 2], d[:, 1], -st * d[:, 0] + ct * d[:, 2]], axis=-1)
    h = np.stack([st, np.zeros_like(st), ct], axis=-1)
    wo = 2.0 * np.sum(wi * h, axis=-1, keepdims=True) * h - wi
    return brdf.eval(wi, wo).T.reshape(3, *MERL_SHAPE)


@register("measured")
class Measured(BRDF):
    """A tabulated isotropic BRDF from a MERL ``.binary`` file (nearest-bin lookup, as MERL's reader)."""

    PARAMS = {
        "filename": Param("path", doc="path of the .binary file"),
    }

    def __init__(self, **params: Any) -> None:
        super().__init__(**params)
        self.table = read_binary(params["filename"]).reshape(3, -1)

    def _eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        th, _, td, pd = half_diff(wi, wo)
        return self.table[:, merl_index(th, td, pd)].T
