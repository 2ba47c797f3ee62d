"""A simulated vehicle process (`mecaplan vehicle`) and a plain paho master control for tests.

The master captures every message on the interface's vehicle topics (with its retain flag),
so that a test can wait for one and check all of them against the official schemas.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import paho.mqtt.client as mqtt

from service.formats.vda5050_mqtt import Headers, topic
from service.formats.vda5050_schema import validator

ROOT = Path(__file__).resolve().parents[2]
INTERFACE = "uagv"
MANUFACTURER = "acme"


def start_vehicle(broker_url: str, serial: str, *extra: str) -> subprocess.Popen:
    """`mecaplan vehicle` as its own process, from this checkout."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen(
        [sys.executable, "-m", "service.cli", "vehicle", "--mqtt", broker_url,
         "--manufacturer", MANUFACTURER, "--serial-number", serial, *extra],
        cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def stop(process: subprocess.Popen) -> None:
    if process.poll() is None:
        process.terminate()
        try:
            process.wait(timeout=15)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(timeout=5)


@dataclass(frozen=True)
class Message:
    serial: str
    name: str
    body: dict
    retained: bool


class Master:
    """Master control as a plain paho client: publishes orders and instant actions, captures
    what the vehicles publish."""

    def __init__(self, broker_url: str):
        host, port = broker_url.removeprefix("mqtt://").split(":")
        self.messages: list[Message] = []
        self.changed = threading.Condition()
        self.headers: dict[str, Headers] = {}
        self.client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, protocol=mqtt.MQTTv311)
        self.client.on_message = self._on_message
        self.client.connect(host, int(port))
        self.client.subscribe(f"{INTERFACE}/v2/+/+/#", qos=1)
        self.client.loop_start()

    def _on_message(self, _client, _userdata, message) -> None:
        parts = message.topic.split("/")
        if parts[4] in ("order", "instantActions"):
            return
        with self.changed:
            self.messages.append(Message(parts[3], parts[4], json.loads(message.payload),
                                         bool(message.retain)))
            self.changed.notify_all()

    def send(self, serial: str, name: str, body: dict) -> dict:
        """Publish `body` on the vehicle's topic with a header; the document sent."""
        stamp = self.headers.setdefault(serial, Headers(MANUFACTURER, serial))
        document = stamp.stamp(name, body)
        self.client.publish(topic(INTERFACE, MANUFACTURER, serial, name), json.dumps(document),
                            qos=0)
        return document

    def action(self, serial: str, action_type: str, parameters: dict | None = None,
               action_id: str | None = None) -> str:
        action_id = action_id or f"{action_type}-{time.monotonic_ns()}"
        action = {"actionId": action_id, "actionType": action_type, "blockingType": "HARD"}
        if parameters is not None:
            action["actionParameters"] = [{"key": k, "value": v} for k, v in parameters.items()]
        self.send(serial, "instantActions", {"actions": [action]})
        return action_id

    def wait(self, predicate, timeout: float = 60.0, after: int = 0) -> Message:
        """The first message from index `after` on that satisfies `predicate`."""
        deadline = time.monotonic() + timeout
        with self.changed:
            while True:
                for message in self.messages[after:]:
                    if predicate(message):
                        return message
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError("no such message within the time allowed; last: "
                                         f"{self.messages[-1:] if self.messages else None}")
                self.changed.wait(left)

    def state(self, serial: str, predicate=lambda s: True, timeout: float = 60.0,
              after: int = 0) -> dict:
        return self.wait(lambda m: m.serial == serial and m.name == "state"
                         and predicate(m.body), timeout, after).body

    def mark(self) -> int:
        with self.changed:
            return len(self.messages)

    def of(self, serial: str, name: str) -> list[dict]:
        with self.changed:
            return [m.body for m in self.messages if m.serial == serial and m.name == name]

    def invalid(self) -> list[tuple[str, str]]:
        """(topic name, first schema error) of every captured message that is not valid."""
        with self.changed:
            captured = list(self.messages)
        out = []
        for message in captured:
            errors = list(validator(message.name).iter_errors(message.body))
            if errors:
                out.append((message.name, errors[0].message))
        return out

    def close(self) -> None:
        self.client.loop_stop()
        self.client.disconnect()
