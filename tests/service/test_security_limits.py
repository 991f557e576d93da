"""Limits and dead letters: size, malformed, wrong vehicle, implausible times, per-vehicle
rate; each refused message is counted in /metrics and published as a dead letter on the
broker, and the service goes on taking the good ones."""

from __future__ import annotations

import asyncio
import base64
import json
import math
from typing import Any

import httpx
import pytest

from busenergy.records import TelemetryBatch
from busenergy.service import FleetService
from busenergy.service.api import create_app
from busenergy.service.security import (
    DEADLETTER_REASONS,
    DeadLetter,
    IngestGuard,
    IngestLimits,
    TokenBucket,
    attach_guard,
)
from busenergy.service.transports._common import TransportStats, ingest_message
from busenergy.wire import encode_batch
from tests.service.conftest import batches_of
from tests.synth import make_day
from tests.uplink import cases
from tests.uplink.brokers import RUN_PREFIX, SHARED_MQTT, SHARED_NATS, port_open, unique_vehicle


class Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def batches(vid: str, n: int = 5) -> list[TelemetryBatch]:
    return batches_of(make_day(vehicle_id=vid, n_trips=1, t0=1.7e9, seed=4))[:n]


def shifted(batch: TelemetryBatch, time_s: float) -> TelemetryBatch:
    samples = tuple(s._replace(time=time_s + i * 0.1) for i, s in enumerate(batch.samples))
    return TelemetryBatch(batch.vehicle_id, batch.boot_id, batch.seq, samples, batch.columns)


def test_token_bucket():
    b = TokenBucket(rate=2.0, capacity=4.0, now=0.0)
    assert all(b.take(1, 0.0) for _ in range(4))
    assert not b.take(1, 0.0)
    assert not b.take(1, 0.4)  # 0.8 tokens back
    assert b.take(1, 0.5)
    assert not b.take(5, 100.0)  # never more than the capacity
    assert b.take(4, 100.0)


def test_limits_are_checked():
    for bad in (
        {"max_message_bytes": 10},
        {"rate_samples_s": -1.0},
        {"rate_batches_s": math.nan},
        {"burst_s": 0.5},
        {"max_batch_span_s": 0.0},
    ):
        with pytest.raises(ValueError):
            IngestLimits(**bad)


def test_rate_per_vehicle_samples_and_batches():
    clock = Clock()
    guard = IngestGuard(IngestLimits(rate_samples_s=20.0, rate_batches_s=2.0, burst_s=2.0), clock)
    assert guard.admit("a", 10) is None
    assert guard.admit("a", 10) is None
    assert guard.admit("a", 10) is None
    assert guard.admit("a", 10) is None
    assert "batches/s" in (guard.admit("a", 1) or "")  # 4 batches = 2/s x 2 s burst
    assert guard.admit("b", 10) is None  # another vehicle has its own buckets
    clock.now += 1.0
    assert guard.admit("a", 10) is None
    assert "samples/s" in (guard.admit("a", 30) or "")  # 20 samples back, not 30
    assert guard.admit("a", 10) is None  # the refused batch's token was given back
    assert IngestGuard(IngestLimits()).admit("a", 10**6) is None  # 0: no limit


def test_plausible_times():
    guard = IngestGuard(IngestLimits(max_batch_span_s=60.0))
    good = batches(unique_vehicle(), 1)[0]
    assert guard.check_batch(good) is None
    assert "between 1970 and 2100" in (guard.check_batch(shifted(good, 1e12)) or "")
    assert "between 1970 and 2100" in (guard.check_batch(shifted(good, -5.0)) or "")
    assert "between 1970 and 2100" in (guard.check_batch(shifted(good, math.inf)) or "")
    samples = (good.samples[0], good.samples[-1]._replace(time=good.samples[0].time + 3600))
    wide = TelemetryBatch(good.vehicle_id, good.boot_id, good.seq, samples, good.columns)
    assert "spans 3600 s" in (guard.check_batch(wide) or "")


def test_ingest_message_refuses_each_kind_and_goes_on(routes, memory_store):
    service = FleetService(routes, memory_store)
    clock = Clock()
    guard = IngestGuard(
        IngestLimits(max_message_bytes=4096, rate_batches_s=1.0, burst_s=3.0), clock
    )
    letters: list[DeadLetter] = []
    guard.sinks.append(letters.append)
    attach_guard(service, guard)
    stats = TransportStats()
    vid, other = unique_vehicle(), unique_vehicle()
    good = batches(vid)

    def send(data: bytes, subject_vid: str = vid) -> Any:
        return ingest_message(service, "nats", data, stats, subject_vid, guard)

    assert send(encode_batch(good[0])).outcome == "accepted"
    assert send(b"\xff" * 5000).outcome == "rejected"  # too large
    assert send(b"\x08\x96\x01\x12\x03abc").outcome == "rejected"  # malformed
    assert send(encode_batch(good[1]), other).outcome == "rejected"  # wrong vehicle
    ack = send(encode_batch(shifted(good[1], 1e12)))  # year 33658
    assert ack.outcome == "rejected" and "1970 and 2100" in ack.error
    assert send(encode_batch(good[1])).outcome == "accepted"
    assert send(encode_batch(good[2])).outcome == "accepted"
    ack = send(encode_batch(good[3]))  # the 4th batch in no time: over 1 batch/s, burst 3
    assert ack.outcome == "unavailable" and "batches/s" in ack.error
    clock.now += 1.0
    assert send(encode_batch(good[3])).outcome == "accepted"  # sent again later: taken
    reasons = [letter.reason for letter in letters]
    assert reasons == ["too_large", "malformed", "wrong_vehicle", "implausible", "rate_limited"]
    assert set(reasons) == set(DEADLETTER_REASONS)
    assert letters[0].size_bytes == 5000 and len(letters[0].payload) == 4096
    assert letters[2].vehicle_id == other
    envelope = json.loads(letters[1].to_json())
    assert base64.b64decode(envelope["payload_b64"]) == b"\x08\x96\x01\x12\x03abc"
    assert envelope["reason"] == "malformed" and envelope["transport"] == "nats"
    text = service.metrics.exposition().decode()
    for reason in reasons:
        assert f'busenergy_deadletter_total{{reason="{reason}",transport="nats"}} 1.0' in text
    assert service.vehicle(vid) is not None and service.vehicle(other) is None
    assert stats.bad_messages == 4 and stats.unavailable == 1


async def test_http_ingest_limits(routes, memory_store):
    service = FleetService(routes, memory_store)
    guard = IngestGuard(IngestLimits(rate_batches_s=1.0, burst_s=2.0), Clock())
    app = create_app(service, guard=guard)
    good = batches(unique_vehicle())
    pb = {"content-type": "application/x-protobuf"}
    async with httpx.AsyncClient(transport=httpx.ASGITransport(app), base_url="http://t") as client:
        r = await client.post(
            "/api/telemetry", content=encode_batch(shifted(good[0], -1e6)), headers=pb
        )
        assert r.status_code == 400 and "1970 and 2100" in r.json()["detail"]
        for b in good[:2]:
            assert (
                await client.post("/api/telemetry", content=encode_batch(b), headers=pb)
            ).status_code == 202
        r = await client.post("/api/telemetry", content=encode_batch(good[2]), headers=pb)
        assert r.status_code == 429 and r.json()["outcome"] == "unavailable"
        r = await client.post("/api/telemetry", content=b"\x01\x02", headers=pb)
        assert r.status_code == 400
        metrics = (await client.get("/metrics")).text
    assert 'busenergy_deadletter_total{reason="rate_limited",transport="http"} 1.0' in metrics
    assert 'busenergy_deadletter_total{reason="malformed",transport="http"} 1.0' in metrics
    assert 'busenergy_deadletter_total{reason="implausible",transport="http"} 1.0' in metrics


async def dead_letters_nats(url: str, vid: str, good: list[TelemetryBatch]) -> list[dict]:
    import nats

    got: list[dict] = []

    async def cb(msg: Any) -> None:
        got.append({"subject": msg.subject, **json.loads(msg.data)})

    nc = await nats.connect(url)
    await nc.subscribe(f"{RUN_PREFIX}.deadletter.>", cb=cb)
    await nc.flush()
    try:
        subject = f"{RUN_PREFIX}.telemetry.{vid}"
        for payload in (b"garbage", encode_batch(batches(unique_vehicle(), 1)[0])):
            await nc.request(subject, payload, timeout=5)
        ack = json.loads((await nc.request(subject, encode_batch(good[0]), timeout=5)).data)
        assert ack["outcome"] == "accepted"
        for _ in range(100):
            if len(got) >= 2:
                break
            await asyncio.sleep(0.02)
    finally:
        await nc.close()
    return got


async def dead_letters_mqtt(url: str, vid: str, good: list[TelemetryBatch]) -> list[dict]:
    from busenergy.uplink import open_uplink
    from busenergy.uplink.mqtt import mqtt_client

    got: list[dict] = []
    client = mqtt_client(url, unique_vehicle("dl"), 5.0)
    await client.__aenter__()
    await client.subscribe(f"{RUN_PREFIX}/deadletter/#", qos=1)

    async def read() -> None:
        async for m in client.messages:
            got.append({"subject": m.topic.value, **json.loads(bytes(m.payload))})  # type: ignore[arg-type]

    task = asyncio.create_task(read())
    up = open_uplink(url, ack_timeout_s=5.0, prefix=RUN_PREFIX)
    try:
        for payload in (b"garbage", encode_batch(batches(unique_vehicle(), 1)[0])):
            assert (await up.deliver("telemetry", vid, payload)).outcome == "rejected"
        assert (await up.deliver("telemetry", vid, encode_batch(good[0]))).outcome == "accepted"
        for _ in range(100):
            if len(got) >= 2:
                break
            await asyncio.sleep(0.02)
    finally:
        await up.close()
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        await client.__aexit__(None, None, None)
    return got


@pytest.mark.parametrize("kind", ["nats", "mqtt"])
async def test_dead_letters_published_on_the_broker(kind, routes, history_day):
    url, port = {"nats": (SHARED_NATS, 4222), "mqtt": (SHARED_MQTT, 1883)}[kind]
    if not port_open(port):
        pytest.skip(f"the machine's {kind} broker is not running")
    service = cases.new_service(routes, history_day)
    transport = cases.transport_for(kind, url)
    await transport.start(service)
    vid = unique_vehicle()
    try:
        run = dead_letters_nats if kind == "nats" else dead_letters_mqtt
        got = await run(url, vid, batches(vid, 1))
    finally:
        await transport.stop()
    sep = "." if kind == "nats" else "/"
    assert [g["subject"] for g in got] == [
        f"{RUN_PREFIX}{sep}deadletter{sep}malformed",
        f"{RUN_PREFIX}{sep}deadletter{sep}wrong_vehicle",
    ]
    assert base64.b64decode(got[0]["payload_b64"]) == b"garbage"
    assert all(g["vehicle_id"] == vid and g["transport"] == kind for g in got)
    assert service.vehicle(vid) is not None  # the good batch after them was taken
    text = service.metrics.exposition().decode()
    assert f'busenergy_deadletter_total{{reason="malformed",transport="{kind}"}} 1.0' in text
