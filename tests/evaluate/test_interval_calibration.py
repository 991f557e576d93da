"""Calibrating the 90 % interval on training trips and measuring its coverage (issue 12 point 6).

Reference values: conformal order statistics by hand (rank ceil(0.95 (n + 1)) of n sorted
values, 1-based), and coverage counted by hand.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from numpy.testing import assert_allclose

from busenergy.evaluate.compare import summarise_methods
from busenergy.evaluate.interval import (
    TABLE_POINTS,
    PointCollector,
    TripPoints,
    calibrate_interval,
    coverage,
    quantile_band,
    trip_points,
)
from busenergy.records import Prediction, TripSummary


def test_quantile_band_is_the_conformal_order_statistic():
    # n = 19: rank ceil(0.95 * 20) = 19 -> the largest and the smallest
    assert quantile_band(np.arange(1.0, 20.0)) == (1.0, 19.0)
    # n = 99: rank ceil(0.95 * 100) = 95 -> 95 and (from the top) 5
    assert quantile_band(np.arange(1.0, 100.0)) == (5.0, 95.0)
    # NaNs are ignored; nothing left gives NaNs
    lo, hi = quantile_band([math.nan, 2.0, 1.0])
    assert (lo, hi) == (1.0, 2.0)
    assert all(math.isnan(v) for v in quantile_band([math.nan]))


def _trip(k: int, measured: float, projections: dict[float, float]) -> TripPoints:
    return TripPoints(
        vehicle_id="v",
        route_id="R",
        trip=f"t{k}",
        start_time=float(k),
        measured_kwh=measured,
        normative_kwh=100.0,
        points={p: (v, v * 0.95, v * 1.05) for p, v in projections.items()},
    )


def test_calibrate_interval_from_relative_errors():
    # 19 trips of 100 kWh, normative 100 kWh; the projection at 0 is 100 + k - 9 kWh
    # (k = 0..18), at every other point 100 kWh exactly: errors (100 - P) / 100
    trips = [
        _trip(k, 100.0, {0.0: 100.0 + k - 9, **{p: 100.0 for p in TABLE_POINTS[1:]}})
        for k in range(19)
    ]
    low, high = calibrate_interval(trips)
    assert len(low) == len(high) == 11
    # at 0 the extremes: P = 109 -> -9 %, P = 91 -> +9 %
    assert_allclose(low[0], -9.0, rtol=1e-12)
    assert_allclose(high[0], 9.0, rtol=1e-12)
    assert_allclose(low[1:], 0.0, atol=1e-12)
    assert_allclose(high[1:], 0.0, atol=1e-12)


def test_calibrate_interval_fills_points_no_trip_reached_and_refuses_nothing():
    trips = [_trip(k, 10.0, {0.0: 10.0 + 0.1 * k}) for k in range(5)]
    low, high = calibrate_interval(trips)
    assert low[-1] == low[0] and high[-1] == high[0]
    with pytest.raises(ValueError, match="cannot be calibrated"):
        calibrate_interval([])


def test_coverage_counts_trips_inside():
    trips = [
        TripPoints("v", "R", "a", 0.0, 10.0, 10.0, {0.0: (10.0, 9.0, 11.0)}),  # inside
        TripPoints("v", "R", "b", 1.0, 12.0, 10.0, {0.0: (10.0, 9.0, 11.0)}),  # above
        TripPoints("v", "R", "c", 2.0, 9.0, 10.0, {0.0: (10.0, 9.0, 11.0)}),  # on the edge: inside
        TripPoints("v", "R", "d", 3.0, 9.0, 10.0, {0.0: (10.0, math.nan, math.nan)}),  # no interval
    ]
    assert coverage(trips, 0.0) == pytest.approx(2 / 3)
    assert math.isnan(coverage(trips[3:], 0.0))


def test_trip_points_take_the_first_row_past_each_point():
    frame = pd.DataFrame(
        {
            "progress": [0.0, 0.05, 0.12, 0.3, 0.95],
            "projected_kwh": [10.0, 10.5, 11.0, 11.5, 12.0],
            "projected_low_kwh": [9.0, 9.5, 10.0, 11.0, 11.9],
            "projected_high_kwh": [11.0, 11.5, 12.0, 12.0, 12.1],
            "estimated_kwh": [0.0, 0.5, 1.0, 3.0, 11.0],
            "measured_kwh": [0.0, 0.5, 1.0, 3.0, 11.0],
        }
    )
    tp = trip_points(
        frame, {"trip": "x", "measured_kwh": 12.0, "normative_kwh": 8.0, "route_id": "R"}
    )
    assert tp.points[0.0] == (10.0, 9.0, 11.0)
    assert tp.points[0.1] == (11.0, 10.0, 12.0)
    assert tp.points[0.25] == (11.5, 11.0, 12.0)
    assert tp.points[0.9] == (12.0, 11.9, 12.1)
    assert all(math.isnan(v) for v in tp.points[1.0])
    assert tp.tracking_pct == 0.0
    assert_allclose(tp.error_pct(0.0), 25.0)  # (12 - 10) / 8


def _prediction(trip: str, progress: float, projected: float) -> Prediction:
    return Prediction(
        0.0, "v", "R", trip, 0.0, progress, 10.0, projected, 1.0, 1.0, 100.0, 19000.0,
        1.0, 0.0, 0.0, projected, projected, 0.5, 0.5, 0, 0.0, projected - 1.0, projected + 1.0,
    )  # fmt: skip


def test_collector_keeps_complete_trips_of_wanted_routes():
    c = PointCollector(["R"])
    c.rows([_prediction("a", 0.0, 10.0), _prediction("b", 0.0, 20.0)])
    c.rows([_prediction("a", 0.5, 10.5), _prediction("b", 0.5, 20.5)])
    done = TripSummary("v", "R", "a", 0.0, 1.0, 1.0, 10.2, 10.0, 10.5, "base", "complete")
    gone = TripSummary("v", "R", "b", 0.0, 1.0, 1.0, 20.2, 20.0, 20.5, "base", "abandoned")
    c.trips([done, gone])
    assert [t.trip for t in c.trips_points] == ["a"]
    assert c.skipped == 1
    assert c.trips_points[0].points[0.5] == (10.5, 9.5, 11.5)
    assert not c._buffers  # rows of ended trips are dropped


def test_summary_table_means_and_coverage():
    trips = [
        TripPoints("v", "R", "a", 0.0, 10.0, 10.0, {p: (11.0, 9.0, 12.0) for p in TABLE_POINTS}),
        TripPoints("v", "R", "b", 1.0, 10.0, 10.0, {p: (9.0, 8.0, 9.5) for p in TABLE_POINTS}),
    ]
    table, per_trip = summarise_methods({"ours": trips})
    row = table.iloc[0]
    assert row["trips"] == 2
    assert_allclose(row["error_pre-trip"], 10.0)  # |11 - 10| / 10 and |9 - 10| / 10
    assert_allclose(row["coverage_pre-trip"], 0.5)
    assert len(per_trip) == 2 * 6


def test_collector_leaves_out_trips_a_charger_fed():
    """A trip flagged ``charging`` (a charger fed the battery during it: CNS-130-B's
    opportunity charger) has a measured energy that is not the trip's; scoring forecasts
    against it gave errors of hundreds of % (held-out CNS-130): it is left out and counted."""
    c = PointCollector(["R"])
    c.rows([_prediction("a", 0.0, 10.0), _prediction("b", 0.0, 20.0)])
    done = TripSummary("v", "R", "a", 0.0, 1.0, 1.0, 10.2, 10.0, 10.5, "base", "complete")
    fed = TripSummary(
        "v", "R", "b", 0.0, 1.0, 1.0, -1.5, 20.0, 20.5, "base", "complete",
        flags="charging;restarted",
    )  # fmt: skip
    c.trips([done, fed])
    assert [t.trip for t in c.trips_points] == ["a"]
    assert c.charging_excluded == 1
    assert c.skipped == 0
    assert not c._buffers
