"""What one replica's fleet side holds: the store, the webhooks, the job runner and, with
`--mqtt`, VDA 5050 master control (service/fleet/master.py) and its vehicle assignments.

Opened in the app's lifespan after the worker pool has started and closed before it stops, so
running items are handed back first; at SIGTERM the runner hands them back at once, while
the server drains its requests. `job_resource` is the job as its routes and its callback
show it (one rendering for both).
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass
from datetime import UTC, datetime

from service.contract.fleet import JobItem, JobResource, Progress
from service.contract.problems import problem_body
from service.fleet import assignments
from service.fleet.callbacks import Allowlist, Webhooks, secret_bytes
from service.fleet.jobs import JobRunner, RunnerSettings
from service.fleet.master import MasterControl, MasterSettings
from service.fleet.settings import FleetSettings
from service.fleet.store import Job, Store, database_url
from service.formats.vda5050_mqtt import Broker
from service.planning.pool import WorkerPool


@dataclass
class Fleet:
    """What the fleet routes share in one replica, made at startup."""

    store: Store
    webhooks: Webhooks | None
    runner: JobRunner | None = None
    master: MasterControl | None = None  # only with --mqtt
    vehicles: assignments.Assignments = assignments.Assignments()

    async def deliver(self, job: Job) -> bool:
        """The job's callback: the job resource, signed; the same webhook-id on every try."""
        body = job_resource(job).model_dump_json().encode()
        return await self.webhooks.deliver(job.callback_url, f"job_{job.id}", body)


async def open_fleet(settings: FleetSettings, pool: WorkerPool) -> Fleet:
    """The store (migrated), the webhooks if a secret is set, and the started job runner."""
    store = await asyncio.to_thread(Store, settings.database_url or database_url(
        settings.data_dir), settings.retention_days * 86400.0)
    webhooks = None if not settings.webhook_secret else Webhooks(
        secret_bytes(settings.webhook_secret), Allowlist.parse(settings.callback_allow))
    fleet = Fleet(store, webhooks)
    fleet.runner = JobRunner(store, pool, RunnerSettings(settings.replica, settings.lease_s,
                                                         capacity=pool.size),
                             None if webhooks is None else fleet.deliver)
    await fleet.runner.start()
    fleet.runner.stop_on_sigterm()  # hand back at once, not after the server's drain
    if settings.mqtt is not None:
        mqtt = settings.mqtt
        fleet.vehicles = assignments.load(mqtt.vehicles_file, bool(settings.api_keys_file))
        fleet.master = MasterControl(
            Broker.from_url(mqtt.url, mqtt.password_file), store,
            MasterSettings(mqtt.interface, settings.replica, settings.lease_s,
                           base_ahead=mqtt.base_nodes, resend_s=mqtt.resend_s))
        await fleet.master.start()
    return fleet


async def close_fleet(fleet: Fleet) -> None:
    """Before the pool stops: the runner hands back its items and ends its deliveries."""
    if fleet.master is not None:
        await fleet.master.stop()
    await fleet.runner.stop()
    await asyncio.to_thread(fleet.store.close)


def job_resource(job: Job) -> JobResource:
    counts = {status: 0 for status in ("queued", "running", "succeeded", "failed", "cancelled")}
    for item in job.items:
        counts[item.status] += 1
    return JobResource(
        id=job.id, status=job.status, callback_url=job.callback_url,
        created=datetime.fromtimestamp(job.created, UTC),
        updated=datetime.fromtimestamp(job.updated, UTC),
        progress=Progress(total=len(job.items), **counts),
        items=[JobItem(index=i.index, status=i.status, plan_id=i.plan_id, attempts=i.attempts,
                       problem=None if i.problem is None else problem_body(
                           i.problem["code"], i.problem["detail"],
                           [{"field": i.problem["field"] or "body",
                             "message": i.problem["detail"]}], i.problem.get("reason")))
               for i in job.items])
