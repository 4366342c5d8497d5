"""Mitsuba 3 XML scenes, read through Mitsuba's own parser (its ``scalar_rgb`` variant: no LLVM needed).

Mitsuba parses the file (``mitsuba.parser``: includes, defaults, references, version upgrades), then instantiates
it, so meshes are loaded, transformed and given normals exactly as Mitsuba does, and BSDF parameters come out
resolved (a named conductor's ``eta``/``k``, a named index of refraction). allfreq then maps each plugin onto its
own models (docs/formats.md has the table and what differs):

- shapes ``ply``, ``obj``, ``serialized``, ``cube`` (Mitsuba's triangles), ``rectangle``, ``disk``, ``sphere``
  (tessellated here), with ``to_world``; ``face_normals`` gives each face its own vertices; ``flip_normals``
  turns the normals and the winding around;
- BSDFs ``diffuse``, ``roughconductor``, ``conductor``, ``roughplastic``, ``plastic`` (Mitsuba's own models,
  :mod:`allfreq.brdf.plastic`), ``twosided``, ``blendbsdf`` (a number or a texture as its weight), ``mask`` (an
  opacity texture cuts holes rays pass through, :mod:`allfreq.visibility.cutout`), ``principled`` (Mitsuba evaluates
  it, tabulated: :mod:`allfreq.brdf.principled`); a colour texture
  is applied per pixel, another textured parameter becomes its mean, with a warning;
- emitters ``envmap`` (file, ``scale``, ``to_world``) and ``constant``: the scene's environment; ``directional``:
  exact distant suns beside it or alone (:class:`allfreq.envmap.SunEnvironment`);
- the ``perspective`` sensor: the scene's view (``to_world``, ``fov``/``fov_axis``, film size).

Integrators, samplers, films and filters are rendering settings and are ignored. Any other plugin is an error
that names it and lists what is supported.
"""

from __future__ import annotations

from contextlib import contextmanager
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError, SpecError
from ..mesh import _cube_sphere, from_arrays, parametric_disk, parametric_sphere, unweld
from ..scene import Scene, SceneEnvironment, SceneObject, View, load_material, place_textures, warn_note

__all__ = ["read", "scalar_variant", "SUPPORTED", "IGNORED", "SMOOTH_ALPHA", "SPHERE_VERTICES", "DISK_SEGMENTS"]

#: Plugins allfreq maps, by Mitsuba object type.
SUPPORTED = {
    "shape": ("ply", "obj", "serialized", "cube", "rectangle", "disk", "sphere"),
    "bsdf": ("diffuse", "roughconductor", "conductor", "roughplastic", "plastic", "twosided", "blendbsdf", "mask",
             "principled", "normalmap", "bumpmap"),
    "emitter": ("envmap", "constant", "directional"),
    "sensor": ("perspective",),
    "texture": ("bitmap", "checkerboard"),
}
#: Why a plugin real scenes use is refused: the light of precomputed transport is distant, and its materials reflect.
WHY_NOT = {
    **{name: "allfreq's light is distant (an environment and directional suns): a local light's falloff and "
             "parallax cannot be precomputed against a rotating environment" for name in ("point", "spot", "area",
                                                                                         "projector")},
    **{name: "allfreq's materials reflect only: the light a dielectric transmits through the object is not "
             "modelled" for name in ("dielectric", "roughdielectric", "thindielectric")},
}
#: Object types that only configure Mitsuba's own rendering.
IGNORED = ("integrator", "sampler", "film", "reconstructionfilter")
#: The GGX roughness that stands in for a smooth (delta) lobe: about one texel of the 6×32×32 cube (2.8°).
SMOOTH_ALPHA = 0.05
#: Vertices of a tessellated ``sphere`` (a cube-sphere; the shading normals are exact).
SPHERE_VERTICES = 4000
#: Rim segments of a tessellated ``disk`` (refinement splits its long radial edges).
DISK_SEGMENTS = 64
#: The smallest relative index a coating takes (Mitsuba refuses int_ior = ext_ior: there is no interface).
MIN_ETA = 1.0001
#: Mitsuba's default of ``diffuse.reflectance`` and of a shape without a BSDF.
DEFAULT_REFLECTANCE = 0.5


@lru_cache(maxsize=1)
def _mitsuba():
    try:
        import mitsuba as mi
    except ImportError as exc:  # pragma: no cover - mitsuba is a core dependency
        raise InputError(f"reading Mitsuba XML needs the mitsuba package ({exc})") from None
    if "scalar_rgb" not in mi.variants():  # pragma: no cover
        raise InputError("reading Mitsuba XML needs Mitsuba's scalar_rgb variant")
    return mi


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text if len(text) <= 300 else text[:297] + "..."


def _type_name(node) -> str:
    return str(node.type).rsplit(".", 1)[-1].lower()


def _single(x: float) -> float:
    """A value Mitsuba held in single precision, as the decimal it was written as (``0.6``, not 0.6000000238)."""
    return float(f"{float(x):.7g}")


def _mean(tex) -> list[float]:
    """A colour texture's mean, clipped to [0, 1], as a material's colour (its texels / mean give it per pixel)."""
    return [float(x) for x in np.clip(tex.mean(), 0.0, 1.0)]


def _matrix(value) -> np.ndarray:
    return np.array(value.matrix, dtype=np.float64).reshape(4, 4)


class _Reader:
    def __init__(self, path: Path) -> None:
        self.path = path
        self.mi = mi = _mitsuba()
        self.cfg = mi.parser.ParserConfig("scalar_rgb")
        self.cfg.merge_meshes = False  # one object per shape, as the file names them
        self.cfg.merge_equivalent = False
        self.notes: list[str] = []
        self.textures: list = []  # the textures of the shape being read (bsdf())
        self.in_blend = 0  # inside a blendbsdf: a colour texture colours one material of the mix (mode "ratio")
        try:
            self.state = mi.parser.parse_file(self.cfg, str(path))
            mi.parser.transform_all(self.cfg, self.state)
        except Exception as exc:  # noqa: BLE001 - Mitsuba raises RuntimeError with a multi-line message
            raise InputError(f"{path}: not a valid Mitsuba scene ({_one_line(exc)})") from None
        self.nodes = list(self.state.nodes)
        # Instantiation replaces the references by the objects made: keep the tree as parsed.
        self.kind = [_type_name(n) for n in self.nodes]
        self.plugin = [n.props.plugin_name() for n in self.nodes]
        self.kids: list[list[tuple[str, int]]] = []
        self.props: list[dict[str, Any]] = []
        for i, node in enumerate(self.nodes):
            if self.kind[i] in ("shape", "sensor") and not node.props.id():
                node.props.set_id(f"_allfreq_{i}")
            kids, raw = [], {}
            for key in node.props.keys():
                value = node.props[key]
                if isinstance(value, mi.Properties.ResolvedReference):
                    kids.append((key, int(value.index())))
                else:
                    raw[key] = value
            self.kids.append(kids)
            self.props.append(raw)
        self.ids = [n.props.id() for n in self.nodes]
        self.where_of = [self._where(n) for n in self.nodes]

    # ---------------------------------------------------------------------------------------- the tree
    def _where(self, node) -> str:
        try:
            return self.mi.parser.file_location(self.state, node)
        except Exception:  # noqa: BLE001 - only used in messages
            return str(self.path)

    def kids_of(self, i: int, kind: str) -> list[int]:
        return [j for _, j in self.kids[i] if self.kind[j] == kind]

    def check_plugins(self) -> None:
        for i in range(1, len(self.nodes)):
            kind, name = self.kind[i], self.plugin[i]
            if kind in IGNORED:
                continue
            allowed = SUPPORTED.get(kind)
            if allowed is None:
                raise SpecError(f"{self.where_of[i]}: {kind} plugin {name!r} is not supported (allfreq reads "
                                + "; ".join(f"{k}s: {', '.join(v)}" for k, v in SUPPORTED.items()) + ")")
            if name not in allowed:
                why = WHY_NOT.get(name)
                raise SpecError(f"{self.where_of[i]}: {kind} plugin {name!r} is not supported"
                                + (f": {why}" if why else "") + f" (supported {kind}s: {', '.join(allowed)})")
            if "filename" in self.props[i]:
                f = Path(str(self.props[i]["filename"]))
                if not (f if f.is_absolute() else self.path.parent / f).exists():
                    raise InputError(f"{self.where_of[i]}: referenced file {f} does not exist")

        envs = [j for j in self.kids_of(0, "emitter") if self.plugin[j] != "directional"]
        if len(envs) > 1:
            raise SpecError(f"{self.where_of[envs[1]]}: a second environment emitter (allfreq lights a scene with "
                            "one, and directional suns)")

    def instantiate(self):
        mi = self.mi
        saved = mi.FileResolver(mi.file_resolver())
        resolver = mi.FileResolver(saved)
        resolver.prepend(str(self.path.resolve().parent))  # files relative to the scene, as mi.load_file does
        mi.set_file_resolver(resolver)
        try:
            return mi.parser.instantiate(self.cfg, self.state)
        except Exception as exc:  # noqa: BLE001 - a missing mesh or image file, a bad value
            self._check_images()  # a damaged image: our decoder's one line says which and how
            raise InputError(f"{self.path}: Mitsuba could not load the scene ({_one_line(exc)})") from None
        finally:
            mi.set_file_resolver(saved)

    def _check_images(self) -> None:
        """Decode every ``bitmap``'s file (after Mitsuba failed to load the scene): an InputError for the first
        that is truncated or not an image."""
        from .. import images

        for i, name in enumerate(self.plugin):
            if self.kind[i] == "texture" and name == "bitmap" and "filename" in self.props[i]:
                images.read_texels(self.resolve_file(str(self.props[i]["filename"])))

    def resolve_file(self, name: str) -> Path:
        p = Path(name)
        if not p.is_absolute():
            p = self.path.parent / p
        if not p.exists():
            raise InputError(f"{self.path}: referenced file {name} does not exist")
        return p.resolve()

    # ---------------------------------------------------------------------------------------- values
    def value(self, params, key: str, texture: int | None, where: str) -> Any:
        """A BSDF parameter from the instantiated plugin (``None`` when absent): number, RGB or a texture's mean."""
        for k in (key, f"{key}.value"):
            if k in params:
                v = [_single(x) for x in np.array(params[k], dtype=np.float64).reshape(-1)]
                return v[0] if len(v) == 1 else v[:3]
        if texture is not None:
            tex = self.texture(texture, params, key, where)
            mean = tex.mean()
            warn_note(self.notes, f"{where}: the textured {key} ({tex.source}) is taken as its mean "
                                  f"{np.round(mean, 4).tolist()} (per pixel: a diffuse or base colour, a "
                                  "blend's weight, a roughconductor's alpha)")
            return [float(x) for x in mean]
        return None

    def texture(self, j: int, params, key: str, where: str, mode: str = "scale"):
        """The :class:`allfreq.texture.Texture` of the texture node ``j`` (``bitmap`` or ``checkerboard``)."""
        from .. import images
        from ..texture import FILTERS, WRAP_MODES, Texture, checkerboard

        props = self.props[j]
        to_uv = np.eye(3)
        if "to_uv" in props:
            m = np.array(props["to_uv"].matrix, dtype=np.float64)
            to_uv = m if m.shape == (3, 3) else m[np.ix_([0, 1, 3], [0, 1, 3])]
        if self.plugin[j] == "bitmap":
            f = self.resolve_file(str(props["filename"]))
            texels, srgb = images.read_texels(f)
            wrap = str(props.get("wrap_mode", "repeat")).lower()
            filt = str(props.get("filter_type", "bilinear")).lower()
            if wrap not in WRAP_MODES or filt not in FILTERS:
                raise SpecError(f"{where}: bitmap {f.name}: wrap_mode {wrap!r} / filter_type {filt!r} is not "
                                f"supported ({', '.join(WRAP_MODES)} / {', '.join(FILTERS)})")
            # Mitsuba decodes 8- and 16-bit images as sRGB unless raw = true; it filters without mip-maps and
            # antialiases by its pixel samples, which the pyramid stands for here
            return Texture(texels, srgb=srgb and not bool(props.get("raw", False)), wrap=(wrap, wrap), filter=filt,
                           transform=to_uv, mode=mode, source=f.name)
        c0 = self.value(params, f"{key}.color0", None, where)
        c1 = self.value(params, f"{key}.color1", None, where)
        baked = checkerboard(0.4 if c0 is None else c0, 0.2 if c1 is None else c1)
        return Texture(baked, srgb=False, filter="nearest", transform=to_uv, mode=mode, source="checkerboard")

    def textured(self, i: int, key: str, params, prefix: str, where: str, mode: str):
        """The texture of BSDF ``i``'s parameter ``key`` for this shape (kept in :attr:`textures`), or None when
        the parameter is not textured. Its value in the material is then 1 (``scale``) or the mean (``ratio``)."""
        j = self.texture_of(i, key)
        if j is None:
            return None
        tex = self.texture(j, params, prefix + key, f"{where}: {key}", mode)
        self.textures.append(tex)
        return tex

    def texture_of(self, i: int, key: str) -> int | None:
        for name, j in self.kids[i]:
            if name == key and self.kind[j] == "texture":
                return j
        return None

    def bsdf(self, i: int, params, prefix: str, where: str) -> dict[str, Any]:
        """The allfreq material spec of the BSDF node ``i`` (``params``: its instantiated parameters)."""
        plugin = self.plugin[i]
        props = self.props[i]
        where = f"{where}: bsdf {plugin!r}"

        def get(key, default=None):
            v = self.value(params, prefix + key, self.texture_of(i, key), where)
            return default if v is None else v

        if plugin == "twosided":
            subs = self.kids_of(i, "bsdf")
            if not subs:
                return {"type": "diffuse", "reflectance": DEFAULT_REFLECTANCE}
            if len(subs) > 1:
                warn_note(self.notes, f"{where}: the back side's BSDF is ignored (a vertex is shaded on its "
                                      "normal's side)")
            return self.bsdf(subs[0], params, prefix + "brdf_0.", where)
        if plugin == "blendbsdf":
            return self.blend(i, params, prefix, where)
        if plugin == "mask":
            return self.mask(i, params, prefix, where)
        if plugin == "principled":
            return self.principled(i, params, prefix, where)
        if plugin in ("normalmap", "bumpmap"):
            return self.frame_map(i, params, prefix, where)
        # inside a blend a colour texture colours its material's parts (the material at its mean), else it scales
        # the whole BRDF (the material white)
        colour_mode = "ratio" if self.in_blend else "scale"
        if plugin == "diffuse":
            tex = self.textured(i, "reflectance", params, prefix, where, colour_mode)
            if tex is not None:
                return {"type": "diffuse", "reflectance": 1.0 if colour_mode == "scale" else _mean(tex)}
            return {"type": "diffuse", "reflectance": get("reflectance", DEFAULT_REFLECTANCE)}
        distribution = str(props.get("distribution", "beckmann")).lower()
        if distribution not in ("ggx", "beckmann"):
            raise SpecError(f"{where}: distribution {distribution!r} is not supported (ggx, beckmann)")
        if plugin in ("conductor", "plastic"):
            warn_note(self.notes, f"{where}: the smooth (mirror) lobe is approximated by GGX alpha = {SMOOTH_ALPHA} "
                              "(a cube map cannot hold a delta lobe)")
            alpha: dict[str, Any] = {"alpha": SMOOTH_ALPHA}
            distribution = "ggx"
        elif f"{prefix}alpha_u.value" in params or f"{prefix}alpha_u" in params:
            alpha = {"alpha_u": get("alpha_u"), "alpha_v": get("alpha_v")}
        elif self.texture_of(i, "alpha") is not None and plugin == "roughconductor" and not self.in_blend:
            alpha = {"alpha": self.alpha_texture(i, params, prefix, where)}
        else:
            alpha = {"alpha": get("alpha", 0.1)}
        for k, v in alpha.items():
            if not isinstance(v, float):
                raise SpecError(f"{where}: {k} must be a number (a textured roughness is supported on a "
                                "roughconductor's isotropic alpha outside a blend)")
        if plugin in ("roughconductor", "conductor"):
            eta, k = get("eta", 0.0), get("k", 1.0)
            tex = self.textured(i, "specular_reflectance", params, prefix, where, colour_mode)
            spec = {"type": "roughconductor", "distribution": distribution, **alpha, "eta": eta, "k": k,
                    "specular_reflectance": get("specular_reflectance", 1.0) if tex is None else
                    1.0 if colour_mode == "scale" else _mean(tex)}
            if np.all(np.asarray(eta) == 0.0):  # Mitsuba's material "none": Fresnel 1
                spec.pop("eta")
                spec.pop("k")
            return spec
        eta = get("eta", 1.49)
        if not isinstance(eta, float):
            raise SpecError(f"{where}: int_ior/ext_ior must be numbers")
        if eta <= 1.0 or eta > 4.0:
            warn_note(self.notes, f"{where}: relative index {eta:.4g} clamped to [{MIN_ETA}, 4]")
            eta = min(max(eta, MIN_ETA), 4.0)
        tex = self.textured(i, "diffuse_reflectance", params, prefix, where, "ratio")
        # Mitsuba's own diffuse part (allfreq.brdf.plastic): seen through the rough interface (roughplastic) or the
        # smooth one (plastic, whose delta lobe is the small GGX above)
        return {"type": "plastic", "distribution": distribution, **alpha, "int_ior": eta,
                "coating": "smooth" if plugin == "plastic" else "rough",
                "nonlinear": "true" if bool(props.get("nonlinear", False)) else "false",
                "diffuse_reflectance": ([float(x) for x in np.clip(tex.mean(), 0, 1)] if tex is not None
                                        else get("diffuse_reflectance", 0.5)),
                "specular_reflectance": get("specular_reflectance", 1.0)}

    def principled(self, i: int, params, prefix: str, where: str) -> dict[str, Any]:
        """``principled`` (:mod:`allfreq.brdf.principled`: Mitsuba evaluates it, allfreq tabulates it), its
        ``base_color`` texture through its colour parts where it has no tint; reflection only."""
        from ..brdf.principled import FLOATS

        def number(key, default):
            v = self.value(params, prefix + key, self.texture_of(i, key), where)
            return default if v is None else float(np.mean(v))

        for key in ("spec_trans", "anisotropic"):
            if number(key, 0.0) != 0.0:
                raise SpecError(f"{where}: {key} = {number(key, 0.0):g} is not supported (allfreq tabulates an "
                                "isotropic, reflecting principled)")
        defaults = {"roughness": 0.5, "specular": 0.5}
        spec: dict[str, Any] = {"type": "principled"}
        for key in FLOATS:
            spec[key] = number(key, defaults.get(key, 0.0))
        if f"{prefix}eta" in params:  # eta given instead of specular: Mitsuba's eta = 2 / (1 - sqrt(0.08 s)) - 1
            eta = float(np.mean(params[f"{prefix}eta"]))
            spec["specular"] = float(np.clip(((eta - 1.0) / (eta + 1.0)) ** 2 / 0.08, 0.0, 1.0))
        spec["roughness"] = max(spec["roughness"], 0.01)
        affine = spec["spec_tint"] == 0.0 and spec["sheen_tint"] == 0.0
        tex = self.textured(i, "base_color", params, prefix, where, "ratio") if affine else None
        spec["base_color"] = _mean(tex) if tex is not None else self.value(params, prefix + "base_color",
                                                                           self.texture_of(i, "base_color"),
                                                                           where) or 0.5
        return spec

    def mask(self, i: int, params, prefix: str, where: str) -> dict[str, Any]:
        """``mask``: its nested BSDF, cut by its ``opacity`` texture (``opacity`` role: rays pass where it is below
        one half, :mod:`allfreq.visibility.cutout`). A constant opacity below 1 (a see-through surface) is refused."""
        subs = self.kids_of(i, "bsdf")
        if len(subs) != 1:
            raise SpecError(f"{where}: mask needs one nested BSDF (it has {len(subs)})")
        j = self.texture_of(i, "opacity")
        if j is None:
            op = self.value(params, prefix + "opacity", None, where)
            op = 0.5 if op is None else float(np.mean(op))
            if op < 1.0 - 1e-6:
                raise SpecError(f"{where}: a constant opacity of {op:g} (a see-through surface) is not supported: "
                                "allfreq's surfaces are opaque or cut out by an opacity texture")
        else:
            tex = self.texture(j, params, prefix + "opacity", f"{where}: opacity", "scale")
            tex.role = "opacity"
            self.textures.append(tex)
        return self.bsdf(subs[0], params, prefix + "nested_bsdf.", where)

    def frame_map(self, i: int, params, prefix: str, where: str) -> dict[str, Any]:
        """``normalmap`` / ``bumpmap``: its nested BSDF, its texture a ``normal`` map or a ``bump`` height (``scale``
        in its factor), applied as Mitsuba applies them (convention ``mitsuba``, :mod:`allfreq.normalmap`). One
        per object; a normal map needs three channels."""
        plugin = self.plugin[i]
        subs = self.kids_of(i, "bsdf")
        texs = [j for _, j in self.kids[i] if self.kind[j] == "texture"]
        if len(subs) != 1 or len(texs) != 1:
            raise SpecError(f"{where}: {plugin} needs one nested BSDF and one texture (it has {len(subs)} and "
                            f"{len(texs)})")
        if any(t.role in ("normal", "bump") for t in self.textures):
            raise SpecError(f"{where}: a second normal or bump map on one object (allfreq applies one)")
        key = "normalmap" if plugin == "normalmap" else "nested_texture"
        tex = self.texture(texs[0], params, prefix + key, f"{where}: {plugin}", "scale")
        if plugin == "normalmap":
            if tex.channels < 3:
                raise InputError(f"{where}: normal map {tex.source} has {tex.channels} channel(s) (a tangent-space "
                                 "normal map needs three: x, y, z)")
            tex.role, tex.convention = "normal", "mitsuba"
        else:
            scale = params[f"{prefix}scale"] if f"{prefix}scale" in params else self.props[i].get("scale", 1.0)
            tex.role, tex.convention = "bump", "mitsuba"
            tex.set_factor(_single(float(scale)))
        self.textures.append(tex)
        return self.bsdf(subs[0], params, prefix + "nested_bsdf.", where)

    def alpha_texture(self, i: int, params, prefix: str, where: str) -> float:
        """A ``roughconductor``'s textured ``alpha`` (``roughness`` role: the luminance of its texels is α per
        pixel, as Mitsuba's ``eval_1`` reads it); its mean is the material's α."""
        from ..texture import luminance

        tex = self.texture(self.texture_of(i, "alpha"), params, prefix + "alpha", f"{where}: alpha", "scale")
        tex.role = "roughness"
        self.textures.append(tex)
        return float(np.clip(luminance(tex.mean()), 1e-3, 1.0))

    def blend(self, i: int, params, prefix: str, where: str) -> dict[str, Any]:
        """``blendbsdf``: its two materials (``bsdf_0``, ``bsdf_1`` in the file's order) and its weight, a number or
        a texture (``weight`` role: its luminance per pixel, its mean in the material). One colour texture in
        the mix colours its material (``coloured``); a second one is taken as its mean."""
        subs = self.kids_of(i, "bsdf")
        if len(subs) != 2:
            raise SpecError(f"{where}: blendbsdf needs two nested BSDFs (it has {len(subs)})")
        j = self.texture_of(i, "weight")
        if j is not None:
            from ..texture import luminance

            tex = self.texture(j, params, prefix + "weight", f"{where}: weight", "scale")
            tex.role = "weight"
            self.textures.append(tex)
            weight = float(np.clip(luminance(tex.mean()), 0.0, 1.0))
        else:
            w = self.value(params, prefix + "weight", None, where)
            weight = 0.5 if w is None else float(np.clip(w if isinstance(w, float) else np.mean(w), 0.0, 1.0))
        spec: dict[str, Any] = {"type": "blendbsdf", "weight": weight, "coloured": "none"}
        self.in_blend += 1
        try:
            for k, sub in enumerate(subs):
                before = [t for t in self.textures if t.role == "base_color"]
                spec[f"bsdf_{k}"] = self.bsdf(sub, params, f"{prefix}bsdf_{k}.", where)
                new = [t for t in self.textures if t.role == "base_color" and t not in before]
                if new and spec["coloured"] == "none":
                    spec["coloured"] = f"bsdf_{k}"
                elif new:  # one colour texture per object: the second is its mean (already the material's)
                    warn_note(self.notes, f"{where}: bsdf_{k}'s texture ({new[0].source}) is taken as its mean "
                                          "(one colour texture per blend)")
                    self.textures = [t for t in self.textures if t not in new]
        finally:
            self.in_blend -= 1
        return spec

    # ---------------------------------------------------------------------------------------- geometry
    def geometry(self, i: int, shape, where: str, textured: bool = False):
        """The shape's mesh in world space; ``textured``: Mitsuba's ``sphere`` and ``disk`` as parameter grids
        with its texture coordinates (else a cube-sphere and a fan, which have none)."""
        plugin, props = self.plugin[i], self.props[i]
        to_world = _matrix(props["to_world"]) if "to_world" in props else np.eye(4)
        uv = None
        if plugin in ("rectangle", "disk", "sphere"):
            if plugin == "rectangle":
                v = np.array([[-1.0, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]])
                f = np.array([[0, 1, 2], [0, 2, 3]])
                n = np.tile([0.0, 0.0, 1.0], (4, 1))
                uv = 0.5 * (v[:, :2] + 1.0)  # Mitsuba's rectangle: uv = (x + 1, y + 1) / 2
            elif plugin == "disk" and textured:
                v, f, uv = parametric_disk(segments=DISK_SEGMENTS)
                n = np.tile([0.0, 0.0, 1.0], (v.shape[0], 1))
            elif plugin == "disk":
                t = 2 * np.pi * np.arange(DISK_SEGMENTS) / DISK_SEGMENTS
                v = np.concatenate([[[0.0, 0.0, 0.0]], np.stack([np.cos(t), np.sin(t), 0 * t], 1)])
                f = np.stack([np.zeros(DISK_SEGMENTS, int), 1 + np.arange(DISK_SEGMENTS),
                              1 + (np.arange(DISK_SEGMENTS) + 1) % DISK_SEGMENTS], 1)
                n = np.tile([0.0, 0.0, 1.0], (v.shape[0], 1))
            else:
                if textured:
                    v, f, uv = parametric_sphere()
                else:
                    v, f = _cube_sphere(SPHERE_VERTICES)
                n = v.copy()
                c = np.array(props.get("center", [0.0, 0.0, 0.0]), dtype=np.float64).reshape(3)
                r = float(props.get("radius", 1.0))
                local = np.eye(4)
                local[:3, :3] *= r
                local[:3, 3] = c
                to_world = to_world @ local
            lin = to_world[:3, :3]
            vw = v @ lin.T + to_world[:3, 3]
            nw = n @ np.linalg.inv(lin)
            if np.linalg.det(lin) < 0:
                f = f[:, ::-1]
        else:
            t = self.mi.traverse(shape)
            vw = np.array(t["vertex_positions"], dtype=np.float64).reshape(-1, 3)
            f = np.array(t["faces"], dtype=np.int64).reshape(-1, 3)
            nw = np.array(t["vertex_normals"], dtype=np.float64).reshape(-1, 3) if "vertex_normals" in t else None
            if nw is not None and nw.shape[0] != vw.shape[0]:
                nw = None
            if "vertex_texcoords" in t:  # Mitsuba's own (u, v): an OBJ's vt already turned to v = 1 - vt
                uv = np.array(t["vertex_texcoords"], dtype=np.float64).reshape(-1, 2)
                uv = uv if uv.shape[0] == vw.shape[0] else None
        if bool(props.get("face_normals", False)) or nw is None:
            uv = None if uv is None else uv[np.asarray(f).reshape(-1)]
            vw, f, nw = unweld(vw, f)
        if bool(props.get("flip_normals", False)):
            nw, f = -nw, f[:, ::-1]
        return from_arrays(vw, f, where, normals=nw, uvs=uv)

    # ---------------------------------------------------------------------------------------- lights, cameras
    def environment(self, mscene) -> SceneEnvironment | None:
        """The scene's light: its one environment emitter (``envmap``, ``constant``; none: black) and its
        ``directional`` suns, exact distant lights (:class:`allfreq.envmap.SunEnvironment`)."""
        emitters = self.kids_of(0, "emitter")
        made = list(mscene.emitters())  # instantiated in the file's order
        suns = [self.sun(j, e) for j, e in zip(emitters, made, strict=True) if self.plugin[j] == "directional"]
        envs = [(j, e) for j, e in zip(emitters, made, strict=True) if self.plugin[j] != "directional"]
        if not envs:
            return SceneEnvironment("builtin:uniform?value=0", suns=suns) if suns else None
        env = self.env_emitter(*envs[0])  # at most one (check_plugins)
        env.suns = suns
        return env

    def sun(self, i: int, emitter) -> tuple[np.ndarray, np.ndarray]:
        """A ``directional`` emitter: the direction toward it (its ``to_world``'s −z: the light travels along +z)
        and its irradiance (RGB)."""
        params = self.mi.traverse(emitter)
        m = _matrix(params["to_world"])
        d = -m[:3, 2] / np.linalg.norm(m[:3, 2])
        e = self.value(params, "irradiance", self.texture_of(i, "irradiance"), self.where_of[i])
        return d, np.broadcast_to(np.asarray(1.0 if e is None else e, dtype=np.float64), 3).copy()

    def env_emitter(self, i: int, emitter) -> SceneEnvironment:
        props, where = self.props[i], self.where_of[i]
        if self.plugin[i] == "constant":
            params = self.mi.traverse(emitter)
            v = self.value(params, "radiance", self.texture_of(i, "radiance"), where)
            rgb = np.broadcast_to(np.asarray(1.0 if v is None else v, dtype=np.float64), 3)
            return SceneEnvironment("builtin:uniform?value=" + ",".join(f"{x:.9g}" for x in rgb))
        if "filename" not in props:
            raise SpecError(f"{where}: envmap without a filename (a bitmap-valued envmap is not supported)")
        f = self.resolve_file(str(props["filename"]))
        scale = float(props.get("scale", 1.0))
        rot = np.eye(3)
        if "to_world" in props:
            m = _matrix(props["to_world"])[:3, :3]
            u, s, vt = np.linalg.svd(m)
            if s.max() - s.min() > 1e-6 * s.max() or np.linalg.det(m) <= 0:
                raise SpecError(f"{where}: the envmap's to_world must be a rotation (it scales unevenly "
                                "or mirrors)")
            rot = u @ vt
        return SceneEnvironment(str(f), scale, rot)

    def bounces(self) -> int:
        """The bounces the scene's integrator asks for (docs/formats.md): ``direct`` or ``max_depth`` 2: 0;
        ``max_depth`` 3: 1; Mitsuba's default ``max_depth`` −1 (also with no integrator) or more than 3: 1, with a
        note that one bounce is modelled; ``max_depth`` 1 (only the emitters are seen) is an error."""
        ints = self.kids_of(0, "integrator")
        if not ints:
            warn_note(self.notes, f"{self.path}: no integrator: Mitsuba's default path tracer (max_depth -1) is "
                                  "read as direct light and one bounce (only one bounce is modelled)")
            return 1
        i = ints[0]
        plugin, where = self.plugin[i], self.where_of[i]
        if plugin == "direct":
            return 0
        depth = int(self.props[i].get("max_depth", -1))
        if plugin not in ("path", "volpath", "volpathmis", "prb", "prb_basic", "direct_projective", "prb_projective"):
            warn_note(self.notes, f"{where}: integrator {plugin!r} is read as direct light and one bounce")
            return 1
        if depth in (0, 1):
            raise SpecError(f"{where}: integrator {plugin!r} with max_depth {depth} renders only what the camera "
                            "sees directly (no reflected light): nothing to precompute")
        if depth == 2:
            return 0
        if depth != 3:
            warn_note(self.notes, f"{where}: integrator {plugin!r} with max_depth {depth}: only one bounce is "
                                  "modelled (max_depth 3)")
        return 1

    def views(self, mscene) -> list[View]:
        out = []
        sensors = {s.id(): s for s in mscene.sensors()}
        for i in self.kids_of(0, "sensor"):
            sid = self.ids[i]
            sensor = sensors.get(sid)
            if sensor is None:
                continue
            params = self.mi.traverse(sensor)
            m = _matrix(params["to_world"])
            origin, up, fwd, side = m[:3, 3], m[:3, 1], m[:3, 2], m[:3, 0]
            if np.dot(side, np.cross(up, fwd)) <= 0:
                raise SpecError(f"{self.where_of[i]}: the sensor's to_world mirrors the image, which allfreq's "
                                "camera cannot")
            w, h = (int(x) for x in sensor.film().size())
            name = sid if not sid.startswith("_allfreq_") else f"sensor{len(out)}"
            out.append(View.from_frame(name, origin, fwd, up, float(params["x_fov"]), w, h))
        return out


def read(path: Path) -> Scene:
    """Read a Mitsuba 3 XML scene (see the module docstring for what is mapped)."""
    with scalar_variant():  # the ray backend may hold another variant: restored after
        return _read(Path(path))


@contextmanager
def scalar_variant():
    """Mitsuba with its ``scalar_rgb`` variant set, the variant before restored after (if there was one)."""
    mi = _mitsuba()
    old = mi.variant()
    mi.set_variant("scalar_rgb")
    try:
        yield mi
    finally:
        if old:
            mi.set_variant(old)


def _read(path: Path) -> Scene:
    r = _Reader(path)
    r.check_plugins()
    mscene = r.instantiate()
    shapes = {s.id(): s for s in mscene.shapes()}
    objects = []
    for i in r.kids_of(0, "shape"):
        sid, plugin = r.ids[i], r.plugin[i]
        if sid.startswith("_allfreq_"):
            name = Path(str(r.props[i]["filename"])).stem if "filename" in r.props[i] else plugin
        else:
            name = sid
        where = f"{path}: shape {name!r}"
        shape = shapes[sid]
        bsdfs = r.kids_of(i, "bsdf")
        r.textures = []
        if bsdfs:
            spec = r.bsdf(bsdfs[0], r.mi.traverse(shape.bsdf()), "", where)
        else:
            spec = {"type": "diffuse", "reflectance": DEFAULT_REFLECTANCE}
        mesh = r.geometry(i, shape, where, textured=bool(r.textures))
        textures, spec = place_textures(r.textures, spec, mesh, r.notes, where)
        objects.append(SceneObject(name, mesh, load_material(spec, where), textures=textures))
    if not objects:
        raise SpecError(f"{path}: the scene has no shapes")
    env = r.environment(mscene)
    views = r.views(mscene)
    bounces = r.bounces()
    notes = r.notes + [n for o in objects for n in o.mesh.notes]
    return Scene(objects, source=str(path), notes=notes, environment=env, views=views, bounces=bounces)
