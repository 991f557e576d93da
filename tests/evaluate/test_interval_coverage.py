"""The interval's coverage on a held-out simulated set (issue 12 point 6), end to end.

Training: a small route pair (3 km) with 3 buses x 8 trips, seed 21; held out: another
seed (22), another season (July against January) and 3 buses: the comparison calibrates
the interval on the training trips and measures, on the held-out ones, the share whose
final energy fell inside it. With a few dozen trips the coverage is coarse, so the test
asks for the nominal 90 % within a wide margin in the second half of the trip (where the
season is already learned by the filters) and that the interval is not trivially wide;
a wrong sign or a missing table in the interval formula drops it far below.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from busenergy.evaluate.compare import run_comparison
from busenergy.evaluate.interval import coverage
from busenergy.routes import RouteSet
from busenergy.sim import FleetConfig, simulate_fleet, synthetic_route_pair
from busenergy.sim.cli import routes_for_geometries
from busenergy.telemetry.readers import TelemetryTable, table_from_frame

pytestmark = pytest.mark.slow


def _day(pair, seed: int, date: str) -> TelemetryTable:
    cfg = FleetConfig(
        routes=pair, n_buses=3, trips_per_bus_day=8, seed=seed, start_date=date, n_days=1
    )
    tel = simulate_fleet(cfg).telemetry
    tel = tel.assign(vehicle_id=tel["vehicle_id"].astype(str), route_id=tel["route_id"].astype(str))
    return table_from_frame(tel)


def test_held_out_coverage_and_width(tmp_path):
    from busenergy.engine import EngineSettings

    pair = synthetic_route_pair("K", length_m=3000.0, seed=3)
    routes = RouteSet(tuple(routes_for_geometries(pair, tmp_path / "routes.toml", 19000.0, "18m")))
    train = TelemetryTable.concat([_day(pair, 21, "2026-01-13"), _day(pair, 23, "2026-01-14")])
    held = _day(pair, 22, "2026-07-15")
    result = run_comparison(train, held, routes, routes.ids, tmp_path / "cmp", EngineSettings())
    ours = result.held_out["ours"]
    assert len(ours) >= 20, "too few held-out trips to measure coverage"
    late = [coverage(ours, p) for p in (0.5, 0.75, 0.9)]
    assert all(math.isfinite(c) for c in late)
    assert np.mean(late) >= 0.7, late
    # not trivially wide: the calibrated band at 50 % is within +/- 15 % of the projection
    half = 5
    assert result.interval_high_pct[half] - result.interval_low_pct[half] < 30.0
    # and the fixed planner's band is scored too, the source's is not
    assert math.isnan(coverage(result.held_out["source"], 0.5))
    assert math.isfinite(coverage(result.held_out["fixed"], 0.0))
