"""The ``allfreq`` command line: a thin layer of subcommands over the Python API.

Every user error (bad file, bad value) is reported as one line ``allfreq: error: …`` with exit code 2.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path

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


def _positive_int(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"{n} must be at least 1")
    return n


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
    fac = factor.factorize(args.specs[0], terms=args.terms[0], resolution=args.resolution)
    if args.plot:
        plots.factor_plot(fac, args.plot, title=args.specs[0])
        print(f"wrote {args.plot}")
    if args.out:
        fac.save(args.out)
        print(f"wrote {args.out}")
    print(f"{args.specs[0]}: K = {fac.terms}, relative L2 error {100 * fac.matrix_error():.2f}% on the samples")
    return 0


# --------------------------------------------------------------------------------------------- precompute
def _cmd_precompute(args: argparse.Namespace) -> int:
    from .precompute import Settings, precompute

    cfg = Settings(cube=args.cube, terms=args.terms, keep=args.keep, supersample=args.supersample,
                   storage=args.storage, backend=args.backend, brdf_resolution=args.brdf_resolution,
                   chunk=args.chunk, memory_mb=args.memory_mb)
    prt = precompute(args.scene, args.out, cfg, material=args.material, quiet=args.quiet)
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


# --------------------------------------------------------------------------------------------- demo
def _cmd_demo(args: argparse.Namespace) -> int:
    from . import demo

    return demo.run(Path(args.out), quiet=args.quiet)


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
    q.add_argument("--out", metavar="FILE.npz", help="save the factorization (one K)")
    q.set_defaults(func=_cmd_factor)

    q = sub.add_parser("precompute", help="precompute wavelet-compressed transport into a .prt file")
    q.add_argument("scene", help="scene .toml, builtin:demo, or a mesh (file or builtin:NAME) with --material")
    q.add_argument("--out", required=True, help="the .prt file to write")
    q.add_argument("--material", default=None, help="BRDF of a bare mesh, e.g. plastic:alpha=0.3")
    q.add_argument("--cube", type=_pow2_size, default=32, help="cube face resolution N (default 32)")
    q.add_argument("--terms", type=_positive_int, default=4, help="BRDF terms K (default 4; Lambert uses 1)")
    q.add_argument("--keep", type=_positive_int, default=128, help="coefficients kept per vector (default 128)")
    q.add_argument("--supersample", type=_positive_int, default=1, help="S×S rays per texel (default 1)")
    q.add_argument("--storage", choices=["f16", "q8"], default="f16",
                   help="f16: float16 values (default); q8: 8-bit values with a per-row scale")
    q.add_argument("--brdf-resolution", type=int, default=32, help="side of the light/view maps (default 32)")
    q.add_argument("--backend", choices=["embree", "bruteforce"], default="embree", help="ray engine")
    q.add_argument("--chunk", type=_positive_int, default=2048, help="vertices per chunk (default 2048)")
    q.add_argument("--memory", type=_positive_int, default=1024, dest="memory_mb",
                   help="bound on the chunks' working memory in MB (default 1024)")
    q.add_argument("--quiet", action="store_true", help="no progress bar")
    q.set_defaults(func=_cmd_precompute)

    q = sub.add_parser("info", help="summary of a .prt file")
    q.add_argument("path")
    q.add_argument("--json", action="store_true", help="print the file's metadata as JSON")
    q.add_argument("--no-verify", action="store_true", help="skip the hash check of every array")
    q.set_defaults(func=_cmd_info)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``allfreq`` console script; returns the exit code."""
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
        print(f"allfreq: error: {exc}", file=sys.stderr)
        return 2
    except (FileNotFoundError, PermissionError, IsADirectoryError, NotADirectoryError) as exc:
        print(f"allfreq: error: {exc.filename or ''}: {exc.strerror}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("allfreq: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

