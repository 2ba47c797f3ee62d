"""`mecaplan study`: its arguments, and the run from suite to report with a progress bar.

Imports of Dask and matplotlib wait for the command itself, so `mecaplan serve` stays light.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from service.controllers.registry import REGISTRY

HELP = ("run every (world, controller) case of a suite through the service pipeline, MuJoCo "
        "included, on Dask; write DIR/results.jsonl (resumable: rerun the same command to "
        "finish), DIR/summary.md and DIR/index.html. A case is one world with one controller "
        "under one disturbance (--disturbance).")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--suite", required=True, help=(
        "paper (Table 3 destinations from the origin and the case study), random:N (the seeded "
        "bench worlds), maze:N, narrow:N (passages 1-5 cm wider than the body with its "
        "clearance), or a JSON file of requests in the API's format (a list, or id -> "
        "request; each case sends it with its one controller)"))
    parser.add_argument("--out", required=True, type=Path, metavar="DIR",
                        help="the study's directory")
    parser.add_argument("--controllers", nargs="+", choices=REGISTRY.names(),
                        default=list(REGISTRY.names()), help="default: all")
    parser.add_argument("--disturbance", action="append", metavar="SPEC", help=(
        "run every case under this disturbance too (repeatable): none, push:IMPULSE@FRACTION "
        "(N s, at that fraction of the case's duration), slip:FRICTION_SCALE, payload:KG, "
        "wheel_noise:STD[:SEED]; default none alone"))
    parser.add_argument("--seed", type=int, default=1, help=(
        "seeds the generated worlds and every request's planner.seed (a file's request keeps "
        "its own); the same seed gives the same numbers"))
    parser.add_argument("--workers", type=int, default=None, help=(
        "local worker processes, one thread each; default: one per core"))
    parser.add_argument("--scheduler", default=None, metavar="tcp://HOST:8786", help=(
        "run on this existing Dask cluster instead (docker/study-compose.yaml starts one)"))


def main(args: argparse.Namespace) -> None:
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    from service.study import disturbances, report, run, suites

    try:
        chosen = tuple(dict.fromkeys(  # the undisturbed run first: what "acted" compares with
            [disturbances.NONE, *(disturbances.parse(s) for s in args.disturbance or [])]))
        todo = run.cases(suites.load(args.suite, args.seed), args.controllers, chosen)
    except ValueError as error:  # suites.SuiteError too
        sys.exit(f"mecaplan study: {error}")
    args.out.mkdir(parents=True, exist_ok=True)
    bar = Progress(TextColumn("study"), BarColumn(), MofNCompleteColumn(),
                   TextColumn("failed {task.fields[failed]}"), TimeElapsedColumn(),
                   TextColumn("ETA"), TimeRemainingColumn())
    task = bar.add_task("cases", total=len(todo), failed=0)

    def progress(done: int, total: int, failures: int) -> None:
        if bar.tasks[0].completed == 0:  # resumed cases are not speed: the ETA starts here
            bar.reset(task, completed=done, total=total, failed=failures)
        bar.update(task, completed=done, total=total, failed=failures)

    try:
        with run.cluster(args.workers, args.scheduler) as client, bar:
            summary = run.run_study(client, todo, args.out, progress=progress)
    except ValueError as error:  # results.jsonl of another study
        sys.exit(f"mecaplan study: {error}")
    except KeyboardInterrupt:
        sys.exit(f"mecaplan study: interrupted; every finished case is in "
                 f"{args.out / run.RESULTS}: run the same command to do the rest")
    figures = report.write(args.out, {case.id for case in todo})
    print(f"{summary.total} cases: {summary.skipped} already done, {summary.ran} run, "
          f"{summary.failed} failed; report: {args.out / 'index.html'}, "
          f"{args.out / 'summary.md'} ({len(figures)} figures)")
