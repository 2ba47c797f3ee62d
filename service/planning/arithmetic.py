"""What numerical libraries read once, when they load, so that the same request does the same
arithmetic under any load and on any x86-64 machine. Set in every process the pool starts
(workers, helpers), in a study's dask workers and in the test suite, before numpy loads there.

- One thread each (BLAS, OpenMP): a worker is one core, and no sum is split by the load.
- The same kernels on every x86-64 CPU with AVX2 and FMA: numpy's AVX-512 loops and the
  OpenBLAS kernel chosen for the CPU at hand (SkylakeX, Zen, ...) round some sums, dot
  products and functions otherwise in the last bit, and an NLP solve (optimal, the MPC)
  carries that to 1e-6 in an answer: the README example's answers made on one machine
  differed in 3771 values on another, an AVX2 one (docs/benchmarks.md, session 35). numpy's
  AVX-512 loops are turned off and OpenBLAS runs its Haswell kernels. Elsewhere (another
  architecture, an older x86) nothing is pinned. A value already set is kept.
"""

from __future__ import annotations

import os
import platform
from pathlib import Path

SINGLE_THREADED = {name: "1" for name in (
    "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "BLIS_NUM_THREADS",
    "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS")}
SAME_KERNELS = {"NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR",
                "OPENBLAS_CORETYPE": "Haswell"}


def _cpu_flags() -> set[str]:
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return set()
    line = next((row for row in text.splitlines() if row.startswith("flags")), "")
    return set(line.partition(":")[2].split())


def child_environment() -> dict[str, str]:
    """The variables for a process about to start: SINGLE_THREADED always, SAME_KERNELS on
    x86-64 with AVX2 and FMA; names already in the environment left as they are."""
    values = dict(SINGLE_THREADED)
    if platform.machine().lower() in ("x86_64", "amd64") and {"avx2", "fma"} <= _cpu_flags():
        values |= SAME_KERNELS
    return {name: value for name, value in values.items() if name not in os.environ}
