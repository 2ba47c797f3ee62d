"""The benchmarks, each run from the repository's root as `.venv/bin/python -m bench.X`.

Numerical libraries run single-threaded here, as in the service's workers (they read the
setting once, at load, so before anything imports numpy): a bench measures a worker's CPU time,
and OpenBLAS's threads on a large product had made it up to twice the wall time."""

import os

from service.planning.pool import SINGLE_THREADED

os.environ.update(SINGLE_THREADED)
