"""``allfreq bench``: the benchmark suite (setup outside the timed regions; ratios against limits or baselines
measured in the same run). ``--quick`` is a smoke test of about a minute; the full suite takes several minutes.

Suites: ``envmap`` (rotation + cube + Haar + top-M), ``precompute`` (ray throughput end to end against raw
Embree), ``relight`` (light and view changes at 100,000 vertices against the memory-bandwidth bound and
scipy.sparse).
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


def _suites():
    from . import envmap_rotation, precompute_throughput, relight_speed

    return {"envmap": envmap_rotation.run, "precompute": precompute_throughput.run, "relight": relight_speed.run}


SUITES = ("envmap", "precompute", "relight")


def run(suites: list[str] | None = None, quick: bool = False, json_out: Path | None = None,
        markdown_out: Path | None = None, echo=print) -> dict:
    """Run the suites; return ``{"meta": ..., "results": {suite: rows}}`` and optionally write JSON / markdown."""
    from ..errors import SpecError

    names = list(suites or SUITES)
    unknown = sorted(set(names) - set(SUITES))
    if unknown:
        raise SpecError(f"unknown benchmark suite {unknown[0]!r} (allowed: {', '.join(SUITES)})")
    table = _suites()
    results, md = {}, []
    for name in names:
        t0 = time.perf_counter()
        rows = table[name](quick=quick)
        results[name] = rows
        block = f"## {name}\n\n{markdown_table(rows)}\n\n({time.perf_counter() - t0:.1f} s)"
        md.append(block)
        echo("\n" + block)
    doc = {"meta": {"allfreq": __version__, "quick": quick, "python": platform.python_version(),
                    "machine": platform.machine(), "date": time.strftime("%Y-%m-%d %H:%M:%S")},
           "results": results}
    if json_out:
        with atomic_path(json_out) as tmp:
            tmp.write_text(json.dumps(doc, indent=2))
    if markdown_out:
        with atomic_path(markdown_out) as tmp:
            tmp.write_text("\n\n".join(md) + "\n")
    return doc
