"""A pool of worker processes for the planning pipeline.

OMPL's solve() holds the GIL and a native crash (OMPL, MuJoCo) kills its process, so every
request runs in a worker process of its own, never in the server. The pool is bounded: beyond
`workers + queue_size` requests in flight the caller is told at once (Overloaded). A request
past its deadline has its worker killed and replaced (Timeout); one that uses more worker CPU
time than the optional limit (the budget's estimate is a machine's seconds; the limit holds on
any) is stopped in the worker (SIGPROF) as WORK_TOO_LARGE and its worker replaced; a worker
that dies while
serving is replaced and its request fails with WorkerCrashed. A worker that dies while idle
is found before it is given work (checked when taken, and by a reaper every REAP_INTERVAL_S)
and replaced, so no request is sent to a dead process.

A worker serves three kinds of job, all under the same bound and deadline: a plan (`run`: the
request as JSON, with the stored map it names, which the worker reads from the store itself:
service/planning/map_data.py `load`), an export of a stored plan (`export`: a VDA
5050 order or a nav_msgs path or trajectory, service/planning/exports.py, with the map version
the plan was made on), answered as the JSON bytes the edge sends on, and a map upload's
conversion (`convert_map`, service/planning/map_upload.py).

In a pool of two or more, each worker has a helper process for its MuJoCo validations
(service/planning/validation.py), started, retired and replaced with it; the pool keeps its
count of busy workers in shared memory (`busy_shared`), which a worker reads to use its helper
only while another worker is idle. A helper that dies while its worker lives is replaced when
the worker is next found idle (taken, or by the reaper): a fresh helper's pipe is sent to the
worker, which warms nothing and answers nothing for it.
"""

from __future__ import annotations

import asyncio
import math
import multiprocessing
import os
import signal
import threading
import traceback
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass
from multiprocessing.connection import Connection
from pathlib import Path

from planners.errors import MecaplanError
from service.planning.arithmetic import child_environment

REAP_INTERVAL_S = 0.5


class Overloaded(Exception):
    pass


class Timeout(Exception):
    pass


class WorkerCrashed(Exception):
    pass


class _OverCpu(BaseException):
    """Raised in a worker by SIGPROF once a job has used its CPU time (ITIMER_PROF). Not an
    Exception, so that no `except Exception` on the way swallows it."""


_CPU_SPENT = threading.Event()  # set with the raise: native code may swallow the exception


def _over_cpu(signum, frame) -> None:
    """CasADi checks for signals during a solve and turns this raise into a failed solve
    (`NonIpopt_Exception_Thrown`), which a controller answers with its fallback; the event
    outlives that, so the job is stopped all the same (pool.py `_serve`)."""
    _CPU_SPENT.set()
    raise _OverCpu()


@dataclass(frozen=True)
class DomainFailure:
    """A MecaplanError raised in a worker, carried back as plain values."""

    code: str
    detail: str
    field: str | None
    errors: tuple[dict, ...] = ()  # every field at fault, when there are several
    reason: str | None = None  # MecaplanError.reason (NO_VALID_PATH: disconnected or budget)

    def problem_errors(self) -> list[dict]:
        """The problem's errors[]: each field at fault, or the one the failure names."""
        return list(self.errors) or [{"field": self.field or "body", "message": self.detail}]


def pool_failure(error: Exception, deadline_s: float, subject: str = "request"
                 ) -> tuple[str, str] | None:
    """The problem code and detail of a pool failure raised by `WorkerPool.run` (None for
    Overloaded, which a caller may answer or wait out), for the plan routes and the job
    runner alike; `subject` names what was served ("request", "item")."""
    if isinstance(error, Timeout):
        return "TIMEOUT", f"not done within {deadline_s:g} s"
    if isinstance(error, WorkerCrashed):
        return "WORKER_CRASHED", (f"the worker process died while serving this {subject}; "
                                  "it has been replaced")
    if isinstance(error, RuntimeError):
        return "INTERNAL_ERROR", "the pipeline failed; the error is logged"
    return None


@dataclass(frozen=True)
class Health:
    size: int
    alive: int
    busy: int
    queued: int
    restarts: int


def _serve(conn: Connection, work_budget_s: float, helper: Connection | None = None,
           busy=None, workers: int = 1, cpu_limit_s: float | None = None,
           graph_dir: str | None = None) -> None:
    """Worker main loop: warm up, then answer one job at a time until the pipe closes; stored
    maps' planning graphs are shared with the other workers in `graph_dir`. A job
    that uses more than `cpu_limit_s` of this process's CPU time (the estimate let it in, the
    machine is slower than the budget's, or the estimate is wrong) is stopped: WORK_TOO_LARGE,
    and the worker exits, since the job may have left its caches half-written; the pool
    replaces it."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the server's to handle
    signal.signal(signal.SIGPROF, _over_cpu)
    from service.contract.plan_request import PlanRequest
    from service.planning import exports, graph_files, map_upload, pipeline, validation
    from service.planning.map_data import load

    def answer(kind: str, job, stored) -> tuple[str, object]:
        map_data = load(stored)  # a StoredMap read and parsed here, once per version
        if kind == "export":
            return "ok", exports.run_export(job, map_data, work_budget_s)
        if kind == "map":
            return "ok", map_upload.read_upload(Path(job).read_bytes(), work_budget_s)
        request = PlanRequest.model_validate_json(job)
        return "ok", pipeline.run(request, work_budget_s, map_data)

    armed = cpu_limit_s if cpu_limit_s is not None and math.isfinite(cpu_limit_s) else 0.0
    # (0 disarms the timer: no limit)
    pipeline.warm_up()
    graph_files.use(graph_dir)
    validation.attach(helper, busy, workers)
    conn.send(("ready", os.getpid()))
    while True:
        try:
            kind, job, stored = conn.recv()
        except EOFError:
            return
        if kind == "helper":  # a fresh helper in place of a dead one (Worker.mend)
            validation.attach(job, busy, workers)
            continue
        try:
            try:
                _CPU_SPENT.clear()
                signal.setitimer(signal.ITIMER_PROF, armed)
                reply = answer(kind, job, stored)
            finally:
                signal.setitimer(signal.ITIMER_PROF, 0.0)
                if _CPU_SPENT.is_set():  # the raise was swallowed or turned into another error
                    raise _OverCpu()
        except _OverCpu:
            conn.send(("over_cpu", DomainFailure(
                "WORK_TOO_LARGE", f"stopped after {armed:g} s of worker CPU time, the limit "
                f"(--work-cpu-limit), though its estimate was within the work budget",
                "body")))
            return
        except MecaplanError as error:
            reply = ("domain", DomainFailure(error.code, error.detail, error.field,
                                             error.errors, error.reason))
        except Exception:  # a bug, not bad input: reported as such, the worker lives on
            reply = ("error", traceback.format_exc(limit=5))
        conn.send(reply)


def _help(conn: Connection) -> None:
    """A validation helper's main: warm up as a worker does, then serve its worker."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    from service.planning import pipeline, validation

    pipeline.warm_up()
    validation.serve_helper(conn)


@contextmanager
def _environment(values: dict[str, str]):
    """os.environ with `values` set, for a child spawned inside; restored afterwards."""
    saved = {name: os.environ.get(name) for name in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


class Worker:
    def __init__(self, context, work_budget_s: float, busy=None, workers: int = 1,
                 cpu_limit_s: float | None = None, graph_dir: str | None = None):
        """A worker process; with `busy` (the pool's shared count of busy workers) and
        `workers` > 1, its validation helper too."""
        self._context = context
        self.conn, child = context.Pipe()
        self.helper, ends = None, (None, None)
        if busy is not None and workers > 1:
            ends = context.Pipe()
            self.helper = context.Process(target=_help, args=(ends[1],), daemon=True)
        self.process = context.Process(target=_serve, args=(
            child, work_budget_s, ends[0], busy, workers, cpu_limit_s, graph_dir), daemon=True)
        with _environment(child_environment()):
            self.process.start()
            if self.helper is not None:
                self.helper.start()
        for end in (child, *ends):
            if end is not None:
                end.close()

    def mend(self) -> bool:
        """Start a fresh helper in place of a dead one and send its pipe to the worker, which
        must be idle (it reads the pipe before its next job); whether one was started."""
        if self.helper is None or self.helper.is_alive():
            return False
        self.helper.join(timeout=0)
        ours, theirs = self._context.Pipe()
        self.helper = self._context.Process(target=_help, args=(theirs,), daemon=True)
        with _environment(child_environment()):
            self.helper.start()
        theirs.close()
        self.conn.send(("helper", ours, None))  # pickled as a duplicate of its descriptor
        ours.close()
        return True

    def wait_ready(self) -> None:
        tag, _ = self.conn.recv()
        assert tag == "ready"

    @property
    def pid(self) -> int:
        return self.process.pid

    def alive(self) -> bool:
        """Running, and its pipe not at end of file (an idle worker never has data to read)."""
        return self.process.is_alive() and not self.conn.poll()

    def stop_now(self) -> None:
        """Kill the worker and its helper, without waiting for them."""
        for process in (self.process, self.helper):
            if process is not None:
                process.kill()

    def kill(self) -> None:
        self.stop_now()
        self.collect()

    def collect(self) -> None:
        """Collect a killed or dead process and its helper (blocks for at most 5 s each)."""
        self.process.join(timeout=5)
        if self.helper is not None:
            self.helper.kill()  # a worker that died on its own leaves its helper waiting
            self.helper.join(timeout=5)
        self.conn.close()


class WorkerPool:
    def __init__(self, workers: int = 2, queue_size: int = 8, deadline_s: float = 60.0,
                 work_budget_s: float = 15.0, cpu_limit_s: float | None = None,
                 graph_dir: str | None = None):
        """`cpu_limit_s`: the worker CPU time a job may use (default: no limit, the deadline
        alone); beyond it the job is WORK_TOO_LARGE and its worker replaced. `graph_dir`: where
        the workers share stored maps' planning graphs (service/planning/graph_files.py)."""
        self.size, self.queue_size, self.deadline_s = workers, queue_size, deadline_s
        self.work_budget_s, self.cpu_limit_s, self.graph_dir = work_budget_s, cpu_limit_s, graph_dir
        self.on_restart: Callable[[str], None] = lambda reason: None
        self._context = multiprocessing.get_context("spawn")
        self._idle: asyncio.Queue[Worker] | None = None
        self._in_flight = 0
        self._busy = 0
        self.busy_shared = self._context.RawValue("i", 0)  # _busy, as the workers read it
        self._restarts = 0
        self._background: set[asyncio.Task] = set()
        self.workers: list[Worker] = []
        self.ready = False

    async def start(self) -> None:
        self._idle = asyncio.Queue()
        started = [self._worker() for _ in range(self.size)]
        await asyncio.gather(*(asyncio.to_thread(w.wait_ready) for w in started))
        for worker in started:
            self.workers.append(worker)
            self._idle.put_nowait(worker)
        self.ready = True
        self._spawn(self._reap_forever())

    async def stop(self) -> None:
        self.ready = False
        for task in list(self._background):
            task.cancel()
        for worker in self.workers:
            worker.kill()
        self.workers.clear()

    def _worker(self) -> Worker:
        return Worker(self._context, self.work_budget_s, self.busy_shared, self.size,
                      self.cpu_limit_s, self.graph_dir)

    def _spawn(self, coroutine) -> None:
        task = asyncio.ensure_future(coroutine)
        self._background.add(task)
        task.add_done_callback(self._background.discard)

    def _retire(self, worker: Worker, reason: str) -> None:
        """Take `worker` out of service now; a fresh one joins the idle queue when warm."""
        worker.stop_now()  # at once, so a stop() before the replacement leaves no orphan
        self.workers.remove(worker)
        self._restarts += 1
        self.on_restart(reason)
        self._spawn(self._replace(worker))

    async def _replace(self, worker: Worker) -> None:
        await asyncio.to_thread(worker.collect)
        fresh = self._worker()
        try:
            await asyncio.to_thread(fresh.wait_ready)
        except asyncio.CancelledError:
            fresh.kill()
            raise
        self.workers.append(fresh)
        self._idle.put_nowait(fresh)

    def reap(self) -> None:
        """Retire every idle worker that has died."""
        idle = [self._idle.get_nowait() for _ in range(self._idle.qsize())]
        for worker in idle:
            if worker.alive():
                self._mend(worker)
                self._idle.put_nowait(worker)
            else:
                self._retire(worker, "died_idle")

    async def _reap_forever(self) -> None:
        while True:
            await asyncio.sleep(REAP_INTERVAL_S)
            self.reap()

    async def _take(self) -> Worker:
        """The next idle worker that is alive."""
        while True:
            worker = await self._idle.get()
            if worker.alive():
                self._mend(worker)
                return worker
            self._retire(worker, "died_idle")

    def _mend(self, worker: Worker) -> None:
        """Replace the idle `worker`'s helper if it has died (in the restart metric by its own
        reason; health's count stays the workers')."""
        if worker.mend():
            self.on_restart("helper_died")

    def pids(self) -> list[int]:
        return [w.pid for w in self.workers]

    @property
    def busy(self) -> int:
        return self._busy

    @property
    def queued(self) -> int:
        return self._in_flight - self._busy

    @property
    def accepting(self) -> bool:
        """Whether a request sent now would be taken (not refused as Overloaded)."""
        return self.ready and self._in_flight < self.size + self.queue_size

    def health(self) -> Health:
        self.reap()
        alive = sum(w.process.is_alive() for w in self.workers)
        return Health(self.size, alive, self._busy, self.queued, self._restarts)

    async def run(self, request, deadline_s: float | None = None, map_data=None):
        """The pipeline's payload for `request` (on `map_data`, the stored map it names), or
        DomainFailure; raises Overloaded, Timeout, WorkerCrashed."""
        # As JSON, as it is stored: the request's models are built from the controller
        # registry in each process, so they are not pickled.
        return await self._submit(("plan", request.model_dump_json(by_alias=True), map_data),
                                  deadline_s)

    async def export(self, job: dict, deadline_s: float | None = None, map_data=None):
        """The export's JSON bytes (service/planning/exports.py `run_export`: `job` holds the
        plan's stored texts and the query), over `map_data`, the map version the plan was made
        on; DomainFailure; raises Overloaded, Timeout, WorkerCrashed as `run` does."""
        return await self._submit(("export", job, map_data), deadline_s)

    async def convert_map(self, upload: Path, deadline_s: float | None = None):
        """A map upload (the file holding the request's body, as sent) read, checked,
        validated and converted in a worker (service/planning/map_upload.py): (format,
        obstacles JSON text, summary), or DomainFailure; raises as `run`."""
        return await self._submit(("map", str(upload), None), deadline_s)

    async def _submit(self, message: tuple, deadline_s: float | None):
        if not self.accepting:
            raise Overloaded()
        self._in_flight += 1
        loop = asyncio.get_running_loop()
        deadline = loop.time() + (deadline_s or self.deadline_s)
        try:
            try:
                worker = await asyncio.wait_for(self._take(), deadline - loop.time())
            except TimeoutError:
                raise Timeout() from None
            self._busy += 1
            self.busy_shared.value = self._busy
            try:
                return await self._on(worker, message, deadline - loop.time())
            finally:
                self._busy -= 1
                self.busy_shared.value = self._busy
        finally:
            self._in_flight -= 1

    async def _on(self, worker: Worker, request, remaining: float):
        def exchange():
            worker.conn.send(request)
            return worker.conn.recv()

        job = asyncio.ensure_future(asyncio.to_thread(exchange))
        job.add_done_callback(lambda done: done.cancelled() or done.exception())
        try:
            tag, value = await asyncio.wait_for(asyncio.shield(job), max(remaining, 0.0))
        except TimeoutError:
            self._retire(worker, "deadline")  # the only way to stop native code mid-solve
            raise Timeout() from None
        except (EOFError, OSError, BrokenPipeError):
            self._retire(worker, "crashed")
            raise WorkerCrashed() from None
        except asyncio.CancelledError:
            self._retire(worker, "cancelled")  # its answer would go to the next request
            raise
        if tag == "over_cpu":  # it has exited: its caches may be half-written
            self._retire(worker, "cpu_limit")
            return value
        self._idle.put_nowait(worker)
        if tag == "error":
            raise RuntimeError(value)
        return value
