"""Image error metrics for ``allfreq compare``: relative RMSE, mean relative bias, max error, PSNR and FLIP.

All metrics compare a test image ``a`` against a reference ``b`` (both linear RGB ``(H, W, 3)``) over an
optional mask:

- ``relative_rmse = sqrt(mean((a - b)²) / mean(b²))`` over masked pixels and channels;
- ``mean_relative_bias = (mean(a) - mean(b)) / mean(b)``: the overall brightness error;
- ``max_abs_error = max |a - b|``;
- ``psnr = 10 log10(max(b)² / mean((a - b)²))`` in dB, with the reference's peak (HDR);
- ``flip``: mean HDR-FLIP (Andersson et al. 2021, the ``flip-evaluator`` package) over masked pixels.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from .errors import InputError

__all__ = ["compare", "heatmap", "flip_map"]


def compare(a: np.ndarray, b: np.ndarray, mask: np.ndarray | None = None, flip: bool = True) -> dict[str, float]:
    """Metrics of test ``a`` against reference ``b`` (see the module docstring); ``mask`` is ``(H, W)`` bool."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.shape != b.shape:
        raise InputError(f"the images differ in size: {a.shape[1]}×{a.shape[0]} and {b.shape[1]}×{b.shape[0]}")
    m = np.ones(a.shape[:2], dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    if m.shape != a.shape[:2]:
        raise InputError(f"the mask is {m.shape[1]}×{m.shape[0]}, the images {a.shape[1]}×{a.shape[0]}")
    if not m.any():
        raise InputError("the mask selects no pixel")
    da, db = a[m], b[m]
    mse = float(np.mean((da - db) ** 2))
    ms_b = float(np.mean(db**2))
    peak = float(db.max())
    out = {
        "relative_rmse": math.sqrt(mse / ms_b) if ms_b > 0 else math.inf,
        "mean_relative_bias": (float(da.mean()) - float(db.mean())) / float(db.mean()) if db.mean() != 0 else math.inf,
        "max_abs_error": float(np.abs(da - db).max()),
        "psnr_db": 10 * math.log10(peak * peak / mse) if mse > 0 and peak > 0 else math.inf,
        "pixels": int(m.sum()),
    }
    if flip:
        out["flip"] = float(flip_map(a, b)[m].mean())
    return out


def flip_map(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """HDR-FLIP's per-pixel error of test ``a`` against reference ``b`` (both ``(H, W, 3)`` linear RGB):
    ``(H, W)`` float64 in [0, 1] (0: indistinguishable)."""
    import flip_evaluator

    err, _, _ = flip_evaluator.evaluate(np.maximum(b, 0).astype(np.float32), np.maximum(a, 0).astype(np.float32),
                                        "HDR", applyMagma=False)
    return np.asarray(err, dtype=np.float64).reshape(a.shape[:2])


def heatmap(a: np.ndarray, b: np.ndarray, out: str | os.PathLike, mask: np.ndarray | None = None) -> Path:
    """Write the FLIP error map of ``a`` against ``b`` as a PNG (magma colours, black outside the mask)."""
    from matplotlib import colormaps

    from .images import write_png_u8

    e = np.clip(flip_map(np.asarray(a, float), np.asarray(b, float)), 0, 1)
    rgb = (colormaps["magma"](e)[..., :3] * 255).astype(np.uint8)
    if mask is not None:
        rgb[~np.asarray(mask, bool)] = 0
    return write_png_u8(out, rgb)
