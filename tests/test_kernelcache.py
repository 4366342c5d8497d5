"""The kernel caches a change in another module made stale are removed (``allfreq._kernelcache``): numba checks a
cached kernel against its own source file only."""

from __future__ import annotations

import os

from allfreq import _kernelcache


def _package(root):
    """A package of four modules: ``a`` compiles a kernel from ``b``'s helper (``from .b import``), ``e`` from ``b``
    too (``from . import b``), ``d`` imports a constant from ``c``, which compiles nothing. Each compiled module has
    a cache file, older than every source."""
    root.mkdir()
    (root / "__init__.py").write_text("")
    (root / "a.py").write_text("import numba as nb\nfrom .b import helper\n\n@nb.njit(cache=True)\ndef k(x):\n"
                               "    return helper(x)\n")
    (root / "b.py").write_text("import numba as nb\n\n@nb.njit(inline='always')\ndef helper(x):\n    return x\n")
    (root / "c.py").write_text("VALUE = 1\n")
    (root / "d.py").write_text("import numba as nb\nfrom .c import VALUE\n\n@nb.njit(cache=True)\ndef k(x):\n"
                               "    return x\n")
    (root / "e.py").write_text("import numba as nb\nfrom . import b\n\n@nb.njit(cache=True)\ndef k(x):\n"
                               "    return b.helper(x)\n")
    cache = root / "__pycache__"
    cache.mkdir()
    files = {m: [cache / f"{m}.k-5.py311.nbi", cache / f"{m}.k-5.py311.1.nbc"] for m in ("a", "d", "e")}
    for path in (p for fs in files.values() for p in fs):
        path.write_bytes(b"")
    for path in root.glob("*.py"):
        os.utime(path, (2_000_000_000, 2_000_000_000))
    for path in (p for fs in files.values() for p in fs):
        os.utime(path, (2_000_000_100, 2_000_000_100))
    return files


def test_a_kernels_cache_goes_when_a_compiled_module_it_imports_changes(tmp_path, monkeypatch):
    monkeypatch.delenv("ALLFREQ_KEEP_KERNEL_CACHE", raising=False)
    root = tmp_path / "pkg"
    files = _package(root)
    assert _kernelcache.invalidate(root) == 0  # every cache newer than every source: kept
    os.utime(root / "c.py", (2_000_000_200, 2_000_000_200))  # c compiles nothing: no kernel can hold its code
    assert _kernelcache.invalidate(root) == 0
    os.utime(root / "b.py", (2_000_000_300, 2_000_000_300))  # b's helper is inlined into a's and e's kernels
    assert sorted(p.name for p in _kernelcache.stale(root)) == sorted(p.name for p in files["a"] + files["e"])
    assert _kernelcache.invalidate(root) == 4
    assert not any(p.exists() for p in files["a"] + files["e"]) and all(p.exists() for p in files["d"])


def test_the_package_has_no_stale_kernel_cache_after_import():
    """``import allfreq`` ran :func:`invalidate` on the package itself: nothing stale is left for a kernel to load."""
    from pathlib import Path

    assert _kernelcache.stale(Path(_kernelcache.__file__).resolve().parent) == []
