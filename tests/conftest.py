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


def run_cli(args, capsys):
    """Run the CLI in-process; return (exit code, stdout, stderr)."""
    from allfreq.cli import main

    code = main([str(a) for a in args])
    out = capsys.readouterr()
    return code, out.out, out.err
