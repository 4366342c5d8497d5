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


def factor_plot(fac, out: str | os.PathLike, view_angles_deg: tuple[float, float] = (30.0, 60.0),
                title: str | None = None) -> Path:
    """Draw the light and view maps of every term, and polar slices of the true lobe against its approximation.

    Top rows: ``F_k`` (diverging colours, shared scale per term) and the luminance of ``G_k``. Bottom: for two
    view angles in the x–z plane, ``f cos θi`` (luminance) along light directions in the same plane, true and
    K-term.
    """
    from . import factor as factor_mod

    model = fac.brdf()
    k = fac.terms
    cols = max(k, 2)
    fig = figure(figsize=(2.1 * cols + 1, 7.4))
    gs = fig.add_gridspec(3, cols, height_ratios=[1, 1, 1.5])
    for j in range(k):
        ax = fig.add_subplot(gs[0, j])
        lm = fac.light_maps[j]
        v = float(np.abs(lm).max()) or 1.0
        ax.imshow(lm, cmap="RdBu_r", vmin=-v, vmax=v, origin="lower", extent=(-1, 1, -1, 1))
        ax.set_title(f"F{j + 1} (light)  σ={fac.singular_values[j]:.3g}", fontsize=8)
        ax.set_axis_off()
        ax = fig.add_subplot(gs[1, j])
        g = fac.view_maps[j] @ wavelet.LUMA
        v = float(np.abs(g).max()) or 1.0
        ax.imshow(g, cmap="RdBu_r", vmin=-v, vmax=v, origin="lower", extent=(-1, 1, -1, 1))
        ax.set_title(f"G{j + 1} (view, luminance)", fontsize=8)
        ax.set_axis_off()
    theta_i = np.radians(np.linspace(-89.5, 89.5, 721))
    wi = np.stack([np.sin(theta_i), np.zeros_like(theta_i), np.cos(theta_i)], axis=-1)
    half = cols // 2
    for n, deg in enumerate(view_angles_deg):
        t = np.radians(deg)
        wo = np.broadcast_to([-np.sin(t), 0.0, np.cos(t)], wi.shape)  # mirror direction at θi = +deg
        true = factor_mod.target(model, wi, wo) @ wavelet.LUMA
        approx = fac.reconstruct(wi, wo) @ wavelet.LUMA
        ax = fig.add_subplot(gs[2, n * half:(n + 1) * half] if cols > 1 else gs[2, n], projection="polar")
        ax.plot(theta_i, true, "k-", lw=1.4, label="f cos θi (true)")
        ax.plot(theta_i, approx, "r--", lw=1.2, label=f"{k}-term")
        ax.set_theta_zero_location("N")
        ax.set_thetamin(-90)
        ax.set_thetamax(90)
        ax.set_title(f"view θo = {deg:g}° (x–z plane)", fontsize=9)
        ax.tick_params(labelsize=7)
        from matplotlib.ticker import MaxNLocator

        ax.yaxis.set_major_locator(MaxNLocator(3))
        if n == 0:
            ax.legend(fontsize=7, loc="lower left")
    err = factor_mod.relative_error_mc(fac, samples=100_000)
    fig.suptitle(f"{title or json_spec(fac.spec)} — K = {k}, {fac.resolution}² maps — relative L2 error "
                 f"{100 * fac.matrix_error():.1f}% (samples), {100 * err:.1f}% (continuous)", fontsize=9)
    fig.tight_layout()
    return save_figure(fig, out)


def json_spec(spec: dict) -> str:
    """A compact ``type:key=value`` rendering of a BRDF spec (for titles and tables)."""
    items = []
    for key, v in spec.items():
        if key == "type":
            continue
        if isinstance(v, list):
            v = v[0] if len(set(v)) == 1 else "[" + ",".join(f"{x:g}" for x in v) + "]"
        items.append(f"{key}={v:g}" if isinstance(v, float) else f"{key}={v}")
    return f"{spec['type']}:" + ",".join(items)
