"""The compose broker's configuration (docker/mosquitto/) on Debian's Mosquitto 2: passwords
required, and each vehicle limited by its ACL to its own topics; master control to its own."""

from __future__ import annotations

import json
import os
import pwd
import shutil
import socket
import subprocess
import time
from pathlib import Path

import pytest

from service.formats.vda5050_mqtt import Broker
from tests.support.broker import Broker as MosquittoBroker
from tests.support.broker import broker_binary
from tests.test_master_control import until

ROOT = Path(__file__).resolve().parent.parent
PASSWORDS = {"mecaplan": "master-secret", "acme-1": "vehicle-secret"}


class ConfiguredBroker(MosquittoBroker):
    """docker/mosquitto/mosquitto.conf with this test's port, files and no persistence."""

    def start(self) -> ConfiguredBroker:
        conf = (ROOT / "docker/mosquitto/mosquitto.conf").read_text()
        # the ACL copied beside the passwords: the broker, run as root, drops to its own user,
        # who may not enter the checkout (a clone in a private temporary directory)
        shutil.copyfile(ROOT / "docker/mosquitto/acl", self.directory / "acl")
        conf = (conf.replace("listener 1883 0.0.0.0", f"listener {self.port} 127.0.0.1")
                .replace("/mosquitto/config/passwords", str(self.directory / "passwords"))
                .replace("/mosquitto/config/acl", str(self.directory / "acl"))
                .replace("persistence true", "persistence false")
                .replace("persistence_location /mosquitto/data/\n", "")
                .replace("log_dest stdout", f"log_dest file {self.directory / 'log'}"))
        (self.directory / "mosquitto.conf").write_text(conf)
        return self._run()

    def _run(self) -> ConfiguredBroker:
        process = subprocess.Popen([self.binary, "-c", str(self.directory / "mosquitto.conf")],
                                   stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        self.process = process
        until(lambda: _listening(self.port) or process.poll() is not None, "mosquitto")
        assert process.poll() is None, process.stderr.read().decode()
        return self


def _listening(port: int) -> bool:
    try:
        socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
        return True
    except OSError:
        return False


@pytest.fixture
def configured(tmp_path):
    binary = broker_binary()
    tool = shutil.which("mosquitto_passwd") or shutil.which("mosquitto_passwd",
                                                             path="/usr/bin")
    if tool is None:
        pytest.skip("no mosquitto_passwd here (Debian's mosquitto package has it)")
    broker = ConfiguredBroker(binary)
    passwords = broker.directory / "passwords"
    for i, (user, password) in enumerate(PASSWORDS.items()):
        subprocess.run([tool, *(["-c"] if i == 0 else []), "-b", str(passwords), user,
                        password], check=True, capture_output=True)
    passwords.chmod(0o600)
    if os.geteuid() == 0:  # mosquitto started as root runs as its own user: let it read them
        account = pwd.getpwnam("mosquitto")
        for path in (broker.directory, passwords):
            os.chown(path, account.pw_uid, account.pw_gid)
    yield broker.start(), tmp_path
    broker.close()


def _client(broker, user: str, tmp_path: Path, received: list):
    secret = tmp_path / f"{user}.password"
    secret.write_text(PASSWORDS.get(user, "wrong"))
    client = Broker.from_url(f"mqtt://{user}@127.0.0.1:{broker.port}", secret).client(user)
    client.on_message = lambda _c, _u, m: received.append((m.topic, json.loads(m.payload)))
    connected = []
    client.on_connect = lambda _c, _u, _f, reason, _p: connected.append(reason.is_failure)
    client.connect("127.0.0.1", broker.port, 10)
    client.loop_start()
    until(lambda: connected, f"{user} to be answered")
    return client, connected[0]


def test_the_compose_broker_keeps_each_vehicle_to_its_own_topics(configured):
    broker, tmp_path = configured
    master_heard, vehicle_heard = [], []
    master, refused = _client(broker, "mecaplan", tmp_path, master_heard)
    assert not refused
    vehicle, refused = _client(broker, "acme-1", tmp_path, vehicle_heard)
    assert not refused
    stranger, refused = _client(broker, "intruder", tmp_path, [])
    assert refused  # no password of its own: not let in
    stranger.loop_stop()
    try:
        master.subscribe("uagv/v2/+/+/state", 0)
        vehicle.subscribe([("uagv/v2/acme/1/order", 0), ("uagv/v2/acme/2/order", 0)])
        time.sleep(0.3)  # the SUBACKs
        vehicle.publish("uagv/v2/acme/2/state", json.dumps({"as": "another"}), 1).wait_for_publish()
        vehicle.publish("uagv/v2/acme/1/state", json.dumps({"as": "itself"}), 1).wait_for_publish()
        master.publish("uagv/v2/acme/2/order", json.dumps({"to": "another"}), 1).wait_for_publish()
        master.publish("uagv/v2/acme/1/order", json.dumps({"to": "it"}), 1).wait_for_publish()
        until(lambda: master_heard and vehicle_heard, "the allowed messages")
        time.sleep(0.5)  # and nothing else arrives
        assert master_heard == [("uagv/v2/acme/1/state", {"as": "itself"})]
        assert vehicle_heard == [("uagv/v2/acme/1/order", {"to": "it"})]
    finally:
        for client in (master, vehicle):
            client.disconnect()
            client.loop_stop()
