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
