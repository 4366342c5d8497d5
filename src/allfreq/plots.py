"""Pictures people would rather look at than read: environment previews and (later) BRDF factor plots.

matplotlib is imported lazily with the Agg backend, so importing allfreq never opens a display.
"""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np

from . import cubemap, wavelet
from ._fileutil import atomic_path
from .envmap import Environment
from .images import auto_exposure, tonemap

__all__ = ["envmap_preview", "figure"]


def figure(*args, **kwargs):
    """A matplotlib Figure that does not touch any GUI backend."""
    from matplotlib.figure import Figure

    return Figure(*args, **kwargs)


def save_figure(fig, path: str | os.PathLike, dpi: int = 110) -> Path:
    """Save a matplotlib figure as PNG atomically."""
    p = Path(path)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    with atomic_path(p) as tmp:
        tmp.write_bytes(buf.getvalue())
    return p


def relative_l2(approx: np.ndarray, ref: np.ndarray, weights: np.ndarray | None = None) -> float:
    """Solid-angle weighted relative L2 error ``||a - r|| / ||r||`` over cube texels ``(6, N, N, 3)``."""
    w = 1.0 if weights is None else weights[..., None]
    num = np.sum(w * (approx.astype(np.float64) - ref) ** 2)
    den = np.sum(w * ref.astype(np.float64) ** 2)
    return float(np.sqrt(num / den)) if den > 0 else 0.0


def envmap_preview(env: Environment, out: str | os.PathLike, n: int = 32, terms: int = 200,
                   exposure: float | None = None) -> dict[str, float]:
    """Write the cube of ``env`` unfolded as a cross beside its ``terms``-coefficient Haar approximation.

    Returns a dict with the relative L2 error of the approximation and the exposure used.
    """
    cube = np.asarray(env.to_cube(n))
    light = wavelet.select(cube, terms)
    approx = light.to_cube()
    omega = cubemap.texel_solid_angles(n)
    err = relative_l2(approx, cube, omega)
    if exposure is None:
        exposure = auto_exposure(cube, omega[..., None].repeat(3, -1)[..., 0])
    panels = [
        (tonemap(cubemap.cube_to_cross(cube, "hcross"), exposure), f"{env.name}\n6×{n}×{n} cube"),
        (tonemap(cubemap.cube_to_cross(approx, "hcross"), exposure),
         f"{light.terms} Haar terms (area-weighted)\nrelative L2 error {100 * err:.2f}%"),
    ]
    fig = figure(figsize=(12, 4.4))
    for k, (img, title) in enumerate(panels):
        ax = fig.add_subplot(1, 2, k + 1)
        ax.imshow(img, interpolation="nearest")
        ax.set_title(title, fontsize=10)
        ax.set_axis_off()
    fig.suptitle(f"exposure {exposure:+.2f} EV", fontsize=9, y=0.04)
    fig.tight_layout()
    save_figure(fig, out)
    return {"relative_l2": err, "exposure": exposure, "terms": light.terms}
