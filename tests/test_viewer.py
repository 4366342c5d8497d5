"""The viewer: protocol validation, the server over real sockets, and the page in headless Chromium.

The server tests talk to a real uvicorn server with the ``websockets`` client. The browser tests drive Debian's
``chromium`` through Playwright with SwiftShader's software WebGL2; ``make test`` installs chromium when it is
missing. Without it they are skipped, except under CI (``CI=true``), where a missing browser is a failure.
"""

from __future__ import annotations

import base64
import json
import os
import shutil
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from allfreq import compress, relight, render
from allfreq.precompute import Settings, precompute
from allfreq.viewer import Viewer, light_rotation, protocol, start_background
from allfreq.viewer.protocol import Limits, ProtocolError, parse_message

#: float16 keeps 11 significant bits: a value is within 2^-11 (relative) of what was sent; the payload is scaled
#: so that the largest magnitude sits in [2^14, 2^15], so every value is also within 2^-11 · max of its truth.
HALF_RTOL = 2.0**-11
LIMITS = Limits(environments=3, max_k=4, max_terms=6144)
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]


# --------------------------------------------------------------------------------------------- protocol
def test_light_message_defaults_are_filled():
    msg = parse_message('{"type": "light", "seq": 3}', LIMITS)
    assert msg == {"type": "light", "seq": 3, "env": 0, "yaw": 0.0, "pitch": 0.0, "terms": 200, "k": 4,
                   "inset": False, "side": "server", "clusters": False}


@pytest.mark.parametrize("text, words", [
    ('{"type": "paint", "seq": 1}', "unknown message type"),
    ('{"type": "light", "seq": 1, "colour": 3}', "unknown field"),
    ('{"type": "light", "seq": 1, "yaw": 400}', "out of range"),
    ('{"type": "light", "seq": 1, "clusters": 1}', "true or false"),
    ('{"type": "light", "seq": 1, "pitch": -91}', "out of range"),
    ('{"type": "light", "seq": 1, "yaw": NaN}', "out of range"),
    ('{"type": "light", "seq": 1, "terms": 0}', "out of range"),
    ('{"type": "light", "seq": 1, "terms": 7000}', "out of range"),
    ('{"type": "light", "seq": 1, "k": 5}', "out of range"),
    ('{"type": "light", "seq": 1, "k": true}', "must be an integer"),
    ('{"type": "light", "seq": 1, "env": 3}', "out of range"),
    ('{"type": "light", "seq": -1}', "out of range"),
    ('{"type": "light", "seq": 1, "inset": 1}', "true or false"),
    ('{"type": "light", "seq": 1, "yaw": "10"}', "must be a number"),
    ('[1, 2]', "JSON object"),
    ('{"type": "light"', "not valid JSON"),
    ('{"type": "reference", "seq": 1}', "needs the field"),
    ('{"type": "reference", "seq": 1, "width": 64, "height": 48, "camera": {"origin": [0, 0, 1], "target": '
     '[0, 0, 0], "up": [0, 1, 0]}}', "camera lacks fov"),
    ('{"type": "reference", "seq": 1, "width": 64, "height": 48, "camera": {"origin": [0, 0, 1], "target": '
     '[0, 0, 1], "up": [0, 1, 0], "fov": 40}}', "must differ"),
    ('{"type": "reference", "seq": 1, "width": 4000, "height": 48, "camera": {"origin": [0, 0, 1], "target": '
     '[0, 0, 0], "up": [0, 1, 0], "fov": 40}}', "out of range"),
    ('{"type": "reference", "seq": 1, "width": 64, "height": 48, "cube": 24, "camera": {"origin": [0, 0, 1], '
     '"target": [0, 0, 0], "up": [0, 1, 0], "fov": 40}}', "power of two"),
])
def test_bad_messages_are_rejected_with_a_reason(text, words):
    with pytest.raises(ProtocolError, match=words):
        parse_message(text, LIMITS)


def test_oversized_and_binary_messages_are_rejected():
    with pytest.raises(ProtocolError, match="over the limit"):
        parse_message(json.dumps({"type": "light", "seq": 1, "pad": "x" * 5000}), LIMITS)
    with pytest.raises(ProtocolError, match="binary"):
        parse_message(None, LIMITS)


def test_frames_round_trip_hdr_values_through_float16():
    """A frame carries values far above float16's maximum (65504) through its power-of-two scale."""
    rng = np.random.default_rng(1)
    a = (rng.random((50, 4, 3)) * 1e6).astype(np.float32)
    b = (rng.random((20, 1, 3)) * 1e-3).astype(np.float32)
    r = light_rotation(30, 10)
    frame = protocol.pack_frame(protocol.KIND_TRANSFER, 7, [a, b], 2, 4, terms=200, rotation=r)
    head = protocol.unpack_header(frame)
    assert (head["kind"], head["seq"], head["a"], head["b"], head["terms"]) == (1, 7, 2, 4, 200)
    np.testing.assert_allclose(head["rotation"], r, atol=1e-7)
    got = head["payload"]
    np.testing.assert_allclose(got[: a.size], a.reshape(-1), rtol=HALF_RTOL)
    np.testing.assert_allclose(got[a.size:], b.reshape(-1), atol=HALF_RTOL * a.max())
    assert len(frame) == protocol.HEADER.size + 2 * (a.size + b.size)


def test_non_finite_values_never_reach_the_page():
    scale, (h,) = protocol.half_payload([np.array([np.nan, np.inf, -np.inf, 1.0], dtype=np.float32)])
    got = h.astype(np.float32) * scale
    assert np.isfinite(got).all() and got[0] == 0 and got[1] > 6e4 and got[2] < -6e4


def test_light_rotation_composes_yaw_then_pitch():
    """The viewer's (yaw, pitch) is the CLI's ``--rotate-light y:YAW --rotate-light x:PITCH``."""
    np.testing.assert_allclose(light_rotation(30, 10), relight.rotation("y:30", "x:10"), atol=1e-12)


#: Vertex clustering moves the surface by at most a grid cell, so the coarse mesh's area stays close to the
#: mesh's: within 10% for a 6,000-vertex sphere and a flat floor (measured: 0.3% and 0%; the knot 1.1%).
COARSE_AREA_RTOL = 0.10


@pytest.mark.parametrize("spec", ["builtin:sphere?vertices=6000", "builtin:ground?vertices=6400&size=5", "refined"])
def test_coarse_mesh_reuses_vertices_and_keeps_the_surface(spec):
    from allfreq import refine
    from allfreq.mesh import load_mesh
    from allfreq.viewer.server import COARSE_FRACTION, coarse_faces

    if spec == "refined":  # a 2-triangle floor as --refine auto leaves it: red-refined, uneven triangles
        m = load_mesh("builtin:ground?vertices=4&size=5")
        m = refine.presplit(m, 7.0, 6000)
        edges, face_edges = refine.unique_edges(m.faces)
        near = np.linalg.norm(0.5 * (m.vertices[edges[:, 0]] + m.vertices[edges[:, 1]]), axis=1) < 1.0
        m = refine.split_edges(m, edges, face_edges, near)
    else:
        m = load_mesh(spec)
    v, f = np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces)
    c = coarse_faces(v, f)

    def area(tris):
        e1, e2 = v[tris[:, 1]] - v[tris[:, 0]], v[tris[:, 2]] - v[tris[:, 0]]
        return 0.5 * np.linalg.norm(np.cross(e1, e2), axis=1).sum()

    assert c.min() >= 0 and c.max() < v.shape[0]  # the page's vertex buffers serve both index buffers
    assert ((c[:, 0] != c[:, 1]) & (c[:, 1] != c[:, 2]) & (c[:, 0] != c[:, 2])).all()
    assert np.unique(np.sort(c, axis=1), axis=0).shape[0] == c.shape[0]  # no duplicate triangle
    used = np.unique(c).size
    assert COARSE_FRACTION * 0.5 < used / v.shape[0] < COARSE_FRACTION * 2.0
    assert c.shape[0] < 0.4 * f.shape[0]
    assert abs(area(c) / area(f) - 1.0) < COARSE_AREA_RTOL


# --------------------------------------------------------------------------------------------- server
@pytest.fixture(scope="module")
def prt_path(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("viewer")
    out = tmp / "scene.prt"
    # refined within 6,000 vertices: the page draws the refined mesh (test_http_serves_the_page_and_nothing_else),
    # and it is held to render on the same file whatever the density (the default budget made the 3,900
    # vertices 24,000: a 10 s precompute, and every page slower in SwiftShader). `split`: the demo's α = 0.1 knot
    # would take the default lobe window, whose 16-sample estimate the exact screenshot comparisons cannot hold
    # (the window has its own tests, test_the_page_shades_the_lobe_window_as_render_does)
    precompute("builtin:demo?vertices=3000&floor=900", out,
               Settings(cube=16, terms=4, keep=64, max_vertices=6000, glossy="split"), quiet=True)
    return out


@pytest.fixture(scope="module")
def server(prt_path):
    viewer = Viewer(prt_path)
    url, stop = start_background(viewer)
    yield viewer, url
    stop()
    viewer.close()


def _ws(url: str, **kw):
    from websockets.sync.client import connect

    return connect(url.replace("http://", "ws://") + "ws", max_size=None, open_timeout=10, **kw)


def _recv_until(conn, pred, timeout=30.0):
    """Messages until ``pred(msg)`` holds; returns (that message, the others)."""
    others = []
    deadline = time.monotonic() + timeout
    while True:
        m = conn.recv(timeout=max(0.1, deadline - time.monotonic()))
        if pred(m):
            return m, others
        others.append(m)


def _is_frame(kind, seq=None):
    def pred(m):
        if not isinstance(m, bytes):
            return False
        h = protocol.unpack_header(m)
        return h["kind"] == kind and (seq is None or h["seq"] == seq)
    return pred


def _transfer_matches_api(viewer: Viewer, frame: bytes, yaw: float, pitch: float, terms: int, k: int) -> None:
    head = protocol.unpack_header(frame)
    light = relight.Lighting(viewer.environments[0][1], terms, light_rotation(yaw, pitch))
    want = viewer.scene.relight(light, terms=k)
    # t of every object; the sharp lights (split glossy mode) follow as float32, their visibility is the page's
    flat = np.concatenate([t.reshape(-1) for t in want.t])
    assert head["payload"].shape == flat.shape
    np.testing.assert_allclose(head["payload"], flat, atol=HALF_RTOL * np.abs(flat).max(), rtol=HALF_RTOL)
    np.testing.assert_allclose(head["rotation"], light_rotation(yaw, pitch), atol=1e-6)
    assert head["lights"] == want.sharp_count
    if want.sharp_count:  # float32, exact
        np.testing.assert_array_equal(head["light_data"][0], want.light_dirs.astype(np.float32))
        np.testing.assert_array_equal(head["light_data"][1], want.light_power.astype(np.float32))


def test_a_light_request_streams_the_relit_transfer(server):
    """The float16 t the page receives is :meth:`PRTScene.relight` of the same light, to float16 precision."""
    viewer, url = server
    with _ws(url) as c:
        c.send(json.dumps({"type": "light", "seq": 1, "yaw": 40.0, "pitch": -15.0, "terms": 150, "k": 2,
                           "inset": True}))
        frame, _ = _recv_until(c, _is_frame(protocol.KIND_TRANSFER, 1))
        _transfer_matches_api(viewer, frame, 40.0, -15.0, 150, 2)
        head = protocol.unpack_header(frame)
        assert head["b"] == 2 and head["terms"] == 150 and head["server_ms"] >= head["kernel_ms"] > 0
        inset, _ = _recv_until(c, _is_frame(protocol.KIND_INSET, 1))
        h = protocol.unpack_header(inset)
        assert (h["b"], h["a"]) == (3 * viewer.n, 4 * viewer.n)  # the hcross of the M-term cube
        light = relight.Lighting(viewer.environments[0][1], 150, light_rotation(40.0, -15.0))
        from allfreq import cubemap

        want = cubemap.cube_to_cross(light.sparse(viewer.n).to_cube(), "hcross").reshape(-1)
        np.testing.assert_allclose(h["payload"], want, atol=HALF_RTOL * np.abs(want).max(), rtol=HALF_RTOL)


def test_bad_messages_get_an_error_and_the_connection_stays_open(server):
    viewer, url = server
    bad = ['{"type": "light", "seq": 5, "yaw": 1e9}', '{"type": "light", "seq": 6, "what": 1}', "not json",
           json.dumps({"type": "light", "seq": 7, "pad": "x" * 10_000}), b"\x00\x01binary"]
    with _ws(url) as c:
        for text in bad:
            c.send(text)
            reply = json.loads(c.recv(timeout=10))
            assert reply["type"] == "error" and reply["message"]
        c.send(json.dumps({"type": "light", "seq": 8}))
        frame, others = _recv_until(c, _is_frame(protocol.KIND_TRANSFER, 8))
        assert not others
    assert json.loads(json.dumps(reply))  # the last error was JSON text too


def test_latest_request_wins(server):
    """A burst of light requests is answered by fewer frames; the last one always is, and none is lost silently:
    frames received + requests reported dropped = requests sent."""
    viewer, url = server
    sent = 25
    with _ws(url) as c:
        for i in range(1, sent + 1):
            c.send(json.dumps({"type": "light", "seq": i, "yaw": float(i)}))
        frames = []
        while True:
            m = c.recv(timeout=30)
            h = protocol.unpack_header(m)
            frames.append(h)
            if h["seq"] == sent:
                break
    seqs = [h["seq"] for h in frames]
    assert seqs == sorted(seqs)
    assert len(frames) + sum(h["dropped"] for h in frames) == sent
    assert len(frames) < sent


def test_two_clients_at_once(server):
    """Two connections relight different lights concurrently; each gets its own, correct answer."""
    viewer, url = server
    results: dict[int, bytes] = {}
    errors = []

    def client(i: int) -> None:
        try:
            with _ws(url) as c:
                for j in range(3):
                    c.send(json.dumps({"type": "light", "seq": j + 1, "yaw": 60.0 * i + j, "pitch": 5.0 * i}))
                    results[i * 10 + j], _ = _recv_until(c, _is_frame(protocol.KIND_TRANSFER, j + 1))
        except Exception as exc:  # reported below, in the test's thread
            errors.append(exc)

    threads = [threading.Thread(target=client, args=(i,)) for i in (1, 2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert not errors and len(results) == 6
    for key, frame in results.items():
        i, j = divmod(key, 10)
        _transfer_matches_api(viewer, frame, 60.0 * i + j, 5.0 * i, 200, 4)


def test_reference_request_reports_progress_and_matches_reference(server):
    viewer, url = server
    cam = {"origin": [0.0, 2.0, 4.5], "target": [0.0, 0.6, 0.0], "up": [0.0, 1.0, 0.0], "fov": 40.0}
    with _ws(url) as c:
        c.send(json.dumps({"type": "reference", "seq": 3, "yaw": 20.0, "camera": cam, "width": 40, "height": 30,
                           "cube": 8}))
        frame, others = _recv_until(c, _is_frame(protocol.KIND_REFERENCE, 3), timeout=120)
    progress = [json.loads(m) for m in others if isinstance(m, str)]
    assert progress and all(p["type"] == "progress" for p in progress)
    assert progress[-1]["done"] == progress[-1]["total"] > 0
    h = protocol.unpack_header(frame)
    camera = render.Camera.look_at(cam["origin"], cam["target"], cam["up"], 40.0, (40, 30))
    light = relight.Lighting(viewer.environments[0][1], 200, light_rotation(20.0, 0.0))
    want = render.reference(viewer.scene, camera, light, cube=8, per_pixel=True, light_rays=0, spp=1,
                            quiet=True).reshape(-1)
    np.testing.assert_allclose(h["payload"], want, atol=HALF_RTOL * want.max(), rtol=HALF_RTOL)


def test_a_new_reference_cancels_the_running_one(server):
    viewer, url = server
    cam = {"origin": [0.0, 2.0, 4.5], "target": [0.0, 0.6, 0.0], "up": [0.0, 1.0, 0.0], "fov": 40.0}
    with _ws(url) as c:
        c.send(json.dumps({"type": "reference", "seq": 1, "camera": cam, "width": 200, "height": 150, "cube": 16}))
        _recv_until(c, lambda m: isinstance(m, str) and json.loads(m)["type"] == "progress")
        c.send(json.dumps({"type": "cancel", "seq": 2}))
        m, _ = _recv_until(c, lambda m: isinstance(m, str) and json.loads(m)["type"] == "cancelled")
        assert json.loads(m)["seq"] == 1


def test_the_page_modules_are_all_served():
    """The page is ES modules with no build step: every file a module imports is one the server serves, and
    every served module is imported by the page (none left over)."""
    import re
    from importlib import resources

    from allfreq.viewer.server import STATIC_FILES

    static = resources.files("allfreq.viewer") / "static"
    assert 'type="module" src="/static/viewer.js"' in (static / "index.html").read_text()
    imported = {"viewer.js"}
    for name in [n for n in STATIC_FILES if n.endswith(".js")]:
        for dep in re.findall(r'from "\./([\w.]+\.js)"', (static / name).read_text()):
            assert dep in STATIC_FILES, f"{name} imports {dep}, which is not served"
            imported.add(dep)
    assert imported == {n for n in STATIC_FILES if n.endswith(".js")}


def test_http_serves_the_page_and_nothing_else(server):
    viewer, url = server

    def get(path):
        with urllib.request.urlopen(url.rstrip("/") + path, timeout=10) as r:
            return r.status, r.read()

    assert b"viewer.js" in get("/")[1]
    for name in ("viewer.js", "shaders.js", "gl.js", "protocol.js", "camera.js", "controls.js"):
        assert b"export" in get(f"/static/{name}")[1] or name == "viewer.js"
    info = json.loads(get("/api/scene")[1])
    assert [o["name"] for o in info["objects"]] == ["knot", "floor"]
    nv = sum(o["vertices"] for o in info["objects"])
    nf = sum(o["faces"] for o in info["objects"])
    nc = sum(o["coarse_faces"] for o in info["objects"])
    assert len(get("/api/geometry")[1]) == 36 * nv + 12 * (nf + nc)
    # the fixture's 900-vertex floor is coarse: the page draws (and coarsens for drags) the refined mesh
    floor = viewer.scene.objects[1].meta
    assert floor["input_vertices"] < floor["vertex_count"] and nv == viewer.scene.prt.vertices.shape[0]
    env = get("/api/env/0")[1]
    assert env[:4] == b"AFC1" and len(env) == 16 + 6 * 256 * 256 * 8
    for path in ("/static/../server.py", "/static/index.html.bak", "/api/env/99", "/scene.prt", "/etc/passwd"):
        with pytest.raises(urllib.error.HTTPError) as exc:
            get(path)
        assert exc.value.code == 404


def test_websocket_from_another_origin_is_refused(server):
    from websockets.exceptions import InvalidStatus

    viewer, url = server
    with pytest.raises(InvalidStatus):
        with _ws(url, origin="http://example.invalid"):
            pass


def test_environment_files_are_offered_first_and_checked(prt_path, tmp_path, capsys):
    """``--env`` files come before the built-ins; a missing or corrupt one stops ``allfreq view`` with one line."""
    from allfreq.cli import main
    from allfreq.images import write_image

    exr = tmp_path / "ramp.exr"
    write_image(exr, np.linspace(0.1, 2.0, 64 * 32 * 3, dtype=np.float32).reshape(32, 64, 3))
    viewer = Viewer(prt_path, [str(exr)])
    names = viewer.scene_info()["environments"]
    assert names[0] == str(exr) and names[1:] == ["builtin:studio", "builtin:sky", "builtin:uniform", "builtin:point"]
    # the page's background cube shows what render's missed rays see (the map's bilinear radiance): at the
    # texel centres, within float16 and the 2 × 2 supersampling of a smooth ramp (a 1/512-of-a-face step)
    data = viewer.background(0)
    scale = np.frombuffer(data[8:12], dtype="<f4")[0]
    cube = np.frombuffer(data[16:], dtype="<f2").astype(np.float32).reshape(6, 256, 256, 4)[..., :3] * scale
    from allfreq import cubemap

    env = viewer.environments[0][1]
    want = env.radiance(cubemap.texel_directions(256))
    assert np.abs(cube - want).max() < 0.01 * float(want.max())
    # and it keeps the map's power (to the cube's quadrature, 1%)
    w = cubemap.texel_solid_angles(256)[..., None]
    np.testing.assert_allclose((cube * w).sum(axis=(0, 1, 2)), env.power(), rtol=0.01)
    viewer.close()
    bad = tmp_path / "bad.exr"
    bad.write_bytes(b"not an exr at all")
    assert main(["view", str(prt_path), "--env", str(bad), "--port", "0"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "bad.exr" in err


def test_cli_view_rejects_bad_input(tmp_path, capsys):
    from allfreq.cli import main

    assert main(["view", str(tmp_path / "missing.prt")]) == 2
    assert "missing.prt" in capsys.readouterr().err
    assert main(["view", str(tmp_path / "missing.prt"), "--port", "70000"]) == 2
    assert "--port" in capsys.readouterr().err


# --------------------------------------------------------------------------------------------- browser
@pytest.fixture(scope="module")
def browser():
    if CHROMIUM is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is missing: `make test` installs it with apt-get")
        pytest.skip("chromium is not installed (make test installs it)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield b
        b.close()


def _open(browser, url, size=(320, 240)):
    page = browser.new_page(viewport={"width": size[0], "height": size[1]}, device_scale_factor=1)
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(url)
    page.wait_for_function("window.allfreq && window.allfreq.ready", timeout=60_000)
    assert not errors
    return page


def _settle(page):
    """Wait until the newest request has been answered and drawn."""
    page.wait_for_function("window.allfreq.idle()", timeout=30_000)
    page.evaluate("new Promise(r => requestAnimationFrame(() => requestAnimationFrame(r)))")


def _snapshot(page, expression: str = "window.allfreq.snapshot()") -> np.ndarray:
    """The page's picture: the PNG data URL ``expression`` evaluates to, as (H, W, 3) uint8."""
    import imagecodecs

    data = base64.b64decode(page.evaluate(expression).split(",", 1)[1])
    return imagecodecs.png_decode(data)[..., :3]


#: Screenshot against `allfreq render`, sRGB 8-bit levels, over object pixels at least one pixel from any edge
#: (rasterisation and ray casting disagree on the silhouette pixels themselves). The shading model is the same;
#: what differs is float16 t (2^-11), float32 GPU arithmetic and GLSL's atan against a polynomial (2e-8), all
#: far below one level: a mean of 0.5 level and a 99th percentile of 2 allow for the 8-bit rounding of both
#: images (measured: mean 0.08, 99th percentile 1).
SCREENSHOT_MEAN_LEVELS = 0.5
SCREENSHOT_P99_LEVELS = 2.0


@pytest.mark.parametrize("side", ["server", "page", "page-dense"])
def test_page_draws_and_matches_render(browser, server, tmp_path, side):
    """The page's picture against ``render --spp 1`` at the same light, with the light side on the server (it
    streams ``t``) and in the page (its own lights, envlight.js, and its GPU's gather pass, gpulight.js), at M =
    200 and with the dense light (every coefficient of the cube, on both sides)."""
    viewer, url = server
    page = _open(browser, url + f"?side={side.split('-')[0]}")
    assert page.evaluate("window.allfreq.state.side") == side.split("-")[0]
    terms = 6 * viewer.n**2 if side.endswith("dense") else 200
    page.evaluate(f"window.allfreq.state.terms = {terms}")
    origin, target = [0.4, 2.2, 4.2], [0.0, 0.6, 0.0]
    page.evaluate(f"window.allfreq.setCamera({origin}, {target}, 40)")
    page.evaluate("window.allfreq.setLight(30, 10)")
    page.locator("#collapse").click()  # small windows open with the controls folded away
    page.locator("#background").uncheck()
    _settle(page)
    shot = _snapshot(page).astype(np.float64)
    sent = page.evaluate("window.allfreq.stats.bytes")
    page.close()
    assert shot.shape == (240, 320, 3)

    light = relight.Lighting(viewer.environments[0][1], terms, light_rotation(30, 10))
    cam = render.Camera.look_at(origin, target, (0, 1, 0), 40.0, (320, 240))
    t = viewer.scene.relight(light)
    # the page's side sends nothing; the server's every vertex's t (float16), the header and the sharp lights
    assert sent == (0 if side.startswith("page") else sum(x.size for x in t.t) * 2 + 80 + 24 * t.sharp_count)
    from allfreq.images import tonemap

    # one sample per pixel, as the page draws (no multisampling)
    frame = render.render_prt(viewer.scene, cam, t, light, spp=1, background=False)
    want = tonemap(frame).astype(np.float64)
    hits = viewer.scene.backend.intersect(np.broadcast_to(cam.origin, (320 * 240, 3)), cam.rays().reshape(-1, 3))
    tri = hits.tri.reshape(240, 320)
    interior, exterior = tri >= 0, tri < 0
    for dy, dx in ((0, 1), (0, -1), (1, 0), (-1, 0)):  # away from silhouettes
        interior &= np.roll(tri, (dy, dx), axis=(0, 1)) >= 0
        exterior &= np.roll(tri, (dy, dx), axis=(0, 1)) < 0
    assert interior.sum() > 0.2 * interior.size
    diff = np.abs(shot - want).max(axis=-1)[interior]
    print(f"screenshot vs render: mean {diff.mean():.3f}, p99 {np.percentile(diff, 99):.2f}, max {diff.max():.0f} "
          f"levels over {interior.sum()} pixels")
    assert diff.mean() < SCREENSHOT_MEAN_LEVELS, diff.mean()
    assert np.percentile(diff, 99) < SCREENSHOT_P99_LEVELS, np.percentile(diff, 99)
    assert exterior.sum() > 0.05 * exterior.size
    assert (shot[exterior] == 0).all()  # background off: black where the rays miss


#: The view of the bench's textured sphere in the page tests: (origin, target), 40° across.
SPHERE_VIEW = ([0.0, 1.2, 2.4], [0.0, 0.75, 0.0])


def _sphere_page(browser, url):
    """The page at ``url`` framing the bench's textured sphere (panel collapsed, no background), settled."""
    page = _open(browser, url)
    origin, target = SPHERE_VIEW
    page.evaluate(f"window.allfreq.setCamera({origin}, {target}, 40)")
    page.locator("#collapse").click()
    page.locator("#background").uncheck()
    _settle(page)
    return page


def _sphere_render(viewer):
    """``render --spp 1`` of :func:`_sphere_page`'s view and light: ``(render, camera, light)``, tone-mapped
    float64 ``(240, 320, 3)``."""
    from allfreq.images import tonemap

    light = relight.Lighting(viewer.environments[0][1], 200, light_rotation(0, 0))
    cam = render.Camera.look_at(*SPHERE_VIEW, (0, 1, 0), 40.0, (320, 240))
    want = tonemap(render.render_prt(viewer.scene, cam, viewer.scene.relight(light), light, spp=1,
                                     background=False)).astype(np.float64)
    return want, cam, light


def _sphere_shot_and_render(browser, url, viewer):
    """:func:`_sphere_page`'s screenshot and :func:`_sphere_render`: ``(screenshot, render, camera, light)``."""
    page = _sphere_page(browser, url)
    shot = _snapshot(page).astype(np.float64)
    page.close()
    return (shot, *_sphere_render(viewer))


#: The sphere's BSDF in the textured page test: Mitsuba's diffuse, and a rough plastic whose texture gives the
#: colour of its diffuse part only (colour parts: the page sums the parts' tables and view maps per pixel).
PAGE_TEXTURED_BSDFS = {
    "diffuse": None,
    "roughplastic": lambda body: {"type": "roughplastic", "distribution": "ggx", "alpha": 0.3, "nonlinear": True,
                                  "diffuse_reflectance": body},
    # a near-mirror: the window's samples sum the parts' tables too (its noise: the lobe test's tolerances)
    "roughplastic-mirror": lambda body: {"type": "roughplastic", "distribution": "ggx", "alpha": 0.12,
                                         "diffuse_reflectance": body},
    # a blend with a weight texture (the page reads its luminance) under the sky and a directional sun
    "blend-sun": lambda body: {"type": "blendbsdf", "weight": {"type": "bitmap", "filename": "stripes.png"},
                               "bsdf_0": {"type": "roughconductor", "distribution": "ggx", "alpha": 0.3},
                               "bsdf_1": {"type": "roughplastic", "distribution": "ggx", "alpha": 0.3,
                                          "diffuse_reflectance": body}},
    # a cut-out: the page discards the holes, render's rays pass them (both show the floor behind)
    "mask": lambda body: {"type": "mask", "opacity": {"type": "bitmap", "filename": "stripes.png"},
                          "nested": {"type": "diffuse", "reflectance": body}},
    # normal and bump maps (allfreq.normalmap, Mitsuba's convention): the perturbed frame from the pixel's
    # derivatives, the tail's irradiance ratio from the light's moments; one cut out as well, under the sun
    "normalmap-mask": lambda body: {"type": "mask", "opacity": {"type": "bitmap", "filename": "stripes.png"},
                                    "nested": {"type": "normalmap",
                                               "normalmap": {"type": "bitmap", "filename": "bumps.png", "raw": True},
                                               "bsdf": {"type": "diffuse", "reflectance": body}}},
    "normalmap-plastic": lambda body: {"type": "normalmap",
                                       "normalmap": {"type": "bitmap", "filename": "bumps.png", "raw": True},
                                       "bsdf": {"type": "roughplastic", "distribution": "ggx", "alpha": 0.3,
                                                "diffuse_reflectance": body}},
    "bumpmap": lambda body: {"type": "bumpmap", "scale": 0.15,
                             "height": {"type": "bitmap", "filename": "height.png", "raw": True},
                             "bsdf": {"type": "diffuse", "reflectance": body}},
    # Mitsuba's textured alpha on a gold conductor: the page evaluates the conductor at each pixel's alpha for the
    # sharp lights (shaders.js brdfConductor), the tail blends its roughness levels
    "alpha-conductor": lambda body: {"type": "roughconductor", "distribution": "ggx", "material": "Au",
                                     "alpha": {"type": "bitmap", "filename": "alpha.png", "raw": True}},
}
#: The normal and bump maps of the textured page test change the picture by more than this (sRGB levels, mean
#: over the sphere; measured 17 to 25): the screenshot's agreement is not the unperturbed frame's.
RELIEF_LEVELS = 3.0
#: The sun of the blend case (a Mitsuba ``directional`` emitter beside the sky map).
PAGE_SUN = {"env": {"type": "envmap", "filename": "sky.exr", "scale": 0.5},
            "sun": {"type": "directional", "direction": [-0.5, -0.8, -0.4],
                    "irradiance": {"type": "rgb", "value": [2.0, 1.9, 1.7]}}}


@pytest.mark.parametrize("bsdf", list(PAGE_TEXTURED_BSDFS))
@pytest.mark.parametrize("tail", ["split", "ratio"])
def test_the_page_draws_textures_as_render_does(browser, tmp_path_factory, bsdf, tail):
    """A textured sphere on a checkerboard floor (the bench's textured scene): the page's texture lookups (the
    texture uploaded once, sRGB-decoded and filtered by the GPU) against ``render --spp 1``, to the tolerance of
    the untextured screenshot, with vertex colours on the body as well. The body's texture is magnified here
    (64 × 64 over the sphere), so both sides read level 0 of the pyramid. The rough plastic takes its colour parts
    (its highlight white on the dark spots) with either tail of the transport."""
    from allfreq.bench import textured
    from allfreq.formats import load_scene
    from allfreq.images import tonemap, write_png_u8
    from allfreq.normalmap import normal_map_from_height

    if bsdf in ("diffuse", "mask", "blend-sun", "normalmap-mask", "bumpmap", "alpha-conductor") and tail == "ratio":
        pytest.skip("no tail to choose (a diffuse texture scales the whole BRDF; a blend's weight needs the split)")
    tmp = tmp_path_factory.mktemp("textured_view")
    x = np.arange(64)
    write_png_u8(tmp / "stripes.png", np.repeat(np.tile(np.where((x // 8) % 2 == 0, 255, 0).astype(np.uint8),
                                                        (32, 1))[..., None], 3, axis=2))
    write_png_u8(tmp / "bumps.png", normal_map_from_height(textured.bumps_height(64, 4), 0.06))
    write_png_u8(tmp / "height.png", np.repeat(np.round(255 * textured.bumps_height(64, 4)).astype(np.uint8)[..., None],
                                               3, axis=2))
    write_png_u8(tmp / "alpha.png", np.repeat(np.tile(np.round(255 * (0.2 + 0.4 * (x // 16) / 3)).astype(np.uint8),
                                                      (32, 1))[..., None], 3, axis=2))
    xml = textured.write_scene(tmp, (64, 48), 4, rings=16, texture_size=64, bsdf=PAGE_TEXTURED_BSDFS[bsdf],
                               emitters=PAGE_SUN if bsdf in ("blend-sun", "normalmap-mask") else None)
    out = tmp / "t.prt"
    sc = load_scene(xml)
    body = sc.objects[0].mesh  # vertex colours on the body too (glTF COLOR_0): the page's per-vertex factor
    body.colors = 0.75 + 0.25 * np.stack([np.sign(body.vertices[:, 0]), np.cos(3 * body.vertices[:, 1]),
                                          -np.sign(body.vertices[:, 0])], axis=1)
    precompute(sc, out, Settings(cube=16, terms=4, keep=64, refine="off", textured_tail=tail,
                                 brdf_resolution=16), quiet=True)
    viewer = Viewer(out)
    assert (viewer.scene.objects[0].parts is not None) == (bsdf not in ("diffuse", "mask", "normalmap-mask",
                                                                        "bumpmap"))
    url, stop = start_background(viewer)
    try:
        # the relief's light moments from both light sides: the page's own (envlight.js) and the server's frames
        shot, want, cam, light = _sphere_shot_and_render(
            browser, url + {"normalmap-mask": "?side=page", "normalmap-plastic": "?side=server"}.get(bsdf, ""), viewer)
        hits = viewer.scene.backend.intersect(np.broadcast_to(cam.origin, (320 * 240, 3)), cam.rays().reshape(-1, 3))
        tri = hits.tri.reshape(240, 320)
        sphere = (tri >= 0) & (tri < viewer.scene.objects[0].meta["face_range"][1])
        if bsdf.endswith("mask"):  # the holes too: the floor seen through them (the page discards, render's pass)
            solid = viewer.scene.backend.base.intersect(np.broadcast_to(cam.origin, (320 * 240, 3)),
                                                        cam.rays().reshape(-1, 3)).tri.reshape(240, 320)
            holes = (solid >= 0) & (solid < viewer.scene.objects[0].meta["face_range"][1]) & ~sphere & (tri >= 0)
            assert holes.sum() > 0.1 * sphere.sum()
            sphere |= holes
        for dy, dx in ((0, 1), (0, -1), (1, 0), (-1, 0)):
            sphere &= np.roll(sphere, (dy, dx), axis=(0, 1))
        assert sphere.sum() > 0.2 * sphere.size
        if viewer.scene.lobe_windows()[0] > 0:  # the window: two independent estimates, as the lobe test
            diff = np.abs(shot - want).mean(axis=-1)[sphere]
            bias = abs(float(shot[sphere].mean() - want[sphere].mean()))
            print(f"textured near-mirror vs render: mean {diff.mean():.2f} levels, means {bias:.2f} apart")
            assert diff.mean() < LOBE_MEAN_LEVELS and bias < LOBE_BIAS_LEVELS, (diff.mean(), bias)
        else:
            diff = np.abs(shot - want).max(axis=-1)[sphere]
            print(f"textured screenshot vs render: mean {diff.mean():.3f}, p99 {np.percentile(diff, 99):.2f} levels")
            assert diff.mean() < SCREENSHOT_MEAN_LEVELS, diff.mean()
            assert np.percentile(diff, 99) < SCREENSHOT_P99_LEVELS, np.percentile(diff, 99)
        # the texture is there: the sphere's dark spots and orange band, not one flat colour
        assert np.percentile(shot[sphere].sum(axis=1), 5) < 0.5 * np.percentile(shot[sphere].sum(axis=1), 95)
        obj = viewer.scene.objects[0]
        if obj.frame_texture is not None:  # and so is the relief: render without it differs by levels
            obj.textures = [t for t in obj.textures if t is not obj.frame_texture]
            flat = tonemap(render.render_prt(viewer.scene, cam, viewer.scene.relight(light), light, spp=1,
                                             background=False)).astype(np.float64)
            bumps = np.abs(flat - want).max(axis=-1)[sphere]
            print(f"the relief: {bumps.mean():.1f} levels on average")
            assert bumps.mean() > RELIEF_LEVELS, bumps.mean()
    finally:
        stop()
        viewer.close()


#: The anisotropic sphere's page with the isotropic stand-in table in place of its model differs from render by
#: more than this (sRGB levels, mean over the sphere; measured 8.3 on either light side): the model's agreement
#: is not the table's.
ANISO_STAND_IN_LEVELS = 3.0


@pytest.mark.parametrize("side", ["server", "page"])
def test_the_page_shades_an_anisotropic_conductor_as_render_does(browser, tmp_path_factory, side):
    """A gold sphere of anisotropic GGX (α_u 0.1 along the tangent, α_v 0.3) on the textured scene's floor under
    the sky and its sun: the page evaluates the model per pixel for the sharp lights (shaders.js ``SHARP_MODEL``
    4, allfreq.sharp.shade_sharp_anisotropic), to the untextured screenshot's tolerance of ``render --spp 1``,
    on either light side; with the model taken away (the isotropic stand-in table) it is levels off."""
    from allfreq.bench import textured
    from allfreq.formats import load_scene

    tmp = tmp_path_factory.mktemp("aniso_view_" + side)
    xml = textured.write_scene(tmp, (64, 48), 4, rings=16, texture_size=64,
                               bsdf=lambda body: {"type": "roughconductor", "distribution": "ggx", "material": "Au",
                                                  "alpha_u": 0.1, "alpha_v": 0.3})
    out = precompute(load_scene(xml), tmp / "a.prt", Settings(cube=16, terms=4, keep=64, refine="off",
                                                             brdf_resolution=16), quiet=True).path
    viewer = Viewer(out)
    info = viewer.scene_info()["objects"]
    assert info[0]["model"]["sharp_model"] == 4 and info[0]["model"]["alpha"] == [0.1, 0.3]
    assert info[1]["model"] is None  # the floor's table is exact
    url, stop = start_background(viewer)
    try:
        page = _sphere_page(browser, url + f"?side={side}")
        shot = _snapshot(page).astype(np.float64)
        # the same page reading the stand-in table (as it did before SHARP_MODEL 4)
        stand_in = _snapshot(page, "(() => { const o = window.allfreq.state.objects[0], m = o.model; o.model = null;"
                                   " const url = window.allfreq.snapshot(); o.model = m; return url; })()")
        page.close()
        want, cam, _ = _sphere_render(viewer)
        tri = viewer.scene.backend.intersect(np.broadcast_to(cam.origin, (320 * 240, 3)),
                                             cam.rays().reshape(-1, 3)).tri.reshape(240, 320)
        sphere = (tri >= 0) & (tri < viewer.scene.objects[0].meta["face_range"][1])
        for dy, dx in ((0, 1), (0, -1), (1, 0), (-1, 0)):
            sphere &= np.roll(sphere, (dy, dx), axis=(0, 1))
        assert sphere.sum() > 0.1 * sphere.size
        diff = np.abs(shot - want).max(axis=-1)[sphere]
        off = np.abs(stand_in.astype(np.float64) - want).max(axis=-1)[sphere]
        print(f"anisotropic conductor ({side}) vs render: mean {diff.mean():.3f}, p99 "
              f"{np.percentile(diff, 99):.2f} levels; the stand-in table {off.mean():.2f}")
        assert diff.mean() < SCREENSHOT_MEAN_LEVELS, diff.mean()
        assert np.percentile(diff, 99) < SCREENSHOT_P99_LEVELS, np.percentile(diff, 99)
        assert off.mean() > ANISO_STAND_IN_LEVELS, off.mean()
    finally:
        stop()
        viewer.close()


def test_rotating_the_light_in_the_ui_changes_the_image(browser, server):
    viewer, url = server
    page = _open(browser, url)
    _settle(page)
    before = _snapshot(page)
    updates = page.evaluate("window.allfreq.stats.updates")
    box = page.locator("#view").bounding_box()
    x, y = box["x"] + 0.7 * box["width"], box["y"] + 0.5 * box["height"]
    page.keyboard.down("Shift")
    page.mouse.move(x, y)
    page.mouse.down()
    for i in range(1, 11):
        page.mouse.move(x + 8 * i, y)
    page.mouse.up()
    page.keyboard.up("Shift")
    _settle(page)
    after = _snapshot(page)
    yaw = page.evaluate("window.allfreq.state.yaw")
    assert abs(yaw - 40.0) < 1e-9  # 80 px at half a degree per pixel
    assert page.evaluate("window.allfreq.stats.updates") > updates
    assert "ms" in page.locator("#relight-ms").inner_text()
    assert np.abs(after.astype(int) - before.astype(int)).max() > 40
    page.close()


def test_reference_button_shows_the_brute_force_frame(browser, server):
    viewer, url = server
    page = _open(browser, url)
    _settle(page)
    page.locator("#collapse").click()
    page.locator("#ref-width").select_option("80")
    page.locator("#ref-cube").select_option("16")
    page.locator("#reference").click()
    page.wait_for_function("window.allfreq.stats.references === 1", timeout=120_000)
    assert page.locator("#show-ref").is_checked()
    prog = page.locator("#ref-progress")
    assert prog.get_attribute("value") is not None
    assert page.evaluate("document.getElementById('ref-progress').value === "
                         "document.getElementById('ref-progress').max")
    page.close()


def test_two_pages_at_once(browser, server):
    viewer, url = server
    a, b = _open(browser, url), _open(browser, url)
    a.evaluate("window.allfreq.setLight(90, 0)")
    b.evaluate("window.allfreq.setLight(-90, 20)")
    _settle(a)
    _settle(b)
    assert not np.array_equal(_snapshot(a), _snapshot(b))
    a.close()
    b.close()


# --------------------------------------------------------------------------------------------- access token
TOKEN = "t0ken-for-the-tests"


def _get(url: str, headers: dict | None = None):
    """``(status, headers, body)`` of a GET (403s returned, not raised)."""
    req = urllib.request.Request(url, headers=headers or {})
    try:
        with urllib.request.urlopen(req, timeout=30) as r:
            return r.status, dict(r.headers), r.read()
    except urllib.error.HTTPError as exc:
        return exc.code, dict(exc.headers), exc.read()


def test_a_token_guards_the_page_the_files_and_the_websocket(prt_path):
    """With a token every route answers 403 without it; ``?token=`` on the page sets the cookie the page's own
    requests then carry; an ``Authorization: token`` header works too; the WebSocket refuses the handshake."""
    from websockets.exceptions import InvalidStatus

    from allfreq.viewer.access import COOKIE

    viewer = Viewer(prt_path)
    url, stop = start_background(viewer, token=TOKEN)
    base = url.split("?")[0]
    try:
        assert url.endswith(f"?token={TOKEN}")
        for path in ("", "static/viewer.js", "api/scene", "api/geometry", "api/env/0", f"?token={TOKEN}x"):
            status, _, body = _get(base + path)
            assert status == 403 and b"access token" in body, path
        status, headers, page = _get(url)
        assert status == 200 and b"<html" in page.lower()
        cookie = headers["set-cookie"]
        assert cookie.startswith(f"{COOKIE}={TOKEN}") and "HttpOnly" in cookie and "SameSite=Strict" in cookie
        jar = {"Cookie": f"{COOKIE}={TOKEN}"}
        assert _get(base + "api/scene", jar)[0] == 200
        assert _get(base + "api/scene", {"Authorization": f"token {TOKEN}"})[0] == 200
        assert _get(base + "api/scene", {"Cookie": f"{COOKIE}=wrong-token"})[0] == 403
        with pytest.raises(InvalidStatus) as err:
            _ws(base).close()
        assert err.value.response.status_code == 403
        with _ws(base, additional_headers=jar) as conn:  # the cookie opens the WebSocket as it opens the files
            conn.send(json.dumps({"type": "light", "seq": 1, "env": 0, "yaw": 0.0, "pitch": 0.0, "terms": 20,
                                  "k": 1, "inset": False}))
            msg, _ = _recv_until(conn, lambda m: isinstance(m, bytes))
            assert protocol.unpack_header(msg)["seq"] == 1
    finally:
        stop()
        viewer.close()


def test_the_token_rules_off_loopback(capsys):
    """A random token off loopback, none on it; ``--no-token`` off loopback and a weak ``--token`` are refused
    with one line and exit 2 (before any file is opened)."""
    from allfreq.cli import main
    from allfreq.viewer.access import access_token, is_loopback

    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.4") and not is_loopback("myhost")
    assert access_token("127.0.0.1", None, False) is None
    generated = {access_token("0.0.0.0", None, False) for _ in range(3)}
    assert len(generated) == 3 and all(len(t) >= 32 for t in generated)
    assert access_token("0.0.0.0", TOKEN, False) == TOKEN
    for args, match in ((["--host", "0.0.0.0", "--no-token"], "--no-token is refused"),
                        (["--token", "short"], "at least 8 URL-safe"),
                        (["--certfile", "missing.pem", "--keyfile", "missing.pem"], "missing.pem"),
                        (["--certfile", "c.pem"], "go together")):
        code = main(["view", "nowhere.prt", *args])
        err = capsys.readouterr().err
        assert code == 2 and match in err and len(err.strip().splitlines()) == 1, (args, err)


def test_the_page_works_through_its_token(browser, prt_path):
    """The page opened at the printed URL (``?token=``) loads its modules, data and WebSocket with the cookie."""
    viewer = Viewer(prt_path)
    url, stop = start_background(viewer, token=TOKEN)
    try:
        page = _open(browser, url)
        _settle(page)
        assert page.evaluate("window.allfreq.stats.updates") >= 1
        page.close()
    finally:
        stop()
        viewer.close()


def test_https_with_a_certificate(prt_path, tmp_path):
    """``--certfile`` / ``--keyfile``: the page and the API over TLS (a self-signed certificate made here)."""
    import ssl
    import subprocess

    if shutil.which("openssl") is None:
        pytest.skip("openssl is not installed (to make a test certificate)")
    cert, key = tmp_path / "c.pem", tmp_path / "k.pem"
    subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", str(key), "-out",
                    str(cert), "-days", "1", "-subj", "/CN=127.0.0.1"], check=True, capture_output=True)
    viewer = Viewer(prt_path)
    url, stop = start_background(viewer, token=TOKEN, certfile=str(cert), keyfile=str(key))
    try:
        assert url.startswith("https://")
        ctx = ssl.create_default_context(cafile=str(cert))
        ctx.check_hostname = False
        with urllib.request.urlopen(url, timeout=30, context=ctx) as r:
            assert r.status == 200 and "Secure" in r.headers["set-cookie"]
    finally:
        stop()
        viewer.close()



# --------------------------------------------------------------------------------------------- the page's light side
#: The page's gather pass against the CPU relight, per vertex and term, relative to the object's largest |t|:
#: both sum the same float32 light against the same stored values, in another order (float32 round-off, about
#: 1e-6); q8 rows differ more, since the CPU rounds each decoded value to float16 (2^-11 relative) where the GPU
#: scales the int8 sum once. Measured below 3e-4 on these scenes.
GPU_T_TOL = 2e-3
#: Bytes of a light change when the server sends the page its lights (the fallback of a page that cannot make
#: them): the header, three sparse lights of M = 200 terms (16 bytes each) and the sharp lights (issue 27's bound).
PAGE_SIDE_BYTES = 40_000
#: The page's cube resample against allfreq.envmap.rotate_cubes, relative to the cube's largest value: the same
#: float64 sums of the same float32 texels with the same weights (their normalisation summed in another order:
#: 1e-16), rounded to float32 once: a few float32 ulps where a sum lands on a rounding boundary.
PAGE_RESAMPLE_RTOL = 1e-6
#: Sparse lights made in the page against the server's: the same coefficients, float32 apart (a Haar input a
#: ulp away moves its coefficients by ulps); the index sets may differ only at the cut, where two importances
#: tie within float32 rounding: at most this share of M.
PAGE_LIGHT_RTOL = 1e-5
PAGE_LIGHT_TIES = 0.02


def _page_module(page, name: str, body: str):
    """Run ``body`` (an async function body with ``m``, the module) in the page."""
    return page.evaluate(f"async () => {{ const m = await import('/static/{name}'); {body} }}")


def test_the_pages_resample_haar_and_selection_are_the_cpus(browser, server):
    """envlight.js's steps against allfreq's on the same data: the rotated resample of a fine cube (with a coarse
    one read at the same directions) against :func:`allfreq.envmap.rotate_cubes`, the Haar transform against
    :func:`allfreq.wavelet.haar2d` (bit for bit: float32 arithmetic on both sides), the top-M selection against
    :func:`allfreq.wavelet.select`, and the light rotation against the server's."""
    from allfreq import _resample, envmap, wavelet

    _viewer, url = server
    page = _open(browser, url + "?side=server")
    rng = np.random.default_rng(7)
    n, big = 8, 32
    fine = (rng.random((6, big, big, 3)) ** 4).astype(np.float32)  # peaky, as HDR maps are
    coarse = rng.random((6, n, n, 3)).astype(np.float32)
    rot = light_rotation(37.0, -21.0)
    got = _page_module(page, "envlight.js", f"""
        const rot = m.lightRotation(37, -21), w = m.rotationWeights({n}, 4);
        const [a, b] = m.rotateGather([new Float32Array({fine.reshape(-1).tolist()})], {big},
                                      new Float32Array({coarse.reshape(-1).tolist()}), {n}, rot, {n}, 4, w);
        const c = new Float32Array({coarse.reshape(-1).tolist()});
        const h = m.haarCube(Float32Array.from(c), {n});
        const sel = m.select(h, {n}, 50, m.supportSolidAngles({n}));
        return {{rot, a: Array.from(a), b: Array.from(b), h: Array.from(h), idx: Array.from(sel.idx),
                 val: Array.from(sel.val)}};""")
    np.testing.assert_allclose(np.array(got["rot"]).reshape(3, 3), rot, rtol=0, atol=1e-15)
    want_a, want_b = _resample.rotate_gather([fine], rot, n, 4, envmap.rotation_weights(n), [coarse])
    for g, w in ((got["a"], want_a), (got["b"], want_b)):
        g = np.array(g, dtype=np.float32).reshape(w.shape)
        np.testing.assert_allclose(g, w, rtol=0, atol=PAGE_RESAMPLE_RTOL * np.abs(w).max())
    haar = np.moveaxis(wavelet.haar2d(np.moveaxis(coarse, -1, 0)), 0, -1)
    np.testing.assert_array_equal(np.array(got["h"], dtype=np.float32).reshape(haar.shape), haar)
    sel = wavelet.select(coarse, 50)
    np.testing.assert_array_equal(got["idx"], sel.indices)
    np.testing.assert_array_equal(np.array(got["val"], dtype=np.float32).reshape(-1, 3), sel.values)
    page.close()


def test_the_pages_lights_are_the_servers(browser, server):
    """The lights a light change meets, made in the page from the environment's base cubes (envlight.js), against
    those the server makes (:meth:`Viewer.light_frame`, as :meth:`PRTScene.relight` meets them): the whole map,
    its smooth rest (sharp-light objects) and the blurred bounce light, and the sharp lights turned."""
    viewer, url = server
    page = _open(browser, url + "?side=page")
    _settle(page)
    for yaw, pitch, terms in ((30.0, 10.0, 200), (-120.0, 45.0, 37)):
        got = page.evaluate(f"""async () => {{
            const m = await import('/static/envlight.js');
            const base = new m.LightBase(await (await fetch('/api/lightbase/0')).arrayBuffer());
            const L = base.lights({yaw}, {pitch}, {terms}, window.allfreq.state.needs);
            return {{lights: L.lights.map((l) => l && {{idx: Array.from(l.idx), val: Array.from(l.val)}}),
                     dirs: Array.from(L.dirs), power: Array.from(L.power), J: L.J}}; }}""")
        msg = parse_message(json.dumps({"type": "light", "seq": 1, "yaw": yaw, "pitch": pitch, "terms": terms}),
                            viewer.limits)
        frame = viewer.light_frame(msg, viewer.lighting(msg), 0, time.perf_counter())
        want = protocol.unpack_light_frame(frame)
        assert [g is None for g in got["lights"]] == [w is None for w in want]
        for g, w in zip(got["lights"], want, strict=True):
            if w is None:
                continue
            gi, wi = np.array(g["idx"]), w[0]
            assert gi.size == wi.size
            common, ga, wa = np.intersect1d(gi, wi, return_indices=True)
            assert gi.size - common.size <= PAGE_LIGHT_TIES * gi.size, (gi.size, common.size)
            gv = np.array(g["val"], dtype=np.float64).reshape(-1, 3)[ga]
            np.testing.assert_allclose(gv, w[1][wa], rtol=0, atol=PAGE_LIGHT_RTOL * np.abs(w[1]).max())
        head = protocol.unpack_header(frame)
        assert got["J"] == head["lights"]
        if head["lights"]:
            np.testing.assert_allclose(np.array(got["dirs"]).reshape(-1, 3), head["light_data"][0], atol=1e-6)
            np.testing.assert_allclose(np.array(got["power"]).reshape(-1, 3), head["light_data"][1], rtol=1e-6)
    page.close()


def _assert_page_t(page, getter: str, want: list[np.ndarray], tol: float, label: str) -> None:
    """Every object's t as the page holds it (``window.allfreq[getter](i)``) against ``want``, relative to the
    object's largest |t|."""
    for i, w in enumerate(want):
        got = np.array(page.evaluate(f"window.allfreq.{getter}({i})"), dtype=np.float64).reshape(w.shape)
        dev = np.abs(got - w).max() / np.abs(w).max()
        print(f"{label} object {i}: max |page - cpu| / max |t| = {dev:.2e}")
        assert dev < tol, (i, dev)


@pytest.mark.parametrize("case", ["K1-f16-plain", "K4-q8-bounce-sharp", "K1-f16-plain-layers",
                                  "K4-cpca-bounce-sharp"])
def test_the_pages_gpu_relights_as_the_cpu_does(browser, tmp_path_factory, case):
    """Every vertex's t_k from the page's gather pass (read back from its float texture) against
    ``PRTScene.relight`` at the same light: K = 1 with float16 values and neither bounce nor sharp lights; K = 4
    with q8 values, bounce coefficients and sharp lights. ``layers``: the transport's array texture cut into
    layers of 2 rows (``?layerrows=2``), as a scene past one texture's texels is. ``cpca``: the compressed
    transport (``--compress cpca``, clusters of 64 vertices, 4 vectors of 64 coefficients), relit by the page's
    two passes against ``allfreq.compress.relight_cpca`` (the same float16 weights and vectors, float32 sums)."""
    tmp = tmp_path_factory.mktemp("gpu_" + case)
    out = tmp / "s.prt"
    k4, cpca = case.startswith("K4"), "cpca" in case
    precompute("builtin:demo?vertices=1500&floor=400", out,
               Settings(cube=16, terms=4 if k4 else 1, keep=48, storage="q8" if k4 and not cpca else "f16",
                        bounces=1 if k4 else 0, glossy="split" if k4 else "separable", refine="off",
                        compress="cpca" if cpca else "none", cpca_cluster=64, cpca_basis=4, cpca_keep=64),
               quiet=True)
    viewer = Viewer(out)
    url, stop = start_background(viewer)
    try:
        scene = viewer.scene
        assert scene.has_bounce == k4 and any(o.sharp for o in scene.objects) == k4
        assert all((o.cpca is not None) == cpca for o in scene.objects)
        assert (scene.objects[0].value.dtype == np.int8) == (k4 and not cpca)
        page = _open(browser, url + "?side=page" + ("&layerrows=2" if case.endswith("layers") else ""))
        _settle(page)
        layers = page.evaluate("window.allfreq.state.objects.map(o => o.gpu.layers)")
        assert (min(layers) > 1) == case.endswith("layers"), layers
        stats = page.evaluate("window.allfreq.stats")
        assert stats["bytes"] == 0, stats["bytes"]  # the lights are made in the page (envlight.js)
        st = page.evaluate("({env: window.allfreq.state.env, yaw: window.allfreq.state.yaw, "
                           "pitch: window.allfreq.state.pitch, terms: window.allfreq.state.terms})")
        msg = parse_message(json.dumps({"type": "light", "seq": 1, **st}), viewer.limits)
        cpu = scene.relight(viewer.lighting(msg), visibility=False)
        _assert_page_t(page, "gpuT", cpu.t, GPU_T_TOL, case)
        page.close()
    finally:
        stop()
        viewer.close()


#: The page's t summed from the server's 8-bit projections (protocol.js expandClusters: float32 sums of the 8-bit
#: weights, t rounded to float16 for the draw) against PRTScene.relight's float32 t, relative to the object's
#: largest |t|. Each projection is within half a step of its cluster's largest, 1/254 of it (the bound itself is
#: tests/test_compress.py's), and a vertex's t sums B + 1 of them (B = 4 here) whose roundings partly cancel:
#: measured 2.7–4.7e-3 here, 6.7e-3 on the 25k knot (B = 8; its relative L2 2.3e-3, against 5.5% the compression
#: itself adds to t).
CLUSTER_T_TOL = 1e-2


@pytest.mark.parametrize("tint", ["one tint", "tint by vertex"])
def test_the_server_side_sends_a_compressed_objects_projections(browser, tmp_path_factory, tint):
    """Issue 41's server side: a page that relights through the server (``?side=server``) holds the compressed
    objects' labels and weights (``/api/weights/{i}``) and asks for ``"clusters"``. The server then sends the
    light's projections on every cluster vector, ``(C, K, B + 1, H, 3)`` in 8 bits, where the relit t would be
    ``(V, K, 3)`` float16: the frame's bytes are counted exactly. H is 2 where the bounce tint varies by vertex (the
    scene as precomputed: the knot's bounce sees the floor) and 1 where it is one value for the object (a lone
    untextured object, set so here), folded into the direct half.
    The page's t, summed from them, is ``PRTScene.relight``'s."""
    tmp = tmp_path_factory.mktemp("clusters")
    out = tmp / "s.prt"
    precompute("builtin:demo?vertices=1500&floor=400", out,
               Settings(cube=16, terms=4, keep=48, bounces=1, glossy="split", refine="off", compress="cpca",
                        cpca_cluster=64, cpca_basis=4, cpca_keep=64), quiet=True)
    viewer = Viewer(out)
    scene = viewer.scene
    # the knot's bounce sees the orange knot and the grey floor: its tint varies by vertex, as the floor's does
    assert all(compress.one_tint(o.tint) is None for o in scene.objects)
    if tint == "one tint":  # each object's first tint everywhere: a lone untextured object's bounce
        for i, o in enumerate(scene.objects):
            o.tint = np.ascontiguousarray(np.broadcast_to(o.tint[:1], o.tint.shape))
            scene._tints[i] = np.ascontiguousarray(o.tint, dtype=np.float32)
    url, stop = start_background(viewer)
    try:
        info = viewer.scene_info()["objects"]
        halves = 2 if tint == "tint by vertex" else 1
        assert all(o["cpca"]["halves"] == halves for o in info)
        page = _open(browser, url + "?side=server")
        _settle(page)
        assert page.evaluate("window.allfreq.state.clusters") is True
        st = page.evaluate("({env: window.allfreq.state.env, yaw: window.allfreq.state.yaw, "
                           "pitch: window.allfreq.state.pitch, terms: window.allfreq.state.terms, "
                           "k: window.allfreq.state.k})")
        msg = parse_message(json.dumps({"type": "light", "seq": 1, **st}), viewer.limits)
        cpu = scene.relight(viewer.lighting(msg), terms=msg["k"], visibility=False)
        ks = [min(msg["k"], o.terms) for o in scene.objects]
        sent = sum(4 * -(-(4 + o.cpca.clusters * k * halves * (2 * 2 + o.cpca.basis_index.shape[2] * 3)) // 4)
                   for o, k in zip(scene.objects, ks, strict=True))  # protocol.pack_projections
        rows = sum(o.cpca.weights.shape[0] * k * 3 * 2 for o, k in zip(scene.objects, ks, strict=True))
        stats = page.evaluate("window.allfreq.stats")
        assert stats["bytes"] == protocol.HEADER.size + sent + 24 * cpu.sharp_count, (stats["bytes"], sent)
        print(f"{tint}: {sent:,} bytes of projections against {rows:,} of t")
        _assert_page_t(page, "clusterT", cpu.t, CLUSTER_T_TOL, tint)
        page.close()
    finally:
        stop()
        viewer.close()


def test_the_page_picks_its_light_side_and_falls_back(browser, server):
    """Without ``?side=`` the page measures both light sides and keeps the faster (the readout says which and
    why); without float render targets (forced by ``?nofloat``) it relights through the server."""
    viewer, url = server
    page = _open(browser, url)
    _settle(page)
    sides = page.evaluate("window.allfreq.stats.sides")
    assert sides["page"] > 0 and sides["server"] > 0
    chosen = page.evaluate("window.allfreq.state.side")
    assert chosen == min(sides, key=sides.get)
    assert "measured" in page.locator("#light-side").text_content()
    page.close()
    page = _open(browser, url + "?nofloat=1")
    _settle(page)
    assert page.evaluate("window.allfreq.state.side") == "server"
    assert "float render targets" in page.locator("#light-side").text_content()
    assert page.evaluate("window.allfreq.stats.updates") >= 1
    page.close()


# --------------------------------------------------------------------------------------------- static export
def _static_server(folder):
    """A plain static file server (Python's http.server) on ``folder``: no allfreq route behind it."""
    import functools
    from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer

    class Quiet(SimpleHTTPRequestHandler):
        def log_message(self, *args):
            pass

    httpd = ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(Quiet, directory=str(folder)))
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    return f"http://127.0.0.1:{httpd.server_address[1]}/", httpd


def _render_like_page(viewer, env_index, yaw, pitch, origin, target):
    from allfreq.images import tonemap

    light = relight.Lighting(viewer.environments[env_index][1], 200, light_rotation(yaw, pitch))
    cam = render.Camera.look_at(origin, target, (0, 1, 0), 40.0, (320, 240))
    want = tonemap(render.render_prt(viewer.scene, cam, viewer.scene.relight(light), light, spp=1,
                                     background=False)).astype(np.float64)
    hits = viewer.scene.backend.intersect(np.broadcast_to(cam.origin, (320 * 240, 3)), cam.rays().reshape(-1, 3))
    tri = hits.tri.reshape(240, 320)
    interior = tri >= 0
    for dy, dx in ((0, 1), (0, -1), (1, 0), (-1, 0)):
        interior &= np.roll(tri, (dy, dx), axis=(0, 1)) >= 0
    return want, interior


def test_the_static_export_relights_and_orbits_with_no_server(browser, prt_path, tmp_path, capsys):
    """``allfreq export``: the folder on a plain static server (no allfreq process) loads in Chromium, relights
    (nothing fetched on a light change) and orbits, draws what ``render --spp 1`` draws at the same light (the
    screenshot tolerance of the served page), has no Reference button, and reports its size per part."""
    from allfreq.cli import main

    out = tmp_path / "site"
    assert main(["export", str(prt_path), "--out", str(out), "--env", "builtin:sky"]) == 0
    text = capsys.readouterr().out
    assert "total" in text and "× the .prt" in text and "GPU memory" in text
    assert (out / "index.html").is_file() and (out / "data" / "scene.json").is_file()
    info = json.loads((out / "data" / "scene.json").read_text())
    assert info["environments"] == ["builtin:sky"]
    assert all((out / "data" / f).is_file() for f in info["export"]["files"].values())
    url, httpd = _static_server(out)
    try:
        page = _open(browser, url)
        _settle(page)
        assert page.evaluate("window.allfreq.state.side") == "page"
        assert not page.locator("#reference").is_visible()
        assert "static export" in page.locator("#light-side").text_content()
        origin, target = [0.4, 2.2, 4.2], [0.0, 0.6, 0.0]
        page.evaluate(f"window.allfreq.setCamera({origin}, {target}, 40)")
        page.locator("#collapse").click()
        page.locator("#background").uncheck()
        asked = []
        page.on("request", lambda r: asked.append(r.url))
        page.evaluate("window.allfreq.setLight(30, 10)")
        _settle(page)
        shot = _snapshot(page).astype(np.float64)
        assert not asked, asked  # a light change fetches nothing
        assert page.evaluate("window.allfreq.stats.bytes") == 0
        page.evaluate(f"window.allfreq.setCamera({[-3.0, 1.5, 2.0]}, {target}, 40)")  # orbit
        _settle(page)
        assert np.abs(_snapshot(page).astype(np.float64) - shot).mean() > 1.0
        page.close()
    finally:
        httpd.shutdown()
    viewer = Viewer(prt_path, ["builtin:sky"])
    try:
        want, interior = _render_like_page(viewer, 0, 30, 10, origin, target)
    finally:
        viewer.close()
    diff = np.abs(shot - want).max(axis=-1)[interior]
    print(f"static export vs render: mean {diff.mean():.3f}, p99 {np.percentile(diff, 99):.2f} levels")
    assert diff.mean() < SCREENSHOT_MEAN_LEVELS, diff.mean()
    assert np.percentile(diff, 99) < SCREENSHOT_P99_LEVELS, np.percentile(diff, 99)


def test_export_refuses_bad_input_with_nothing_written(prt_path, tmp_path, capsys):
    from allfreq.cli import main

    keep = tmp_path / "mine"
    keep.mkdir()
    (keep / "notes.txt").write_text("mine")
    assert main(["export", str(prt_path), "--out", str(keep)]) == 2
    assert "not an earlier export" in capsys.readouterr().err
    assert sorted(p.name for p in keep.iterdir()) == ["notes.txt"]
    assert main(["export", str(tmp_path / "missing.prt"), "--out", str(tmp_path / "x")]) == 2
    assert "missing.prt" in capsys.readouterr().err and not (tmp_path / "x").exists()
    assert main(["export", str(prt_path), "--out", str(tmp_path / "y"), "--env", "builtin:nope"]) == 2
    assert not (tmp_path / "y").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary folder left


def test_a_compressed_scene_exports_its_clusters_for_the_page(tmp_path, capsys):
    """``allfreq export`` of a ``--compress cpca`` file: the page relights its clusters itself (gpulight.js, held
    to the CPU by test_the_pages_gpu_relights_as_the_cpu_does), so nothing is refused, and each object's payload is
    the AFX2 layout of server.py's docstring, byte for byte its arrays."""
    import gzip

    from allfreq.cli import main

    prt = tmp_path / "c.prt"
    precompute("builtin:demo?vertices=600&floor=200", prt,
               Settings(cube=8, terms=2, keep=24, bounces=1, refine="off", compress="cpca", cpca_cluster=32,
                        cpca_basis=3, cpca_keep=32), quiet=True)
    site = tmp_path / "site"
    assert main(["export", str(prt), "--out", str(site)]) == 0, capsys.readouterr().err
    scene = relight.load(prt)
    for i, o in enumerate(scene.objects):
        (path,) = [p for p in (site / "data").iterdir() if p.name.startswith(f"transport-{i}.")]
        raw = path.read_bytes()
        raw = gzip.decompress(raw) if path.name.endswith(".gz") else raw
        cp = o.cpca
        v, k, b = cp.weights.shape
        c, _, b1, j = cp.basis_index.shape
        head = np.frombuffer(raw[4:28], dtype="<u4")
        assert raw[:4] == b"AFX2" and head.tolist() == [v, k, c, b1, j, 2], head
        pad = lambda n: n + (-n % 4)  # noqa: E731
        assert len(raw) == 28 + 4 * v + pad(2 * v * k * b) + 2 * c * k * b1 * j + pad(2 * c * k * b1 * j) + 6 * v * k
        off = 28 + 4 * v + pad(2 * v * k * b)
        np.testing.assert_array_equal(np.frombuffer(raw, "<u2", c * k * b1 * j, off).reshape(cp.basis_index.shape),
                                      cp.basis_index)
        np.testing.assert_array_equal(np.frombuffer(raw, "<u4", v, 28), cp.labels())
    # the notebook widget's size check before it makes the payloads counts the clusters too
    from allfreq.viewer.export import page_viewer
    from allfreq.viewer.widget import _estimate

    pv = page_viewer(prt, (), None)
    try:
        assert _estimate(pv) >= 4 * sum(o.cpca.basis_index.size for o in scene.objects)
    finally:
        pv.close()


def test_the_page_survives_a_lost_webgl_context(browser, server):
    """A lost WebGL context (forced with WEBGL_lose_context) and its restoration: the page builds its programs,
    buffers, textures and transport again and draws the same picture."""
    _viewer, url = server
    page = _open(browser, url + "?side=page")
    page.locator("#collapse").click()
    page.evaluate("window.allfreq.setLight(20, 5)")
    _settle(page)
    before = _snapshot(page).astype(np.float64)
    page.evaluate("window.lose = document.getElementById('view').getContext('webgl2')"
                  ".getExtension('WEBGL_lose_context'); window.lose.loseContext()")
    page.wait_for_function("!window.allfreq.idle()", timeout=10_000)
    assert "lost" in page.locator("#status").text_content()
    page.evaluate("window.lose.restoreContext()")
    page.wait_for_function("window.allfreq.restored === 1", timeout=60_000)
    _settle(page)
    after = _snapshot(page).astype(np.float64)
    page.close()
    assert before.mean() > 5
    assert np.abs(after - before).max() <= 1, np.abs(after - before).max()


#: The page's lobe window (``--glossy lobe``) against ``render --spp 1``'s: both take 16 samples a pixel, turned
#: by the pixel's own offset on the page and by the shaded point's in render, so their noise differs pixel by
#: pixel, not on average. Over the blob's interior (sRGB levels): the mean difference, measured 2.5 (the noise of
#: two independent 16-sample estimates; 2.4× margin), and that of the means, measured 0.01 (the same sum: a
#: mistake in the weights, the frame or the bits shows here first). The tail alone is 44.5 levels off.
LOBE_MEAN_LEVELS = 6.0
LOBE_BIAS_LEVELS = 1.5
#: A slow frame's drag (the coarse triangles at half resolution, the window per vertex from the vertex's own bits)
#: is a preview: its distance to render's frame as a share of the tail alone's, at half resolution (measured on
#: both light sides: 18.7 levels against 44.7, 0.42; the coarse triangles' own shape is part of it)
LOBE_DRAG_SHARE = 0.6
#: A still view accumulated over frames (a slow page: LOBE_FRAME_SAMPLES = 2 of the 16 samples a frame) against
#: the one frame of 16: the same sum in another order, blended in float16 (2^-11 of a value per pass), sRGB levels
ACCUMULATED_MEAN_LEVELS = 0.25
#: ... and its first frame alone (one sample a pixel) is unbiased: its mean linear radiance over the blob against
#: render's, relative (the window is most of it; one sample's noise averaged over ~10⁴ pixels is well under this)
FIRST_FRAME_MEAN = 0.05
FIRST_STOPS = 4
FIRST_CLIPPED = 0.005  # the share of its pixels that may still clip there (the odd firefly: measured 0.14% at 3 stops)



#: The lobe tests' view of the blob on its floor (origin, target; 40° at 320 × 240).
LOBE_VIEW = ([0.0, 1.0, 2.6], [0.0, 0.6, 0.0])


def _lobe_view(page, view=LOBE_VIEW):
    """Set the lobe tests' view on ``page``: the camera (``view``: origin, target), the light at (0, 0), the
    controls folded, no background; settled."""
    origin, target = (list(x) for x in view)
    page.evaluate(f"window.allfreq.setCamera({origin}, {target}, 40)")
    page.evaluate("window.allfreq.setLight(0, 0)")
    page.locator("#collapse").click()
    page.locator("#background").uncheck()
    _settle(page)


def _window_frame_times(page) -> tuple[float, float]:
    """The frame's milliseconds with the window and without it (the tail alone), the GPU's work included."""
    ms = page.evaluate("window.allfreq.timeDraw(4)")
    bare = page.evaluate("(() => { const st = window.allfreq.state, s = st.smooth; st.smooth = null;"
                         " const ms = window.allfreq.timeDraw(4); st.smooth = s; return ms; })()")
    return ms, bare


def _lobe_relit(viewer, view=LOBE_VIEW):
    """Render's side of the lobe tests' view: the light at (0, 0), the camera (``view``), and ``t``."""
    light = relight.Lighting(viewer.environments[0][1], 200, light_rotation(0, 0))
    cam = render.Camera.look_at(*view, (0, 1, 0), 40.0, (320, 240))
    return light, cam, viewer.scene.relight(light)


def _blob_interior(scene, cam) -> np.ndarray:
    """The pixels of ``cam`` (320 × 240) on object 0 at least one pixel from its silhouette."""
    hits = scene.backend.intersect(np.broadcast_to(cam.origin, (320 * 240, 3)), cam.rays().reshape(-1, 3))
    tri = hits.tri.reshape(240, 320)
    blob = (tri >= 0) & (tri < scene.objects[0].meta["face_range"][1])
    for dy, dx in ((0, 1), (0, -1), (1, 0), (-1, 0)):
        blob &= np.roll(blob, (dy, dx), axis=(0, 1))
    return blob


@pytest.mark.parametrize("side", ["server", "page"])
def test_the_page_shades_the_lobe_window_as_render_does(browser, shared_made, side):
    """A near-mirror blob (GGX α = 0.1, ``--glossy lobe``) on a floor under the horizon map: the page draws the
    window per pixel (its triangles unindexed, each corner's bits interpolated) from the smooth light on the bits'
    cube, sent by the server with ``t`` or made by the page's own light side (envlight.js); its picture is
    render's, and far from the tail alone."""
    from allfreq import images
    from allfreq.images import tonemap

    out, exr = _mirror_over_floor(shared_made, 0)  # the same file as the other lobe tests'
    viewer = Viewer(out, [str(exr)])
    assert viewer.scene_info()["objects"][0]["lobe_window"] > 0
    url, stop = start_background(viewer)
    try:
        page = _open(browser, url + f"?side={side}")
        assert page.evaluate("window.allfreq.state.side") == side
        _lobe_view(page)
        assert page.evaluate("window.allfreq.state.slowFrames")  # SwiftShader: a still view accumulates
        shot = _snapshot(page).astype(np.float64)  # settled: every pass of the accumulation
        page_passes = page.evaluate("window.allfreq.stats.snapshotPasses")
        accumulation = side == "server"  # the same frames on either light side: looked into once
        if accumulation:
            # its first frame alone and the settled picture, FIRST_STOPS down (nothing clips: the noisy pixels'
            # mean is the estimate's)
            dim_js = ("(() => { const st = window.allfreq.state; st.exposure = -STOPS;"
                      " const url = window.allfreq.snapshot(PASSES); st.exposure = 0; return url; })()")
            first, settled = (_snapshot(page, dim_js.replace("STOPS", str(FIRST_STOPS)).replace("PASSES", n))
                              .astype(np.float64) for n in ("1", "Infinity"))
            # the same 16 samples in one frame (as a fast GPU draws it)
            single = _snapshot(page, "(() => { const st = window.allfreq.state; st.slowFrames = false;"
                                     " const url = window.allfreq.snapshot(); st.slowFrames = true; return url; })()")
        # a slow frame's drag: the coarse triangles at half resolution, the window per vertex (LOBE_DRAG_SAMPLES)
        drag = _snapshot(page, "(() => { const st = window.allfreq.state; st.interacting = true;"
                               " st.slowFrames = true; const url = window.allfreq.snapshot(); st.interacting = false;"
                               " return url; })()").astype(np.float64)
        # the frame with and without the window (the tail alone, the indexed triangles), the GPU's work included
        ms, bare = _window_frame_times(page)
        page.close()
    finally:
        stop()
    light, cam, t = _lobe_relit(viewer)
    frame = render.render_prt(viewer.scene, cam, t, light, spp=1, background=False)
    want = tonemap(frame).astype(np.float64)
    viewer.scene.objects[0].meta["lobe_window"] = 0.0  # render's tail alone: what the page would show without it
    tail = tonemap(render.render_prt(viewer.scene, cam, t, light, spp=1, background=False)).astype(np.float64)
    blob = _blob_interior(viewer.scene, cam)
    assert blob.sum() > 0.1 * blob.size
    diff = np.abs(shot - want).mean(axis=-1)[blob]
    bias = abs(float(shot[blob].mean() - want[blob].mean()))
    off = np.abs(tail - want).mean(axis=-1)[blob].mean()
    print(f"lobe window, page vs render: mean {diff.mean():.2f} levels, means {bias:.2f} apart; the tail alone "
          f"{off:.1f} off; frame {ms:.0f} ms, without the window {bare:.0f} ms ({ms / bare:.1f}×)")
    assert diff.mean() < LOBE_MEAN_LEVELS, diff.mean()
    assert bias < LOBE_BIAS_LEVELS, bias
    assert page_passes == 16, page_passes
    if accumulation:
        # the accumulation's passes take the 16 samples one by one: settled, it is the one-frame estimate (the
        # same sum, in float16); its first frame alone is a 1-sample estimate of the same mean (in linear
        # radiance: sRGB is concave, so a noisy image's mean level is lower), noisier
        acc = np.abs(shot - single.astype(np.float64)).mean(axis=-1)[blob]
        dark = tonemap(frame, exposure=-FIRST_STOPS).astype(np.float64)
        d_first = np.abs(first - dark).mean(axis=-1)[blob].mean()
        d_settled = np.abs(settled - dark).mean(axis=-1)[blob].mean()
        lin_first, lin_want = images.srgb_to_linear(first / 255.0)[blob], images.srgb_to_linear(dark / 255.0)[blob]
        assert (first[blob] >= 255).mean() < FIRST_CLIPPED  # next to nothing clipped
        b_first = abs(float(lin_first.mean() / lin_want.mean() - 1.0))
        print(f"accumulated in {page_passes} frames: {acc.mean():.3f} levels from the one-frame estimate (max"
              f" {acc.max():.0f}); {FIRST_STOPS} stops down, its first frame {d_first:.2f} levels from render"
              f" (settled {d_settled:.2f}), its mean radiance {100 * b_first:.1f}% off")
        assert acc.mean() < ACCUMULATED_MEAN_LEVELS, acc.mean()
        assert d_first > 2 * d_settled, (d_first, d_settled)  # the passes do add samples
        assert b_first < FIRST_FRAME_MEAN, b_first
    assert off > 3 * LOBE_MEAN_LEVELS, off  # the window is most of the picture: without it the test would fail
    # the drag's preview, against render's frame and the tail's at its half resolution (2 × 2 means)
    def half(a):
        return a.reshape(120, 2, 160, 2, -1).mean(axis=(1, 3))

    inner = half(blob[..., None].astype(float))[..., 0] == 1.0
    d_drag = np.abs(drag - half(want)).mean(axis=-1)[inner].mean()
    d_tail = np.abs(half(tail) - half(want)).mean(axis=-1)[inner].mean()
    print(f"drag preview: {d_drag:.1f} levels from render, the tail alone {d_tail:.1f}")
    assert d_drag < LOBE_DRAG_SHARE * d_tail, (d_drag, d_tail)


def _mirror_over_floor(shared_made, bounces: int):
    """The lobe tests' scene (a GGX α 0.1 blob on a floor under the horizon map), precomputed with ``bounces``:
    ``(.prt, horizon EXR)`` paths, made once in the test run (``shared_made``; the tests only read them)."""

    def make(tmp):
        from allfreq import images
        from allfreq.bench.glossy_study import horizon_environment
        from allfreq.formats import load_scene

        from conftest import blob_on_floor

        toml, _ = blob_on_floor(tmp, "roughconductor:alpha=0.1", "diffuse:reflectance=0.5")
        exr = tmp / "horizon.exr"
        images.write_image(exr, horizon_environment(512))
        out = precompute(load_scene(toml), tmp / f"lobe{bounces}.prt",
                         Settings(glossy="lobe", bounces=bounces, cube=16, refine="off"), quiet=True).path
        return [str(out), str(exr)]

    out, exr = shared_made(f"mirror_over_floor_{bounces}", make)
    return Path(out), Path(exr)


def test_the_occluder_payload_holds_the_windows_rays_and_the_scenes_triangles(shared_made, monkeypatch):
    """``/api/occluders`` (the bounce inside the windows, for the page): the windowed objects' rays exactly as
    ``PRTScene.occluders`` casts them for render (triangle + 1, the barycentrics in 16 bits each), the scene's
    triangles, the size the scene JSON announces, and the view maps along each normal as the occluders read
    them; a file without the bounce has none."""
    out, exr = _mirror_over_floor(shared_made, 1)
    viewer = Viewer(out, [str(exr)])
    info = viewer.scene_info()
    occ = info["occluders"]
    scene = viewer.scene
    assert occ["objects"] == [0] and occ["cube"] == scene.occluder_cube()
    buf = viewer.occluders()
    assert len(buf) == occ["bytes"]
    magic, n, count, faces = np.frombuffer(buf[:16], "<u4")
    assert magic.tobytes() == b"AFO1" and (n, count, faces) == (occ["cube"], 1, scene.prt.faces.shape[0])
    tri, u, v, _ = scene._occluder_hits(0, n)
    rays = np.frombuffer(buf, "<u4", tri.size * 2, 16).reshape(tri.shape + (2,))
    np.testing.assert_array_equal(rays[..., 0].astype(np.int64) - 1, tri)
    np.testing.assert_array_equal(rays[..., 1] & 0xFFFF, u)
    np.testing.assert_array_equal(rays[..., 1] >> 16, v)
    assert (tri >= 0).any() and (tri < 0).any()  # the floor below, the sky above
    np.testing.assert_array_equal(np.frombuffer(buf, "<u4", offset=16 + tri.size * 8).reshape(-1, 3),
                                  scene.prt.faces)
    for i, o in enumerate(info["objects"]):
        assert o["vertex_start"] == scene.objects[i].meta["vertex_range"][0]
        gm = np.ascontiguousarray(scene.objects[i].factorization.view_maps, np.float32)
        np.testing.assert_allclose(o["g_normal"], scene._g_at_normal(i, gm), rtol=1e-6)
    # its hits on itself take their own window and glint, as render's (HitWindows): the window's albedo by cos θ
    # and the lobe's mip level, render's own numbers
    from allfreq import viewside

    (hit,) = occ["hits"]
    o = scene.objects[0]
    np.testing.assert_allclose(hit["albedo"], viewside.window_albedo(o.brdf_table, scene.lobe_windows()[0]),
                               atol=1e-6)
    assert hit["lod"] == viewside.hit_lod(viewside.lobe_alpha(o.brdf_table), int(scene.prt.settings["vis_cube"]))
    assert 0.0 < np.mean(hit["albedo"]) < 1.0
    from allfreq.viewer.export import payloads

    assert payloads(viewer, info)["/api/occluders"] == buf  # a static export and the notebook widget carry it
    flat, _ = _mirror_over_floor(shared_made, 0)
    flat_viewer = Viewer(flat, [str(exr)])
    flat_info = flat_viewer.scene_info()
    assert flat_info["occluders"] is None and "/api/occluders" not in payloads(flat_viewer, flat_info)
    # past the page's budget its cube is coarser than render's: the finest that fits, never below the floor
    from allfreq.viewer import server

    count = scene.objects[0].index.shape[0]
    table = occ["bytes"] - 16 - 12 * scene.prt.faces.shape[0]
    for cap in (table - 1, 0):
        monkeypatch.setattr(server, "PAGE_OCCLUDER_BYTES", cap)
        small = viewer.occluder_info()
        assert small["cube"] == viewside.occluder_cube(count, cap, server.PAGE_OCCLUDER_LEAST) < occ["cube"]
        assert small["bytes"] - (occ["bytes"] - table) <= cap or small["cube"] == server.PAGE_OCCLUDER_LEAST
    # past the most it takes, the page leaves the windows' bounce out and the JSON says why
    monkeypatch.setattr(server, "PAGE_OCCLUDER_MAX_BYTES", count * 6 * 2 * 2 * 8 - 1)
    none = viewer.occluder_info()
    assert none["objects"] == [] and "MiB" in none["note"]
    with pytest.raises(ValueError):
        viewer.occluders()


#: The page against render with the bounce inside the window (issue 42, item 2): the relative difference of the
#: two pictures' mean linear radiance over the blob. The issue allows 3%; measured 2026-12-25 (SwiftShader): see
#: the test's print. Without the occluders the page was 28% darker on such a scene.
WINDOW_BOUNCE_MEAN = 0.03

@pytest.mark.parametrize("side", ["page", "server"])
def test_the_page_takes_the_bounce_inside_the_window_as_render_does(browser, shared_made, side):
    """The near-mirror blob on its floor with the bounce (the default): where the window's bits say blocked, the
    page meets what the rays hit (the floor, seen along its normal, its sun included), as render does, on either
    light side; without it the blob's lower half would show black where it mirrors the floor."""
    from allfreq import images
    from allfreq.images import tonemap

    out, exr = _mirror_over_floor(shared_made, 1)
    viewer = Viewer(out, [str(exr)])
    assert viewer.scene_info()["occluders"] is not None
    url, stop = start_background(viewer)
    try:
        page = _open(browser, url + f"?side={side}")
        assert page.evaluate("window.allfreq.state.side") == side
        occ = page.evaluate("window.allfreq.stats.occluders")
        assert occ and not occ["note"] and occ["bytes"] > 0, occ
        _lobe_view(page)
        shot = _snapshot(page).astype(np.float64)
        dark = _snapshot(page, "(() => { const st = window.allfreq.state, o = st.occ; st.occ = null;"
                               " const url = window.allfreq.snapshot(); st.occ = o; return url; })()")
        ms, bare = _window_frame_times(page)
        pass_ms = page.evaluate("window.allfreq.stats.occluders.ms")
        page.close()
    finally:
        stop()
    light, cam, t = _lobe_relit(viewer)
    assert t.occluder is not None and t.occluder[0] is not None
    want = tonemap(render.render_prt(viewer.scene, cam, t, light, spp=1, background=False)).astype(np.float64)
    blob = _blob_interior(viewer.scene, cam)
    lin = [images.srgb_to_linear(x / 255.0)[blob].mean() for x in (shot, dark.astype(np.float64), want)]
    rel, rel_dark = lin[0] / lin[2] - 1.0, lin[1] / lin[2] - 1.0
    diff = np.abs(shot - want).mean(axis=-1)[blob].mean()
    print(f"window's bounce, page vs render ({side}): mean radiance {100 * rel:+.1f}% (without the occluders "
          f"{100 * rel_dark:+.1f}%), {diff:.2f} levels a pixel; frame {ms:.0f} ms against {bare:.0f} ms without the "
          f"window ({ms / bare:.2f}×); the occluders' pass {pass_ms:.1f} ms")
    assert abs(rel) < WINDOW_BOUNCE_MEAN, rel
    assert rel_dark < -3 * WINDOW_BOUNCE_MEAN, rel_dark  # the occluders are what closes the gap
    assert diff < LOBE_MEAN_LEVELS, diff


#: The page against render on a near-mirror that sees itself (issue 42, item 2: 3%), the relative difference of
#: the mean linear radiance over the torus. Where its rays meet itself, the hit takes its own window and glint
#: (OCC_CUBE_HIT_FS, render's HitWindows); without them the page was 7.4% below render on issue 42's torus.
#: Measured 2026-12-25 (SwiftShader): see the test's print.
SELF_HIT_MEAN = 0.03


def test_the_page_takes_a_near_mirrors_hits_on_itself_as_render_does(browser, tmp_path):
    """A GGX α 0.1 torus on a floor under the horizon map, with the bounce (the default): where its window's
    rays meet the torus itself, the page adds the hit's own window toward the ray (mirrored about the hit's
    normal, through the hit's bits, at its lobe's mip level) and its sharp lights through its BRDF, as render
    does, and its picture's mean radiance is render's; the same page without them is darker by their share."""
    from allfreq import images
    from allfreq.bench.glossy_study import SELF_CAMERA, _torus_scene, horizon_environment
    from allfreq.formats import load_scene
    from allfreq.images import tonemap

    exr = tmp_path / "horizon.exr"
    images.write_image(exr, horizon_environment(256))
    toml = _torus_scene(tmp_path, "roughconductor:alpha=0.1", sections=(96, 32), floor=1200)
    out = precompute(load_scene(toml), tmp_path / "torus.prt", Settings(cube=16, refine="off"), quiet=True).path
    viewer = Viewer(out, [str(exr)])
    occ = viewer.scene_info()["occluders"]
    assert occ["hits"][0] is not None and occ["cube"] == viewer.scene.occluder_cube()  # the page's cube is render's
    view = (SELF_CAMERA["origin"], SELF_CAMERA["target"])
    url, stop = start_background(viewer)
    try:
        page = _open(browser, url + "?side=page")
        _lobe_view(page, view)
        shot = _snapshot(page).astype(np.float64)
        pass_ms = page.evaluate("window.allfreq.stats.occluders.ms")
        # the same light without the hits' windows and glints: the occluders' pass again, their tails alone
        page.evaluate("(() => { for (const [, T] of window.allfreq.state.occ.tables) T.hit = null; })()")
        page.evaluate("window.allfreq.setLight(0.001, 0)")
        _settle(page)
        bare = _snapshot(page).astype(np.float64)
        bare_ms = page.evaluate("window.allfreq.stats.occluders.ms")
        page.close()
    finally:
        stop()
    light, cam, t = _lobe_relit(viewer, view)
    want = tonemap(render.render_prt(viewer.scene, cam, t, light, spp=1, background=False)).astype(np.float64)
    torus = _blob_interior(viewer.scene, cam)
    lin = [images.srgb_to_linear(x / 255.0)[torus].mean() for x in (shot, bare, want)]
    rel, rel_bare = lin[0] / lin[2] - 1.0, lin[1] / lin[2] - 1.0
    print(f"near-mirror's hits on itself, page vs render: mean radiance {100 * rel:+.1f}% (without the hits' windows "
          f"and glints {100 * rel_bare:+.1f}%); the occluders' pass {pass_ms:.0f} ms ({bare_ms:.0f} ms without them)")
    assert abs(rel) < SELF_HIT_MEAN, rel
    assert rel_bare < rel - SELF_HIT_MEAN / 2, (rel_bare, rel)  # the hits' windows are what closes the gap


def test_the_page_draws_a_gltf_asset_with_all_its_maps(browser, tmp_path):
    """A glTF sphere with a base-colour, a normal (no ``TANGENT``: MikkTSpace's rule, its handedness an
    attribute), a metallic-roughness (metal stripes, a roughness ramp: the colour parts' glTF weights, roughness
    levels and the model at every pixel for the sharp lights) and an occlusion map (on the transport's light):
    the page against ``render --spp 1``, to the untextured screenshot's tolerance, on both light sides."""
    from allfreq.bench import textured
    from allfreq.images import write_png_u8
    from allfreq.normalmap import normal_map_from_height

    s = 64
    y, x = (np.mgrid[0:s, 0:s] + 0.5) / s
    mr = np.zeros((s, s, 3), np.uint8)
    mr[..., 2] = np.where((x * 6).astype(int) % 2 == 0, 255, 0)
    mr[..., 1] = np.round(255 * (0.35 + 0.55 * y)).astype(np.uint8)
    write_png_u8(tmp_path / "body.png", textured.feature_texture(s))
    write_png_u8(tmp_path / "nrm.png", normal_map_from_height(textured.bumps_height(s, 4), 0.03))
    write_png_u8(tmp_path / "mr.png", mr)
    write_png_u8(tmp_path / "occ.png", np.repeat(np.round(255 * (0.4 + 0.6 * textured.bumps_height(s, 2)))
                                                 .astype(np.uint8)[..., None], 3, axis=2))
    v, f, n, uv = textured.uv_sphere(16, 32)
    textured.write_gltf(tmp_path / "a.gltf", v, f, n, uv, "body.png",
                        {"normalTexture": ("nrm.png", {}), "metallicRoughnessTexture": ("mr.png", {}),
                         "occlusionTexture": ("occ.png", {"strength": 0.8})})
    out = tmp_path / "a.prt"
    precompute(tmp_path / "a.gltf", out,
               Settings(cube=16, terms=4, keep=64, refine="off", bounces=0, brdf_resolution=16), quiet=True)
    viewer = Viewer(out)
    o = viewer.scene.objects[0]
    assert o.parts is not None and o.parts.roughens and o.frame_texture is not None
    assert viewer.scene.prt.handedness is not None
    url, stop = start_background(viewer)
    try:
        for side in ("server", "page"):
            shot, want, cam, light = _sphere_shot_and_render(browser, url + f"?side={side}", viewer)
            tri = viewer.scene.backend.intersect(np.broadcast_to(cam.origin, (320 * 240, 3)),
                                                 cam.rays().reshape(-1, 3)).tri.reshape(240, 320)
            sphere = tri >= 0
            for dy, dx in ((0, 1), (0, -1), (1, 0), (-1, 0)):
                sphere &= np.roll(sphere, (dy, dx), axis=(0, 1))
            assert sphere.sum() > 0.2 * sphere.size
            diff = np.abs(shot - want).max(axis=-1)[sphere]
            print(f"glTF asset ({side}) vs render: mean {diff.mean():.3f}, p99 {np.percentile(diff, 99):.2f} levels")
            assert diff.mean() < SCREENSHOT_MEAN_LEVELS, diff.mean()
            assert np.percentile(diff, 99) < SCREENSHOT_P99_LEVELS, np.percentile(diff, 99)
    finally:
        stop()
        viewer.close()
