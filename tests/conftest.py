"""Shared fixtures and named tolerances for the test suite."""

from __future__ import annotations

import numpy as np
import pytest

#: Round-off of float64 transforms on arrays of a few thousand entries: ~1e-16 × log2(N) levels × growth.
TOL_F64 = 1e-12
#: float32 round-off (eps 6e-8) accumulated over up to 8 Haar levels on values of order 1.
TOL_F32 = 1e-5


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20040621)


def blob_on_floor(folder, blob_material: str, floor_material: str):
    """The small test scene of the glossy and bounce tests: a 2,500-vertex bumpy sphere over a 900-vertex 4 × 4
    floor, and the two-disc environment (``discs.exr``) beside it. Returns (scene TOML, EXR) paths."""
    from allfreq import images
    from allfreq.bench.glossy_study import discs_environment

    toml = folder / "blob.toml"
    toml.write_text('[[objects]]\nmesh = "builtin:blob?vertices=2500"\nname = "blob"\n'
                    f'material = "{blob_material}"\ntransform = {{ translate = [0, 0.62, 0], scale = 0.7 }}\n'
                    '[[objects]]\nmesh = "builtin:ground?vertices=900&size=4"\nname = "floor"\n'
                    f'material = "{floor_material}"\n')
    exr = folder / "discs.exr"
    images.write_image(exr, discs_environment(256))
    return toml, exr


def run_cli(args, capsys):
    """Run the CLI in-process; return (exit code, stdout, stderr)."""
    from allfreq.cli import main

    code = main([str(a) for a in args])
    out = capsys.readouterr()
    return code, out.out, out.err


#: Each ``allfreq bench`` suite's ``--quick`` rows, computed once per test session and shared: the report test
#: (tests/test_bench.py) and the tests that hold a suite's numbers to a bound (the Mitsuba and XML cross-checks)
#: read the same run instead of repeating it (the Mitsuba suite alone is about three minutes here).
_QUICK_ROWS: dict[str, list] = {}


@pytest.fixture(scope="session")
def quick_rows(tmp_path_factory):
    """``quick_rows(name)``: the rows of ``allfreq bench NAME --quick`` (run on first use; its pictures in
    ``quick_rows.image_dir``)."""
    from allfreq.bench import _IMAGES, _suites

    image_dir = tmp_path_factory.mktemp("bench_images")
    table = _suites()

    def get(name: str) -> list:
        if name not in _QUICK_ROWS:
            kw = {"image_dir": image_dir} if name in _IMAGES else {}
            with pytest.MonkeyPatch.context() as mp:
                mp.setenv("ALLFREQ_CACHE", str(tmp_path_factory.mktemp("bench_cache")))
                _QUICK_ROWS[name] = table[name](quick=True, **kw)
        return _QUICK_ROWS[name]

    get.image_dir = image_dir
    return get
