"""A whole light change with today's code against the code of before the bounce (issue 12: "a light change costs
what it costs today"), as in docs/interreflection.md ("Run time"):

    .venv/bin/python benchmarks/light_change_vs_before.py [--vertices 100000] [--terms 4] [--env builtin:studio]
                                                          [--reps 4] [--no-visibility]

The code of before the bounce is this checkout's commit ``d61c723^``, taken out with ``git archive`` into the
cache folder and imported beside today's package as ``allfreq_pre``. Each side relights the torus knot of
``allfreq bench relight`` from the file its own code writes at its defaults (today: ``--bounces 1`` and
``--bounces 0``, both without receiver refinement, which the old code did not have: the same mesh). A light
change builds the rotated ``Lighting`` and relights (the sharp lights' visibility looked up, unless
``--no-visibility``: the viewer's path, whose page does the lookup). The three light changes alternate in one
process, 15 rotations per repetition; the medians are printed with their ratio to before. The first run
precomputes the three files (about a minute each at 100k vertices).
"""

from __future__ import annotations

import argparse
import io
import subprocess
import sys
import tarfile
import time
from pathlib import Path

import numpy as np

from allfreq import relight
from allfreq.bench._harness import cache_dir
from allfreq.bench.relight_speed import MATERIAL
from allfreq.precompute import Settings, precompute

BEFORE = "d61c723^"  # the parent of the commit that added --bounces


def _old_package(root: Path) -> Path:
    """The package of ``BEFORE`` as ``root/allfreq_pre`` (made once)."""
    pkg = root / "allfreq_pre"
    if not pkg.exists():
        repo = Path(__file__).resolve().parent.parent
        tar = subprocess.run(["git", "-C", str(repo), "archive", BEFORE, "src/allfreq"], capture_output=True,
                             check=True).stdout
        tmp = root / "extract"
        with tarfile.open(fileobj=io.BytesIO(tar)) as t:
            t.extractall(tmp, filter="data")
        (tmp / "src" / "allfreq").rename(pkg)
    return pkg


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--vertices", type=int, default=100_000)
    ap.add_argument("--terms", type=int, default=4)
    ap.add_argument("--env", default="builtin:studio")
    ap.add_argument("--reps", type=int, default=4)
    ap.add_argument("--no-visibility", action="store_true")
    a = ap.parse_args()
    root = cache_dir() / "before_the_bounce"
    root.mkdir(parents=True, exist_ok=True)
    _old_package(root)
    sys.path.insert(0, str(root))
    import allfreq_pre.relight as pre

    scene = f"builtin:torus_knot?vertices={a.vertices}"
    old = root / f"knot_{a.vertices}_k{a.terms}.prt"
    if not old.exists():  # written by the old code, in its own process
        code = ("import sys; sys.path.insert(0, sys.argv[1]); from allfreq_pre.precompute import Settings, "
                "precompute; precompute(sys.argv[2], sys.argv[3], Settings(cube=32, terms=int(sys.argv[4]), "
                "keep=128), material=sys.argv[5], quiet=True)")
        subprocess.run([sys.executable, "-c", code, str(root), scene, str(old), str(a.terms), MATERIAL], check=True)
    files = {}
    for bounces in (0, 1):
        files[bounces] = cache_dir() / f"knot_{a.vertices}_k{a.terms}_today_b{bounces}_unrefined.prt"
        if not files[bounces].exists():  # no receiver refinement: the old code had none (same vertices)
            precompute(scene, files[bounces], Settings(cube=32, terms=a.terms, keep=128, bounces=bounces,
                                                       refine="off"), material=MATERIAL, quiet=True)
    vis = not a.no_visibility
    so, s0, s1 = pre.load(old), relight.load(files[0]), relight.load(files[1])
    counts = {s.prt.vertices.shape[0] for s in (so, s0, s1)}
    if len(counts) != 1:
        raise SystemExit(f"the three files hold different meshes ({sorted(counts)} vertices)")
    env_old, env_new = pre.Lighting(a.env).base, relight.Lighting(a.env).base
    for s, lib, env in ((so, pre, env_old), (s0, relight, env_new), (s1, relight, env_new)):
        s.relight(lib.Lighting(env, 200), visibility=vis)  # column layout and kernels, outside the timing
    runs = {"before the bounce": (so, pre, env_old), "--bounces 0 today": (s0, relight, env_new),
            "--bounces 1 today (default)": (s1, relight, env_new)}
    times: dict[str, list[float]] = {k: [] for k in runs}
    for rep in range(a.reps):
        for deg in np.linspace(0, 90, 15) + 0.37 * rep:
            for name, (s, lib, env) in runs.items():
                t0 = time.perf_counter()
                s.relight(lib.Lighting(env, 200, lib.rotation(f"y:{deg:.3f}")), visibility=vis)
                times[name].append(time.perf_counter() - t0)
    base = float(np.median(times["before the bounce"]))
    print(f"{counts.pop()} vertices, K = {a.terms}, {a.env}, visibility lookup {'on' if vis else 'off'}, "
          f"{len(times['before the bounce'])} light changes each")
    for name, t in times.items():
        m = float(np.median(t))
        print(f"  {name:30s} {1e3 * m:7.2f} ms  {m / base:.3f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
