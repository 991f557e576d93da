"""The battery-only aux/drive split at standstills (issue 8, busenergy.engine.split)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from busenergy.engine import EngineSettings
from busenergy.engine.replay import cut_trips
from busenergy.engine.split import battery_only_aux_j
from busenergy.routes import RouteSet
from busenergy.sim import FleetConfig, simulate_fleet, synthetic_route_pair
from busenergy.sim.cli import routes_for_geometries
from busenergy.telemetry.readers import table_from_frame


def test_no_standstill_yet_counts_all_as_drive():
    assert battery_only_aux_j(120.0, 0.0, 0.0, 0.0) == 0.0


def test_standstill_energy_plus_its_power_over_the_moving_time():
    # 30 s standing used 300 kJ (10 kW); 90 s moving at that power: 900 kJ more
    assert battery_only_aux_j(120.0, 3.0e5, 30.0, 0.0) == pytest.approx(1.2e6)


def test_the_recorded_aux_energy_never_falls():
    # a lower standstill power later (or charging while standing) cannot undo what was
    # recorded
    assert battery_only_aux_j(200.0, 1.0e5, 40.0, 9.0e5) == 9.0e5
    assert battery_only_aux_j(200.0, -5.0e5, 40.0, 2.0e5) == 2.0e5


@pytest.fixture(scope="module")
def day(tmp_path_factory):
    tmp: Path = tmp_path_factory.mktemp("split")
    pair = synthetic_route_pair("K", length_m=3000.0, seed=3)
    cfg = FleetConfig(routes=pair, n_buses=2, trips_per_bus_day=4, seed=5)
    tel = simulate_fleet(cfg).telemetry
    tel = tel.assign(vehicle_id=tel["vehicle_id"].astype(str), route_id=tel["route_id"].astype(str))
    routes = RouteSet(tuple(routes_for_geometries(pair, tmp / "routes.toml", 19000.0, "18m")))
    return tel, routes


def _aux_by_trip(table, routes, settings):
    out = {}
    for rid in routes.ids:
        records, _ = cut_trips(table, routes, rid, settings)
        for r in records:
            out[(r.vehicle_id, round(float(r.time_s[0]) + 0.0, 1), r.trip_id)] = (
                float(r.aux_energy_j[-1]) / 3.6e6,
                float(r.battery_energy_j[-1]) / 3.6e6,
            )
    return out


def test_split_of_battery_only_trips_tracks_the_measured_aux_energy(day):
    tel, routes = day
    measured = _aux_by_trip(table_from_frame(tel), routes, EngineSettings())
    battery_only = table_from_frame(tel.drop(columns=["drive_voltage", "drive_current"]))
    assert not battery_only.has_drivetrain
    split = _aux_by_trip(battery_only, routes, EngineSettings(battery_only_split=True))
    unsplit = _aux_by_trip(battery_only, routes, EngineSettings())
    assert sorted(split) == sorted(measured) and len(measured) >= 6
    est = np.array([split[k][0] for k in sorted(measured)])
    true = np.array([measured[k][0] for k in sorted(measured)])
    battery = np.array([split[k][1] for k in sorted(measured)])
    np.testing.assert_allclose(battery, [measured[k][1] for k in sorted(measured)], rtol=1e-6)
    assert (true > 0.05 * battery).all(), "the case has too little aux energy to test"
    # per trip within 25 % of the drive-train columns' aux energy, on average within 10 %
    # (standstills carry the door-open load: the split overstates it a little)
    assert np.all(np.abs(est / true - 1.0) < 0.25), (est, true)
    assert abs(est.mean() / true.mean() - 1.0) < 0.10, (est.mean(), true.mean())
    # without the split all of the battery energy is drive
    assert all(v[0] == 0.0 for v in unsplit.values())


def test_split_setting_is_validated():
    from busenergy.errors import InputError

    with pytest.raises(InputError, match="battery_only_split"):
        EngineSettings(battery_only_split="yes")  # type: ignore[arg-type]
    assert not math.isnan(float(EngineSettings(battery_only_split=True).battery_only_half_share))


def _charge_inside_a_trip(tel, routes):
    """The telemetry with a charger feeding 150 A into a standstill inside a trip."""
    from busenergy.engine.fleet import Fleet
    from busenergy.engine.replay import feed_stream

    fleet = Fleet(routes, None, EngineSettings(learning=False), True)
    feed_stream(table_from_frame(tel), fleet)
    trip = next(t for t in fleet.drain_trips() if t.status == "complete")
    bus = tel["vehicle_id"] == trip.vehicle_id
    inside = (tel["time"] > trip.start_time + 30.0) & (tel["time"] < trip.end_time - 30.0)
    standing = (tel["speed"] == 0.0) & bus & inside
    idx = np.flatnonzero(standing.to_numpy())
    # the first run of at least 50 consecutive standing samples
    runs = np.split(idx, np.flatnonzero(np.diff(idx) != 1) + 1)
    run = next(r for r in runs if len(r) >= 50)
    out = tel.copy()
    col = out.columns.get_loc("battery_current")
    out.iloc[run[5:-5], col] = -150.0
    return out, trip


def test_charging_inside_a_trip_is_flagged_and_not_learned_from(day):
    from busenergy.engine.fleet import Fleet
    from busenergy.engine.replay import build_profile, feed_stream
    from busenergy.evaluate.guarantee import trip_errors
    from busenergy.store.memory import MemoryStore

    tel, routes = day
    clean = table_from_frame(tel)
    charged, target = _charge_inside_a_trip(tel, routes)
    for table, expect in ((clean, 0), (table_from_frame(charged), 1)):
        store = MemoryStore()
        for rid in routes.ids:
            build_profile(clean, routes, rid, store)
        saved: dict = {}
        save_trip = store.save_trip

        def save(summary, profile, save_trip=save_trip, saved=saved):
            saved[summary.trip] = profile
            return save_trip(summary, profile)

        store.save_trip = save  # type: ignore[method-assign]
        fleet = Fleet(routes, store, EngineSettings(), True)
        rows: list = []
        feed_stream(table, fleet, on_batch=rows.extend)
        trips = fleet.drain_trips()
        flagged = [t for t in trips if "charging" in t.flags.split(";")]
        # regeneration while stopping never reads as charging: only the injected one
        assert len(flagged) == expect, [t.flags for t in trips]
        if expect:
            assert flagged[0].start_time == target.start_time
            assert flagged[0].measured_kwh < target.measured_kwh
            # not learned from: no trip profile stored for it
            assert "trip_data_unhealthy" not in flagged[0].flags
            assert saved[flagged[0].trip] is None
            assert sum(p is not None for p in saved.values()) == len(trips) - 1
            frame = pd.DataFrame([t.to_dict() for t in trips])
            preds = pd.DataFrame([p.to_dict() for p in rows if p is not None])
            errors = trip_errors(frame, preds)
            assert errors.attrs["charging_excluded"] == 1
            assert flagged[0].trip not in set(errors["trip"])
