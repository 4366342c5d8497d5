"""The ``allfreq`` command line: a thin layer of subcommands over the Python API.

Every user error (bad file, bad value) is reported as one line ``allfreq: error: …`` with exit code 2.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .errors import AllfreqError

__all__ = ["main", "build_parser"]


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (exit code 2) instead of a usage block."""

    def error(self, message: str):  # type: ignore[override]
        raise _UsageError(f"{self.prog}: {message}")


class _UsageError(Exception):
    pass


def _pow2_size(text: str) -> int:
    from .envmap import check_cube_size

    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    try:
        return check_cube_size(n, "size")
    except AllfreqError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _int_at_least(text: str, low: int) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if n < low:
        raise argparse.ArgumentTypeError(f"{n} must be at least {low}")
    return n


def _positive_int(text: str) -> int:
    return _int_at_least(text, 1)


def _nonnegative_int(text: str) -> int:
    return _int_at_least(text, 0)


# --------------------------------------------------------------------------------------------- envmap
def _cmd_envmap_info(args: argparse.Namespace) -> int:
    from . import envmap

    env = envmap.load(args.path, layout=args.layout, clamp=args.clamp)
    info = env.info()
    if args.json:
        print(json.dumps({
            "name": info.name, "layout": info.layout, "resolution": info.resolution,
            "power": info.power.tolist(), "mean_radiance": info.mean_radiance.tolist(),
            "brightest_direction": info.brightest_dir.tolist(),
            "brightest_radiance": info.brightest_radiance.tolist(),
            "clamped_pixels": getattr(env, "clamped", 0),
        }, indent=2))
    else:
        print("\n".join(info.lines()))
        if getattr(env, "clamped", 0):
            print(f"clamped       {env.clamped} invalid pixel(s) replaced by 0")
    return 0


def _cmd_envmap_convert(args: argparse.Namespace) -> int:
    from . import envmap

    env = envmap.load(args.input, layout=args.in_layout, clamp=args.clamp)
    paths = envmap.save(env, args.output, layout=args.layout, size=args.size)
    if not args.quiet:
        for p in paths:
            print(f"wrote {p}")
    return 0


def _cmd_envmap_preview(args: argparse.Namespace) -> int:
    from . import envmap, plots

    if Path(args.output).suffix.lower() != ".png":
        raise AllfreqError(f"{args.output}: the preview is a PNG file (use a .png name)")
    env = envmap.load(args.input, layout=args.in_layout, clamp=args.clamp)
    res = plots.envmap_preview(env, args.output, n=args.size, terms=args.terms, exposure=args.exposure)
    if not args.quiet:
        print(f"wrote {args.output}: {res['terms']} terms, relative L2 error {100 * res['relative_l2']:.2f}%")
    return 0


def _cmd_envmap_list(args: argparse.Namespace) -> int:
    from .envmap import BUILTINS

    for name, (_, defaults, doc) in BUILTINS.items():
        params = "&".join(f"{k}={v}" for k, v in defaults.items())
        print(f"builtin:{name:<8} {doc}\n    parameters: {params}")
    return 0


# --------------------------------------------------------------------------------------------- factor
def _terms_list(text: str) -> list[int]:
    try:
        ks = [int(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of integers") from None
    if not ks or min(ks) < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: every K must be at least 1")
    return sorted(set(ks))


def _cmd_factor(args: argparse.Namespace) -> int:
    from . import brdf, factor, plots

    if args.report:
        specs = args.specs or list(factor.REPORT_SPECS)
        for s in specs:
            brdf.load(s)  # fail fast on a bad spec, before any long work
        rows = factor.report(specs, args.terms, resolution=args.resolution)
        if args.json:
            print(json.dumps(rows, indent=2))
        elif args.markdown:
            print(factor.report_markdown(rows))
        else:
            print(f"{'BRDF':<34} {'K':>3} {'matrix':>9} {'continuous':>11}")
            for r in rows:
                print(f"{r['brdf']:<34} {r['K']:>3} {100 * r['matrix']:>8.2f}% {100 * r['continuous']:>10.2f}%")
        return 0
    if len(args.specs) != 1:
        raise AllfreqError("give exactly one BRDF spec (or use --report for several)")
    if len(args.terms) != 1:
        raise AllfreqError("--plot and --out take a single K (lists are for --report)")
    if not (args.plot or args.out):
        raise AllfreqError("nothing to do: add --report, --plot OUT.png or --out FILE.npz")
    if args.plot and not args.plot.lower().endswith(".png"):
        raise AllfreqError(f"{args.plot}: the plot is a PNG file (use a .png name)")
    fac = factor.factorize(args.specs[0], terms=args.terms[0], resolution=args.resolution, method=args.method)
    if args.plot:
        plots.factor_plot(fac, args.plot, title=args.specs[0])
        print(f"wrote {args.plot}")
    if args.out:
        fac.save(args.out)
        print(f"wrote {args.out}")
    print(f"{args.specs[0]}: K = {fac.terms}, relative L2 error {100 * fac.matrix_error():.2f}% on the samples")
    return 0


# --------------------------------------------------------------------------------------------- precompute
def _cpca_triple(text: str) -> tuple[int, int, int]:
    """``--cpca CLUSTER,BASIS,KEEP``: three integers."""
    try:
        a, b, c = (int(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not three integers CLUSTER,BASIS,KEEP") from None
    return a, b, c


def _memory_size(text: str) -> int:
    """``--max-memory``: megabytes, or a size with a unit (``4G``, ``4GB``, ``3000M``, ``2.5g``)."""
    t = text.strip().upper().removesuffix("B")
    scale = {"K": 1e-3, "M": 1.0, "G": 1e3, "T": 1e6}.get(t[-1:], None)
    try:
        mb = float(t[:-1]) * scale if scale is not None else float(t)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a size (4G, 3000M, or megabytes)") from None
    if not mb >= 1:
        raise argparse.ArgumentTypeError(f"{text!r} is below 1 MB")
    return int(mb)


def _cmd_precompute(args: argparse.Namespace) -> int:
    from .precompute import Settings, precompute

    cfg = Settings(cube=args.cube, terms=args.terms, keep=args.keep, supersample=args.supersample,
                   storage=args.storage, backend=args.backend, brdf_resolution=args.brdf_resolution,
                   chunk=args.chunk, memory_mb=args.memory_mb, max_memory_mb=args.max_memory_mb,
                   glossy=args.glossy, vis_cube=args.vis_cube,
                   sharp_objects=args.sharp_objects, budget=args.budget, bounces=args.bounces,
                   bounce_rays=args.bounce_rays, bounce_weight=args.bounce_weight, refine=args.refine,
                   max_vertices=args.max_vertices, refine_threshold=args.refine_threshold,
                   textured_tail=args.textured_tail, compress=args.compress, cpca_cluster=args.cpca[0],
                   cpca_basis=args.cpca[1], cpca_keep=args.cpca[2])
    if args.lobe_limit is not None:  # else Settings' own (viewside.LOBE_LIMIT_DEGREES): one default, not two
        cfg.lobe_limit = args.lobe_limit
    prt = precompute(args.scene, args.out, cfg, material=args.material, quiet=args.quiet, scheduler=args.scheduler,
                     workers=args.workers)
    if not args.quiet:
        print("\n".join(prt.summary()))
    return 0


def _cmd_info(args: argparse.Namespace) -> int:
    from .prt import read_prt

    prt = read_prt(args.path, verify=not args.no_verify)
    if args.json:
        attrs = {k: v for k, v in prt.attrs.items() if k != "hashes"}
        print(json.dumps(attrs, indent=2))
    else:
        print("\n".join(prt.summary()))
    return 0


# --------------------------------------------------------------------------------------------- render
def _light_flags(q: argparse.ArgumentParser, light_terms: bool) -> None:
    q.add_argument("--env", default=None,
                   help="environment: image file, folder of faces, or builtin:NAME (default: the scene's own, from "
                        "its Mitsuba envmap/constant emitter or TOML [environment])")
    q.add_argument("--rotate-light", action="append", default=[], metavar="AXIS:DEG",
                   help="rotate the environment (repeatable, applied in order); AXIS:START:STOP with --frames")
    q.add_argument("--light-exposure", type=float, default=0.0, help="scale the lighting by 2^EV")
    q.add_argument("--clamp", action="store_true", help="replace NaN/Inf/negative radiance in the map with 0")
    if light_terms:
        q.add_argument("--light-terms", type=_positive_int, default=200, help="wavelet terms M (default 200)")
        q.add_argument("--terms", type=_positive_int, default=None, help="use only the first K BRDF terms")
        q.add_argument("--sharp-lights", type=int, default=16, metavar="J",
                       help="directional lights taken out of the map's bright part for objects precomputed with "
                            "--glossy split or lobe (default 16; 0: none)")
        q.add_argument("--bounce-blur", type=float, default=4.0, metavar="DEG",  # relight.BOUNCE_BLUR_DEGREES
                       help="σ in degrees of the spherical blur of the light that the bounce coefficients meet "
                            "(default 4; 0: unblurred; docs/interreflection.md)")
        q.add_argument("--bounce-light-terms", type=_positive_int, default=None, metavar="M",
                       help="wavelet terms of that blurred light (default min(64, --light-terms))")


def _camera_flags(q: argparse.ArgumentParser) -> None:
    q.add_argument("--view", default=None, metavar="NAME",
                   help="one of the scene's own cameras (a Mitsuba sensor, a glTF camera, a TOML [[views]]); by "
                        "default the first, where the scene has one and no --origin/--target is given")
    q.add_argument("--origin", default=None, help="camera position X,Y,Z (default: the scene's view, else frames "
                                                  "the scene)")
    q.add_argument("--target", default=None, help="point looked at X,Y,Z (default: the scene's centre)")
    q.add_argument("--up", default=None, help="up vector X,Y,Z (default 0,1,0)")
    q.add_argument("--fov", type=float, default=None, help="horizontal field of view in degrees (default: the "
                                                           "view's, else 40)")
    q.add_argument("--size", default=None, help="image size WxH (default: the view's film, else 640x480)")


def _material_flag(q: argparse.ArgumentParser) -> None:
    q.add_argument("--material", action="append", default=None, metavar="[NAME=]SPEC",
                   help="material of a bare mesh, or an override of the scene's: SPEC for every object, NAME=SPEC "
                        "for the object NAME (repeatable, later ones win), e.g. --material box=plastic:alpha=0.3")


def _output_flags(q: argparse.ArgumentParser) -> None:
    q.add_argument("--out", required=True, help=".exr (linear), .hdr, .png/.jpg (tonemapped), .mp4 or a folder")
    q.add_argument("--exposure", type=float, default=0.0, help="exposure of PNG/JPEG/MP4 output in stops")
    q.add_argument("--tonemap", choices=["clamp", "filmic"], default="clamp", help="tonemap curve for LDR output")
    q.add_argument("--spp", type=_positive_int, default=None,
                   help="samples per pixel, at most (default 16): adaptive antialiasing, 4 everywhere and all of them "
                        "at edges and where those 4 differ")
    q.add_argument("--no-background", action="store_true", help="black where rays miss the scene")


def _pick_view(views, name: str | None):
    """The scene's view called ``name`` (the first by default), or None where the scene has none."""
    from .scene import View

    views = [v if isinstance(v, View) else View.from_dict(v) for v in views or []]
    if name is None:
        return views[0] if views else None
    for v in views:
        if v.name == name:
            return v
    raise AllfreqError(f"--view {name}: the scene has no such view "
                       f"({'views: ' + ', '.join(v.name for v in views) if views else 'it has none'})")


def _camera(args: argparse.Namespace, vertices, views=()):
    """The camera of the flags, else of the scene's view (``--view``, default the first), else framing the scene."""
    from .render import Camera, default_camera, parse_size, parse_vec

    free = args.origin is not None or args.target is not None
    if free and args.view is not None:
        raise AllfreqError("--view and --origin/--target each set the camera: give one of them")
    view = None if free else _pick_view(views, args.view)
    if view is not None:
        size = parse_size(args.size) if args.size else (view.width, view.height)
        up = parse_vec(args.up, "--up") if args.up else view.up
        return Camera(view.origin, view.target, up, args.fov if args.fov is not None else view.fov, *size)
    size = parse_size(args.size or "640x480")
    fov = 40.0 if args.fov is None else args.fov
    up = parse_vec(args.up or "0,1,0", "--up")
    if not free:
        cam = default_camera(vertices, fov, size)
        return Camera(cam.origin, cam.target, up, fov, *size)
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    target = parse_vec(args.target, "--target") if args.target else 0.5 * (lo + hi)
    origin = parse_vec(args.origin, "--origin") if args.origin else default_camera(vertices, fov, size).origin
    return Camera(origin, target, up, fov, *size)


def _environment(args: argparse.Namespace, scene_env):
    """``--env``, else the scene's own environment (a dict from a .prt, or a SceneEnvironment)."""
    from . import envmap
    from .scene import SceneEnvironment

    if args.env is not None:
        return envmap.load(args.env, clamp=args.clamp)
    if scene_env is None:
        raise AllfreqError("no --env given and the scene has no environment of its own (pass --env FILE or "
                           "--env builtin:sky)")
    env = scene_env if isinstance(scene_env, SceneEnvironment) else SceneEnvironment.from_dict(scene_env)
    return env.load(clamp=args.clamp)


def _rotations(args: argparse.Namespace):
    """(static rotation, sweep (axis, start, stop) or None)."""
    from .envmap import parse_rotation, rotation_matrix

    static, sweep = np.eye(3), None
    for text in args.rotate_light:
        axis, degs = parse_rotation(text)
        if len(degs) == 2:
            if sweep is not None:
                raise AllfreqError("only one --rotate-light AXIS:START:STOP sweep is allowed")
            sweep = (axis, degs[0], degs[1])
        else:
            static = rotation_matrix(axis, degs[0]) @ static
    frames = getattr(args, "frames", None)
    if sweep is not None and frames is None:
        raise AllfreqError(f"--rotate-light {sweep[0]}:{sweep[1]:g}:{sweep[2]:g} is a sweep: add --frames N")
    if sweep is None and frames is not None:
        raise AllfreqError("--frames needs a sweep --rotate-light AXIS:START:STOP")
    return static, sweep


def _check_out(path: str, animation: bool) -> None:
    from pathlib import Path

    suffix = Path(path).suffix.lower()
    if animation:
        if suffix not in (".mp4", ".png", "") and "%" not in path:
            raise AllfreqError(f"{path}: an animation is written as .mp4, a PNG pattern (f_%03d.png) or a folder")
    elif suffix not in (".exr", ".hdr", ".png", ".jpg", ".jpeg"):
        raise AllfreqError(f"{path}: unknown image type (allowed: .exr, .hdr, .png, .jpg)")
    parent = Path(path).parent
    if str(parent) and not parent.exists() and "%" not in path and suffix:
        raise AllfreqError(f"{path}: output folder {parent} does not exist")


def _cmd_render(args: argparse.Namespace) -> int:
    import time

    from . import envmap
    from .images import write_image
    from .relight import Lighting, load
    from .render import DEFAULT_SPP, render_prt, write_animation

    static, sweep = _rotations(args)
    _check_out(args.out, sweep is not None)
    scene = load(args.prt, layout=args.layout)
    meta = scene.prt.attrs.get("scene", {})
    cam = _camera(args, scene.prt.vertices, meta.get("views", []))
    base = _environment(args, meta.get("environment"))
    if sweep is None:
        light = Lighting(base, args.light_terms, static, args.light_exposure, sharp_lights=args.sharp_lights,
                         bounce_blur=args.bounce_blur, bounce_terms=args.bounce_light_terms)
        t = scene.relight(light, terms=args.terms)
        raw = render_prt(scene, cam, t, light, spp=args.spp or DEFAULT_SPP, background=not args.no_background,
                         clamp=False)
        neg = float(-np.minimum(raw, 0.0).sum())
        img = np.maximum(raw, 0.0)
        write_image(args.out, img, args.exposure, args.tonemap)
        clamp_note = (f", clamped {100 * neg / max(float(img.sum()), 1e-30):.3f}% of the energy (negative)"
                      if neg > 0 else "")
        print(f"wrote {args.out}: relight {1e3 * t.seconds:.1f} ms, M = {t.light_terms}, sharp lights "
              f"{t.sharp_count}{clamp_note}")
        return 0
    axis, a, b = sweep
    full_turn = abs(abs(b - a) - 360.0) < 1e-9
    angles = np.linspace(a, b, args.frames, endpoint=not full_turn)
    times = []

    def frames():
        for ang in angles:
            r = envmap.rotation_matrix(axis, float(ang)) @ static
            light = Lighting(base, args.light_terms, r, args.light_exposure, sharp_lights=args.sharp_lights,
                             bounce_blur=args.bounce_blur, bounce_terms=args.bounce_light_terms)
            t0 = time.perf_counter()
            t = scene.relight(light, terms=args.terms)
            times.append(time.perf_counter() - t0)
            yield render_prt(scene, cam, t, light, spp=args.spp or DEFAULT_SPP, background=not args.no_background)

    written = write_animation(frames(), args.out, args.fps, args.exposure, args.tonemap)
    print(f"wrote {args.out} ({len(angles)} frames{'' if len(written) == 1 else ' as PNG'}): light change "
          f"(rotate + cube + Haar + top-M + relight) {1e3 * float(np.median(times)):.1f} ms median")
    return 0


def _cmd_reference(args: argparse.Namespace) -> int:
    from pathlib import Path

    from .images import write_image
    from .relight import Lighting
    from .render import DEFAULT_SPP, reference

    static, _ = _rotations(args)
    _check_out(args.out, False)
    if Path(args.scene).suffix.lower() == ".prt":
        from .prt import read_prt

        src = read_prt(args.scene)
        meta = src.attrs.get("scene", {})
        env, views = meta.get("environment"), meta.get("views", [])
    else:
        from .formats import load_scene

        src = load_scene(args.scene, args.material)
        env, views = src.environment, src.views
    cam = _camera(args, src.vertices, views)
    light = Lighting(_environment(args, env), 1, static, args.light_exposure)
    img = reference(src, cam, light, cube=args.cube, per_pixel=args.per_pixel, background=not args.no_background,
                    quiet=args.quiet, bounces=args.bounces, bounce_rays=args.bounce_rays,
                    spp=args.spp or DEFAULT_SPP, light_rays=args.light_rays)
    write_image(args.out, img, args.exposure, args.tonemap)
    if not args.quiet:
        print(f"wrote {args.out}")
    return 0


def _cmd_compare(args: argparse.Namespace) -> int:
    from .images import read_image
    from .metrics import compare, heatmap

    a, b = read_image(args.a), read_image(args.b)
    mask = None
    if args.mask:
        m = read_image(args.mask)
        mask = m.max(axis=-1) > 0
    res = compare(a, b, mask)
    if args.heatmap:
        heatmap(a, b, args.heatmap, mask)
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        print(f"relative RMSE       {100 * res['relative_rmse']:.3f}%")
        print(f"mean relative bias  {100 * res['mean_relative_bias']:+.3f}%")
        print(f"max abs error       {res['max_abs_error']:.6g}")
        print(f"PSNR                {res['psnr_db']:.2f} dB")
        print(f"FLIP (HDR, mean)    {res['flip']:.4f}")
        print(f"pixels              {res['pixels']}")
    return 0


# --------------------------------------------------------------------------------------------- bench
def _cmd_view(args: argparse.Namespace) -> int:
    from .viewer import serve

    if not 0 <= args.port <= 65535:
        raise AllfreqError(f"--port {args.port} must be from 0 to 65535")
    try:
        serve(args.prt, args.env, args.host, args.port, args.open, token=args.token, no_token=args.no_token,
              certfile=args.certfile, keyfile=args.keyfile)
    except KeyboardInterrupt:
        pass
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from ._fileutil import require_file
    from .viewer.export import export

    require_file(args.prt, ".prt file")
    export(args.prt, args.out, args.env)
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from pathlib import Path

    from .bench import run

    if args.report:
        from .bench.report import load, write_report

        src = Path(args.report)
        if not src.is_file():
            raise AllfreqError(f"{src}: no such benchmark JSON (write one with --json or --results)")
        try:
            doc = load(src)
        except ValueError as exc:
            raise AllfreqError(f"{src}: not a benchmark JSON ({exc})") from None
        if not isinstance(doc, dict) or "results" not in doc or "meta" not in doc:
            raise AllfreqError(f"{src}: not a benchmark JSON (no meta/results)")
        out = write_report(doc, Path(args.results) if args.results else src.with_suffix(".md"))
        print(f"wrote {out}")
        return 0
    if args.results and Path(args.results).suffix.lower() != ".md":
        raise AllfreqError(f"--results {args.results}: the page is markdown (.md)")
    run(args.suites, quick=args.quick, json_out=Path(args.json_out) if args.json_out else None,
        markdown_out=Path(args.markdown_out) if args.markdown_out else None,
        results=Path(args.results) if args.results else None)
    return 0


# --------------------------------------------------------------------------------------------- demo
def _cmd_demo(args: argparse.Namespace) -> int:
    from . import demo

    return demo.run(Path(args.out), quiet=args.quiet, quick=args.quick)


# --------------------------------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="allfreq", description="All-frequency relighting of glossy objects (PRT with separable BRDFs).")
    from ._version import __version__

    p.add_argument("--version", action="version", version=f"allfreq {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    env = sub.add_parser("envmap", help="inspect, convert and preview environment maps")
    esub = env.add_subparsers(dest="envmap_command", metavar="ACTION", parser_class=_Parser)
    esub.required = True

    def env_input(q: argparse.ArgumentParser, layout_flag: str) -> None:
        q.add_argument(layout_flag, dest="layout" if layout_flag == "--layout" else "in_layout",
                       choices=["latlong", "probe", "hcross", "vcross", "faces"], default=None,
                       help="layout of the input (default: from the aspect ratio)")
        q.add_argument("--clamp", action="store_true", help="replace NaN, Inf and negative radiance with 0")

    q = esub.add_parser("info", help="resolution, layout, total power and brightest direction")
    q.add_argument("path", help="image file, folder of six faces, or builtin:NAME")
    env_input(q, "--layout")
    q.add_argument("--json", action="store_true", help="print JSON")
    q.set_defaults(func=_cmd_envmap_info)

    q = esub.add_parser("convert", help="resample to another layout")
    q.add_argument("input")
    q.add_argument("output", help="output image (.exr, .hdr, .png) or, with --layout cube, a folder")
    q.add_argument("--layout", default="cross", choices=["cube", "latlong", "probe", "cross", "hcross", "vcross"],
                   help="output layout (default: cross, i.e. a horizontal cross)")
    q.add_argument("--size", type=_pow2_size, default=32, help="cube face resolution N (8..256, default 32)")
    env_input(q, "--in-layout")
    q.add_argument("--quiet", action="store_true")
    q.set_defaults(func=_cmd_envmap_convert)

    q = esub.add_parser("preview", help="cube cross beside its M-term Haar approximation (PNG)")
    q.add_argument("input")
    q.add_argument("output", help="PNG file to write")
    q.add_argument("--terms", type=_positive_int, default=200, help="wavelet terms M (default 200)")
    q.add_argument("--size", type=_pow2_size, default=32, help="cube face resolution N (default 32)")
    q.add_argument("--exposure", type=float, default=None, help="exposure in stops (default: automatic)")
    env_input(q, "--in-layout")
    q.add_argument("--quiet", action="store_true")
    q.set_defaults(func=_cmd_envmap_preview)

    q = esub.add_parser("list", help="list the built-in environments")
    q.set_defaults(func=_cmd_envmap_list)

    q = sub.add_parser("demo", help="run the main job on the built-in scene and write a contact sheet")
    q.add_argument("--out", default="allfreq-demo", help="output folder (default ./allfreq-demo)")
    q.add_argument("--quick", action="store_true", help="a small scene and tiny images (seconds; for tests)")
    q.add_argument("--quiet", action="store_true")
    q.set_defaults(func=_cmd_demo)

    q = sub.add_parser("factor", help="separable approximation of a BRDF: report, plot or save its terms")
    q.add_argument("specs", nargs="*", metavar="SPEC",
                   help="BRDF spec, e.g. plastic:alpha=0.2 (with --report, several; none = the standard table)")
    q.add_argument("--terms", type=_terms_list, default=[4], help="K, or a list such as 1,2,4,8 (default 4)")
    q.add_argument("--resolution", type=int, default=32, help="side of the light and view maps (default 32)")
    q.add_argument("--report", action="store_true", help="print the relative L2 error for each K")
    q.add_argument("--markdown", action="store_true", help="with --report: print a markdown table")
    q.add_argument("--json", action="store_true", help="with --report: print JSON")
    q.add_argument("--plot", metavar="OUT.png", help="draw the maps and polar slices of the lobe (one K)")
    q.add_argument("--method", choices=["svd", "nmf"], default="svd",
                   help="svd (Wang et al. 2004) or nmf (non-negative terms, as the split glossy mode uses)")
    q.add_argument("--out", metavar="FILE.npz", help="save the factorization (one K)")
    q.set_defaults(func=_cmd_factor)

    q = sub.add_parser("precompute", help="precompute wavelet-compressed transport into a .prt file")
    q.add_argument("scene", help="a scene (.toml, Mitsuba 3 .xml, glTF .gltf/.glb, .obj with its .mtl), "
                                 "builtin:demo, or a bare mesh (file or builtin:NAME) with --material")
    q.add_argument("--out", required=True, help="the .prt file to write")
    _material_flag(q)
    q.add_argument("--cube", type=_pow2_size, default=32, help="cube face resolution N (default 32)")
    q.add_argument("--terms", type=_positive_int, default=4, help="BRDF terms K (default 4; Lambert uses 1)")
    q.add_argument("--keep", type=_positive_int, default=128, help="coefficients kept per vector (default 128)")
    q.add_argument("--supersample", type=_positive_int, default=1, help="S×S rays per texel (default 1)")
    q.add_argument("--storage", choices=["f16", "q8"], default="f16",
                   help="f16: float16 values (default); q8: 8-bit values with a per-row scale")
    q.add_argument("--brdf-resolution", type=int, default=32, help="side of the light/view maps (default 32)")
    q.add_argument("--backend", choices=["auto", "embree", "mitsuba", "bruteforce"], default="auto",
                   help="ray engine: auto (default: Mitsuba 3 on CUDA or LLVM where it works, else Embree), embree, "
                        "mitsuba, or bruteforce (the slow reference)")
    q.add_argument("--glossy", choices=["lobe", "split", "separable"], default="lobe",
                   help="glossy representation: lobe (default: split, plus a per-pixel window about the mirror "
                        "direction for near-mirror lobes, GGX alpha up to about 0.2; other objects are split), "
                        "split (non-negative terms + sharp lights with the full BRDF, docs/glossy.md) or "
                        "separable (the K-term SVD of Wang et al. 2004 alone)")
    q.add_argument("--vis-cube", type=_positive_int, default=32,
                   help="face resolution of the visibility bits kept for the sharp lights (default 32, at most "
                        "--cube)")
    q.add_argument("--lobe-limit", type=float, default=None, metavar="DEG",
                   help="--glossy lobe: lobes wider than this take no window (default 60: GGX alpha up to about "
                        "0.22; 85 takes alpha 0.3 too, at the window's costs: docs/glossy.md)")
    q.add_argument("--sharp-objects", choices=["all", "glossy"], default="all",
                   help="objects that take the sharp lights with --glossy lobe or split: all (default) or only the "
                        "glossy ones (Lambertian objects then keep the whole map in their transport)")
    q.add_argument("--budget", choices=["equal", "add"], default="equal",
                   help="equal (default): the visibility bits come out of the transport's coefficients, so a "
                        "vertex stores no more than with --glossy separable; add: on top")
    q.add_argument("--textured-tail", choices=["split", "ratio"], default="split",
                   help="how the transport of a textured plastic or glTF pbr holds its texture: split (default: "
                        "each colour part its own view maps over shared light maps, the bytes of an untextured "
                        "object) or ratio (the material at the texture's mean times texel / mean); the sharp "
                        "lights and the near-mirror window take each pixel's own colour either way "
                        "(docs/textures.md)")
    q.add_argument("--compress", choices=["auto", "none", "cpca"], default="auto",  # allfreq.compress.CHOICES
                   help="the transport as stored: none (every vertex its N coefficients a term), cpca (clustered "
                        "PCA: each cluster's mean and principal vectors, each vertex its weights; smaller and faster "
                        "to relight, with the error info reports) or auto (default: cpca for the objects of at least "
                        "150,000 vertices, where it adds under half a point of error; "  # compress.AUTO_VERTICES
                        "docs/compression.md)")
    q.add_argument("--cpca", type=_cpca_triple, default=(128, 8, 256), metavar="CLUSTER,BASIS,KEEP",
                   help="with --compress cpca: vertices per cluster, principal vectors per cluster and term, "
                        "coefficients kept of each vector (default 128,8,256)")
    q.add_argument("--bounces", type=int, choices=[0, 1], default=None,
                   help="1: the transport also holds light reflected once by the scene's surfaces "
                        "(docs/interreflection.md); 0: direct light only. Default: what a Mitsuba XML's integrator "
                        "asks for (direct: 0, path max_depth 3: 1), else 1")
    q.add_argument("--bounce-rays", type=_positive_int, default=256,
                   help="bounce rays per vertex, a square number (default 256: a 16×16 stratified grid)")
    q.add_argument("--bounce-weight", type=float, default=16.0, metavar="W",
                   help="weight of a bounce coefficient against a direct one in the joint top-N selection of an "
                        "object with sharp lights (default 16; 1 to 1000)")
    q.add_argument("--refine", choices=["auto", "off"], default="auto",
                   help="auto (default): split the edges of coarse objects where the transport changes (sharp "
                        "shadows on a 2-triangle floor); off: the input meshes")
    q.add_argument("--max-vertices", type=int, default=0,
                   help="total vertex budget with refinement (default: the input's count + max(20000, a quarter))")
    q.add_argument("--refine-threshold", type=float, default=0.05,
                   help="relative transport difference along an edge above which it is split (default 0.05)")
    q.add_argument("--scheduler", default=None, metavar="tcp://HOST:8786",
                   help="run the chunks on an existing Dask cluster (started with `dask scheduler` and "
                        "`dask worker`); the file is the same as a single process writes")
    q.add_argument("--workers", type=_positive_int, default=0, metavar="N",
                   help="run the chunks on a local Dask cluster of N worker processes")
    q.add_argument("--chunk", type=_positive_int, default=2048, help="vertices per chunk (default 2048)")
    q.add_argument("--memory", type=_positive_int, default=1024, dest="memory_mb",
                   help="bound on the chunks' working memory in MB (default 1024)")
    q.add_argument("--max-memory", type=_memory_size, default=0, dest="max_memory_mb", metavar="SIZE",
                   help="refuse up front a run whose estimated peak memory exceeds SIZE (4G, 3000M, or MB; "
                        "default: three quarters of this machine's memory; docs/memory.md gives the formula)")
    q.add_argument("--quiet", action="store_true", help="no progress bar")
    q.set_defaults(func=_cmd_precompute)

    q = sub.add_parser("render", help="relight a .prt file and render an image or a light animation")
    q.add_argument("prt", metavar="FILE.prt")
    _light_flags(q, light_terms=True)
    _camera_flags(q)
    _output_flags(q)
    q.add_argument("--frames", type=_positive_int, default=None,
                   help="with --rotate-light AXIS:START:STOP: number of frames of the animation")
    q.add_argument("--fps", type=_positive_int, default=30, help="frames per second of an MP4 (default 30)")
    q.add_argument("--layout", choices=["rows", "columns"], default="columns",
                   help="transport layout (default columns, the faster one measured)")
    q.set_defaults(func=_cmd_render)

    q = sub.add_parser("reference", help="brute-force ground truth: full BRDF, full lighting, exact visibility")
    q.add_argument("scene", help="a .prt file (its geometry and materials), a scene file, builtin:demo, or a mesh")
    _material_flag(q)
    _light_flags(q, light_terms=False)
    _camera_flags(q)
    _output_flags(q)
    q.add_argument("--cube", type=_pow2_size, default=64, help="lighting and visibility cube N (default 64)")
    q.add_argument("--per-pixel", action="store_true", help="shade every pixel's own surface point (slower)")
    q.add_argument("--light-rays", type=_nonnegative_int, default=None, metavar="N",
                   help="Monte Carlo direct light, N rays a point (with --per-pixel, a pixel's, shared by its "
                        "--spp samples, every pixel taking all of them): environment, cosine and GGX-lobe sampling "
                        "mixed, the map's own radiance; 0: the quadrature over every texel of --cube (default: "
                        "2048 with --per-pixel, else 0). With --per-pixel the pixels whose samples disagree most "
                        "(the glints) take 7 times the samples again")
    q.add_argument("--bounces", type=int, choices=[0, 1], default=None,
                   help="0: direct light; 1: plus one bounce, Monte Carlo with its standard error printed "
                        "(default: as the .prt was precomputed, else 1)")
    q.add_argument("--bounce-rays", type=_positive_int, default=None,
                   help="bounce rays per shaded point, a square number (default 64; with --per-pixel and its "
                        "Monte Carlo light, 256 a pixel)")
    q.add_argument("--quiet", action="store_true")
    q.set_defaults(func=_cmd_reference)

    q = sub.add_parser("compare", help="error of image A against reference B: RMSE, bias, max, PSNR, FLIP")
    q.add_argument("a", metavar="A.exr", help="test image")
    q.add_argument("b", metavar="B.exr", help="reference image")
    q.add_argument("--mask", default=None, help="PNG whose non-black pixels are compared")
    q.add_argument("--heatmap", default=None, metavar="OUT.png", help="write the FLIP error map")
    q.add_argument("--json", action="store_true")
    q.set_defaults(func=_cmd_compare)

    q = sub.add_parser("view", help="interactive browser viewer: orbit, zoom, rotate the light (local server)")
    q.add_argument("prt", metavar="FILE.prt")
    q.add_argument("--env", action="append", default=[], metavar="ENV",
                   help="environment file or builtin:NAME to offer (repeatable; the built-ins are always offered)")
    q.add_argument("--port", type=int, default=8000, help="port (default 8000; 0 picks a free one)")
    q.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1, this machine only)")
    q.add_argument("--open", action="store_true", help="open the page in the default browser")
    q.add_argument("--token", default=None,
                   help="access token the page, files and WebSocket require (default: a random one off loopback, "
                        "none on 127.0.0.1)")
    q.add_argument("--no-token", action="store_true", help="no access token (refused off loopback)")
    q.add_argument("--certfile", default=None, metavar="PEM", help="serve HTTPS/WSS with this certificate")
    q.add_argument("--keyfile", default=None, metavar="PEM", help="... and this private key")
    q.set_defaults(func=_cmd_view)

    q = sub.add_parser("export", help="the viewer as a static folder: relights and orbits with no server")
    q.add_argument("prt", metavar="FILE.prt")
    q.add_argument("--out", required=True, metavar="DIR", help="the folder to write (an earlier export is replaced)")
    q.add_argument("--env", action="append", default=[], metavar="ENV",
                   help="environment file or builtin:NAME it carries (repeatable; default: the scene's own, "
                        "builtin:studio and builtin:sky)")
    q.set_defaults(func=_cmd_export)

    q = sub.add_parser("bench", help="run the benchmark suite (ratios against limits and same-run baselines)")
    q.add_argument("suites", nargs="*", metavar="SUITE",
                   help="envmap precompute relight viewer errors sh mitsuba glossy formats textures materials relief "
                        "scale (default: all; allfreq.bench.SUITES)")
    q.add_argument("--quick", action="store_true", help="small sizes: a smoke test of about a minute")
    q.add_argument("--json", dest="json_out", default=None, help="write the results as JSON")
    q.add_argument("--markdown", dest="markdown_out", default=None, help="write the tables as markdown")
    q.add_argument("--results", default=None, metavar="PAGE.md",
                   help="write the report: PAGE.md with plots under img/results/ and PAGE.json beside it")
    q.add_argument("--report", default=None, metavar="RESULTS.json",
                   help="make the report page again from a saved JSON (measures nothing)")
    q.set_defaults(func=_cmd_bench)

    q = sub.add_parser("info", help="summary of a .prt file")
    q.add_argument("path")
    q.add_argument("--json", action="store_true", help="print the file's metadata as JSON")
    q.add_argument("--no-verify", action="store_true", help="skip the hash check of every array")
    q.set_defaults(func=_cmd_info)
    return p


def _show_warning(message, category, filename, lineno, file=None, line=None):
    """What a scene or mesh reader approximated: one line ``allfreq: warning: …`` on stderr."""
    from .mesh import MeshWarning
    from .scene import SceneWarning

    if issubclass(category, (SceneWarning, MeshWarning)):
        print(f"allfreq: warning: {message}", file=sys.stderr)
    else:
        _default_showwarning(message, category, filename, lineno, file, line)


_default_showwarning = warnings.showwarning


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``allfreq`` console script; returns the exit code."""
    with warnings.catch_warnings():
        warnings.showwarning = _show_warning
        return _main(argv)


def _main(argv: Sequence[str] | None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        t0 = time.perf_counter()
        code = int(args.func(args) or 0)
        if getattr(args, "timing", False):
            print(f"done in {time.perf_counter() - t0:.2f} s", file=sys.stderr)
        return code
    except _UsageError as exc:
        print(f"allfreq: error: {str(exc).removeprefix('allfreq: ')}", file=sys.stderr)
        return 2
    except AllfreqError as exc:
        print(f"{exc.prefix}{exc}", file=sys.stderr)
        return exc.exit_code
    except (FileNotFoundError, PermissionError, IsADirectoryError, NotADirectoryError) as exc:
        print(f"allfreq: error: {exc.filename or ''}: {exc.strerror}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("allfreq: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

