"""Run the benchmark suite: ``python benchmarks/run.py [--quick] [--json OUT]``.

Benchmarks print ratios against limits or baselines measured in the same run; absolute times drift on a
shared machine.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_envmap  # noqa: E402
import bench_precompute  # noqa: E402
import bench_relight  # noqa: E402
from _harness import markdown_table  # noqa: E402

SUITES = {"envmap": bench_envmap.run, "precompute": bench_precompute.run, "relight": bench_relight.run}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("suites", nargs="*", help=f"suites to run (default all: {', '.join(SUITES)})")
    args = ap.parse_args()
    results = {}
    unknown = set(args.suites) - set(SUITES)
    if unknown:
        ap.error(f"unknown suite(s) {sorted(unknown)}")
    for name in args.suites or SUITES:
        rows = SUITES[name](quick=args.quick)
        results[name] = rows
        print(f"\n## {name}\n")
        print(markdown_table(rows))
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
