"""The examples in the docstrings run as tests, so they never rot."""

from __future__ import annotations

import doctest
import importlib

import pytest

MODULES = ["allfreq.wavelet", "allfreq.envmap", "allfreq.brdf", "allfreq.brdf.base", "allfreq.factor",
           "allfreq.relight", "allfreq.formats", "allfreq.texture", "allfreq.images"]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.failed == 0
    if name != "allfreq.relight":  # relight's example needs a .prt file and is marked SKIP
        assert result.attempted > 0


def test_only_the_entry_point_imports_the_command_line():
    """The command line is a thin layer over the Python API: no module of the package imports ``allfreq.cli``
    (the benchmarks and the demo call the API), so nothing runs upward into it; ``__main__`` alone starts it."""
    import ast
    from pathlib import Path

    import allfreq

    root = Path(allfreq.__file__).parent
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root)
        if rel.name in ("cli.py", "__main__.py") and rel.parent == Path("."):
            continue
        package = ["allfreq", *rel.parent.parts]
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.ImportFrom):
                base = package[:len(package) - node.level + 1] if node.level else []
                mod = ".".join(base + ([node.module] if node.module else []))
                names = [mod] + [f"{mod}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            assert "allfreq.cli" not in names, f"{rel} imports allfreq.cli"
