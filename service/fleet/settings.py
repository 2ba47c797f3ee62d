"""The fleet part of the command line: `mecaplan serve` options (with VDA 5050 master control
over MQTT, `--mqtt`), the bind check, `mecaplan keys add` and `keys assign-vehicle`. Kept
apart from the app so that `mecaplan` starts without importing FastAPI."""

from __future__ import annotations

import argparse
import ipaddress
import os
import socket
import sys
import uuid
from dataclasses import dataclass, field
from pathlib import Path

from service.fleet import assignments
from service.fleet import keys as key_file
from service.formats.vda5050_mqtt import LEVEL_RULE, Broker, valid_level

KEYS_ENV = "MECAPLAN_API_KEYS_FILE"
SECRET_ENV = "MECAPLAN_WEBHOOK_SECRET"


def _replica_id() -> str:
    return f"{socket.gethostname()}-{os.getpid()}-{uuid.uuid4().hex[:6]}"


@dataclass(frozen=True)
class MqttSettings:
    """VDA 5050 master control (service/fleet/master.py): the broker and its vehicles."""

    url: str
    password_file: str | None = None
    interface: str = "uagv"
    vehicles_file: str | None = None  # the key-to-vehicle assignments (fleet/assignments.py)
    base_nodes: int = 3
    resend_s: float = 2.0


@dataclass(frozen=True)
class FleetSettings:
    data_dir: str = "data"
    database_url: str | None = None  # None: SQLite in data_dir
    retention_days: float = 30.0
    api_keys_file: str | None = None
    webhook_secret: str | None = None
    callback_allow: tuple[str, ...] = ()
    lease_s: float = 30.0
    replica: str = field(default_factory=_replica_id)
    mqtt: MqttSettings | None = None  # None: no master control


def add_arguments(serve: argparse.ArgumentParser) -> None:
    serve.add_argument("--data-dir", default="data",
                       help="where the SQLite database lives (default ./data)")
    serve.add_argument("--database-url", help="a PostgreSQL URL (postgresql+psycopg://...) "
                                              "for several replicas; default SQLite")
    serve.add_argument("--retention-days", type=float, default=30.0,
                       help="stored plans, jobs and idempotency keys are kept this long")
    serve.add_argument("--api-keys", default=os.environ.get(KEYS_ENV),
                       help=f"file of hashed API keys (or ${KEYS_ENV}); without keys the "
                            "service binds only to loopback")
    serve.add_argument("--insecure", action="store_true",
                       help="allow a non-loopback --host without API keys")
    serve.add_argument("--webhook-secret-file",
                       help=f"the callback signing secret (or ${SECRET_ENV})")
    serve.add_argument("--callback-allow", action="append", default=[], metavar="HOST[:PORT]",
                       help="a host job callbacks may be sent to (repeat for more)")
    serve.add_argument("--job-lease-s", type=float, default=30.0,
                       help="a job item whose replica stops renewing this lease is re-queued")
    mqtt = serve.add_argument_group("VDA 5050 master control (only with --mqtt)")
    mqtt.add_argument("--mqtt", metavar="URL",
                      help="mqtt://host[:port] or mqtts://user@host[:port]: subscribe to the "
                           "vehicles and send them orders (docs/vda5050-live.md)")
    mqtt.add_argument("--mqtt-password-file", help="the broker password of the URL's user")
    mqtt.add_argument("--interface-name", default="uagv",
                      help="the topics' first level (default uagv)")
    mqtt.add_argument("--vehicles", metavar="FILE",
                      help="which API key has which vehicle (mecaplan keys assign-vehicle); "
                           "without API keys every vehicle is the one user's")
    mqtt.add_argument("--base-nodes", type=int, default=3,
                      help="nodes released ahead of the vehicle; the rest is the horizon")
    mqtt.add_argument("--order-resend-s", type=float, default=2.0,
                      help="an order update the vehicle's state does not show is sent again "
                           "after this")


def settings_from(args: argparse.Namespace) -> FleetSettings:
    secret = os.environ.get(SECRET_ENV)
    if args.webhook_secret_file:
        secret = Path(args.webhook_secret_file).read_text().strip()
    mqtt = None if args.mqtt is None else MqttSettings(
        args.mqtt, args.mqtt_password_file, args.interface_name, args.vehicles,
        args.base_nodes, args.order_resend_s)
    return FleetSettings(args.data_dir, args.database_url, args.retention_days, args.api_keys,
                         secret, tuple(args.callback_allow), args.job_lease_s, mqtt=mqtt)


def refusal(host: str, settings: FleetSettings, insecure: bool) -> str | None:
    """Why the options cannot be served, or None."""
    if settings.callback_allow and not settings.webhook_secret:
        return (f"--callback-allow needs a signing secret: --webhook-secret-file or "
                f"${SECRET_ENV}")
    if settings.mqtt is not None:
        if not valid_level(settings.mqtt.interface):
            return f"--interface-name may not hold {LEVEL_RULE}"
        try:
            Broker.from_url(settings.mqtt.url, settings.mqtt.password_file)
        except (ValueError, OSError) as error:
            return f"--mqtt: {error}"
    if settings.api_keys_file or insecure or _loopback(host):
        return None
    return (f"--host {host} would let anyone who can reach the port plan without limit: "
            f"give --api-keys FILE (or ${KEYS_ENV}), or --insecure to serve without keys")


def _loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def add_keys_command(sub) -> None:
    keys = sub.add_parser("keys", help="manage API keys")
    action = keys.add_subparsers(dest="keys_command", required=True)
    add = action.add_parser("add", help="append a new key's hash to FILE and print the key")
    add.add_argument("name", help="the key id: the owner of what the key stores")
    add.add_argument("--file", default=os.environ.get(KEYS_ENV, "data/api-keys"))
    add.add_argument("--concurrency", type=int, default=key_file.DEFAULT_CONCURRENCY)
    add.add_argument("--rate-per-min", type=int, default=key_file.DEFAULT_RATE_PER_MIN)
    vehicle = action.add_parser("assign-vehicle", help="give a key a VDA 5050 vehicle: "
                                                       "append it to the --vehicles FILE")
    vehicle.add_argument("name", help="the key id")
    vehicle.add_argument("manufacturer")
    vehicle.add_argument("serial_number")
    vehicle.add_argument("--file", default="data/vehicles")


def keys_main(args: argparse.Namespace) -> None:
    """`mecaplan keys add` and `assign-vehicle`; a name the assignment file cannot hold is a
    one-line error and exit status 1, not a traceback."""
    if args.keys_command == "assign-vehicle":
        try:
            assignments.assign(args.file, args.name, args.manufacturer, args.serial_number)
        except ValueError as error:
            sys.exit(f"mecaplan keys assign-vehicle: {error}")
        return
    print(key_file.add_key(args.file, args.name, args.concurrency, args.rate_per_min))
