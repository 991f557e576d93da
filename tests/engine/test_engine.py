"""The engine end to end on synthetic trips whose true energies are known."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from busenergy.engine import EngineSettings, build_profile, replay
from busenergy.engine.vehicle import reliability_pct
from busenergy.store.memory import MemoryStore
from busenergy.telemetry.readers import TelemetryTable, table_from_frame
from tests.synth import M_PER_DEG_LON, make_day, route_set


def table(frame: pd.DataFrame, drop: tuple[str, ...] = ()) -> TelemetryTable:
    return table_from_frame(frame.drop(columns=list(drop)))


def test_reliability_by_definition():
    # SYSTEM.md 7: 100 - 5 |error| within 20 %, shown as 100 above 95, else 0
    assert reliability_pct(0.5) == 100.0
    assert reliability_pct(-2.0) == 90.0
    assert reliability_pct(20.0) == 0.0
    assert reliability_pct(25.0) == 0.0
    assert reliability_pct(math.nan) == 0.0


@pytest.fixture(scope="module")
def day():
    return make_day(n_trips=6, seed=3)


def test_trips_are_cut_at_departure_and_arrival(day):
    routes = route_set()
    store = MemoryStore()
    build_profile(table(day), routes, "T-A", store)
    result = replay(table(day), routes, store, EngineSettings())
    trips = result.trips
    assert list(trips["route_id"]) == ["T-A", "T-B"] * 3
    assert (trips["status"] == "complete").all()
    truth = pd.DataFrame(day.attrs["truth"])
    # measured trip energy within 1 % of the true energy between departure and arrival
    for row, true in zip(trips.itertuples(), truth.itertuples(), strict=True):
        assert row.start_time == pytest.approx(true.start_time, abs=0.5)  # 0.3 m/s threshold
        assert row.end_time == pytest.approx(true.end_time, abs=0.5)
        assert row.measured_kwh == pytest.approx(true.battery_kwh, rel=0.01)


def test_forecast_converges_to_the_trip_energy(day):
    routes = route_set()
    store = MemoryStore()
    build_profile(table(day), routes, "T-A", store)
    build_profile(table(day), routes, "T-B", store)
    result = replay(table(day), routes, store, EngineSettings(learning=False))
    pred = result.predictions
    for trip, rows in pred.groupby("trip"):
        final = result.trips.set_index("trip").loc[trip, "measured_kwh"]
        at90 = rows[rows["progress"] >= 0.9].iloc[0]
        assert at90["projected_kwh"] == pytest.approx(final, rel=0.03)
    assert set(pred.columns) >= {
        "time",
        "vehicle_id",
        "route_id",
        "trip",
        "distance",
        "progress",
        "normative_kwh",
        "projected_kwh",
        "measured_kwh",
        "estimated_kwh",
        "reliability",
        "mass_kg",
        "aux_gain",
    }
    assert np.all(np.diff(pred.groupby("trip")["distance"].apply(np.array).iloc[0]) >= 0)


@pytest.mark.parametrize("engine", ["sample", "batch"])
def test_mass_estimate_is_the_real_mass(engine):
    """Trips of known masses: the mass estimate is the bus's real mass (issue 12 point 1).

    Profiles are per kg of real mass; the base profile's trips are taken at the routes
    file's unladen mass plus mean load. With that mean load right (here the training
    trips' true mean), the estimate tends to the true mass, not (as before issue 12) to
    19,000 * m_true / M.
    """
    masses = (19500.0, 19500.0, 25000.0, 25000.0)
    day = make_day(n_trips=8, seed=4, mass_kg=masses)
    # T-A trips are trips 0, 2, 4, 6 of the day: 19.5 t, 25 t, 19.5 t, 25 t
    true = np.array([masses[k % 4] for k in (0, 2, 4, 6)])
    routes = route_set(mean_load_kg=float(true.mean()) - 19000.0)
    store = MemoryStore()
    build_profile(table(day), routes, "T-A", store)
    base = store.load_profile("T-A", "base")
    assert base.mass_kg == pytest.approx(true.mean())
    result = replay(table(day), routes, store, EngineSettings(learning=False), engine=engine)
    pred = result.predictions
    a = pred[pred.route_id == "T-A"]
    # the filter starts from the profile's reference mass (the vehicle's first trip: no
    # recent state), and the normative estimate is the profile at that mass: the mean
    # measured energy of the trips it was built from
    assert a["mass_kg"].iloc[0] == pytest.approx(base.mass_kg)
    assert a["normative_kwh"].iloc[0] == pytest.approx(base.normative_kwh(base.mass_kg))
    assert base.normative_kwh(base.mass_kg) == pytest.approx(base.measured_kwh, rel=0.01)
    final = a.groupby("trip")["mass_kg"].last()
    # the mass also absorbs each trip's driving (top speed differs by +/-1 m/s): 15 %
    np.testing.assert_allclose(final.to_numpy(), true, rtol=0.15)
    heavy, light = final.to_numpy()[1::2], final.to_numpy()[0::2]
    assert heavy.min() > light.max()


def test_learning_does_not_move_the_mass_scale():
    """Updated profiles learn the route, not the recent loads (issue 12 point 1).

    Before, a trip profile's RCI was divided by the estimated mass and multiplied back
    by the profile's mass when averaged, so two heavy trips made the updated profile
    heavier and the next masses relative to them. Now the updated RCI stays per kg of
    real mass: its total stays the base's while heavy and light trips alternate, and the
    profile's reference mass is the weighted mean of the estimated masses.
    """
    masses = (19500.0, 19500.0, 25000.0, 25000.0)
    day = make_day(n_trips=16, seed=4, mass_kg=masses)
    true_a = np.array([masses[k % 4] for k in range(0, 16, 2)])
    routes = route_set(mean_load_kg=float(true_a.mean()) - 19000.0)
    store = MemoryStore()
    build_profile(table(day), routes, "T-A", store)
    base = store.load_profile("T-A", "base")
    result = replay(table(day), routes, store, EngineSettings())
    updated = store.load_profile("T-A", "updated")
    assert updated.provenance["trip_ids"]  # the route was updated
    # per kg drive energy within 3 % of the base's (the driving noise of a few trips)
    assert updated.drive_kwh_per_kg == pytest.approx(base.drive_kwh_per_kg, rel=0.03)
    assert updated.mass_kg == pytest.approx(true_a.mean(), rel=0.05)
    a = result.trips[result.trips.route_id == "T-A"]  # in departure order
    assert list(a["profile"])[-4:] == ["updated"] * 4
    # the last trips, on updated profiles, still estimate the real masses
    np.testing.assert_allclose(a["mass_kg"].to_numpy()[-4:], true_a[-4:], rtol=0.15)


def test_learning_updates_profile_every_second_trip(day):
    routes = route_set()
    store = MemoryStore()
    build_profile(table(day), routes, "T-A", store)
    build_profile(table(day), routes, "T-B", store)
    result = replay(table(day), routes, store, EngineSettings())
    a = result.trips[result.trips.route_id == "T-A"]
    # 3 trips of T-A: after the 2nd an updated profile exists, the 3rd uses it
    assert list(a["profile"]) == ["base", "base", "updated"]
    # the update blends the profile in use (base of 3 trips) with the 2 new trips
    updated = store.load_profile("T-A", "updated")
    assert updated.trip_count == 5
    assert updated.provenance["previous"] == {"kind": "base", "trip_count": 3, "weight": 3.0}
    assert result.counters["profile_updates"] == 2  # one per route


def test_source_update_averages_just_two_trips(day):
    routes = route_set()
    store = MemoryStore()
    build_profile(table(day), routes, "T-A", store)
    replay(table(day), routes, store, EngineSettings(update_history_trips=0))
    updated = store.load_profile("T-A", "updated")
    assert updated.trip_count == 2 and "previous" not in updated.provenance


def test_without_drivetrain_runs_on_battery_power_and_flags(day):
    routes = route_set()
    store = MemoryStore()
    build_profile(table(day), routes, "T-A", store)
    result = replay(table(day, drop=("drive_voltage", "drive_current")), routes, store)
    a = result.trips[result.trips.route_id == "T-A"]
    assert all("battery_only" in f for f in a["flags"])
    assert (a["final_projected_kwh"] - a["measured_kwh"]).abs().max() < 0.05 * a[
        "measured_kwh"
    ].max()


def test_unknown_route_has_no_profile_and_is_recorded_not_estimated(day):
    routes = route_set()
    store = MemoryStore()  # no profiles at all
    result = replay(table(day), routes, store, EngineSettings())
    trips = result.trips
    # learning from scratch: the first two trips of a route are recorded, not estimated,
    # and make its first (updated) profile, which the third trip uses
    assert list(trips["profile"]) == ["none"] * 4 + ["updated"] * 2
    assert all("no_profile" in f for f in trips["flags"].iloc[:4])
    assert set(result.predictions["trip"]) == set(trips["trip"].iloc[4:])
    assert store.load_profile("T-A", "updated") is not None


def test_faults_are_survived_and_flagged(day):
    routes = route_set()
    store = MemoryStore()
    build_profile(table(day), routes, "T-A", store)
    build_profile(table(day), routes, "T-B", store)
    rng = np.random.default_rng(5)
    bad = day.copy()
    n = len(bad)
    # NaN GPS runs, NaN currents, duplicated rows, a 30 s gap inside the first trip
    bad.loc[rng.choice(n, 500, replace=False), ["lat", "lon"]] = np.nan
    bad.loc[rng.choice(n, 300, replace=False), "battery_current"] = np.nan
    t0 = bad["time"].iloc[0]
    gap = (bad["time"] > t0 + 300) & (bad["time"] < t0 + 330)
    bad = bad[~gap]
    bad = pd.concat([bad, bad.iloc[1000:1100]]).sort_values("time", kind="stable")
    result = replay(table(bad), routes, store, EngineSettings(learning=False))
    trips = result.trips
    assert (trips["status"] == "complete").all() and len(trips) == 6
    assert "gap_bridged" in trips["flags"].iloc[0]
    truth = pd.DataFrame(day.attrs["truth"])
    # the bridged gap is estimated by the model, not by one sample's power
    assert trips["measured_kwh"].iloc[0] == pytest.approx(truth["battery_kwh"].iloc[0], rel=0.03)
    assert result.counters["gps_held"] >= 400
    assert result.counters["power_missing"] >= 250


def test_bridged_energy_is_reported_and_lowers_reliability(day):
    # guards issue 7: energy bridged with the model read as "measured" at 99 % reliability
    routes = route_set()
    store = MemoryStore()
    build_profile(table(day), routes, "T-A", store)
    build_profile(table(day), routes, "T-B", store)
    clean = replay(table(day), routes, store, EngineSettings(learning=False))
    t0 = clean.trips["start_time"].iloc[0]
    gap = (day["time"] > t0 + 100) & (day["time"] < t0 + 160)  # 60 s missing mid-trip
    result = replay(table(day[~gap]), routes, store, EngineSettings(learning=False))
    first = result.trips.iloc[0]
    assert "gap_bridged" in first["flags"]
    assert first["bridged_s"] == pytest.approx(60.0, abs=0.5)
    assert 0.0 < first["bridged_kwh"] < first["measured_kwh"]
    assert (result.trips["bridged_kwh"].iloc[1:] == 0.0).all()
    # after the gap, the reliability counts the bridged share as error
    trip = first["trip"]
    pred = result.predictions[result.predictions["trip"] == trip]
    after = pred[pred["time"] > t0 + 160]
    # the reliability's denominator: max(energy so far, floor share * normative) (issue 8)
    den = np.maximum(after["measured_kwh"].abs(), after["normative_kwh"].abs())
    share = after["bridged_kwh"] / den * 100.0
    np.testing.assert_allclose(after["bridged_kwh"], first["bridged_kwh"], rtol=1e-12)
    dev = (after["estimated_kwh"] - after["measured_kwh"]).abs() / den * 100.0
    bound = np.maximum(0.0, 100.0 - 5.0 * (dev + share))
    assert (after["reliability"] <= np.where(bound > 95.0, 100.0, bound) + 1e-9).all()
    ref = clean.predictions[clean.predictions["trip"] == clean.trips["trip"].iloc[0]]
    assert after["reliability"].mean() < ref[ref["time"] > t0 + 160]["reliability"].mean()


def test_bus_leaving_its_route_is_abandoned(day):
    routes = route_set()
    store = MemoryStore()
    build_profile(table(day), routes, "T-A", store)
    bad = day.copy()
    first = bad["route_id"] == "T-A"
    idx = bad.index[first]
    # the first trip never reaches the stop zone: it drives off north and keeps going
    sel = idx[idx > idx[0] + 1300]
    sel = sel[: len(sel) // 3 * 3]
    bad.loc[sel, "lat"] = bad.loc[sel, "lat"] + 0.05
    long_tail = bad.loc[sel].copy()
    result = replay(
        table(bad),
        routes,
        store,
        EngineSettings(abandon_time_factor=1.0, abandon_time_margin_s=60.0),
    )
    assert "abandoned" in set(result.trips["status"])
    ab = result.trips[result.trips.status == "abandoned"].iloc[0]
    assert "left_route" in ab["flags"]
    assert len(long_tail) > 0


def test_profile_and_output_checks_mean_what_they_say(day):
    """Issue 7 (5): PROFILE_OK and OUTPUT_OK were set on every prediction unconditionally.

    PROFILE_OK: the trip's profile is healthy and none of its route was passed over (here
    a corrupt updated profile, so the trips fall back to the base one); OUTPUT_OK: the
    prediction was produced and its values are finite.
    """
    from dataclasses import replace

    from busenergy.engine.checks import OUTPUT_OK, PROFILE_OK

    routes = route_set()
    store = MemoryStore()
    build_profile(table(day), routes, "T-A", store)
    build_profile(table(day), routes, "T-B", store)
    good = replay(table(day), routes, store, EngineSettings(learning=False)).predictions
    assert len(good) > 0
    assert (good["checks"] & PROFILE_OK).all() and (good["checks"] & OUTPUT_OK).all()
    base = store.load_profile("T-A", "base")
    assert base is not None
    rci = base.rci_m_s2.copy()
    rci[3] = np.nan
    store = MemoryStore(profiles=dict(store.profiles))  # the same profiles, no trips yet
    store.save_profile(replace(base, kind="updated", rci_m_s2=rci))  # unhealthy
    # learning on (it looks at updated profiles): T-A's first two trips fall back to the
    # base profile, then their average replaces the corrupt updated one
    fallback = replay(table(day), routes, store, EngineSettings())
    trips = fallback.trips.set_index("trip")
    pred = fallback.predictions
    first_a = trips.index[trips["route_id"] == "T-A"][:2]
    assert list(trips.loc[first_a, "profile"]) == ["base", "base"]
    fell_back = pred["trip"].isin(first_a)
    assert fell_back.any()
    assert not (pred.loc[fell_back, "checks"] & PROFILE_OK).any()
    assert (pred.loc[~fell_back, "checks"] & PROFILE_OK).all()
    assert (pred["checks"] & OUTPUT_OK).all()


def _wander_at_standstill(frame: pd.DataFrame, seed: int) -> pd.DataFrame:
    """GPS heading at standstill is noise: uniform 0..360 whenever the bus stands."""
    out = frame.copy()
    standing = out["speed"].to_numpy() <= 0.0
    rng = np.random.default_rng(seed)
    out.loc[standing, "heading"] = rng.uniform(0.0, 360.0, int(standing.sum()))
    return out


@pytest.mark.parametrize("dt_s", [0.1, 1.0, 5.0])
def test_heading_wandering_at_standstill_changes_no_departure_or_arrival(dt_s: float):
    """Issue 7 (3): departure and arrival within one sample of the truth (tests/synth.py:
    departure = last standstill before moving, arrival = first standstill at the far
    terminal) although the heading is random while the bus stands in the zones."""
    frame = make_day(n_trips=6, seed=11, dt=dt_s)
    truth = pd.DataFrame(frame.attrs["truth"])
    wandering = _wander_at_standstill(frame, seed=5)
    routes = route_set()
    store = MemoryStore()
    build_profile(table(wandering), routes, "T-A", store)
    build_profile(table(wandering), routes, "T-B", store)
    trips = replay(table(wandering), routes, store, EngineSettings()).trips
    assert list(trips["route_id"]) == list(truth["route_id"])
    assert (trips["status"] == "complete").all()
    # the synth's bus pulls away and brakes at 1 m/s^2: it is at or below the 0.3 m/s
    # standstill threshold for 0.3 s next to the truth's standstills
    atol = 1.01 * dt_s + 0.3
    np.testing.assert_allclose(trips["start_time"], truth["start_time"], atol=atol, rtol=0)
    np.testing.assert_allclose(trips["end_time"], truth["end_time"], atol=atol, rtol=0)


def test_creeping_in_the_start_zone_moves_the_departure():
    """Issue 7 (4): the bus creeps 4.5 m forward 60 s before departing and stands again
    (heading wandering while it stands): the trip starts at the last standstill before it
    leaves the zone (the truth's start), and the creep is not trip energy."""
    frame = make_day(n_trips=4, seed=12, dt=0.1)
    truth = pd.DataFrame(frame.attrs["truth"])
    t = frame["time"].to_numpy()
    speed = frame["speed"].to_numpy().copy()
    dist = frame["distance"].to_numpy().copy()
    lon = frame["lon"].to_numpy().copy()
    for row in truth.itertuples():
        creep = (t >= row.start_time - 60.0) & (t < row.start_time - 57.0)
        after = (t >= row.start_time - 57.0) & (t <= row.start_time)
        sign = -1.0 if row.route_id == "T-A" else 1.0  # forward: west on T-A, east on T-B
        speed[creep] = 1.5
        step = np.cumsum(creep) * 0.15  # 1.5 m/s at 10 Hz
        moved = np.where(creep, step, 0.0) + np.where(after, 4.5, 0.0)
        lon += sign * moved / M_PER_DEG_LON
        dist += np.where(t >= row.start_time - 60.0, np.minimum(step, 4.5), 0.0)
    crept = _wander_at_standstill(frame.assign(speed=speed, distance=dist, lon=lon), seed=6)
    routes = route_set()
    store = MemoryStore()
    build_profile(table(crept), routes, "T-A", store)
    build_profile(table(crept), routes, "T-B", store)
    trips = replay(table(crept), routes, store, EngineSettings()).trips
    assert list(trips["route_id"]) == list(truth["route_id"])
    np.testing.assert_allclose(trips["start_time"], truth["start_time"], atol=0.41, rtol=0)
    np.testing.assert_allclose(trips["measured_kwh"], truth["battery_kwh"], rtol=0.01)


def test_replaying_the_same_day_twice_learns_nothing_twice(day):
    """Issue 7 (8): the same data seen again (a rerun, overlapping files) stores no trip
    twice and updates no profile from the copies; each copy is flagged already_stored."""
    routes = route_set()
    store = MemoryStore()
    build_profile(table(day), routes, "T-A", store)
    build_profile(table(day), routes, "T-B", store)
    first = replay(table(day), routes, store, EngineSettings()).trips
    assert not first["flags"].str.contains("already_stored").any()
    updated = {r: store.load_profile(r, "updated") for r in ("T-A", "T-B")}
    assert all(p is not None for p in updated.values())
    pending = {r: list(v) for r, v in store.pending.items()}
    again = replay(table(day), routes, store, EngineSettings()).trips
    assert list(again["start_time"]) == list(first["start_time"])
    assert again["flags"].str.split(";").apply(lambda f: "already_stored" in f).all()
    assert len(store.trips) == len(first)
    assert {r: store.load_profile(r, "updated") for r in updated} == updated
    assert {r: list(v) for r, v in store.pending.items()} == pending
