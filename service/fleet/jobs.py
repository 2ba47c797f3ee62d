"""The job runner of one replica: claims queued job items from the store and runs them on
the worker pool.

An item is held with a lease renewed every `lease_s / 3`; a renewal that fails means the item
was cancelled (or, after a stall, re-queued for another replica), and the runner cancels its
pool call, which kills the worker serving it. A job cancelled on this replica stops its items'
workers here at once (`stop_job`). Expired leases (a replica that died) are
re-queued at start and on every poll. An item whose worker died (WorkerCrashed) is handed back
to the queue once, to be run again; a second crash fails it. An item naming a map (pinned to a
version at submission, service/http/routes/jobs.py) is run on that version, resolved for the
job's owner. On stop the runner hands back what it holds, and it stops at SIGTERM itself
(`stop_on_sigterm`), at once, not after the server's drain: queued items are left to other
replicas, held ones handed back and their workers stopped.

The runner also sends the callbacks of ended jobs, whichever replica ended them: the store
keeps them due until one is sent, so a replica that dies mid-delivery leaves it to another.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import signal
import threading
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass

from planners.errors import MecaplanError
from service.contract.plan_request import PlanRequest
from service.fleet import maps
from service.fleet.store import Claim, Job, Store
from service.planning.pool import (
    DomainFailure,
    Overloaded,
    Timeout,
    WorkerCrashed,
    WorkerPool,
    pool_failure,
)

log = logging.getLogger("mecaplan.jobs")
PURGE_EVERY_S = 600.0
RUNS_AFTER_A_CRASH = 1  # an item whose worker died is run again this many times


@dataclass(frozen=True)
class RunnerSettings:
    replica: str
    lease_s: float = 30.0
    poll_s: float = 0.5
    capacity: int = 2  # items run at once; the pool's size leaves its queue to sync requests
    callback_hold_s: float = 900.0  # longer than a delivery's retries


class JobRunner:
    def __init__(self, store: Store, pool: WorkerPool, settings: RunnerSettings,
                 deliver: Callable[[Job], Awaitable[bool]] | None):
        self.store, self.pool, self.settings = store, pool, settings
        self.deliver = deliver
        self._wake = asyncio.Event()
        self._running: set[asyncio.Task] = set()
        self._runs: dict[tuple[str, int], asyncio.Future] = {}  # (job, item): its pool call
        self._deliveries: set[asyncio.Task] = set()
        self._loop_task: asyncio.Task | None = None
        self._stop_task: asyncio.Task | None = None
        self._stopping = False

    async def start(self) -> None:
        requeued = await asyncio.to_thread(self.store.requeue_expired)
        if requeued:
            log.warning("re-queued %d job items whose lease had run out", requeued)
        self._loop_task = asyncio.create_task(self._loop())

    def wake(self) -> None:
        """A job was just committed or cancelled here: act now rather than at the next poll."""
        self._wake.set()

    def stop_job(self, job_id: str) -> None:
        """The job was cancelled here: stop the workers of its items this replica runs now
        (another replica's stop at its next heartbeat, within a third of the lease)."""
        for (job, _), run in list(self._runs.items()):
            if job == job_id:
                run.cancel()

    def stop_on_sigterm(self) -> None:
        """Stop (hand back) as soon as SIGTERM arrives, before the server's drain, the
        server's own handler still called: only where the server has one (uvicorn's, in the
        main thread), never in place of the default action."""
        if threading.current_thread() is not threading.main_thread():
            return
        previous = signal.getsignal(signal.SIGTERM)
        if not callable(previous):
            return
        loop = asyncio.get_running_loop()

        def handler(signum, frame) -> None:
            loop.call_soon_threadsafe(self._begin_stop)
            previous(signum, frame)

        signal.signal(signal.SIGTERM, handler)

    def _begin_stop(self) -> None:
        if self._stop_task is None:
            log.info("SIGTERM: handing back job items")
            self._stop_task = asyncio.ensure_future(self._stop())

    async def stop(self) -> None:
        """Hand back what this replica holds and end its deliveries (once, however often
        called: SIGTERM may have begun it)."""
        if self._stop_task is None:
            self._stop_task = asyncio.ensure_future(self._stop())
        await asyncio.shield(self._stop_task)

    async def _stop(self) -> None:
        self._stopping = True  # the loop ends after its current poll: a claim is not cut off
        self._wake.set()
        if self._loop_task is not None:
            await asyncio.gather(self._loop_task, return_exceptions=True)
        for task in self._running | self._deliveries:
            task.cancel()
        await asyncio.gather(*self._running, *self._deliveries, return_exceptions=True)
        handed_back = await asyncio.to_thread(self.store.release, self.settings.replica)
        if handed_back:
            log.warning("handed back %d job items", handed_back)

    async def _loop(self) -> None:
        purged = 0.0
        while not self._stopping:
            try:
                await asyncio.to_thread(self.store.requeue_expired)
                if time.monotonic() - purged > PURGE_EVERY_S:
                    await asyncio.to_thread(self.store.purge_expired)
                    purged = time.monotonic()
                free = self.settings.capacity - len(self._running)
                claims = await asyncio.to_thread(self.store.claim, self.settings.replica, free,
                                                 self.settings.lease_s) if free > 0 else []
                for claim in claims:
                    task = asyncio.create_task(self._execute(claim))
                    self._running.add(task)
                    task.add_done_callback(self._done)
                if self.deliver is not None:
                    for job in await asyncio.to_thread(self.store.claim_callbacks, self.settings
                                                       .replica, self.settings.callback_hold_s):
                        task = asyncio.create_task(self._callback(job))
                        self._deliveries.add(task)
                        task.add_done_callback(self._deliveries.discard)
            except Exception:  # the database is away: log, and try again at the next poll
                log.exception("job runner poll failed")
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._wake.wait(), self.settings.poll_s)
            self._wake.clear()

    def _done(self, task: asyncio.Task) -> None:
        self._running.discard(task)
        self._wake.set()  # a slot is free
        if not task.cancelled() and task.exception() is not None:
            log.error("job item failed in the runner", exc_info=task.exception())

    async def _execute(self, claim: Claim) -> None:
        replica, lease_s = self.settings.replica, self.settings.lease_s
        request = PlanRequest.model_validate_json(claim.request)
        try:
            map_data = await maps.resolve(self.store, claim.owner, request.map)
        except MecaplanError as error:
            await asyncio.to_thread(self.store.finish, claim, replica, claim.request, None,
                                    _problem(error.code, error.detail, error.field))
            return
        run = asyncio.ensure_future(self.pool.run(request, map_data=map_data))
        self._runs[(claim.job_id, claim.index)] = run
        try:
            while not (await asyncio.wait({run}, timeout=lease_s / 3))[0]:
                if not await asyncio.to_thread(self.store.heartbeat, claim, replica, lease_s):
                    log.info("job %s item %d is no longer ours: stopping its worker",
                             claim.job_id, claim.index)
                    run.cancel()
                    await asyncio.gather(run, return_exceptions=True)
                    return
        except asyncio.CancelledError:
            run.cancel()
            await asyncio.gather(run, return_exceptions=True)
            raise
        finally:
            self._runs.pop((claim.job_id, claim.index), None)
        if run.cancelled():  # its job was cancelled here (stop_job): the store says so already
            await asyncio.gather(run, return_exceptions=True)
            return
        response, problem = None, None
        try:
            result = run.result()
        except Overloaded:  # sync requests filled the pool: the item waits for the next poll,
            # and this claim, which ran nothing, is not counted as an attempt
            await asyncio.to_thread(self.store.release, replica, claim, False)
            return
        except (Timeout, WorkerCrashed, RuntimeError) as error:
            if isinstance(error, WorkerCrashed) and claim.attempts <= RUNS_AFTER_A_CRASH:
                log.warning("job %s item %d: its worker died (attempt %d); queued again",
                            claim.job_id, claim.index, claim.attempts)
                await asyncio.to_thread(self.store.release, replica, claim)
                return
            if isinstance(error, RuntimeError):
                log.error("job %s item %d: pipeline failed: %s", claim.job_id, claim.index,
                          error)
            problem = _problem(*pool_failure(error, self.pool.deadline_s, "item"))
        else:
            if isinstance(result, DomainFailure):
                problem = _problem(result.code, result.detail, result.field, result.reason)
            else:
                response = result
        await asyncio.to_thread(self.store.finish, claim, replica, claim.request, response,
                                problem)

    async def _callback(self, job: Job) -> None:
        delivered = await self.deliver(job)
        await asyncio.to_thread(self.store.callback_done, job.id, delivered)


def _problem(code: str, detail: str, field: str | None = None, reason: str | None = None
             ) -> dict:
    """What the store keeps of an item's failure; the HTTP layer renders it as a Problem (with
    NO_VALID_PATH's `reason`, as a synchronous plan answers it)."""
    return {"code": code, "detail": detail, "field": field, "reason": reason}
