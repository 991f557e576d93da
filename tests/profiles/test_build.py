"""Tests of busenergy.profiles.build (trip profiles, averaging, base and updated profiles)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from busenergy.errors import ProfileError
from busenergy.profiles import (
    RmseCurve,
    RouteProfile,
    TripRecord,
    average_profiles,
    build_base_profile,
    distance_grid,
    rmse_curve,
    trip_profile,
    updated_profile,
)
from busenergy.profiles.build import MIN_GRID_STEPS

M0 = 19000.0


def make_record(
    length_m: float = 1000.0,
    speed_m_s: float = 10.0,
    dt_s: float = 0.1,
    rci_m_s2: float | np.ndarray = 0.5,
    mass_kg: float = M0,
    aux_w: float = 5000.0,
    stop_at_m: float | None = None,
    stop_s: float = 0.0,
    trip_id: str = "t1",
    route_id: str = "401-A",
) -> TripRecord:
    """A trip at constant speed, optionally with one standstill, sampled every dt_s.

    Drive energy = mass * integral RCI ds (RCI constant or one value per sample step),
    aux energy = aux_w * time, battery = drive + aux.
    """
    n_move = int(round(length_m / (speed_m_s * dt_s)))
    d = np.arange(n_move + 1) * speed_m_s * dt_s
    t = np.arange(n_move + 1) * dt_s
    if stop_at_m is not None:
        i = int(np.searchsorted(d, stop_at_m))
        n_stop = int(round(stop_s / dt_s))
        d = np.concatenate((d[: i + 1], np.full(n_stop, d[i]), d[i + 1 :]))
        t = np.arange(d.size) * dt_s
    rci = np.broadcast_to(np.asarray(rci_m_s2, dtype=float), (d.size - 1,))
    drive = np.concatenate(([0.0], np.cumsum(rci * np.diff(d)))) * mass_kg
    aux = aux_w * t
    return TripRecord(
        time_s=t,
        distance_m=d,
        drive_energy_j=drive,
        aux_energy_j=aux,
        battery_energy_j=drive + aux,
        route_id=route_id,
        vehicle_id="bus-1",
        trip_id=trip_id,
        mass_kg=mass_kg,
    )


# ---------------------------------------------------------------- TripRecord
def test_trip_record_validates() -> None:
    good = make_record()
    kwargs = dict(
        time_s=good.time_s,
        distance_m=good.distance_m,
        drive_energy_j=good.drive_energy_j,
        aux_energy_j=good.aux_energy_j,
        battery_energy_j=good.battery_energy_j,
        route_id="401-A",
        vehicle_id="bus-1",
        trip_id="t1",
        mass_kg=M0,
    )
    with pytest.raises(ProfileError, match="distance_m decreases"):
        TripRecord(**{**kwargs, "distance_m": good.distance_m[::-1].copy()})  # type: ignore[arg-type]
    with pytest.raises(ProfileError, match=r"aux_energy_j has shape \(3,\)"):
        TripRecord(**{**kwargs, "aux_energy_j": np.zeros(3)})  # type: ignore[arg-type]
    with pytest.raises(ProfileError, match="starts at 5.0, not 0.*since_start"):
        TripRecord(**{**kwargs, "time_s": good.time_s + 5.0})  # type: ignore[arg-type]
    with pytest.raises(ProfileError, match="mass_kg must be finite and > 0"):
        TripRecord(**{**kwargs, "mass_kg": 0.0})  # type: ignore[arg-type]
    shifted = TripRecord.since_start(**{**kwargs, "time_s": good.time_s + 5.0})  # type: ignore[arg-type]
    assert_allclose(shifted.time_s, good.time_s, atol=1e-12)


def test_trip_record_health_names_problems() -> None:
    r = make_record()
    assert r.health() == []
    bad_drive = r.drive_energy_j.copy()
    bad_drive[3] = np.nan
    nan_rec = TripRecord.since_start(
        time_s=r.time_s, distance_m=r.distance_m, drive_energy_j=bad_drive,
        aux_energy_j=r.aux_energy_j, battery_energy_j=r.battery_energy_j,
        route_id="401-A", vehicle_id="bus-1", trip_id="nan", mass_kg=M0,
    )  # fmt: skip
    assert nan_rec.health() == ["drive_energy_j has NaN or infinite values"]
    zero = TripRecord.since_start(
        time_s=r.time_s, distance_m=r.distance_m, drive_energy_j=r.drive_energy_j,
        aux_energy_j=r.aux_energy_j, battery_energy_j=np.zeros_like(r.time_s),
        route_id="401-A", vehicle_id="bus-1", trip_id="zero", mass_kg=M0,
    )  # fmt: skip
    assert zero.health() == ["measured trip energy (battery_energy_j[-1]) is zero"]
    with pytest.raises(ProfileError, match="trip 'zero' of vehicle 'bus-1'.*unhealthy.*zero"):
        trip_profile(zero, 10.0)


# ---------------------------------------------------------------- trip_profile
def test_constant_rci_trip_by_hand() -> None:
    # 1000 m at 10 m/s, drive energy = 0.5 m/s^2 * 19000 kg * distance, aux 5 kW for 100 s.
    # By hand: drive 0.5 * 19000 * 1000 = 9.5e6 J, aux 5000 * 100 = 0.5e6 J,
    # normative(19000 kg) = 10e6 J / 3.6e6 = 25/9 kWh = 2.7778 kWh; measured the same.
    p = trip_profile(make_record(), grid_step_m=10.0)
    assert p.kind == "trip" and p.trip_count == 1 and p.n_points == 101
    assert p.rci_m_s2[0] == 0.0
    assert_allclose(p.rci_m_s2[1:], 0.5, rtol=1e-12)
    assert_allclose(p.time_s, p.distance_m / 10.0, atol=1e-9)
    assert_allclose(p.aux_power_w, 5000.0, rtol=1e-9)
    assert_allclose(p.normative_kwh(M0), 25 / 9, rtol=1e-12)
    assert_allclose(p.measured_kwh, 25 / 9, rtol=1e-12)
    assert p.healthy
    assert p.provenance["trip_id"] == "t1" and p.provenance["vehicle_id"] == "bus-1"


def test_grid_step_is_adjusted_to_end_exactly_at_length() -> None:
    # 1000 m with a wanted 7 m step: round(1000/7) = 143 steps of 1000/143 = 6.993 m
    grid, step = distance_grid(1000.0, 7.0)
    assert grid.size == 144 and grid[-1] == 1000.0
    assert_allclose(step, 1000 / 143, rtol=1e-15)
    assert_allclose(np.diff(grid), step, rtol=1e-9)


def test_standstill_mid_route_and_at_the_end() -> None:
    # 30 s stop at 500 m: reach 500 m at 50 s, leave at 80 s; 1000 m reached at 130 s.
    rec = make_record(stop_at_m=500.0, stop_s=30.0)
    p = trip_profile(rec, grid_step_m=10.0)
    i500 = int(np.flatnonzero(np.isclose(p.distance_m, 500.0))[0])
    assert_allclose(p.time_s[i500], 50.0, atol=1e-9)  # first arrival at 500 m
    assert_allclose(p.time_s[i500 + 1], 81.0, atol=1e-9)  # leave at 80 s, +10 m at 10 m/s
    assert_allclose(p.duration_s, 130.0, atol=1e-9)
    assert_allclose(p.rci_m_s2[1:], 0.5, rtol=1e-12)  # no drive energy while standing
    dt = np.diff(p.time_s)
    # aux energy conserved: mean power per interval times interval = 5 kW * 130 s
    assert_allclose(np.sum(p.aux_power_w[1:] * dt), 5000.0 * 130.0, rtol=1e-12)
    # a standstill at the very end: the last grid point's time is the trip's end time
    end = make_record(stop_at_m=1000.0, stop_s=20.0)
    pe = trip_profile(end, grid_step_m=10.0)
    assert_allclose(pe.duration_s, 120.0, atol=1e-9)
    assert_allclose(pe.time_s[-2], 99.0, atol=1e-9)


def test_standstill_energy_at_start_is_kept() -> None:
    # 1000 J of drive energy used while standing at 0 m (e.g. compressor on the drive bus)
    r = make_record(stop_at_m=0.0, stop_s=5.0)
    drive = r.drive_energy_j.copy()
    drive[1:] += 1000.0
    rec = TripRecord(
        time_s=r.time_s, distance_m=r.distance_m, drive_energy_j=drive,
        aux_energy_j=r.aux_energy_j, battery_energy_j=drive + r.aux_energy_j,
        route_id="401-A", vehicle_id="bus-1", trip_id="s", mass_kg=M0,
    )  # fmt: skip
    p = trip_profile(rec, grid_step_m=10.0)
    assert_allclose(p.drive_energy_per_kg_j_kg[-1] * M0, 9.5e6 + 1000.0, rtol=1e-12)


def test_normalised_length_conserves_energy() -> None:
    p = trip_profile(make_record(), grid_step_m=10.0, length_m=1100.0)
    assert p.length_m == 1100.0
    assert_allclose(p.drive_energy_per_kg_j_kg[-1] * M0, 9.5e6, rtol=1e-12)
    # by hand: 9.5e6 J / (19000 kg * 1100 m) = 0.454545 m/s^2
    assert_allclose(p.rci_m_s2[1:], 9.5e6 / (M0 * 1100.0), rtol=1e-12)
    assert_allclose(p.duration_s, 100.0)


@settings(max_examples=60, deadline=None)
@given(
    speeds=st.lists(st.one_of(st.just(0.0), st.floats(0.1, 20.0)), min_size=5, max_size=300),
    rci=st.floats(-0.5, 2.0),
    step=st.floats(1.0, 50.0),
)
def test_trip_profile_conserves_energy(speeds: list[float], rci: float, step: float) -> None:
    v = np.asarray(speeds)
    if v.sum() * 0.1 < 1.0:
        v = v + 5.0
    rng = np.random.default_rng(len(speeds))
    d = np.concatenate(([0.0], np.cumsum(v * 0.1)))
    t = np.arange(d.size) * 0.1
    drive = np.concatenate(([0.0], np.cumsum(rci * np.diff(d) * M0 + rng.uniform(0, 50, v.size))))
    aux = np.concatenate(([0.0], np.cumsum(rng.uniform(0, 3000, v.size))))
    rec = TripRecord(
        time_s=t, distance_m=d, drive_energy_j=drive, aux_energy_j=aux,
        battery_energy_j=drive + aux, route_id="r", vehicle_id="v", trip_id="x", mass_kg=M0,
    )  # fmt: skip
    p = trip_profile(rec, step)
    assert_allclose(p.drive_energy_per_kg_j_kg[-1] * M0, drive[-1], rtol=1e-9, atol=1e-6)
    assert_allclose(np.sum(p.aux_power_w[1:] * np.diff(p.time_s)), aux[-1], rtol=1e-9, atol=1e-6)
    assert np.all(np.diff(p.time_s) >= 0) and p.duration_s == t[-1]


# ---------------------------------------------------------------- averaging
def test_average_two_trips_of_different_length_and_mass() -> None:
    a = trip_profile(make_record(1000.0, rci_m_s2=0.5, trip_id="a"), 10.0)
    b = trip_profile(make_record(1100.0, rci_m_s2=0.6, mass_kg=20000.0, trip_id="b"), 10.0)
    avg = average_profiles([a, b], "401-A", "base", mass_kg=M0)
    # (issue 12 point 1) RCI is per kg of each trip's real mass and averaged as it is, by
    # hand: e_a = 0.5*1000 = 500 J/kg, e_b = 0.6*1100 = 660 J/kg, mean 580 J/kg over the
    # mean length 1050 m: RCI = 580 / 1050 = 0.552381 m/s^2, whatever the masses (before,
    # the energies were averaged and divided by 19,000 kg: 11.35e6 / (19000*1050))
    assert avg.length_m == 1050.0 and avg.trip_count == 2 and avg.mass_kg == M0
    assert_allclose(avg.drive_energy_per_kg_j_kg[-1], 580.0, rtol=1e-12)
    assert_allclose(avg.rci_m_s2[1:], 580.0 / 1050.0, rtol=1e-9)
    assert_allclose(avg.duration_s, (100.0 + 110.0) / 2, rtol=1e-12)
    assert_allclose(avg.measured_kwh, (a.measured_kwh + b.measured_kwh) / 2, rtol=1e-12)
    assert avg.provenance["trip_ids"] == ["a", "b"]
    # without a mass the result's reference mass is the inputs' mean real mass
    assert average_profiles([a, b], "401-A", "base").mass_kg == pytest.approx((M0 + 2e4) / 2)
    # each input alone, moved onto the common grid, keeps its own energy per kg
    for p, e in ((a, 500.0), (b, 660.0)):
        one = average_profiles([p], "401-A", "base", mass_kg=M0, length_m=1050.0, grid_step_m=7.0)
        assert_allclose(one.drive_energy_per_kg_j_kg[-1], e, rtol=1e-12)


def test_updated_profile_keeps_the_route_not_the_load() -> None:
    """(issue 12 point 1) Two heavy trips of the same route (RCI 0.5 per kg of real mass,
    their masses estimated right) leave the updated RCI at 0.5; only the reference mass
    follows the load: the weighted mean of the previous profile's and the trips' masses."""
    base = trip_profile(make_record(1000.0, rci_m_s2=0.5, trip_id="base"), 10.0)
    heavy = [
        trip_profile(make_record(1000.0, rci_m_s2=0.5, mass_kg=25000.0, trip_id=k), 10.0)
        for k in ("h1", "h2")
    ]
    up = updated_profile(heavy, "401-A", previous=base, previous_weight=3.0)
    assert_allclose(up.rci_m_s2[1:], 0.5, rtol=1e-9)
    assert up.mass_kg == pytest.approx((3 * M0 + 2 * 25000.0) / 5)
    assert up.normative_kwh(25000.0) == pytest.approx(25000.0 * 500.0 / 3.6e6 + up.aux_kwh)


def test_average_profiles_rejects_empty() -> None:
    with pytest.raises(ProfileError, match="no profiles given"):
        average_profiles([], "401-A", "base", mass_kg=M0)


def test_lookup_psi_drive_matches_np_interp() -> None:
    rng = np.random.default_rng(5)
    rec = make_record(rci_m_s2=rng.uniform(0.1, 1.0, 1000))
    p = trip_profile(rec, 3.0)
    look = p.lookup()
    psi = np.cumsum(p.rci_m_s2 * np.diff(p.distance_m, prepend=0.0)) / 3.6e6
    for d in rng.uniform(-5.0, 1005.0, 300):
        assert_allclose(look.psi_drive(float(d)), np.interp(d, p.distance_m, psi), rtol=1e-12)


# ---------------------------------------------------------------- rmse curve
def test_rmse_curve_levels_off_on_noisy_identical_trips() -> None:
    # 12 trips of one route, RCI 0.5 m/s^2 plus independent noise (sigma 0.1) per 10 m step,
    # sampled exactly at the grid points. Expected RMSE of the running mean of trips 1..k
    # against trip 1: sigma * sqrt((k-1)/k) (variance of mean_k - x_1, derived by hand)
    rng = np.random.default_rng(9)
    sigma = 0.1
    trips = [
        trip_profile(
            make_record(
                5000.0,
                speed_m_s=10.0,
                dt_s=1.0,
                rci_m_s2=0.5 + rng.normal(0, sigma, 500),
                trip_id=f"t{i}",
            ),
            10.0,
        )  # fmt: skip
        for i in range(12)
    ]
    curve = rmse_curve(trips)
    assert curve.trip_count.tolist() == list(range(1, 13))
    assert curve.rmse_m_s2[0] == 0.0
    k = curve.trip_count[1:]
    assert_allclose(curve.rmse_m_s2[1:], sigma * np.sqrt((k - 1) / k), rtol=0.1)
    # levels off: the last six trips change it less than the second trip did
    assert curve.rmse_m_s2[-1] - curve.rmse_m_s2[5] < 0.5 * curve.rmse_m_s2[1]
    rows = curve.to_rows()
    assert rows[0] == {"trip_count": 1, "rmse_m_s2": 0.0}
    assert RmseCurve.from_dict(curve.to_dict()).to_rows() == rows
    with pytest.raises(ProfileError, match="baseline_index 12 out of range"):
        rmse_curve(trips, baseline_index=12)


# ---------------------------------------------------------------- base and updated profiles
def test_build_base_profile_skips_unhealthy_and_wrong_route() -> None:
    good = [make_record(1000.0 + 20 * i, trip_id=f"g{i}") for i in range(3)]
    r = good[0]
    nan_drive = r.drive_energy_j.copy()
    nan_drive[5] = np.nan
    bad = TripRecord(
        time_s=r.time_s, distance_m=r.distance_m, drive_energy_j=nan_drive,
        aux_energy_j=r.aux_energy_j, battery_energy_j=r.battery_energy_j,
        route_id="401-A", vehicle_id="bus-1", trip_id="bad", mass_kg=M0,
    )  # fmt: skip
    other = make_record(trip_id="other", route_id="401-B")
    res = build_base_profile([*good, bad, other], "401-A", unladen_mass_kg=M0)
    skipped = {s["trip_id"]: s["reasons"] for s in res.profile.provenance["skipped"]}
    assert skipped == {
        "bad": ["drive_energy_j has NaN or infinite values"],
        "other": ["belongs to route '401-B'"],
    }
    assert res.skipped == res.profile.provenance["skipped"]
    assert res.profile.kind == "base" and res.profile.trip_count == 3
    assert len(res.trip_profiles) == 3 and res.rmse.trip_count.tolist() == [1, 2, 3]
    # default step = mean sample spacing 1 m (10 m/s at 10 Hz); length = mean 1020 m
    assert_allclose(res.grid_step_m, 1.0, rtol=1e-12)
    assert_allclose(res.length_m, 1020.0, rtol=1e-12)
    # by hand: drive energies 0.5*19000*(1000, 1020, 1040) J, mean 9.69e6 J; aux
    # 5000 W * (100, 102, 104) s, mean 0.51e6 J: normative = 10.2e6 / 3.6e6 = 2.8333 kWh
    assert_allclose(res.profile.normative_kwh(M0), 10.2e6 / 3.6e6, rtol=1e-9)


def test_build_base_profile_errors_are_helpful() -> None:
    with pytest.raises(ProfileError, match="no trip records for route '401-A'"):
        build_base_profile([], "401-A", unladen_mass_kg=M0)
    r = make_record(trip_id="z")
    zero = TripRecord(
        time_s=r.time_s, distance_m=r.distance_m, drive_energy_j=r.drive_energy_j,
        aux_energy_j=r.aux_energy_j, battery_energy_j=np.zeros_like(r.time_s),
        route_id="401-A", vehicle_id="bus-1", trip_id="z", mass_kg=M0,
    )  # fmt: skip
    with pytest.raises(
        ProfileError,
        match=r"none of the 1 trips is usable \(trip 'z' of vehicle 'bus-1': measured trip "
        r"energy \(battery_energy_j\[-1\]\) is zero\)",
    ):
        build_base_profile([zero], "401-A", unladen_mass_kg=M0)


def test_a_grid_step_too_coarse_for_the_route_is_refused() -> None:
    """Bad-input sweep: ``profile build --grid-step-m 1e9`` built a profile of 2 points
    (one segment) without a word. Expected: at least MIN_GRID_STEPS steps, or an error
    saying the largest step that gives them."""
    records = [make_record(1000.0, trip_id="a")]
    res = build_base_profile(records, "401-A", unladen_mass_kg=M0, grid_step_m=100.0)
    assert res.profile.n_points == MIN_GRID_STEPS + 1
    with pytest.raises(
        ProfileError,
        match=r"grid step 100\.1 m gives fewer than 10 steps over route '401-A' \(1000 m\); "
        r"give a grid step of at most 100 m",
    ):
        build_base_profile(records, "401-A", unladen_mass_kg=M0, grid_step_m=100.1)
    with pytest.raises(ProfileError, match="grid step 1e\\+09 m gives fewer than 10 steps"):
        build_base_profile(records, "401-A", unladen_mass_kg=M0, grid_step_m=1e9)


def test_default_step_is_clipped() -> None:
    # samples every 50 m (10 m/s at 0.2 Hz): mean spacing 50 m, clipped to 20 m
    res = build_base_profile([make_record(dt_s=5.0)], "401-A", unladen_mass_kg=M0)
    assert_allclose(res.grid_step_m, 20.0, rtol=1e-12)


def test_updated_profile_uses_1_m_grid_and_checks_health() -> None:
    a = trip_profile(make_record(1000.0, trip_id="a"), 5.0)
    b = trip_profile(make_record(1010.0, trip_id="b"), 5.0)
    up = updated_profile([a, b], "401-A", mass_kg=M0)
    assert up.kind == "updated" and up.trip_count == 2
    assert_allclose(up.grid_step_m, 1.0, rtol=1e-12)
    assert up.length_m == 1005.0
    bad = RouteProfile.from_dict({**a.to_dict(), "measured_kwh": 0.0})
    with pytest.raises(ProfileError, match="trip profile 'a'.*unhealthy.*measured trip energy"):
        updated_profile([bad, b], "401-A", mass_kg=M0)


def test_profile_round_trips_through_dict() -> None:
    p = trip_profile(make_record(), 10.0)
    q = RouteProfile.from_dict(p.to_dict())
    assert_allclose(q.rci_m_s2, p.rci_m_s2, atol=0)
    assert math.isclose(q.normative_kwh(M0), p.normative_kwh(M0), rel_tol=1e-15)
