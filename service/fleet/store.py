"""Durable state of the fleet API: stored plans, jobs and their items, idempotency keys, maps.

SQLAlchemy Core over SQLite (one file under the data directory, one replica) or PostgreSQL
(several replicas share one queue). Every method is one short transaction and blocks, so the
HTTP layer calls them off the event loop. Times are Unix seconds (floats), JSON is text: both
databases store them alike.

A job item is claimed with a lease: a replica that dies leaves a lease that runs out, and the
item goes back to the queue. Claims use `FOR UPDATE SKIP LOCKED` on PostgreSQL (ignored by
SQLite, whose writers are serialised anyway) and a compare-and-set on the item's status, so an
item is never claimed twice at the same time. A replica finishes only an item it still holds.

A map is a list of immutable versions, each its obstacles as converted once at upload (JSON,
mecaplan's obstacle objects); maps do not expire with the plans' retention.

A dispatch is one VDA 5050 order sent to one vehicle (service/fleet/master.py): its whole order
as rendered, how much of it is released, its orderUpdateId and status (kept for the retention
once it ended). The replica that publishes a vehicle's orders holds that vehicle's lease
(vehicle_leases), as a replica holds a job item's; the headerIds of what master control sends
each vehicle are counted here too (header_ids), so that a replica taking over goes on counting.
"""

from __future__ import annotations

import functools
import json
import time
import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from sqlalchemy import (
    Column,
    Connection,
    Float,
    ForeignKey,
    Index,
    Integer,
    MetaData,
    String,
    Table,
    Text,
    and_,
    case,
    create_engine,
    delete,
    event,
    func,
    insert,
    inspect,
    or_,
    select,
    text,
    update,
)
from sqlalchemy.exc import IntegrityError, OperationalError

DEADLOCK_TRIES = 3


def _deadlock_retried(method):
    """Runs the transaction `method` again when PostgreSQL aborts it as one side of a deadlock
    (SQLSTATE 40P01). Left raised, a runner's finish left its item running until the lease ran
    out, and the item ran twice. The deadlock seen (two finishes of one job's items, each
    holding a KEY SHARE lock on the job's row from a foreign-key check) is gone (`finish`
    updates its item once), the job rows are locked in one order (_settle_all) and items before
    jobs everywhere; this stays as the last line of defence."""
    @functools.wraps(method)
    def retried(*args, **kwargs):
        for attempt in range(DEADLOCK_TRIES):
            try:
                return method(*args, **kwargs)
            except OperationalError as error:
                if getattr(error.orig, "sqlstate", None) != "40P01" or (
                        attempt == DEADLOCK_TRIES - 1):
                    raise
    return retried


SCHEMA_VERSION = 6
ACTIVE = ("sent", "accepted")  # a dispatch master control still drives
TERMINAL = ("succeeded", "failed", "cancelled")

metadata = MetaData()
schema_version = Table("schema_version", metadata, Column("version", Integer, nullable=False))
plans = Table(
    "plans", metadata,
    Column("id", String(36), primary_key=True),
    Column("owner", String(64), nullable=False),
    Column("request", Text, nullable=False),
    Column("response", Text, nullable=False),
    Column("created", Float, nullable=False),
    Column("expires", Float, nullable=False),
    Index("ix_plans_expires", "expires"),
)
jobs = Table(
    "jobs", metadata,
    Column("id", String(36), primary_key=True),
    Column("owner", String(64), nullable=False),
    Column("status", String(16), nullable=False),
    Column("callback_url", Text),
    Column("callback_state", String(16)),  # pending once the job ends, then sent or failed
    Column("callback_until", Float),  # the delivering replica's lease
    Column("created", Float, nullable=False),
    Column("updated", Float, nullable=False),
    Column("expires", Float, nullable=False),
)
job_items = Table(
    "job_items", metadata,
    Column("job_id", String(36), ForeignKey("jobs.id", ondelete="CASCADE"), primary_key=True),
    Column("idx", Integer, primary_key=True),
    Column("request", Text, nullable=False),
    Column("status", String(16), nullable=False),
    Column("plan_id", String(36)),
    Column("problem", Text),
    Column("lease_owner", String(128)),
    Column("lease_until", Float),
    Column("attempts", Integer, nullable=False, server_default="0"),
    Column("created", Float, nullable=False),
    Index("ix_job_items_queue", "status", "created"),
)
idempotency_keys = Table(
    "idempotency_keys", metadata,
    Column("owner", String(64), primary_key=True),
    Column("key", String(255), primary_key=True),
    Column("fingerprint", String(64), nullable=False),
    Column("resource", String(36)),
    Column("taken", Float, nullable=False),
    Column("expires", Float, nullable=False),
)

maps = Table(
    "maps", metadata,
    Column("owner", String(64), primary_key=True),
    Column("map_id", String(128), primary_key=True),
    Column("version", Integer, primary_key=True),
    Column("uid", String(36), nullable=False, unique=True),  # names this version in caches
    Column("format", String(16), nullable=False),
    Column("summary", Text, nullable=False),  # JSON: pieces, bounds, grid size, ...
    Column("obstacles", Text, nullable=False),  # JSON list of mecaplan obstacles
    Column("created", Float, nullable=False),
)
dispatches = Table(
    "dispatches", metadata,
    Column("id", String(36), primary_key=True),
    Column("owner", String(64), nullable=False),
    Column("manufacturer", String(128), nullable=False),
    Column("serial_number", String(128), nullable=False),
    Column("plan_id", String(36), nullable=False),
    Column("controller", String(32), nullable=False),
    Column("order_json", Text, nullable=False),  # the whole order, every node released
    Column("status", String(16), nullable=False),
    Column("order_update_id", Integer, nullable=False),
    Column("base_from", Integer, nullable=False),  # the update's first node (its stitch)
    Column("released", Integer, nullable=False),  # nodes released so far (the base)
    Column("errors", Text, nullable=False),  # JSON: the vehicle's errors naming the order
    Column("cancel_action", String(64)),  # the cancelOrder's actionId, once sent
    Column("sent_at", Float),  # the current update's last publication
    Column("replaces", String(36)),  # the dispatch a base-changing replan cancelled for this
    Column("replaced_by", String(36)),  # the dispatch sent after this one was cancelled so
    Column("created", Float, nullable=False),
    Column("updated", Float, nullable=False),
    Index("ix_dispatches_active", "status"),
)
vehicle_leases = Table(
    "vehicle_leases", metadata,
    Column("manufacturer", String(128), primary_key=True),
    Column("serial_number", String(128), primary_key=True),
    Column("holder", String(128), nullable=False),
    Column("until", Float, nullable=False),
)
header_ids = Table(
    "header_ids", metadata,  # the last headerId master control sent each vehicle per topic
    Column("manufacturer", String(128), primary_key=True),
    Column("serial_number", String(128), primary_key=True),
    Column("topic", String(32), primary_key=True),
    Column("header_id", Integer, nullable=False),
)


def _migrate_1_to_2(conn: Connection, retention_s: float) -> None:
    """v2 lets plans expire (plans.expires, set from the retention for plans kept by v1),
    counts the claims of each job item (job_items.attempts) and keeps callbacks due until
    sent (jobs.callback_state, callback_until; v1 jobs' callbacks are not sent again)."""
    conn.execute(text("ALTER TABLE plans ADD COLUMN expires FLOAT"))
    conn.execute(update(plans).values(expires=plans.c.created + retention_s))
    conn.execute(text("CREATE INDEX ix_plans_expires ON plans (expires)"))
    conn.execute(text("ALTER TABLE job_items ADD COLUMN attempts INTEGER NOT NULL DEFAULT 0"))
    conn.execute(text("ALTER TABLE jobs ADD COLUMN callback_state VARCHAR(16)"))
    conn.execute(text("ALTER TABLE jobs ADD COLUMN callback_until FLOAT"))


def _migrate_2_to_3(conn: Connection, retention_s: float) -> None:
    """v3 stores maps (the maps table); nothing older changes."""
    maps.create(conn)


def _migrate_3_to_4(conn: Connection, retention_s: float) -> None:
    """v4 keeps the orders sent to vehicles (dispatches) and who publishes them
    (vehicle_leases)."""
    dispatches.create(conn, checkfirst=True)
    vehicle_leases.create(conn, checkfirst=True)


def _migrate_4_to_5(conn: Connection, retention_s: float) -> None:
    """v5 links a dispatch cancelled by a replan that changed its base to the one sent
    instead (dispatches.replaces, replaced_by; empty for older dispatches)."""
    present = {column["name"] for column in inspect(conn).get_columns("dispatches")}
    for name in ("replaces", "replaced_by"):  # a v4 table made by v5's code has them
        if name not in present:
            conn.execute(text(f"ALTER TABLE dispatches ADD COLUMN {name} VARCHAR(36)"))


def _migrate_5_to_6(conn: Connection, retention_s: float) -> None:
    """v6 counts master control's headerIds per vehicle and topic in the store (header_ids),
    so that they go on increasing when another replica takes a vehicle's lease; a vehicle's
    count starts again from 0 once, at the upgrade."""
    header_ids.create(conn, checkfirst=True)


MIGRATIONS = {1: _migrate_1_to_2, 2: _migrate_2_to_3, 3: _migrate_3_to_4, 4: _migrate_4_to_5,
              5: _migrate_5_to_6}


@dataclass(frozen=True)
class MapVersion:
    """One stored version of a map; `obstacles` (JSON text) only when asked for."""

    map_id: str
    version: int
    uid: str
    format: str
    summary: dict
    created: float
    obstacles: str | None = None


@dataclass(frozen=True)
class Dispatch:
    """One order to one vehicle; `order` is the whole order (every node released), of which
    the update `order_update_id` sends nodes base_from.. with the first `released` released."""

    id: str
    owner: str
    manufacturer: str
    serial_number: str
    plan_id: str
    controller: str
    order: dict
    status: str
    order_update_id: int
    base_from: int
    released: int
    errors: list
    cancel_action: str | None
    sent_at: float | None
    created: float
    updated: float
    replaces: str | None = None
    replaced_by: str | None = None


@dataclass(frozen=True)
class Item:
    index: int
    status: str
    plan_id: str | None
    problem: dict | None
    attempts: int


@dataclass(frozen=True)
class Job:
    id: str
    owner: str
    status: str
    callback_url: str | None
    created: float
    updated: float
    items: tuple[Item, ...]


@dataclass(frozen=True)
class Claim:
    job_id: str
    index: int
    request: str
    owner: str = ""  # the job's: a map the item names is resolved for this key
    attempts: int = 1  # this claim counted


@dataclass(frozen=True)
class Idempotent:
    """What an Idempotency-Key holds: `state` is new, reused (another body), in_use (the first
    request is still being served) or done (then `resource` is the first answer's id)."""

    state: str
    resource: str | None = None


def database_url(data_dir: str | Path) -> str:
    path = Path(data_dir)
    path.mkdir(parents=True, exist_ok=True)
    return f"sqlite:///{path.resolve() / 'mecaplan.db'}"


class Store:
    def __init__(self, url: str, retention_s: float):
        self.retention_s = retention_s
        sqlite = url.startswith("sqlite")
        self.engine = create_engine(url, connect_args={"timeout": 30} if sqlite else {},
                                    pool_pre_ping=not sqlite)
        if sqlite:
            event.listen(self.engine, "connect", _sqlite_pragmas)
        self._open()

    def close(self) -> None:
        self.engine.dispose()

    def _open(self) -> None:
        """Create a fresh schema or migrate an older one; replicas starting together on
        PostgreSQL take turns (an advisory lock for the transaction)."""
        with self.engine.begin() as conn:
            if conn.dialect.name == "postgresql":
                conn.execute(text("SELECT pg_advisory_xact_lock(31415926)"))
            if not inspect(conn).has_table("schema_version"):
                metadata.create_all(conn)
                conn.execute(insert(schema_version).values(version=SCHEMA_VERSION))
                return
            version = conn.scalar(select(schema_version.c.version))
            if version > SCHEMA_VERSION:
                raise RuntimeError(f"the database has schema v{version}, newer than this "
                                   f"server's v{SCHEMA_VERSION}: upgrade the server")
            for step in range(version, SCHEMA_VERSION):
                MIGRATIONS[step](conn, self.retention_s)
            conn.execute(update(schema_version).values(version=SCHEMA_VERSION))

    def version(self) -> int:
        with self.engine.connect() as conn:
            return conn.scalar(select(schema_version.c.version))

    # plans

    def put_plan(self, owner: str, request: str, response: dict) -> str:
        with self.engine.begin() as conn:
            return _put_plan(conn, owner, request, response, self.retention_s)

    def get_plan(self, plan_id: str, owner: str) -> dict | None:
        row = self._plan_row(plan_id, owner, plans.c.response)
        return None if row is None else json.loads(row.response)

    def get_plan_and_request(self, plan_id: str, owner: str) -> tuple[str, str] | None:
        """The request and the payload, their JSON as stored: what an export rebuilds from (in
        a worker; the API process does not parse the payload)."""
        row = self._plan_row(plan_id, owner, plans.c.request, plans.c.response)
        return None if row is None else (row.request, row.response)

    def _plan_row(self, plan_id: str, owner: str, *columns):
        """The unexpired plan's `columns`, if `owner` stored it."""
        with self.engine.connect() as conn:
            return conn.execute(select(*columns).where(
                plans.c.id == plan_id, plans.c.owner == owner,
                plans.c.expires > time.time())).first()

    # maps

    def put_map(self, owner: str, map_id: str, fmt: str, summary: dict, obstacles: str
                ) -> MapVersion:
        """Stores the next version of the map; two uploads at once get two versions (the
        loser of the primary key race tries the next number)."""
        for _ in range(10):
            now, uid = time.time(), str(uuid.uuid4())
            try:
                with self.engine.begin() as conn:
                    latest = conn.scalar(select(func.max(maps.c.version)).where(
                        maps.c.owner == owner, maps.c.map_id == map_id)) or 0
                    conn.execute(insert(maps).values(
                        owner=owner, map_id=map_id, version=latest + 1, uid=uid, format=fmt,
                        summary=json.dumps(summary), obstacles=obstacles, created=now))
                return MapVersion(map_id, latest + 1, uid, fmt, summary, now)
            except IntegrityError:
                continue
        raise RuntimeError(f"could not store a version of map {map_id}: too many at once")

    def map_versions(self, owner: str, map_id: str) -> list[MapVersion]:
        """Every version of the map, oldest first (empty when there is no such map)."""
        with self.engine.connect() as conn:
            rows = conn.execute(select(*_MAP_HEAD).where(
                maps.c.owner == owner, maps.c.map_id == map_id).order_by(maps.c.version)).all()
        return [_map_version(row) for row in rows]

    def get_map(self, owner: str, map_id: str, version: int | None = None,
                obstacles: bool = True) -> MapVersion | None:
        """One version (the latest when `version` is None), with its obstacles if asked."""
        columns = [*_MAP_HEAD, maps.c.obstacles] if obstacles else _MAP_HEAD
        query = select(*columns).where(maps.c.owner == owner, maps.c.map_id == map_id)
        query = (query.order_by(maps.c.version.desc()).limit(1) if version is None
                 else query.where(maps.c.version == version))
        with self.engine.connect() as conn:
            row = conn.execute(query).first()
        return None if row is None else _map_version(row)

    # dispatches (service/fleet/master.py)

    def create_dispatch(self, owner: str, manufacturer: str, serial_number: str, plan_id: str,
                        controller: str, order: dict, released: int,
                        replaces: str | None = None) -> Dispatch | None:
        """A new dispatch, status sent; None when the vehicle has one still active (looked up
        and inserted in one transaction: SQLite's writers are serialised, PostgreSQL's take
        an advisory lock per vehicle)."""
        now = time.time()
        with self.engine.begin() as conn:
            if conn.dialect.name == "postgresql":  # two replicas dispatching at once take turns
                conn.execute(text("SELECT pg_advisory_xact_lock(hashtext(:vehicle))"),
                             {"vehicle": f"{manufacturer}/{serial_number}"})
            if conn.execute(select(dispatches.c.id).where(
                    *_vehicle(manufacturer, serial_number),
                    dispatches.c.status.in_(ACTIVE))).first() is not None:
                return None
            values = {"id": order["orderId"], "owner": owner, "manufacturer": manufacturer,
                      "serial_number": serial_number, "plan_id": plan_id,
                      "controller": controller, "order_json": json.dumps(order),
                      "status": "sent", "order_update_id": 0, "base_from": 0,
                      "released": released, "errors": "[]", "replaces": replaces,
                      "created": now, "updated": now}
            conn.execute(insert(dispatches).values(**values))
            return _dispatch(conn.execute(select(dispatches).where(
                dispatches.c.id == values["id"])).first())

    def get_dispatch(self, dispatch_id: str, owner: str | None = None) -> Dispatch | None:
        query = select(dispatches).where(dispatches.c.id == dispatch_id)
        with self.engine.connect() as conn:
            row = conn.execute(query if owner is None
                               else query.where(dispatches.c.owner == owner)).first()
        return None if row is None else _dispatch(row)

    def active_dispatches(self, manufacturer: str | None = None,
                          serial_number: str | None = None) -> list[Dispatch]:
        """Dispatches still driven, oldest first: every vehicle's, or one vehicle's."""
        query = select(dispatches).where(dispatches.c.status.in_(ACTIVE))
        if manufacturer is not None:
            query = query.where(*_vehicle(manufacturer, serial_number))
        with self.engine.connect() as conn:
            return [_dispatch(row) for row in conn.execute(query.order_by(dispatches.c.created))]

    def update_dispatch(self, dispatch: Dispatch, **values) -> bool:
        """Sets `values` if the dispatch is still at the status and update it was read at
        (another replica's or the cancel's change is not overwritten); whether it was."""
        if "errors" in values:
            values["errors"] = json.dumps(values["errors"])
        if "order" in values:
            values["order_json"] = json.dumps(values.pop("order"))
        with self.engine.begin() as conn:
            return bool(conn.execute(update(dispatches).where(
                dispatches.c.id == dispatch.id, dispatches.c.status == dispatch.status,
                dispatches.c.order_update_id == dispatch.order_update_id)
                .values(updated=time.time(), **values)).rowcount)

    def cancel_requested(self, manufacturer: str, serial_number: str, action_id: str) -> None:
        """A cancelOrder went to the vehicle: its active dispatch is cancelled once the
        vehicle reports that action finished."""
        with self.engine.begin() as conn:
            conn.execute(update(dispatches).where(
                *_vehicle(manufacturer, serial_number), dispatches.c.status.in_(ACTIVE))
                .values(cancel_action=action_id, updated=time.time()))

    def take_vehicle_lease(self, manufacturer: str, serial_number: str, replica: str,
                           lease_s: float) -> bool:
        """Whether `replica` publishes to the vehicle: it holds the lease (renewed now), or
        took it because it was free or had run out."""
        now = time.time()
        values = {"holder": replica, "until": now + lease_s}
        with self.engine.begin() as conn:
            if conn.execute(update(vehicle_leases).where(
                    *_leased(manufacturer, serial_number),
                    or_(vehicle_leases.c.holder == replica, vehicle_leases.c.until < now))
                    .values(**values)).rowcount:
                return True
            if conn.execute(select(vehicle_leases.c.holder).where(
                    *_leased(manufacturer, serial_number))).first() is not None:
                return False
        try:
            with self.engine.begin() as conn:
                conn.execute(insert(vehicle_leases).values(
                    manufacturer=manufacturer, serial_number=serial_number, **values))
            return True
        except IntegrityError:  # another replica inserted it first
            return False

    def next_header_id(self, manufacturer: str, serial_number: str, topic: str) -> int:
        """The headerId of master control's next message to the vehicle on `topic`: one more
        than the last any replica sent (0 first), counted in one transaction (the row's
        update locks it on PostgreSQL; SQLite's writers are serialised)."""
        where = (header_ids.c.manufacturer == manufacturer,
                 header_ids.c.serial_number == serial_number, header_ids.c.topic == topic)
        for _ in range(3):
            with self.engine.begin() as conn:
                counted = conn.execute(update(header_ids).where(*where).values(
                    header_id=header_ids.c.header_id + 1).returning(header_ids.c.header_id))
                header_id = counted.scalar()
            if header_id is not None:
                return header_id
            try:
                with self.engine.begin() as conn:
                    conn.execute(insert(header_ids).values(
                        manufacturer=manufacturer, serial_number=serial_number, topic=topic,
                        header_id=0))
                return 0
            except IntegrityError:  # another replica counted its first one: count on from it
                continue
        raise RuntimeError(f"could not count a headerId for {manufacturer}/{serial_number}")

    def release_vehicle_leases(self, replica: str) -> None:
        with self.engine.begin() as conn:
            conn.execute(delete(vehicle_leases).where(vehicle_leases.c.holder == replica))

    # jobs

    def create_job(self, owner: str, requests: Sequence[str], callback_url: str | None) -> str:
        job_id, now = str(uuid.uuid4()), time.time()
        with self.engine.begin() as conn:
            conn.execute(insert(jobs).values(
                id=job_id, owner=owner, status="queued", callback_url=callback_url,
                created=now, updated=now, expires=now + self.retention_s))
            conn.execute(insert(job_items), [
                {"job_id": job_id, "idx": i, "request": r, "status": "queued", "created": now}
                for i, r in enumerate(requests)])
        return job_id

    def get_job(self, job_id: str, owner: str) -> Job | None:
        with self.engine.connect() as conn:
            return _job(conn, job_id, owner)

    def cancel_job(self, job_id: str, owner: str) -> tuple[Job | None, bool]:
        """Cancels the job's queued and running items (the replica running one sees it at its
        next heartbeat and stops the worker). The job, and whether this call cancelled it (a
        finished job is left as it is). Items are locked before the job, as everywhere."""
        with self.engine.begin() as conn:
            job = _job(conn, job_id, owner)
            if job is None or job.status in TERMINAL:
                return job, False
            conn.execute(update(job_items).where(
                job_items.c.job_id == job_id, job_items.c.status.in_(("queued", "running")))
                .values(status="cancelled", lease_until=None))
            cancelled = conn.execute(update(jobs).where(
                jobs.c.id == job_id, jobs.c.status.not_in(TERMINAL))
                .values(status="cancelled", updated=time.time(),
                        callback_state=_pending_if_callback())).rowcount
            return _job(conn, job_id, owner), bool(cancelled)

    @_deadlock_retried
    def claim(self, replica: str, limit: int, lease_s: float) -> list[Claim]:
        """Up to `limit` queued items, oldest first, leased to `replica`."""
        now = time.time()
        with self.engine.begin() as conn:
            rows = conn.execute(
                select(job_items.c.job_id, job_items.c.idx, job_items.c.request,
                       job_items.c.attempts)
                .where(job_items.c.status == "queued")
                .order_by(job_items.c.created, job_items.c.job_id, job_items.c.idx)
                .limit(limit).with_for_update(skip_locked=True)).all()
            claimed = []
            for row in rows:
                taken = conn.execute(update(job_items).where(
                    job_items.c.job_id == row.job_id, job_items.c.idx == row.idx,
                    job_items.c.status == "queued").values(
                    status="running", lease_owner=replica, lease_until=now + lease_s,
                    attempts=job_items.c.attempts + 1)).rowcount
                if taken:
                    owner = conn.scalar(select(jobs.c.owner).where(jobs.c.id == row.job_id))
                    claimed.append(Claim(row.job_id, row.idx, row.request, owner,
                                         row.attempts + 1))
            _settle_all(conn, {c.job_id for c in claimed}, now)
            return claimed

    @_deadlock_retried
    def heartbeat(self, claim: Claim, replica: str, lease_s: float) -> bool:
        """Extends the lease; False when the item is no longer this replica's to run
        (cancelled, or re-queued after the lease ran out)."""
        with self.engine.begin() as conn:
            return bool(conn.execute(update(job_items).where(
                *_held(claim, replica)).values(lease_until=time.time() + lease_s)).rowcount)

    @_deadlock_retried
    def finish(self, claim: Claim, replica: str, request: str, response: dict | None,
               problem: dict | None) -> bool:
        """Records the item's plan or problem; False (and nothing recorded) when the item was
        cancelled or taken over meanwhile."""
        now = time.time()
        with self.engine.begin() as conn:
            held = conn.execute(select(job_items.c.idx).where(*_held(claim, replica))
                                .with_for_update()).first()
            if held is None:
                return False
            owner = conn.scalar(select(jobs.c.owner).where(jobs.c.id == claim.job_id))
            plan_id = None if response is None else _put_plan(conn, owner, request, response,
                                                              self.retention_s)
            # One UPDATE of the item: PostgreSQL checks the foreign key of a row this
            # transaction already updated, which takes a KEY SHARE lock on the job's row, and
            # two replicas finishing items of one job then each wait in _settle for the other.
            conn.execute(update(job_items).where(*_held(claim, replica)).values(
                status="succeeded" if problem is None else "failed",
                problem=None if problem is None else json.dumps(problem),
                lease_until=None, plan_id=plan_id))
            _settle(conn, claim.job_id, now)
            return True

    @_deadlock_retried
    def release(self, replica: str, claim: Claim | None = None, ran: bool = True) -> int:
        """Hands items back to the queue: `claim`, or every item `replica` holds. An item that
        never ran (`ran=False`: the pool was full) gets its claim back: it is no attempt."""
        where = list(_held(claim, replica)) if claim is not None else [
            job_items.c.status == "running", job_items.c.lease_owner == replica]
        with self.engine.begin() as conn:
            return self._requeue(conn, where, time.time(), 0 if ran else 1)

    @_deadlock_retried
    def requeue_expired(self) -> int:
        """Items whose replica stopped renewing its lease (it died) go back to the queue."""
        now = time.time()
        with self.engine.begin() as conn:
            return self._requeue(conn, [job_items.c.status == "running",
                                        job_items.c.lease_until < now], now)

    def claim_callbacks(self, replica: str, hold_s: float, limit: int = 10) -> list[Job]:
        """Ended jobs whose callback is due and not being sent by a live replica, held for
        `hold_s` (a replica that dies mid-delivery leaves it to another after that)."""
        now = time.time()
        due = and_(jobs.c.callback_state == "pending",
                   or_(jobs.c.callback_until.is_(None), jobs.c.callback_until < now))
        with self.engine.begin() as conn:
            ids = conn.scalars(select(jobs.c.id).where(due).order_by(jobs.c.updated)
                               .limit(limit).with_for_update(skip_locked=True)).all()
            held = [job_id for job_id in ids if conn.execute(update(jobs).where(
                jobs.c.id == job_id, due).values(callback_until=now + hold_s)).rowcount]
            return [_job(conn, job_id) for job_id in held]

    def callback_done(self, job_id: str, delivered: bool) -> None:
        with self.engine.begin() as conn:
            conn.execute(update(jobs).where(jobs.c.id == job_id).values(
                callback_state="sent" if delivered else "failed", callback_until=None))

    @staticmethod
    def _requeue(conn: Connection, where: list, now: float, refund: int = 0) -> int:
        rows = conn.execute(select(job_items.c.job_id, job_items.c.idx).where(*where)
                            .with_for_update(skip_locked=True)).all()
        for row in rows:
            conn.execute(update(job_items).where(
                job_items.c.job_id == row.job_id, job_items.c.idx == row.idx,
                job_items.c.status == "running").values(
                status="queued", lease_owner=None, lease_until=None,
                attempts=job_items.c.attempts - refund))
        _settle_all(conn, {row.job_id for row in rows}, now)
        return len(rows)

    def purge_expired(self) -> None:
        now = time.time()
        with self.engine.begin() as conn:
            conn.execute(delete(plans).where(plans.c.expires < now))
            old = select(jobs.c.id).where(jobs.c.expires < now)
            conn.execute(delete(job_items).where(job_items.c.job_id.in_(old)))
            conn.execute(delete(jobs).where(jobs.c.expires < now))
            conn.execute(delete(idempotency_keys).where(idempotency_keys.c.expires < now))
            conn.execute(delete(dispatches).where(dispatches.c.status.not_in(ACTIVE),
                                                  dispatches.c.updated < now - self.retention_s))

    # idempotency keys

    def begin_idempotent(self, owner: str, key: str, fingerprint: str,
                         abandoned_after_s: float) -> Idempotent:
        """Takes the key for this request, or says what it already holds. A key taken longer
        than `abandoned_after_s` ago and never completed was held by a replica that died
        mid-request: it is taken over."""
        now = time.time()
        stale = or_(idempotency_keys.c.expires < now, and_(
            idempotency_keys.c.resource.is_(None),
            idempotency_keys.c.taken < now - abandoned_after_s))
        try:
            with self.engine.begin() as conn:
                conn.execute(delete(idempotency_keys).where(
                    idempotency_keys.c.owner == owner, idempotency_keys.c.key == key, stale))
                conn.execute(insert(idempotency_keys).values(
                    owner=owner, key=key, fingerprint=fingerprint, taken=now,
                    expires=now + self.retention_s))
            return Idempotent("new")
        except IntegrityError:
            pass
        with self.engine.connect() as conn:
            row = conn.execute(select(idempotency_keys).where(
                idempotency_keys.c.owner == owner, idempotency_keys.c.key == key)).first()
        if row is None:  # released between the two statements: the caller may try again
            return Idempotent("in_use")
        if row.fingerprint != fingerprint:
            return Idempotent("reused")
        return Idempotent("in_use") if row.resource is None else Idempotent("done", row.resource)

    def complete_idempotent(self, owner: str, key: str, resource: str) -> None:
        with self.engine.begin() as conn:
            conn.execute(update(idempotency_keys).where(
                idempotency_keys.c.owner == owner, idempotency_keys.c.key == key)
                .values(resource=resource))

    def forget_idempotent(self, owner: str, key: str) -> None:
        """A request that failed keeps nothing: the client may retry with the same key."""
        with self.engine.begin() as conn:
            conn.execute(delete(idempotency_keys).where(
                idempotency_keys.c.owner == owner, idempotency_keys.c.key == key))


_MAP_HEAD = (maps.c.map_id, maps.c.version, maps.c.uid, maps.c.format, maps.c.summary,
             maps.c.created)


def _vehicle(manufacturer: str, serial_number: str) -> tuple:
    return (dispatches.c.manufacturer == manufacturer,
            dispatches.c.serial_number == serial_number)


def _leased(manufacturer: str, serial_number: str) -> tuple:
    return (vehicle_leases.c.manufacturer == manufacturer,
            vehicle_leases.c.serial_number == serial_number)


def _dispatch(row) -> Dispatch:
    return Dispatch(row.id, row.owner, row.manufacturer, row.serial_number, row.plan_id,
                    row.controller, json.loads(row.order_json), row.status,
                    row.order_update_id, row.base_from, row.released, json.loads(row.errors),
                    row.cancel_action, row.sent_at, row.created, row.updated, row.replaces,
                    row.replaced_by)


def _map_version(row) -> MapVersion:
    return MapVersion(row.map_id, row.version, row.uid, row.format, json.loads(row.summary),
                      row.created, getattr(row, "obstacles", None))


def _sqlite_pragmas(dbapi_connection, _record) -> None:
    """WAL lets readers (GET) go on while the runner writes; foreign keys are off by default."""
    cursor = dbapi_connection.cursor()
    cursor.execute("PRAGMA journal_mode=WAL")
    cursor.execute("PRAGMA foreign_keys=ON")
    cursor.close()


def _put_plan(conn: Connection, owner: str, request: str, response: dict,
              retention_s: float) -> str:
    now = time.time()
    conn.execute(insert(plans).values(id=response["id"], owner=owner, request=request,
                                      response=json.dumps(response), created=now,
                                      expires=now + retention_s))
    return response["id"]


def _held(claim: Claim, replica: str) -> tuple:
    return (job_items.c.job_id == claim.job_id, job_items.c.idx == claim.index,
            job_items.c.status == "running", job_items.c.lease_owner == replica)


def _settle_all(conn: Connection, job_ids: set[str], now: float) -> None:
    """_settle for several jobs, their rows locked in one order (by id) in every transaction:
    a claim and a re-queue that each hold some jobs' rows and wait for another's would
    deadlock (a set's own order differs from process to process)."""
    for job_id in sorted(job_ids):
        _settle(conn, job_id, now)


def _settle(conn: Connection, job_id: str, now: float) -> str:
    """The job's status from its items' (a cancelled job stays cancelled). The job's row is
    locked first, so two items finishing at once both count (PostgreSQL reads committed rows
    anew after the lock)."""
    current = conn.scalar(select(jobs.c.status).where(jobs.c.id == job_id).with_for_update())
    if current == "cancelled":
        return current
    counts = dict(conn.execute(select(job_items.c.status, func.count())
                               .where(job_items.c.job_id == job_id)
                               .group_by(job_items.c.status)).all())
    total = sum(counts.values())
    finished = counts.get("succeeded", 0) + counts.get("failed", 0)
    if finished == total:
        status = "failed" if counts.get("failed") else "succeeded"
    elif counts.get("running") or finished:
        status = "running"
    else:
        status = "queued"
    if status != current:
        conn.execute(update(jobs).where(jobs.c.id == job_id).values(
            status=status, updated=now,
            callback_state=_pending_if_callback() if status in TERMINAL else None))
    return status


def _pending_if_callback():
    return case((jobs.c.callback_url.is_not(None), "pending"), else_=None)


def _job(conn: Connection, job_id: str, owner: str | None = None) -> Job | None:
    """The job, if `owner` (when given) owns it."""
    query = select(jobs).where(jobs.c.id == job_id)
    row = conn.execute(query if owner is None else query.where(jobs.c.owner == owner)).first()
    if row is None:
        return None
    items = conn.execute(select(job_items.c.idx, job_items.c.status, job_items.c.plan_id,
                                job_items.c.problem, job_items.c.attempts)
                         .where(job_items.c.job_id == job_id).order_by(job_items.c.idx)).all()
    return Job(row.id, row.owner, row.status, row.callback_url, row.created, row.updated,
               tuple(Item(i.idx, i.status, i.plan_id,
                          None if i.problem is None else json.loads(i.problem), i.attempts)
                     for i in items))
