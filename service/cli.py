"""The `mecaplan` command: paper tables, the OpenAPI document, the server, studies."""

from __future__ import annotations

import argparse
import json
import os

from service.fleet import settings as fleet_cli


def point(xy: tuple[float, float]) -> str:
    return f"({xy[0]:.6f}, {xy[1]:.6f})"


def print_paper() -> None:
    from planners import paper

    print("Table 2: case-study paths (recomputed from the geometry)")
    print(f"{'case':<18}{'angle (deg)':>12}{'length (cm)':>14}")
    for row in paper.table2():
        print(f"{row.case:<18}{row.angle_deg:>12.2f}{row.length_cm:>14.2f}")
    print(f"The straight line (path 2) passes {100 * paper.straight_line_clearance():.2f} cm from "
          f"O; the shortest path keeping C = {100 * paper.CLEARANCE:.0f} cm is "
          f"{100 * paper.case_study_optimum():.2f} cm.")
    print()
    print(f"Table 3: destinations, n = {paper.TABLE3_SEGMENTS} (metres; angle in degrees)")
    print(f"{'':<4}{'x':>6}{'y':>6}{'beta':>8}{'a':>9}{'b':>9}{'c':>9}"
          f"{'last corner':>24}{'integrated end':>24}")
    for r in paper.table3():
        print(f"{r.name:<4}{r.destination[0]:>6.2f}{r.destination[1]:>6.2f}{r.beta_deg:>8.2f}"
              f"{r.a:>9.4f}{r.b:>9.4f}{r.c:>9.4f}"
              f"{point(r.last_corner):>24}{point(r.integrated_end):>24}")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="mecaplan", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("paper", help="print the paper's Table 2 and Table 3, recomputed")
    sub.add_parser("openapi", help="print the OpenAPI document of the service")
    serve = sub.add_parser("serve", help="run the HTTP service with uvicorn")
    serve.add_argument("--host", default="127.0.0.1")
    serve.add_argument("--port", type=int, default=8000)
    serve.add_argument("--workers", type=int, default=2, help="planning worker processes")
    serve.add_argument("--queue-size", type=int, default=8,
                       help="requests that may wait for a worker; beyond: 503")
    serve.add_argument("--deadline", type=float, default=60.0,
                       help="seconds a request may take, queue included; beyond: 504")
    serve.add_argument("--work-budget", type=float, default=15.0,
                       help="seconds of work one request may need (passed to the pipeline, "
                            "which refuses more with 422 WORK_TOO_LARGE)")
    serve.add_argument("--work-scale", default=None,
                       help="this machine's CPU seconds per second of the budget's fitted "
                            "machine for all but the robot's MuJoCo steps "
                            "(python -m bench.budget prints it; default: $MECAPLAN_WORK_SCALE, "
                            "else 1)")
    serve.add_argument("--sim-scale", default=None,
                       help="the same for the robot's own MuJoCo steps (default: "
                            "$MECAPLAN_SIM_SCALE, else 1)")
    serve.add_argument("--work-cpu-limit", type=float, default=None,
                       help="seconds of worker CPU time one request may use (default: no "
                            "limit but --deadline); beyond: 422 WORK_TOO_LARGE, the worker "
                            "replaced")
    serve.add_argument("--read-timeout", type=float, default=10.0,
                       help="seconds for a request's headers and body to arrive; beyond: 408")
    serve.add_argument("--max-connections", type=int, default=256,
                       help="open connections; beyond: 503")
    serve.add_argument("--grace-period", type=float, default=30.0,
                       help="seconds in-flight requests may take to finish after SIGTERM")
    serve.add_argument("--log-format", choices=("text", "json"), default="text")
    fleet_cli.add_arguments(serve)
    fleet_cli.add_keys_command(sub)
    # `mecaplan study` (service/study/command.py): many worlds on Dask, and their report.
    from service.study import command as study

    study.add_arguments(sub.add_parser("study", help=study.HELP, description=study.HELP))
    # `mecaplan vehicle` (service/vehicle/command.py): one simulated AGV on MQTT.
    from service.vehicle import command as vehicle

    vehicle.add_arguments(sub.add_parser("vehicle", help=vehicle.HELP, description=vehicle.HELP))
    args = parser.parse_args(argv)
    if args.command == "paper":
        print_paper()
    elif args.command == "openapi":
        from service.app import create_app

        print(json.dumps(create_app().openapi(), indent=2, sort_keys=True))
    elif args.command == "keys":
        fleet_cli.keys_main(args)
    elif args.command == "study":
        study.main(args)
    elif args.command == "vehicle":
        vehicle.main(args)
    else:
        from service.http.observability import configure_logging
        from service.server import ServerSettings, serve

        configure_logging(args.log_format)
        settings = fleet_cli.settings_from(args)
        refused = fleet_cli.refusal(args.host, settings, args.insecure)
        if refused:
            parser.error(refused)
        if args.work_cpu_limit is not None and not args.work_cpu_limit > 0:
            parser.error("--work-cpu-limit must be a positive number of seconds")
        from service.planning.scales import SCALES, scale_from

        for name, given in zip(SCALES, (args.work_scale, args.sim_scale), strict=True):
            text = os.environ.get(name) if given is None else given
            try:
                scale_from(name, text)
            except ValueError as error:
                parser.error(str(error))
            if text is not None:  # the workers, spawned later, read it from their environment
                os.environ[name] = text
        serve(ServerSettings(host=args.host, port=args.port, read_timeout_s=args.read_timeout,
                             max_connections=args.max_connections,
                             grace_period_s=args.grace_period),
              workers=args.workers, queue_size=args.queue_size, deadline_s=args.deadline,
              work_budget_s=args.work_budget, fleet_settings=settings,
              work_cpu_limit_s=args.work_cpu_limit)


if __name__ == "__main__":
    main()
