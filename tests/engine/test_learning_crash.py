"""A profile update is not lost when the process dies between storing a trip and storing
the update it causes (issue 11: a group worker SIGKILLed there replays the trip from its
checkpoint, the store answers ``already_stored``, and the update must still be made).

The crash is a store that raises in ``save_updated_profile`` (after ``save_trip`` of the
same trip succeeded); the "restart" replays the whole day into the same store. The
updated profiles and the pending trip profiles then equal those of a run without the crash,
on the per-sample engine and on the batch kernel, with MemoryStore and SQLite.
"""

from __future__ import annotations

import json
from dataclasses import fields
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from busenergy.engine import EngineSettings, build_profile, replay
from busenergy.store import open_store
from busenergy.store.memory import MemoryStore
from busenergy.telemetry.readers import table_from_frame
from tests.synth import make_day, route_set


class Killed(Exception):
    """The process 'dies' here."""


class _Crash:
    """Raise in the ``n``-th ``save_updated_profile`` (the trip is stored already)."""

    def __init__(self, inner: Any, n: int) -> None:
        self.inner = inner
        self.n = n
        self.calls = 0
        self.armed = True

    def save_updated_profile(self, profile: Any, consumed: list[str]) -> None:
        self.calls += 1
        if self.armed and self.calls == self.n:
            raise Killed()
        self.inner.save_updated_profile(profile, consumed)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)


@pytest.fixture(scope="module")
def day() -> pd.DataFrame:
    return make_day(n_trips=6, seed=31, dt=0.2)


def _key(p: Any) -> tuple[Any, ...]:
    out: list[Any] = []
    for f in fields(p):
        v = getattr(p, f.name)
        if isinstance(v, np.ndarray):
            v = v.tobytes()
        elif f.name == "provenance":
            v = json.dumps({k: x for k, x in v.items() if k != "trip_ids"}, sort_keys=True)
        out.append((f.name, v))
    return tuple(out)


def _state(store: Any) -> tuple[Any, ...]:
    updated = {r: store.load_profile(r, "updated") for r in ("T-A", "T-B")}
    pending = {r: [tid for tid, _ in store.pending_trip_profiles(r)] for r in ("T-A", "T-B")}
    # trip ids are numbered per store and process: all but them must be equal
    same = tuple(_key(p) if p is not None else None for p in updated.values())
    return same, {r: len(v) for r, v in pending.items()}


def _open(kind: str, tmp: Path, name: str) -> Any:
    if kind == "memory":
        return MemoryStore()
    return open_store(str(tmp / f"{name}.sqlite"))


@pytest.mark.parametrize("engine", ["sample", "batch"])
@pytest.mark.parametrize("kind", ["memory", "sqlite"])
@pytest.mark.parametrize("crash_at", [1, 2])
def test_update_lost_with_the_process_is_made_on_replay(
    day: pd.DataFrame, tmp_path: Path, kind: str, engine: str, crash_at: int
) -> None:
    routes = route_set()
    settings = EngineSettings()

    base = _open(kind, tmp_path, "base")
    for rid in ("T-A", "T-B"):
        build_profile(table_from_frame(day), routes, rid, base)
    replay(table_from_frame(day), routes, base, settings, engine=engine)
    expected = _state(base)
    assert all(p is not None for p in expected[0]), "the day updates both routes"

    inner = _open(kind, tmp_path, "crashed")
    for rid in ("T-A", "T-B"):
        build_profile(table_from_frame(day), routes, rid, inner)
    store = _Crash(inner, crash_at)
    with pytest.raises(Killed):
        replay(table_from_frame(day), routes, store, settings, engine=engine)
    store.armed = False
    again = replay(table_from_frame(day), routes, store, settings, engine=engine).trips
    assert _state(inner) == expected
    flags = again["flags"].str.split(";")
    redone = again[flags.apply(lambda f: "already_stored" in f and "profile_updated" in f)]
    assert len(redone) == 1, "the trip whose update was lost makes it on replay"
    stored = inner.trips if kind == "memory" else inner.list_trips()
    assert len(stored) == len(again)
    # seen a third time, nothing changes: the update is not made twice
    replay(table_from_frame(day), routes, store, settings, engine=engine)
    assert _state(inner) == expected


_KILLED_CHILD = """
import os, sys
sys.path.insert(0, {root!r})
from busenergy.engine import EngineSettings
from busenergy.engine.replay import run_replay
from busenergy.store import open_store
from busenergy.telemetry.stream import open_telemetry
from tests.synth import route_set

class Die:
    def __init__(self, inner):
        self.inner, self.calls = inner, 0
    def save_updated_profile(self, profile, consumed):
        self.calls += 1
        if self.calls == {crash_at}:
            os._exit(3)  # SIGKILL-like: no commit, no clean-up
        self.inner.save_updated_profile(profile, consumed)
    def __getattr__(self, name):
        return getattr(self.inner, name)

with open_store({store!r}) as st, open_telemetry([{data!r}], chunk_rows=1500) as src:
    run_replay(src, route_set(), Die(st), EngineSettings(), engine={engine!r},
               commit_every_s={every!r})
"""


@pytest.mark.parametrize("engine", ["sample", "batch"])
@pytest.mark.parametrize("every", [0.0, 3600.0])
def test_a_killed_batched_replay_loses_whole_trips_and_the_rerun_makes_them(
    day: pd.DataFrame, tmp_path: Path, engine: str, every: float
) -> None:
    # the replay's writes are held in transactions (Store.batched): a process killed in
    # a profile update loses that trip with its update (and whatever else was not yet
    # committed), never the update alone; replayed again, the store is as without the kill
    import subprocess
    import sys

    from busenergy.engine.replay import run_replay
    from busenergy.telemetry.stream import open_telemetry

    routes = route_set()
    data = tmp_path / "day.parquet"
    day.to_parquet(data, index=False)
    stores = {}
    for name in ("clean", "killed"):
        st = open_store(str(tmp_path / f"{name}.sqlite"))
        for rid in ("T-A", "T-B"):
            build_profile(table_from_frame(day), routes, rid, st)
        stores[name] = st
    with open_telemetry([data], chunk_rows=1500) as src:
        run_replay(src, routes, stores["clean"], EngineSettings(), engine=engine)
    expected = _state(stores["clean"])
    root = str(Path(__file__).resolve().parents[2])
    code = _KILLED_CHILD.format(
        root=root, crash_at=2, store=str(tmp_path / "killed.sqlite"), data=str(data),
        engine=engine, every=every,
    )  # fmt: skip
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 3, done.stderr
    killed = stores["killed"]
    kept = killed.list_trips()
    assert len(kept) < len(stores["clean"].list_trips())
    if every > 100:  # nothing was committed before the kill
        assert kept == []
    # no trip of the killed run is stored without the update it caused
    assert _state(killed)[1] == {r: sum(1 for _ in killed.pending_trip_profiles(r))
                                 for r in ("T-A", "T-B")}  # fmt: skip
    assert all(n < 2 for n in _state(killed)[1].values())
    with open_telemetry([data], chunk_rows=1500) as src:
        ended: list[Any] = []
        run_replay(src, routes, killed, EngineSettings(), engine=engine, on_trips=ended.extend)
    assert _state(killed) == expected
    redone = [t for t in ended if "already_stored" in t.flags and "profile_updated" in t.flags]
    assert redone == []  # the kill lost no update of a stored trip
    for st in stores.values():
        st.close()
