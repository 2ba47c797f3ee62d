"""The session's running service, for the HTTP tests that share one."""

from __future__ import annotations

import pytest

from tests.support.server import serve


@pytest.fixture(scope="session")
def service():
    with serve(workers=2, queue_size=16) as running:
        yield running


@pytest.fixture(scope="session")
def url(service):
    return service[0]
