"""The agent: outages survived with every message delivered once, engine mode == the engine."""

from __future__ import annotations

import asyncio
import math
from collections.abc import AsyncIterator, Callable

import can
import numpy as np
import pandas as pd
import pytest

from busenergy.engine import EngineSettings, Fleet, build_profile
from busenergy.onboard import (
    AgentSettings,
    CanLogSource,
    DiskQueue,
    MemoryUplink,
    OnboardAgent,
    OnboardError,
    encode_samples_to_can,
    thin,
)
from busenergy.onboard.agent import PredictionThinner
from busenergy.records import PREDICTION_COLUMNS, SAMPLE_FIELDS, Prediction, Sample
from busenergy.store.memory import MemoryStore
from busenergy.telemetry.readers import table_from_frame
from busenergy.wire.predictions import decode_prediction_batch
from busenergy.wire.telemetry import decode_batch
from tests.synth import route_set

FAST = AgentSettings(backoff_initial_s=0.002, backoff_max_s=0.01, drain_timeout_s=20.0)


class ListSource:
    """Samples from a list, a hook called before sample i, ``pace_s`` between samples."""

    def __init__(
        self,
        samples: list[Sample],
        hooks: dict[int, Callable[[], None]] | None = None,
        pace_s: float = 0.0,
    ) -> None:
        self.vehicle_id = samples[0].vehicle_id
        self.columns = frozenset(SAMPLE_FIELDS)
        self._samples = samples
        self._hooks = hooks or {}
        self._pace_s = pace_s
        self._stopped = False

    def stop(self) -> None:
        self._stopped = True

    async def samples(self) -> AsyncIterator[Sample]:
        for i, s in enumerate(self._samples):
            if self._stopped:
                return
            hook = self._hooks.get(i)
            if hook is not None:
                hook()
            await asyncio.sleep(self._pace_s)
            yield s


def decoded_batches(uplink: MemoryUplink):
    return [decode_batch(p) for p in uplink.of_kind("telemetry")]


async def test_forward_outage_delivers_every_batch_once_newest_first(short_samples, tmp_path):
    samples = short_samples[:1500]  # 150 one-second batches
    uplink = MemoryUplink()
    marks: dict[str, int] = {}

    def down() -> None:
        uplink.set_up(False)

    def up() -> None:
        marks["delivered_before_up"] = len(uplink.delivered)
        uplink.set_up(True)

    source = ListSource(samples, {300: down, 900: up}, pace_s=0.001)
    with DiskQueue(tmp_path / "q.sqlite") as queue:
        agent = OnboardAgent(source, uplink, queue, mode="forward", settings=FAST, seed=1)
        counters = await agent.run()
        assert len(queue) == 0
    batches = decoded_batches(uplink)
    seqs = [b.seq for b in batches]
    assert sorted(seqs) == list(range(150))  # every batch, exactly once
    assert {b.boot_id for b in batches} == {agent.boot_id}
    # the samples arrive intact: times and speeds as sent (wire resolution 1 ms, 0.001 m/s)
    got = sorted((s for b in batches for s in b.samples), key=lambda s: s.time)
    assert len(got) == len(samples)
    np.testing.assert_allclose([s.time for s in got], [s.time for s in samples], atol=5e-4)
    np.testing.assert_allclose([s.speed for s in got], [s.speed for s in samples], atol=6e-4)
    # order (queue.py): a batch newer than all delivered before it is "live" and goes first;
    # the others are the backlog and go oldest first, in order
    live, backlog = [], []
    for k, seq in enumerate(seqs):
        (live if all(seq > s for s in seqs[:k]) else backlog).append(seq)
    assert backlog == sorted(backlog) and len(backlog) >= 20
    first_after = seqs[marks["delivered_before_up"]]
    assert first_after in live and first_after > backlog[0]  # the present before the backlog
    undelivered = sorted(set(range(150)) - set(seqs[: marks["delivered_before_up"]]))
    assert backlog[0] == undelivered[0]  # the backlog starts at its oldest
    assert counters.retried > 0 and counters.sent == counters.queued == 150
    assert counters.dropped == 0 and uplink.refused == counters.retried


async def test_backlog_outlives_the_agent_and_goes_at_the_next_start(short_samples, tmp_path):
    samples = short_samples[:300]
    path = tmp_path / "q.sqlite"
    dead = MemoryUplink(up=False)
    settings = AgentSettings(backoff_initial_s=0.002, backoff_max_s=0.01, drain_timeout_s=0.05)
    with DiskQueue(path) as queue:
        first = OnboardAgent(ListSource(samples), dead, queue, mode="forward", settings=settings)
        c = await first.run()
        assert c.sent == 0 and c.queued == 30 and len(queue) == 30
        assert dead.closed
    uplink = MemoryUplink()
    with DiskQueue(path) as queue:
        second = OnboardAgent(
            ListSource(samples[:10]), uplink, queue, mode="forward", settings=FAST
        )
        await second.run()
    batches = decoded_batches(uplink)
    old = [b.seq for b in batches if b.boot_id == first.boot_id]
    assert old == list(range(30))  # the previous boot's backlog, oldest first
    assert [b.seq for b in batches if b.boot_id == second.boot_id] == [0]


def test_thinning_keeps_one_per_second_and_every_trip_start():
    def pred(t: float, trip: str) -> Prediction:
        values = dict.fromkeys(PREDICTION_COLUMNS, math.nan)
        values.update(time=t, vehicle_id="b", route_id="r", trip=trip, checks=0)
        return Prediction(**values)

    # 10 Hz float clock, as the synth and CAN logs produce it
    preds = [pred(1_700_000_000.0 + k * 0.1, "t1") for k in range(35)]
    preds += [pred(1_700_000_010.05 + k * 0.1, "t2") for k in range(12)]
    kept = thin(preds, 1.0)
    times = [round(p.time - 1_700_000_000.0, 2) for p in kept]
    assert times == [0.0, 1.0, 2.0, 3.0, 10.05, 11.05]
    with pytest.raises(ValueError):
        PredictionThinner(0.0)


def engine_for(frame: pd.DataFrame, vehicle_id: str):
    routes = route_set(1500.0)
    store = MemoryStore()
    table = table_from_frame(frame)
    build_profile(table, routes, "T-A", store)
    build_profile(table, routes, "T-B", store)
    return Fleet(routes, store, EngineSettings(), has_drivetrain=True).engine(vehicle_id)


def assert_same_predictions(a: list[Prediction], b: list[Prediction]) -> None:
    assert len(a) == len(b)
    for name in PREDICTION_COLUMNS:
        x = [getattr(p, name) for p in a]
        y = [getattr(p, name) for p in b]
        if isinstance(x[0], str):
            assert x == y, name
        else:
            np.testing.assert_array_equal(np.array(x, float), np.array(y, float), err_msg=name)


async def test_engine_mode_sends_what_the_engine_predicts(short_day, short_samples, tmp_path):
    log = tmp_path / "bus.blf"
    with can.Logger(str(log)) as logger:
        for f in encode_samples_to_can(short_samples):
            logger.on_message_received(f)
    # the engine run directly on the samples the CAN path assembles
    assembled = [s async for s in CanLogSource(log, "bus1").samples()]
    direct = engine_for(short_day, "bus1")
    direct_preds = [p for s in assembled if (p := direct.step_sample(s)) is not None]
    direct.finish()
    direct_trips = direct.completed

    uplink = MemoryUplink()
    engine = engine_for(short_day, "bus1")
    with DiskQueue(tmp_path / "q.sqlite") as queue:
        # the link is down for the first minute of bus time
        source = CanLogSource(log, "bus1")
        agent = OnboardAgent(source, uplink, queue, mode="engine", engine=engine, settings=FAST)
        uplink.set_up(False)
        loop = asyncio.get_running_loop()
        loop.call_later(0.3, uplink.set_up, True)
        counters = await agent.run()
        assert len(queue) == 0
        state = agent.state()
    sent_preds: list[Prediction] = []
    sent_trips = []
    for payload in uplink.of_kind("predictions"):
        p, t = decode_prediction_batch(payload)
        assert t == ()  # trips travel on their own kind (busenergy.uplink.protocol)
        sent_preds.extend(p)
    for payload in uplink.of_kind("trips"):
        p, t = decode_prediction_batch(payload)
        assert p == ()
        sent_trips.extend(t)
    sent_preds.sort(key=lambda p: p.time)
    sent_trips.sort(key=lambda t: t.end_time)
    expected = thin(direct_preds, 1.0)
    assert len(expected) < len(direct_preds) / 8  # thinned from 10 Hz to 1 Hz
    assert_same_predictions(sent_preds, expected)
    assert [t.to_dict() for t in sent_trips] == [t.to_dict() for t in direct_trips]
    # and the engine did its job on the CAN data: both trips found, energy as the truth
    truth = short_day.attrs["truth"]
    assert [t.status for t in sent_trips] == ["complete", "complete"]
    for trip, true in zip(sent_trips, truth, strict=True):
        assert trip.measured_kwh == pytest.approx(true["battery_kwh"], rel=0.02)
    assert counters.predictions == len(direct_preds) and counters.trips == 2
    assert agent.latest == direct_preds[-1]
    assert state["state"] == "idle" and state["last_trip"]["trip"] == direct_trips[-1].trip


def test_bad_arguments_are_clear(short_samples, tmp_path):
    with DiskQueue(tmp_path / "q.sqlite") as queue:
        src = ListSource(short_samples[:5])
        with pytest.raises(OnboardError, match="engine mode needs an engine"):
            OnboardAgent(src, MemoryUplink(), queue, mode="engine")
        with pytest.raises(OnboardError, match="use one of: engine, forward"):
            OnboardAgent(src, MemoryUplink(), queue, mode="relay")
    with pytest.raises(ValueError, match="backoff_max_s"):
        AgentSettings(backoff_initial_s=2.0, backoff_max_s=1.0)


async def test_a_rejected_message_is_moved_aside_and_the_rest_go(short_samples, tmp_path):
    uplink = MemoryUplink()
    calls = {"n": 0}
    original = uplink.send

    async def send(kind: str, vehicle_id: str, payload: bytes) -> None:
        calls["n"] += 1
        uplink.rejecting = calls["n"] == 3  # the service cannot decode the third message
        await original(kind, vehicle_id, payload)

    uplink.send = send  # type: ignore[method-assign]
    with DiskQueue(tmp_path / "q.sqlite") as queue:
        source = ListSource(short_samples[:100], pace_s=0.001)
        agent = OnboardAgent(source, uplink, queue, mode="forward", settings=FAST)
        counters = await agent.run()
        stats = queue.stats()
    assert counters.rejected == 1 and stats.rejected == 1
    assert counters.sent == 9 and counters.retried == 0  # never retried
    assert len({b.seq for b in decoded_batches(uplink)}) == 9
