"""The 90 % interval of every projection (issue 12 point 6): formula, engine, settings.

Reference values are worked by hand from the formula in busenergy.engine.interval's
docstring: low = P + |N| q_lo(p) / 100 - z s, high = P + |N| q_hi(p) / 100 + z s (P the
projection, N the normative energy), q linear between the tables' points 0, 0.1, ..., 1.0.
The kernel's equality with the per-sample
engine is in tests/engine/test_kernel.py (test_interval_*).
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from numpy.testing import assert_allclose

from busenergy.engine import EngineSettings, build_profile
from busenergy.engine.fleet import Fleet
from busenergy.engine.interval import filter_sd_kwh, projection_interval, table_share
from busenergy.errors import InputError
from busenergy.records import PREDICTION_COLUMNS, Prediction
from busenergy.routes import RouteSet
from busenergy.sim import FleetConfig, simulate_fleet, synthetic_route_pair
from busenergy.sim.cli import routes_for_geometries
from busenergy.store.memory import MemoryStore
from busenergy.telemetry.readers import table_from_frame

LOW = (-10.0, -8.0, -6.0, -5.0, -4.0, -3.0, -2.5, -2.0, -1.5, -1.0, -0.5)
HIGH = (12.0, 9.0, 7.0, 6.0, 5.0, 4.0, 3.0, 2.5, 2.0, 1.0, 0.5)


def test_table_share_is_linear_between_points_and_flat_outside():
    assert table_share(LOW, 0.0) == -10.0
    assert table_share(LOW, -0.3) == -10.0
    assert table_share(LOW, math.nan) == -10.0
    assert table_share(LOW, 1.0) == -0.5
    assert table_share(LOW, 1.7) == -0.5
    # 0.25 lies halfway between 0.2 (-6) and 0.3 (-5)
    assert_allclose(table_share(LOW, 0.25), -5.5, rtol=1e-12)
    assert_allclose(table_share(HIGH, 0.05), 10.5, rtol=1e-12)


def test_interval_formula_hand_values():
    # 20 kWh projected, 18 kWh normative, at 25 %: q_lo -5.5 %, q_hi 6.5 % of 18 kWh
    # -> 20 - 0.99 .. 20 + 1.17 kWh without the filters
    lo, hi = projection_interval(20.0, 18.0, 0.25, LOW, HIGH)
    assert_allclose((lo, hi), (19.01, 21.17), rtol=1e-12)
    # a negative normative (a regenerating direction) scales by its size
    assert_allclose(projection_interval(-1.0, -18.0, 0.25, LOW, HIGH), (-1.99, 0.17), rtol=1e-12)
    # s = sqrt((2e-4 kWh/kg)^2 * 1e6 kg^2 + (1.5 kWh)^2 * 0.04) = sqrt(0.04 + 0.09) kWh
    s = filter_sd_kwh(2e-4, 1e6, 1.5, 0.04)
    assert_allclose(s, math.sqrt(0.13), rtol=1e-12)
    lo, hi = projection_interval(20.0, 18.0, 0.25, LOW, HIGH, s, 2.0)
    assert_allclose((lo, hi), (19.01 - 2 * s, 21.17 + 2 * s), rtol=1e-12)
    assert filter_sd_kwh(0.0, 1e6, 0.0, 1.0) == 0.0


@pytest.fixture(scope="module")
def day(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("interval")
    pair = synthetic_route_pair("K", length_m=3000.0, seed=3)
    cfg = FleetConfig(routes=pair, n_buses=2, trips_per_bus_day=4, seed=11)
    tel = simulate_fleet(cfg).telemetry
    tel = tel.assign(vehicle_id=tel["vehicle_id"].astype(str), route_id=tel["route_id"].astype(str))
    routes = RouteSet(tuple(routes_for_geometries(pair, tmp / "routes.toml", 19000.0, "18m")))
    table = table_from_frame(tel)
    store = MemoryStore()
    for rid in routes.ids:
        build_profile(table, routes, rid, store)
    return table, routes, store


def _predictions(day, settings: EngineSettings) -> pd.DataFrame:
    table, routes, store = day
    fleet = Fleet(routes, store, settings, table.has_drivetrain)
    rows: list[Prediction] = []
    fleet.feed(table, on_batch=rows.extend)
    fleet.finish()
    frame = pd.DataFrame(rows, columns=list(PREDICTION_COLUMNS))
    assert len(frame) > 1000, "the case has no predictions: it tests nothing"
    return frame


def test_engine_interval_is_the_formula(day):
    # z = 0: the engine's inline interval is projection_interval of its own projection
    p = _predictions(
        day, EngineSettings(learning=False, interval_low_pct=LOW, interval_high_pct=HIGH)
    )
    expect = np.array(
        [
            projection_interval(proj, norm, prog, LOW, HIGH)
            for proj, norm, prog in zip(
                p["projected_kwh"], p["normative_kwh"], p["progress"], strict=True
            )
        ]
    )
    assert_allclose(p["projected_low_kwh"], expect[:, 0], rtol=1e-12, atol=1e-12)
    assert_allclose(p["projected_high_kwh"], expect[:, 1], rtol=1e-12, atol=1e-12)
    assert (p["projected_low_kwh"] < p["projected_kwh"]).all()
    assert (p["projected_kwh"] < p["projected_high_kwh"]).all()


def test_filter_variance_widens_both_sides_equally(day):
    plain = EngineSettings(learning=False, interval_low_pct=LOW, interval_high_pct=HIGH)
    p0 = _predictions(day, plain)
    p1 = _predictions(
        day,
        EngineSettings(
            learning=False, interval_low_pct=LOW, interval_high_pct=HIGH, interval_filter_z=1.645
        ),
    )
    assert_allclose(p1["projected_kwh"], p0["projected_kwh"], rtol=1e-12)
    below = (p0["projected_low_kwh"] - p1["projected_low_kwh"]).to_numpy()
    above = (p1["projected_high_kwh"] - p0["projected_high_kwh"]).to_numpy()
    assert_allclose(below, above, rtol=1e-9, atol=1e-12)
    assert (below >= 0.0).all()
    # the remainder still ahead carries the filters' variance mid-trip, none at the end
    mid = ((p1["progress"] > 0.3) & (p1["progress"] < 0.7)).to_numpy()
    assert (below[mid] > 0.0).all()
    done = (p1["progress"] >= 1.0).to_numpy()
    if done.any():
        assert_allclose(below[done], 0.0, atol=1e-9)


def test_interval_narrows_as_the_trip_goes_on(day):
    # the default tables narrow with progress: the width at 90 % is below 20 %'s
    p = _predictions(day, EngineSettings(learning=False))
    width = (p["projected_high_kwh"] - p["projected_low_kwh"]) / p["normative_kwh"]
    early = width[p["progress"].between(0.15, 0.25)].mean()
    late = width[p["progress"].between(0.85, 0.95)].mean()
    assert late < early


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"interval_low_pct": (1.0, 2.0)}, "must hold 11 finite values"),
        ({"interval_high_pct": (math.nan,) * 11}, "must hold 11 finite values"),
        ({"interval_low_pct": (5.0,) * 11, "interval_high_pct": (4.0,) * 11}, "must not exceed"),
        ({"interval_filter_z": -1.0}, "interval_filter_z must be finite and >= 0"),
    ],
)
def test_settings_refuse_bad_tables(change, match):
    with pytest.raises(InputError, match=match):
        EngineSettings(**change)


def test_settings_round_trip_with_lists():
    s = EngineSettings(interval_low_pct=LOW, interval_high_pct=HIGH, interval_filter_z=0.5)
    data = s.to_dict()
    data["interval_low_pct"] = list(data["interval_low_pct"])  # as JSON gives it back
    back = EngineSettings.from_dict(data)
    assert back == s
    assert isinstance(back.interval_low_pct, tuple)
