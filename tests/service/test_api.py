"""The HTTP API in process (httpx's ASGI transport): ingest, queries, errors, feeds.

Every JSON answer is validated against the pydantic models that document /openapi.json
(busenergy.service.schemas), so the documented shapes cannot drift from what is sent.
The stream and the WebSocket need a real server: tests/service/test_live.py.
"""

from __future__ import annotations

import json
import math

import httpx
import pytest
from google.transit import gtfs_realtime_pb2
from pydantic import TypeAdapter

from busenergy.records import TelemetryBatch
from busenergy.service import FleetService, ServiceSettings
from busenergy.service.api import ApiSettings, create_app
from busenergy.service.schemas import HealthModel, IngestAck, TripModel, VehicleModel
from busenergy.wire import batch_to_json, encode_batch
from busenergy.wire._pb import gtfs_rt_ext_pb2, telemetry_pb2
from tests.service.conftest import FakeClock, batches_of

PROTOBUF = {"content-type": "application/x-protobuf"}


@pytest.fixture
def clock() -> FakeClock:
    return FakeClock()


@pytest.fixture
def service(routes, memory_store, clock) -> FleetService:
    return FleetService(routes, memory_store, settings=ServiceSettings(), clock=clock)


@pytest.fixture
async def client(service):
    app = create_app(service, ApiSettings(max_body_bytes=64 * 1024))
    transport = httpx.ASGITransport(app=app)
    async with httpx.AsyncClient(transport=transport, base_url="http://test") as c:
        yield c


@pytest.fixture(scope="module")
def batches(live_day) -> list[TelemetryBatch]:
    return batches_of(live_day)


async def post_pb(client: httpx.AsyncClient, batch: TelemetryBatch) -> httpx.Response:
    return await client.post("/api/telemetry", content=encode_batch(batch), headers=PROTOBUF)


async def test_protobuf_and_json_batches_are_ingested_in_order(client, service, batches):
    r = await post_pb(client, batches[0])
    assert r.status_code == 202
    ack = IngestAck.model_validate(r.json())
    assert (ack.outcome, ack.vehicle_id, ack.seq) == ("accepted", "bus1", 0)
    assert ack.samples == len(batches[0].samples)
    r = await client.post("/api/telemetry", json=batch_to_json(batches[1]))
    assert r.status_code == 202 and r.json()["outcome"] == "accepted"
    # the same batch again (a retry after a lost answer): a duplicate, not processed twice
    r = await client.post("/api/telemetry", json=batch_to_json(batches[1]))
    assert r.json()["outcome"] == "duplicate"
    # out of order: 3 is held until 2 arrives
    assert (await post_pb(client, batches[3])).json()["outcome"] == "buffered"
    assert (await post_pb(client, batches[2])).json()["outcome"] == "accepted"
    n = sum(len(b.samples) for b in batches[:4])
    health = HealthModel.model_validate((await client.get("/healthz")).json())
    assert health.samples_processed == n
    assert health.batches == {"accepted": 3, "buffered": 1, "duplicate": 1, "late": 0}


async def test_bad_bodies_get_4xx_with_a_message_are_counted_and_the_service_goes_on(
    client, service, batches
):
    bad_version = telemetry_pb2.TelemetryBatch(version=7, vehicle_id="bus1", boot_id="b")
    cases = [
        (b"\xff\xff\xff\xff garbage", PROTOBUF, 400, "malformed telemetry message"),
        (bad_version.SerializeToString(), PROTOBUF, 400, "wire version 7"),
        (b"{not json", {"content-type": "application/json"}, 400, "not JSON"),
        (b"[1, 2]", {"content-type": "application/json"}, 400, "is an object"),
        (b'{"vehicle_id": "bus1"}', {"content-type": "application/json"}, 400, "boot_id"),
        (b"a,b\n1,2\n", {"content-type": "text/csv"}, 415, "application/x-protobuf"),
        (b"x" * (64 * 1024 + 1), PROTOBUF, 413, "exceeds the limit of 65536 bytes"),
    ]
    for body, headers, status, match in cases:
        r = await client.post("/api/telemetry", content=body, headers=headers)
        assert r.status_code == status, (match, r.text)
        got = r.json()
        assert match in got["detail"], got
        assert got["outcome"] == "rejected" and got["error"] == got["detail"]
    assert service.health()["bad_messages"] == len(cases)
    assert service.metrics.value("busenergy_bad_messages_total", transport="http") == len(cases)
    r = await post_pb(client, batches[0])
    assert r.status_code == 202 and r.json()["outcome"] == "accepted"


@pytest.mark.parametrize("vehicle_id", ["bus.1", "bus 1", "bus/1", "bus*", "bus>", "b\x00"])
async def test_a_vehicle_id_that_names_no_subject_is_refused(client, service, batches, vehicle_id):
    """Bad-input sweep: vehicle ids with NUL or NATS/MQTT subject characters were taken over
    HTTP, though the bus's predictions go out on busenergy.predictions.<vehicle_id>."""
    import dataclasses

    def of(vid: str) -> TelemetryBatch:
        samples = tuple(s._replace(vehicle_id=vid) for s in batches[0].samples)
        return dataclasses.replace(batches[0], vehicle_id=vid, samples=samples)

    batch = of(vehicle_id)
    for r in (
        await post_pb(client, batch),
        await client.post("/api/telemetry", json=batch_to_json(batch)),
    ):
        assert r.status_code == 400, r.text
        assert "cannot be a NATS subject token or MQTT topic level" in r.json()["detail"]
    assert service.health()["samples_processed"] == 0
    assert (await post_pb(client, of("Bus-1_a"))).json()["outcome"] == "accepted"


async def test_a_long_vehicle_id_is_refused_without_echoing_it_all(client, batches):
    """Bad-input sweep: an error echoed a 60 kB vehicle id whole."""
    import dataclasses

    vid = "b" * 50_000
    samples = tuple(s._replace(vehicle_id=vid) for s in batches[0].samples[:2])
    batch = dataclasses.replace(batches[0], vehicle_id=vid, samples=samples)
    r = await client.post("/api/telemetry", json=batch_to_json(batch))
    assert r.status_code == 400
    detail = r.json()["detail"]
    assert "has 50000 characters; at most 128" in detail and len(detail) < 200, detail
    ok = "b" * 128
    samples = tuple(s._replace(vehicle_id=ok) for s in batches[0].samples)
    batch = dataclasses.replace(batches[0], vehicle_id=ok, samples=samples)
    assert (await post_pb(client, batch)).json()["outcome"] == "accepted"


async def test_a_chunked_body_over_the_limit_is_refused_without_reading_it_all(client):
    sent = 0

    async def body():
        nonlocal sent
        for _ in range(1000):  # would be 16 MB
            sent += 16 * 1024
            yield b"\x00" * (16 * 1024)

    r = await client.post("/api/telemetry", content=body(), headers=PROTOBUF)
    assert r.status_code == 413
    assert "exceeds the limit" in r.json()["detail"]
    assert sent < 1024 * 1024  # stopped reading near the 64 KiB limit


async def test_vehicles_and_trips_with_filters(client, service, batches):
    assert (await client.get("/api/vehicles")).json() == []
    for b in batches:
        service.submit(b)
    vehicles = TypeAdapter(list[VehicleModel]).validate_python(
        (await client.get("/api/vehicles")).json()
    )
    assert [v.vehicle_id for v in vehicles] == ["bus1"]
    one = (await client.get("/api/vehicles/bus1")).json()
    VehicleModel.model_validate(one)
    assert one["state"] in ("idle", "on_trip") and one["stale"] is False
    assert one["sample_time"] == pytest.approx(batches[-1].samples[-1].time)
    raw = (await client.get("/api/vehicles/bus1")).text
    assert "NaN" not in raw  # strict JSON: NaN is null
    assert (await client.get("/api/vehicles", params={"route_id": "nope"})).json() == []

    trips = TypeAdapter(list[TripModel]).validate_python((await client.get("/api/trips")).json())
    assert [(t.route_id, t.status) for t in trips] == [("T-A", "complete"), ("T-B", "complete")]
    assert all(t.measured_kwh and t.measured_kwh > 0 for t in trips)
    by_route = (await client.get("/api/trips", params={"route_id": "T-B"})).json()
    assert [t["route_id"] for t in by_route] == ["T-B"]
    assert (await client.get("/api/trips", params={"vehicle_id": "bus9"})).json() == []
    assert (await client.get("/api/trips", params={"status": "abandoned"})).json() == []
    assert len((await client.get("/api/trips", params={"limit": 1})).json()) == 1


async def test_unknown_vehicle_is_404_and_a_bad_status_is_422_with_a_message(client, service):
    r = await client.get("/api/vehicles/ghost")
    assert r.status_code == 404
    assert "unknown vehicle 'ghost'" in r.json()["detail"]
    r = await client.get("/api/trips", params={"status": "finished"})
    assert r.status_code == 422
    assert "status" in r.json()["detail"] and "complete" in r.json()["detail"]


async def test_metrics_are_prometheus_text_with_the_service_counters(client, batches, service):
    await post_pb(client, batches[0])
    await post_pb(client, batches[0])
    service.tick()
    r = await client.get("/metrics")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/plain")
    text = r.text
    for name in (
        "busenergy_samples_received_total",
        "busenergy_samples_processed_total",
        'busenergy_batches_total{outcome="duplicate"} 1.0',
        "busenergy_bad_messages_total",
        "busenergy_ingest_lag_seconds_bucket",
        'busenergy_vehicle_last_seen_age_seconds{vehicle_id="bus1"}',
        'busenergy_vehicles{state="idle"}',
        "busenergy_stream_clients",
    ):
        assert name in text, name


async def test_openapi_documents_the_endpoints_and_their_shapes(client):
    doc = (await client.get("/openapi.json")).json()
    paths = doc["paths"]
    for path in (
        "/healthz",
        "/api/vehicles",
        "/api/vehicles/{vehicle_id}",
        "/api/trips",
        "/api/stream",
        "/metrics",
        "/gtfs-rt/vehicle-positions",
        "/api/telemetry",
    ):
        assert path in paths, path
    schemas = doc["components"]["schemas"]
    assert {"VehicleModel", "TripModel", "HealthModel", "IngestAck"} <= set(schemas)
    assert "projected_kwh" in schemas["VehicleModel"]["properties"]
    assert schemas["TripModel"]["properties"]["status"]["enum"] == ["complete", "abandoned"]
    body = paths["/api/telemetry"]["post"]["requestBody"]["content"]
    assert {"application/x-protobuf", "application/json"} <= set(body)


async def test_gtfs_rt_feed_parses_and_carries_the_energy_extension(client, service, batches):
    # up to the middle of the first trip, so the bus is on a trip with a projection
    for b in batches[: len(batches) // 4]:
        service.submit(b)
    status = service.vehicle("bus1")
    assert status is not None and status.state == "on_trip"
    r = await client.get("/gtfs-rt/vehicle-positions")
    assert r.status_code == 200 and r.headers["content-type"] == "application/x-protobuf"
    feed = gtfs_realtime_pb2.FeedMessage()
    feed.ParseFromString(r.content)
    assert feed.header.gtfs_realtime_version == "2.0"
    [entity] = feed.entity
    vp = entity.vehicle
    last = batches[len(batches) // 4 - 1].samples[-1]
    assert vp.vehicle.id == "bus1" and vp.trip.route_id == "T-A"
    assert vp.position.latitude == pytest.approx(last.lat, abs=1e-5)
    assert vp.timestamp == int(last.time)
    ext = vp.Extensions[gtfs_rt_ext_pb2.bus_energy]
    assert ext.state_of_charge_pct == pytest.approx(80.0)
    assert ext.projected_kwh == pytest.approx(status.prediction.projected_kwh)
    assert ext.trip == status.trip
    debug = (await client.get("/gtfs-rt/vehicle-positions", params={"format": "json"})).json()
    assert debug["entity"][0]["vehicle"]["vehicle"]["id"] == "bus1"
    assert "[busenergy.v1.bus_energy]" in json.dumps(debug)


async def test_the_display_is_served_at_the_root(client):
    r = await client.get("/")
    assert r.status_code == 200 and "<html" in r.text.lower()
    assert (await client.get("/static/js/app.js")).status_code == 200


async def test_ingest_after_stop_is_503_unavailable(client, service, batches):
    service.stop()
    r = await post_pb(client, batches[0])
    assert r.status_code == 503
    assert r.json()["outcome"] == "unavailable"
    assert (await client.get("/healthz")).json()["status"] == "stopping"


def test_api_settings_are_validated():
    with pytest.raises(ValueError, match="max_body_bytes"):
        ApiSettings(max_body_bytes=10)
    with pytest.raises(ValueError, match="keepalive_s"):
        ApiSettings(keepalive_s=0.0)
    assert math.isfinite(ApiSettings().keepalive_s)


def test_a_refusal_reason_quoting_a_long_input_is_cut():
    from busenergy.service.api import MAX_REASON_CHARS, BadMessage

    reason = BadMessage(400, "field holds " + "x" * 5000).reason
    assert reason.startswith("field holds xxx") and reason.endswith("... (4512 more characters)")
    assert len(reason) == MAX_REASON_CHARS + len("... (4512 more characters)")
    assert BadMessage(400, "short").reason == "short"
    at_limit = "y" * MAX_REASON_CHARS
    assert BadMessage(400, at_limit).reason == at_limit
    assert BadMessage(400, at_limit + "z").reason == at_limit + "... (1 more characters)"
