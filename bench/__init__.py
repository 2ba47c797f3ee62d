"""The benchmarks, each run from the repository's root as `.venv/bin/python -m bench.X`.

Numerical libraries run as in the service's workers (service/planning/arithmetic.py: one thread
each, the same kernels on any x86-64 CPU; they read the setting once, at load, so before
anything imports numpy): a bench measures a worker's CPU time, and OpenBLAS's threads on a
large product had made it up to twice the wall time."""

import os

from service.planning.arithmetic import child_environment

os.environ.update(child_environment())
