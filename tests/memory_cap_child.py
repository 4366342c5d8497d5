"""Run by tests/test_precompute.py in a subprocess: one precompute under an address-space cap.

``python memory_cap_child.py OUT CHUNK CAP_MB``: warms the process up (imports, the JIT caches, the ray engine's
threads, the material's factorization) with a small run, then caps the address space (``RLIMIT_AS``) at what it
uses now plus ``CAP_MB`` and precomputes a 10k-vertex knot with chunks of ``CHUNK`` vertices. Exit 0: it fitted;
3: it ran out of address space (a MemoryError, or a thread whose stack could not be mapped).
"""

import resource
import sys
from pathlib import Path

import scipy.sparse  # noqa: F401 - imported before the cap (an import under it fails in its own way)

from allfreq.precompute import Settings, precompute

SCENE = "builtin:torus_knot?vertices=10000"
MATERIAL = "roughconductor:alpha=0.3"
SETTINGS = dict(cube=16, keep=64, bounces=0, refine="off", backend="embree", memory_mb=100_000)


def vm_size() -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmSize:"):
            return int(line.split()[1]) * 1024
    raise RuntimeError("no VmSize")


def main() -> int:
    out, chunk, cap_mb = Path(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
    warm = out.with_name(out.stem + "-warm.prt")  # its own: the test runs two children side by side
    precompute("builtin:torus_knot?vertices=500", warm, Settings(chunk=256, **SETTINGS), material=MATERIAL,
               quiet=True)
    cap = vm_size() + cap_mb * 1_000_000
    resource.setrlimit(resource.RLIMIT_AS, (cap, resource.getrlimit(resource.RLIMIT_AS)[1]))
    try:
        precompute(SCENE, out, Settings(chunk=chunk, max_memory_mb=100_000, **SETTINGS), material=MATERIAL,
                   quiet=True)
    except MemoryError:
        return 3
    except RuntimeError as exc:  # the ray engine's threads: their stacks are address space too
        if "can't start new thread" in str(exc):
            return 3
        raise
    return 0


if __name__ == "__main__":
    sys.exit(main())
