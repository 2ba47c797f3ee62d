"""The MQTT tests' broker is a real Mosquitto: a message published is received, and a stopped
and restarted broker serves again on the same URL (the fault tests rely on both)."""

from __future__ import annotations

import queue

import paho.mqtt.client as mqtt


def _client(broker, name: str) -> mqtt.Client:
    client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=name)
    client.connect("127.0.0.1", broker.port)
    client.loop_start()
    return client


def _round_trip(broker) -> bytes:
    got: queue.Queue = queue.Queue()
    subscriber = _client(broker, "subscriber")
    subscriber.on_message = lambda _c, _u, message: got.put(message.payload)
    subscriber.subscribe("uagv/v2/acme/1/state", qos=1)
    publisher = _client(broker, "publisher")
    try:
        for _ in range(50):  # until the subscription is in place
            publisher.publish("uagv/v2/acme/1/state", b"{}", qos=1).wait_for_publish(2)
            try:
                return got.get(timeout=0.1)
            except queue.Empty:
                continue
        raise AssertionError("nothing arrived")
    finally:
        for client in (subscriber, publisher):
            client.loop_stop()
            client.disconnect()


def test_a_published_message_arrives_and_a_restarted_broker_serves_again(broker):
    assert _round_trip(broker) == b"{}"
    broker.stop()
    broker.start()
    assert _round_trip(broker) == b"{}"
