"""Error study: relative L2 image error of the method against the brute-force reference.

One parameter varies at a time around the defaults (K = 4, N = 128, 6×32×32, M = 200): K (1, 2, 4, 8), M (25 to
1000, and 6144: every coefficient, the page's dense light), N (32 to 512) and the cube resolution (16, 32, 64), for
three materials on a torus knot over a diffuse floor (the demo scene, smaller), each under ``builtin:studio``
(small bright lights, sharp shadows) and ``builtin:sky`` (a sun and a smooth sky). The reference
(:func:`allfreq.render.reference`) uses the full BRDF, the full lighting on a 6×64×64 cube and every texel's
visibility, shaded at the vertices like the method.

The error is ``‖img − ref‖₂ / ‖ref‖₂`` over the pixels that see the objects (RGB, linear radiance); the storage is
the transport's bytes per knot vertex (indices and float16 values of its K × N coefficients, and in the default
split glossy mode its visibility bits, which come out of the same budget).
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from .. import relight, render
from ..formats import load_scene
from ..precompute import Settings, precompute

MATERIALS = {
    "plastic": "plastic:alpha=0.3,diffuse_reflectance=[0.55,0.22,0.08]",
    "roughconductor α=0.3": "roughconductor:alpha=0.3,specular_reflectance=[0.95,0.72,0.45]",
    "ward anisotropic": "ward:alpha_x=0.12,alpha_y=0.4,kd=[0.15,0.2,0.3],ks=0.6",
}
ENVIRONMENTS = ("builtin:studio", "builtin:sky")
DEFAULTS = {"K": 4, "N": 128, "cube": 32, "M": 200}
#: M = 6144 is every coefficient of the 6×32×32 cube: the dense light the page's GPU side can meet at the same cost
#: (issue 27), so its row against M = 200 is the error of the light's truncation alone.
SWEEPS = {"K": (1, 2, 4, 8), "M": (25, 50, 100, 200, 500, 1000, 6144), "N": (32, 64, 128, 256, 512),
          "cube": (16, 32, 64)}
QUICK_SWEEPS = {"K": (1, 4), "M": (50, 200), "N": (64, 128), "cube": (16, 32)}
CAMERA = dict(origin=(0.0, 2.3, 4.4), target=(0.0, 0.65, 0.0), fov=40.0)


def scene_file(folder: Path, material: str, knot: int, floor: int) -> Path:
    """The study's scene: the demo's layout (knot over a 5×5 floor) at the given vertex counts."""
    path = folder / "scene.toml"
    path.write_text(
        "[[objects]]\n"
        f'mesh = "builtin:torus_knot?vertices={knot}"\nname = "knot"\nmaterial = "{material}"\n'
        "transform = { translate = [0.0, 0.75, 0.0] }\n\n"
        "[[objects]]\n"
        f'mesh = "builtin:ground?vertices={floor}&size=5"\nname = "floor"\nmaterial = "diffuse:reflectance=0.6"\n')
    return path


def relative_l2(img: np.ndarray, ref: np.ndarray, mask: np.ndarray) -> float:
    d = (img - ref)[mask]
    return float(np.sqrt(np.sum(d.astype(np.float64) ** 2) / max(np.sum(ref[mask].astype(np.float64) ** 2), 1e-30)))


def object_mask(backend, cam: render.Camera) -> np.ndarray:
    """The pixels whose primary ray (through the pixel centre) hits the scene, ``(H, W)`` bool."""
    _, hits = render._hits(backend, cam, None)
    return (hits.tri >= 0).reshape(cam.height, cam.width)


def configs(sweeps: dict[str, tuple]) -> list[tuple[int, int, int]]:
    """The (K, N, cube) precomputations the sweeps need (M needs none)."""
    out = {(DEFAULTS["K"], DEFAULTS["N"], DEFAULTS["cube"])}
    for name in ("K", "N", "cube"):
        for v in sweeps[name]:
            c = dict(DEFAULTS, **{name: v})
            out.add((c["K"], c["N"], c["cube"]))
    return sorted(out)


def study_setup(quick: bool) -> tuple[int, int, int, render.Camera]:
    """Knot and floor vertex counts, the reference's cube and the camera of the studies (quick or full)."""
    size = (96, 72) if quick else (200, 150)
    cam = render.Camera.look_at(CAMERA["origin"], CAMERA["target"], (0, 1, 0), CAMERA["fov"], size)
    return (1500, 400, 32, cam) if quick else (5000, 1600, 64, cam)


def run(quick: bool = False) -> list[dict[str, object]]:
    sweeps = QUICK_SWEEPS if quick else SWEEPS
    materials = dict(list(MATERIALS.items())[:1]) if quick else MATERIALS
    envs = ENVIRONMENTS[:1] if quick else ENVIRONMENTS
    knot, floor, ref_cube, cam = study_setup(quick)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for mname, spec in materials.items():
            scene = load_scene(scene_file(tmp, spec, knot, floor))
            prts = {}
            for k, n, cube in configs(sweeps):
                out = tmp / f"k{k}_n{n}_c{cube}.prt"
                # --quick: the floor unrefined (a smoke test of the sweeps; the full run keeps the default)
                precompute(scene, out, Settings(cube=cube, terms=k, keep=n, bounces=0,
                                                refine="off" if quick else "auto"), quiet=True)
                prts[(k, n, cube)] = relight.load(out)
            first = next(iter(prts.values()))
            mask = object_mask(first.backend, cam)
            for env in envs:
                base = relight.Lighting(env).base
                ref = render.reference(scene, cam, relight.Lighting(base), cube=ref_cube, background=False,
                                       quiet=True, bounces=0)  # the study isolates the direct approximation
                for sweep, values in sweeps.items():
                    for v in values:
                        c = dict(DEFAULTS, **{sweep: v})
                        sc = prts[(c["K"], c["N"], c["cube"])]
                        light = relight.Lighting(base, c["M"])
                        img = render.render_prt(sc, cam, sc.relight(light), light, background=False)
                        knot_obj = sc.objects[0]
                        bits = 0 if knot_obj.visibility is None else knot_obj.visibility.nbytes  # split mode
                        storage = (knot_obj.index.nbytes + knot_obj.value.nbytes + bits) / knot_obj.index.shape[0]
                        rows.append({"benchmark": "error", "material": mname, "env": env, "sweep": sweep,
                                     "K": c["K"], "N": c["N"], "cube": c["cube"], "M": c["M"],
                                     "rel_l2": round(relative_l2(img, ref, mask), 4),
                                     "bytes_per_vertex": int(storage)})
    return rows
