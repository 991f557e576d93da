"""Route recognition and diversions in the engine (issue 12 point 8, path matching).

Synthetic straight routes (tests/synth.py) with their polylines: a detour on a parallel
road and back, a detour that never comes back, route ids that are empty or wrong, and a
decoy route sharing the first stretch of T-A.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from busenergy.engine import EngineSettings, build_profile, replay
from busenergy.engine.batch import unsupported
from busenergy.engine.checks import ON_PATH_OK, ROUTE_OK
from busenergy.engine.replay import run_replay
from busenergy.store.memory import MemoryStore
from busenergy.telemetry.readers import table_from_frame
from tests.synth import add_detour, make_day, path_route_set

ON = EngineSettings(path_matching=True, learning=False)


@pytest.fixture(scope="module")
def day() -> pd.DataFrame:
    return make_day(n_trips=4, seed=5, dt=0.5)  # 2 Hz: fast enough, and a feed rate seen


@pytest.fixture(scope="module")
def store(day) -> MemoryStore:
    st = MemoryStore()
    routes = path_route_set()
    for rid in ("T-A", "T-B"):
        build_profile(table_from_frame(day), routes, rid, st)
    return st


def run(frame, routes, store, settings=ON):
    import copy

    return replay(table_from_frame(frame), routes, copy.deepcopy(store), settings)


def test_on_path_trips_are_unchanged_by_path_matching(day, store):
    routes = path_route_set()
    on = run(day, routes, store)
    off = run(day, routes, store, EngineSettings(learning=False))
    assert list(on.trips["route_id"]) == ["T-A", "T-B", "T-A", "T-B"]
    assert not on.trips["flags"].str.contains("diverted|route_recognised|ambiguous").any()
    assert ((on.predictions["checks"] & (ON_PATH_OK | ROUTE_OK)) == ON_PATH_OK | ROUTE_OK).all()
    cols = ["distance", "progress", "projected_kwh", "estimated_kwh", "mass_kg", "checks"]
    pd.testing.assert_frame_equal(on.predictions[cols], off.predictions[cols])


def test_a_detour_freezes_progress_and_resumes_where_it_rejoins(day, store):
    routes = path_route_set()
    frame = add_detour(day, 2, 1000.0, 1800.0, offset_m=250.0)
    res = run(frame, routes, store)
    trips = res.trips.set_index("route_id", append=True)
    assert list(res.trips["status"]) == ["complete"] * 4
    flags = list(res.trips["flags"])
    assert "diverted" in flags[2] and not any("diverted" in f for f in flags[:2] + flags[3:])
    p = res.predictions[res.predictions["trip"] == res.trips["trip"].iloc[2]]
    off = (p["checks"] & ON_PATH_OK) == 0
    # off the path from about 1000 m (+ 60 m to tell) to about 1800 m (+ a few fixes)
    assert p.loc[off, "distance"].min() == pytest.approx(1000.0 + 60.0, abs=30.0)
    assert p.loc[off, "distance"].max() == pytest.approx(1800.0, abs=40.0)
    # the progress is frozen while off, at the last on-path point (the linear 80 m ramp
    # to 250 m is within path_off_m = 60 m up to 1000 + 80 * 60 / 250 = 1019 m), and
    # resumes on rejoining
    frozen = p.loc[off, "progress"]
    assert frozen.nunique() == 1 and frozen.iloc[0] * 3000.0 == pytest.approx(1019.0, abs=3.0)
    after = p[p["distance"] > 1900.0]
    assert np.allclose(after["progress"] * 3000.0, after["distance"], atol=30.0)
    # the forecast stays sensible: the detour here is a parallel road of the same length
    # and the same energy, so the same trip without it is the reference; over the detour
    # and after it the projection is on average no more than 1 % of the trip further off
    final = res.trips["measured_kwh"].iloc[2]
    assert abs(p["projected_kwh"].iloc[-1] - final) < 0.01 * final
    ref = run(day, routes, store)
    q = ref.predictions[ref.predictions["trip"] == ref.trips["trip"].iloc[2]]
    late = p["distance"] > 1000.0
    err = (p.loc[late, "projected_kwh"] - final).abs().mean()
    err_ref = (q.loc[q["distance"] > 1000.0, "projected_kwh"] - final).abs().mean()
    assert err <= err_ref + 0.01 * final
    del trips


def test_the_detour_is_not_learned_from(day, store):
    routes = path_route_set()
    import copy

    st = copy.deepcopy(store)
    frame = add_detour(day, 2, 1000.0, 1800.0)
    res = replay(table_from_frame(frame), routes, st, EngineSettings(path_matching=True))
    saved = {t.trip: t for t in st.trips} if isinstance(st.trips, list) else None
    del saved
    # profile updates come from pairs of clean trips: T-A has one clean trip after the
    # base, so no T-A update (the detour trip does not count)
    assert "profile_updated" not in res.trips["flags"].iloc[2]


def test_a_diversion_that_does_not_come_back_ends_as_left_route(day, store):
    routes = path_route_set()
    frame = add_detour(day, 2, 1000.0, 3000.0, rejoin=False)
    s = EngineSettings(path_matching=True, learning=False, diversion_max_m=800.0)
    res = run(frame, routes, store, s)
    t = res.trips.iloc[2]
    assert t["status"] == "abandoned"
    assert {"diverted", "left_route"} <= set(t["flags"].split(";"))
    # ended 800 m of odometer after the last on-path point (about 1000 m)
    assert t["distance_m"] == pytest.approx(1000.0 + 800.0, abs=40.0)
    # the next trip is found again
    assert res.trips.iloc[3]["route_id"] == "T-B" and res.trips.iloc[3]["status"] == "complete"


@pytest.mark.parametrize("route_id", ["", "NOPE", "T-B"])
def test_route_is_recognised_when_the_id_is_empty_unknown_or_wrong(day, store, route_id):
    routes = path_route_set()
    frame = day.assign(route_id=route_id)
    res = run(frame, routes, store)
    assert list(res.trips["route_id"]) == ["T-A", "T-B", "T-A", "T-B"]
    recognised = res.trips["flags"].str.contains("route_recognised")
    # flagged wherever the route differs from the scheduled id
    assert list(recognised) == [r != route_id for r in res.trips["route_id"]]
    if route_id == "T-B":
        # without path matching a wrong id hides the T-A trips
        old = run(frame, routes, store, EngineSettings(learning=False))
        assert "T-A" not in set(old.trips["route_id"])


@pytest.mark.parametrize("decoy_first", [True, False])
def test_routes_sharing_the_first_stretch_are_told_apart_where_they_split(day, store, decoy_first):
    routes = path_route_set(branch_at_m=1000.0, branch_first=decoy_first)
    frame = day.assign(route_id="")
    res = run(frame, routes, store)
    assert list(res.trips["route_id"]) == ["T-A", "T-B", "T-A", "T-B"]
    assert not res.trips["flags"].str.contains("diverted|ambiguous").any()
    for trip in res.trips["trip"].iloc[[0, 2]]:
        p = res.predictions[res.predictions["trip"] == trip]
        assert (p["route_id"] == "T-A").all()
        certain = (p["checks"] & ROUTE_OK) != 0
        # certain once the decoy's path has turned north: 60 m (path_off_m) past the corner,
        # then 60 m (path_off_after_m) farther than that
        decided = p.loc[certain, "distance"].min()
        assert decided == pytest.approx(1000.0 + 60.0 + 60.0, abs=15.0)
        assert certain[p["distance"] > decided].all()
        if decoy_first:
            # the trip ran on the decoy (no profile: no predictions) until the split
            assert p["distance"].min() == pytest.approx(decided, abs=1.0)
        else:
            assert not certain[p["distance"] < 1000.0].any()
            assert (p["distance"] < 100.0).any()


def test_two_routes_that_never_split_stay_ambiguous(day, store):
    routes = path_route_set(branch_at_m=3000.0, branch_first=False)
    frame = day.assign(route_id="")
    s = EngineSettings(path_matching=True, learning=False, recognise_within_m=2000.0)
    res = run(frame, routes, store, s)
    assert res.trips["route_id"].iloc[0] == "T-A"
    assert "route_ambiguous" in res.trips["flags"].iloc[0]
    p = res.predictions[res.predictions["trip"] == res.trips["trip"].iloc[0]]
    assert not (p["checks"] & ROUTE_OK).any()


def test_the_batch_kernel_falls_back_for_path_matching(day, store):
    assert unsupported(EngineSettings(path_matching=True)) is not None
    assert unsupported(EngineSettings()) is None
    import copy

    counters, problems = run_replay(
        table_from_frame(day), path_route_set(), copy.deepcopy(store), ON, engine="batch"
    )
    assert counters["samples"] == len(day)
    assert any("path_matching" in p and "per-sample engine" in p for p in problems)


def test_the_batch_kernel_sets_the_new_check_bits(day, store):
    import copy

    out = replay(
        table_from_frame(day),
        path_route_set(),
        copy.deepcopy(store),
        EngineSettings(learning=False),
        engine="batch",
    )
    assert ((out.predictions["checks"] & (ON_PATH_OK | ROUTE_OK)) == ON_PATH_OK | ROUTE_OK).all()


def test_the_detours_extra_energy_is_kept_out_of_the_mass(day, store):
    # the detour takes 30 % more drive power than the route would (a hill, congestion):
    # that energy is the detour's, so the mass filter must not learn it, and the estimate
    # so far must still count it (issue 12 point 8: excess drive energy)
    routes = path_route_set()
    frame = add_detour(day, 2, 1000.0, 1800.0)
    off = frame["lat"] - day["lat"] > 1e-5
    extra = 0.3 * frame.loc[off, "drive_current"].clip(lower=0.0)
    frame.loc[off, "drive_current"] += extra
    frame.loc[off, "battery_current"] += extra * frame.loc[off, "drive_voltage"] / frame.loc[
        off, "battery_voltage"
    ]
    res = run(frame, routes, store)
    ref = run(day, routes, store)
    p = res.predictions[res.predictions["trip"] == res.trips["trip"].iloc[2]]
    q = ref.predictions[ref.predictions["trip"] == ref.trips["trip"].iloc[2]]
    late, late_q = p[p["distance"] > 2200.0], q[q["distance"] > 2200.0]
    assert (late["estimated_kwh"] - late["measured_kwh"]).abs().max() < 0.02 * late[
        "measured_kwh"
    ].max()
    # the mass at the end: the same trip without the detour learned on the stretch the
    # detour skipped, so they differ somewhat; without path matching the filter takes the
    # detour's extra energy for mass and ends at least twice as far off
    m_ref = late_q["mass_kg"].iloc[-1]
    old = run(frame, routes, store, EngineSettings(learning=False))
    o = old.predictions[old.predictions["trip"] == old.trips["trip"].iloc[2]]
    assert abs(late["mass_kg"].iloc[-1] - m_ref) < 0.5 * abs(o["mass_kg"].iloc[-1] - m_ref)
