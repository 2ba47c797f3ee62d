"""Shared fixtures: the session's running service, the app in process per module, a broker per
MQTT test."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from planners.paths import global_path
from service.app import create_app
from service.fleet.settings import FleetSettings
from tests.support.broker import Broker, broker_binary
from tests.support.server import serve


@pytest.fixture(scope="session")
def service():
    with serve(workers=2, queue_size=16) as running:
        yield running


@pytest.fixture(scope="session")
def url(service):
    return service[0]


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    """The app in process (httpx against ASGI, two workers), a store of the module's own."""
    app = create_app(workers=2, queue_size=8, fleet_settings=FleetSettings(
        data_dir=str(tmp_path_factory.mktemp("data"))))
    with TestClient(app) as http:
        yield http


@pytest.fixture
def broker():
    """A fresh Mosquitto for one test (tests/support/broker.py)."""
    running = Broker(broker_binary()).start()
    yield running
    running.close()


@pytest.fixture
def no_sampling(monkeypatch):
    """The sampling planners' names, as auto calls OMPL (planners/paths/global_path.py): a
    refusal proven without sampling leaves it empty."""
    calls = []
    real = global_path.ompl_path

    def recorded(*args, **kwargs):
        calls.append(args[3])
        return real(*args, **kwargs)

    monkeypatch.setattr(global_path, "ompl_path", recorded)
    return calls
