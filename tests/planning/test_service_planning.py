"""The live service's planning hook: block plans and re-scheduling alerts on the API, the SSE
stream and the brokers (the machine's NATS and Mosquitto, a unique vehicle id per run).

The telemetry is tests/synth.py's (bus shuttling T-A/T-B, 1 km, SoC column 80 %); the
schedule names that bus with its two trips. With a 1.2 kWh battery the two trips (under
1 kWh each) take the SoC below the 20 % reserve: an alert; with 1,000 kWh they do not.
"""

from __future__ import annotations

import asyncio
import json
from typing import Any

import httpx
import pandas as pd
import pytest

from busenergy.planning import Block, PlannedLeg, PlanSettings
from busenergy.service import FleetService
from busenergy.service.api import ApiSettings, create_app
from busenergy.service.planning import PlanningMonitor, monitor_for
from tests.service.conftest import LENGTH_M, T0_S, batches_of, live_server
from tests.service.sse import Reader
from tests.synth import make_day
from tests.uplink.brokers import SHARED_MQTT, SHARED_NATS, require_shared, unique_vehicle


def day_of(vid: str) -> pd.DataFrame:
    return make_day(vehicle_id=vid, n_trips=2, t0=T0_S, length_m=LENGTH_M, seed=5, layover_s=30.0)


def block_for(day: pd.DataFrame, vid: str) -> Block:
    """The bus's two trips as its block, planned at their true times (from the day's truth)."""
    legs = tuple(
        PlannedLeg(f"{vid}-{k + 1}", t["route_id"], t["start_time"], t["end_time"])
        for k, t in enumerate(day.attrs["truth"])
    )
    return Block("blk-1", vid, legs)


def planned_service(
    routes: Any, store: Any, day: pd.DataFrame, vid: str, capacity_kwh: float
) -> tuple[FleetService, PlanningMonitor]:
    service = FleetService(routes, store)
    monitor = PlanningMonitor(
        service, [block_for(day, vid)], PlanSettings(capacity_kwh=capacity_kwh), recompute_s=10.0
    )
    return service, monitor


async def test_alert_raised_once_on_the_hub_and_the_api(routes, memory_store):
    vid = unique_vehicle()
    day = day_of(vid)
    service, monitor = planned_service(routes, memory_store, day, vid, capacity_kwh=1.2)
    sub = service.hub.subscribe(kinds=["alert"])
    batches = batches_of(day)
    for b in batches[: len(batches) // 4]:  # into the first trip
        service.submit(b)
    plan = monitor.plan(vid)
    assert plan is not None
    assert [x.status for x in plan.legs] == ["running", "planned"]
    assert plan.soc_now_pct == 80.0
    assert plan.first_below is not None
    events = []
    while not sub.queue.empty():
        events.append(sub.queue.get_nowait())
    assert [e.kind for e in events] == ["alert"]  # once, though re-forecast many times
    alert = events[0].data
    assert alert.vehicle_id == vid and alert.state == "raised"
    assert alert.predicted_soc_pct < 20.0
    # between the trips (the first ended, 30 s layover): only the second leg remains
    end1 = day.attrs["truth"][0]["end_time"]
    k = next(i for i, b in enumerate(batches) if b.samples[0].time > end1 + 10.0)
    for b in batches[len(batches) // 4 : k]:
        service.submit(b)
    plan = monitor.plan(vid)
    assert plan is not None and [x.trip_id for x in plan.legs] == [f"{vid}-2"]
    assert plan.legs[0].status == "planned"
    assert [a.trip_id for a in monitor.active_alerts()] == [f"{vid}-2"]  # the leg changed
    app = create_app(service, ApiSettings())
    async with httpx.AsyncClient(
        transport=httpx.ASGITransport(app=app), base_url="http://test"
    ) as c:
        r = await c.get(f"/api/vehicles/{vid}/plan")
        assert r.status_code == 200
        body = r.json()
        assert body["block_id"] == "blk-1" and body["soc_now_pct"] == 80.0
        assert [x["trip_id"] for x in body["legs"]] == [f"{vid}-2"]
        assert body["below_reserve"] is True
        r = await c.get("/api/alerts")
        assert r.status_code == 200
        [a] = r.json()
        assert (a["vehicle_id"], a["state"], a["kind"]) == (vid, "raised", "soc_below_reserve")
        assert a["trip_id"] == f"{vid}-2"
        # the rest of the day: the block is done, the alert cleared
        for b in batches[k:]:
            service.submit(b)
        service.stop()
        assert (await c.get("/api/alerts")).json() == []
        history = (await c.get("/api/alerts", params={"history": "true"})).json()
        assert [(x["state"], x["trip_id"]) for x in history] == [
            ("raised", f"{vid}-1"),
            ("raised", f"{vid}-2"),
            ("cleared", ""),
        ]
        r = await c.get("/api/vehicles/nobody/plan")
        assert r.status_code == 404 and "no block" in r.json()["detail"]


async def test_no_alert_with_a_big_battery(routes, memory_store):
    vid = unique_vehicle()
    day = day_of(vid)
    service, monitor = planned_service(routes, memory_store, day, vid, capacity_kwh=1000.0)
    batches = batches_of(day)
    for b in batches[: len(batches) // 4]:
        service.submit(b)
    plan = monitor.plan(vid)
    assert plan is not None and plan.first_below is None
    assert 79.0 < plan.end_soc_pct < 80.0
    assert monitor.alerts == [] and monitor.active_alerts() == []


async def test_api_without_schedule_and_energy_map(routes, memory_store):
    service = FleetService(routes, memory_store)
    assert monitor_for(service) is None
    app = create_app(service, ApiSettings())
    async with httpx.AsyncClient(
        transport=httpx.ASGITransport(app=app), base_url="http://test"
    ) as c:
        r = await c.get("/api/vehicles/bus1/plan")
        assert r.status_code == 404 and "--schedule" in r.json()["detail"]
        assert (await c.get("/api/alerts")).json() == []
        r = await c.get("/api/routes/T-A/energy-map", params={"segment_m": 100})
        assert r.status_code == 200
        assert r.headers["content-type"].startswith("application/geo+json")
        doc = r.json()
        assert doc["type"] == "FeatureCollection" and len(doc["features"]) == 10
        profile = memory_store.load_profile("T-A", "base")
        total = sum(f["properties"]["total_kwh"] for f in doc["features"])
        assert total == pytest.approx(profile.normative_kwh(profile.mass_kg))
        r = await c.get("/api/routes/T-X/energy-map")
        assert r.status_code == 404 and "known routes: T-A, T-B" in r.json()["detail"]
        r = await c.get("/api/routes/T-A/energy-map", params={"segment_m": 1})
        assert r.status_code == 400 and "segment length" in r.json()["detail"]


async def test_alert_event_on_the_sse_stream(routes, memory_store):
    vid = unique_vehicle()
    day = day_of(vid)
    service, _ = planned_service(routes, memory_store, day, vid, capacity_kwh=1.2)
    batches = batches_of(day)
    async with live_server(create_app(service, ApiSettings(keepalive_s=0.3))) as srv:
        async with (
            httpx.AsyncClient(base_url=srv.url, timeout=10) as client,
            client.stream("GET", "/api/stream", params={"kind": "alert"}) as r,
        ):
            assert r.status_code == 200
            reader = Reader(r)
            await reader.next()  # retry:
            for b in batches[: len(batches) // 4]:
                service.submit(b)
            [frame] = await reader.events(1)
            assert frame.event == "alert"
            body = frame.json()
            assert body["vehicle_id"] == vid and body["state"] == "raised"
            assert body["reserve_pct"] == 20.0


@pytest.mark.parametrize("kind", ["nats", "mqtt"])
async def test_alert_on_the_broker(kind, routes, memory_store):
    url = SHARED_NATS if kind == "nats" else SHARED_MQTT
    require_shared(4222 if kind == "nats" else 1883, kind)
    from tests.uplink.cases import transport_for

    vid = unique_vehicle()
    day = day_of(vid)
    service, _ = planned_service(routes, memory_store, day, vid, capacity_kwh=1.2)
    got: list[dict[str, Any]] = []
    transport = transport_for(kind, url)
    await transport.start(service)
    try:
        async with _alert_subscriber(kind, url, vid, got, transport.prefix):
            for b in batches_of(day)[: len(batches_of(day)) // 4]:
                service.submit(b)
            for _ in range(200):
                if got:
                    break
                await asyncio.sleep(0.05)
    finally:
        await transport.stop()
    assert len(got) == 1, got
    assert got[0]["vehicle_id"] == vid and got[0]["state"] == "raised"
    assert got[0]["predicted_soc_pct"] < 20.0


class _alert_subscriber:  # noqa: N801  (used as a context manager)
    def __init__(
        self, kind: str, url: str, vid: str, got: list[dict[str, Any]], prefix: str
    ) -> None:
        self.kind, self.url, self.vid, self.got = kind, url, vid, got
        self.prefix = prefix
        self._close: Any = None

    async def __aenter__(self) -> None:
        if self.kind == "nats":
            import nats

            nc = await nats.connect(self.url)

            async def cb(msg: Any) -> None:
                self.got.append(json.loads(msg.data))

            await nc.subscribe(f"{self.prefix}.alerts.{self.vid}", cb=cb)
            await nc.flush()
            self._close = nc.close
            return
        from busenergy.uplink.mqtt import mqtt_client

        client = mqtt_client(self.url, unique_vehicle("test-alerts"), 5.0)
        await client.__aenter__()
        await client.subscribe(f"{self.prefix}/alerts/{self.vid}", qos=1)

        async def read() -> None:
            async for m in client.messages:
                self.got.append(json.loads(bytes(m.payload)))  # type: ignore[arg-type]

        task = asyncio.create_task(read())

        async def close() -> None:
            task.cancel()
            await asyncio.wait([task])
            await client.__aexit__(None, None, None)

        self._close = close

    async def __aexit__(self, *exc: object) -> None:
        await self._close()


async def test_monitor_learns_kwh_per_soc_percent_and_the_day_factor(routes, memory_store):
    """A SoC gauge that falls 100 % per 30 kWh (not the 1,000 kWh configured): after the
    first trip the bus's forecasts convert with about 30 kWh; its measured over normative
    energy scales the planned legs."""
    import numpy as np

    vid = unique_vehicle()
    day = day_of(vid)
    p_w = day["battery_voltage"].to_numpy() * day["battery_current"].to_numpy()
    dt = np.diff(day["time"].to_numpy(), prepend=day["time"].iloc[0])
    day["soc"] = 80.0 - 100.0 * np.cumsum(p_w * dt) / 3.6e6 / 30.0
    service, monitor = planned_service(routes, memory_store, day, vid, capacity_kwh=1000.0)
    batches = batches_of(day)
    end1 = day.attrs["truth"][0]["end_time"]
    assert monitor.capacity_kwh(vid) == (1000.0, "configured")
    k = next(i for i, b in enumerate(batches) if b.samples[0].time > end1 + 10.0)
    for b in batches[:k]:
        service.submit(b)
    cap, source = monitor.capacity_kwh(vid)
    assert source == "learned" and cap == pytest.approx(30.0, rel=0.05)
    [trip] = service.trips(vehicle_id=vid)
    want = 1.0 + 0.5 * (trip.measured_kwh / trip.normative_kwh - 1.0)
    assert monitor.energy_factor(vid, end1 + 10.0) == pytest.approx(want)
    plan = monitor.plan(vid)
    assert plan is not None and plan.capacity_kwh == pytest.approx(cap)


async def test_bus_without_soc_is_not_forecast(routes, memory_store):
    vid = unique_vehicle()
    day = day_of(vid)
    day["soc"] = float("nan")
    service, monitor = planned_service(routes, memory_store, day, vid, capacity_kwh=1.2)
    batches = batches_of(day)
    for b in batches[: len(batches) // 4]:
        service.submit(b)
    assert monitor.plan(vid) is None and monitor.alerts == []
    app = create_app(service, ApiSettings())
    async with httpx.AsyncClient(
        transport=httpx.ASGITransport(app=app), base_url="http://test"
    ) as c:
        r = await c.get(f"/api/vehicles/{vid}/plan")
        assert r.status_code == 409 and "no state of charge" in r.json()["detail"]


async def test_openapi_lists_the_planning_endpoints(routes, memory_store):
    """Regression: the endpoints' annotations must resolve, or /openapi.json fails (500)."""
    app = create_app(FleetService(routes, memory_store), ApiSettings())
    async with httpx.AsyncClient(
        transport=httpx.ASGITransport(app=app), base_url="http://test"
    ) as c:
        r = await c.get("/openapi.json")
    assert r.status_code == 200
    paths = r.json()["paths"]
    for path in (
        "/api/vehicles/{vehicle_id}/plan",
        "/api/alerts",
        "/api/routes/{route_id}/energy-map",
    ):
        assert path in paths, path
