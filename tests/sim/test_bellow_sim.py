"""Simulator options for issue 12 point 2: per-trip load variation and bellow faults."""

from __future__ import annotations

import numpy as np
import pytest

from busenergy.errors import SimulationError
from busenergy.sim import FleetConfig
from busenergy.sim.faults import FaultConfig
from busenergy.sim.fleet import simulate_bus_day


@pytest.fixture(scope="module")
def plain(route_pair):
    cfg = FleetConfig(routes=route_pair, n_buses=1, trips_per_bus_day=4, seed=5)
    return cfg, simulate_bus_day(cfg, 0, 0)


def test_load_variation_changes_the_load_only_when_asked(route_pair, plain):
    cfg, base = plain
    assert all(r["load_factor"] == 1.0 and r["bellow_fault"] == "" for r in base.truth)
    varied = simulate_bus_day(
        FleetConfig(routes=route_pair, n_buses=1, trips_per_bus_day=4, seed=5,
                    load_variation=1.0),
        0,
        0,
    )  # fmt: skip
    factors = np.array([r["load_factor"] for r in varied.truth])
    assert factors.std() > 0.1 and np.all(factors > 0.0)
    # the departure load follows the factor: the most loaded trip departs fuller than the
    # least loaded one (boarding at the terminal scales with it)
    dep = np.array([r["departure_mass_kg"] for r in varied.truth])
    assert dep[np.argmax(factors)] > dep[np.argmin(factors)]
    with pytest.raises(SimulationError, match="load_variation"):
        FleetConfig(routes=route_pair, load_variation=-0.1)


@pytest.mark.parametrize("kind", ["drift", "stuck", "dead"])
def test_bellow_faults_touch_the_rear_sensor_only(route_pair, plain, kind):
    cfg, base = plain
    faults = {
        "drift": FaultConfig(bellow_drift_kpa_per_day=48.0),
        "stuck": FaultConfig(bellow_stuck=True),
        "dead": FaultConfig(bellow_dead=True),
    }[kind]
    day = simulate_bus_day(
        FleetConfig(routes=route_pair, n_buses=1, trips_per_bus_day=4, seed=5, faults=faults),
        0,
        0,
    )
    for name, col in base.columns.items():
        if name != "bellow_rear":
            assert np.array_equal(col, day.columns[name], equal_nan=True), name
    rear, true = day.columns["bellow_rear"], base.columns["bellow_rear"]
    t = day.columns["time"]
    if kind == "drift":
        # by hand: 48 kPa a day is 2 kPa an hour since the day's first sample
        np.testing.assert_allclose(rear - true, 2.0 * (t - t[0]) / 3600.0, atol=1e-9)
        off = [r["bellow_offset_kpa"] for r in day.truth]
        assert off == sorted(off) and off[0] > 0.0
    elif kind == "stuck":
        assert np.all(rear == true[0])
    else:
        assert np.all(np.isnan(rear))
    assert all(r["bellow_fault"] == kind for r in day.truth)
    # before the fault's first day nothing happens
    later = FaultConfig(**{**faults.to_dict(), "bellow_fault_day": 1})
    same = simulate_bus_day(
        FleetConfig(routes=route_pair, n_buses=1, trips_per_bus_day=4, seed=5, faults=later),
        0,
        0,
    )
    assert np.array_equal(same.columns["bellow_rear"], true)
