"""The notebook (issue 43, items 1 and 3): ``scene.show()`` as a widget in a real JupyterLab, and the tutorial
notebook executed by nbclient.

The JupyterLab test starts ``jupyter lab`` on loopback (no token, its settings in a temporary folder), opens a
notebook in headless Chromium (SwiftShader's WebGL2, as tests/test_viewer.py) and runs its cells through
JupyterLab's own commands (``--LabApp.expose_app_in_browser``)."""

from __future__ import annotations

import base64
import json
import os
import re
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

import allfreq
from allfreq import relight, render
from allfreq.precompute import Settings, precompute

pytest.importorskip("anywidget")
from allfreq.viewer import Viewer, light_rotation  # noqa: E402
from allfreq.viewer.export import _routes  # noqa: E402
from allfreq.viewer.widget import ViewerWidget, _estimate, show  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TUTORIAL = ROOT / "docs" / "tutorial.ipynb"
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
#: The widget's picture against render --spp 1, sRGB 8-bit levels over object pixels one pixel from any edge:
#: the viewer's screenshot tolerance (tests/test_viewer.py, SCREENSHOT_MEAN_LEVELS / SCREENSHOT_P99_LEVELS): the
#: widget is that page, fed the same payloads.
SCREENSHOT_MEAN_LEVELS = 0.5
SCREENSHOT_P99_LEVELS = 2.0
#: What the kernel may send while the page changes the light: JupyterLab's kernel status (busy, idle) and
#: ipywidgets' echo of the page's own traitlet update, a few hundred bytes each (measured: 1.6 KB); the light's
#: data would be the server side's t, ~140 KB on this scene.
KERNEL_BYTES_PER_LIGHT_CHANGE = 4096


@pytest.fixture(scope="module")
def prt(tmp_path_factory):
    """The viewer tests' scene (a glossy knot on a floor, 3,900 vertices, split: the exact screenshot test)."""
    out = tmp_path_factory.mktemp("widget") / "scene.prt"
    precompute("builtin:demo?vertices=3000&floor=900", out,
               Settings(cube=16, terms=4, keep=64, max_vertices=6000, glossy="split"), quiet=True)
    return out


#: The widget's size estimate against the payloads it then makes: it counts every array they carry, but not their
#: headers, the coarse mesh's exact triangle count or a texture's float16 conversion; 107.7 against 107.0 MB on
#: the demo (2026-12-24). A limit check needs no more.
ESTIMATE_TOL = 0.2


def test_the_widget_carries_the_pages_payloads_and_its_light_is_the_apis(prt):
    """One widget holds what a static export holds (every route's payload, the page's modules and body), and
    its traitlets turn into the Python API's light and camera as the page's own messages do."""
    w = allfreq.load(prt).show(height=300)
    assert isinstance(w, ViewerWidget) and w.height == 300
    viewer = Viewer(prt, ["builtin:studio", "builtin:sky"])
    try:
        viewer.environments = viewer.environments[:2]
        info = viewer.scene_info()
        assert set(w._payloads) == set(_routes(viewer, info))
        assert w._payloads["/api/geometry"] == viewer.geometry()
        assert w.send_bytes == sum(len(b) for b in w._payloads.values())
        # the size check made before the payloads (widget._estimate) is their bytes to ESTIMATE_TOL
        assert abs(_estimate(viewer) / w.send_bytes - 1) < ESTIMATE_TOL, (_estimate(viewer), w.send_bytes)
        assert w.environments == ["builtin:studio", "builtin:sky"]
        assert w.camera == {k: info["camera"][k] for k in ("origin", "target", "fov")}
        w.yaw, w.pitch, w.terms, w.environment = 30.0, -10.0, 50, 1
        light = w.lighting()
        want = viewer.lighting({"env": 1, "yaw": 30.0, "pitch": -10.0, "terms": 50})
        np.testing.assert_allclose(light.rotation, want.rotation, atol=1e-12)
        np.testing.assert_allclose(light.rotation, light_rotation(30.0, -10.0), atol=1e-12)
        assert light.terms == 50
    finally:
        viewer.close()
    cam = w.view((64, 48))
    np.testing.assert_allclose(cam.origin, w.camera["origin"])
    assert (cam.width, cam.height, cam.fov) == (64, 48, w.camera["fov"])
    img = w.render((64, 48))
    assert isinstance(img, allfreq.Image) and img.shape == (48, 64, 3) and img.exposure == w.exposure
    # every page module is carried, its imports among them, and the body is the page's without its script
    for name, text in w._modules.items():
        assert all(dep in w._modules for dep in re.findall(r'from "\./([\w.]+\.js)"', text)), name
    assert 'id="view"' in w._body and "<script" not in w._body


def test_show_says_in_one_line_what_it_cannot_carry(prt, capsys):
    assert show(prt, max_bytes=1000) is None
    line = capsys.readouterr().out.strip()
    assert "\n" not in line and "allfreq export" in line and "MB" in line
    with pytest.raises(allfreq.AllfreqError, match="no such"):
        show(prt.with_name("missing.prt"))


def test_the_tutorial_runs_with_no_error_cell(prt, tmp_path):
    """docs/tutorial.ipynb, stripped of outputs in the repo, runs in a kernel (nbclient) on a small scene."""
    import nbformat
    from nbclient import NotebookClient

    nb = nbformat.read(TUTORIAL, as_version=4)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert code and all(not c.outputs and c.execution_count is None for c in code)  # stripped in the repo
    os.environ["ALLFREQ_TUTORIAL_PRT"] = str(prt)
    try:
        NotebookClient(nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}
                       ).execute()
    finally:
        del os.environ["ALLFREQ_TUTORIAL_PRT"]
    outputs = [o for c in code for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    kinds = [k for o in outputs for k in o.get("data", {})]
    assert kinds.count("image/png") >= 4 and "application/vnd.jupyter.widget-view+json" in kinds
    flip = [o.text for o in outputs if o.output_type == "stream" and "mean FLIP" in o.get("text", "")]
    assert flip and float(re.search(r"relative RMSE ([\d.]+)%", flip[0]).group(1)) < 15  # the demo: ~5%
    assert (tmp_path / "tutorial-strip.png").is_file()


# ---------------------------------------------------------------------------------------- JupyterLab
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def lab(prt, tmp_path_factory):
    """``jupyter lab`` on loopback over a folder with the scene and a notebook of three cells."""
    import nbformat
    from nbformat.v4 import new_code_cell, new_notebook

    if CHROMIUM is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is missing: `make test` installs it with apt-get")
        pytest.skip("chromium is not installed (make test installs it)")
    pytest.importorskip("jupyterlab")
    root = tmp_path_factory.mktemp("lab")
    shutil.copy(prt, root / "scene.prt")
    nb = new_notebook(cells=[new_code_cell("import allfreq\nw = allfreq.show('scene.prt', height=300)\nw"),
                             new_code_cell("w.yaw = 60"),
                             new_code_cell("print('STATE', w.yaw, w.camera['fov'], w.status)")])
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nbformat.write(nb, root / "widget.ipynb")
    port = _free_port()
    env = dict(os.environ, JUPYTER_CONFIG_DIR=str(root / ".config"), JUPYTER_RUNTIME_DIR=str(root / ".runtime"))
    log = open(root / "lab.log", "w")
    proc = subprocess.Popen([sys.executable, "-m", "jupyterlab", "--no-browser", "--allow-root",
                             "--ServerApp.ip=127.0.0.1", f"--port={port}", "--IdentityProvider.token=",
                             "--ServerApp.password=", f"--ServerApp.root_dir={root}",
                             "--LabApp.expose_app_in_browser=True", f"--LabApp.workspaces_dir={root / '.ws'}",
                             f"--LabApp.user_settings_dir={root / '.settings'}"],
                            env=env, stdout=log, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    try:
        for _ in range(300):
            try:
                urllib.request.urlopen(url + "/api/status", timeout=2)
                break
            except OSError:
                if proc.poll() is not None:
                    pytest.fail(f"jupyter lab exited: {(root / 'lab.log').read_text()[-2000:]}")
                time.sleep(0.2)
        yield url, root
    finally:
        proc.terminate()
        proc.wait(30)
        log.close()


WIDGET = "document.querySelector('iframe[title=\"allfreq viewer\"]')?.contentWindow?.allfreq"


def _kernel_messages(frames: list) -> list[tuple[str, str, int]]:
    """(channel, msg_type, bytes) of the kernel's websocket frames (Jupyter's v1 binary protocol: a count of
    offsets, the offsets, then channel, header, ... at them; JSON text frames where the old protocol is used)."""
    out = []
    for f in frames:
        if isinstance(f, str):
            try:
                m = json.loads(f)
            except ValueError:
                continue
            if "header" in m:
                out.append((m.get("channel", ""), m["header"].get("msg_type", ""), len(f.encode())))
            continue
        n = int.from_bytes(f[:8], "little")
        offs = [int.from_bytes(f[8 * (i + 1):8 * (i + 2)], "little") for i in range(n)]
        channel = f[offs[0]:offs[1]].decode()
        header = json.loads(f[offs[1]:offs[2]])
        content = json.loads(f[offs[4]:offs[5]]) if n > 5 else {}
        kind = header.get("msg_type", "")
        if kind == "comm_msg":
            kind += ":" + str(content.get("data", {}).get("method", ""))
        out.append((channel, kind, len(f)))
    return out


def test_the_widget_in_jupyterlab_relights_by_its_slider_and_from_python(lab, prt, browser_page):
    """In a real JupyterLab: the widget draws the scene; its yaw slider and ``w.yaw = 60`` from a cell each
    change the picture, and reach the other side (the traitlet reads 60 in the kernel, the page's state
    follows Python); a light change by the slider gets no data from the kernel; the picture is render's."""
    import imagecodecs

    url, root = lab
    page, kernel_frames = browser_page
    page.goto(f"{url}/lab/tree/widget.ipynb")
    page.wait_for_function("(() => { const w = window.jupyterapp && window.jupyterapp.shell.currentWidget;"
                           " const k = w && w.sessionContext && w.sessionContext.session &&"
                           " w.sessionContext.session.kernel; return k && k.status === 'idle'; })()",
                           timeout=120_000)
    t0 = time.perf_counter()
    page.evaluate("window.jupyterapp.commands.execute('notebook:run-cell-and-select-next')")
    page.wait_for_function(f"!!({WIDGET} && {WIDGET}.ready && {WIDGET}.idle())", timeout=120_000)
    first = time.perf_counter() - t0
    print(f"cell run to the widget's first frame: {first:.1f} s")

    def shot() -> np.ndarray:
        page.wait_for_function(f"{WIDGET}.idle()", timeout=30_000)
        page.evaluate("new Promise(r => requestAnimationFrame(() => requestAnimationFrame(r)))")
        data = page.evaluate(f"{WIDGET}.snapshot()")
        return imagecodecs.png_decode(base64.b64decode(data.split(",", 1)[1]))[..., :3].astype(np.float64)

    doc = "document.querySelector('iframe[title=\"allfreq viewer\"]').contentDocument"
    page.evaluate(f"{doc}.getElementById('background').click()")  # the object alone, as render draws it
    before = shot()
    seen = len(kernel_frames)
    page.evaluate(f"(() => {{ const s = {doc}.getElementById('yaw'); s.value = 45;"
                  " s.dispatchEvent(new Event('input')); })()")
    after_slider = shot()
    time.sleep(1.0)  # the widget's update and the kernel's answer to it
    sent = _kernel_messages(kernel_frames[seen:])
    print("kernel messages after the slider's light change:", sent)
    assert np.abs(after_slider - before).mean() > 0.2
    assert {kind for _, kind, _ in sent} <= {"status", "comm_msg:echo_update"}, sent
    assert sum(b for _, _, b in sent) < KERNEL_BYTES_PER_LIGHT_CHANGE

    page.evaluate("window.jupyterapp.commands.execute('notebook:run-cell-and-select-next')")  # w.yaw = 60
    page.wait_for_function(f"{WIDGET}.state.yaw === 60", timeout=30_000)
    after_python = shot()
    assert np.abs(after_python - after_slider).mean() > 0.2
    page.evaluate("window.jupyterapp.commands.execute('notebook:run-cell-and-select-next')")
    page.wait_for_function("[...document.querySelectorAll('.jp-OutputArea-output')]"
                           ".some(e => e.textContent.includes('STATE'))", timeout=30_000)
    text = next(t for t in page.eval_on_selector_all(".jp-OutputArea-output", "els => els.map(e => e.textContent)")
                if "STATE" in t)
    assert text.split()[1] == "60.0" and "ready" in text, text

    # the picture at yaw 60 against render --spp 1 at the widget's camera and canvas
    cam = page.evaluate(f"{WIDGET}.camera()")
    h, w = after_python.shape[:2]
    viewer = Viewer(prt, ["builtin:studio", "builtin:sky"])
    try:
        light = relight.Lighting(viewer.environments[0][1], 200, light_rotation(60.0, 0.0))
        camera = render.Camera.look_at(cam["origin"], cam["target"], (0, 1, 0), cam["fov"], (w, h))
        from allfreq.images import tonemap

        want = tonemap(render.render_prt(viewer.scene, camera, viewer.scene.relight(light), light, spp=1,
                                         background=False)).astype(np.float64)
        hits = viewer.scene.backend.intersect(np.broadcast_to(camera.origin, (w * h, 3)),
                                              camera.rays().reshape(-1, 3))
    finally:
        viewer.close()
    tri = hits.tri.reshape(h, w)
    interior = tri >= 0
    for dy, dx in ((0, 1), (0, -1), (1, 0), (-1, 0)):
        interior &= np.roll(tri, (dy, dx), axis=(0, 1)) >= 0
    diff = np.abs(after_python - want).max(axis=-1)[interior]
    print(f"widget vs render: mean {diff.mean():.3f}, p99 {np.percentile(diff, 99):.2f} levels "
          f"over {interior.sum()} pixels")
    assert interior.sum() > 2000
    assert diff.mean() < SCREENSHOT_MEAN_LEVELS and np.percentile(diff, 99) < SCREENSHOT_P99_LEVELS


@pytest.fixture
def browser_page():
    """A Chromium page (1000 × 800) and the frames it receives on the kernel's websocket."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        page = b.new_page(viewport={"width": 1000, "height": 800}, device_scale_factor=1)
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        frames: list = []

        def websocket(ws):
            if "/api/kernels/" in ws.url:
                ws.on("framereceived", lambda f: frames.append(f))

        page.on("websocket", websocket)
        yield page, frames
        b.close()
        assert not errors, errors
