"""VDA 5050 2.1 over MQTT, the parts both sides share: topics, QoS, headers, the broker address.

Master control (service/fleet) and the simulated vehicle (service/vehicle) both speak through
this module, so that the topic layout, the quality of service per topic, the header's counters
and the broker connection are defined once, as the standard (section 6) defines them.
"""

from __future__ import annotations

import datetime as dt
import itertools
import re
import ssl
import threading
import uuid
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import unquote, urlsplit

import paho.mqtt.client as mqtt

from service.formats.vda5050_schema import VERSION

# The topics of VDA 5050 2.1 and their quality of service (section 6.2): QoS 0 for everything
# but the connection, which is QoS 1 (and retained, with a last will of CONNECTIONBROKEN).
QOS = {"order": 0, "instantActions": 0, "state": 0, "visualization": 0, "factsheet": 0,
       "connection": 1}
FROM_MASTER = ("order", "instantActions")
FROM_VEHICLE = ("state", "connection", "visualization", "factsheet")
DEFAULT_INTERFACE = "uagv"
MAJOR = "v" + VERSION.split(".")[0]
# A topic level may not hold MQTT's separators or wildcards, nor whitespace: the API's path
# names take none (the one pattern, LEVEL_PATTERN) and the assignment file splits on it, so a
# vehicle named with a space could never be commanded.
LEVEL_PATTERN = r"^[^/+#\s]+$"
LEVEL_RULE = "'/', '+', '#' or whitespace"
_LEVEL = re.compile(LEVEL_PATTERN)


def valid_level(name: str) -> bool:
    """Whether `name` may be a topic level (a manufacturer, serial number or interface)."""
    return bool(_LEVEL.match(name))


def topic(interface: str, manufacturer: str, serial_number: str, name: str) -> str:
    """`{interfaceName}/{majorVersion}/{manufacturer}/{serialNumber}/{topic}`."""
    return f"{interface}/{MAJOR}/{manufacturer}/{serial_number}/{name}"


def vehicle_topics(interface: str) -> list[tuple[str, int]]:
    """What master control subscribes to: every vehicle's topics, each at its QoS."""
    return [(topic(interface, "+", "+", name), QOS[name]) for name in FROM_VEHICLE]


@dataclass(frozen=True)
class Address:
    """Where the vehicle's topics live: manufacturer, serial number and topic name."""

    manufacturer: str
    serial_number: str
    name: str


def parse_topic(interface: str, path: str) -> Address | None:
    """The address of a topic of `interface`, or None if it is not a VDA 5050 2 topic."""
    parts = path.split("/")
    if len(parts) != 5 or parts[0] != interface or parts[1] != MAJOR:
        return None
    return Address(parts[2], parts[3], parts[4])


def now() -> str:
    """The header's timestamp: ISO 8601 in UTC with milliseconds and a Z."""
    return dt.datetime.now(dt.UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


class Headers:
    """The header of each message one sender publishes: headerId counts per topic, from 0."""

    def __init__(self, manufacturer: str, serial_number: str):
        self.manufacturer, self.serial_number = manufacturer, serial_number
        self._counters: dict[str, itertools.count] = {}
        self._lock = threading.Lock()

    def stamp(self, name: str, body: dict) -> dict:
        """`body` with the header fields for topic `name` in front, the next headerId; header
        fields the body brings (a factsheet built for another use) are replaced, not kept."""
        with self._lock:
            header_id = next(self._counters.setdefault(name, itertools.count()))
        header = {"headerId": header_id, "timestamp": now(), "version": VERSION,
                  "manufacturer": self.manufacturer, "serialNumber": self.serial_number}
        return header | {k: v for k, v in body.items() if k not in header}


@dataclass(frozen=True)
class Broker:
    """`--mqtt mqtt://host[:port]` or `mqtts://user@host[:port]`, with a password file."""

    host: str
    port: int
    tls: bool
    username: str | None = None
    password: str | None = None

    @classmethod
    def from_url(cls, url: str, password_file: str | Path | None = None) -> Broker:
        """Parse `url`; the password is read from `password_file` (never from the URL, which
        shows up in process lists)."""
        parts = urlsplit(url)
        if parts.scheme not in ("mqtt", "mqtts") or not parts.hostname:
            raise ValueError(f"not an MQTT URL (mqtt://host[:port] or mqtts://...): {url!r}")
        if parts.password is not None:
            raise ValueError("put the password in a file (--mqtt-password-file), not the URL")
        password = None
        if password_file is not None:
            password = Path(password_file).read_text().strip()
        tls = parts.scheme == "mqtts"
        return cls(parts.hostname, parts.port or (8883 if tls else 1883), tls,
                   unquote(parts.username) if parts.username else None, password)

    def client(self, client_id_prefix: str) -> mqtt.Client:
        """A paho client (MQTT 3.1.1, as VDA 5050 2.1 asks) with a unique client id, set up
        for this broker's TLS and credentials; not yet connected."""
        client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2,
                             client_id=f"{client_id_prefix}-{uuid.uuid4().hex[:12]}",
                             protocol=mqtt.MQTTv311)
        if self.tls:
            client.tls_set_context(ssl.create_default_context())
        if self.username is not None:
            client.username_pw_set(self.username, self.password)
        client.reconnect_delay_set(min_delay=1, max_delay=5)
        return client
