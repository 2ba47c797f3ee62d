"""`mecaplan vehicle`: its arguments, and the vehicle run until SIGTERM or SIGINT.

The robot file is the API's `robot` object as JSON (its fields, or {"factsheet": {...}}), read
with the same contract model and converted as a plan request's robot is; without one, the
default robot. The map file, if any, is a map upload's JSON, converted to obstacles as the
service converts an upload. MuJoCo, CasADi and the vehicle wait for the command itself, so
that `mecaplan serve` stays light.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path

import numpy as np
from pydantic import ValidationError

from planners.errors import MecaplanError
from service.contract.plan_request import RobotIn
from service.formats.vda5050_mqtt import DEFAULT_INTERFACE, LEVEL_RULE, Broker, valid_level

HELP = ("run one simulated mecanum AGV (MuJoCo) that speaks VDA 5050 2.1 over MQTT: it takes "
        "orders and instant actions, drives the released base and publishes its state, "
        "connection, visualization and factsheet")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--mqtt", required=True, metavar="URL",
                        help="mqtt://host[:port] or mqtts://user@host[:port]")
    parser.add_argument("--mqtt-password-file", type=Path, default=None, metavar="FILE")
    parser.add_argument("--manufacturer", required=True)
    parser.add_argument("--serial-number", required=True)
    parser.add_argument("--interface-name", default=DEFAULT_INTERFACE)
    parser.add_argument("--robot", type=Path, default=None, metavar="FILE", help=(
        "the robot as the API's `robot` object in JSON (or {\"factsheet\": {...}}); "
        "default: the default robot"))
    parser.add_argument("--map", default="map", metavar="ID",
                        help="the map the vehicle is on (its mapId); default: map")
    parser.add_argument("--map-file", type=Path, default=None, metavar="FILE", help=(
        "the map's obstacles, as a map upload's JSON (format obstacles, geojson or ros): "
        "simulated, so the body collides with them; default: an empty floor"))
    parser.add_argument("--map-version", default="1",
                        help="the version of that map its state reports; default: 1")
    parser.add_argument("--pose", default="0,0,0", metavar="X,Y,THETA",
                        help="where the vehicle starts (m, m, rad); default: 0,0,0")
    parser.add_argument("--speed", type=float, default=1.0, metavar="X",
                        help="simulate X times faster than real time; default: 1")
    parser.add_argument("--keep-alive", type=int, default=60, metavar="S",
                        help="MQTT keep-alive in seconds; default: 60")


def main(args: argparse.Namespace) -> None:
    from service.planning.convert import robot_of
    from service.planning.map_upload import UPLOAD, convert
    from service.vehicle.agent import Identity, Vehicle

    for name, value in (("--manufacturer", args.manufacturer),
                        ("--serial-number", args.serial_number),
                        ("--interface-name", args.interface_name)):
        if not valid_level(value):
            sys.exit(f"mecaplan vehicle: {name} may not contain {LEVEL_RULE}, got {value!r}")
    if not args.speed > 0:
        sys.exit("mecaplan vehicle: --speed must be positive")
    try:
        pose = np.array([float(v) for v in args.pose.split(",")])
        if pose.shape != (3,) or not np.all(np.isfinite(pose)):
            raise ValueError
    except ValueError:
        sys.exit(f"mecaplan vehicle: --pose needs X,Y,THETA, got {args.pose!r}")
    try:
        spec = RobotIn() if args.robot is None else RobotIn.model_validate(
            json.loads(args.robot.read_text()))
        broker = Broker.from_url(args.mqtt, args.mqtt_password_file)
        obstacles = () if args.map_file is None else convert(
            UPLOAD.validate_json(args.map_file.read_bytes()))[0]
    except (OSError, ValueError, ValidationError) as why:
        sys.exit(f"mecaplan vehicle: {why}")
    except MecaplanError as why:
        sys.exit(f"mecaplan vehicle: --map-file: {why.detail} (at {why.field})")
    identity = Identity(args.manufacturer, args.serial_number, args.interface_name, args.map,
                        args.map_version)
    vehicle = Vehicle(identity, robot_of(spec), broker, pose, args.speed, args.keep_alive,
                      obstacles)
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: vehicle.stop())
    vehicle.run()
