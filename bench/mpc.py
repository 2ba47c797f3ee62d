"""The MPC tracker against the same QP through Opti + IPOPT and against do-mpc's defaults, its
two references at several fractions of the limits (how many steps a wheel limit is active on),
and the controllers side by side, all in one run on the same problems.

    .venv/bin/python -m bench.mpc

Problems: an L of 2 m + 2 m at 0, 30 and 45 degrees, and the paper's Table 3 legs.
"""

from __future__ import annotations

import math
import time
import warnings

import casadi as ca
import numpy as np

from bench.common import parser
from planners import paper
from planners.control.base import rollout
from planners.control.decomposition import DecompositionController
from planners.control.direct import DirectController
from planners.control.metrics import measure
from planners.control.mpc import DIMS, MpcController, MpcSettings, wheel_map
from planners.control.optimal import OptimalController
from planners.geometry.polyline import Polyline
from planners.geometry.world import World
from planners.robot.body import Robot


def ell(degrees: float) -> Polyline:
    u = np.array([math.cos(math.radians(degrees)), math.sin(math.radians(degrees))])
    return Polyline(np.array([(0.0, 0.0), 2 * u, 2 * u + 2 * np.array([-u[1], u[0]])]))


PROBLEMS = {f"L {d}°": ell(d) for d in (0, 30, 45)} | {
    name: Polyline(np.array([(0.0, 0.0), goal])) for name, goal in paper.TABLE3_DESTINATIONS.items()
}


class OptiStep:
    """The same condensed QP, written with Opti and solved by IPOPT, warm-started."""

    def __init__(self, qp):
        size, rows = qp.H_dm.size1(), qp.A_dm.size1()
        self.opti = ca.Opti()
        self.a = self.opti.variable(size)
        self.g, self.lba, self.uba = (self.opti.parameter(size), self.opti.parameter(rows),
                                      self.opti.parameter(rows))
        self.h = self.opti.parameter(size, size)
        self.opti.minimize(0.5 * ca.mtimes([self.a.T, self.h, self.a]) + ca.dot(self.g, self.a))
        self.opti.subject_to(self.opti.bounded(self.lba, ca.mtimes(qp.A_dm, self.a), self.uba))
        self.opti.solver("ipopt", {"print_time": False},
                         {"print_level": 0, "sb": "yes", "warm_start_init_point": "yes"})

    def __call__(self, g, lba, uba, guess, h):
        for param, value in ((self.g, g), (self.lba, lba), (self.uba, uba), (self.h, h)):
            self.opti.set_value(param, value)
        self.opti.set_initial(self.a, guess)
        try:
            sol = self.opti.solve()
        except RuntimeError:
            return None, None
        return np.array(sol.value(self.a)).ravel(), sol.stats()["iter_count"]


def do_mpc_run(path: Polyline, robot: Robot, settings: MpcSettings):
    """The same tracking problem (position, heading and their rates, same weights, same wheel
    limits, same reference) posed the do-mpc way, with its default settings."""
    import do_mpc

    n, dt = settings.horizon, settings.dt
    m = wheel_map(robot)
    ref = MpcController().tracked(path, robot, 0.0)
    weights = ca.diag(ca.DM([settings.position_weight] * 2 + [settings.heading_weight]))
    rate_weights = ca.diag(ca.DM(settings.velocity_weight * np.array([1.0, 1.0, robot.k ** 2])))
    model = do_mpc.model.Model("discrete")
    p, v = model.set_variable("_x", "p", (DIMS, 1)), model.set_variable("_x", "v", (DIMS, 1))
    a = model.set_variable("_u", "a", (DIMS, 1))
    r, rv = model.set_variable("_tvp", "r", (DIMS, 1)), model.set_variable("_tvp", "rv", (DIMS, 1))
    model.set_rhs("p", p + dt * (v + 0.5 * dt * a))
    model.set_rhs("v", v + dt * a)
    model.setup()
    mpc = do_mpc.controller.MPC(model)
    mpc.settings.n_horizon, mpc.settings.t_step = n, dt
    mpc.settings.supress_ipopt_output()
    stage = ca.bilin(weights, p - r, p - r) + ca.bilin(rate_weights, v - rv, v - rv)
    mpc.set_objective(lterm=stage, mterm=ca.bilin(weights, p - r, p - r))
    mpc.set_rterm(a=settings.accel_weight)
    for i in range(4):  # |M v| and |M a| wheelwise, as two smooth one-sided constraints each
        for sign in (1, -1):
            mpc.set_nl_cons(f"w{i}{sign}", sign * ca.mtimes(m[i:i + 1], v), robot.max_wheel_speed)
            mpc.set_nl_cons(f"dw{i}{sign}", sign * ca.mtimes(m[i:i + 1], a),
                            robot.max_wheel_accel)
    template = mpc.get_tvp_template()
    clock = {"t": 0.0}

    def tvp(_):
        pos, vel, _, _ = ref.at(clock["t"] + dt * np.arange(n + 1))
        for k in range(n + 1):
            template["_tvp", k, "r"] = [*(pos[k] - path.points[0]), 0.0]
            template["_tvp", k, "rv"] = [*vel[k], 0.0]
        return template

    mpc.set_tvp_fun(tvp)
    mpc.setup()
    state = np.zeros((2 * DIMS, 1))
    mpc.x0 = state
    mpc.set_initial_guess()
    times, positions = [], [state[:2, 0].copy()]
    steps = int(math.ceil(ref.duration / dt)) + 40
    for step in range(steps):
        clock["t"] = step * dt
        began = time.perf_counter()
        u = mpc.make_step(state)
        times.append(1000.0 * (time.perf_counter() - began))
        accel = np.asarray(u).ravel()
        state[:DIMS, 0] += dt * (state[DIMS:, 0] + 0.5 * dt * accel)
        state[DIMS:, 0] += dt * accel
        positions.append(state[:2, 0].copy())
    xy = np.array(positions) + path.points[0]
    return (np.array(times), float(np.max(path.distance(xy))),
            float(np.linalg.norm(xy[-1] - path.points[-1])), steps * dt)


def references(robot: Robot) -> None:
    """Each reference at each fraction of the limits: duration against direct's, how many of
    the steps run a wheel at a limit (speed, acceleration, either), and the step time."""
    print("\nThe references at fractions of the limits (limit-active steps of all steps):")
    print(f"{'problem':<9}{'reference':<10}{'fraction':>9}{'duration':>10}{'/direct':>9}"
          f"{'speed':>7}{'accel':>7}{'any':>7}{'steps':>7}{'median':>8}{'p95':>7}")
    steps_ms = []
    for name, path in PROBLEMS.items():
        world = World(tuple(path.points.min(axis=0) - 2.0), tuple(path.points.max(axis=0) + 2.0))
        direct = DirectController().schedule(path, robot).duration
        for ref in ("direct", "optimal"):
            for fraction in (0.8, 0.95, 1.0):
                controller = MpcController(reference=ref, speed_fraction=fraction)
                tracked = controller.tracked(path, robot, 0.0, world)
                sched, stats = controller.run(path, robot, world=world, ref=tracked)
                times = np.array(stats.solve_times_ms)
                steps_ms.append(times)
                print(f"{name:<9}{ref:<10}{fraction:>9.2f}{sched.duration:>9.2f}s"
                      f"{sched.duration / direct:>9.3f}{stats.speed_active:>7}"
                      f"{stats.accel_active:>7}{stats.any_active:>7}{len(times):>7}"
                      f"{np.median(times):>8.3f}{np.percentile(times, 95):>7.3f}")
    every = np.concatenate(steps_ms)
    print(f"all steps above: median {np.median(every):.3f} ms, p95 "
          f"{np.percentile(every, 95):.3f} ms over {len(every)} steps")


def turning(robot: Robot) -> None:
    """The MPC following optimal's held and free-heading motions: step times (a turning
    reference rebuilds the position maps and the Hessian at each step) and where it ends."""
    print("\nTracking optimal held against free heading (step ms; final heading error):")
    print(f"{'problem':<9}{'optimal':<9}{'ref s':>7}{'turned':>8}{'steps':>7}{'median':>8}"
          f"{'p95':>7}{'final mm':>9}{'yaw err':>9}")
    steps = {"held": [], "free": []}
    for name, path in PROBLEMS.items():
        world = World(tuple(path.points.min(axis=0) - 2.0), tuple(path.points.max(axis=0) + 2.0))
        for mode in steps:
            controller = MpcController(reference=OptimalController(mode))
            tracked = controller.tracked(path, robot, 0.0, world)
            sched, stats = controller.run(path, robot, world=world, ref=tracked)
            times = np.array(stats.solve_times_ms)
            steps[mode].append(times)
            roll = rollout(sched, robot)
            print(f"{name:<9}{mode:<9}{tracked.duration:>7.2f}"
                  f"{np.degrees(np.max(np.abs(tracked.headings))):>7.1f}d{len(times):>7}"
                  f"{np.median(times):>8.3f}{np.percentile(times, 95):>7.3f}"
                  f"{1000 * np.linalg.norm(roll.positions[-1] - path.points[-1]):>9.2f}"
                  f"{np.degrees(abs(roll.headings[-1] - tracked.goal_heading)):>8.3f}d")
    for mode, runs in steps.items():
        every = np.concatenate(runs)
        print(f"{mode}: every step median {np.median(every):.3f} ms, p95 "
              f"{np.percentile(every, 95):.3f} ms over {len(every)} steps")


def main() -> None:
    options = parser(__doc__)
    options.add_argument("--turning-only", action="store_true",
                         help="only the held/free optimal reference table")
    warnings.filterwarnings("ignore")
    robot, settings = Robot(), MpcSettings()
    if options.parse_args().turning_only:
        turning(robot)
        return
    print(f"horizon N = {settings.horizon}, dt = {settings.dt} s; "
          f"wheel limits {robot.max_wheel_speed} rad/s, {robot.max_wheel_accel} rad/s^2")
    print("\nPer-step solve time (ms), cross-track (max deviation) and final error (mm):")
    print(f"{'problem':<9}{'solver':<12}{'median':>8}{'p95':>8}{'ratio':>8}{'dev':>8}"
          f"{'final':>8}{'duration':>10}")
    ratios = {"qrqp": [], "osqp": [], "opti+ipopt": [], "do-mpc": []}
    for name, path in PROBLEMS.items():
        rows = {}
        for solver in ("daqp", "qrqp", "osqp"):
            controller = MpcController(MpcSettings(solver=solver))
            sched, stats = controller.run(path, robot)
            rows[solver] = (np.array(stats.solve_times_ms), sched)
        sched, stats = MpcController(settings).run(path, robot, step_solver=OptiStep)
        rows["opti+ipopt"] = (np.array(stats.solve_times_ms), sched)
        ours = np.median(rows["daqp"][0])
        for solver, (times, sched) in rows.items():
            metrics = measure(sched, robot, path)
            final = np.linalg.norm(np.subtract(metrics.end_point, path.points[-1]))
            ratio = np.median(times) / ours
            if solver in ratios:
                ratios[solver].append(ratio)
            print(f"{name:<9}{solver:<12}{np.median(times):>8.3f}{np.percentile(times, 95):>8.3f}"
                  f"{ratio:>7.1f}x{1000 * metrics.max_deviation_m:>8.2f}{1000 * final:>8.2f}"
                  f"{metrics.duration_s:>9.2f}s")
        times, deviation, final, duration = do_mpc_run(path, robot, settings)
        ratio = np.median(times) / ours
        ratios["do-mpc"].append(ratio)
        print(f"{name:<9}{'do-mpc':<12}{np.median(times):>8.3f}{np.percentile(times, 95):>8.3f}"
              f"{ratio:>7.1f}x{1000 * deviation:>8.2f}{1000 * final:>8.2f}{duration:>9.2f}s")
    print("\nmedian over problems of (their median step time / ours): "
          + ", ".join(f"{k} {np.median(v):.1f}x" for k, v in ratios.items()))

    references(robot)
    turning(robot)

    print("\nThe three controllers on the same paths (mpc: direct's reference at 0.95):")
    print(f"{'problem':<9}{'controller':<15}{'duration':>9}{'distance':>10}{'max dev':>9}"
          f"{'wheel rot':>11}{'dir chg':>8}")
    controllers = {"decomposition": DecompositionController(5, robot.max_wheel_speed),
                   "direct": DirectController(), "mpc": MpcController(settings)}
    for name, path in PROBLEMS.items():
        for label, controller in controllers.items():
            metrics = measure(controller.schedule(path, robot), robot, path)
            print(f"{name:<9}{label:<15}{metrics.duration_s:>8.2f}s{metrics.distance_m:>9.3f}m"
                  f"{1000 * metrics.max_deviation_m:>7.1f}mm{metrics.wheel_rotation_rad:>10.0f}r"
                  f"{metrics.direction_changes:>8}")


if __name__ == "__main__":
    main()
