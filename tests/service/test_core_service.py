"""FleetService in process: the live core gives replay's numbers, in order, each sample once.

The batches here are built by hand (one second of samples each), so these tests check the
core alone; the transports' own tests send the same through NATS, MQTT and HTTP.
"""

from __future__ import annotations

import math
import random

import numpy as np
import pandas as pd
import pytest

from busenergy.engine import EngineSettings, build_profile, replay
from busenergy.records import SAMPLE_FIELDS, Sample, TelemetryBatch
from busenergy.service import FleetService, Outcome, ServiceSettings
from busenergy.store.memory import MemoryStore
from busenergy.telemetry.readers import table_from_frame
from tests.synth import make_day, route_set


class Clock:
    def __init__(self) -> None:
        self.now = 1_000.0

    def __call__(self) -> float:
        return self.now


def batches_of(frame: pd.DataFrame, boot: str = "boot-1") -> list[TelemetryBatch]:
    """One batch per whole second of sample time, seq 0, 1, 2, ..."""
    cols = [c for c in SAMPLE_FIELDS if c in frame.columns]
    rows = frame[cols].to_dict("records")
    out: list[TelemetryBatch] = []
    current: list[Sample] = []
    second = None
    for r in rows:
        s = Sample(
            **{
                k: (v if not (isinstance(v, float) and math.isnan(v)) else math.nan)
                for k, v in r.items()
            }
        )
        sec = math.floor(s.time)
        if second is not None and sec != second:
            out.append(TelemetryBatch(s.vehicle_id, boot, len(out), tuple(current)))
            current = []
        second = sec
        current.append(s)
    out.append(TelemetryBatch(current[0].vehicle_id, boot, len(out), tuple(current)))
    return out


@pytest.fixture(scope="module")
def setup():
    day = make_day(n_trips=4, seed=5)
    routes = route_set()
    base = MemoryStore()
    build_profile(table_from_frame(day), routes, "T-A", base)
    build_profile(table_from_frame(day), routes, "T-B", base)
    return day, routes, base


def fresh_store(base: MemoryStore) -> MemoryStore:
    return MemoryStore(profiles=dict(base.profiles))


def replay_trips(setup) -> pd.DataFrame:
    day, routes, base = setup
    return replay(table_from_frame(day), routes, fresh_store(base), EngineSettings()).trips


def live_trips(service: FleetService) -> pd.DataFrame:
    return pd.DataFrame([t.to_dict() for t in service.trips()])


def assert_same_trips(live: pd.DataFrame, ref: pd.DataFrame) -> None:
    assert list(live["trip"]) == list(ref["trip"])
    for col in ("start_time", "end_time", "distance_m", "measured_kwh", "final_projected_kwh"):
        np.testing.assert_allclose(live[col], ref[col], rtol=1e-12, atol=0, err_msg=col)
    assert list(live["status"]) == list(ref["status"])


def test_in_order_batches_give_replay_numbers(setup):
    day, routes, base = setup
    service = FleetService(routes, fresh_store(base), clock=Clock())
    for b in batches_of(day):
        assert service.submit(b) is Outcome.ACCEPTED
    assert service.health()["samples_processed"] == len(day)
    assert_same_trips(live_trips(service), replay_trips(setup))


def test_duplicates_and_reordering_within_the_window_change_nothing(setup):
    day, routes, base = setup
    clock = Clock()
    service = FleetService(routes, fresh_store(base), clock=clock)
    batches = batches_of(day)
    rng = random.Random(4)
    sent = []
    # shuffle within blocks of 5 and send about one batch in ten twice
    for i in range(0, len(batches), 5):
        block = batches[i : i + 5]
        rng.shuffle(block)
        for b in block:
            sent.append(b)
            if rng.random() < 0.1:
                sent.append(b)
    outcomes = [service.submit(b) for b in sent]
    assert outcomes.count(Outcome.DUPLICATE) == len(sent) - len(batches)
    assert Outcome.LATE not in outcomes
    assert_same_trips(live_trips(service), replay_trips(setup))


def test_a_missing_batch_is_given_up_after_the_wait_and_set_aside_when_late(setup):
    day, routes, base = setup
    clock = Clock()
    settings = ServiceSettings()
    service = FleetService(routes, fresh_store(base), settings=settings, clock=clock)
    batches = batches_of(day)[:400]
    held_back = batches[200]
    for b in batches[:200]:
        service.submit(b)
    assert service.submit(batches[201]) is Outcome.BUFFERED
    before = service.health()["samples_processed"]
    clock.now += settings.order.wait_s + 0.1
    service.tick()  # gives up waiting for seq 200
    assert service.health()["samples_processed"] == before + len(batches[201].samples)
    assert service.submit(held_back) is Outcome.LATE
    assert list(service.set_aside) == [held_back]
    assert service.metrics.value("busenergy_skipped_batches_total") == 1.0


def test_a_new_boot_restarts_the_sequence_and_old_boots_are_late(setup):
    day, routes, base = setup
    service = FleetService(routes, fresh_store(base), clock=Clock())
    first = batches_of(day.iloc[:3000], boot="a")
    second = batches_of(day.iloc[3000:6000], boot="b")
    for b in first:
        service.submit(b)
    assert service.submit(second[0]) is Outcome.ACCEPTED  # seq 0 again, new boot
    assert service.submit(first[-1]) is Outcome.LATE


def test_stop_stores_the_running_trip_as_abandoned_with_its_data(setup):
    day, routes, base = setup
    store = fresh_store(base)
    service = FleetService(routes, store, clock=Clock())
    batches = batches_of(day)
    i = 0
    while service.vehicle("bus1") is None or service.vehicle("bus1").state != "on_trip":
        service.submit(batches[i])
        i += 1
    for b in batches[i : i + 60]:  # a minute into the trip
        service.submit(b)
    status = service.vehicle("bus1")
    assert status.state == "on_trip" and status.prediction is not None
    ended = service.stop()
    assert [t.status for t in ended] == ["abandoned"]
    assert "stream_ended" in ended[0].flags
    assert store.trips[-1].trip == status.trip
    assert ended[0].measured_kwh == pytest.approx(status.prediction.measured_kwh, rel=0.02)


def test_stale_after_silence_and_fresh_again(setup):
    day, routes, base = setup
    clock = Clock()
    service = FleetService(
        routes, fresh_store(base), settings=ServiceSettings(stale_after_s=5.0), clock=clock
    )
    batches = batches_of(day)
    service.submit(batches[0])
    assert service.vehicle("bus1").stale is False
    clock.now += 6.0
    assert service.vehicle("bus1").stale is True
    assert service.health()["vehicles_stale"] == 1
    service.submit(batches[1])
    assert service.vehicle("bus1").stale is False
