"""Bellow calibration and the mass filter's second measurement (issue 12 point 2, MR-7).

Reference values: the simulator's air suspension (busenergy.sim.people.bellow_pressures_kpa,
p = (axle load - unsprung) g / (bellows * area)) gives the pressures of trips of known mass.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from busenergy.estimators.base import ScalarState
from busenergy.estimators.bellows import (
    JUMP,
    NO_BELLOWS,
    STUCK,
    BellowCalibration,
    BellowParams,
    TripPressure,
    add_trip,
    bellow_mass,
    calibrate,
    trip_pressure,
)
from busenergy.estimators.kalman import measure
from busenergy.sim.people import bellow_pressures_kpa
from busenergy.sim.vehicles import get_bus_type

BUS = get_bus_type("18m")


def _trip(passengers: float, rng: np.random.Generator, n: int = 600):
    """One trip's bellow signals at a constant load, the bus moving after 100 samples."""
    speed = np.where(np.arange(n) < 100, 0.0, 8.0)
    accel = rng.normal(0.0, 0.3, n)
    kneel = np.arange(n) < 50  # kneeling at the departure stop
    f, r, m = bellow_pressures_kpa(BUS, np.full(n, passengers), accel, kneel, rng)
    return f, r, m, speed


def _history(rng, n_trips, sd_kg=300.0, slope_scale=1.0):
    """(pressure, noisy drive-train mass) pairs of trips with 0..60 passengers."""
    p, m = [], []
    for pax in rng.uniform(0, 60, n_trips):
        tp = trip_pressure(*_trip(pax, rng))
        assert tp.usable
        p.append(tp.pressure_kpa)
        m.append(19075.0 + 75.0 * pax * slope_scale + rng.normal(0.0, sd_kg))
    return tuple(p), tuple(m)


def test_trip_pressure_ignores_kneeling_and_grows_with_the_load():
    rng = np.random.default_rng(1)
    empty = trip_pressure(*_trip(0.0, rng))
    full = trip_pressure(*_trip(60.0, rng))
    assert empty.usable and full.usable
    # by hand: 60 passengers of 75 kg = 4500 kg over the bellows; per axle the pressure
    # rises by share * 4500 * 9.81 / (bellows * 0.06 m^2) / 1000; summed over 3 axles
    s = BUS.suspension
    expect = sum(
        sh * 4500.0 * 9.81 / (nb * s.bellow_area_m2) / 1000.0
        for sh, nb in zip(s.axle_share_passengers, s.bellows_per_axle, strict=True)
        if nb
    )
    assert full.pressure_kpa - empty.pressure_kpa == pytest.approx(expect, rel=0.02)


def test_dead_stuck_and_jumping_sensors_are_flagged():
    rng = np.random.default_rng(2)
    f, r, m, v = _trip(20.0, rng)
    nan = np.full_like(f, np.nan)
    assert trip_pressure(nan, nan, nan, v).problems == (NO_BELLOWS,)
    stuck = trip_pressure(f, np.full_like(r, 300.0), m, v)
    assert STUCK in stuck.problems and not stuck.usable and math.isnan(stuck.pressure_kpa)
    jumped = r.copy()
    jumped[400:] += 150.0
    assert JUMP in trip_pressure(f, jumped, m, v).problems
    # a 2-axle bus: middle all NaN is no problem
    assert trip_pressure(f, r, nan, v).usable


def test_calibration_needs_several_trips_and_learns_the_slope():
    rng = np.random.default_rng(3)
    p, m = _history(rng, 30)
    params = BellowParams()
    few = calibrate(p[: params.min_trips - 1], m[: params.min_trips - 1], params)
    assert not few.usable
    assert all(math.isnan(x) for x in bellow_mass(few, TripPressure(p[0])))
    cal = calibrate(p, m, params)
    assert cal.usable
    # the mass of 30 passengers, read from their pressure, within 2 residual spreads
    tp = trip_pressure(*_trip(30.0, rng))
    mass, var = bellow_mass(cal, tp)
    assert mass == pytest.approx(19075.0 + 75.0 * 30, abs=2 * math.sqrt(var))
    assert 150.0 < math.sqrt(var) < 600.0  # the 300 kg noise of the mass estimates
    # round trip through plain data
    again = BellowCalibration.from_dict(cal.to_dict(), params)
    assert again.intercept_kg == cal.intercept_kg and again.slope_kg_per_kpa == cal.slope_kg_per_kpa


def test_a_few_wrong_mass_estimates_do_not_tilt_the_fit():
    rng = np.random.default_rng(4)
    p, m = _history(rng, 30)
    bad = list(m)
    for i in (3, 11, 20):
        bad[i] += 8000.0  # three trips whose mass estimate went astray
    clean, robust = calibrate(p, m), calibrate(p, tuple(bad))
    assert robust.slope_kg_per_kpa == pytest.approx(clean.slope_kg_per_kpa, rel=0.15)


def test_a_drifting_sensor_resets_the_history():
    rng = np.random.default_rng(5)
    params = BellowParams()
    cal = BellowCalibration()
    for pax in rng.uniform(0, 60, 20):
        tp = trip_pressure(*_trip(pax, rng))
        cal = add_trip(cal, tp, 19075.0 + 75.0 * pax + rng.normal(0, 300.0), params)
    assert cal.usable and cal.resets == 0 and cal.n_trips == 20
    # the rear sensor now reads 60 kPa high: the same masses at higher pressures
    for pax in rng.uniform(0, 60, params.drift_trips):
        f, r, m, v = _trip(pax, rng)
        cal = add_trip(cal, trip_pressure(f, r + 60.0, m, v), 19075.0 + 75.0 * pax, params)
    assert cal.resets == 1 and cal.n_trips == params.drift_trips and not cal.usable
    # unusable trips change nothing
    assert add_trip(cal, TripPressure(math.nan, (STUCK,)), 20000.0, params) is cal


def test_measure_is_the_scalar_kalman_update():
    # by hand: P = 4e6, r = 1e6: K = 0.8, theta = 20000 + 0.8 * 1000, P = 4e6 * 1e6 / 5e6
    up = measure(ScalarState(20000.0, 4e6), 21000.0, 1e6)
    assert up.gain == pytest.approx(0.8)
    assert up.state.theta == pytest.approx(20800.0)
    assert up.state.p == pytest.approx(8e5)
    assert up.innovation == pytest.approx(1000.0)
    # no bellow mass: nothing changes
    same = measure(ScalarState(20000.0, 4e6), math.nan, 1e6)
    assert same.state == ScalarState(20000.0, 4e6) and same.gain == 0.0
