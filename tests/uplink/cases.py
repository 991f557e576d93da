"""Test cases every broker transport must pass, run by test_nats_*.py and test_mqtt_*.py.

Each case takes a ``kind`` (``nats`` or ``mqtt``), a broker URL and the service's inputs:
an in-process :class:`~busenergy.service.FleetService` with the broker transport, the
sender side through :mod:`busenergy.uplink` (the same requests ``busenergy publish`` makes),
and a subscriber on the prediction and trip subjects/topics.

Reference results come from a second service fed the same batches directly, in order, on a
store holding the same base profiles: what the engine gives for those samples, whatever the
transport did to them on the way.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
from numpy.testing import assert_allclose

from busenergy.records import Prediction, TelemetryBatch, TripSummary
from busenergy.routes import RouteSet
from busenergy.service import FleetService
from busenergy.store.memory import MemoryStore
from busenergy.uplink import open_uplink
from busenergy.uplink.publish import Item, PublishSettings, publish_items
from busenergy.wire import decode_batch, decode_prediction_batch, encode_batch
from tests.service.conftest import LENGTH_M, T0_S, batches_of, build_profiles
from tests.synth import make_day
from tests.uplink.brokers import RUN_PREFIX, unique_vehicle


def day_of(vehicle_id: str, n_trips: int = 2) -> pd.DataFrame:
    """The service tests' live day (2 trips, T-A then T-B, 30 s layovers) for a vehicle."""
    return make_day(
        vehicle_id=vehicle_id, n_trips=n_trips, t0=T0_S, length_m=LENGTH_M, seed=5, layover_s=30.0
    )


def transport_for(kind: str, url: str, prefix: str = RUN_PREFIX, **options: Any) -> Any:
    """The service's transport of ``kind`` under this run's subject prefix."""
    if kind == "nats":
        from busenergy.service.transports.nats import NatsTransport

        return NatsTransport(
            url, connect_timeout_s=1.0, reconnect_wait_s=0.2, prefix=prefix, **options
        )
    from busenergy.service.transports.mqtt import MqttTransport

    return MqttTransport(
        url,
        connect_timeout_s=2.0,
        reconnect_wait_s=0.1,
        reconnect_max_s=0.5,
        prefix=prefix,
        **options,
    )


def new_service(routes: RouteSet, history: pd.DataFrame) -> FleetService:
    store = MemoryStore()
    build_profiles(store, routes, history)
    return FleetService(routes, store)


def reference(
    routes: RouteSet, history: pd.DataFrame, batches: list[TelemetryBatch]
) -> tuple[list[Prediction], list[TripSummary]]:
    """Predictions and trips of the batches fed in order straight into a service, as they
    come out of the wire format (its fixed-point decimals round the synthetic values)."""
    batches = [decode_batch(encode_batch(b)) for b in batches]
    service = new_service(routes, history)
    preds: list[Prediction] = []
    trips: list[TripSummary] = []

    class Keep:
        def on_predictions(self, vehicle_id: str, predictions: list[Prediction]) -> None:
            preds.extend(predictions)

        def on_trip(self, summary: TripSummary) -> None:
            trips.append(summary)

    service.listeners.append(Keep())
    for b in batches:
        service.submit(b, "test")
    service.stop()
    return preds, trips


@dataclass
class Outputs:
    """What a subscriber received on the prediction and trip subjects/topics of a vehicle."""

    predictions: list[Prediction] = field(default_factory=list)
    trips: list[TripSummary] = field(default_factory=list)
    messages: int = 0

    def add(self, payload: bytes, kind: str) -> None:
        preds, trips = decode_prediction_batch(payload)
        self.messages += 1
        if kind == "predictions":
            self.predictions.extend(preds)
        else:
            self.trips.extend(trips)


@contextlib.asynccontextmanager
async def subscriber(kind: str, url: str, vehicle_id: str) -> AsyncIterator[Outputs]:
    """Collect the vehicle's predictions and trips from the broker while the block runs."""
    out = Outputs()
    if kind == "nats":
        import nats

        nc = await nats.connect(url)

        def handler(which: str) -> Any:
            async def cb(msg: Any) -> None:
                out.add(msg.data, which)

            return cb

        await nc.subscribe(f"{RUN_PREFIX}.predictions.{vehicle_id}", cb=handler("predictions"))
        await nc.subscribe(f"{RUN_PREFIX}.trips.{vehicle_id}", cb=handler("trips"))
        await nc.flush()
        try:
            yield out
        finally:
            await nc.close()
        return
    from busenergy.uplink.mqtt import mqtt_client

    client = mqtt_client(url, unique_vehicle("test-sub"), 5.0)
    await client.__aenter__()
    await client.subscribe(f"{RUN_PREFIX}/predictions/{vehicle_id}", qos=1)
    await client.subscribe(f"{RUN_PREFIX}/trips/{vehicle_id}", qos=1)

    async def read() -> None:
        async for m in client.messages:
            which = "predictions" if "/predictions/" in m.topic.value else "trips"
            out.add(bytes(m.payload), which)  # type: ignore[arg-type]

    task = asyncio.create_task(read())
    try:
        yield out
    finally:
        task.cancel()
        await asyncio.wait([task])
        await client.__aexit__(None, None, None)


async def wait_for(check: Any, timeout_s: float = 10.0, what: str = "condition") -> None:
    deadline = time.monotonic() + timeout_s
    while not check():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        await asyncio.sleep(0.02)


def assert_same_predictions(got: list[Prediction], want: list[Prediction]) -> None:
    """Same samples predicted, in the same order, with the same values (the wire's doubles
    carry every bit: tolerance 1e-12)."""
    assert len(got) == len(want), f"{len(got)} predictions received, {len(want)} expected"
    assert [p.trip for p in got] == [p.trip for p in want]
    for name in ("time", "distance", "measured_kwh", "projected_kwh", "estimated_kwh"):
        assert_allclose(
            np.array([getattr(p, name) for p in got]),
            np.array([getattr(p, name) for p in want]),
            rtol=1e-12,
            atol=1e-12,
            err_msg=name,
        )


#: Pipelined sends as ``busenergy publish --speed 0`` makes them (the shared Mosquitto runs
#: without TCP_NODELAY: one request at a time costs a 40 ms delayed ACK each).
FAST = PublishSettings(speed=0.0, window=16, ack_timeout_s=5.0, give_up_s=20.0)


def items_of(batches: list[TelemetryBatch], first: int = 0) -> list[Item]:
    """The batches as publish items, in order."""
    return [
        Item(first + i, b.samples[-1].time, b.vehicle_id, b.seq, encode_batch(b), len(b.samples))
        for i, b in enumerate(batches)
    ]


# ---------------------------------------------------------------------------- cases
async def case_ingest_ack_publish(
    kind: str, url: str, routes: RouteSet, history: pd.DataFrame
) -> None:
    """A day over the transport: every batch acked 'accepted', predictions and trips out
    equal to feeding the batches straight into a service."""
    vid = unique_vehicle()
    batches = batches_of(day_of(vid))
    want_preds, want_trips = reference(routes, history, batches)
    service = new_service(routes, history)
    transport = transport_for(kind, url)
    await transport.start(service)
    try:
        async with subscriber(kind, url, vid) as out:
            uplink = open_uplink(url, prefix=RUN_PREFIX)
            try:  # the first batches one by one, each ack checked; the rest pipelined
                acks = [
                    await uplink.deliver("telemetry", vid, encode_batch(b)) for b in batches[:5]
                ]
                rest = await publish_items(uplink, items_of(batches[5:], first=5), FAST)
            finally:
                await uplink.close()
            assert {a.outcome for a in acks} == {"accepted"}
            assert [a.seq for a in acks] == [b.seq for b in batches[:5]]
            assert {(a.vehicle_id, a.boot_id) for a in acks} == {(vid, batches[0].boot_id)}
            assert rest.outcomes == {"accepted": len(batches) - 5}
            await wait_for(
                lambda: len(out.predictions) >= len(want_preds) and len(out.trips) >= 2,
                what="predictions and trips on the broker",
            )
            assert_same_predictions(out.predictions, want_preds)
            assert [t.trip for t in out.trips] == [t.trip for t in want_trips]
            assert_allclose(
                [t.measured_kwh for t in out.trips],
                [t.measured_kwh for t in want_trips],
                rtol=1e-12,
            )
    finally:
        await transport.stop()
    assert transport.stats.acks == len(batches)
    assert transport.stats.bad_messages == 0
    assert transport.stats.not_published == 0


async def case_duplicates_and_reordering(
    kind: str, url: str, routes: RouteSet, history: pd.DataFrame
) -> None:
    """Batches sent twice and out of order are processed once each, in seq order."""
    vid = unique_vehicle()
    batches = batches_of(day_of(vid, n_trips=1))
    want_preds, _ = reference(routes, history, batches)
    # every 10th batch swapped with its successor, every 7th sent twice
    order: list[int] = []
    i = 0
    while i < len(batches):
        if i % 10 == 3 and i + 1 < len(batches):
            order += [i + 1, i]
            i += 2
            continue
        order.append(i)
        if i % 7 == 0:
            order.append(i)
        i += 1
    service = new_service(routes, history)
    transport = transport_for(kind, url)
    await transport.start(service)
    try:
        async with subscriber(kind, url, vid) as out:
            uplink = open_uplink(url, prefix=RUN_PREFIX)
            try:  # pipelined, in exactly this order (one connection keeps the order)
                sent = [
                    Item(i, 0.0, vid, batches[k].seq, encode_batch(batches[k]), 1)
                    for i, k in enumerate(order)
                ]
                result = await publish_items(uplink, sent, FAST)
            finally:
                await uplink.close()
            outcomes = result.outcomes
            await wait_for(lambda: len(out.predictions) >= len(want_preds), what="predictions")
            await asyncio.sleep(0.2)  # nothing more must come
            assert_same_predictions(out.predictions, want_preds)
    finally:
        await transport.stop()
    n_swapped = sum(1 for k in range(len(batches)) if k % 10 == 3 and k + 1 < len(batches))
    assert outcomes.get("duplicate", 0) == len(order) - len(batches)
    assert outcomes.get("buffered", 0) == n_swapped
    assert outcomes.get("accepted", 0) == len(batches) - n_swapped
    health = service.health()
    assert health["samples_processed"] == sum(len(b.samples) for b in batches)
    assert health["batches"]["late"] == 0


async def case_malformed(kind: str, url: str, routes: RouteSet, history: pd.DataFrame) -> None:
    """Bad messages are answered 'rejected', counted, and the transport goes on."""
    from busenergy.wire._pb import telemetry_pb2

    vid = unique_vehicle()
    batches = batches_of(day_of(vid, n_trips=1))[:3]
    good = encode_batch(batches[0])
    future = telemetry_pb2.TelemetryBatch()
    future.ParseFromString(good)
    future.version = 9
    wrong_bus = encode_batch(batches_of(day_of(unique_vehicle(), n_trips=1))[0])
    bad = [b"\xff\x00not protobuf", good[: len(good) // 2], future.SerializeToString(), wrong_bus]
    service = new_service(routes, history)
    transport = transport_for(kind, url)
    await transport.start(service)
    try:
        uplink = open_uplink(url, prefix=RUN_PREFIX)
        try:
            first = await uplink.deliver("telemetry", vid, good)
            answers = [await uplink.deliver("telemetry", vid, payload) for payload in bad]
            after = [await uplink.deliver("telemetry", vid, encode_batch(b)) for b in batches[1:]]
        finally:
            await uplink.close()
    finally:
        await transport.stop()
    assert first.outcome == "accepted"
    assert [a.outcome for a in answers] == ["rejected"] * 4
    assert "wire version 9" in answers[2].error
    assert "topic of" in answers[3].error
    assert all(a.error for a in answers)
    assert [a.outcome for a in after] == ["accepted", "accepted"]
    assert service.health()["bad_messages"] == 4
    assert service.metrics.value("busenergy_bad_messages_total", transport=kind) == 4
    assert transport.stats.bad_messages == 4


async def case_stopping_service(
    kind: str, url: str, routes: RouteSet, history: pd.DataFrame
) -> None:
    """A stopped service answers 'unavailable' (the sender retries later), never crashes."""
    from busenergy.uplink import UplinkError

    vid = unique_vehicle()
    batch = batches_of(day_of(vid, n_trips=1))[0]
    service = new_service(routes, history)
    transport = transport_for(kind, url)
    await transport.start(service)
    try:
        service.stop()
        uplink = open_uplink(url, prefix=RUN_PREFIX)
        try:
            ack = await uplink.deliver("telemetry", vid, encode_batch(batch))
            try:
                await uplink.send("telemetry", vid, encode_batch(batch))
            except UplinkError as exc:
                raised = exc
            else:
                raise AssertionError("send() returned for an 'unavailable' ack")
        finally:
            await uplink.close()
    finally:
        await transport.stop()
    assert ack.outcome == "unavailable"
    assert "stopping" in ack.error
    assert raised.transient


async def case_broker_restart(
    kind: str, broker: Any, routes: RouteSet, history: pd.DataFrame
) -> None:
    """The broker crashes mid-publish and comes back: the transport reconnects, the
    publisher's retries deliver everything, in order, once."""
    vid = unique_vehicle()
    frame = day_of(vid)
    batches = batches_of(frame)
    want_preds, want_trips = reference(routes, history, batches)
    items = items_of(batches)
    service = new_service(routes, history)
    trips: list[TripSummary] = []

    class Keep:
        def on_predictions(self, vehicle_id: str, predictions: list[Prediction]) -> None:
            pass

        def on_trip(self, summary: TripSummary) -> None:
            trips.append(summary)

    service.listeners.append(Keep())
    transport = transport_for(kind, broker.url)
    await transport.start(service)
    settings = PublishSettings(speed=120.0, ack_timeout_s=1.0, give_up_s=20.0, retry_max_s=0.5)
    uplink = open_uplink(broker.url, ack_timeout_s=settings.ack_timeout_s, prefix=RUN_PREFIX)
    try:
        run = asyncio.create_task(publish_items(uplink, items, settings))
        await wait_for(lambda: service.health()["samples_processed"] > 500, what="a first part")
        assert not run.done()
        await asyncio.to_thread(broker.restart, 0.5)
        result = await asyncio.wait_for(run, 60)
    finally:
        await uplink.close()
        await transport.stop()
    assert result.batches == len(batches)
    assert result.samples == len(frame)
    assert result.retries >= 1
    assert result.outcomes.get("late", 0) == 0
    health = service.health()
    assert health["samples_processed"] == len(frame)
    assert health["batches"]["late"] == 0
    assert transport.stats.disconnects >= 1
    assert transport.stats.reconnects >= 1
    # everything processed once, in order: the same trips as the in-order reference
    service.stop()
    assert [t.trip for t in trips] == [t.trip for t in want_trips]
    assert_allclose(
        [t.measured_kwh for t in trips], [t.measured_kwh for t in want_trips], rtol=1e-12
    )
    assert_allclose(
        [t.final_projected_kwh for t in trips],
        [t.final_projected_kwh for t in want_trips],
        rtol=1e-12,
    )
    assert len(want_preds) > 0
