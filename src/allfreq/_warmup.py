"""Compile and cache every numba kernel once, at set-up (``make`` runs ``python -m allfreq._warmup`` after the
install), so that a user's first ``allfreq precompute`` or ``render`` does not spend seconds compiling.

The kernels are ``cache=True``: numba writes their machine code next to the sources (``__pycache__``) and a
later process loads it. This runs tiny jobs that reach every kernel: both precomputation passes (split glossy
mode, a bounce), both relight layouts (rows and clusters, the server side's 8-bit projections), the renderer
with sharp lights, the reference, the lobe's window, the environment resampling of every layout, and a textured
glTF asset with every map (colour parts, roughness levels, a normal map, occlusion).
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

#: The second process's share (``python -m allfreq._warmup --part lobe``): the lobe window's kernels (from tables
#: made here, no precompute) and the textured glTF asset. The first process takes the rest; both at once halve the
#: warm-up's wall time on two cores (135 s in one process, 2026-12-24). A kernel both reach is compiled twice
#: at worst; numba writes each cache file whole, so neither reads a half-written one.
PARTS = ("core", "lobe")


def main(argv: list[str] | None = None) -> int:
    import subprocess

    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--part"] and len(argv) == 2 and argv[1] in PARTS:
        return _part(argv[1])
    t0 = time.perf_counter()
    child = subprocess.Popen([sys.executable, "-m", "allfreq._warmup", "--part", "lobe"])
    try:
        _part("core")
    finally:
        code = child.wait()
    print(f"allfreq: numba kernels compiled and cached in {time.perf_counter() - t0:.0f} s (two processes)",
          file=sys.stderr)
    return code


def _part(part: str) -> int:
    import numpy as np

    from . import envmap, relight, render, viewside
    from .formats import load_scene
    from .images import write_image
    from .precompute import Settings, precompute

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        cam = render.Camera.look_at((0, 1, 3), (0, 0.5, 0), fov=40, size=(16, 12))
        if part == "lobe":
            from . import brdftable
            from .bench import relief, textured
            from .images import write_png_u8

            # --glossy lobe's window, sampled and summed texel by texel, at four points of a blob's triangle (the
            # arrays a precompute at the defaults stores: 6 x 32 x 32 visibility bits a vertex, the BRDF table)
            bits = np.zeros((3, 6 * 32 * 32 // 8), np.uint8)
            table = brdftable.tabulate("roughconductor:alpha=0.3")
            pts = np.array([[0, 1, 2]] * 4)
            nrm = np.tile([[0.0, 0.0, 1.0]], (4, 1))
            args = (pts, np.full((4, 3), 1 / 3), bits, nrm, np.tile([[1.0, 0.0, 0.0]], (4, 1)),
                    np.tile([[0.6, 0.0, 0.8]], (4, 1)), np.ones((bits.shape[1] * 8, 3)), 0.5, table,
                    np.zeros((4, 3)))
            viewside.shade_lobe(*args)
            viewside.shade_lobe_texels(*args)
            # a textured glTF asset with every map (colour parts, roughness levels, the normal map's frames,
            # occlusion)
            write_png_u8(tmp / "body.png", textured.feature_texture(16))
            v, f, n, uv = textured.uv_sphere(6, 12)
            textured.write_gltf(tmp / "a.gltf", v, f, n, uv, "body.png", relief.write_asset_maps(tmp, 16))
            asset = relight.load(precompute(tmp / "a.gltf", tmp / "a.prt",
                                            Settings(cube=8, keep=32, bounce_rays=16, brdf_resolution=8),
                                            quiet=True).path)
            light = relight.Lighting("builtin:sky", 50)
            render.render_prt(asset, cam, asset.relight(light), light)
            render.reference(asset, cam, light, cube=8, quiet=True, per_pixel=True, light_rays=0, bounce_rays=16,
                             spp=1)
            return 0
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
        # --compress (the default from 150k vertices): the clusters' light change in both layouts, the server side's
        # projections and their 8-bit numbers
        from . import compress

        packed = precompute(sc, tmp / "w_cpca.prt", Settings(cube=8, keep=32, bounce_rays=16, compress="cpca",
                                                             cpca_cluster=64, cpca_basis=4, cpca_keep=32), quiet=True)
        for layout in ("columns", "rows"):
            cs = relight.load(packed.path, layout=layout)
            cs.relight(relight.Lighting("builtin:sky", 50))
        tr = cs.relight(relight.Lighting("builtin:sky", 50), clusters=True)
        compress.quantize_projections(tr.projections[0], cs.objects[0].cpca.weight_scales())
        rng = np.random.default_rng(0)
        write_image(tmp / "latlong.exr", rng.random((16, 32, 3)).astype(np.float32))
        write_image(tmp / "probe.exr", rng.random((16, 16, 3)).astype(np.float32))
        write_image(tmp / "hcross.exr", rng.random((12, 16, 3)).astype(np.float32))
        for env, layout in (("builtin:sky", None), (tmp / "latlong.exr", "latlong"), (tmp / "probe.exr", "probe"),
                            (tmp / "hcross.exr", "hcross")):
            envmap.load(str(env), layout=layout).rotated(envmap.rotation_matrix("y", 30.0)).to_cube(8)
        for layout in ("columns", "rows"):
            scene = relight.load(prt.path, layout=layout)
            light = relight.Lighting("builtin:sky", 50)
            t = scene.relight(light)
        render.render_prt(scene, cam, t, light)
        render.reference(prt, cam, light, cube=8, quiet=True, per_pixel=True, light_rays=0, bounce_rays=16, spp=1)
        # the lobe window at the object's own arrays (the other process compiled it from made ones: same types)
        blob = scene.objects[0]
        assert blob.visibility.dtype == np.uint8 and blob.brdf_table.dtype == np.float32
    return 0


if __name__ == "__main__":
    sys.exit(main())
