"""The compose files (docker/) checked without Docker (the machines that run the tests have
none): each parses as YAML, everything a service names (a service it depends on, a secret, a
named volume, a file it mounts or builds from) is declared or committed, or, for the secrets
the operator makes, the file's own comments say how; the `mecaplan` commands use options the
CLI has; and the broker's config, its ACL and the clients' logins agree. What only Docker can
tell (images pulled, containers started) is left to `docker compose config` and `up`."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
DOCKER = ROOT / "docker"
MECAPLAN = str(Path(sys.executable).parent / "mecaplan")
FILES = ("compose.yaml", "study-compose.yaml")


def load(name: str) -> dict:
    return yaml.safe_load((DOCKER / name).read_text())  # merge keys (<<) resolved


def _listed(value) -> list[str]:
    return list(value) if isinstance(value, dict | list) else []


@pytest.mark.parametrize("name", FILES)
def test_everything_a_service_names_is_declared_or_committed(name):
    text = (DOCKER / name).read_text()
    compose = load(name)
    services = compose["services"]
    declared = {kind: set(compose.get(kind) or {}) for kind in ("secrets", "volumes")}

    def present(relative: str) -> bool:
        """Committed, or an operator's secret whose making the file's comments show."""
        path = (DOCKER / relative).resolve()
        return path.exists() or str(path.relative_to(ROOT)) in text

    for service, body in services.items():
        profiles = set(body.get("profiles", []))
        for needed in _listed(body.get("depends_on")):
            assert needed in services, (service, needed)
            theirs = set(services[needed].get("profiles", []))
            assert not theirs or theirs & profiles, (service, "starts without", needed)
        for secret in body.get("secrets", []):
            assert secret in declared["secrets"], (service, secret)
        for volume in body.get("volumes", []):
            source = volume.split(":", 1)[0]
            if source.startswith("."):
                assert present(source), (service, source)
            else:
                assert source in declared["volumes"], (service, source)
        build = body.get("build")
        if build:
            assert (DOCKER / build["context"] / build["dockerfile"]).is_file(), service
    for secret, spec in (compose.get("secrets") or {}).items():
        assert present(spec["file"]), secret


def _commands() -> list[tuple[str, list[str]]]:
    return [(service, body["command"]) for name in FILES
            for service, body in load(name)["services"].items()
            if body.get("command", [None])[0] == "mecaplan"]


def test_the_mecaplan_commands_use_options_the_cli_has():
    commands = _commands()
    assert {command[1] for _, command in commands} == {"serve", "vehicle"}
    for sub in {command[1] for _, command in commands}:
        shown = subprocess.run([MECAPLAN, sub, "--help"], capture_output=True, text=True,
                               timeout=120, check=True).stdout
        options = set(re.findall(r"--[a-z0-9-]+", shown))
        for service, command in commands:
            if command[1] == sub:
                used = {a for a in command if a.startswith("--")}
                assert used <= options, (service, sorted(used - options))


def _option(command: list[str], name: str) -> str:
    return command[command.index(name) + 1]


def test_the_broker_config_its_acl_and_the_logins_agree():
    compose = load("compose.yaml")["services"]
    config = (DOCKER / "mosquitto" / "mosquitto.conf").read_text()
    settings = dict(line.split(None, 1) for line in config.splitlines()
                    if line.strip() and not line.startswith("#"))
    mounted = [v.split(":")[1] for v in compose["mosquitto"]["volumes"]]
    for key in ("password_file", "acl_file", "persistence_location"):
        assert any(settings[key].rstrip("/") == m.rstrip("/") for m in mounted), key
    assert settings["allow_anonymous"] == "false"
    port = settings["listener"].split()[0]
    acl = (DOCKER / "mosquitto" / "acl").read_text()
    blocks = {}
    for line in acl.splitlines():
        if line.startswith("user "):
            user = line.split()[1]
            blocks[user] = []
        elif line.startswith("topic "):
            blocks[user].append(line.split()[1:])
    for service in ("master", "vehicle"):
        command = compose[service]["command"]
        url = _option(command, "--mqtt")
        login, host = re.fullmatch(r"mqtts?://([^@]+)@([^:/]+):(\d+)", url).groups()[:2]
        assert host == "mosquitto" and url.endswith(f":{port}")
        assert login in blocks, (service, login)
        secret = _option(command, "--mqtt-password-file").rsplit("/", 1)[1]
        assert secret in compose[service]["secrets"]
    vehicle = compose["vehicle"]["command"]
    own = (f"uagv/v2/{_option(vehicle, '--manufacturer')}/"
           f"{_option(vehicle, '--serial-number')}/")
    login = re.match(r"mqtts?://([^@]+)@", _option(vehicle, "--mqtt")).group(1)
    assert blocks[login] and all(topic.startswith(own) for _, topic in blocks[login])
    assert {access for access, _ in blocks[login]} == {"read", "write"}
