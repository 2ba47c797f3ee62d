"""A request's MuJoCo validations, two at a time while another worker of the pool is idle.

The validations of a request's controllers are independent runs and most of a validated
request's time. MuJoCo's bindings release the GIL inside mj_step (their documentation says so),
but sim/validate.py steps 2 at a time with Python around every call (the contacts, the clearance
probe, the policy): even bare 2-step calls on two models in two threads ran only 1.04-1.06x
faster than one after the other (bench/service.py --gil, a busy machine). So the second lane is
a process: each worker of a pool of two or more has a helper process of its own
(service/planning/pool.py starts it beside the worker), warm, fed one validation at a time over
a pipe. The helper is used only while the pool's count of busy workers, which the pool keeps in
shared memory, says another worker is idle: its core is then free, and a loaded pool runs every
validation in its worker, one after another, as before. Either way each validation is the same
call on the same values (sim/closed_loop.py `validate_motion`, whose runs are deterministic), so
the answers do not depend on where they ran; a helper that fails or dies hands its validation
back to the worker, which runs it itself (and raises its error, if it has one, in order); the
pool starts a new helper for a live worker whose helper died (pool.py `Worker.mend`).
Only a world MuJoCo simulates whole (sim/neighbourhood.py, up to SIMULATE_ALL_UP_TO pieces) is
sent: a warehouse map's World pickles to 2.2 MB in 0.18 s and loads in 0.20 s.
"""

from __future__ import annotations

import traceback
from collections import deque
from dataclasses import dataclass
from multiprocessing.connection import Connection

from planners.control.base import Motion
from planners.errors import MecaplanError
from planners.geometry.polyline import Polyline
from planners.geometry.world import World
from planners.robot.body import Robot
from sim import neighbourhood
from sim.closed_loop import validate_motion
from sim.validate import SimResult

# A closed-loop run (the policy asked every period) per simulated second against a replayed
# schedule's: 0.047 s against 0.024 and 0.030 on the README example (mpc; decomposition, direct).
CLOSED_LOOP_COST = 2.0


@dataclass(frozen=True)
class Check:
    """One controller's validation: what `validate_motion` is called with."""

    motion: Motion
    world: World
    robot: Robot
    path: Polyline
    mode: str | None = None
    disturbance: dict | None = None

    def portable(self) -> bool:
        """Whether it is cheap to send: its world is simulated whole."""
        return neighbourhood.near_pieces(self.world, self.path.points) is None

    def cost(self) -> float:
        """What the run costs, for the order: the simulated seconds, closed loop dearer."""
        closed = self.mode == "closed_loop" or (self.mode is None
                                                 and self.motion.feedback is not None)
        return self.motion.schedule.duration * (CLOSED_LOOP_COST if closed else 1.0)

    def run(self) -> SimResult:
        return validate_motion(self.motion, self.world, self.robot, self.path, self.mode,
                               self.disturbance)


@dataclass
class _Lane:
    """This worker's helper: its pipe, the pool's shared count of busy workers and its size."""

    conn: Connection
    busy: object  # multiprocessing RawValue("i")
    workers: int
    ready: bool = False  # the helper said it is warm

    def free(self) -> bool:
        """Whether the helper is warm and another worker of the pool idle (this one is busy:
        it asks)."""
        try:
            if not self.ready and self.conn.poll():
                self.ready = self.conn.recv() == ("ready", None)
        except (EOFError, OSError):  # it died while warming up: left unready, never used
            return False
        return self.ready and self.busy.value < self.workers


_lane: _Lane | None = None


def attach(conn: Connection | None, busy, workers: int) -> None:
    """Give this worker its helper (pool.py, at the worker's start and when it replaces a dead
    one); None: no helper."""
    global _lane  # a lane replaced is collected, and its pipe closed with it
    _lane = None if conn is None else _Lane(conn, busy, workers)


def validate_all(checks: list[Check]) -> list[SimResult]:
    """Each check's result, in order: the costliest runs first, the next one to the helper
    whenever it is free and another worker idle, the rest here; one after another without."""
    results: list[SimResult | None] = [None] * len(checks)
    errors: dict[int, MecaplanError] = {}
    order = deque(sorted(range(len(checks)), key=lambda i: -checks[i].cost()))
    away = None  # the index the helper is running
    while order or away is not None:
        if (away is None and len(order) > 1 and _lane is not None and _lane.free()
                and checks[order[0]].portable()):
            away = order.popleft()
            if not _send(checks[away]):
                order.appendleft(away)
                away = None
        if away is not None and (not order or _lane.conn.poll()):
            results[away] = _receive()
            if results[away] is None:  # the helper failed: this worker runs it
                order.appendleft(away)
            away = None
            continue
        if order:
            index = order.popleft()
            try:
                results[index] = checks[index].run()
            except MecaplanError as error:  # raised below as one after another would
                errors[index] = error
    if errors:
        raise errors[min(errors)]
    return results


def _send(check: Check) -> bool:
    global _lane
    try:
        _lane.conn.send(check)
        return True
    except (OSError, ValueError):  # the helper is gone: none until the pool sends a new one
        _lane = None
        return False


def _receive() -> SimResult | None:
    global _lane
    try:
        tag, value = _lane.conn.recv()
    except (EOFError, OSError):
        _lane = None
        return None
    return value if tag == "ok" else None


def serve_helper(conn: Connection) -> None:
    """The helper process's loop (pool.py starts it warm): say so, then run the checks its
    worker sends until the pipe closes (its worker stopped or was killed)."""
    conn.send(("ready", None))
    while True:
        try:
            check = conn.recv()
        except (EOFError, OSError):
            return
        try:
            conn.send(("ok", check.run()))
        except Exception:  # noqa: BLE001 (the worker runs it again and raises it in order)
            conn.send(("failed", traceback.format_exc(limit=3)))
