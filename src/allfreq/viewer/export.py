"""``allfreq export FILE.prt --out DIR``: the viewer as a static folder that relights and orbits with no server.

The folder holds the page (``index.html`` and its ES modules, as ``allfreq view`` serves them) and, under
``data/``, every payload the page would fetch from the server, one file per route (``/api/geometry`` →
``data/geometry.bin.gz``, ``/api/transport/0`` → ``data/transport-0.bin.gz``, ...), gzip-compressed where that
saves space; ``data/scene.json`` lists them (``"export": {"files": ...}``) and the page inflates them itself
(``DecompressionStream``), so any static web host serves the folder as it is. The light changes run in the page
(``static/envlight.js`` from each environment's base cubes, ``static/gpulight.js`` on the GPU): the page needs
WebGL2 with float render targets, says what GPU memory it needs, and has no *Reference* button (that frame is
the server's brute force).

Browsers refuse ES modules from ``file://``: serve the folder (``python -m http.server -d DIR``).
"""

from __future__ import annotations

import gzip
import json
import os
import shutil
from importlib import resources
from pathlib import Path

from ..errors import InputError

__all__ = ["export", "payloads", "page_viewer", "page_side_problem", "DEFAULT_ENVIRONMENTS", "MIN_SAVING"]

#: The environments an export carries unless told (after the scene's own, when it names one).
DEFAULT_ENVIRONMENTS = ("builtin:studio", "builtin:sky")
#: A payload is stored gzip-compressed when that saves at least this fraction of its bytes.
MIN_SAVING = 0.05
#: The mark of an export folder (``--out`` replaces a folder only if it holds one, or is empty).
MARK = ".allfreq-export"


def _routes(viewer, info: dict) -> dict:
    """Every route the page fetches (``info``: the scene JSON), with what makes its payload."""
    routes: dict[str, object] = {"/api/geometry": viewer.geometry, "/api/viewmaps": viewer.viewmaps,
                                 "/api/brdftables": viewer.brdf_tables, "/api/visbits": viewer.vis_bits}
    from .server import _texture_payload

    for i, o in enumerate(viewer.scene.objects):
        routes[f"/api/transport/{i}"] = lambda i=i: viewer.transport(i)
        for j, t in enumerate(o.textures if info["objects"][i]["textures"] else []):
            routes[f"/api/texture/{i}/{j}"] = lambda t=t: _texture_payload(t)
    for i in range(len(viewer.environments)):
        routes[f"/api/env/{i}"] = lambda i=i: viewer.background(i)
        routes[f"/api/lightbase/{i}"] = lambda i=i: viewer.light_base(i)
    if (info.get("occluders") or {}).get("objects"):  # the bounce inside the near-mirrors' windows
        routes["/api/occluders"] = viewer.occluders
    return routes


def page_viewer(prt, environments=(), scene=None):
    """A :class:`~allfreq.viewer.Viewer` of ``prt`` holding just the environments a page without a server carries:
    ``environments``, or the scene's own and :data:`DEFAULT_ENVIRONMENTS` where none are named."""
    from .server import Viewer

    chosen = list(environments) or list(DEFAULT_ENVIRONMENTS)
    viewer = Viewer(prt, chosen, scene=scene)
    keep = set(chosen)
    viewer.environments = [(name, env) for name, env in viewer.environments
                           if name in keep or name.startswith("scene:") and not environments]
    return viewer


def page_side_problem(viewer) -> tuple[str, str] | None:
    """Why the page cannot relight ``viewer``'s scene on its own light side, and the precompute setting that would
    let it (None where it can): indices past 16 bits."""
    for i, o in enumerate(viewer.scene.objects):
        if int(o.stored_index.max(initial=0)) > 0xFFFF:
            return (f"object {i}'s transport indices need more than 16 bits (cube {viewer.n}, bounce "
                    "coefficients): the page cannot relight it", "--cube 64 or less")
    return None


def payloads(viewer, info: dict) -> dict[str, bytes]:
    """Every payload the page fetches, by route (``info``: the scene JSON): what an export writes under ``data/``
    and what the notebook widget sends once."""
    return {route: make() for route, make in _routes(viewer, info).items()}


def _part(route: str) -> str:
    """The size report's name of a route."""
    name = route.removeprefix("/api/").split("/")[0]
    return {"env": "backgrounds", "lightbase": "light bases", "texture": "textures"}.get(name, name)


def export(prt: str | os.PathLike, out: str | os.PathLike, environments: list[str] | tuple[str, ...] = (),
           echo=print) -> dict:
    """Write the static viewer of ``prt`` into the folder ``out``; returns the size report.

    Parameters
    ----------
    prt : path
        The ``.prt`` file.
    out : path
        The folder to write (made; an earlier export there is replaced, any other non-empty folder refused).
    environments : list of str
        The environments it carries (files or ``builtin:NAME``); default: the scene's own, then
        :data:`DEFAULT_ENVIRONMENTS`.

    Returns
    -------
    dict
        ``{"parts": {part: {"raw": bytes, "stored": bytes}}, "total": bytes, "prt": bytes, "ratio": total / prt,
        "gpu_bytes": bytes, "environments": [name]}``; ``gpu_bytes`` is what the page uploads (everything but the
        light bases, one background at a time), about what it holds on the GPU.
    """
    from .server import STATIC_FILES

    out = Path(out)
    if out.exists() and (not out.is_dir() or (any(out.iterdir()) and not (out / MARK).exists())):
        raise InputError(f"--out {out}: exists and is not an earlier export (refusing to overwrite it)")
    viewer = page_viewer(prt, environments)
    try:
        problem = page_side_problem(viewer)
        if problem:
            raise InputError(f"{prt}: {problem[0]}; export a .prt precomputed with {problem[1]}")
        info = viewer.scene_info()
        parent = out.parent if str(out.parent) else Path(".")
        if not parent.is_dir():
            raise InputError(f"--out {out}: folder {parent} does not exist")
        tmp = parent / f".{out.name}.tmp-{os.getpid()}"
        shutil.rmtree(tmp, ignore_errors=True)
        try:
            report = _write(viewer, info, tmp, STATIC_FILES, echo)
            if out.exists():
                shutil.rmtree(out)
            os.replace(tmp, out)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
    finally:
        viewer.close()
    report["prt"] = Path(prt).stat().st_size
    report["ratio"] = report["total"] / max(report["prt"], 1)
    echo(_lines(report, out))
    return report


def _write(viewer, info: dict, tmp: Path, static_files: dict, echo) -> dict:
    data = tmp / "data"
    (tmp / "static").mkdir(parents=True)
    data.mkdir()
    static = resources.files("allfreq.viewer") / "static"
    page = (static / "index.html").read_text()
    page = page.replace('"/static/', '"static/').replace(
        '<meta charset="utf-8">', '<meta charset="utf-8">\n<meta name="allfreq-static" content="data/">')
    (tmp / "index.html").write_text(page)
    for name in static_files:
        (tmp / "static" / name).write_bytes((static / name).read_bytes())
    (tmp / MARK).write_text("written by allfreq export; --out replaces this folder\n")
    parts: dict[str, dict[str, int]] = {}
    files: dict[str, str] = {}
    gpu, background = 0, 0
    routes = _routes(viewer, info)
    for k, (route, make) in enumerate(routes.items()):
        raw = make()
        if route.startswith("/api/env/"):  # one background on the GPU at a time
            background = max(background, len(raw))
        elif route == "/api/occluders":  # the rays, and the page's cube of their hits' radiance as large again
            gpu += 2 * len(raw)
        elif not route.startswith("/api/lightbase/"):  # the light bases stay in JavaScript
            gpu += len(raw)
        name = route.removeprefix("/api/").replace("/", "-") + ".bin"
        raw_len, packed = len(raw), gzip.compress(raw, compresslevel=6, mtime=0)
        if len(packed) <= (1.0 - MIN_SAVING) * raw_len:
            name, raw = name + ".gz", packed
        (data / name).write_bytes(raw)
        files[route] = name
        p = parts.setdefault(_part(route), {"raw": 0, "stored": 0})
        p["raw"] += raw_len
        p["stored"] += len(raw)
        echo(f"export: {k + 1}/{len(routes)} {route} ({len(raw) / 2**20:.1f} MB)")
    info = dict(info, export={"files": files, "parts": parts})
    text = json.dumps(info).encode()
    (data / "scene.json").write_bytes(text)
    parts["scene.json"] = {"raw": len(text), "stored": len(text)}
    page_bytes = sum(f.stat().st_size for f in (tmp / "static").iterdir()) + (tmp / "index.html").stat().st_size
    parts["page"] = {"raw": page_bytes, "stored": page_bytes}
    return {"parts": parts, "total": sum(p["stored"] for p in parts.values()), "gpu_bytes": gpu + background,
            "environments": [name for name, _ in viewer.environments]}


def _lines(report: dict, out: Path) -> str:
    rows = [f"allfreq export: {out}/ ({len(report['environments'])} environments: "
            f"{', '.join(report['environments'])})"]
    for name, p in sorted(report["parts"].items(), key=lambda kv: -kv[1]["stored"]):
        rows.append(f"  {name:<12} {p['stored'] / 2**20:8.2f} MB" + (
            f"  (of {p['raw'] / 2**20:.2f} MB, gzip)" if p["stored"] < p["raw"] else ""))
    rows.append(f"  {'total':<12} {report['total'] / 2**20:8.2f} MB  = {report['ratio']:.2f}× the .prt "
                f"({report['prt'] / 2**20:.2f} MB); the page needs about {report['gpu_bytes'] / 2**20:.0f} MB "
                "of GPU memory")
    rows.append(f"  serve it: python -m http.server -d {out}  (browsers refuse ES modules from file://)")
    return "\n".join(rows)
