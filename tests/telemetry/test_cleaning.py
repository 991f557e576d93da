"""Per-sample cleaning: values computed by hand in the comments."""

from __future__ import annotations

import math

import hypothesis.strategies as st
import pytest
from hypothesis import given, settings

from busenergy.telemetry.cleaning import ACCEPTED, DROPPED, SampleCleaner

NAN = math.nan


def push(
    c, t, v=10.0, odo=NAN, vb=600.0, ib=100.0, vd=600.0, idr=50.0, lat=51.0, lon=5.0, hdg=90.0
):
    return c.push(t, lat, lon, hdg, v, odo, vb, ib, vd, idr)


def test_energies_trapezoid_by_hand():
    c = SampleCleaner()
    push(c, 0.0, ib=100.0, idr=50.0)  # P_bat 60 kW, P_drive 30 kW
    push(c, 0.1, ib=200.0, idr=100.0)  # P_bat 120 kW, P_drive 60 kW
    # battery: 0.5 * (60e3 + 120e3) * 0.1 = 9000 J; drive: 0.5 * (30e3 + 60e3) * 0.1 = 4500 J
    assert c.battery_energy_j == pytest.approx(9000.0)
    assert c.drive_energy_j == pytest.approx(4500.0)
    assert c.aux_energy_j == pytest.approx(4500.0)
    # distance by integrating speed: 0.5 * (10 + 10) * 0.1 = 1 m
    assert c.distance_m == pytest.approx(1.0)


def test_duplicates_and_backwards_time_are_dropped_and_counted():
    c = SampleCleaner()
    assert push(c, 1.0) == ACCEPTED
    assert push(c, 1.0) == DROPPED
    assert push(c, 0.5) == DROPPED
    assert push(c, NAN) == DROPPED
    assert (c.counters.duplicate, c.counters.time_backwards, c.counters.bad_time) == (1, 1, 1)
    assert c.time_s == 1.0


def test_gps_held_through_nan_and_heading_wrapped():
    c = SampleCleaner()
    push(c, 0.0, lat=51.1, lon=5.1, hdg=370.0)
    push(c, 0.1, lat=NAN, lon=NAN, hdg=NAN)
    assert (c.lat_deg, c.lon_deg, c.heading_deg) == (51.1, 5.1, 10.0)
    assert c.counters.gps_held == 1 and c.counters.heading_held == 1 and c.repaired


@pytest.mark.parametrize("bad", [math.inf, -math.inf])
def test_infinite_values_are_held_like_nan(bad):
    """A sensor that reports inf (a division by zero upstream, a broken parser) is a missing
    value: position, heading, speed and odometer are held or integrated, the power of that
    sample is skipped, and nothing infinite reaches the state or the energies."""
    c = SampleCleaner()
    push(c, 0.0, odo=100.0, lat=51.1, lon=5.1, hdg=90.0)
    push(c, 0.1, odo=101.0, lat=51.1, lon=5.1)
    e_bat, d = c.battery_energy_j, c.distance_m
    push(c, 0.2, odo=bad, lat=bad, lon=5.2, hdg=bad, v=bad, ib=bad, idr=bad)
    assert (c.lat_deg, c.lon_deg, c.heading_deg, c.speed_m_s) == (51.1, 5.1, 90.0, 10.0)
    assert c.counters.gps_held == 1 and c.counters.heading_held == 1
    assert c.counters.speed_held == 1 and c.counters.distance_integrated == 1
    assert c.distance_m == pytest.approx(d + 1.0)  # integrated: 0.5 * (10 + 10) * 0.1
    assert c.battery_energy_j == e_bat  # the sample's power is unknown: no energy of its own
    push(c, 0.3, odo=103.0, idr=bad)  # the odometer is trusted again; drive power held
    assert c.counters.drive_power_missing == 1
    assert c.distance_m == pytest.approx(d + 2.0)
    for value in (c.battery_energy_j, c.drive_energy_j, c.aux_energy_j, c.distance_m):
        assert math.isfinite(value)


def test_gap_is_bridged_with_both_ends_and_reported():
    c = SampleCleaner(gap_s=1.0)
    for k in range(5):  # 10 Hz at 60 kW: the feed's rate is known after 4 intervals
        push(c, 0.1 * k, ib=100.0)
    assert c.typical_dt_s == pytest.approx(0.1)
    e0 = c.battery_energy_j
    push(c, 10.4, ib=0.0)  # 0 kW, 10 s later: a gap
    # mean of both ends, never one sample's power for the whole gap: 0.5*60e3*10 = 300 kJ
    assert c.gap_s == pytest.approx(10.0)
    assert c.battery_energy_j - e0 == pytest.approx(300e3)
    c.replace_gap_energy(drive_energy_j=100e3, aux_energy_j=50e3)
    assert c.battery_energy_j - e0 == pytest.approx(150e3)
    assert c.gap_energy_j == pytest.approx(150e3)
    assert c.aux_energy_j == pytest.approx(0.5 * e0 + 50e3)  # P_aux = 30 kW before the gap


@pytest.mark.parametrize("interval_s", [0.05, 0.1, 1.0, 5.0])
def test_any_rate_is_integrated_as_measured(interval_s):
    # guards issue 7: at 1 Hz and 0.2 Hz every interval was a "gap" (longer than 1 s)
    c = SampleCleaner(gap_s=1.0)
    for k in range(201):
        # jitter of +-10 % of the interval: irregular, but no gap for this feed
        t = k * interval_s + (0.1 * interval_s if k % 3 == 1 else 0.0)
        push(c, t, ib=100.0)
        assert c.gap_s == 0.0
    assert c.counters.gaps == 0
    assert c.typical_dt_s == pytest.approx(interval_s, rel=0.11)
    # trapezoid over the actual intervals: 60 kW over the whole span
    assert c.battery_energy_j == pytest.approx(60e3 * 200 * interval_s)


@pytest.mark.parametrize("interval_s", [0.1, 1.0, 5.0])
def test_gap_is_relative_to_the_feed_rate(interval_s):
    c = SampleCleaner(gap_s=1.0, gap_factor=5.0)
    for k in range(40):
        push(c, k * interval_s)
    t = 39 * interval_s
    push(c, t + 0.9 * max(5.0 * interval_s, 1.0))  # below 5 typical intervals or 1 s
    assert c.gap_s == 0.0
    t = c.time_s
    push(c, t + max(5.5 * interval_s, 1.1))  # above both: a gap
    assert c.gap_s == pytest.approx(max(5.5 * interval_s, 1.1))
    assert c.counters.gaps == 1


def test_rate_follows_a_feed_that_changes_rate():
    c = SampleCleaner()
    for k in range(100):
        push(c, 0.1 * k)
    assert c.typical_dt_s == pytest.approx(0.1)
    t = c.time_s
    for k in range(1, 130):
        push(c, t + 1.0 * k)
    # the window of 64 intervals is all 1 s now
    assert c.typical_dt_s == pytest.approx(1.0)


def test_nan_current_adds_no_energy_of_its_own():
    c = SampleCleaner()
    push(c, 0.0, ib=100.0)
    push(c, 0.1, ib=NAN)
    push(c, 0.2, ib=100.0)
    # integrated from 0.0 to 0.2 with the valid ends: 60e3 * 0.2 = 12 kJ
    assert c.battery_energy_j == pytest.approx(12e3)
    assert c.counters.power_missing == 1


def test_odometer_never_decreases_and_is_relative():
    c = SampleCleaner()
    push(c, 0.0, odo=1000.0)
    push(c, 0.1, odo=1001.0)
    push(c, 0.2, odo=1000.5)  # backwards: held
    push(c, 0.3, odo=NAN, v=10.0)  # integrated: +1 m
    push(c, 0.4, odo=1003.5)  # back: trusted again, relative to its first value
    assert c.counters.odometer_backwards == 1
    assert c.distance_m == pytest.approx(3.5)


def test_without_drivetrain_drive_and_aux_are_nan():
    c = SampleCleaner(has_drivetrain=False)
    push(c, 0.0)
    push(c, 0.1)
    assert math.isnan(c.drive_energy_j) and c.battery_energy_j == pytest.approx(6000.0)


@settings(max_examples=80, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.floats(-1.0, 2.0),
            st.one_of(st.floats(-5, 30), st.just(NAN)),
            st.one_of(st.floats(0, 1e4), st.just(NAN)),
        ),
        min_size=1,
        max_size=200,
    )
)
def test_distance_never_decreases(steps):
    """Property: whatever the time steps, speeds and odometer, distance never decreases."""
    c = SampleCleaner()
    t = 0.0
    last = 0.0
    for dt, v, odo in steps:
        t += dt
        push(c, t, v=v, odo=odo)
        assert c.distance_m >= last
        last = c.distance_m


def test_odometer_reset_continues_distance():
    """Regression: a log whose odometer restarts at 0 (a new day's file) kept distance at
    its old value for the rest of the replay (found by the evaluation end-to-end test)."""
    c = SampleCleaner()
    push(c, 0.0, odo=5000.0)
    push(c, 0.1, odo=5001.0)
    push(c, 0.2, odo=0.0)  # reset
    push(c, 0.3, odo=2.0)
    assert c.counters.odometer_resets == 1
    assert c.distance_m == pytest.approx(3.0)
