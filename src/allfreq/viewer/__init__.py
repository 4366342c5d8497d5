"""The interactive browser viewer (``allfreq view``): a local server and a WebGL2 page.

The page holds the geometry, the per-vertex ``t_k`` and the view maps ``G_k`` (as a texture); its fragment shader
evaluates ``Σ_k G_k(ωo) t_k`` per pixel like :func:`allfreq.render.render_prt`, so orbiting never talks to the
server. A light change runs on one of two sides: the page's (it makes the lights from each environment's base
cubes, ``static/envlight.js``, and relights on its GPU, ``static/gpulight.js``: nothing on the wire), or the
server's (it relights with the sparse kernel and streams the new ``t`` as float16, :mod:`allfreq.viewer.protocol`).
:mod:`allfreq.viewer.export` writes the page as a static folder that needs no server, and
:mod:`allfreq.viewer.widget` shows it in a notebook (``allfreq.show``).

Examples
--------
>>> from allfreq.viewer import Viewer, start_background
>>> url, stop = start_background(Viewer("demo.prt"))        # doctest: +SKIP
>>> stop()                                                   # doctest: +SKIP
"""

from .server import BUILTIN_ENVIRONMENTS, Viewer, light_rotation, serve, start_background

__all__ = ["Viewer", "serve", "start_background", "light_rotation", "BUILTIN_ENVIRONMENTS", "show"]


def show(scene, environments=(), height: int = 480, **kw):
    """The viewer as a notebook widget (:func:`allfreq.viewer.widget.show`; needs ``allfreq[notebook]``)."""
    try:
        from .widget import show as widget_show
    except ModuleNotFoundError as e:
        if e.name not in ("anywidget", "traitlets", "ipywidgets"):
            raise
        from ..errors import AllfreqError

        raise AllfreqError(f"allfreq.show needs the notebook extras ({e.name} is missing): "
                           "pip install 'allfreq[notebook]'") from None
    return widget_show(scene, environments, height, **kw)
