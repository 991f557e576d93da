"""Service-day simulation: energy balance, consistency, bounds, determinism, faults."""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
import pytest
from numpy.testing import assert_allclose

from busenergy.routes.config import Zone
from busenergy.sim import (
    TELEMETRY_COLUMNS,
    TRUTH_COLUMNS,
    FaultConfig,
    FleetConfig,
    simulate_fleet,
    write_outputs,
)
from busenergy.sim.fleet import simulate_bus_day
from busenergy.sim.synthetic import synthetic_route_pair


@pytest.fixture(scope="module")
def bus_day(small_config):
    return simulate_bus_day(small_config, 0, 0)


def test_columns_exact_and_truth_separate(small_result):
    tel, truth = small_result.telemetry, small_result.truth
    assert tuple(tel.columns) == TELEMETRY_COLUMNS
    assert tuple(truth.columns) == TRUTH_COLUMNS
    assert not set(truth.columns) & (set(tel.columns) - {"vehicle_id", "route_id"})
    assert len(truth) == 2 * 4
    # time order per vehicle; odometer never decreases
    for _, g in tel.groupby("vehicle_id", observed=True):
        assert np.all(np.diff(g["time"].to_numpy()) > 0)
        assert np.all(np.diff(g["distance"].to_numpy()) >= 0)


def test_energy_balance_per_sample_and_trip(bus_day):
    en = bus_day.energy
    p_bat = en.battery.voltage_v * en.battery.current_a
    p_drive = en.drive_voltage_v * en.drive_current_a
    assert_allclose(p_bat, en.battery.power_w, rtol=1e-12, atol=1e-6)  # V*I == P
    assert_allclose(p_drive, en.drive.drive_power_w, rtol=1e-12, atol=1e-6)
    not_charging = en.battery.charge_power_w == 0
    assert_allclose((p_bat - p_drive)[not_charging], en.aux.total_w[not_charging], atol=1e-6)
    for row in bus_day.truth:
        assert row["battery_kwh"] == pytest.approx(row["drive_kwh"] + row["aux_kwh"], rel=1e-9)
    # the same from the telemetry columns of one trip
    c = bus_day.columns
    r = bus_day.timeline.trips[1]
    sl = slice(r.start_index, r.end_index)
    e_bat = (c["battery_voltage"][sl] * c["battery_current"][sl]).sum() * 0.1 / 3.6e6
    assert e_bat == pytest.approx(bus_day.truth[1]["battery_kwh"], rel=1e-9)


def test_physical_bounds(bus_day):
    tl, en = bus_day.timeline, bus_day.energy
    assert tl.accel_m_s2.max() <= 2.0 and tl.accel_m_s2.min() >= -2.0
    assert 0.0 <= en.battery.soc_pct.min() and en.battery.soc_pct.max() <= 100.0
    assert np.abs(en.battery.current_a).max() < 1000.0
    assert 500.0 < en.battery.voltage_v.min() and en.battery.voltage_v.max() < 900.0
    aux = en.aux.total_w
    assert 2e3 < np.percentile(aux, 1) and np.percentile(aux, 99) < 3e4
    # speed within 1.1 x the limit on the scheduled routes
    c = bus_day.columns
    for tr, geom in zip(bus_day.timeline.trips, (r for r in _routes(bus_day)), strict=False):
        sl = slice(tr.start_index, tr.end_index)
        s = c["distance"][sl] - c["distance"][tr.start_index]
        lim = np.interp(s, geom.distance_m, geom.speed_limit_m_s)
        assert np.all(c["speed"][sl] <= 1.1 * lim + 1e-9)


def _routes(bus_day):
    a, b = synthetic_route_pair("T1", length_m=3000.0, seed=3)
    return [a, b, a, b]


def test_trips_start_and_end_at_standstill_in_zones(bus_day, route_pair):
    c, tl = bus_day.columns, bus_day.timeline
    for tr in tl.trips:
        geom = route_pair[0] if tr.route_id.endswith("A") else route_pair[1]
        i0, i1 = tr.start_index, tr.end_index
        assert np.all(c["speed"][i0 - 50 : i0] == 0)  # a layover before departure
        assert c["speed"][i0 + 20] > 0
        assert np.all(c["speed"][i1 : i1 + 20] == 0)  # standstill at the last stop
        start = Zone(float(geom.lat_deg[0]), float(geom.lon_deg[0]), float(geom.heading_deg[0]))
        stop = Zone(float(geom.lat_deg[-1]), float(geom.lon_deg[-1]), float(geom.heading_deg[-1]))
        assert (
            sum(
                start.contains(c["lat"][k], c["lon"][k], c["heading"][k])
                for k in range(i0 - 10, i0)
            )
            >= 2
        )
        assert (
            sum(
                stop.contains(c["lat"][k], c["lon"][k], c["heading"][k]) for k in range(i1, i1 + 10)
            )
            >= 2
        )
        # route id set during the trip
        assert np.all(c["route_id"][i0:i1] >= 0)
    # deadhead from the depot has no route id
    assert c["route_id"][0] == -1


def test_charging_at_terminals(bus_day):
    en, tl = bus_day.energy, bus_day.timeline
    chg = en.battery.charge_power_w > 0
    assert chg.any()
    assert np.all(tl.speed_m_s[chg] == 0)
    assert np.all(en.battery.current_a[chg & (en.battery.charge_power_w > en.aux.total_w)] < 0)
    for tr in tl.trips:
        assert not chg[tr.start_index : tr.end_index].any()


def test_12m_has_no_middle_bellow(route_pair):
    cfg = FleetConfig(routes=route_pair, n_buses=1, trips_per_bus_day=2, bus_type="12m", seed=2)
    tel = simulate_fleet(cfg).telemetry
    assert tel["bellow_middle"].isna().all()
    assert tel["bellow_front"].between(150, 700).all()


def test_same_seed_same_bytes(route_pair, tmp_path):
    cfg = FleetConfig(routes=route_pair, n_buses=1, trips_per_bus_day=2, seed=7)
    a = write_outputs(simulate_fleet(cfg), tmp_path / "a")
    b = write_outputs(simulate_fleet(cfg), tmp_path / "b")
    for k in ("telemetry.csv", "truth.csv"):
        assert a[k].read_bytes() == b[k].read_bytes()
    other = write_outputs(simulate_fleet(dataclasses.replace(cfg, seed=8)), tmp_path / "c")
    assert other["telemetry.csv"].read_bytes() != a["telemetry.csv"].read_bytes()
    pq = pd.read_parquet(a["telemetry.parquet"])
    assert list(pq.columns) == list(TELEMETRY_COLUMNS)
    csv = pd.read_csv(a["telemetry.csv"])
    assert len(csv) == len(pq)
    assert csv["route_id"].isna().any() and (csv["route_id"] == "T1-A").any()


def test_no_faults_by_default(small_result):
    tel = small_result.telemetry
    assert not tel["battery_current"].isna().any()
    assert not small_result.truth["diverted"].any()
    for _, g in tel.groupby("vehicle_id", observed=True):
        dt = np.diff(g["time"].to_numpy())
        assert dt.min() > 0.06 and dt.max() < 0.14  # 10 Hz with a few ms of jitter


def test_faults_when_asked(route_pair):
    faults = FaultConfig(
        hz20_stretches=2,
        duplicate_fraction=0.01,
        time_gaps=2,
        time_gap_s=20.0,
        nan_current_runs=3,
        drop_drive_columns=True,
        diverted_trips=1,
    )
    cfg = FleetConfig(routes=route_pair, n_buses=1, trips_per_bus_day=4, seed=3, faults=faults)
    res = simulate_fleet(cfg)
    tel = res.telemetry
    assert "drive_voltage" not in tel and "drive_current" not in tel
    assert tel["battery_current"].isna().sum() >= 40
    dt = np.diff(tel["time"].to_numpy())
    assert (np.abs(dt - 0.05) < 0.01).sum() >= 500  # 20 Hz stretches
    assert (dt == 0).sum() > 0  # duplicated rows
    assert (dt > 15.0).sum() >= 1  # gaps
    assert res.truth["diverted"].sum() == 1
    # the diverted trip never comes near its stop zone
    row = res.truth[res.truth["diverted"]].iloc[0]
    geom = route_pair[0] if row["route_id"].endswith("A") else route_pair[1]
    sel = (tel["time"] >= row["start_time"]) & (tel["time"] <= row["end_time"])
    stop = Zone(float(geom.lat_deg[-1]), float(geom.lon_deg[-1]), float(geom.heading_deg[-1]))
    trip = tel[sel]
    assert not any(
        stop.contains(la, lo, h)
        for la, lo, h in zip(trip["lat"], trip["lon"], trip["heading"], strict=True)
    )
