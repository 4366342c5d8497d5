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
