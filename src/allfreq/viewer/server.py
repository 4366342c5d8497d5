"""The viewer's server: a Starlette ASGI app over one open ``.prt`` file, run by uvicorn.

HTTP routes (everything the page needs; nothing else is served, no file is served raw):

- ``GET /`` the page; ``GET /static/NAME`` its ES modules (``viewer.js`` and what it imports) and style sheet
  (from the package).
- ``GET /api/scene`` JSON: objects (vertex and face counts, K, view-map resolution, material), the cube size,
  the environments (the built-ins and the files named on the command line), a default camera.
- ``GET /api/geometry`` binary, for every object: positions, normals, tangents ``(V, 3)`` float32, then the
  triangles ``(F, 3)`` uint32 (indices local to the object), then the coarse triangles ``(F', 3)`` uint32 that
  the page draws during drags when frames are slow (:func:`coarse_faces`: the same vertices, fewer triangles).
- ``GET /api/viewmaps`` binary, for every object: its view maps ``G_k`` ``(K, R, R, 3)`` float32.
- ``GET /api/brdftables`` binary, for every object that takes sharp lights (``"sharp": true`` in the scene JSON;
  split glossy mode): its tabulated BRDF ``(N_HALF, N_DIFF, N_PHI, 3)`` float32 (:mod:`allfreq.brdftable`).
- ``GET /api/visbits`` binary, for the same objects: their vertices' visibility bits ``(V_i, 6 c² / 8)`` uint8
  (conventions.md, "Sharp lights"). The page looks the lights' visibility up in them itself, in the vertex shader,
  so a light update carries only the lights, not ``V × J`` visibilities.
- ``GET /api/texture/{i}/{j}`` texture ``j`` of object ``i`` (``"textures"`` in the scene JSON: role, size,
  colour space, wrap, filter, transform, and ``mul``, what the page multiplies a texel by): a 16-byte header
  (``b"AFT1"``, width u32, height u32, kind u32: 0 RGBA8 sRGB-encoded, 1 RGBA8 linear, 2 RGBA float16) then the
  texels, row 0 first (the image's top). Uploaded once; with ``"uvs": true`` an object's texture coordinates
  ``(V, 2)`` float32 follow its coarse triangles in ``/api/geometry``, with ``"colors": true`` its vertex-colour
  factors ``(V, 3)`` float32 (``allfreq.mesh.Mesh.colors``) follow those, and with a ``"relief"`` whose
  ``"handedness"`` is true its normal map's handedness ``(V,)`` float32 follows last (:mod:`allfreq.normalmap`).
- ``GET /api/env/{i}`` the background cube of environment ``i`` for the page: a 16-byte header
  (``b"AFC1"``, face size u32, scale f32, pad) then ``(6, S, S, 4)`` float16 in the faces' storage order.
- ``GET /api/transport/{i}`` object ``i``'s transport for the page's own light side (its gather pass,
  ``static/gpulight.js``): a 20-byte header (``b"AFX1"``, V, K, N, flags u32: 1 q8 values, 2 bounce tint) then
  the indices ``(V, K, N)`` uint16, the values ``(V, K, N)`` as stored (float16 bits, or int8 padded to 4 bytes and
  followed by the q8 scales ``(V, K)`` float32), then with flag 2 the tint ``(V, K, 3)`` float16 (as the file
  holds it). A compressed
  object (``--compress cpca``, :mod:`allfreq.compress`) has a 28-byte header (``b"AFX2"``, V, K, C clusters,
  B + 1 vectors, J coefficients, flags u32: 2 bounce tint) then the cluster labels ``(V,)`` uint32, the weights
  ``(V, K, B)`` float16 bits (padded to 4 bytes), the vectors' indices ``(C, K, B + 1, J)`` uint16 and values as
  float16 bits (padded to 4 bytes), then with flag 2 the tint ``(V, K, 3)`` float16. 409 when an index needs more
  than 16 bits (the page then relights through the server).
- ``GET /api/weights/{i}`` compressed object ``i``'s labels and weights, for a page that relights through the
  server and sums them itself (a light request with ``"clusters": true``): a 24-byte header (``b"AFW2"``, V, K,
  C, B, flags u32: 2 tint) then the labels ``(V,)`` uint32, the 8-bit weights ``q (V, K, B)`` int8 (padded to 4
  bytes; :meth:`allfreq.compress.CPCA.weights_q8`: each cluster's scales are folded into the light projections the
  frames carry, :func:`allfreq.viewer.protocol.pack_projections`), then with flag 2 the tint ``(V, K, 3)`` float16 (only
  where it varies by vertex: ``"halves": 2``).
- ``GET /api/lightbase/{i}`` environment ``i``'s base cubes for the page's own light change (:meth:`Viewer.light_base`,
  ``static/envlight.js``): fetched once per environment, every light change then made in the page.
- ``GET /api/occluders`` the bounce inside the near-mirrors' windows (``"occluders"`` in the scene JSON; 404
  where it has none): a 16-byte header (``b"AFO1"``, the cube's face size ``o``, the objects ``W``, the scene's
  triangles ``F``, u32), then for each object of ``"occluders"["objects"]`` its vertices' rays along the ``6 o²``
  texel centres (:meth:`allfreq.relight.PRTScene.occluders`), two u32 a ray: the hit triangle + 1 (0: none) and
  the barycentrics ``u | v << 16`` (uint16 each, :func:`allfreq.viewside.bary16`), vertex-major, then the
  scene's triangles ``(F, 3)`` u32 (scene-wide vertex indices: ``"vertex_start"`` of each object).
- ``WS /ws`` light and reference requests (:mod:`allfreq.viewer.protocol`); a light request with
  ``"side": "page"`` is answered with the lights alone (kind 4), not the relit ``t``.

Relighting runs in one worker thread (the numba kernels use both cores already), the reference in another, so
the event loop never blocks and several tabs are served at once. Per connection, a request that arrives while
the previous one of its kind is being computed replaces any request still waiting: the latest wins, the
superseded ones are dropped (and counted in the next frame's header), so the view never lags by a queue.
"""

from __future__ import annotations

import asyncio
import json
import logging
import socket
import struct
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from importlib import resources
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import numpy as np
from starlette.websockets import WebSocketDisconnect

from .. import compress, cubemap, envmap, normalmap, relight, viewside
from .. import lights as lights_mod
from ..errors import AllfreqError, InputError
from ..images import srgb_to_linear
from ..sharp import anisotropic
from ..texture import has_vertex_colours
from . import protocol
from .protocol import KIND_INSET, KIND_REFERENCE, KIND_TRANSFER, Limits, ProtocolError

_log = logging.getLogger("allfreq.viewer")

__all__ = ["Viewer", "serve", "start_background", "BUILTIN_ENVIRONMENTS", "BACKGROUND_SIZE"]

#: Built-in environments offered after the files named on the command line.
BUILTIN_ENVIRONMENTS = ("builtin:studio", "builtin:sky", "builtin:uniform", "builtin:point")
#: Face size of the background cube texture sent to the page.
BACKGROUND_SIZE = 256
#: Frames larger than this close the connection (uvicorn's limit); frames between
#: :data:`protocol.MAX_MESSAGE_BYTES` and this get an error reply and the connection stays open.
WS_MAX_SIZE = 1 << 20
#: Progress messages of a reference are sent at most this often (seconds).
PROGRESS_INTERVAL = 0.1
#: The page's files: its ES modules (viewer.js imports the others; no build step) and its style sheet.
STATIC_FILES = {"viewer.js": "text/javascript", "shaders.js": "text/javascript", "gl.js": "text/javascript",
                "gpulight.js": "text/javascript", "envlight.js": "text/javascript",
                "protocol.js": "text/javascript", "camera.js": "text/javascript",
                "controls.js": "text/javascript", "viewer.css": "text/css"}


class Cancelled(Exception):
    """A reference computation superseded by a newer request or cancelled by the client."""


def light_rotation(yaw: float, pitch: float) -> np.ndarray:
    """The viewer's light rotation: ``R = R_x(pitch) · R_y(yaw)`` (yaw about +Y first, then pitch about +X)."""
    return envmap.rotation_matrix("x", pitch) @ envmap.rotation_matrix("y", yaw)


#: The coarse mesh drawn during drags where frames are slow keeps about this fraction of an object's vertices.
COARSE_FRACTION = 0.15


def coarse_faces(vertices: np.ndarray, faces: np.ndarray, fraction: float = COARSE_FRACTION) -> np.ndarray:
    """Triangles of a vertex-clustered copy of a mesh that reuses the mesh's own vertices, ``(F', 3)``.

    Vertices are grouped on a uniform grid; each group is represented by one of its vertices (so the page draws
    the coarse triangles with the same attribute buffers: positions, frames and ``t``). Triangles that collapse
    are dropped, and so are duplicates. The grid is refined until about ``fraction`` of the vertices remain.
    """
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    extent = float((hi - lo).max()) or 1.0
    target = max(4, int(fraction * vertices.shape[0]))
    cells = 8
    while True:
        key = np.floor((vertices - lo) / (extent / cells)).astype(np.int64)
        flat = (key[:, 0] * (cells + 1) + key[:, 1]) * (cells + 1) + key[:, 2]
        _, first, inverse = np.unique(flat, return_index=True, return_inverse=True)
        if first.size >= target or cells >= 4096:
            break
        cells = int(cells * 1.25) + 1
    f = first[inverse.reshape(-1)][faces]
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
    _, keep = np.unique(np.sort(f, axis=1), axis=0, return_index=True)
    return f[np.sort(keep)]


#: The bytes of the windows' occluder rays the page downloads and holds (``/api/occluders``): past this the page's
#: cube is coarser than render's (:func:`allfreq.viewside.occluder_cube`). At render's 6 × 12 × 12 a near-mirror
#: vertex is 6.9 KB (the demo's 36,000-vertex knot: 249 MB); within 64 MiB the demo's knot takes 6 × 6 × 6
#: (62 MB), a 9,700-vertex object 6 × 12 × 12. Over a floor the cube hardly matters (the blob of docs/glossy.md,
#: against Mitsuba: 3.2% at 4 × 4, 3.1% at 8 × 8); a mirror that sees itself needs the finer one: issue 42's
#: torus (14,400 vertices), the page against render, −3.4% at 6 × 6 (32 MiB until 2026-12-25), +0.3% at 8 × 8,
#: −0.2% at 10 × 10, −0.0% at render's 12 × 12.
PAGE_OCCLUDER_BYTES = 64 << 20
#: ... the coarsest cube the page takes (6 × 2 × 2: 192 bytes a vertex), and the most bytes it takes at all: past
#: them it leaves the windows' bounce out (the scene JSON's ``"occluders"`` says why), as before 2026-12-25.
PAGE_OCCLUDER_LEAST = 2
PAGE_OCCLUDER_MAX_BYTES = 128 << 20


class Viewer:
    """The state the server shares between connections: the scene, the environments and the worker threads.

    Parameters
    ----------
    prt : path
        The ``.prt`` file to view.
    environments : list of str
        Environment files (or ``builtin:`` names) offered first; the built-ins follow.
    scene : PRTScene, optional
        ``prt`` already opened (the notebook's ``scene.show()``); default: opened here.
    """

    def __init__(self, prt: str | Path, environments: list[str] | tuple[str, ...] = (),
                 scene: relight.PRTScene | None = None) -> None:
        self.path = Path(prt)
        self.scene = scene if scene is not None else relight.load(self.path)
        self.n = self.scene.n
        specs = list(environments) + [b for b in BUILTIN_ENVIRONMENTS if b not in environments]
        # load every environment now: a bad file is a one-line error before the server starts
        self.environments = [(str(s), envmap.load(s)) for s in specs]
        meta = self.scene.prt.attrs.get("scene", {})
        if meta.get("environment"):  # the scene's own light comes first (a Mitsuba envmap, a TOML [environment])
            from ..scene import SceneEnvironment

            own = SceneEnvironment.from_dict(meta["environment"])
            self.environments.insert(0, (f"scene: {own.describe()}", own.load()))
        self.views = list(meta.get("views", []))
        ks = [o.terms for o in self.scene.objects]
        self.limits = Limits(len(self.environments), max(ks), 6 * self.n * self.n)
        self.relight_pool = ThreadPoolExecutor(1, thread_name_prefix="allfreq-relight")
        self.reference_pool = ThreadPoolExecutor(1, thread_name_prefix="allfreq-reference")
        self._env_lock = threading.Lock()  # environments cache their cubes; build them one thread at a time
        self._backgrounds: dict[int, bytes] = {}
        self._geometry: bytes | None = None
        self._coarse: list[np.ndarray] | None = None
        self._viewmaps: bytes | None = None
        self._occluders: bytes | None = None
        self.closed = False

    # ---------------------------------------------------------------------------------------- static data
    def scene_info(self) -> dict[str, Any]:
        from ..render import VIEW_ASPECT, default_camera

        p = self.scene.prt
        if self.views:  # the scene's first view (a Mitsuba sensor, a glTF camera) is the starting one
            v = self.views[0]
            o, f = np.asarray(v["origin"], float), np.subtract(v["target"], v["origin"])
            f = f / np.linalg.norm(f)
            # orbit about the point on the line of sight nearest the scene's centre (a view's target may be 1 away)
            lo, hi = p.vertices.min(axis=0), p.vertices.max(axis=0)
            dist = max(float(np.dot(0.5 * (lo + hi) - o, f)), 0.1 * float(np.linalg.norm(hi - lo)))
            camera = {"origin": o.tolist(), "target": (o + dist * f).tolist(), "up": [0.0, 1.0, 0.0],
                      "fov": float(v["fov"])}
        else:
            # the page keeps the horizontal field of view: framed for canvases up to VIEW_ASPECT wide
            cam = default_camera(p.vertices, 40.0, (round(480 * VIEW_ASPECT), 480))
            camera = {"origin": cam.origin.tolist(), "target": cam.target.tolist(), "up": [0.0, 1.0, 0.0],
                      "fov": 40.0}
        lo, hi = p.vertices.min(axis=0), p.vertices.max(axis=0)
        occluders = self.occluder_info()
        objects = []
        for i, (o, coarse, window) in enumerate(zip(self.scene.objects, self.coarse(), self.scene.lobe_windows(),
                                                    strict=True)):
            a, b = o.meta["vertex_range"]
            fa, fb = o.meta["face_range"]
            vm = o.factorization.view_maps
            objects.append({"name": o.meta.get("name", "object"), "vertices": int(b - a), "faces": int(fb - fa),
                            "vertex_start": int(a),
                            "coarse_faces": int(coarse.shape[0]),
                            "k": o.terms, "resolution": int(vm.shape[1]),
                            # --compress cpca: what the page's two passes hold (gpulight.js), else null
                            "cpca": None if o.cpca is None else {
                                "clusters": o.cpca.clusters, "basis": int(o.cpca.weights.shape[2]),
                                "keep": int(o.cpca.basis_index.shape[3]),
                                # the halves of a light change's projections (server side, "clusters"): 1 where
                                # the bounce folds into the direct half (compress.fold), 2 where the tint varies
                                "halves": self.scene.cluster_halves(i)},
                            "material": o.meta.get("material", {}), "sharp": bool(o.sharp),
                            "table": list(o.brdf_table.shape[:3]) if o.sharp else None,
                            "vis_cube": int(p.settings.get("vis_cube", 0)) if o.sharp else 0,
                            # --glossy lobe: the window the page shades per pixel (viewside.shade_lobe), radians
                            "lobe_window": window, "lobe_alpha": viewside.lobe_alpha(o.brdf_table) if window else 0.0,
                            "lobe_samples": viewside.LOBE_SAMPLES, "lobe_lod_bias": viewside.LOBE_LOD_BIAS,
                            # the view maps along the normal, G_k(n) (K, 3): how the windows' occluders see it
                            "g_normal": None if occluders is None else self.scene._g_at_normal(
                                i, np.ascontiguousarray(vm, dtype=np.float32)).tolist(),
                            "parts": _parts_info(o),
                            # an anisotropic rough conductor's sharp lights: its model per point, not its table
                            "model": _anisotropic_model(o) if o.sharp and o.parts is None else None,
                            "uvs": bool(o.textures) and p.uvs is not None,
                            "colors": has_vertex_colours(p.colors, a, b),
                            "relief": _relief_info(o, p),
                            "textures": [_texture_info(t) for t in o.textures] if p.uvs is not None else []})
        cross = cubemap.CROSS_CELLS["hcross"]
        return {"file": self.path.name, "cube": self.n, "keep": int(self.scene.objects[0].index.shape[2]),
                "objects": objects, "max_k": self.limits.max_k, "max_terms": self.limits.max_terms,
                "bounce": bool(self.scene.has_bounce),
                "cross": {"grid": list(cross["grid"]), "faces": [[int(x) for x in cross[f]] for f in range(6)]},
                "environments": [name for name, _ in self.environments],
                "camera": camera,
                "bounds": [lo.tolist(), hi.tolist()], "max_message_bytes": protocol.MAX_MESSAGE_BYTES,
                # normal and bump maps: allfreq.normalmap.tail_factor's table (Mitsuba's convention), and the
                # frames carry the lights' moments (protocol: "moments")
                "relief": self.relief,
                "tail_factor": normalmap._tail_table().tolist() if self.relief else [],
                "occluders": occluders}

    def coarse(self) -> list[np.ndarray]:
        """Each object's coarse triangles (:func:`coarse_faces`), local vertex indices."""
        if self._coarse is None:
            p = self.scene.prt
            self._coarse = []
            for o in self.scene.objects:
                a, b = o.meta["vertex_range"]
                fa, fb = o.meta["face_range"]
                self._coarse.append(coarse_faces(p.vertices[a:b], p.faces[fa:fb] - a))
        return self._coarse

    def geometry(self) -> bytes:
        if self._geometry is None:
            p = self.scene.prt
            parts = []
            for o, coarse in zip(self.scene.objects, self.coarse(), strict=True):
                a, b = o.meta["vertex_range"]
                fa, fb = o.meta["face_range"]
                parts += [np.ascontiguousarray(x[a:b], dtype="<f4").tobytes()
                          for x in (p.vertices, p.normals, p.tangents)]
                parts.append(np.ascontiguousarray(p.faces[fa:fb] - a, dtype="<u4").tobytes())
                parts.append(np.ascontiguousarray(coarse, dtype="<u4").tobytes())
                if o.textures and p.uvs is not None:
                    parts.append(np.ascontiguousarray(p.uvs[a:b], dtype="<f4").tobytes())
                if has_vertex_colours(p.colors, a, b):
                    parts.append(np.ascontiguousarray(p.colors[a:b], dtype="<f4").tobytes())
                info = _relief_info(o, p)
                if info is not None and info["handedness"]:
                    parts.append(np.ascontiguousarray(p.handedness[a:b], dtype="<f4").tobytes())
            self._geometry = b"".join(parts)
        return self._geometry

    def occluder_info(self) -> dict[str, Any] | None:
        """What the page's windows meet where their bits say blocked (``"occluders"`` in the scene JSON): the face
        size of the rays' cube (render's, :meth:`allfreq.relight.PRTScene.occluder_cube`, or coarser where the
        table would pass :data:`PAGE_OCCLUDER_BYTES`), the objects with a window in ``/api/occluders``' order, and
        the payload's bytes; None where the file has no bounce or no object a window."""
        windows = [i for i, w in enumerate(self.scene.lobe_windows()) if w > 0]
        if not windows or not self.scene.has_bounce:
            return None
        count = self.scene.near_mirror_vertices()
        n = min(self.scene.occluder_cube(), viewside.occluder_cube(count, PAGE_OCCLUDER_BYTES, PAGE_OCCLUDER_LEAST))
        table = 8 * 6 * n * n * count
        if table > PAGE_OCCLUDER_MAX_BYTES:
            return {"cube": 0, "objects": [], "bytes": 0,
                    "note": f"the windows' occluder rays of {count:,} vertices would be {table / 2**20:.0f} MiB "
                            f"at 6 × {n} × {n} (the page takes {PAGE_OCCLUDER_MAX_BYTES >> 20} MiB at most)"}
        return {"cube": n, "objects": windows, "bytes": 16 + 12 * int(self.scene.prt.faces.shape[0]) + table,
                "hits": self._hit_windows(windows), "note": ""}

    def _hit_windows(self, windows: list[int]) -> list[dict[str, Any] | None]:
        """Per windowed object (``"hits"`` of ``"occluders"``): what its rays' hits on itself take beyond their tail,
        as render's (:meth:`allfreq.relight.PRTScene._hit_windows`): its window's albedo by ``cos θ``
        (``WINDOW_ALBEDO_BINS × 3``) and the mip level of its lobe (``lod``); None where render takes none."""
        hw = self.scene._hit_windows() if relight.HIT_WINDOWS else None
        out: list[dict[str, Any] | None] = []
        for i in windows:
            a = int(self.scene.objects[i].meta["vertex_range"][0])
            row = int(hw.row[a]) if hw is not None else -1
            if row < 0:
                out.append(None)
                continue
            slot = int(hw.slot[row])
            out.append({"albedo": np.asarray(hw.albedo[slot], np.float64).round(6).tolist(),
                        "lod": float(hw.lod[slot])})
        return out

    def occluders(self) -> bytes:
        """``/api/occluders`` (the module docstring): the windowed objects' occluder rays, cast once (a few
        seconds for tens of thousands of vertices), and the scene's triangles."""
        info = self.occluder_info()
        if info is None or not info["objects"]:
            raise ValueError("the file has no bounce inside a window the page takes")
        if self._occluders is None:
            n = info["cube"]
            faces = self.scene.prt.faces
            parts = [struct.pack("<4sIII", b"AFO1", n, len(info["objects"]), int(faces.shape[0]))]
            for i in info["objects"]:
                tri, u, v, _ = self.scene._occluder_hits(i, n)
                rays = np.empty(tri.shape + (2,), dtype="<u4")
                rays[..., 0] = (tri.astype(np.int64) + 1).astype(np.uint32)
                rays[..., 1] = u.astype(np.uint32) | (v.astype(np.uint32) << 16)
                parts.append(rays.tobytes())
            parts.append(np.ascontiguousarray(faces, dtype="<u4").tobytes())
            self._occluders = b"".join(parts)
        return self._occluders

    def brdf_tables(self) -> bytes:
        """Every object with sharp lights' tabulated BRDF ``(N_HALF, N_DIFF, N_PHI, 3)``, or its colour parts'
        tables as ``(N_HALF, P, N_DIFF, N_PHI, 3)``: one table of ``P N_DIFF`` θd rows, part after part (gl.js
        tableTexture, shaders.js brdf)."""
        return b"".join(np.ascontiguousarray(o.brdf_table if o.part_tables is None else
                                             np.moveaxis(o.part_tables, 0, 1), dtype="<f4").tobytes()
                        for o in self.scene.objects if o.sharp)

    def vis_bits(self) -> bytes:
        return b"".join(np.ascontiguousarray(o.visibility, dtype=np.uint8).tobytes() for o in self.scene.objects
                        if o.sharp)

    def viewmaps(self) -> bytes:
        if self._viewmaps is None:
            # an object of colour parts with the split tail: every part's view maps, part after part
            self._viewmaps = b"".join(np.ascontiguousarray(
                o.factorization.view_maps if o.parts is None or o.parts.tail != "split"
                else o.factorization.part_view_maps, dtype="<f4").tobytes() for o in self.scene.objects)
        return self._viewmaps

    def background(self, i: int) -> bytes:
        """Environment ``i`` on a ``6 × S × S`` cube as RGBA float16 with its scale (see the module docstring)."""
        if i not in self._backgrounds:
            with self._env_lock:
                # what a ray that misses sees (render's background, Mitsuba's envmap): the map's bilinear
                # radiance, 2 × 2 supersampled per texel. The area-filtered lighting cube of a lat-long map was
                # sampled too coarsely near the poles for display and showed vertical streaks on smooth skies.
                d = cubemap.texel_directions(2 * BACKGROUND_SIZE)
                rad = np.asarray(self.environments[i][1].radiance(d), dtype=np.float32)
                cube = rad.reshape(6, BACKGROUND_SIZE, 2, BACKGROUND_SIZE, 2, 3).mean(axis=(2, 4))
            scale, (rgb,) = protocol.half_payload([cube])
            rgba = np.ones(cube.shape[:-1] + (4,), dtype="<f2")
            rgba[..., :3] = rgb
            self._backgrounds[i] = struct.pack("<4sIfI", b"AFC1", BACKGROUND_SIZE, scale, 0) + rgba.tobytes()
        return self._backgrounds[i]

    # ---------------------------------------------------------------------------------------- compute
    def lighting(self, msg: dict[str, Any]) -> relight.Lighting:
        base = self.environments[msg["env"]][1]
        return relight.Lighting(base, msg["terms"], light_rotation(msg["yaw"], msg["pitch"]))

    def warm_up(self) -> None:
        """One relight, so that the column layout is built and the kernels are loaded before the first client."""
        self.transfer_frames({"seq": 0, "env": 0, "yaw": 0.0, "pitch": 0.0, "terms": min(200, self.limits.max_terms),
                              "k": self.limits.max_k, "inset": False}, 0)

    def transfer_frames(self, msg: dict[str, Any], dropped: int) -> list[bytes]:
        """Relight for a validated ``light`` message: the transfer frame, and the inset frame if asked."""
        t0 = time.perf_counter()
        light = self.lighting(msg)
        if msg.get("side") == "page":
            frames = [self.light_frame(msg, light, dropped, t0)]
            if msg["inset"]:
                frames.append(self.inset_frame(msg, light))
            return frames
        with self._env_lock:  # the environments' cube caches are shared between threads
            self.scene.prepare(light)  # every cube the relight meets, the blurred one included, in one pass
            sparse = light.sparse(self.n) if msg["inset"] else None
        # the page looks the sharp lights' visibility up in the bits; with "clusters" it holds the compressed
        # objects' 8-bit weights and sums them itself, so they are sent as their projections in 8 bits (compress.fold,
        # compress.quantize_projections: 0.97 MB at 1M vertices where t is 24 MB)
        clusters = bool(msg.get("clusters")) and any(o.cpca is not None for o in self.scene.objects)
        tr = self.scene.relight(light, terms=msg["k"], visibility=False, clusters=clusters)
        arrays = tr.t if not clusters else [
            t if p is None else protocol.pack_projections(*compress.quantize_projections(p, o.cpca.weight_scales()))
            for t, p, o in zip(tr.t, tr.projections, self.scene.objects, strict=True)]
        lights = (np.zeros((0, 3)), np.zeros((0, 3))) if not tr.sharp_count else (tr.light_dirs, tr.light_power)
        frames = [protocol.pack_frame(KIND_TRANSFER, msg["seq"], arrays, len(tr.t), msg["k"], dropped=dropped,
                                      started=t0, kernel_ms=1e3 * tr.seconds, terms=tr.light_terms,
                                      rotation=light.rotation, lights=lights, smooth=tr.smooth,
                                      moments=self.moments(light, tr.sharp_count > 0))]
        if msg["inset"]:
            frames.append(self.inset_frame(msg, light, sparse))
        return frames

    def inset_frame(self, msg: dict[str, Any], light, sparse=None) -> bytes:
        """The M-term light as a cube cross (kind 2)."""
        if sparse is None:
            with self._env_lock:
                sparse = light.sparse(self.n)
        cross = cubemap.cube_to_cross(sparse.to_cube(), "hcross")
        return protocol.pack_frame(KIND_INSET, msg["seq"], [cross], cross.shape[1], cross.shape[0],
                                   terms=sparse.terms, rotation=light.rotation)

    def light_frame(self, msg: dict[str, Any], light, dropped: int, t0: float) -> bytes:
        """The lights the page's gather pass meets (kind 4: ``"side": "page"``), as :meth:`PRTScene.relight` would
        meet them: the whole environment for objects without sharp lights, its smooth rest for those with them,
        the blurred light for bounce coefficients (each None where no object needs it)."""
        objs = self.scene.objects
        with self._env_lock:
            sharp = self.scene.prepare(light)
            whole = light.sparse(self.n) if any(sharp is None or not o.sharp for o in objs) else None
            smooth = light.sparse_smooth(self.n) if sharp is not None and any(o.sharp for o in objs) else None
            blurred = light.sparse_bounce(self.n) if self.scene.has_bounce else None
        sharp_arrays = None if sharp is None else (sharp.directions, sharp.power)
        with self._env_lock:  # --glossy lobe: the smooth light on the bits' cube, as relight makes it
            lobe = self.scene.lobe_light(light, sharp)
        moments = self.moments(light, sharp is not None)
        return protocol.pack_light_frame(msg["seq"], self.n, [whole, smooth, blurred], dropped=dropped, started=t0,
                                         kernel_ms=1e3 * (time.perf_counter() - t0),
                                         terms=min(light.terms, 6 * self.n * self.n), rotation=light.rotation,
                                         sharp=sharp_arrays, smooth=lobe, moments=moments)

    @property
    def relief(self) -> bool:
        """Whether an object has a normal or bump map the page applies (:func:`_relief_info`)."""
        p = self.scene.prt
        return any(_relief_info(o, p) is not None for o in self.scene.objects)

    def moments(self, light, sharp: bool) -> np.ndarray | None:
        """``(2, 10, 3)`` the moments (:func:`allfreq.normalmap.sparse_moments`) of the whole M-term light and of
        its smooth rest (the whole again without sharp lights), where an object has a normal or bump map; else
        None."""
        if not self.relief:
            return None
        with self._env_lock:
            whole = normalmap.sparse_moments(light.sparse(self.n))
            rest = normalmap.sparse_moments(light.sparse_smooth(self.n)) if sharp else whole
        return np.stack([whole, rest])

    def light_base(self, i: int) -> bytes:
        """Environment ``i``'s base cubes for the page's own light change (``/api/lightbase/{i}``,
        ``static/envlight.js``): what :meth:`allfreq.relight.Lighting.prepare` resamples, made once.

        A 32-byte header (``b"AFB1"``, n, F, s, flags u32: 1 smooth rest, 2 blurred; J, bounce terms, pad), the
        environment's own rotation (3×3 float64; a scene's envmap may turn its image), its fine cube
        ``(6, F, F, 3)`` float32 (F = :data:`allfreq.envmap.ROTATION_FINE` × n, at most 256), with flag 1 the
        smooth rest's fine cube (the environment less its sharp lights, where an object takes them), with flag 2
        the blurred cube ``(6, n, n, 3)`` the bounce coefficients meet, then the sharp lights' directions and
        powers ``(J, 3)`` float32 each, in the environment's frame (before the light rotation).
        """
        env = self.environments[i][1]
        light = relight.Lighting(env)  # the defaults the server's own light changes use (Viewer.lighting)
        n = self.n
        big = min(envmap.CUBE_SIZES[-1], envmap.ROTATION_FINE * n)
        rotated = isinstance(env, envmap.RotatedEnvironment)
        src, pre = (env.base, env.matrix) if rotated else (env, np.eye(3))
        with self._env_lock:
            parts = [np.ascontiguousarray(pre, dtype="<f8").tobytes(),
                     np.ascontiguousarray(src.to_cube(big), dtype="<f4").tobytes()]
            flags, dirs, power = 0, np.zeros((0, 3)), np.zeros((0, 3))
            if any(o.sharp for o in self.scene.objects) and light.sharp_lights:
                sharp = lights_mod.extract_cached(env, light.sharp_lights, self.scene.light_split)
                if sharp.count:
                    flags |= 1
                    dirs, power = sharp.directions, sharp.power
                    parts.append(np.ascontiguousarray(sharp.smooth.to_cube(big), dtype="<f4").tobytes())
            if self.scene.has_bounce and light.bounce_blur > 0:
                flags |= 2
                parts.append(np.ascontiguousarray(src.blurred(n, light.bounce_blur), dtype="<f4").tobytes())
        parts += [np.ascontiguousarray(dirs, dtype="<f4").tobytes(), np.ascontiguousarray(power, dtype="<f4").tobytes()]
        head = struct.pack("<4s7I", b"AFB1", n, big, envmap.ROTATION_SAMPLES, flags, dirs.shape[0],
                           light.bounce_terms, 0)
        return head + b"".join(parts)

    def transport(self, i: int) -> bytes:
        """Object ``i``'s transport for the page's gather pass (``/api/transport/{i}``, the module docstring)."""
        o = self.scene.objects[i]
        if o.cpca is not None:
            return _cpca_payload(o)
        v, k, n = o.index.shape
        q8 = o.value.dtype == np.int8
        flags = (1 if q8 else 0) | (2 if o.tint is not None else 0)
        parts = [b"AFX1", struct.pack("<IIII", v, k, n, flags),
                 np.ascontiguousarray(o.index, dtype="<u2").tobytes(),
                 np.ascontiguousarray(o.value.view(np.uint8) if q8 else o.value.view("<u2")).tobytes()]
        if q8:
            pad = (-o.value.size) % 4  # the float32 arrays after the int8 values stay 4-byte aligned
            parts += [b"\0" * pad, np.ascontiguousarray(o.scale, dtype="<f4").tobytes()]
        if o.tint is not None:
            parts.append(np.ascontiguousarray(o.tint, dtype="<f2").tobytes())
        return b"".join(parts)

    def weights(self, i: int) -> bytes:
        """Compressed object ``i``'s labels and weights for the page that sums them on the server side
        (``/api/weights/{i}``, the module docstring)."""
        o = self.scene.objects[i]
        cp = o.cpca
        v, k, b = cp.weights.shape
        two = self.scene.cluster_halves(i) == 2
        raw = cp.weights_q8().tobytes()
        parts = [b"AFW2", struct.pack("<IIIII", v, k, cp.clusters, b, 2 if two else 0),
                 np.ascontiguousarray(cp.labels(), dtype="<u4").tobytes(), raw + b"\0" * (-len(raw) % 4)]
        if two:
            parts.append(np.ascontiguousarray(o.tint, dtype="<f2").tobytes())
        return b"".join(parts)

    def reference_frame(self, msg: dict[str, Any], progress) -> bytes:
        """The brute-force frame (:func:`allfreq.render.reference`, per pixel) for a ``reference`` message."""
        from ..render import Camera, reference

        t0 = time.perf_counter()
        c = msg["camera"]
        cam = Camera.look_at(c["origin"], c["target"], c["up"], c["fov"], (msg["width"], msg["height"]))
        light = self.lighting(msg)
        with self._env_lock:
            light.cube(msg["cube"])  # builds (and caches) the base cube the rotation samples
        img = reference(self.scene, cam, light, cube=msg["cube"], per_pixel=True, light_rays=0,
                        background=msg["background"], spp=1,
                        quiet=True, progress=progress)
        return protocol.pack_frame(KIND_REFERENCE, msg["seq"], [img], img.shape[1], img.shape[0], started=t0,
                                   rotation=light.rotation)

    # ---------------------------------------------------------------------------------------- app
    def app(self, token: str | None = None):
        """The Starlette application; with ``token``, behind :class:`allfreq.viewer.access.TokenGuard`."""
        from starlette.applications import Starlette
        from starlette.responses import JSONResponse, Response
        from starlette.routing import Route, WebSocketRoute

        static = resources.files("allfreq.viewer") / "static"
        page = (static / "index.html").read_bytes()
        files = {name: (static / name).read_bytes() for name in STATIC_FILES}
        nocache = {"Cache-Control": "no-store"}

        async def index(request):
            return Response(page, media_type="text/html", headers=nocache)

        async def static_file(request):
            name = request.path_params["name"]
            if name not in files:
                return Response("not found", status_code=404)
            return Response(files[name], media_type=STATIC_FILES[name], headers=nocache)

        async def scene(request):
            return JSONResponse(self.scene_info())

        async def geometry(request):
            return Response(self.geometry(), media_type="application/octet-stream")

        async def viewmaps(request):
            return Response(self.viewmaps(), media_type="application/octet-stream")

        async def brdftables(request):
            return Response(self.brdf_tables(), media_type="application/octet-stream")

        async def visbits(request):
            return Response(self.vis_bits(), media_type="application/octet-stream")

        async def occluders(request):
            if not (self.occluder_info() or {}).get("objects"):
                return Response("no bounce inside a window", status_code=404)
            data = await asyncio.get_running_loop().run_in_executor(None, self.occluders)
            return Response(data, media_type="application/octet-stream")

        async def texture(request):
            i, j = request.path_params["i"], request.path_params["j"]
            objs = self.scene.objects
            if not (0 <= i < len(objs) and 0 <= j < len(objs[i].textures)):
                return Response("no such texture", status_code=404)
            return Response(_texture_payload(objs[i].textures[j]), media_type="application/octet-stream")

        async def transport(request):
            i = request.path_params["i"]
            if not 0 <= i < len(self.scene.objects):
                return Response("no such object", status_code=404)
            if int(self.scene.objects[i].stored_index.max(initial=0)) > 0xFFFF:
                return Response("transport indices past 16 bits: the page relights through the server",
                                status_code=409)
            data = await asyncio.get_running_loop().run_in_executor(None, self.transport, i)
            return Response(data, media_type="application/octet-stream")

        async def weights(request):
            i = request.path_params["i"]
            if not 0 <= i < len(self.scene.objects) or self.scene.objects[i].cpca is None:
                return Response("no such compressed object", status_code=404)
            data = await asyncio.get_running_loop().run_in_executor(None, self.weights, i)
            return Response(data, media_type="application/octet-stream")

        def per_environment(make):
            """A route over environment ``i``: ``make(i)`` in a worker thread, 404 for no such environment."""
            async def route(request):
                i = request.path_params["i"]
                if not 0 <= i < len(self.environments):
                    return Response("no such environment", status_code=404)
                data = await asyncio.get_running_loop().run_in_executor(None, make, i)
                return Response(data, media_type="application/octet-stream")
            return route

        env, lightbase = per_environment(self.background), per_environment(self.light_base)

        async def ws(websocket):
            origin = websocket.headers.get("origin")
            if origin is not None and urlsplit(origin).netloc != websocket.headers.get("host"):
                await websocket.close(code=1008)  # a page from another site may not drive the viewer
                return
            await websocket.accept()
            await _Connection(self, websocket).run()

        routes = [Route("/", index), Route("/static/{name}", static_file), Route("/api/scene", scene),
                  Route("/api/geometry", geometry), Route("/api/viewmaps", viewmaps),
                  Route("/api/brdftables", brdftables), Route("/api/visbits", visbits),
                  Route("/api/env/{i:int}", env), Route("/api/texture/{i:int}/{j:int}", texture),
                  Route("/api/transport/{i:int}", transport), Route("/api/weights/{i:int}", weights),
                  Route("/api/lightbase/{i:int}", lightbase), Route("/api/occluders", occluders),
                  WebSocketRoute("/ws", ws)]
        app = Starlette(routes=routes)
        if token is None:
            return app
        from .access import TokenGuard

        return TokenGuard(app, token)

    def close(self) -> None:
        self.closed = True
        self.relight_pool.shutdown(wait=False, cancel_futures=True)
        self.reference_pool.shutdown(wait=False, cancel_futures=True)


def _cpca_payload(o) -> bytes:
    """A compressed object's ``/api/transport/{i}`` payload (``b"AFX2"``, the module docstring)."""
    cp = o.cpca
    v, k, b = cp.weights.shape
    c, _, b1, j = cp.basis_index.shape

    def padded(a: np.ndarray) -> bytes:
        raw = np.ascontiguousarray(a).tobytes()
        return raw + b"\0" * (-len(raw) % 4)

    parts = [b"AFX2", struct.pack("<IIIIII", v, k, c, b1, j, 2 if o.tint is not None else 0),
             np.ascontiguousarray(cp.labels(), dtype="<u4").tobytes(), padded(cp.weights.view("<u2")),
             np.ascontiguousarray(cp.basis_index, dtype="<u2").tobytes(), padded(cp.basis_value.view("<u2"))]
    if o.tint is not None:
        parts.append(np.ascontiguousarray(o.tint, dtype="<f2").tobytes())
    return b"".join(parts)


def _parts_info(o) -> dict | None:
    """What the page needs of an object's colour parts (:class:`allfreq.brdf.parts.ColourParts`): the weights'
    recipes as arrays (``code``: the colour term's and the blend term's index in
    :data:`allfreq.brdf.parts.COLOUR_TERMS` / ``MIX_TERMS``), the material's own colour, the weights there
    (``nominal``: a drag's per-vertex preview) and the tail; None without parts."""
    from ..brdf.parts import COLOUR_TERMS, MIX_TERMS

    cp = o.parts
    if cp is None:
        return None
    return {"count": len(cp), "tail": cp.tail, "colour": cp.colour.tolist(),
            "kappa": [list(w.kappa) for w in cp.weights], "fbar": [float(w.fbar) for w in cp.weights],
            "code": [[COLOUR_TERMS.index(w.colour), MIX_TERMS.index(w.mix)] for w in cp.weights],
            "nominal": cp.nominal.tolist(), "mix": float(cp.mix),
            # glTF's roughness per pixel: each weight's hat (lo, at, hi; at −1: none), the material's roughness,
            # and the sharp lights then evaluated from the model, from one (the material's) table
            "rough": [list(w.rough) if w.rough is not None else [0.0, -1.0, 0.0] for w in cp.weights],
            "rough_nominal": float(cp.rough), "roughens": bool(cp.roughens), **_sharp_model(o),
            "tables": len(cp) if o.part_tables is not None else 1}


def _sharp_model(o) -> dict:
    """Which model the page's sharp lights evaluate where the roughness varies per pixel (shaders.js
    ``SHARP_MODEL``: 1 glTF's pbr, 2 / 3 a GGX / Beckmann rough conductor with its index; 0 the tables)."""
    spec = o.meta["material"]
    if spec.get("type") == "pbr":
        return {"sharp_model": 1}
    if spec.get("type") != "roughconductor":
        return {"sharp_model": 0}
    prm = viewside.material(o).params
    fresnel = bool((np.asarray(prm["eta"]) > 0).all())
    return {"sharp_model": 2 if prm["distribution"] == "ggx" else 3,
            "eta": [float(x) for x in (prm["eta"] if fresnel else np.zeros(3))],
            "k": [float(x) for x in (prm["k"] if fresnel else np.zeros(3))]}


def _anisotropic_model(o) -> dict | None:
    """What the page's sharp lights need of an untextured anisotropic ``roughconductor``
    (:func:`allfreq.sharp.shade_sharp_anisotropic`; shaders.js ``SHARP_MODEL`` 4 / 5, GGX / Beckmann): α_u, α_v,
    the colour and the index; None for any other material (its table is exact)."""
    mat = viewside.material(o)
    if not anisotropic(mat):
        return None
    prm, iso = mat.params, _sharp_model(o)  # the isotropic conductor's code (2 / 3) and index
    return {**iso, "sharp_model": iso["sharp_model"] + 2, "alpha": [float(prm["alpha_u"]), float(prm["alpha_v"])],
            "colour": [float(x) for x in prm["specular_reflectance"]]}


def _relief_info(o, p) -> dict | None:
    """An object's normal or bump map as the page applies it (shaders.js RELIEF_GLSL; None without): its role
    and convention (:mod:`allfreq.normalmap`), whether its handedness follows in the geometry, and which colour
    parts (or, without, the material) take the tail's irradiance ratio (:func:`allfreq.viewside.diffuse_parts`)."""
    tex = o.frame_texture
    if tex is None or p.uvs is None:
        return None
    return {"role": tex.role, "convention": tex.convention,
            "handedness": bool(tex.convention == "gltf" and tex.role == "normal" and p.handedness is not None),
            "diffuse": [bool(x) for x in viewside.diffuse_parts(o)]}


def _texture_info(t) -> dict:
    """What the page needs to sample a texture as :func:`allfreq.texture.apply` does: ``mul`` is the factor a
    texel (decoded, without the texture's factor) is multiplied by: the factor, or for a ``ratio`` base colour
    the factor over the clipped mean (``add``: 1 in a channel whose mean is ~0, as the CPU path leaves it)."""
    from ..texture import base_affine

    scale, add = base_affine(t) if t.role == "base_color" else (np.ones(3), np.zeros(3))
    mul = np.asarray(t.factor, dtype=np.float64) * scale
    if t.role == "occlusion":  # 1 + s (o − 1) = o s + (1 − s) (allfreq.texture.occlusion)
        add = 1.0 - np.asarray(t.factor, dtype=np.float64)
    return {"role": t.role, "mode": t.mode, "size": list(t.size), "wrap": list(t.wrap), "filter": t.filter,
            "mipmap": bool(t.mipmap), "transform": np.asarray(t.transform).tolist(), "mul": mul.tolist(),
            "add": add.tolist(), "source": t.source}


def _texture_payload(t) -> bytes:
    """``AFT1`` header and RGBA texels: 8-bit images as stored (the GPU decodes sRGB), others as float16 linear
    (16-bit images decoded here)."""
    texels = t.texels
    h, w = texels.shape[:2]
    if texels.dtype == np.uint8:
        kind = 0 if t.srgb else 1
        rgba = np.concatenate([texels, np.full((h, w, 1), 255, np.uint8)], axis=2)
    else:
        kind = 2
        x = texels.astype(np.float64)
        if texels.dtype == np.uint16:
            x = x / 65535.0
            if t.srgb:
                x = srgb_to_linear(x)
        rgba = np.concatenate([x, np.ones((h, w, 1))], axis=2).astype("<f2")
    return b"AFT1" + np.array([w, h, kind], dtype="<u4").tobytes() + np.ascontiguousarray(rgba).tobytes()


class _Connection:
    """One WebSocket client: a receive loop and one worker per request kind (latest wins)."""

    def __init__(self, viewer: Viewer, websocket) -> None:
        self.viewer = viewer
        self.ws = websocket
        self.pending: dict[str, dict | None] = {"light": None, "reference": None}
        self.wake = {"light": asyncio.Event(), "reference": asyncio.Event()}
        self.dropped = {"light": 0, "reference": 0}
        self.token: threading.Event | None = None  # cancel flag of the running reference
        self.send_lock = asyncio.Lock()
        self.open = True

    async def send_json(self, obj: dict) -> None:
        if self.open:
            async with self.send_lock:
                await self.ws.send_text(json.dumps(obj))

    async def send_bytes(self, data: bytes) -> None:
        if self.open:
            async with self.send_lock:
                await self.ws.send_bytes(data)

    def _cancel_reference(self) -> None:
        if self.token is not None:
            self.token.set()

    async def run(self) -> None:
        workers = [asyncio.create_task(self._worker(kind)) for kind in self.pending]
        try:
            while True:
                m = await self.ws.receive()
                if m["type"] == "websocket.disconnect":
                    break
                try:
                    text = m.get("text")
                    if text is None and m.get("bytes") is not None and len(m["bytes"]) > protocol.MAX_MESSAGE_BYTES:
                        raise ProtocolError(f"message of {len(m['bytes'])} bytes is over the limit of "
                                            f"{protocol.MAX_MESSAGE_BYTES}")
                    msg = protocol.parse_message(text, self.viewer.limits)
                except ProtocolError as exc:
                    await self.send_json({"type": "error", "message": str(exc), "seq": _seq_of(m.get("text"))})
                    continue
                kind = msg["type"]
                if kind == "cancel":
                    self.pending["reference"] = None
                    self._cancel_reference()
                    continue
                if self.pending[kind] is not None:
                    self.dropped[kind] += 1
                if kind == "reference":
                    self._cancel_reference()
                self.pending[kind] = msg
                self.wake[kind].set()
        except (WebSocketDisconnect, RuntimeError, OSError):  # a broken connection ends this client only
            pass
        finally:
            self.open = False
            self._cancel_reference()
            for w in workers:
                w.cancel()

    async def _worker(self, kind: str) -> None:
        loop = asyncio.get_running_loop()
        v = self.viewer
        while True:
            await self.wake[kind].wait()
            self.wake[kind].clear()
            msg, self.pending[kind] = self.pending[kind], None
            if msg is None:
                continue
            dropped, self.dropped[kind] = self.dropped[kind], 0
            try:
                if kind == "light":
                    frames = await loop.run_in_executor(v.relight_pool, v.transfer_frames, msg, dropped)
                else:
                    token = self.token = threading.Event()
                    frames = [await loop.run_in_executor(v.reference_pool, v.reference_frame, msg,
                                                         self._progress(loop, msg["seq"], token))]
            except Cancelled:
                await self.send_json({"type": "cancelled", "seq": msg["seq"]})
                continue
            except AllfreqError as exc:
                await self.send_json({"type": "error", "message": str(exc), "seq": msg["seq"]})
                continue
            except Exception as exc:
                if v.closed:  # the pools are shut down: the server is stopping
                    return
                # a bug: keep serving, tell the page, and leave the traceback in the server's log
                _log.exception("request %s failed", msg)
                await self.send_json({"type": "error", "message": f"internal error: {exc}", "seq": msg["seq"]})
                continue
            try:
                for f in frames:
                    await self.send_bytes(f)
            except Exception:
                self.open = False
                return

    def _progress(self, loop, seq: int, token: threading.Event):
        last = [0.0]

        def callback(done: int, total: int) -> None:
            if token.is_set() or not self.open:
                raise Cancelled()
            now = time.perf_counter()
            if now - last[0] >= PROGRESS_INTERVAL or done >= total:
                last[0] = now
                asyncio.run_coroutine_threadsafe(
                    self.send_json({"type": "progress", "seq": seq, "done": done, "total": total}), loop)

        return callback


def _seq_of(text: str | None) -> int | None:
    """The ``seq`` of a rejected message when it has a readable one (so the client can match the error)."""
    try:
        seq = json.loads(text).get("seq") if text and len(text) <= protocol.MAX_MESSAGE_BYTES else None
    except (ValueError, AttributeError):
        return None
    return seq if isinstance(seq, int) and not isinstance(seq, bool) else None


# --------------------------------------------------------------------------------------------- running
def _bind(host: str, port: int) -> socket.socket:
    try:
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        sock = socket.socket(family, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((host, port))
    except OSError as exc:
        raise InputError(f"cannot listen on {host}:{port}: {exc.strerror or exc}") from None
    sock.listen(64)
    sock.setblocking(False)
    return sock


def _server(viewer: Viewer, token: str | None = None, certfile: str | None = None, keyfile: str | None = None):
    import uvicorn

    # no permessage-deflate: zlib on ~1 MB of float16 per update cost about 60 ms a round trip (measured in
    # headless Chromium), and float16 noise hardly compresses
    config = uvicorn.Config(viewer.app(token), log_level="warning", ws_max_size=WS_MAX_SIZE, lifespan="off",
                            ws_per_message_deflate=False, ws="websockets-sansio", ssl_certfile=certfile,
                            ssl_keyfile=keyfile)
    return uvicorn.Server(config)


def _url(host: str, sock: socket.socket, token: str | None = None, tls: bool = False) -> str:
    port = sock.getsockname()[1]
    shown = f"[{host}]" if ":" in host else host
    return f"{'https' if tls else 'http'}://{shown}:{port}/" + (f"?token={token}" if token else "")


def serve(prt: str | Path, environments: list[str] | tuple[str, ...] = (), host: str = "127.0.0.1",
          port: int = 8000, open_browser: bool = False, token: str | None = None, no_token: bool = False,
          certfile: str | None = None, keyfile: str | None = None) -> None:
    """Serve the viewer for ``prt`` until interrupted (``allfreq view``).

    Off loopback the server requires an access token (``token``, else a random one; :mod:`allfreq.viewer.access`)
    and prints the URL that carries it; ``certfile`` / ``keyfile`` serve HTTPS and WSS.
    """
    from .access import access_token, check_tls, is_loopback

    token = access_token(host, token, no_token)
    check_tls(certfile, keyfile)
    viewer = Viewer(prt, environments)
    sock = _bind(host, port)
    viewer.warm_up()
    server = _server(viewer, token, certfile, keyfile)
    url = _url(host, sock, token, certfile is not None)
    info = viewer.scene_info()
    nv = sum(o["vertices"] for o in info["objects"])
    print(f"allfreq view: {viewer.path.name} ({nv:,} vertices, K ≤ {info['max_k']}, cube 6×{viewer.n}×{viewer.n}) "
          f"at {url}  (Ctrl-C to stop)", flush=True)
    if token is not None and certfile is None and not is_loopback(host):
        print("allfreq view: the token travels in clear text over plain HTTP; --certfile/--keyfile serve HTTPS",
              flush=True)
    if open_browser:
        import webbrowser

        threading.Timer(0.5, webbrowser.open, [url]).start()
    try:
        server.run(sockets=[sock])
    finally:
        viewer.close()


def start_background(viewer: Viewer, host: str = "127.0.0.1", port: int = 0, token: str | None = None,
                     certfile: str | None = None, keyfile: str | None = None):
    """Run the viewer's server in a daemon thread (tests, notebooks); returns ``(url, stop)`` (the URL with
    ``?token=`` when a ``token`` is required, ``https://`` with a certificate)."""
    sock = _bind(host, port)
    server = _server(viewer, token, certfile, keyfile)
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True, name="allfreq-view")
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started and thread.is_alive() and time.monotonic() < deadline:
        time.sleep(0.02)
    if not server.started:
        raise RuntimeError("the viewer's server did not start")

    def stop() -> None:
        server.should_exit = True
        thread.join(10)
        sock.close()

    return _url(host, sock, token, certfile is not None), stop
