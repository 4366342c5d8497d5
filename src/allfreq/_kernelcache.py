"""Stale numba caches of kernels whose inlined code changed in another module.

numba keys a ``cache=True`` kernel's machine code on its own source file only (its documented limitation: "cache
invalidation fails to recognize changes in symbols defined in a different file"). Our kernels inline helpers
from other modules (``sharp._shade_sharp`` inlines ``brdftable._lookup_one``; ``viewside._lobe_sampled`` the
table's and the cube's helpers), so an edit of ``brdftable.py`` alone left them running the old code, tests
included. :func:`invalidate` removes a module's cache files (``__pycache__/<module>.*.nbi`` / ``.nbc``) when any
module it imports from the package, directly or not, is newer than the oldest of them. It runs once at
``import allfreq``, before any kernel loads its cache; an installed, unedited package finds nothing to remove.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

#: ``from .a.b import c, d`` / ``from .. import a`` (relative imports: the package imports itself only so).
_FROM = re.compile(r"^\s*from\s+(\.+)([\w.]*)\s+import\s+\(?([^)#\n]*)", re.M)


#: What marks a module with compiled kernels or helpers (only their code can be inlined into a kernel): a plain
#: substring test (``nb.njit``, ``numba.njit``, ``nb.vectorize``, ``guvectorize``), 7× faster than a regex scan.
_JIT = ("njit", "vectorize")


def import_graph(root: Path) -> dict[Path, set[Path]]:
    """Each module file under the package ``root`` that compiles numba code, and the ones of those it imports
    (relative imports, direct ones only): a kernel can inline only compiled code, so a change elsewhere cannot
    reach its machine code."""
    texts: dict[Path, str] = {}
    for path in root.rglob("*.py"):
        if "__pycache__" in path.parts:
            continue
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError):
            continue
        if any(m in text for m in _JIT):
            texts[path] = text
    graph: dict[Path, set[Path]] = {}
    for path, text in texts.items():
        deps: set[Path] = set()
        for dots, mod, names in _FROM.findall(text):
            base = path.parent
            for _ in range(len(dots) - 1):
                base = base.parent
            target = base.joinpath(*mod.split(".")) if mod else base
            if mod:
                deps.update(c for c in (target.with_suffix(".py"), target / "__init__.py") if c.is_file())
            for name in names.split(","):  # names that are modules themselves (``from . import viewside``)
                name = name.split(" as ")[0].strip()
                if not name.isidentifier():
                    continue
                for cand in (target / f"{name}.py", target / name / "__init__.py"):
                    if cand.is_file():
                        deps.add(cand)
        deps.discard(path)
        graph[path] = {d for d in deps if d in texts}
    return graph


def _closure(graph: dict[Path, set[Path]], start: Path) -> set[Path]:
    seen: set[Path] = set()
    todo = list(graph.get(start, ()))
    while todo:
        p = todo.pop()
        if p not in seen:
            seen.add(p)
            todo.extend(graph.get(p, ()))
    return seen


def stale(root: Path) -> list[Path]:
    """The cache files under ``root`` older than a module their module imports (directly or not)."""
    graph = import_graph(root)
    out: list[Path] = []
    for module in graph:
        cache = module.parent / "__pycache__"
        if not cache.is_dir():
            continue
        files = list(cache.glob(f"{module.stem}.*.nb[ic]"))
        if not files:
            continue
        try:
            oldest = min(p.stat().st_mtime for p in files)
            newest_dep = max((d.stat().st_mtime for d in _closure(graph, module)), default=0.0)
        except FileNotFoundError:  # another process is removing or writing them
            continue
        if newest_dep > oldest:
            out.extend(files)
    return out


def _may_be_stale(root: Path) -> bool:
    """Whether any source under ``root`` is newer than the oldest cache file: stats only (a few ms), so an
    unedited install skips the import graph."""
    try:
        sources = max((p.stat().st_mtime for p in root.rglob("*.py") if "__pycache__" not in p.parts), default=0.0)
        caches = [p.stat().st_mtime for p in root.rglob("__pycache__/*.nb[ic]")]
    except OSError:
        return True
    return bool(caches) and sources > min(caches)


def invalidate(root: Path | None = None) -> int:
    """Remove :func:`stale`'s files (``ALLFREQ_KEEP_KERNEL_CACHE=1``: none); returns how many went."""
    if os.environ.get("ALLFREQ_KEEP_KERNEL_CACHE") == "1":
        return 0
    root = Path(__file__).resolve().parent if root is None else root
    if not _may_be_stale(root):
        return 0
    gone = 0
    for p in stale(root):
        try:
            p.unlink()
            gone += 1
        except OSError:  # read-only install, or another process got there first
            pass
    return gone


invalidate()  # at import: allfreq/__init__.py imports this module before any kernel's
