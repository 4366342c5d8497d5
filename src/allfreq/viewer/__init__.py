"""The interactive browser viewer (``allfreq view``): a local server and a WebGL2 page.

The page holds the geometry, the per-vertex ``t_k`` and the view maps ``G_k`` (as a texture); its fragment shader
evaluates ``Σ_k G_k(ωo) t_k`` per pixel like :func:`allfreq.render.render_prt`, so orbiting never talks to the
server. Rotating the light sends the rotation over a WebSocket; the server relights with the sparse kernel and
streams the new ``t`` back as float16 (:mod:`allfreq.viewer.protocol`).

Examples
--------
>>> from allfreq.viewer import Viewer, start_background
>>> url, stop = start_background(Viewer("demo.prt"))        # doctest: +SKIP
>>> stop()                                                   # doctest: +SKIP
"""

from .server import BUILTIN_ENVIRONMENTS, Viewer, light_rotation, serve, start_background

__all__ = ["Viewer", "serve", "start_background", "light_rotation", "BUILTIN_ENVIRONMENTS"]
