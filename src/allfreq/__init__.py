"""allfreq: all-frequency relighting of glossy objects (Wang, Tran and Luebke 2004; Ng et al. 2003).

The public API is organised by the field's nouns:

- :mod:`allfreq.cubemap` — direction parameterisations (cube, lat-long, probe) and exact solid angles
- :mod:`allfreq.envmap` — HDR environments, cube resampling, rotation, built-ins
- :mod:`allfreq.wavelet` — Haar transforms and non-linear approximation of lighting
- :mod:`allfreq.images` — EXR / HDR / PNG / JPEG reading, writing and tonemapping
- :mod:`allfreq.brdf` — BRDF models behind one ``eval(wi, wo)`` interface, built from dicts
- :mod:`allfreq.factor` — separable BRDF approximation (light maps and view maps)
- :mod:`allfreq.scene`, :mod:`allfreq.mesh` — scenes and meshes; :mod:`allfreq.precompute` — the .prt file
- :mod:`allfreq.relight` — run-time relighting; :mod:`allfreq.render` — camera, images, reference
- :mod:`allfreq.viewer` — the browser viewer, its static export and its notebook widget (``allfreq.show``)

Conventions (frames, face order, mappings, units) are in ``docs/conventions.md``.
"""

# _kernelcache first: it removes the kernel caches another module's change made stale, before any loads
from . import _kernelcache, brdf, cubemap, envmap, factor, images, wavelet  # noqa: F401
from ._version import __version__
from .envmap import Environment
from .envmap import load as load_environment
from .errors import AllfreqError
from .factor import Factorization, factorize
from .images import Image
from .relight import Lighting, PRTScene, load, rotation
from .render import Camera, reference, render_prt


def show(scene, environments=(), height: int = 480, **kw):
    """The relightable viewer of ``scene`` (a ``.prt`` path or a :class:`PRTScene`) in a notebook: a widget whose
    light and camera are traitlets (:mod:`allfreq.viewer.widget`; needs ``pip install 'allfreq[notebook]'``)."""
    from .viewer import show as viewer_show

    return viewer_show(scene, environments, height, **kw)


__all__ = ["show", "brdf", "cubemap", "envmap", "factor", "images", "wavelet", "Environment", "load_environment",
           "Factorization", "factorize", "AllfreqError", "__version__", "Lighting", "PRTScene", "load", "rotation",
           "Camera", "render_prt", "reference", "Image"]
