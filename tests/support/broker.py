"""A real Mosquitto 2 broker on a free loopback port, for the VDA 5050 tests over MQTT.

The binary is MECAPLAN_MOSQUITTO (as .ci/mosquitto exports it) or `mosquitto` on the PATH.
Without one the tests skip, saying so, except where MECAPLAN_REQUIRE_MQTT is set (.ci/run sets
it), where they fail: CI must run them. Each broker has an explicit listener config of its own
and no persistence, and can be stopped and started again on the same port (the broker-restart
fault tests).
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from tests.support.server import free_port


def broker_binary() -> str:
    """The Mosquitto binary, or skip (locally) / fail (in CI) saying why there is none."""
    binary = os.environ.get("MECAPLAN_MOSQUITTO") or shutil.which("mosquitto") \
        or shutil.which("mosquitto", path="/usr/sbin")
    if binary:
        return binary
    why = "no Mosquitto broker here (bash .ci/mosquitto installs Debian's mosquitto)"
    if os.environ.get("MECAPLAN_REQUIRE_MQTT"):
        pytest.fail(why)
    pytest.skip(why)


@dataclass
class Broker:
    """One broker process; `url` is what `--mqtt` takes."""

    binary: str
    port: int = field(default_factory=free_port)
    directory: Path = field(default_factory=lambda: Path(tempfile.mkdtemp(prefix="mqtt-")))
    process: subprocess.Popen | None = None

    @property
    def url(self) -> str:
        return f"mqtt://127.0.0.1:{self.port}"

    def start(self) -> Broker:
        config = self.directory / "mosquitto.conf"
        config.write_text(
            f"listener {self.port} 127.0.0.1\n"
            "allow_anonymous true\n"
            "persistence false\n"
            f"log_dest file {self.directory / 'mosquitto.log'}\n"
            "log_type error\nlog_type warning\nlog_type notice\n")
        self.process = subprocess.Popen([self.binary, "-c", str(config)],
                                        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(f"mosquitto exited: {self.process.stderr.read().decode()}")
            try:
                socket.create_connection(("127.0.0.1", self.port), timeout=0.2).close()
                return self
            except OSError:
                time.sleep(0.05)
        raise RuntimeError("mosquitto did not start listening")

    def stop(self) -> None:
        """Kill the broker (a crash, not a shutdown): every client sees the link drop."""
        if self.process is not None and self.process.poll() is None:
            self.process.kill()
            self.process.wait(timeout=10)
        self.process = None

    def close(self) -> None:
        self.stop()
        shutil.rmtree(self.directory, ignore_errors=True)

