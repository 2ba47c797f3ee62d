"""The session's running service, for the HTTP tests that share one; a broker per MQTT test."""

from __future__ import annotations

import pytest

from tests.support.broker import Broker, broker_binary
from tests.support.server import serve


@pytest.fixture(scope="session")
def service():
    with serve(workers=2, queue_size=16) as running:
        yield running


@pytest.fixture(scope="session")
def url(service):
    return service[0]


@pytest.fixture
def broker():
    """A fresh Mosquitto for one test (tests/support/broker.py)."""
    running = Broker(broker_binary()).start()
    yield running
    running.close()
