"""The event hub (busenergy.service.hub): filters, thinning, resume, slow subscribers."""

from __future__ import annotations

import math

import pytest

from busenergy.records import Prediction, TripSummary
from busenergy.service.hub import EventHub


def pred(vehicle_id: str, time_s: float, route_id: str = "T-A") -> Prediction:
    nan = math.nan
    return Prediction(
        time_s, vehicle_id, route_id, "trip-1", 0.0, 0.0, 1.0, 1.0, 0.0, 0.0,
        0.0, 19000.0, 1.0, nan, nan, nan, nan, nan, nan, 0,
    )  # fmt: skip


def trip(vehicle_id: str, route_id: str = "T-A") -> TripSummary:
    return TripSummary(
        vehicle_id, route_id, "trip-1", 0.0, 100.0, 1000.0, 2.0, 2.1, 2.05, "base", "complete"
    )


def drain(sub) -> list:
    out = []
    while not sub.queue.empty():
        item = sub.queue.get_nowait()
        if item is None:
            out.append(None)
            break
        out.append(item)
    return out


async def test_events_get_increasing_ids_and_reach_every_subscriber():
    hub = EventHub()
    a, b = hub.subscribe(), hub.subscribe()
    hub.publish("prediction", pred("bus1", 1.0))
    hub.publish("trip", trip("bus1"))
    for sub in (a, b):
        got = drain(sub)
        assert [(e.id, e.kind) for e in got] == [(1, "prediction"), (2, "trip")]
    assert hub.last_id == 2


async def test_filters_by_vehicle_route_and_kind():
    hub = EventHub()
    by_vehicle = hub.subscribe(vehicle_ids=["bus2"])
    by_route = hub.subscribe(route_ids=["T-B"])
    trips_only = hub.subscribe(kinds=["trip"])
    hub.publish("prediction", pred("bus1", 1.0, "T-A"))
    hub.publish("prediction", pred("bus2", 1.0, "T-A"))
    hub.publish("prediction", pred("bus3", 1.0, "T-B"))
    hub.publish("trip", trip("bus3", "T-B"))
    assert [e.vehicle_id for e in drain(by_vehicle)] == ["bus2"]
    assert [(e.kind, e.vehicle_id) for e in drain(by_route)] == [
        ("prediction", "bus3"),
        ("trip", "bus3"),
    ]
    assert [e.kind for e in drain(trips_only)] == ["trip"]


async def test_unknown_kind_and_negative_interval_are_refused():
    hub = EventHub()
    with pytest.raises(ValueError, match="unknown event kinds"):
        hub.subscribe(kinds=["position"])
    with pytest.raises(ValueError, match="min_interval_s"):
        hub.subscribe(min_interval_s=-1.0)


async def test_thinning_keeps_one_prediction_per_bus_per_interval_and_every_trip():
    hub = EventHub()
    sub = hub.subscribe(min_interval_s=1.0)
    for k in range(25):  # 10 Hz for 2.5 s, two buses
        for vid in ("bus1", "bus2"):
            hub.publish("prediction", pred(vid, 100.0 + 0.1 * k))
    hub.publish("trip", trip("bus1"))
    got = drain(sub)
    times = {vid: [e.data.time for e in got if e.vehicle_id == vid and e.kind == "prediction"]
             for vid in ("bus1", "bus2")}  # fmt: skip
    for vid in ("bus1", "bus2"):
        # sample times 100.0, 101.0, 102.0 (float steps of 0.1: 1.0 apart within 1e-9)
        assert times[vid] == pytest.approx([100.0, 101.0, 102.0], abs=0.11)
    assert got[-1].kind == "trip"


async def test_resume_replays_the_ring_after_the_last_id_seen():
    hub = EventHub(ring_size=100)
    for k in range(10):
        hub.publish("prediction", pred("bus1" if k % 2 else "bus2", float(k)))
    sub = hub.subscribe(vehicle_ids=["bus1"], last_event_id=4)
    got = drain(sub)
    assert [e.id for e in got] == [6, 8, 10]
    assert not sub.gap
    hub.publish("prediction", pred("bus1", 11.0))
    assert [e.id for e in drain(sub)] == [11]


async def test_resume_older_than_the_ring_reports_a_gap():
    hub = EventHub(ring_size=5)
    for k in range(20):
        hub.publish("prediction", pred("bus1", float(k)))
    sub = hub.subscribe(last_event_id=3)
    assert sub.gap
    assert [e.id for e in drain(sub)] == [16, 17, 18, 19, 20]
    assert not hub.subscribe(last_event_id=15).gap


async def test_a_slow_subscriber_is_closed_and_the_others_go_on():
    hub = EventHub(queue_size=3)
    slow, fast = hub.subscribe(), hub.subscribe()
    for k in range(10):
        hub.publish("prediction", pred("bus1", float(k)))
        drain(fast)  # keeps up
    assert slow.overflowed and slow not in hub.subscriptions
    assert not fast.overflowed and fast in hub.subscriptions
    assert hub.overflowed_total == 1
    got = drain(slow)
    assert got[-1] is None  # the end marker: the stream ends, the client reconnects


async def test_get_times_out_with_none_and_close_ends_every_subscription():
    hub = EventHub()
    sub = hub.subscribe()
    assert await sub.get(0.01) is None
    hub.close()
    with pytest.raises(StopAsyncIteration):
        await sub.get(0.1)
    assert hub.subscriptions == []
