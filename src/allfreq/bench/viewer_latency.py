"""The interactive viewer (issues 6 and 27): light-drag latency on both light sides and orbit frame time, in
headless Chromium.

The demo scene (50,400 vertices: the 36k-vertex knot at K = 4 and a 14,400-vertex floor) is served by
``allfreq view``'s server; a page drives it like a person would. A shift-drag of the light moves the pointer
every 25 ms (40 events a second); every update's latency is measured in the page, from the moment the request
was sent to the moment its float16 ``t`` is on the GPU (*wire* is that less the server's time: the WebSocket
both ways and the browser's queue). With latest-wins dropping, that latency is how far the
picture can be behind the hand. The limit is 100 ms. The orbit frame time is measured at full resolution with a
one-pixel ``readPixels`` per frame (it waits for the GPU) in SwiftShader, Chromium's software WebGL on these 2
CPU cores (any GPU is faster), and an orbit drag (an event every 16 ms) is counted as drawn: where a frame is
slow, the page draws drags at half resolution with the coarse triangles (about 16% of them, the same vertices).

Both light sides are measured in the same run: the server relighting and streaming every vertex's ``t``
(float16), and the page making the lights itself (``static/envlight.js``: rotation, resampling, Haar, top M) and
relighting on its GPU (``static/gpulight.js``), its latency from the pointer event to the new ``t`` on the GPU;
then the page opened without ``?side=`` reports which it picks from its own measurement at load.

Skipped (with a note) when chromium or playwright is missing.
"""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import numpy as np

from ..precompute import Settings, precompute
from ._harness import cache_dir

LATENCY_LIMIT_MS = 100.0
#: issue 29: a frame with the lobe window, against the same frame without it
WINDOW_RATIO_LIMIT = 1.5
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]


def _prt(quick: bool) -> Path:
    spec = "builtin:demo?vertices=3000&floor=900" if quick else "builtin:demo"
    path = cache_dir() / ("viewer_quick_r0_lobe.prt" if quick else "demo_lobe.prt")  # today's default: lobe
    if not path.exists():  # --quick unrefined: refinement would make its 3,900 vertices 24,000 (2× the time)
        precompute(spec, path, Settings(cube=16 if quick else 32, terms=4, keep=128,
                                        refine="off" if quick else "auto"), quiet=True)
    return path


def run(quick: bool = False) -> list[dict[str, object]]:
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        chromium = None
    if chromium is None:
        return [{"benchmark": "viewer", "note": "skipped: chromium or playwright is not installed"}]
    from ..viewer import Viewer, start_background

    viewer = Viewer(_prt(quick))
    viewer.warm_up()
    url, stop = start_background(viewer)
    nv = sum(o.index.shape[0] for o in viewer.scene.objects)
    steps = 10 if quick else 60
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 960, "height": 600}, device_scale_factor=1)
            drags = {}
            for side in SIDES:  # both light sides in one run, one page each
                page.goto(url + f"?side={side}")
                page.wait_for_function("window.allfreq && window.allfreq.ready", timeout=300_000)
                if page.evaluate("window.allfreq.state.side") != side:  # no float render targets here
                    drags[side] = {"note": page.locator("#light-side").text_content()}
                    continue
                drags[side] = _light_drag(page, steps)
            frames, orbit_fps, half = _orbit(page, steps, quick)
            chosen, sides, gpu_mib = None, {}, 0.0
            if not quick:  # (tests/test_viewer.py checks the choice itself)
                page.goto(url)  # no ?side=: the page measures both and keeps the faster
                page.wait_for_function("window.allfreq && window.allfreq.ready", timeout=300_000)
                page.wait_for_function("window.allfreq.idle()", timeout=300_000)  # its choice made
                chosen = page.evaluate("window.allfreq.state.side")
                sides = page.evaluate("window.allfreq.stats.sides") or {}
                gpu_mib = page.evaluate("window.allfreq.state.gpu ? window.allfreq.state.gpu.bytes / 2 ** 20 : 0")
            browser.close()
    finally:
        stop()
        viewer.close()
    rows = []
    for side, d in drags.items():
        head = {"benchmark": "viewer: light drag (40 events/s)", "light_side": SIDE_NAMES[side], "vertices": nv,
                "K": viewer.limits.max_k, "M": 200}
        if "note" in d:
            rows.append(head | {"note": f"skipped: {d['note']}"})
            continue
        p95 = float(np.percentile(d["lat"], 95))
        rows.append(head | {
            "requests": d["sent"], "updates": int(d["lat"].size), "dropped": d["dropped"],
            "latency_median_ms": round(float(np.median(d["lat"])), 1), "latency_p95_ms": round(p95, 1),
            "server_median_ms": round(float(np.median(d["srv"])), 1),
            "wire_median_ms": round(float(np.median(d["parts"][:, 0] - d["parts"][:, 2])), 1),
            "bytes_per_update": d["bytes"], "limit_ms": LATENCY_LIMIT_MS,
            "p95_to_limit": round(p95 / LATENCY_LIMIT_MS, 2)}
            | ({"page_lights_median_ms": round(float(np.median(d["lights"])), 1)} if d["lights"].size else {}))
    if chosen is not None:
        rows.append({"benchmark": "viewer: the light side the page picks", "vertices": nv,
                     "picked": SIDE_NAMES[chosen], "page_ms_at_load": round(float(sides.get("page", 0.0)), 1),
                     "server_ms_at_load": round(float(sides.get("server", 0.0)), 1),
                     "gpu_memory_MiB": round(float(gpu_mib), 1)})
    frame = frames["frame"]
    lobe = {} if not frames["bare"] else {  # --glossy lobe: the window's cost, and a still view's accumulation
        "frame_ms_without_window": round(frames["bare"], 1),
        "window_ratio": round(frame / frames["bare"], 2), "window_ratio_limit": WINDOW_RATIO_LIMIT,
        } | ({"still_view_passes": frames["passes"], "settle_ms": round(frames["settle"], 1)} if not quick else {})
    rows.append({"benchmark": "viewer: orbit (SwiftShader, software GL)", "vertices": nv, "K": viewer.limits.max_k,
                 "frame_ms_full_res": round(frame, 1), "limit_ms": round(1e3 / 30, 1),
                 "frame_to_limit": round(frame / (1e3 / 30), 2)} | lobe
                | {"drag_fps_as_drawn": round(orbit_fps, 1), "coarse_while_dragging": bool(half)})
    return rows


#: The light sides measured: the server relights and streams t, or the page relights on its GPU (gpulight.js).
SIDES = ("server", "page")
SIDE_NAMES = {"server": "server (streams t)", "page": "page (its own lights and GPU: nothing on the wire)"}


def _light_drag(page, steps: int) -> dict:
    """A shift-drag of the light, an event every 25 ms, from a settled view (a lobe window's accumulation done):
    every update's latency, server time and bytes."""
    page.wait_for_function("window.allfreq.settled()", timeout=120_000)
    page.evaluate("const s = window.allfreq.stats; s.latencies.length = 0; s.serverTimes.length = 0; "
                  "s.breakdown.length = 0; s.lightsMs.length = 0")
    seq0 = page.evaluate("window.allfreq.state.seq")
    dropped0 = page.evaluate("window.allfreq.stats.dropped")
    box = page.locator("#view").bounding_box()
    x, y = box["x"] + 0.65 * box["width"], box["y"] + 0.5 * box["height"]
    page.keyboard.down("Shift")
    page.mouse.move(x, y)
    page.mouse.down()
    t0 = time.perf_counter()
    for i in range(1, steps + 1):
        page.mouse.move(x + 4 * i, y + 2 * np.sin(i / 5))
        time.sleep(max(0.0, t0 + 0.025 * i - time.perf_counter()))
    page.mouse.up()
    page.keyboard.up("Shift")
    page.wait_for_function("window.allfreq.idle()", timeout=120_000)
    return {"lat": np.array(page.evaluate("window.allfreq.stats.latencies")),
            "srv": np.array(page.evaluate("window.allfreq.stats.serverTimes")),
            "parts": np.array(page.evaluate("window.allfreq.stats.breakdown")).reshape(-1, 3),
            "sent": page.evaluate("window.allfreq.state.seq") - seq0,
            "dropped": page.evaluate("window.allfreq.stats.dropped") - dropped0,
            "bytes": page.evaluate("window.allfreq.stats.bytes"),
            "lights": np.array(page.evaluate("window.allfreq.stats.lightsMs"))}


#: The frame's timings, interleaved in rounds (SwiftShader on a shared machine: ±30% frame to frame), medians kept
FRAME_ROUNDS = 3


def _frames(page, quick: bool) -> dict:
    """The full-resolution frame (after a view change), the same without the lobe window where an object has one
    (``--glossy lobe``), and a still view's time to settle (its accumulation's passes, viewer.js ``draw``)."""
    n = 3 if quick else 10
    got: dict = {"frame": [], "bare": [], "settle": [], "passes": 1}
    for _ in range(1 if quick else FRAME_ROUNDS):
        got["frame"].append(page.evaluate(f"window.allfreq.timeDraw({n})"))
        if page.evaluate("!!window.allfreq.state.lobe"):
            got["bare"].append(page.evaluate(f"(() => {{ const st = window.allfreq.state, s = st.smooth;"
                                             f" st.smooth = null; const ms = window.allfreq.timeDraw({n});"
                                             f" st.smooth = s; return ms; }})()"))
            if not quick:  # (a still view's 16 passes: seconds in SwiftShader)
                settle = page.evaluate("window.allfreq.timeSettle()")
                got["settle"].append(settle["ms"])
                got["passes"] = settle["passes"]
    return {k: float(np.median(v)) if isinstance(v, list) and v else v for k, v in got.items()}


def _orbit(page, steps: int, quick: bool) -> tuple[dict, float, bool]:
    """Full-resolution frame times (:func:`_frames`), and an orbit drag (an event every 16 ms) as drawn: frames
    per second."""
    frames = _frames(page, quick)
    box = page.locator("#view").bounding_box()
    x, y = box["x"] + 0.65 * box["width"], box["y"] + 0.5 * box["height"]
    draws0 = page.evaluate("window.allfreq.stats.draws")
    page.mouse.move(x, y)
    page.mouse.down()
    t0 = time.perf_counter()
    for i in range(1, steps + 1):
        page.mouse.move(x - 3 * i, y)
        time.sleep(max(0.0, t0 + 0.016 * i - time.perf_counter()))
    page.evaluate("new Promise(r => requestAnimationFrame(() => requestAnimationFrame(r)))")
    orbit_s = time.perf_counter() - t0
    orbit_fps = (page.evaluate("window.allfreq.stats.draws") - draws0) / orbit_s
    page.mouse.up()
    return frames, orbit_fps, bool(page.evaluate("window.allfreq.state.slowFrames"))
