"""The stream and the WebSocket ingest over a real HTTP server (uvicorn in the test's loop).

The service and its clock stay in the test's hands (telemetry is submitted directly or over
the WebSocket), the client reads the Server-Sent Events as a browser would.
"""

from __future__ import annotations

import asyncio
import json

import httpx
import pytest
from websockets.asyncio.client import connect

from busenergy.records import PREDICTION_COLUMNS, TRIPS_COLUMNS, TelemetryBatch
from busenergy.service import FleetService, ServiceSettings
from busenergy.service.api import ApiSettings, create_app
from busenergy.wire import batch_to_json, encode_batch
from tests.service.conftest import LENGTH_M, T0_S, FakeClock, batches_of, live_server
from tests.service.sse import Reader
from tests.synth import make_day


@pytest.fixture(scope="module")
def bus1(live_day) -> list[TelemetryBatch]:
    return batches_of(live_day)


@pytest.fixture(scope="module")
def bus2() -> list[TelemetryBatch]:
    day = make_day(vehicle_id="bus2", n_trips=1, t0=T0_S, length_m=LENGTH_M, seed=6, layover_s=30)
    return batches_of(day, boot_id="boot-2")


@pytest.fixture
def service(routes, memory_store) -> FleetService:
    return FleetService(routes, memory_store, settings=ServiceSettings(), clock=FakeClock())


def first_trip_half(batches: list[TelemetryBatch]) -> int:
    """Index of a batch in the middle of the first trip (30 s layover, ~2 min trip)."""
    return len(batches) // 4


@pytest.fixture
async def server(service):
    async with live_server(create_app(service, ApiSettings(keepalive_s=0.3))) as srv:
        yield srv


async def test_snapshot_then_live_events_filtered_by_vehicle(server, service, bus1, bus2):
    half = first_trip_half(bus1)
    for a, b in zip(bus1[:half], bus2[:half], strict=True):
        service.submit(a)
        service.submit(b)
    assert service.vehicle("bus1").state == "on_trip"
    latest = service.vehicle("bus1").prediction
    snapshot_id = str(service.hub.last_id)
    async with (
        httpx.AsyncClient(base_url=server.url, timeout=10) as client,
        client.stream("GET", "/api/stream", params={"vehicle_id": "bus1"}) as r,
    ):
        assert r.status_code == 200
        assert r.headers["content-type"].startswith("text/event-stream")
        reader = Reader(r)
        first = await reader.next()
        assert first.retry == 2000
        [snap] = await reader.events(1)
        assert (snap.event, snap.id) == ("prediction", snapshot_id)
        body = snap.json()
        assert list(body)[: len(PREDICTION_COLUMNS)] == list(PREDICTION_COLUMNS)
        assert body["time"] == latest.time and body["vehicle_id"] == "bus1"
        # live: both buses move on, only bus1's predictions come, ids increasing
        for a, b in zip(bus1[half : half + 3], bus2[half : half + 3], strict=True):
            service.submit(b)
            service.submit(a)
        live = await reader.events(5)
        assert {f.json()["vehicle_id"] for f in live} == {"bus1"}
        ids = [int(f.id) for f in live]
        assert ids == sorted(ids) and ids[0] > int(snapshot_id)
        assert live[0].json()["time"] == bus1[half].samples[0].time
        assert "NaN" not in "".join(f.data for f in live)


async def test_route_filter_thinning_and_trip_events(server, service, bus1):
    half = first_trip_half(bus1)
    async with (
        httpx.AsyncClient(base_url=server.url, timeout=10) as client,
        client.stream("GET", "/api/stream", params={"route_id": "T-A,T-B", "interval": "5"}) as r,
    ):
        reader = Reader(r)
        await reader.next()  # retry:
        for b in bus1[:half]:
            service.submit(b)
        preds = await reader.events(3)
        times = [f.json()["time"] for f in preds]
        assert all(t2 - t1 >= 5.0 - 1e-6 for t1, t2 in zip(times, times[1:], strict=False))
        assert all(t2 - t1 < 5.2 for t1, t2 in zip(times, times[1:], strict=False))
    async with (
        httpx.AsyncClient(base_url=server.url, timeout=10) as client,
        client.stream("GET", "/api/stream", params={"kind": "trip"}) as r,
    ):
        reader = Reader(r)
        await reader.next()
        for b in bus1[half:]:
            service.submit(b)
        trips = await reader.events(2)
        assert [f.event for f in trips] == ["trip", "trip"]
        first = trips[0].json()
        assert list(first)[: len(TRIPS_COLUMNS)] == list(TRIPS_COLUMNS)
        assert (first["route_id"], first["status"]) == ("T-A", "complete")
        assert trips[1].json()["route_id"] == "T-B"


async def test_resume_with_last_event_id_gets_exactly_the_missed_events(server, service, bus1):
    half = first_trip_half(bus1)
    for b in bus1[:half]:
        service.submit(b)
    seen = service.hub.last_id
    for b in bus1[half : half + 2]:  # missed while disconnected
        service.submit(b)
    missed = [e.id for e in service.hub.ring if e.id > seen]
    assert missed
    async with httpx.AsyncClient(base_url=server.url, timeout=10) as client:
        for how in ("header", "query"):
            kwargs = (
                {"headers": {"Last-Event-ID": str(seen)}}
                if how == "header"
                else {"params": {"last_event_id": str(seen)}}
            )
            async with client.stream("GET", "/api/stream", **kwargs) as r:
                reader = Reader(r)
                got = await reader.events(len(missed))
                assert [int(f.id) for f in got] == missed, how  # no snapshot first
        r = await client.get("/api/stream", headers={"Last-Event-ID": "abc"})
        assert r.status_code == 400 and "Last-Event-ID" in r.json()["detail"]


async def test_resume_older_than_the_ring_gets_a_gap_comment_and_the_snapshot(
    routes, memory_store, bus1
):
    service = FleetService(
        routes, memory_store, settings=ServiceSettings(ring_size=20), clock=FakeClock()
    )
    for b in bus1[: first_trip_half(bus1)]:
        service.submit(b)
    assert service.hub.ring[0].id > 2
    async with (
        live_server(create_app(service)) as srv,
        httpx.AsyncClient(base_url=srv.url, timeout=10) as client,
        client.stream("GET", "/api/stream", headers={"Last-Event-ID": "1"}) as r,
    ):
        reader = Reader(r)
        frames = await reader.until_comment("gap")
        assert frames[0].retry == 2000
        [snap] = await reader.events(1)
        # the state as it is now, not the ring's older events
        assert snap.id == str(service.hub.last_id)
        assert snap.json()["time"] == service.vehicle("bus1").prediction.time


async def test_keepalive_comments_and_stream_end_at_stop(server, service):
    async with (
        httpx.AsyncClient(base_url=server.url, timeout=10) as client,
        client.stream("GET", "/api/stream") as r,
    ):
        reader = Reader(r)
        frames = await reader.until_comment("keep-alive", timeout_s=2.0)
        assert frames[0].retry == 2000
        assert len(service.hub.subscriptions) == 1
        service.stop()
        with pytest.raises(StopAsyncIteration):  # the server ended the stream
            while True:
                await reader.next(2.0)


async def test_a_client_that_goes_away_is_unsubscribed(server, service):
    async with httpx.AsyncClient(base_url=server.url, timeout=10) as client:
        async with client.stream("GET", "/api/stream") as r:
            await Reader(r).next()
            assert len(service.hub.subscriptions) == 1
    for _ in range(100):
        if not service.hub.subscriptions:
            break
        await asyncio.sleep(0.02)
    assert service.hub.subscriptions == []


async def test_websocket_ingest_acks_each_batch_and_survives_bad_messages(server, service, bus1):
    url = server.url.replace("http://", "ws://") + "/api/telemetry/ws"
    async with connect(url) as ws:
        await ws.send(encode_batch(bus1[0]))
        ack = json.loads(await ws.recv())
        assert ack == {
            "vehicle_id": "bus1",
            "boot_id": "boot-1",
            "seq": 0,
            "outcome": "accepted",
            "samples": len(bus1[0].samples),
        }
        await ws.send(json.dumps(batch_to_json(bus1[1])))
        assert json.loads(await ws.recv())["outcome"] == "accepted"
        await ws.send(b"\x08\x01\x12")  # truncated protobuf
        err = json.loads(await ws.recv())
        assert err["outcome"] == "rejected" and err["status"] == 400 and err["error"]
        await ws.send("{]")
        assert json.loads(await ws.recv())["outcome"] == "rejected"
        await ws.send(encode_batch(bus1[1]))
        assert json.loads(await ws.recv())["outcome"] == "duplicate"
        await ws.send(encode_batch(bus1[2]))
        assert json.loads(await ws.recv())["outcome"] == "accepted"
        await ws.send(b"\x00" * (ApiSettings().max_body_bytes + 1))  # over the body limit
        err = json.loads(await ws.recv())
        assert err["status"] == 413 and "exceeds the limit" in err["error"]
    assert service.health()["bad_messages"] == 3
    assert service.metrics.value("busenergy_bad_messages_total", transport="ws") == 3
    assert service.health()["samples_processed"] == sum(len(b.samples) for b in bus1[:3])
