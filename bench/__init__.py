"""The benchmarks, each run from the repository's root as `.venv/bin/python -m bench.X`."""
