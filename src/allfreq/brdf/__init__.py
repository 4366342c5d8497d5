"""BRDF models behind one interface (:class:`BRDF.eval`), built from dicts or ``type:key=value`` strings.

>>> from allfreq import brdf
>>> f = brdf.load({"type": "roughconductor", "alpha": 0.3})
>>> import numpy as np
>>> wi = np.array([[0.0, 0.0, 1.0]])
>>> f.eval(wi, wi).shape
(1, 3)

Models: ``diffuse``, ``roughconductor``, ``plastic``, ``phong``, ``blinnphong``, ``ward``,
``ashikhmin_shirley``, ``measured``, ``pbr`` (glTF 2.0 metallic-roughness), ``blendbsdf`` (Mitsuba's mix of
two), ``principled`` (Mitsuba's, tabulated from its own evaluation). Add your own with :func:`register`.
"""

from . import analytic, blend, measured, microfacet, plastic, principled
from .analytic import AshikhminShirley, BlinnPhong, Diffuse, Phong, Ward
from .base import BRDF, REQUIRED, Param, load, load_dict, models, parse_spec, register, registry
from .blend import Blend
from .measured import Measured
from .microfacet import MetallicRoughness, RoughConductor
from .plastic import Plastic
from .principled import Principled

__all__ = [
    "BRDF", "Param", "REQUIRED", "register", "registry", "models", "load", "load_dict", "parse_spec",
    "Diffuse", "RoughConductor", "Plastic", "MetallicRoughness", "Phong", "BlinnPhong", "Ward", "AshikhminShirley",
    "Measured", "Blend", "Principled",
    "analytic", "blend", "measured", "microfacet", "plastic", "principled",
]
