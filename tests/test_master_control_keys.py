"""Vehicles assigned to API keys by the operator (`mecaplan keys assign-vehicle`, --vehicles),
and the `--mqtt` options of `mecaplan serve`."""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

import httpx

from service.cli import main
from service.fleet import settings as fleet_cli
from service.fleet.assignments import load
from service.fleet.settings import FleetSettings, MqttSettings
from tests.support.server import serve
from tests.test_master_control import FakeVehicle, until

ROOT = Path(__file__).resolve().parents[1]


def _args(*argv: str) -> FleetSettings:
    parser = argparse.ArgumentParser()
    fleet_cli.add_arguments(parser)
    return fleet_cli.settings_from(parser.parse_args(list(argv)))


def test_without_mqtt_nothing_of_master_control_is_set_and_bad_options_are_refused(tmp_path):
    assert _args().mqtt is None
    settings = _args("--mqtt", "mqtt://broker:1884", "--interface-name", "site",
                     "--base-nodes", "5")
    assert (settings.mqtt.url, settings.mqtt.interface, settings.mqtt.base_nodes) == (
        "mqtt://broker:1884", "site", 5)
    assert fleet_cli.refusal("127.0.0.1", settings, False) is None
    assert "--mqtt" in fleet_cli.refusal("127.0.0.1", _args("--mqtt", "http://x"), False)
    assert "--interface-name" in fleet_cli.refusal(
        "127.0.0.1", _args("--mqtt", "mqtt://x", "--interface-name", "a/b"), False)


def test_assign_vehicle_refuses_a_name_the_file_cannot_hold_in_one_line(tmp_path):
    """A name with '/', '+', '#' or whitespace is a one-line error and exit status 1 (it was a
    ValueError's traceback), and nothing is written."""
    vehicles = tmp_path / "vehicles"
    for name in ("a/b", "a+b", "a b"):
        run = subprocess.run([sys.executable, "-m", "service.cli", "keys", "assign-vehicle",
                              "alice", "acme", name, "--file", str(vehicles)], cwd=ROOT,
                             env={**os.environ, "PYTHONPATH": str(ROOT)}, capture_output=True,
                             text=True, timeout=60)
        assert run.returncode == 1 and "Traceback" not in run.stderr, run.stderr
        assert run.stderr.startswith("mecaplan keys assign-vehicle: ")
        assert run.stderr.strip().count("\n") == 0
    assert not vehicles.exists()


def test_a_key_has_only_the_vehicles_assigned_to_it(broker, tmp_path, capsys):
    keys, vehicles = tmp_path / "keys", tmp_path / "vehicles"
    tokens = {}
    for name in ("alice", "bob"):
        main(["keys", "add", name, "--file", str(keys)])
        tokens[name] = {"Authorization": f"Bearer {capsys.readouterr().out.strip()}"}
    main(["keys", "assign-vehicle", "alice", "acme", "mine", "--file", str(vehicles)])
    assert load(vehicles, keyed=True).allows("alice", "acme", "mine")
    assert not load(vehicles, keyed=True).allows("bob", "acme", "mine")
    assert load(None, keyed=False).allows("", "acme", "any")  # no keys: the one user's
    settings = FleetSettings(data_dir=str(tmp_path), api_keys_file=str(keys), mqtt=MqttSettings(
        broker.url, vehicles_file=str(vehicles)))
    with serve(workers=1, queue_size=4, fleet_settings=settings) as (url, _):
        fake = FakeVehicle(broker.url, "mine")
        try:
            fake.state()
            until(lambda: httpx.get(f"{url}/v1/vehicles/acme/mine",
                                    headers=tokens["alice"]).status_code == 200,
                  "alice's vehicle")
            assert httpx.get(f"{url}/v1/vehicles/acme/mine",
                             headers=tokens["bob"]).status_code == 404
            assert httpx.get(f"{url}/v1/vehicles", headers=tokens["bob"]).json() == {
                "vehicles": []}
            assert [v["serial_number"] for v in httpx.get(
                f"{url}/v1/vehicles", headers=tokens["alice"]).json()["vehicles"]] == ["mine"]
            for name, expected in (("bob", 404), ("alice", 202)):
                assert httpx.post(f"{url}/v1/vehicles/acme/mine/instant-actions",
                                  headers=tokens[name],
                                  json={"action_type": "stateRequest"}).status_code == expected
            sent = until(lambda: len(fake.actions()) == 2 and fake.actions(), "the actions")
            assert [a["actions"][0]["actionType"] for a in sent] == ["stateRequest"] * 2
            assert not fake.invalid  # the first: master control's own, to a new vehicle
        finally:
            fake.close()
