"""The shared VDA 5050 MQTT parts: topics, headers that validate, the broker address."""

from __future__ import annotations

import pytest

from service.formats import vda5050_mqtt as vm
from service.formats import vda5050_schema


def test_topics_follow_the_standard_layout_and_round_trip():
    path = vm.topic("uagv", "acme", "S1", "state")
    assert path == "uagv/v2/acme/S1/state"
    assert vm.parse_topic("uagv", path) == vm.Address("acme", "S1", "state")
    assert vm.parse_topic("uagv", "other/v2/acme/S1/state") is None
    assert vm.parse_topic("uagv", "uagv/v1/acme/S1/state") is None
    assert dict(vm.vehicle_topics("uagv"))["uagv/v2/+/+/connection"] == 1
    assert not vm.valid_level("a/b") and not vm.valid_level("a+") and not vm.valid_level("#")
    assert not vm.valid_level("a b") and not vm.valid_level("a\tb")  # as the API's names
    assert vm.valid_level("acme-1")


def test_header_ids_count_per_topic_and_the_message_validates():
    headers = vm.Headers("acme", "S1")
    first = headers.stamp("connection", {"connectionState": "ONLINE"})
    second = headers.stamp("connection", {"connectionState": "OFFLINE"})
    other = headers.stamp("state", {})
    assert (first["headerId"], second["headerId"], other["headerId"]) == (0, 1, 0)
    vda5050_schema.check(first, "connection", "INVALID", "connection")
    stale = headers.stamp("factsheet", {"headerId": 7, "manufacturer": "other", "x": 1})
    assert (stale["headerId"], stale["manufacturer"], stale["x"]) == (0, "acme", 1)


def test_the_broker_address_keeps_the_password_out_of_the_url(tmp_path):
    secret = tmp_path / "password"
    secret.write_text("s3cret\n")
    broker = vm.Broker.from_url("mqtts://fleet@broker.example:8884", secret)
    assert (broker.host, broker.port, broker.tls, broker.username, broker.password) == (
        "broker.example", 8884, True, "fleet", "s3cret")
    assert vm.Broker.from_url("mqtt://127.0.0.1").port == 1883
    for bad in ("http://host", "mqtt://", "mqtt://u:pw@host"):
        with pytest.raises(ValueError):
            vm.Broker.from_url(bad)
