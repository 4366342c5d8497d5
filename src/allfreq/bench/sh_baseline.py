"""Spherical harmonics against wavelets for diffuse PRT (Sloan, Kautz, Snyder 2002 against Ng et al. 2003).

The study's scene (knot over a floor, both Lambertian) is lit by ``builtin:studio`` (sharp shadows) and
``builtin:sky`` (smooth, with a sun). Both methods use the same visibility rays on the same 6×32×32 cube:

- SH of order 3 to 10 (9 to 100 coefficients): the transport ``T_i(x) = Σ V max(0, n·ω) Y_i dω`` and the light's
  projection; colour ``ρ/π Σ_i T_i L_i``. Its error against the number of SH coefficients.
- wavelets: the precomputed transport (N = 256 per vertex) and the M-term light, M from 9 to 1000.

Both are compared with the reference (6×64×64 lighting, every texel's visibility, shaded at the vertices). The
error is the relative L2 over the pixels that see the objects. Images of the shadows side by side (reference,
wavelets at M = 100, SH with 100 coefficients) go to the results' image folder.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from .. import relight, render, sh
from ..formats import load_scene
from ..images import write_image
from ..precompute import Settings, precompute
from ..visibility import RAY_EPSILON, interpolate
from .error_study import relative_l2, scene_file, study_setup

ORDERS = (3, 4, 5, 6, 7, 8, 9, 10)
TERMS = (9, 16, 25, 50, 100, 200, 500, 1000)
ALBEDO = 0.6


def _vertex_image(faces: np.ndarray, hits, cam: render.Camera, colours: np.ndarray) -> np.ndarray:
    """Per-vertex colours ``(V, 3)`` interpolated at the camera's primary ``hits`` (black elsewhere)."""
    out = np.zeros((hits.tri.shape[0], 3))
    hit = hits.tri >= 0
    out[hit] = interpolate(colours, hits.tri[hit], faces, hits.u[hit], hits.v[hit])
    return out.reshape(cam.height, cam.width, 3).astype(np.float32)


def run(quick: bool = False, image_dir: Path | None = None) -> list[dict[str, object]]:
    orders = (3, 5) if quick else ORDERS
    terms = (9, 100) if quick else TERMS
    envs = ("builtin:studio",) if quick else ("builtin:studio", "builtin:sky")
    knot, floor, ref_cube, cam = study_setup(quick)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        spec = f"diffuse:reflectance={ALBEDO}"
        scene = load_scene(scene_file(Path(tmp), spec, knot, floor))
        # both objects Lambertian: the floor is already; the knot takes the same albedo (--quick: unrefined, a
        # smoke test of the sweep; the full run keeps the default)
        cfg = Settings(cube=32, terms=1, keep=256, bounces=0, refine="off" if quick else "auto")
        prt = relight.load(precompute(scene, Path(tmp) / "d.prt", cfg, quiet=True).path)
        _, hits = render._hits(prt.backend, cam, None)  # the primary rays, cast once for every SH image
        mask = (hits.tri >= 0).reshape(cam.height, cam.width)
        p = prt.prt
        eps = RAY_EPSILON * float(p.attrs["scene"]["diagonal"])
        transport = sh.diffuse_transport(prt.backend, p.vertices.astype(np.float64), p.normals.astype(np.float64),
                                         32, max(orders), eps)
        for env in envs:
            base = relight.Lighting(env).base
            ref = render.reference(scene, cam, relight.Lighting(base), cube=ref_cube, background=False, quiet=True,
                                       bounces=0)
            cube = relight.Lighting(base).cube(32)
            coeffs = sh.project_cube(cube, max(orders))
            images = {"reference": ref}
            for order in orders:
                n2 = order * order
                colours = (ALBEDO / np.pi) * transport[:, :n2] @ coeffs[:n2]
                img = _vertex_image(prt.prt.faces, hits, cam, colours)
                rows.append({"benchmark": "sh vs wavelet", "env": env, "method": "spherical harmonics",
                             "order": order, "coefficients": n2, "rel_l2": round(relative_l2(img, ref, mask), 4)})
                if n2 == 100 or (quick and order == orders[-1]):
                    images[f"SH, {n2} coefficients"] = img
            for m in terms:
                light = relight.Lighting(base, m)
                img = render.render_prt(prt, cam, prt.relight(light), light, background=False)
                rows.append({"benchmark": "sh vs wavelet", "env": env, "method": "wavelets (Haar)", "order": "",
                             "coefficients": m, "rel_l2": round(relative_l2(img, ref, mask), 4)})
                if m == 100:
                    images[f"wavelets, M = {m}"] = img
            if image_dir is not None:
                image_dir.mkdir(parents=True, exist_ok=True)
                strip = np.concatenate([images[k] for k in images], axis=1)
                name = env.split(":")[-1]
                write_image(image_dir / f"sh_vs_wavelet_{name}.png", strip, 0.0)
                rows[-1]["image"] = f"sh_vs_wavelet_{name}.png"
                rows[-1]["panels"] = " | ".join(images)
    return rows
