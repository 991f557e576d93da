"""The uplinks' contract: acks, errors that say what to do, the HTTP answers (httpx's
MockTransport, no network), and the broker uplinks against nothing listening."""

from __future__ import annotations

import json

import httpx
import pytest

from busenergy.errors import InputError
from busenergy.uplink import Ack, UplinkError, open_uplink
from busenergy.uplink.http import HttpUplink
from busenergy.uplink.mqtt import MqttUplink
from busenergy.uplink.nats import NatsUplink
from busenergy.uplink.protocol import check_prefix, check_vehicle_id, mqtt_topic, nats_subject
from tests.uplink.brokers import free_port


def test_ack_json_round_trip():
    ack = Ack("accepted", "bus7", "4f0c", 12)
    assert json.loads(ack.to_json()) == {
        "vehicle_id": "bus7",
        "boot_id": "4f0c",
        "seq": 12,
        "outcome": "accepted",
    }
    assert Ack.from_json(ack.to_json()) == ack
    rejected = Ack("rejected", error="malformed")
    assert Ack.from_json(rejected.to_json()) == rejected
    assert ack.delivered and not rejected.delivered


@pytest.mark.parametrize("data", [b"", b"nope", b"[1, 2]", b'{"seq": 1}'])
def test_ack_from_json_refuses_what_is_no_ack(data):
    with pytest.raises(UplinkError, match="answer") as info:
        Ack.from_json(data)
    assert not info.value.transient


def test_raise_for_outcome():
    Ack("duplicate").raise_for_outcome("x")
    Ack("late").raise_for_outcome("x")  # the service has it; sending again changes nothing
    with pytest.raises(UplinkError, match="rejected the message: bad") as info:
        Ack("rejected", error="bad").raise_for_outcome("x")
    assert not info.value.transient
    with pytest.raises(UplinkError, match="stopping") as info:
        Ack("unavailable", error="the service is stopping").raise_for_outcome("x")
    assert info.value.transient


def test_names():
    assert nats_subject("telemetry", "bus7") == "busenergy.telemetry.bus7"
    assert nats_subject("predictions", "bus7") == "busenergy.predictions.bus7"
    assert mqtt_topic("telemetry", "bus7") == "busenergy/telemetry/bus7"
    assert mqtt_topic("trips", "bus7") == "busenergy/trips/bus7"
    with pytest.raises(ValueError, match="known kinds: telemetry, predictions, trips"):
        nats_subject("gps", "bus7")
    check_vehicle_id("bus-7_a")
    with pytest.raises(UplinkError, match="contains '.'"):
        check_vehicle_id("bus.7")


@pytest.mark.parametrize("url", ["ftp://x", "localhost:8080", "nats://", "ws://h:1"])
def test_open_uplink_names_the_schemes(url):
    with pytest.raises(UplinkError, match="http://HOST:PORT, or the broker's nats://") as info:
        open_uplink(url)
    assert not info.value.transient


def test_open_uplink_picks_by_scheme():
    assert isinstance(open_uplink("http://127.0.0.1:8080"), HttpUplink)
    assert isinstance(open_uplink("nats://127.0.0.1:4222"), NatsUplink)
    assert isinstance(open_uplink("mqtt://127.0.0.1:1883"), MqttUplink)


def mock(handler) -> HttpUplink:
    return HttpUplink("http://service:8080", transport=httpx.MockTransport(handler))


async def test_http_posts_protobuf_and_returns_the_ack():
    seen = []

    def handler(request: httpx.Request) -> httpx.Response:
        seen.append(request)
        body = {
            "vehicle_id": "bus7",
            "boot_id": "b",
            "seq": 3,
            "outcome": "buffered",
            "samples": 10,
        }
        return httpx.Response(202, json=body)

    up = mock(handler)
    ack = await up.deliver("telemetry", "bus7", b"\x08\x01")
    await up.send("telemetry", "bus7", b"\x08\x01")
    await up.close()
    assert ack == Ack("buffered", "bus7", "b", 3)
    assert seen[0].url.path == "/api/telemetry"
    assert seen[0].headers["content-type"] == "application/x-protobuf"
    assert seen[0].content == b"\x08\x01"
    with pytest.raises(UplinkError, match="closed"):
        await up.send("telemetry", "bus7", b"")


@pytest.mark.parametrize(
    ("status", "transient", "match"),
    [
        (400, False, r"rejected the telemetry of bus7 \(400\): invalid telemetry batch: x"),
        (413, False, r"\(413\)"),
        (404, False, "is this a busenergy serve URL"),
        (503, True, "answered 503: the service is stopping"),
        (500, True, "answered 500"),
        (429, True, "answered 429"),
    ],
)
async def test_http_errors(status, transient, match):
    detail = {400: "invalid telemetry batch: x", 503: "the service is stopping"}.get(status, "")

    def handler(request: httpx.Request) -> httpx.Response:
        return httpx.Response(status, json={"detail": detail or "nope", "outcome": "rejected"})

    up = mock(handler)
    with pytest.raises(UplinkError, match=match) as info:
        await up.deliver("telemetry", "bus7", b"")
    assert info.value.transient is transient
    await up.close()


async def test_http_connection_errors_are_transient_and_name_the_url():
    def handler(request: httpx.Request) -> httpx.Response:
        raise httpx.ConnectError("connection refused")

    up = mock(handler)
    with pytest.raises(UplinkError, match=r"cannot reach http://service:8080 .*busenergy serve"):
        await up.deliver("telemetry", "bus7", b"")
    await up.close()


async def test_http_takes_telemetry_only():
    up = mock(lambda r: httpx.Response(202, json={"outcome": "accepted"}))
    with pytest.raises(UplinkError, match="telemetry only .* nats:// or mqtt://") as info:
        await up.send("predictions", "bus7", b"")
    assert not info.value.transient
    await up.close()


async def test_http_2xx_without_an_outcome_is_not_a_service():
    up = mock(lambda r: httpx.Response(200, text="<html>hello</html>"))
    with pytest.raises(UplinkError, match="without an outcome"):
        await up.deliver("telemetry", "bus7", b"")
    await up.close()


async def test_nats_nothing_listening():
    up = NatsUplink(f"nats://127.0.0.1:{free_port()}", connect_timeout_s=0.5)
    with pytest.raises(UplinkError, match=r"cannot connect to NATS at nats://127\.0\.0\.1") as info:
        await up.send("telemetry", "bus7", b"")
    assert info.value.transient
    await up.close()


async def test_mqtt_nothing_listening():
    up = MqttUplink(f"mqtt://127.0.0.1:{free_port()}", connect_timeout_s=0.5)
    with pytest.raises(UplinkError, match=r"cannot connect to the MQTT broker at mqtt://") as info:
        await up.send("telemetry", "bus7", b"")
    assert info.value.transient
    await up.close()


async def test_nats_no_service_and_predictions(tmp_path):
    """On a private server (no service can answer there): telemetry finds no responder,
    predictions are taken by the server."""
    from tests.uplink.brokers import private_broker

    with private_broker("nats", tmp_path / "nats") as broker:
        up = NatsUplink(broker.url, ack_timeout_s=1.0)
        with pytest.raises(UplinkError, match="no service takes telemetry on") as info:
            await up.send("telemetry", "bus7", b"")
        assert info.value.transient
        assert await up.deliver("predictions", "bus7", b"x") == Ack("accepted", "bus7")
        await up.close()


async def test_mqtt_no_service_times_out_and_predictions(tmp_path):
    from tests.uplink.brokers import private_broker

    with private_broker("mqtt", tmp_path / "mqtt") as broker:
        up = MqttUplink(broker.url, ack_timeout_s=0.5)
        with pytest.raises(UplinkError, match=r"no acknowledgement .* within 0\.5 s") as info:
            await up.send("telemetry", "bus7", b"")
        assert info.value.transient
        assert await up.deliver("trips", "bus7", b"x") == Ack("accepted", "bus7")
        await up.close()


def test_subject_prefix_names_and_checks():
    assert nats_subject("telemetry", "bus7", "depot2") == "depot2.telemetry.bus7"
    assert mqtt_topic("trips", "bus7", "depot2") == "depot2/trips/bus7"
    assert check_prefix("run_1-a") == "run_1-a"
    for bad in ("", "a.b", "a/b", "a b", "*", ">", "+", "#"):
        with pytest.raises(InputError, match="subject prefix"):
            check_prefix(bad)
    assert NatsUplink("nats://h:1", prefix="p1").prefix == "p1"
    assert MqttUplink("mqtt://h:1", prefix="p1").response_topic.startswith("p1/ack/")
    with pytest.raises(InputError):
        open_uplink("nats://h:1", prefix="a.b")


@pytest.mark.parametrize("kind", ["nats", "mqtt"])
async def test_services_under_other_prefixes_do_not_answer(kind, tmp_path, routes, history_day):
    """Two services on one broker, each under its own prefix: a sender reaches only its own
    (the other one never sees the batch), so concurrent runs cannot answer each other."""
    from tests.uplink import cases
    from tests.uplink.brokers import private_broker, unique_vehicle

    with private_broker(kind, tmp_path / kind) as broker:
        services = {p: cases.new_service(routes, history_day) for p in ("pa", "pb")}
        transports = {}
        for p, svc in services.items():
            t = cases.transport_for(kind, broker.url, prefix=p)
            await t.start(svc)
            transports[p] = t
        vid = unique_vehicle()
        batch = cases.batches_of(cases.day_of(vid, n_trips=1))[0]
        try:
            up = open_uplink(broker.url, ack_timeout_s=2.0, prefix="pa")
            ack = await up.deliver("telemetry", vid, cases.encode_batch(batch))
            await up.close()
        finally:
            for t in transports.values():
                await t.stop()
        assert ack.outcome == "accepted"
        assert transports["pa"].stats.messages == 1
        assert transports["pb"].stats.messages == 0
        assert [v.vehicle_id for v in services["pa"].vehicles()] == [vid]
        assert services["pb"].vehicles() == []
