"""The display's trace recorder (:mod:`busenergy.web.recorder`), without a browser."""

from __future__ import annotations

import math

from busenergy.records import Prediction
from busenergy.web.recorder import REANCHOR_M, TraceRecorder


def _pred(vehicle_id: str, trip: str, time: float, distance: float) -> Prediction:
    return Prediction(
        time=time,
        vehicle_id=vehicle_id,
        route_id="T-A",
        trip=trip,
        distance=distance,
        progress=distance / 2000.0,
        normative_kwh=2.8,
        projected_kwh=2.8,
        measured_kwh=distance / 1000.0,
        estimated_kwh=distance / 1000.0,
        reliability=90.0,
        mass_kg=20_000.0,
        aux_gain=1.0,
        error_pct=1.0,
        deviation_pct=0.0,
        remainder_kwh=2.8,
        source_kwh=2.8,
        drive_measured_kwh=0.0,
        aux_measured_kwh=0.0,
        checks=511,
    )


def _recorder() -> TraceRecorder:
    return TraceRecorder(lambda vid: (0.0, 51.44, 5.47, 10.0), step_m=5.0, max_gap_s=2.0)


def test_each_bus_gets_its_own_trace() -> None:
    """Interleaved batches of two buses: each bus's trace holds only its own trip."""
    rec = _recorder()
    for k in range(50):
        t = 1000.0 + k
        rec.on_predictions("bus1", [_pred("bus1", "T-A-bus1-000001", t, 10.0 * k)])
        rec.on_predictions("bus3", [_pred("bus3", "T-A-bus3-000002", t + 70.0, 10.0 * k + 3.0)])
    for vid, trip in (("bus1", "T-A-bus1-000001"), ("bus3", "T-A-bus3-000002")):
        trace = rec.trace_of_vehicle(vid)
        assert trace is not None
        d = trace.to_dict()
        assert (d["vehicle_id"], d["trip"]) == (vid, trip)
        assert d["data"]["distance"][0] < 5.0  # from the trip's start
        assert len(d["data"]["distance"]) == 50
        assert rec.trace_of_trip(trip) is trace


def test_newest_point_is_kept_and_thinning_keeps_both_ends() -> None:
    rec = TraceRecorder(lambda vid: None, step_m=5.0, max_gap_s=100.0, max_points=10)
    preds = [_pred("bus1", "x", 1000.0 + 0.1 * k, 1.0 * k) for k in range(200)]
    rec.on_predictions("bus1", preds)
    trace = rec.trace_of_vehicle("bus1")
    assert trace is not None
    d = trace.to_dict()["data"]["distance"]
    assert d[0] == 0.0 and d[-1] == 199.0  # first and newest, though 199 m is < 5 m on
    assert len(d) <= 10 + 1  # thinned at 10, plus the newest (kept when asked)
    assert d == sorted(d)


def test_a_reanchored_trip_starts_its_trace_again() -> None:
    """The engine re-anchored the trip (distance back near 0): the false start is dropped."""
    rec = _recorder()
    rec.on_predictions("bus1", [_pred("bus1", "x", 1000.0 + k, 10.0 * k) for k in range(20)])
    trace = rec.trace_of_vehicle("bus1")
    assert trace is not None
    assert max(v for v in trace.to_dict()["data"]["distance"] if v is not None) > REANCHOR_M
    rec.on_predictions("bus1", [_pred("bus1", "x", 1100.0 + k, 10.0 * k) for k in range(5)])
    d = trace.to_dict()["data"]
    assert d["distance"] == [0.0, 10.0, 20.0, 30.0, 40.0]
    assert d["time"][0] == 1100.0
    assert all(math.isfinite(v) for v in d["distance"])
