"""One simulated AGV on MQTT: its order, its instant actions, its state and its messages.

Everything the vehicle does happens on one thread, the simulation loop: MQTT's network thread
only queues what arrives, so orders, actions, the body and the published state never race.
Each loop is one control period of simulated time, paced to the wall clock `speed` times
faster. What it publishes (VDA 5050 2.1, section 6): `connection` ONLINE (QoS 1, retained)
on every connect, with a last will of CONNECTIONBROKEN set again before each connect (its
headerId and timestamp that connection's), and OFFLINE at a clean stop; its factsheet
retained; `state` on every node reached, order or action change, at least every
STATE_IDLE_S and every STATE_DRIVING_S while driving; `visualization` every VISUALIZATION_S.
"""

from __future__ import annotations

import json
import logging
import math
import queue
import threading
import time
from dataclasses import dataclass, replace

import jsonschema
import numpy as np

from planners.robot.body import Robot
from service.formats.factsheet import factsheet_from_robot
from service.formats.vda5050_mqtt import QOS, Broker, Headers, topic
from service.formats.vda5050_schema import validator
from service.vehicle import orders
from service.vehicle.drive import PERIOD_S, Body, Driver, braking_distance
from service.vehicle.orders import Current, Rejected
from service.vehicle.track import REACH_M, SPIN_M, STEP_M, chain, lateral
from sim.validate import TOLERANCES

log = logging.getLogger("mecaplan.vehicle")
STATE_IDLE_S = 30.0
STATE_DRIVING_S = 1.0
VISUALIZATION_S = 0.1
# How far outside a corridor the measured pose may be before it counts as leaving it: the
# simulator's measurement tolerance for the clearance the corridor was measured to keep.
CORRIDOR_SLACK_M = TOLERANCES.clearance_m
# The instant actions' states kept (the newest): master control may ask for the state every
# second, and each stateRequest is an action with a state of its own.
ACTION_STATES = 50
INSTANT = ("cancelOrder", "startPause", "stopPause", "initPosition", "stateRequest",
           "factsheetRequest")
ACTION_PARAMETERS = {"initPosition": ("x", "y", "theta", "mapId", "lastNodeId")}


@dataclass(frozen=True)
class Identity:
    """Who the vehicle is and where it lives."""

    manufacturer: str
    serial_number: str
    interface: str
    map_id: str
    map_version: str


class Vehicle:
    """The vehicle's loop and state (see the module docstring)."""

    def __init__(self, identity: Identity, robot: Robot, broker: Broker, pose: np.ndarray,
                 speed: float = 1.0, keep_alive: int = 60, obstacles: tuple = ()):
        self.identity, self.robot, self.speed = identity, robot, speed
        self.headers = Headers(identity.manufacturer, identity.serial_number)
        self.body = Body(robot, np.asarray(pose, dtype=float), obstacles)
        self.inbox: queue.Queue = queue.Queue()
        self.stopping = threading.Event()
        self.current: Current | None = None
        self.driver: Driver | None = None
        self.reached_in_chain = 0
        self.swept_from: np.ndarray | None = None  # (x, y) at the last period's start
        self.paused = self.failed = False
        self.corridor_left_m = math.inf  # the least corridor margin this order has left
        self.last_node = ("", 0)  # without an order, or as initPosition set it
        # The state's errors, by what raised them: the last order message's refusal, the last
        # instant actions' refusals, and the drive's failure (until the order is replaced).
        self.errors: dict[str, list[dict]] = {"order": [], "actions": [], "drive": []}
        self.actions: list[dict] = []  # instant actions' states
        self.cancelling: dict | None = None
        self.client = broker.client(f"mecaplan-vehicle-{identity.serial_number}")
        self.online: str | None = None  # the ONLINE stamped with this connection's will
        self.client.on_pre_connect = self._before_connect
        self.client.on_connect = self._on_connect
        self.client.on_message = lambda _c, _u, message: self.inbox.put(
            (message.topic.rsplit("/", 1)[-1], message.payload))
        self.broker, self.keep_alive = broker, keep_alive

    # --- MQTT -----------------------------------------------------------------------------

    def _topic(self, name: str) -> str:
        return topic(self.identity.interface, self.identity.manufacturer,
                     self.identity.serial_number, name)

    def _connection(self, state: str) -> str:
        return json.dumps(self.headers.stamp("connection", {"connectionState": state}))

    def _before_connect(self, client, _userdata) -> None:
        """Before each connect and reconnect (paho's on_pre_connect; the will goes in the
        CONNECT packet, so it is fixed then): the ONLINE this connection will publish, then a
        will of CONNECTIONBROKEN with the next headerId and the time now. A will set once, at
        start, would carry headerId 0 and the start's timestamp after any reconnect: behind
        the ONLINEs before it. ONLINE is stamped first, so the will, published after it if at
        all, counts on from it."""
        self.online = self._connection("ONLINE")
        client.will_set(self._topic("connection"), self._connection("CONNECTIONBROKEN"),
                        qos=QOS["connection"], retain=True)

    def _on_connect(self, client, _userdata, _flags, reason, _properties) -> None:
        if reason.is_failure:
            return
        client.subscribe([(self._topic(name), QOS[name]) for name in ("order",
                                                                         "instantActions")])
        client.publish(self._topic("connection"), self.online, qos=QOS["connection"],
                       retain=True)
        self.inbox.put(("connected", b""))

    def publish(self, name: str, body: dict, retain: bool = False) -> None:
        self.client.publish(self._topic(name), json.dumps(self.headers.stamp(name, body)),
                            qos=QOS[name], retain=retain)

    def factsheet(self) -> dict:
        sheet = factsheet_from_robot(self.robot, manufacturer=self.identity.manufacturer,
                                     serial_number=self.identity.serial_number)
        sheet["protocolFeatures"]["agvActions"] = [
            {"actionType": name, "actionScopes": ["INSTANT"]} for name in INSTANT]
        return sheet  # its header is stamped when published

    # --- the loop -------------------------------------------------------------------------

    def run(self) -> None:
        """Connect, then simulate until `stopping` is set; then OFFLINE and disconnect."""
        self.client.connect_async(self.broker.host, self.broker.port, self.keep_alive)
        self.client.loop_start()
        next_state = next_visual = began = time.monotonic()
        periods = 0
        try:
            while not self.stopping.is_set():
                changed = self.tick()
                periods += 1
                now = time.monotonic()
                interval = STATE_DRIVING_S if self.driving else STATE_IDLE_S
                if changed or now >= next_state:
                    self.publish_state()
                    next_state = now + interval
                next_state = min(next_state, now + interval)
                if now >= next_visual:
                    self.publish("visualization", self._position())
                    next_visual = now + VISUALIZATION_S
                wait = began + periods * PERIOD_S / self.speed - time.monotonic()
                if wait > 0:
                    self.stopping.wait(wait)
                elif wait < -1.0:  # far behind (a slow machine): do not race to catch up
                    began, periods = time.monotonic(), 0
        finally:
            info = self.client.publish(self._topic("connection"), self._connection("OFFLINE"),
                                       qos=QOS["connection"], retain=True)
            if self.client.is_connected():
                info.wait_for_publish(timeout=5)
            self.client.disconnect()
            self.client.loop_stop()

    def tick(self) -> bool:
        """One control period: what arrived, then the body; whether the state changed."""
        changed = self._handle_inbox()
        return self._drive() or changed

    @property
    def driving(self) -> bool:
        return self.driver is not None and not self.driver.done

    def _handle_inbox(self) -> bool:
        changed = False
        while True:
            try:
                name, payload = self.inbox.get_nowait()
            except queue.Empty:
                return changed
            changed = True
            if name == "connected":
                self.publish("factsheet", self.factsheet(), retain=True)
                continue
            try:
                document = json.loads(payload)
            except (ValueError, UnicodeDecodeError) as why:
                self.errors["order" if name == "order" else "actions"] = [
                    Rejected("validationError", f"not JSON: {why}").error]
                continue
            try:
                if name == "order":
                    self._order(document)
                elif name == "instantActions":
                    self._instant_actions(document)
            except Exception as why:  # a document nobody foresaw: reported, the loop goes on
                log.exception("handling %s", name)
                self.errors["order" if name == "order" else "actions"] = [Rejected(
                    "internalError", f"could not handle this {name}: {why!r}").error]

    # --- orders ---------------------------------------------------------------------------

    def pose(self) -> np.ndarray:
        return self.body.state()[0]

    def _order(self, document: object) -> None:
        self.errors["order"] = []
        try:
            if self.cancelling is not None:
                raise Rejected("orderError", "a cancelOrder is still under way (braking)",
                               {"actionId": self.cancelling["actionId"]})
            updated = orders.receive(self.current, document, self.pose(), self.identity.map_id)
        except Rejected as rejected:
            self.errors["order"] = [rejected.error]
            return
        if updated is None:
            return
        fresh = self.current is None or updated.order_id != self.current.order_id
        if fresh:
            self.actions, self.failed, self.last_node = [], False, ("", 0)
            self.corridor_left_m = math.inf
            self.errors.update(actions=[], drive=[])
        previous, self.current = self.current, updated
        self._replan(None if fresh else previous)

    def _replan(self, previous: Current | None) -> None:
        """The chain over the released edges ahead: for a new order from its first node at
        rest; for an update, the same closed loop on a chain that goes on from the old one
        (Driver.retarget), from where the reference is now at its speed. The updated chain
        keeps the passed edges within REACH_M behind the reference, so a corner just reached
        stays an inner point with its rounding and cap: a chain restarted at the node would
        straighten the corner into its first point."""
        current = self.current
        if not current.released_edges:
            self.driver, self.reached_in_chain = None, 0
            return
        if previous is None or self.driver is None:
            route = chain(np.array(current.last_position), list(current.released_edges),
                          self.robot, current.heading)
            self.driver, self.reached_in_chain = Driver(self.robot, route), 0
        else:
            s, v = self.driver.reference()
            old, reached = self.driver.chain, self.reached_in_chain
            first = int(np.searchsorted(old.node_s[:reached], s - REACH_M, side="right"))
            at = int(np.count_nonzero(old.edge_of < first))  # the point edge `first` starts at
            route = chain(old.points[at], [*old.edges[first:reached], *current.released_edges],
                          self.robot, float(old.headings[at]))
            self.driver.retarget(s - float(old.s[at]), v, chain=route)
            self.driver.progress = max(self.driver.progress - at, 0)
            self.reached_in_chain = reached - first
        if self.paused or self.failed:  # an update neither resumes a pause nor clears a fault
            self._hold()

    def _hold(self) -> None:
        """Brake along the chain to rest (a pause, a cancel, a failure)."""
        if self.driver is None:
            return
        s, v = self.driver.reference()
        stop = s + braking_distance(self.driver.chain, s, v)
        if stop - s < 1e-6:
            self.driver.done = self.driver.braking = True
        else:
            self.driver.retarget(s, v, end=stop)

    def _fail(self, error_type: str, text: str, refs: dict) -> None:
        self.errors["drive"].append({**Rejected(error_type, text, refs).error,
                                     "errorLevel": "FATAL"})
        self.failed = True
        self._hold()

    def _drive(self) -> bool:
        """One control period of the body; whether a node was reached or the drive ended."""
        pose, velocity = self.body.state()
        if self.driver is None:
            self.swept_from = None
            self.body.step(np.zeros(4))
            return self._settled()
        was_driving = self.driving
        wheels = self.driver.wheels(pose, velocity)
        changed = False
        if not self.failed:
            changed = self._follow(pose, self.swept_from)
        self.swept_from = pose[:2]
        self.body.step(wheels)
        return changed or was_driving != self.driving or self._settled()

    def _settled(self) -> bool:
        """A cancel finishes once the vehicle is at rest."""
        if self.cancelling is None or self.driving:
            return False
        self.cancelling["actionStatus"] = "FINISHED"
        self.cancelling, self.driver = None, None
        return True

    def _follow(self, pose: np.ndarray, swept_from: np.ndarray | None) -> bool:
        """Nodes reached and corridors kept at the measured `pose`. A node passed on the way
        is judged by how near the period's move from `swept_from` came to it: at 0.8 m/s a
        period is 38 mm, more than a taut node margin, so the two poses may both be off a
        node the body passed within it."""
        driver, current = self.driver, self.current
        route = driver.chain
        driver.progress, offset = lateral(route, pose[:2], driver.progress)
        edge = route.edges[route.edge_of[min(driver.progress, len(route.edge_of) - 1)]]
        refs = {"orderId": current.order_id, "edgeId": edge.edge_id}
        if edge.corridor is not None:
            left, right = edge.corridor
            self.corridor_left_m = min(self.corridor_left_m, left - offset, right + offset)
            if offset > left + CORRIDOR_SLACK_M or -offset > right + CORRIDOR_SLACK_M:
                self._fail("corridorError", f"left the corridor of edge {edge.edge_id}: "
                           f"{offset:+.3f} m beside its trajectory", refs)
                return True
        changed = False
        while self.reached_in_chain < len(route.edges) and current.nodes:
            node = current.nodes[0]
            node_s = route.node_s[self.reached_in_chain]
            position = node["nodePosition"]
            at = np.array([position["x"], position["y"]])
            allowed = orders.deviation_xy(node)
            last = self.reached_in_chain == len(route.edges) - 1
            off = _nearest(at, pose[:2] if last or swept_from is None else swept_from, pose[:2])
            here = route.s[driver.progress] + STEP_M >= node_s
            if route.edges[self.reached_in_chain].length < SPIN_M and "theta" in position:
                here &= abs(math.remainder(float(pose[2]) - position["theta"], 2 * math.pi)
                            ) <= orders.deviation_theta(node)  # a turn on the spot, done
            arrived = driver.done and not driver.braking
            if off <= allowed and (arrived if last else here):
                current = current.reached()
                self.reached_in_chain += 1
                changed = True
                continue
            missed = (arrived and last) or route.s[driver.progress] > node_s + allowed
            if missed:
                self.current = current
                self._fail("nodeDeviationError", f"passed node {node['nodeId']} {off:.3f} m "
                           f"off, beyond its allowedDeviationXY {allowed} m",
                           {"orderId": current.order_id, "nodeId": node["nodeId"]})
                return True
            break
        self.current = current
        return changed

    # --- instant actions ------------------------------------------------------------------

    def _instant_actions(self, document: object) -> None:
        error = jsonschema.exceptions.best_match(validator("instantActions").iter_errors(
            document))
        self.errors["actions"] = []
        if error is not None:
            self.errors["actions"] = [Rejected(
                "validationError", f"not a VDA 5050 2.1 instantActions: {error.message}").error]
            return
        for action in document["actions"]:
            status = {"actionId": action["actionId"], "actionType": action["actionType"],
                      "actionStatus": "FINISHED"}
            self.actions = [*self.actions[1 - ACTION_STATES:], status]
            try:
                self._act(action, status)
            except Rejected as rejected:
                status["actionStatus"] = "FAILED"
                status["resultDescription"] = rejected.error["errorDescription"]
                self.errors["actions"].append(rejected.error)

    def _act(self, action: dict, status: dict) -> None:
        kind, refs = action["actionType"], {"actionId": action["actionId"]}
        busy = self.current is not None and self.current.busy
        if kind == "cancelOrder":
            if not busy and self.cancelling is None:
                raise Rejected("noOrderToCancel", "there is no order to cancel", refs)
            self.current = self.current.cancel()
            self._hold()
            self.paused = False
            status["actionStatus"] = "RUNNING"
            self.cancelling = status
        elif kind == "startPause":
            self.paused = True
            self._hold()
        elif kind == "stopPause":
            self.paused = False
            if self.driver is not None and busy and not self.failed:
                s, _ = self.driver.reference()
                self.driver.retarget(s, 0.0)
        elif kind == "initPosition":
            if self.driving or busy:
                raise Rejected("actionError", "initPosition while an order is under way", refs)
            values = {p["key"]: p["value"] for p in action.get("actionParameters", [])}
            missing = [k for k in ACTION_PARAMETERS[kind] if k not in values]
            if missing or not all(isinstance(values[k], int | float) for k in ("x", "y", "theta")):
                raise Rejected("actionError", f"initPosition needs numbers x, y, theta and "
                               f"mapId, lastNodeId; missing or wrong: {missing or 'x/y/theta'}",
                               refs)
            if values["mapId"] != self.identity.map_id:
                raise Rejected("actionError", f"map {values['mapId']!r} is not this vehicle's "
                               f"{self.identity.map_id!r}", refs)
            self.body = Body(self.robot, np.array([values["x"], values["y"], values["theta"]],
                                                  dtype=float), self.body.obstacles)
            self.swept_from = None
            self.last_node = (str(values["lastNodeId"]), 0)
            if self.current is not None:
                self.current = replace(self.current, last_node_id=self.last_node[0],
                                       last_sequence_id=0)
        elif kind == "factsheetRequest":
            self.publish("factsheet", self.factsheet(), retain=True)
        elif kind != "stateRequest":
            raise Rejected("unsupportedAction", f"this vehicle does not perform {kind!r}; it "
                           f"performs {', '.join(INSTANT)}", {**refs, "actionType": kind})

    # --- what it publishes ----------------------------------------------------------------

    def _position(self) -> dict:
        pose, velocity = self.body.state()
        theta = float(pose[2])
        c, s = math.cos(theta), math.sin(theta)
        return {"agvPosition": {"x": float(pose[0]), "y": float(pose[1]), "theta": theta,
                                "mapId": self.identity.map_id, "positionInitialized": True},
                "velocity": {"vx": float(c * velocity[0] + s * velocity[1]),
                             "vy": float(-s * velocity[0] + c * velocity[1]),
                             "omega": float(velocity[2])}}

    def state(self) -> dict:
        current = self.current
        last = self.last_node if current is None else (current.last_node_id,
                                                       current.last_sequence_id)
        nodes = [] if current is None else [
            {"nodeId": n["nodeId"], "sequenceId": n["sequenceId"], "released": n["released"],
             "nodePosition": n["nodePosition"]} for n in current.nodes]
        edges = [] if current is None else [
            {"edgeId": e["edgeId"], "sequenceId": e["sequenceId"], "released": e["released"]}
            for e in current.edges]
        return {"orderId": "" if current is None else current.order_id,
                "orderUpdateId": 0 if current is None else current.update_id,
                "lastNodeId": last[0], "lastNodeSequenceId": last[1],
                "nodeStates": nodes, "edgeStates": edges, "driving": self.driving,
                "paused": self.paused, "actionStates": [dict(a) for a in self.actions],
                "batteryState": {"batteryCharge": 100.0, "charging": False},
                "operatingMode": "AUTOMATIC",
                "errors": [e for kind in self.errors.values() for e in kind],
                "safetyState": {"eStop": "NONE", "fieldViolation": False},
                "maps": [{"mapId": self.identity.map_id, "mapVersion": self.identity.map_version,
                          "mapStatus": "ENABLED"}],
                **self._position()}

    def publish_state(self) -> None:
        self.publish("state", self.state())

    def stop(self) -> None:
        self.stopping.set()


def _nearest(point: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """The distance from `point` to the segment from `a` to `b`."""
    d = b - a
    share = float(np.clip(np.dot(point - a, d) / max(float(np.dot(d, d)), 1e-24), 0.0, 1.0))
    return float(np.linalg.norm(point - (a + share * d)))
