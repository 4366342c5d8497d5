"""Mitsuba's renderer in a loop (issue 28): what aborted the suite, and that it no longer does.

1. ``--renders`` (default 20) renders of the bench's textured scene in child processes
   (``allfreq.bench.mitsuba_xml.render``), after numba's kernels ran in this process;
2. as many renders in this process, beside those kernels, on the libLLVM that allfreq picks
   (``allfreq.visibility.mitsuba.find_libllvm``: the newest of at least ``MIN_LLVM``);
3. one child forced onto an older libLLVM (``--old``, default Debian's libLLVM 15 where it is installed): it
   aborts (exit -6) with ``LLVM ERROR: Cannot select: ... fmaximum``, the cause of the suite's abort.

Run from a checkout: ``.venv/bin/python benchmarks/mitsuba_render_loop.py``.
"""

from __future__ import annotations

import argparse
import glob
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--renders", type=int, default=20)
    old = sorted(glob.glob("/usr/lib/*/libLLVM-15.so*"))
    ap.add_argument("--old", default=old[-1] if old else None, help="an older libLLVM to show the abort with")
    args = ap.parse_args()
    from allfreq.bench import mitsuba_xml, textured
    from allfreq.precompute import Settings, precompute
    from allfreq.visibility.mitsuba import load_mitsuba

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        xml = textured.write_scene(tmp, (96, 72), 64, rings=24)
        precompute(xml, tmp / "warm.prt", Settings(max_vertices=3000), quiet=True)  # numba's kernels, here
        t0 = time.perf_counter()
        ok = sum(bool(np.isfinite(mitsuba_xml.render(xml)).all()) for _ in range(args.renders))
        print(f"child processes: {ok} of {args.renders} renders finished ({time.perf_counter() - t0:.1f} s)")
        mi = load_mitsuba("llvm_ad_rgb")
        if mi is None:
            print("Mitsuba's llvm_ad_rgb variant cannot run here: nothing more to measure")
            return 0
        print(f"this process: libLLVM {os.environ.get('DRJIT_LIBLLVM_PATH')}")
        ok = sum(bool(np.isfinite(np.array(mi.render(mi.load_file(str(xml)), spp=64))).all())
                 for _ in range(args.renders))
        print(f"this process, beside numba's kernels: {ok} of {args.renders} renders finished")
        if args.old:
            env = dict(os.environ, DRJIT_LIBLLVM_PATH=args.old)
            r = subprocess.run([sys.executable, "-m", "allfreq.bench.mitsuba_xml", str(xml), str(tmp / "x.exr"),
                                "llvm_ad_rgb", "16"], capture_output=True, text=True, env=env)
            line = next((x for x in r.stderr.splitlines() if "LLVM ERROR" in x), "(no LLVM ERROR line)")
            print(f"a child on {args.old}: exit {r.returncode}: {line[:100]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
