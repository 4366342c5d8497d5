"""The viewer in a Jupyter notebook: ``scene.show()`` or ``allfreq.show(path)`` (an ``anywidget`` widget).

The widget is the page of ``allfreq view`` on its own light side, as ``allfreq export`` writes it: the kernel
sends the page's ES modules and every payload once (the widget's binary state), the front-end module
(``widget.js``) runs the page in an iframe of its own, and the page relights on the notebook's GPU. A light
change, by the page's sliders or by setting a traitlet from Python, gets no light data from the kernel: only
Jupyter's kernel status and the widget protocol's echo of the change (about 1.6 KB, docs/viewer.md). It is
made for every front end anywidget serves (JupyterLab, Notebook 7, VS Code, Colab); the suite runs JupyterLab.

The light and the view are traitlets, kept in step with the page both ways: ``yaw`` and ``pitch`` (degrees, the
viewer's ``R = R_x(pitch) R_y(yaw)``), ``terms`` (the light's M), ``exposure`` (EV), ``environment`` (an index
into ``environments``) and ``camera`` (``{"origin", "target", "fov"}``, the horizontal field of view in
degrees). :meth:`ViewerWidget.lighting` and :meth:`ViewerWidget.view` turn them into the Python API's
:class:`allfreq.Lighting` and :class:`allfreq.Camera`, and :meth:`ViewerWidget.render` renders what the widget
shows with :func:`allfreq.render_prt`.

Needs the notebook extras: ``pip install allfreq[notebook]``.

Examples
--------
>>> import allfreq
>>> w = allfreq.load("demo.prt").show()     # doctest: +SKIP
>>> w.yaw = 60                               # the light turns in the notebook   # doctest: +SKIP
>>> w.render(size=(640, 480))                # the same frame from render_prt     # doctest: +SKIP
"""

from __future__ import annotations

import os
import re
import time
from importlib import resources
from pathlib import Path

import anywidget
import numpy as np
import traitlets

from ..errors import InputError
from .export import page_side_problem, page_viewer, payloads
from .server import STATIC_FILES, Viewer, light_rotation

__all__ = ["ViewerWidget", "show", "MAX_WIDGET_BYTES"]

#: A scene whose payloads pass this many bytes is not sent to a widget (it would sit in the kernel, the
#: notebook's widget state and the browser's memory at once): :func:`show` says so and suggests ``allfreq export``.
MAX_WIDGET_BYTES = 512 * 2**20

_STATIC = resources.files("allfreq.viewer") / "static"


def _page_parts() -> tuple[dict[str, str], str, str]:
    """The page's ES modules (name → source), its style sheet and its body without the module script."""
    modules = {n: (_STATIC / n).read_text() for n in STATIC_FILES if n.endswith(".js")}
    html = (_STATIC / "index.html").read_text()
    body = re.search(r"<body>(.*)</body>", html, re.S).group(1)
    body = re.sub(r"<script[^>]*></script>", "", body)
    return modules, (_STATIC / "viewer.css").read_text(), body


class ViewerWidget(anywidget.AnyWidget):
    """The relightable viewer as a notebook widget; made by :func:`show`.

    Attributes
    ----------
    yaw, pitch : float
        The light's rotation in degrees (the page's sliders).
    terms : int
        The light's wavelet terms M.
    exposure : float
        The picture's exposure in EV.
    environment : int
        Which of :attr:`environments` lights the scene.
    camera : dict
        ``{"origin": [x, y, z], "target": [x, y, z], "fov": degrees}``; the page's orbit and zoom update it.
    status : str
        What the page says: ``"ready: ..."`` once it draws, ``"error: ..."`` if it cannot.
    first_frame_ms : float
        Milliseconds from the front end's start to the page's first relit frame.
    send_bytes : int
        The bytes of the payloads sent once (the light changes send none).
    """

    _esm = Path(str(resources.files("allfreq.viewer") / "widget.js"))
    yaw = traitlets.Float(0.0).tag(sync=True)
    pitch = traitlets.Float(0.0).tag(sync=True)
    terms = traitlets.Int(200).tag(sync=True)
    exposure = traitlets.Float(0.0).tag(sync=True)
    environment = traitlets.Int(0).tag(sync=True)
    camera = traitlets.Dict().tag(sync=True)
    height = traitlets.Int(480).tag(sync=True)
    status = traitlets.Unicode("").tag(sync=True)
    first_frame_ms = traitlets.Float(0.0).tag(sync=True)
    environments = traitlets.List(traitlets.Unicode()).tag(sync=True)
    send_bytes = traitlets.Int(0).tag(sync=True)
    _modules = traitlets.Dict().tag(sync=True)
    _css = traitlets.Unicode("").tag(sync=True)
    _body = traitlets.Unicode("").tag(sync=True)
    _info = traitlets.Dict().tag(sync=True)
    _payloads = traitlets.Dict().tag(sync=True)

    def __init__(self, viewer: Viewer, data: dict[str, bytes], info: dict, height: int = 480) -> None:
        modules, css, body = _page_parts()
        cam = info["camera"]
        super().__init__(_modules=modules, _css=css, _body=body, _info=info, _payloads=data, height=height,
                         environments=list(info["environments"]), terms=min(200, info["max_terms"]),
                         camera={"origin": cam["origin"], "target": cam["target"], "fov": cam["fov"]},
                         send_bytes=sum(len(b) for b in data.values()))
        self._scene = viewer.scene
        self._environments = [env for _, env in viewer.environments]

    def lighting(self):
        """The widget's light as an :class:`allfreq.Lighting` (its environment, M and rotation)."""
        from ..relight import Lighting

        return Lighting(self._environments[self.environment], self.terms, light_rotation(self.yaw, self.pitch))

    def view(self, size: tuple[int, int] = (640, 480)):
        """The widget's camera as an :class:`allfreq.Camera` of ``size`` pixels (width, height)."""
        from ..render import Camera

        c = self.camera
        return Camera.look_at(c["origin"], c["target"], (0.0, 1.0, 0.0), float(c.get("fov", 40.0)), size)

    def render(self, size: tuple[int, int] = (640, 480), spp: int = 1, background: bool = True):
        """What the widget shows, from :func:`allfreq.render_prt`: an :class:`allfreq.Image` ``(H, W, 3)`` at
        the widget's exposure."""
        from ..render import render_prt

        light = self.lighting()
        img = render_prt(self._scene, self.view(size), self._scene.relight(light), light, spp=spp,
                         background=background)
        img.exposure = self.exposure
        return img


def show(scene, environments: list[str] | tuple[str, ...] = (), height: int = 480,
         max_bytes: int = MAX_WIDGET_BYTES, echo=print) -> ViewerWidget | None:
    """The viewer of a ``.prt`` file (a path, or a :class:`allfreq.PRTScene`) as a notebook widget.

    Parameters
    ----------
    scene : path or PRTScene
        The scene to view.
    environments : list of str
        The environments it offers (files or ``builtin:NAME``); default: the scene's own, then
        :data:`allfreq.viewer.export.DEFAULT_ENVIRONMENTS`.
    height : int
        The widget's height in pixels (it takes the output's width).
    max_bytes : int
        Above this many bytes of payloads, no widget: one line says so and suggests ``allfreq export``.

    Returns
    -------
    ViewerWidget or None
        The widget (a notebook shows it where it is the cell's value); None where the scene cannot be shown
        (the line printed says why).
    """
    from ..relight import PRTScene

    t0 = time.perf_counter()
    if isinstance(scene, PRTScene):
        path, opened = scene.prt.path, scene
    else:
        path, opened = Path(os.fspath(scene)), None
        if not path.is_file():
            raise InputError(f"{path}: no such .prt file")
    viewer = page_viewer(path, environments, opened)
    try:
        problem = page_side_problem(viewer)
        if problem:
            echo(f"allfreq.show: {path.name}: {problem[0]}; precompute with {problem[1]}, or use `allfreq view`")
            return None
        info = viewer.scene_info()
        routes = _estimate(viewer)
        if routes > max_bytes:
            echo(f"allfreq.show: {path.name}: its page needs about {routes / 2**20:.0f} MB, over the widget's "
                 f"{max_bytes / 2**20:.0f} MB: write a static viewer instead (allfreq export {path} --out site/)")
            return None
        data = payloads(viewer, info)
    finally:
        viewer.close()
    w = ViewerWidget(viewer, data, info, height)
    w.build_s = time.perf_counter() - t0
    return w


def _estimate(viewer: Viewer) -> int:
    """About the bytes of the page's payloads, before making them (the transports are copies of the file's
    largest arrays): each object's transport as the page packs it (4 bytes a coefficient, a compressed object's
    vectors with its weights and labels; the q8 scales and float16 tint), its geometry (positions, normals,
    tangents, texture coordinates and colours; the triangles and the coarse ones), view maps, visibility bits and
    BRDF table, its textures (RGBA), and each environment's background and base cubes. Held to the payloads'
    measured bytes in tests/test_widget.py."""
    total = 0
    for o in viewer.scene.objects:
        a, b = o.meta["vertex_range"]
        fa, fb = o.meta["face_range"]
        v, f = b - a, fb - fa
        rows = v * o.terms
        total += 4 * int(o.stored_index.size) + (4 * rows if o.scale is not None else 0)
        if o.cpca is not None:  # its weights and labels
            total += 2 * int(o.cpca.weights.size) + 4 * v
        total += 6 * rows if o.tint is not None else 0
        total += 60 * v + 24 * f  # float32 positions, normals, tangents, uvs, colours; triangles, coarse ones
        total += 4 * int(o.factorization.view_maps.size)
        if o.visibility is not None:
            total += int(o.visibility.nbytes) + 4 * int(np.prod(o.brdf_table.shape))
        total += sum(int(np.prod(t.texels.shape[:2])) * (4 if t.texels.dtype == np.uint8 else 8) for t in o.textures)
    n = viewer.n
    per_env = 6 * 256**2 * 8 + 6 * (4 * n) ** 2 * 16 + 6 * n * n * 16
    return total + len(viewer.environments) * per_env
