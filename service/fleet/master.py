"""VDA 5050 master control of one replica: the vehicles' reports in, orders and instant
actions out, over MQTT (service/formats/vda5050_mqtt.py).

Every replica subscribes to every vehicle's state, connection, factsheet and visualization (at
the standard's QoS) and keeps the last of each, valid against the official schema, for the
reads. Dispatches live in the store; a loop (beside the job runner, in the app's lifespan)
takes each vehicle with an active dispatch under a database lease, so one replica publishes per
vehicle, and moves its dispatch on from the vehicle's last state (service/fleet/dispatch.py):
the first order, the same update again until the vehicle's state shows it, the base extended by
order updates as the vehicle goes. Instant actions are published by the replica that is asked,
and a stateRequest goes to a vehicle that comes ONLINE before this replica has its state (an
idle vehicle may take 30 s to send one). paho's own thread connects, reconnects and receives;
the loop and the routes publish through it. Every message sent is checked against its official
schema first.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import threading
import time
import uuid
from dataclasses import dataclass, field

import paho.mqtt.client as mqtt
from sqlalchemy.exc import SQLAlchemyError

from planners.errors import MecaplanError
from service.fleet import dispatch as rules
from service.fleet.store import Dispatch, Store
from service.formats.vda5050_mqtt import (
    FROM_VEHICLE,
    QOS,
    Broker,
    Headers,
    parse_topic,
    topic,
    vehicle_topics,
)
from service.formats.vda5050_schema import validator

log = logging.getLogger("mecaplan.master")
KEEPALIVE_S = 10


class BrokerUnavailable(Exception):
    """The broker is not connected: nothing can be sent now."""


@dataclass(frozen=True)
class MasterSettings:
    interface: str
    replica: str
    lease_s: float = 30.0
    poll_s: float = 0.5  # a vehicle's state wakes the loop at once
    base_ahead: int = 3  # nodes released ahead of the vehicle's last node
    resend_s: float = 2.0  # an unacknowledged update is sent again after this
    cancel_wait_s: float = 30.0  # a base-changing replan waits this for its cancelOrder


@dataclass
class Vehicle:
    """What one vehicle last reported (each message whole, as received); its reports are
    replaced, never edited, so a reader may hold one while paho's thread stores the next."""

    manufacturer: str
    serial_number: str
    reports: dict[str, dict] = field(default_factory=dict)
    received: float = 0.0


class MasterControl:
    def __init__(self, broker: Broker, store: Store, settings: MasterSettings):
        self.broker, self.store, self.settings = broker, store, settings
        self.client = broker.client("mecaplan-master")
        self.client.on_connect = self._on_connect
        self.client.on_disconnect = self._on_disconnect
        self.client.on_message = self._on_message
        self._vehicles: dict[tuple[str, str], Vehicle] = {}
        self._lock = threading.Lock()
        self._connected = threading.Event()
        self._stopping = False
        self._loop_task: asyncio.Task | None = None
        self._event_loop: asyncio.AbstractEventLoop | None = None
        self._wake = asyncio.Event()

    # the broker's side (paho's thread)

    async def start(self) -> None:
        """Connect in the background (a broker that is down now is retried) and start."""
        self._event_loop = asyncio.get_running_loop()
        self.client.connect_async(self.broker.host, self.broker.port, KEEPALIVE_S)
        self.client.loop_start()
        self._loop_task = asyncio.create_task(self._loop())

    async def stop(self) -> None:
        if self._loop_task is not None:
            self._loop_task.cancel()
            await asyncio.gather(self._loop_task, return_exceptions=True)
        self._stopping = True
        self.client.disconnect()
        self.client.loop_stop()
        await asyncio.to_thread(self.store.release_vehicle_leases, self.settings.replica)

    @property
    def connected(self) -> bool:
        return self._connected.is_set()

    def _on_connect(self, client, _userdata, _flags, reason, _properties) -> None:
        if reason.is_failure:
            log.warning("the MQTT broker refused the connection: %s", reason)
            return
        client.subscribe(vehicle_topics(self.settings.interface))  # clean session: each time
        self._connected.set()
        log.info("connected to the MQTT broker %s:%d", self.broker.host, self.broker.port)

    def _on_disconnect(self, _client, _userdata, _flags, reason, _properties) -> None:
        self._connected.clear()
        if not self._stopping:
            log.warning("lost the MQTT broker (%s); reconnecting", reason)

    def _on_message(self, _client, _userdata, message: mqtt.MQTTMessage) -> None:
        address = parse_topic(self.settings.interface, message.topic)
        if address is None or address.name not in FROM_VEHICLE:
            return
        try:
            body = json.loads(message.payload)
        except ValueError:
            log.warning("%s: not JSON; ignored", message.topic)
            return
        error = next(validator(address.name).iter_errors(body), None)
        if error is not None:
            log.warning("%s: not a valid %s (%s); ignored", message.topic, address.name,
                        error.message)
            return
        key = (address.manufacturer, address.serial_number)
        with self._lock:
            vehicle = self._vehicles.setdefault(key, Vehicle(*key))
            vehicle.reports = vehicle.reports | {address.name: body}
            vehicle.received = time.time()
        if (address.name == "connection" and body["connectionState"] == "ONLINE"
                and "state" not in vehicle.reports):  # idle, it may wait 30 s to say it
            try:
                self.instant_action(*key, "stateRequest", {})
            except BrokerUnavailable:
                pass
            except SQLAlchemyError:  # no headerId to send it with; never kill paho's thread
                log.exception("no stateRequest to %s/%s: the store is away", *key)
        if address.name == "state":
            with contextlib.suppress(RuntimeError):  # the loop is gone: we are stopping
                self._event_loop.call_soon_threadsafe(self._wake.set)

    # reads

    def vehicles(self) -> list[Vehicle]:
        with self._lock:
            return sorted(self._vehicles.values(),
                          key=lambda v: (v.manufacturer, v.serial_number))

    def vehicle(self, manufacturer: str, serial_number: str) -> Vehicle | None:
        with self._lock:
            return self._vehicles.get((manufacturer, serial_number))

    # sending

    def publish(self, manufacturer: str, serial_number: str, name: str, body: dict) -> dict:
        """`body` stamped with the vehicle's next headerId for topic `name`, checked against
        the official schema, published at the topic's QoS; the message sent. Raises
        BrokerUnavailable when not connected. The headerId is counted in the store, so that
        it goes on increasing when another replica takes the vehicle's lease or is asked for
        an instant action (the rest of the header as Headers makes it)."""
        if not self.connected:
            raise BrokerUnavailable()
        message = Headers(manufacturer, serial_number).stamp(name, body) | {
            "headerId": self.store.next_header_id(manufacturer, serial_number, name)}
        error = next(validator(name).iter_errors(message), None)
        if error is not None:  # our bug: never put on the wire
            raise MecaplanError(f"master control made an invalid {name}: {error.message}",
                                name, code="INTERNAL_ERROR")
        info = self.client.publish(topic(self.settings.interface, manufacturer, serial_number,
                                         name), json.dumps(message), qos=QOS[name])
        if info.rc != mqtt.MQTT_ERR_SUCCESS:
            raise BrokerUnavailable()
        return message

    def instant_action(self, manufacturer: str, serial_number: str, action_type: str,
                       parameters: dict) -> dict:
        """One instant action to the vehicle; a cancelOrder is also noted on its active
        dispatch, which becomes cancelled when the vehicle reports the action finished."""
        action = {"actionId": str(uuid.uuid4()), "actionType": action_type,
                  "blockingType": "NONE" if action_type.endswith("Request") else "HARD",
                  "actionParameters": [{"key": k, "value": v} for k, v in parameters.items()]}
        message = self.publish(manufacturer, serial_number, "instantActions",
                               {"actions": [action]})
        if action_type == "cancelOrder":
            self.store.cancel_requested(manufacturer, serial_number, action["actionId"])
        return message

    def wake(self) -> None:
        """A dispatch was just stored here: publish it now rather than at the next poll."""
        self._wake.set()

    # the dispatches of the vehicles this replica holds

    async def _loop(self) -> None:
        while True:
            try:
                if self.connected:
                    for held in await asyncio.to_thread(self.store.active_dispatches):
                        await asyncio.to_thread(self._drive, held)
            except Exception:  # the database or the broker is away: try at the next poll
                log.exception("master control poll failed")
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._wake.wait(), self.settings.poll_s)
            self._wake.clear()

    def _drive(self, held: Dispatch) -> None:
        """One step of one dispatch, if this replica holds its vehicle's lease."""
        settings = self.settings
        if not self.store.take_vehicle_lease(held.manufacturer, held.serial_number,
                                             settings.replica, settings.lease_s):
            return
        vehicle = self.vehicle(held.manufacturer, held.serial_number)
        state = None if vehicle is None else vehicle.reports.get("state")
        step = rules.advance(held, state, time.time(), settings.base_ahead, settings.resend_s)
        if not step.values or not self.store.update_dispatch(held, **step.values):
            return  # nothing to do, or the dispatch changed meanwhile (a cancel): next poll
        if step.publish:
            current = self.store.get_dispatch(held.id)
            try:
                self.publish(held.manufacturer, held.serial_number, "order",
                             rules.update_message(current))
            except BrokerUnavailable:
                log.warning("order %s update %d not sent: the broker is away; resent later",
                            held.id, current.order_update_id)
        elif step.values.get("status", held.status) != held.status:
            log.info("order %s to %s/%s: %s", held.id, held.manufacturer, held.serial_number,
                     step.values["status"])
