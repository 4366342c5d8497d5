"""``allfreq bench scale`` (issue 41): one glossy mesh from 30k to 2M vertices, and a thousand small objects.

Each scene is precomputed in a fresh process, through the Python API with the command line's defaults and
``roughconductor:alpha=0.3`` (:data:`MATERIAL`), the way a user runs it. Measured for each:

- the wall time, the rays a second end to end (the file's own count), and the ratio of that to the smallest
  mesh's; the precompute's own wall time against the seconds its rays took (``stats["ray_s"]``);
- the process's peak resident memory (its own ``VmHWM``) and the estimate ``info`` prints
  (:func:`allfreq.precompute.peak_memory`);
- the ``.prt`` bytes a vertex;
- the light change through one ``Environment``, rotated (best of 7), against the smallest mesh's;
- a 640 × 480 ``render_prt``, its first frame and the next;
- the page's upload for its own light side: the transport payloads ``/api/transport/{i}`` serves, and their
  coefficients against :data:`PAGE_LAYERS` layers of 8192² texels.

``--quick`` keeps the two smallest meshes. The full run adds 500k and 2M vertices, the thousand objects, and
the issue's scene of parts: :data:`BOXES` boxes on a floor in a Mitsuba XML, six materials, refined by default.
"""

from __future__ import annotations

import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from .. import envmap, relight, render
from ._harness import best_time

__all__ = ["run", "SIZES", "QUICK_SIZES", "RESULTS_SIZES", "MATERIAL", "MANY_OBJECTS"]

#: The meshes' vertex counts (builtin:torus_knot at that resolution) and the quick run's.
SIZES = (30_000, 120_000, 500_000, 2_000_000)
QUICK_SIZES = SIZES[:2]
#: The sizes of ``allfreq bench --results`` (``make results``): all but the 2M mesh, whose precompute alone (32 min
#: on this 2-core machine) would take ``make results`` past its hour (about 80 min with it, 2026-12-25); that row
#: is ``allfreq bench scale``'s (docs/scale.md).
RESULTS_SIZES = SIZES[:3]
MATERIAL = "roughconductor:alpha=0.3"
#: The many-objects scene: this many 30-vertex spheres on a grid, the material above.
MANY_OBJECTS = 1000
#: The issue's scene of parts: this many boxes (Mitsuba ``cube``s, refined by default) on a floor, in a Mitsuba
#: XML, with :data:`BOX_MATERIALS` (six distinct materials, the floor wearing the first).
BOXES = 179
BOX_MATERIALS = (
    {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.6, 0.6, 0.6]}},
    {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.7, 0.25, 0.15]}},
    {"type": "roughconductor", "alpha": 0.2},
    {"type": "roughconductor", "alpha": 0.4, "specular_reflectance": {"type": "rgb", "value": [0.95, 0.64, 0.54]}},
    {"type": "roughplastic", "alpha": 0.3, "diffuse_reflectance": {"type": "rgb", "value": [0.1, 0.3, 0.6]}},
    {"type": "plastic", "diffuse_reflectance": {"type": "rgb", "value": [0.2, 0.5, 0.2]}},
)
#: The page's own light side holds the coefficients in the layers of a 2D array texture (``gpulight.js``): at
#: most this many texels a layer (WebGL2's common ``MAX_TEXTURE_SIZE`` of 8192, squared) and
#: :data:`PAGE_LAYERS` layers (WebGL2's least ``MAX_ARRAY_TEXTURE_LAYERS``).
PAGE_TEXELS = 8192 * 8192
PAGE_LAYERS = 256
FRAME = (640, 480)


def _many_objects(folder: Path) -> Path:
    """A TOML scene of :data:`MANY_OBJECTS` small spheres on a square grid."""
    side = math.ceil(math.sqrt(MANY_OBJECTS))
    lines = []
    for i in range(MANY_OBJECTS):
        x, z = (i % side - side / 2) * 0.25, (i // side - side / 2) * 0.25
        lines += ["[[objects]]", 'mesh = "builtin:sphere?vertices=30"', f'material = "{MATERIAL}"',
                  f"transform = {{ translate = [{x:.3f}, 0.1, {z:.3f}], scale = 0.1 }}", ""]
    path = folder / "many.toml"
    path.write_text("\n".join(lines))
    return path


def _boxes(folder: Path) -> Path:
    """A Mitsuba XML of :data:`BOXES` boxes of three heights on a floor, their materials in turn."""
    from .mitsuba_xml import write_xml

    side = math.ceil(math.sqrt(BOXES))
    scene: dict[str, object] = {"type": "scene", "floor": {
        "type": "rectangle", "bsdf": BOX_MATERIALS[0],
        "to_world": {"scale": 0.15 * side, "rotate": ("x", -90.0)}}}
    for i in range(BOXES):
        x, z = (i % side - (side - 1) / 2) * 0.25, (i // side - (side - 1) / 2) * 0.25
        h = 0.04 * (1 + i % 3)
        scene[f"box_{i}"] = {"type": "cube", "bsdf": BOX_MATERIALS[i % len(BOX_MATERIALS)],
                             "to_world": {"scale": [0.08, h, 0.08], "translate": [x, h, z]}}
    return write_xml(folder / "boxes.xml", scene)


#: The precompute's child process: the Python API with its defaults, then its own peak resident set (``VmHWM``
#: of its address space, which starts empty at ``exec``: a forked child's ``ru_maxrss`` counts the parent's pages).
_CHILD = ("import sys\n"
          "from allfreq.precompute import Settings, precompute\n"
          "scene, out, material = sys.argv[1:4]\n"
          "precompute(scene, out, Settings(), material=material or None, quiet=True)\n"
          "hwm = open('/proc/self/status').read().split('VmHWM:')[1].split()[0]\n"
          "print('VmHWM', int(hwm) * 1024, file=sys.stderr)\n")


def _precompute(scene: str, out: Path) -> tuple[float, int]:
    """A precompute with the defaults in a fresh process: ``(wall seconds, its peak resident bytes)``."""
    material = "" if scene.endswith((".toml", ".xml")) else MATERIAL
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", _CHILD, scene, str(out), material], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    peak = [line.split()[1] for line in proc.stderr.splitlines() if line.startswith("VmHWM ")]
    if proc.returncode or not peak:
        raise RuntimeError(f"precompute {scene} failed ({proc.returncode}): {proc.stderr.strip()[-400:]}")
    return wall, int(peak[-1])


def _measure(label: str, scene: str, folder: Path) -> dict[str, object]:
    from ..viewer.server import Viewer

    out = folder / "s.prt"
    wall, peak = _precompute(scene, out)
    sc = relight.load(out)
    st = sc.prt.stats
    nv = int(sc.prt.vertices.shape[0])
    env = envmap.load("builtin:studio")
    lights = [relight.Lighting(env, 200, relight.rotation(f"y:{a}")) for a in range(0, 360, 30)]
    it = iter(range(10**9))
    sc.relight(lights[0])
    light_s = best_time(lambda: sc.relight(lights[next(it) % len(lights)]), repeat=7)
    cam = render.default_camera(sc.prt.vertices, size=FRAME)
    t = sc.relight(lights[1])
    t0 = time.perf_counter()
    render.render_prt(sc, cam, t, lights[1])
    first = time.perf_counter() - t0
    nxt = best_time(lambda: render.render_prt(sc, cam, t, lights[1]), repeat=2, warmup=0)
    coefficients = sum(int(o.stored_index.size) for o in sc.objects)  # what the page packs
    n_objects = len(sc.objects)
    sc = t = None  # freed before the viewer loads the file again
    viewer = Viewer(out)
    try:
        upload = sum(len(viewer.transport(i)) for i in range(n_objects))
    finally:
        viewer.close()
    row = {"benchmark": "scale", "scene": label, "objects": n_objects, "vertices": nv,
           "precompute_s": round(wall, 1), "Mrays_s_end_to_end": round(float(st["rays"]) / wall / 1e6, 2),
           "wall_vs_ray_casting": round(float(st["wall_s"]) / max(float(st.get("ray_s", 0.0)), 1e-9), 2),
           "peak_memory_MB": round(peak / 1e6), "peak_estimate_MB": round(float(st["peak_memory_mb_estimate"])),
           "prt_bytes_per_vertex": round(out.stat().st_size / nv, 1), "light_ms": round(1e3 * light_s, 2),
           "render_first_s": round(first, 2), "render_next_s": round(nxt, 2),
           "page_upload_MB": round(upload / 1e6, 1), "page_own_light_side": coefficients <= PAGE_LAYERS * PAGE_TEXELS}
    out.unlink()
    return row


def run(quick: bool = False, sizes: tuple[int, ...] | None = None) -> list[dict[str, object]]:
    """The suite's rows: the knot at each of ``sizes`` (:data:`SIZES`; :data:`QUICK_SIZES` with ``quick``), and
    in the full run the many objects and the boxes."""
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for v in sizes or (QUICK_SIZES if quick else SIZES):
            rows.append(_measure(f"torus knot {v:,}", f"builtin:torus_knot?vertices={v}", tmp))
        if not quick:
            rows.append(_measure(f"{MANY_OBJECTS} spheres of 30 vertices", str(_many_objects(tmp)), tmp))
            rows.append(_measure(f"{BOXES} boxes on a floor, {len(BOX_MATERIALS)} materials", str(_boxes(tmp)), tmp))
    base = rows[0]
    for r in rows:  # against the smallest mesh, in the same run
        r["throughput_vs_smallest"] = round(r["Mrays_s_end_to_end"] / base["Mrays_s_end_to_end"], 3)
        r["light_ms_per_Mvertex"] = round(r["light_ms"] / (r["vertices"] / 1e6), 1)
    return rows
