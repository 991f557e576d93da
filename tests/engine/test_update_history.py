"""The profile update's history (``update_history_trips``, issue 12): how many trips the
profile in use counts as when the two new trips are blended in."""

from __future__ import annotations

import dataclasses
import inspect

from busenergy.engine import EngineSettings, build_profile, replay
from busenergy.engine.learning import Learner
from busenergy.engine.settings import DEFAULT_UPDATE_HISTORY_TRIPS
from busenergy.store.memory import MemoryStore
from busenergy.telemetry.readers import table_from_frame
from tests.synth import make_day, route_set


def test_default_history_is_40_trips_everywhere():
    """40 (before 14): chosen on bench_accuracy.py's training cases (settings.py). The
    commands' options and the Learner default follow the setting."""
    from busenergy import cli
    from busenergy.service import cli as service_cli

    assert DEFAULT_UPDATE_HISTORY_TRIPS == 40
    assert EngineSettings().update_history_trips == 40
    assert inspect.signature(Learner).parameters["history_trips"].default == 40
    for cmd in (cli.replay_cmd, cli.evaluate_cmd, service_cli.serve_cmd):
        assert inspect.signature(cmd).parameters["history"].default == 40, cmd.__name__


def test_a_profile_of_30_trips_counts_as_30_in_the_update():
    """With the default history a base profile of 30 trips weighs 30 in the first update
    (with 14 it was capped at 14); an explicit shorter history still caps it."""
    day = make_day(n_trips=6, seed=8)
    routes = route_set()
    store = MemoryStore()
    build_profile(table_from_frame(day), routes, "T-A", store)
    base = store.load_profile("T-A", "base")
    store.save_profile(dataclasses.replace(base, trip_count=30))
    replay(table_from_frame(day), routes, store, EngineSettings())
    updated = store.load_profile("T-A", "updated")
    assert updated is not None
    assert updated.provenance["previous"]["weight"] == 30.0

    store = MemoryStore()
    build_profile(table_from_frame(day), routes, "T-A", store)
    store.save_profile(dataclasses.replace(store.load_profile("T-A", "base"), trip_count=30))
    replay(table_from_frame(day), routes, store, EngineSettings(update_history_trips=14))
    assert store.load_profile("T-A", "updated").provenance["previous"]["weight"] == 14.0
