"""Environment rotation for interaction: rotate + cube + Haar + top-M at 6×32×32 (issue 2: under 5 ms).

The baseline measured in the same run is the naive path: resampling the procedural environment from scratch
at the rotated directions (8×8 samples per texel, numpy), then the same Haar + selection.
"""

from __future__ import annotations

import numpy as np

from .. import cubemap, envmap, wavelet
from ._harness import best_time

TARGET_S = 5e-3


def _one(spec: str, n: int, m: int, quick: bool) -> dict[str, object]:
    env = envmap.load(spec)
    env.to_cube(min(256, 4 * n))  # setup: the fine cube is built once per environment
    angles = iter(np.linspace(0, 360, 10_000))

    def fast():
        r = envmap.rotation_matrix("y", next(angles)) @ envmap.rotation_matrix("x", 20)
        cube = env.rotated(r).cube_now(n)
        return wavelet.select(cube, m)

    dirs = cubemap.texel_directions(8 * n)
    w = cubemap.texel_solid_angles(8 * n)[..., None]
    omega = cubemap.texel_solid_angles(n)[..., None]

    def naive():
        r = envmap.rotation_matrix("y", next(angles))
        val = env.radiance(dirs @ r)  # L(Rᵀ d) evaluated per sample
        cube = (val * w).reshape(6, n, 8, n, 8, 3).sum(axis=(2, 4)) / omega
        return wavelet.select(cube, m)

    t_fast = best_time(fast, repeat=10 if quick else 50)
    t_naive = best_time(naive, repeat=2 if quick else 5, warmup=1)
    return {
        "benchmark": "rotate+cube+Haar+top-M", "env": spec, "cube": f"6×{n}×{n}", "M": m,
        "ms": round(1e3 * t_fast, 3), "target_ms": 1e3 * TARGET_S,
        "ratio_to_target": round(t_fast / TARGET_S, 3), "naive_ms": round(1e3 * t_naive, 2),
        "speedup_vs_naive": round(t_naive / t_fast, 1),
    }


def run(quick: bool = False) -> list[dict[str, object]]:
    return [_one(spec, 32, 200, quick) for spec in ("builtin:studio", "builtin:sky")]

