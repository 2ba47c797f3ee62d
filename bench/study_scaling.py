"""How a study scales: the same cases on 1 local Dask worker, then on 2, in one run.

    .venv/bin/python -m bench.study_scaling [--suite random:20] [--controllers decomposition direct]

Each cluster is started and warmed up (imports, drive calibration) before its clock starts; the
clock stops when the last row is on disk. Prints both wall times, the speed-up (target: 2
workers at least 1.8x faster on a 40-case study) and whether both runs wrote the same numbers
(the wall-clock timings apart).
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from pathlib import Path

from bench.common import parser
from service.controllers.registry import REGISTRY
from service.study import run, suites

TIMINGS = {"compute_time_s", "wall_time_s", "solve_time_ms", "wall_s"}


def numbers(out: Path) -> dict[str, str]:
    """Each case's row without the timings, as canonical JSON."""
    def strip(value):
        if isinstance(value, dict):
            return {k: strip(v) for k, v in value.items() if k not in TIMINGS}
        return [strip(v) for v in value] if isinstance(value, list) else value

    rows = (json.loads(line) for line in (out / run.RESULTS).read_text().splitlines())
    return {r["case"]: json.dumps(strip(r), sort_keys=True) for r in rows}


def timed(todo: list[run.Case], workers: int, out: Path) -> float:
    """The study's wall time; prints how busy the workers were (the cases' own time over
    workers x wall time: what the engine lost) and the machine's load meanwhile."""
    with run.cluster(workers) as client:
        began = time.perf_counter()
        summary = run.run_study(client, todo, out)
        elapsed = time.perf_counter() - began
    assert summary.ran == len(todo), summary
    busy = sum(json.loads(line)["wall_s"] for line in (out / run.RESULTS).open())
    print(f"{workers} worker(s): {elapsed:.1f} s, workers busy {busy / (workers * elapsed):.0%}, "
          f"load average {os.getloadavg()[0]:.1f} at the end")
    return elapsed


def main() -> None:
    options = parser(__doc__)
    options.add_argument("--suite", default="random:20")
    options.add_argument("--controllers", nargs="+", choices=REGISTRY.names(),
                         default=["decomposition", "direct"])
    args = options.parse_args()
    todo = run.cases(suites.load(args.suite), args.controllers)
    with tempfile.TemporaryDirectory() as tmp:
        one, two = Path(tmp, "one"), Path(tmp, "two")
        serial = timed(todo, 1, one)
        parallel = timed(todo, 2, two)
        same = numbers(one) == numbers(two)
    print(f"{len(todo)} cases ({args.suite} x {' '.join(args.controllers)}), MuJoCo included")
    print(f"1 worker  {serial:7.1f} s")
    print(f"2 workers {parallel:7.1f} s")
    print(f"speed-up  {serial / parallel:7.2f}x (target >= 1.8x); same numbers: {same}")


if __name__ == "__main__":
    main()
