"""Learning (SYSTEM.md 8): never replace a good profile with a bad one."""

from __future__ import annotations

import numpy as np
import pandas as pd

from busenergy.engine import EngineSettings, build_profile, learning, replay
from busenergy.profiles import RouteProfile
from busenergy.store.memory import MemoryStore
from busenergy.telemetry.readers import table_from_frame
from tests.synth import make_day, route_set


def test_unhealthy_update_is_not_stored_and_is_counted(monkeypatch):
    day = make_day(n_trips=6, seed=8)
    routes = route_set()
    store = MemoryStore()
    build_profile(table_from_frame(day), routes, "T-A", store)
    base = store.load_profile("T-A", "base")

    def broken_update(profiles, route_id, mass_kg=None, previous=None, previous_weight=0.0):
        # (issue 12 point 1) the learner leaves the mass to updated_profile (None)
        mass_kg = profiles[0].mass_kg if mass_kg is None else mass_kg
        n = 10
        return RouteProfile(
            route_id,
            "updated",
            np.arange(n) * 1.0,
            np.full(n, np.nan),
            np.arange(n) * 1.0,
            np.zeros(n),
            2,
            mass_kg,
            1.0,
        )

    monkeypatch.setattr(learning, "average_updated", broken_update)
    result = replay(table_from_frame(day), routes, store, EngineSettings())
    assert store.load_profile("T-A", "updated") is None  # nothing bad was stored
    assert store.load_profile("T-A", "base") is base
    assert result.counters["failed_profile_updates"] >= 1
    assert result.counters["profile_updates"] == 0
    # the consumed trips are not averaged again: only the third T-A trip is pending
    assert [t for t, _ in store.pending_trip_profiles("T-A")] == [result.trips.trip.iloc[4]]
    assert (result.trips["profile"] != "updated").all()


def test_updated_profile_is_used_by_every_vehicle_of_the_route():
    """Profiles are keyed per route: bus2's trip after bus1's two trips uses the update."""
    routes = route_set()
    bus1 = make_day("bus1", n_trips=4, seed=1, t0=1_700_000_000.0)
    bus2 = make_day("bus2", n_trips=2, seed=2, t0=1_700_000_000.0 + 2 * 3600)
    frame = table_from_frame(pd.concat([bus1, bus2]))
    store = MemoryStore()
    build_profile(frame, routes, "T-A", store)
    result = replay(frame, routes, store, EngineSettings())
    later = result.trips[(result.trips.vehicle_id == "bus2") & (result.trips.route_id == "T-A")]
    assert list(later["profile"]) == ["updated"]


def test_update_uses_the_trip_profiles_it_stored_without_reading_them_back(tmp_path):
    """The learner averages the trip profiles it just stored (held in memory) and runs the
    next trips on the updated profile it stored (adopted, not read back): the trips, the
    stored profile and every later prediction are what reading them back gives."""
    from busenergy.store import open_store

    day = make_day(n_trips=8, seed=3)
    routes = route_set()
    results, stores = {}, {}
    for keep in (True, False):
        store = open_store(str(tmp_path / f"{keep}.sqlite"))
        build_profile(table_from_frame(day), routes, "T-A", store)
        reads = []
        if not keep:  # the path before: every pending trip profile read and decoded
            original = store.pending_trip_profiles
            store.pending_trip_ids = None  # type: ignore[method-assign]

            def counted(route_id, original=original, reads=reads):
                reads.append(route_id)
                return original(route_id)

            store.pending_trip_profiles = counted  # type: ignore[method-assign]
        else:
            original = store.pending_trip_profiles

            def refused(route_id):
                raise AssertionError("a trip profile this learner stored was read back")

            store.pending_trip_profiles = refused  # type: ignore[method-assign]
        results[keep] = replay(table_from_frame(day), routes, store, EngineSettings())
        stores[keep] = store
        if not keep:
            assert reads  # the comparison run did read them back
    held, read = results[True], results[False]
    assert held.counters["profile_updates"] == read.counters["profile_updates"] >= 2
    pd.testing.assert_frame_equal(held.predictions, read.predictions)
    pd.testing.assert_frame_equal(
        held.trips.drop(columns=["trip"]), read.trips.drop(columns=["trip"])
    )
    a = stores[True].load_profile("T-A", "updated")
    b = stores[False].load_profile("T-A", "updated")
    for name in ("distance_m", "rci_m_s2", "time_s", "aux_power_w"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert a.mass_kg == b.mass_kg and a.trip_count == b.trip_count


def test_trip_profiles_another_process_stored_are_read_from_the_store():
    """Pending trip profiles the learner did not store itself (a previous run, another
    worker) are read from the store for the update."""
    day = make_day(n_trips=6, seed=8)
    routes = route_set()
    store = MemoryStore()
    build_profile(table_from_frame(day), routes, "T-A", store)
    first = replay(table_from_frame(day.iloc[: len(day) // 3]), routes, store, EngineSettings())
    pending = store.pending_trip_ids("T-A")
    assert len(pending) == 1  # one T-A trip stored by the first run, waiting for a second
    rest = replay(table_from_frame(day.iloc[len(day) // 3 :]), routes, store, EngineSettings())
    assert first.counters["profile_updates"] == 0
    assert rest.counters["profile_updates"] >= 1
    assert pending[0] not in store.pending_trip_ids("T-A")  # averaged with a new trip
