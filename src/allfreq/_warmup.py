"""Compile and cache every numba kernel once, at set-up (``make`` runs ``python -m allfreq._warmup`` after the
install), so that a user's first ``allfreq precompute`` or ``render`` does not spend seconds compiling.

The kernels are ``cache=True``: numba writes their machine code next to the sources (``__pycache__``) and a
later process loads it. This runs tiny jobs that reach every kernel: both precomputation passes (split glossy
mode, a bounce), both relight layouts, the renderer with sharp lights, the reference, the lobe's window, the
environment resampling of every layout, and a textured glTF asset with every map (colour parts, roughness
levels, a normal map, occlusion).
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path


def main() -> int:
    import numpy as np

    from . import envmap, relight, render, viewside
    from .formats import load_scene
    from .images import write_image
    from .precompute import Settings, precompute

    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        toml = tmp / "s.toml"
        toml.write_text('[[objects]]\nmesh = "builtin:blob?vertices=200"\nname = "blob"\n'
                        'material = "roughconductor:alpha=0.3"\ntransform = { translate = [0, 0.6, 0], scale = 0.5 }\n'
                        '[[objects]]\nmesh = "builtin:ground?vertices=100&size=3"\nname = "floor"\n'
                        'material = "diffuse:reflectance=0.5"\n')
        sc = load_scene(toml)
        for backend in ("embree", "auto"):  # auto: Mitsuba's own start-up, where it is installed
            prt = precompute(sc, tmp / f"w_{backend}.prt", Settings(cube=8, keep=32, bounce_rays=16, backend=backend),
                             quiet=True)
        for storage in ("q8",):
            precompute(sc, tmp / f"w_{storage}.prt", Settings(cube=8, keep=32, bounces=0, storage=storage,
                                                               glossy="separable"), quiet=True)
        rng = np.random.default_rng(0)
        write_image(tmp / "latlong.exr", rng.random((16, 32, 3)).astype(np.float32))
        write_image(tmp / "probe.exr", rng.random((16, 16, 3)).astype(np.float32))
        write_image(tmp / "hcross.exr", rng.random((12, 16, 3)).astype(np.float32))
        for env, layout in (("builtin:sky", None), (tmp / "latlong.exr", "latlong"), (tmp / "probe.exr", "probe"),
                            (tmp / "hcross.exr", "hcross")):
            envmap.load(str(env), layout=layout).rotated(envmap.rotation_matrix("y", 30.0)).to_cube(8)
        cam = render.Camera.look_at((0, 1, 3), (0, 0.5, 0), fov=40, size=(16, 12))
        for layout in ("columns", "rows"):
            scene = relight.load(prt.path, layout=layout)
            light = relight.Lighting("builtin:sky", 50)
            t = scene.relight(light)
        render.render_prt(scene, cam, t, light)
        render.reference(prt, cam, light, cube=8, quiet=True, per_pixel=True, light_rays=0, bounce_rays=16, spp=1)
        # --glossy lobe's window, sampled and summed texel by texel, at four points of the blob
        blob = scene.objects[0]
        pts = np.array([[0, 1, 2]] * 4)
        nrm = np.tile([[0.0, 0.0, 1.0]], (4, 1))
        args = (pts, np.full((4, 3), 1 / 3), blob.visibility, nrm, np.tile([[1.0, 0.0, 0.0]], (4, 1)),
                np.tile([[0.6, 0.0, 0.8]], (4, 1)), np.ones((blob.visibility.shape[1] * 8, 3)), 0.5,
                blob.brdf_table, np.zeros((4, 3)))
        viewside.shade_lobe(*args)
        viewside.shade_lobe_texels(*args)
        # a textured glTF asset with every map (colour parts, roughness levels, the normal map's frames, occlusion)
        from .bench import relief, textured
        from .images import write_png_u8

        write_png_u8(tmp / "body.png", textured.feature_texture(16))
        v, f, n, uv = textured.uv_sphere(6, 12)
        textured.write_gltf(tmp / "a.gltf", v, f, n, uv, "body.png", relief.write_asset_maps(tmp, 16))
        asset = relight.load(precompute(tmp / "a.gltf", tmp / "a.prt", Settings(cube=8, keep=32, bounce_rays=16,
                                                                                brdf_resolution=8), quiet=True).path)
        light = relight.Lighting("builtin:sky", 50)
        render.render_prt(asset, cam, asset.relight(light), light)
        render.reference(asset, cam, light, cube=8, quiet=True, per_pixel=True, light_rays=0, bounce_rays=16, spp=1)
    print(f"allfreq: numba kernels compiled and cached in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
