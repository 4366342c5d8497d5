"""Run the benchmark suite from a checkout: ``python benchmarks/run.py [--quick] [SUITE ...]``.

The suites live in the package (``allfreq.bench``) so that ``allfreq bench`` runs them too.
"""

from __future__ import annotations

import sys

from allfreq.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", *sys.argv[1:]]))
