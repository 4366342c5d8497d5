"""``allfreq bench``: the benchmark suite (setup outside the timed regions; ratios against limits or baselines
measured in the same run). ``--quick`` is a smoke test of about a minute; the full suite takes several minutes.

Suites: ``envmap`` (rotation + cube + Haar + top-M), ``precompute`` (ray throughput end to end against raw
Embree), ``relight`` (light and view changes at 100,000 vertices against the memory-bandwidth bound and
scipy.sparse), ``viewer`` (light-drag latency and orbit frame time in headless Chromium), ``errors`` (image
error against the reference over K, M, N and the cube size), ``sh`` (spherical harmonics against wavelets),
``mitsuba`` (an external cross-check, skipped without Mitsuba 3), ``glossy`` (the glossy representations
against the reference and, where installed, Mitsuba 3: issue 11), ``formats`` (Mitsuba XML scenes end to end),
``textures`` (a textured asset through the XML, glTF and OBJ readers against Mitsuba 3), ``materials`` (Mitsuba's
plastic, blend, principled and suns on it, against Mitsuba 3), ``relief`` (normal and bump maps, a textured alpha
and a glTF asset's maps on it, against Mitsuba 3 and the exact reference). ``--results docs/results.md`` writes
the page of tables and plots; ``--report docs/results.json`` makes it again from a saved run.
"""

from __future__ import annotations

import json
import platform
import time
from pathlib import Path

from .._fileutil import atomic_path
from .._version import __version__
from ._harness import markdown_table

__all__ = ["SUITES", "run"]


def _tables(rows: list[dict]) -> str:
    """One markdown table per kind of row (the ``benchmark`` column)."""
    groups: dict[str, list[dict]] = {}
    for r in rows:
        groups.setdefault(str(r.get("benchmark", "")), []).append(
            {k: v for k, v in r.items() if k not in ("image", "panels")})
    return "\n\n".join(markdown_table(g) for g in groups.values())


def _suites():
    from . import (
        envmap_rotation,
        error_study,
        glossy_study,
        materials,
        mitsuba_check,
        precompute_throughput,
        relief,
        relight_speed,
        scale,
        scene_formats,
        sh_baseline,
        textured,
        viewer_latency,
    )

    return {"envmap": envmap_rotation.run, "precompute": precompute_throughput.run, "relight": relight_speed.run,
            "viewer": viewer_latency.run, "errors": error_study.run, "sh": sh_baseline.run,
            "mitsuba": mitsuba_check.run, "glossy": glossy_study.run, "formats": scene_formats.run,
            "textures": textured.run, "materials": materials.run, "relief": relief.run, "scale": scale.run}


SUITES = ("envmap", "precompute", "relight", "viewer", "errors", "sh", "mitsuba", "glossy", "formats", "textures",
          "materials", "relief", "scale")
#: Suites that write pictures (into the results' image folder) take an ``image_dir`` argument.
_IMAGES = ("sh", "mitsuba", "glossy", "formats", "textures", "materials", "relief")


def _commit() -> str | None:
    """The git commit the package runs from (a ``+`` when its checkout has changes), None outside a checkout."""
    import subprocess

    here = Path(__file__).resolve().parent
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=here, capture_output=True, text=True,
                              timeout=10)
        # the run's own outputs (docs/results.*, docs/img/results/) do not count as changes to the code
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", ".",
                                ":(top,exclude)docs"], cwd=here, capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    if head.returncode:
        return None
    return head.stdout.strip() + ("+" if dirty.stdout.strip() else "")


def run(suites: list[str] | None = None, quick: bool = False, json_out: Path | None = None,
        markdown_out: Path | None = None, results: Path | None = None, echo=print) -> dict:
    """Run the suites; return ``{"meta": ..., "results": {suite: rows}}`` and optionally write JSON / markdown.

    ``results`` (e.g. ``docs/results.md``) writes the whole report: the JSON beside it (``results.json``), the
    pictures and plots under ``img/results/`` beside it, and the page (:func:`allfreq.bench.report.write_report`).
    """
    import os

    from ..errors import SpecError

    names = list(suites or SUITES)
    unknown = sorted(set(names) - set(SUITES))
    if unknown:
        raise SpecError(f"unknown benchmark suite {unknown[0]!r} (allowed: {', '.join(SUITES)})")
    table = _suites()
    rows_by, md, seconds = {}, [], {}
    image_dir = Path(results).parent / "img" / "results" if results else None
    if results and json_out is None:
        json_out = Path(results).with_suffix(".json")
    for name in names:
        t0 = time.perf_counter()
        kw = {"image_dir": image_dir} if name in _IMAGES else {}
        if results and name == "scale" and not quick:  # make results' hour: the 2M row is bench scale's alone
            from . import scale

            kw["sizes"] = scale.RESULTS_SIZES
        rows = table[name](quick=quick, **kw)
        rows_by[name] = rows
        seconds[name] = round(time.perf_counter() - t0, 1)
        block = f"## {name}\n\n{_tables(rows)}\n\n({seconds[name]:.1f} s)"
        md.append(block)
        echo("\n" + block)
    doc = {"meta": {"allfreq": __version__, "quick": quick, "python": platform.python_version(),
                    "machine": platform.machine(), "cores": os.cpu_count(),
                    "date": time.strftime("%Y-%m-%d %H:%M:%S"), "seconds": seconds, "commit": _commit()},
           "results": rows_by}
    if json_out:
        with atomic_path(json_out) as tmp:
            tmp.write_text(json.dumps(doc, indent=2))
    if results:
        from .report import write_report

        write_report(doc, Path(results))
        echo(f"wrote {results} (and {json_out})")
    if markdown_out:
        with atomic_path(markdown_out) as tmp:
            tmp.write_text("\n\n".join(md) + "\n")
    return doc
