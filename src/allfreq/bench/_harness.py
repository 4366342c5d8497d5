"""Tiny benchmark harness: setup outside the timed region, best-of-N timing, JSON + markdown output."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path


def best_time(fn: Callable[[], object], repeat: int = 20, warmup: int = 2) -> float:
    """Best wall time in seconds of ``fn()`` over ``repeat`` runs after ``warmup`` untimed runs.

    The minimum is the least noisy estimate on a shared machine (other load only ever adds time).
    """
    for _ in range(warmup):
        fn()
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def markdown_table(rows: list[dict[str, object]]) -> str:
    if not rows:
        return ""
    keys = list(dict.fromkeys(k for r in rows for k in r))  # the union of the rows' columns, in order
    out = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    for r in rows:
        out.append("| " + " | ".join(str(r.get(k, "")) for k in keys) + " |")
    return "\n".join(out)


def cache_dir() -> Path:
    """Where benchmarks keep their set-up data between runs: ``$ALLFREQ_CACHE`` or ``~/.cache/allfreq``."""
    path = Path(os.environ.get("ALLFREQ_CACHE", Path.home() / ".cache" / "allfreq"))
    path.mkdir(parents=True, exist_ok=True)
    return path
