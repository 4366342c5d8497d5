"""Sharp lights: the compact, bright part of an environment, taken out of it as a few directional lights.

A K-term separable BRDF cannot hold a sharp glossy lobe (docs/factorization.md): under a smooth sky the error
integrates away, but a small bright source (a sun, a lamp) shows the lobe's shape directly. The ``split``
glossy mode (docs/glossy.md) therefore splits the *light*:

    L = L_smooth + L_sharp,   L_sharp(ω) = L(ω) · max(0, 1 − τ / Y(ω)),   L_smooth = L − L_sharp

where ``Y`` is the luminance and ``τ`` the threshold below. ``L_smooth`` (never above ``τ`` in luminance, so
never negative) goes through the wavelet PRT as before. ``L_sharp`` is clustered into at most ``max_lights``
directional lights, each shaded at run time with the **full** BRDF (tabulated, :mod:`allfreq.brdftable`) and
the vertex's stored directional visibility (:mod:`allfreq.transport`, ``visibility_bits``).

The threshold: ``τ`` is the luminance above which the brightest texels cover ``max_solid_angle`` steradians,
but at least ``min_ratio`` times the mean luminance. A smooth environment (a uniform light, an overcast sky)
has no texel that bright and gives no light at all: its shading is the PRT's alone.

Two rules (:data:`SPLITS`), chosen per scene (:attr:`allfreq.relight.PRTScene.light_split`):

- ``narrow`` (0.1 sr, 8 × the mean): compact sources only. A near-mirror's window (``--glossy lobe``) samples the
  smooth rest about its mirror direction, so an extended source is better left there than made into 16 points,
  each of which a sharp lobe would show (docs/glossy.md, "Sharp lights for the lobes between").
- ``wide`` (0.5 sr, 2 × the mean): extended bright regions too (a window panel, a softbox). A lobe without a
  window (GGX α above about 0.22, Lambertian) is wide against the clusters' spacing, and its K terms blur such a
  region's reflection: under issue 42's horizon map GGX α 0.5 goes from 7.4% to 2.2% of Mitsuba, α 0.3 from
  18.4% to 4.8% (``allfreq bench glossy``).
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np

from . import cubemap
from .envmap import Environment, ImageEnvironment, SunEnvironment, luminance

__all__ = ["SharpLights", "extract", "extract_cached", "EXTRACT_CUBE", "MAX_LIGHTS", "MAX_SOLID_ANGLE",
           "MIN_RATIO", "WIDE_SOLID_ANGLE", "WIDE_MIN_RATIO", "SPLITS", "split_for"]

#: Face resolution of the cube the sharp part is found on (1.4° texels).
EXTRACT_CUBE = 64
#: Most directional lights: 16 keep a 6° disc within 3° of each texel under it (k-means), below the lobe width
#: of GGX α = 0.1 (about 6°).
MAX_LIGHTS = 16
#: Solid angle (sr) of the brightest texels that may become lights: 0.1 sr is a disc of radius 10°.
MAX_SOLID_ANGLE = 0.1
#: The threshold is at least this many times the mean luminance.
MIN_RATIO = 8.0
#: The ``wide`` rule's solid angle: 0.5 sr holds a 50° × 30° window panel (0.4 sr); from 0.45 to 1.0 sr the
#: horizon map's rows did not change (its panel is the only region that bright), 0.3 sr left the panel out.
WIDE_SOLID_ANGLE = 0.5
#: The ``wide`` rule's ratio to the mean: a sun raises the mean (the horizon map's is 0.4, its panel 3.3), so 8
#: left the panel in the smooth rest. Measured on the blob (α 0.5, horizon map): 3.0 gives 3.05%, 2.0 2.41%,
#: 1.5 2.15%; 2 keeps a smooth sky's 2–3× gradients out (builtin:sky's rows did not change).
WIDE_MIN_RATIO = 2.0
#: The extraction rules by name: (max_solid_angle, min_ratio).
SPLITS = {"narrow": (MAX_SOLID_ANGLE, MIN_RATIO), "wide": (WIDE_SOLID_ANGLE, WIDE_MIN_RATIO)}
#: k-means iterations of the clustering (it converges in a handful on compact sources).
KMEANS_ITERATIONS = 12


@dataclass
class SharpLights:
    """Directional lights taken out of an environment (in the environment's own, unrotated frame).

    Attributes
    ----------
    directions : (J, 3) float64
        Unit directions (toward the light).
    power : (J, 3) float64
        ``∫ L_sharp dω`` of each cluster, RGB (radiance × steradians: the irradiance at normal incidence).
    threshold : float
        ``τ`` (luminance).
    smooth : Environment
        ``L_smooth`` as a ``faces`` image environment (the environment itself when no light was taken out).
    """

    directions: np.ndarray
    power: np.ndarray
    threshold: float
    smooth: Environment

    @property
    def count(self) -> int:
        return int(self.directions.shape[0])

    def fraction(self, total: np.ndarray) -> float:
        """The share of the environment's power (luminance) that the lights carry."""
        t = float(luminance(np.asarray(total)))
        return float(luminance(self.power.sum(axis=0))) / t if t > 0 and self.count else 0.0


def _kmeans(d: np.ndarray, w: np.ndarray, k: int) -> np.ndarray:
    """Cluster labels of unit directions ``d (P, 3)`` weighted by ``w (P,)`` into ``k`` groups (deterministic:
    farthest-point seeding from the heaviest point, then weighted spherical k-means)."""
    centres = [d[int(np.argmax(w))]]
    for _ in range(1, k):
        dist = 1.0 - np.max(d @ np.array(centres).T, axis=1)
        centres.append(d[int(np.argmax(dist * w))])
    c = np.array(centres)
    labels = np.zeros(d.shape[0], dtype=np.int64)
    for _ in range(KMEANS_ITERATIONS):
        labels = np.argmax(d @ c.T, axis=1)
        for j in range(k):
            sel = labels == j
            if sel.any():
                m = (d[sel] * w[sel, None]).sum(axis=0)
                nm = np.linalg.norm(m)
                if nm > 0:
                    c[j] = m / nm
    return labels


def extract(env: Environment, max_lights: int = MAX_LIGHTS, max_solid_angle: float = MAX_SOLID_ANGLE,
            min_ratio: float = MIN_RATIO, n: int = EXTRACT_CUBE) -> SharpLights:
    """Take the compact bright part of ``env`` out as at most ``max_lights`` directional lights.

    The lights and the smooth rest add up to the environment's power on the ``6 × n × n`` cube exactly (up to
    float32 rounding): ``Σ power + ∫ L_smooth = ∫ L``. The suns of a
    :class:`allfreq.envmap.SunEnvironment` are lights of their own (last, and counted first against
    ``max_lights``), its base's compact bright part the others.
    """
    if isinstance(env, SunEnvironment):  # the suns are exact lights; the rest is found in the environment
        suns = min(max_lights, env.directions.shape[0])
        rest = extract(env.base, max_lights - suns, max_solid_angle, min_ratio, n)
        return SharpLights(np.concatenate([rest.directions.reshape(-1, 3), env.directions[:suns]]),
                           np.concatenate([rest.power.reshape(-1, 3), env.irradiance[:suns]]), rest.threshold,
                           rest.smooth)
    cube = np.asarray(env.to_cube(n), dtype=np.float64)
    if max_lights < 1:
        return SharpLights(np.zeros((0, 3)), np.zeros((0, 3)), float("inf"), env)
    w = cubemap.texel_solid_angles(n).reshape(-1)
    flat = cube.reshape(-1, 3)
    y = luminance(flat)
    mean = float((y * w).sum() / w.sum())
    order = np.argsort(-y, kind="stable")
    covered = np.cumsum(w[order])
    at = int(np.searchsorted(covered, max_solid_angle))
    tau = max(float(y[order[min(at, y.size - 1)]]), min_ratio * mean)
    sharp = y > tau
    if mean <= 0 or not sharp.any():
        return SharpLights(np.zeros((0, 3)), np.zeros((0, 3)), tau, env)
    excess = flat[sharp] * (1.0 - tau / y[sharp])[:, None]  # the part above τ, in the texel's own colour
    pw = excess * w[sharp, None]
    dirs = cubemap.texel_directions(n).reshape(-1, 3)[sharp]
    k = min(max_lights, int(sharp.sum()))
    labels = _kmeans(dirs, luminance(pw), k)
    out_d, out_p = [], []
    for j in range(k):
        sel = labels == j
        if not sel.any():
            continue
        p = pw[sel].sum(axis=0)
        m = (dirs[sel] * luminance(pw[sel])[:, None]).sum(axis=0)
        out_d.append(m / np.linalg.norm(m))
        out_p.append(p)
    rest = flat.copy()
    rest[sharp] -= excess
    smooth = ImageEnvironment(rest.reshape(6, n, n, 3), "faces", f"{env.name} (smooth part)")
    return SharpLights(np.array(out_d), np.array(out_p), tau, smooth)


def split_for(windows) -> str:
    """The rule (:data:`SPLITS`) of a scene whose objects have the near-mirror windows ``windows`` (radians, 0:
    none; an object without sharp lights counts as 0): ``"narrow"`` where one has a window, else ``"wide"``."""
    return "narrow" if any(w > 0 for w in windows) else "wide"


_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def extract_cached(env: Environment, max_lights: int = MAX_LIGHTS, split: str = "narrow") -> SharpLights:
    """:func:`extract` under the rule ``split`` (:data:`SPLITS`), once per environment object, light count and
    rule (a light rotation only turns the result, so every :class:`allfreq.relight.Lighting` of one map shares
    it)."""
    if split not in SPLITS:
        raise ValueError(f"unknown light split {split!r} (allowed: {', '.join(SPLITS)})")
    per_env = _CACHE.setdefault(env, {})
    key = (max_lights, split)
    if key not in per_env:
        per_env[key] = extract(env, max_lights, *SPLITS[split])
    return per_env[key]
