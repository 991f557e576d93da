"""Issue 7 (notes): a trip seen again (a rerun over the same data, flag ``already_stored``)
keeps the stored trip's id in its predictions and its Trips row, in both engines.

Before the fix ``Learner.new_trip_id`` always allocated a new id at trip start, so the
predictions CSV of a rerun named trips the store does not hold.
"""

from __future__ import annotations

import pandas as pd
import pytest

from busenergy.engine import EngineSettings, build_profile, replay
from busenergy.store.memory import MemoryStore
from busenergy.telemetry.readers import table_from_frame
from tests.synth import make_day, route_set


@pytest.fixture(scope="module")
def day() -> pd.DataFrame:
    return make_day(n_trips=4, seed=11)


@pytest.mark.parametrize("engine", ["sample", "batch"])
def test_a_rerun_keeps_the_stored_trip_ids(day: pd.DataFrame, engine: str) -> None:
    routes = route_set()
    store = MemoryStore()
    for route in ("T-A", "T-B"):
        build_profile(table_from_frame(day), routes, route, store)
    first = replay(table_from_frame(day), routes, store, EngineSettings(), engine=engine)
    again = replay(table_from_frame(day), routes, store, EngineSettings(), engine=engine)
    assert len(first.trips) == 4 and not first.trips["flags"].str.contains("already_stored").any()
    assert again.trips["flags"].str.split(";").apply(lambda f: "already_stored" in f).all()
    stored = [t.trip for t in store.trips]
    assert list(first.trips["trip"]) == stored
    assert list(again.trips["trip"]) == stored
    assert list(again.predictions["trip"].unique()) == list(first.predictions["trip"].unique())
    assert set(again.predictions["trip"]) == set(stored)
    # a new trip (a departure the store has not seen) still gets a new id
    later = day.assign(time=day["time"] + 86400.0)
    third = replay(table_from_frame(later), routes, store, EngineSettings(), engine=engine)
    assert not set(third.trips["trip"]) & set(stored)
    assert not third.trips["flags"].str.contains("already_stored").any()
