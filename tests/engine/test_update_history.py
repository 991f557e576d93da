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


def test_the_commands_and_the_learner_follow_the_setting():
    """One default (14; settings.py says what 0, 4, 24, 40 and 80 gave): the commands'
    ``--update-history-trips`` and the Learner's default are the setting's."""
    from busenergy import cli
    from busenergy.service import cli as service_cli

    assert DEFAULT_UPDATE_HISTORY_TRIPS == 14
    assert EngineSettings().update_history_trips == DEFAULT_UPDATE_HISTORY_TRIPS
    learner_default = inspect.signature(Learner).parameters["history_trips"].default
    assert learner_default == DEFAULT_UPDATE_HISTORY_TRIPS
    for cmd in (cli.replay_cmd, cli.evaluate_cmd, service_cli.serve_cmd):
        default = inspect.signature(cmd).parameters["history"].default
        assert default == DEFAULT_UPDATE_HISTORY_TRIPS, cmd.__name__


def _first_update_weight(settings: EngineSettings, base_trips: int) -> float:
    day = make_day(n_trips=6, seed=8)
    routes = route_set()
    store = MemoryStore()
    build_profile(table_from_frame(day), routes, "T-A", store)
    base = store.load_profile("T-A", "base")
    store.save_profile(dataclasses.replace(base, trip_count=base_trips))
    replay(table_from_frame(day), routes, store, settings)
    updated = store.load_profile("T-A", "updated")
    assert updated is not None
    return float(updated.provenance["previous"]["weight"])


def test_the_profile_in_use_counts_as_at_most_the_history():
    """A base profile of 30 trips weighs 14 in the first update by default, 30 with a
    history of 40, and 5 of 5 trips weighs 5."""
    assert _first_update_weight(EngineSettings(), 30) == 14.0
    assert _first_update_weight(EngineSettings(update_history_trips=40), 30) == 30.0
    assert _first_update_weight(EngineSettings(), 5) == 5.0
