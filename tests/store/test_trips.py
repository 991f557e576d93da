"""Trips in the store: ids, summaries, trip profiles, pending and consumed, atomic writes."""

from __future__ import annotations

import math
import os
import sqlite3
import subprocess
import sys
import threading
from typing import Any

import numpy as np
import pytest
import sqlalchemy as sa

from busenergy.errors import ProfileError, StoreError
from busenergy.records import TripSummary
from busenergy.store import Store, StoreCore, open_store, schema
from busenergy.store.lite import LiteStore
from busenergy.store.sqlstore import Store as StoreClass


def _count(store: Store, table: sa.Table) -> int:
    with store.engine.connect() as conn:
        return int(conn.execute(sa.select(sa.func.count()).select_from(table)).scalar_one())


class _Failing:
    """A sqlite3 connection that fails on statements starting with ``statement_start``."""

    def __init__(self, conn: sqlite3.Connection, statement_start: str) -> None:
        self._conn, self._start = conn, statement_start

    def execute(self, statement: str, *args: Any) -> sqlite3.Cursor:
        if statement.lstrip().upper().startswith(self._start):
            raise sqlite3.OperationalError("injected failure")
        return self._conn.execute(statement, *args)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._conn, name)


def _fail_on(store: StoreCore, statement_start: str) -> None:
    """Make the database driver fail on statements starting with ``statement_start``."""
    if isinstance(store, LiteStore):  # its own connections, not the engine's
        connect = store._connect
        store._idle = [_Failing(c, statement_start) for c in store._idle]  # type: ignore[misc]
        store._connect = lambda: _Failing(connect(), statement_start)  # type: ignore[method-assign,assignment,return-value]
        return

    @sa.event.listens_for(store.engine, "before_cursor_execute")
    def _boom(conn: Any, cursor: Any, statement: str, *args: Any) -> None:
        if statement.lstrip().upper().startswith(statement_start):
            raise sa.exc.OperationalError(statement, None, Exception("injected failure"))


def _execute_sql(conn: Any, statement: str) -> None:
    """Run SQL text on the connection a store hands its statements (either driver)."""
    if isinstance(conn, sa.Connection):
        conn.exec_driver_sql(statement)
    else:
        conn.execute(statement)


# ---------------------------------------------------------------------- trip ids
def test_trip_ids_are_formatted_and_unique(store: Store) -> None:
    first = store.new_trip_id("7", "401-A", 100.0)
    second = store.new_trip_id("8", "401-A", 100.0)
    assert first == "401-A-7-000001"
    assert second == "401-A-8-000002"


def test_two_stores_on_one_database_give_unique_trip_ids(store_url: str) -> None:
    # two Store objects (two engines, own connections) write at the same time, as two
    # processes would; the database's autoincrement counter keeps ids unique
    per_store = 60
    stores = [open_store(store_url), open_store(store_url)]
    ids: list[list[str]] = [[], []]
    errors: list[BaseException] = []
    start = threading.Barrier(2)

    def work(k: int) -> None:
        try:
            start.wait()
            for i in range(per_store):
                ids[k].append(stores[k].new_trip_id(str(k), "401-A", float(i)))
        except BaseException as exc:  # re-raised in the main thread below
            errors.append(exc)

    threads = [threading.Thread(target=work, args=(k,)) for k in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for s in stores:
        s.close()
    assert not errors, errors
    numbers = [int(t.rsplit("-", 1)[1]) for t in ids[0] + ids[1]]
    assert len(set(numbers)) == 2 * per_store
    assert sorted(numbers) == list(range(1, 2 * per_store + 1))


_WORKER = """
import sys
from busenergy.store import open_store
with open_store(sys.argv[1]) as store:
    for i in range(int(sys.argv[2])):
        print(store.new_trip_id(sys.argv[3], "401-A", float(i)))
"""


def test_two_processes_give_unique_trip_ids(store_url: str) -> None:
    with open_store(store_url):
        pass  # create the schema first, so the processes only allocate ids
    n = 40
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", _WORKER, store_url, str(n), str(k)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=_env(),
        )
        for k in range(2)
    ]
    outputs = [p.communicate(timeout=120) for p in procs]
    for p, (_, err) in zip(procs, outputs, strict=True):
        assert p.returncode == 0, err
    ids = [line for out, _ in outputs for line in out.split()]
    assert len(ids) == 2 * n and len(set(ids)) == 2 * n


def _env() -> dict[str, str]:
    env = dict(os.environ)
    # the child sees the same busenergy as this test run (PYTHONPATH included)
    env["PYTHONPATH"] = os.pathsep.join(p for p in sys.path if p)
    return env


# ---------------------------------------------------------------------- summaries
def test_trip_summary_round_trips_with_nan_and_infinities(store: Store, make_summary: Any) -> None:
    nan = float("nan")
    summary = make_summary(
        "t1",
        drive_kwh=nan,
        aux_kwh=nan,
        mass_kg=float("inf"),
        aux_gain=-float("inf"),
        final_projected_kwh=1e-300,
        start_time=1.7e9 + 0.123456789,
        flags="",
    )
    store.save_trip(summary, None)
    (loaded,) = store.list_trips()
    for name in TripSummary.__dataclass_fields__:
        a, e = getattr(loaded, name), getattr(summary, name)
        assert type(a) is type(e), name
        if isinstance(e, float) and math.isnan(e):
            assert math.isnan(a), name
        else:
            assert a == e, name


def test_list_trips_filters_by_route_and_orders_by_start(store: Store, make_summary: Any) -> None:
    store.save_trip(make_summary("b", start_time=200.0), None)
    store.save_trip(make_summary("a", start_time=100.0), None)
    store.save_trip(make_summary("c", route_id="401-B", start_time=50.0), None)
    assert [t.trip for t in store.list_trips()] == ["c", "a", "b"]
    assert [t.trip for t in store.list_trips("401-A")] == ["a", "b"]
    assert store.list_trips("nope") == []


def test_stored_trip_id_finds_the_trip_of_a_vehicle_and_departure(
    store: Store, make_summary: Any
) -> None:
    """Issue 7 (notes): what the Learner asks at a trip start to keep a rerun's trip ids."""
    store.save_trip(make_summary("a", start_time=100.25), None)
    store.save_trip(make_summary("c", route_id="401-B", start_time=50.0), None)
    assert store.stored_trip_id("7", 100.25) == "a"
    assert store.stored_trip_id("7", 50.0) == "c"
    assert store.stored_trip_id("7", 100.0) is None
    assert store.stored_trip_id("8", 100.25) is None


def test_duplicate_trip_id_is_refused(store: Store, make_summary: Any) -> None:
    store.save_trip(make_summary("t1"), None)
    with pytest.raises(StoreError, match="trip t1 is already stored in .*new_trip_id"):
        store.save_trip(make_summary("t1", start_time=5.0), None)
    assert len(store.list_trips()) == 1


# ---------------------------------------------------------------------- trip profiles
def test_trip_profiles_are_pending_oldest_first_and_round_trip(
    store: Store, make_summary: Any, make_profile: Any, assert_identical: Any
) -> None:
    profiles = {}
    for k, trip in enumerate(["z-late-name", "a-early-name", "m"]):
        profiles[trip] = make_profile(kind="trip", seed=k, n_points=30 + k)
        store.save_trip(make_summary(trip, start_time=float(k)), profiles[trip])
    store.save_trip(make_summary("no-profile"), None)
    store.save_trip(make_summary("other", route_id="401-B"), make_profile("401-B", "trip"))
    pending = store.pending_trip_profiles("401-A")
    assert [trip for trip, _ in pending] == ["z-late-name", "a-early-name", "m"]
    for trip, profile in pending:
        assert_identical(profile, profiles[trip])
    assert [t for t, _ in store.pending_trip_profiles("401-B")] == ["other"]


def test_trip_profile_must_be_a_trip_of_the_same_route(
    store: Store, make_summary: Any, make_profile: Any
) -> None:
    with pytest.raises(ProfileError, match="has kind 'base'; expected 'trip'"):
        store.save_trip(make_summary("t1"), make_profile(kind="base"))
    with pytest.raises(ProfileError, match="belongs to route '401-B', the trip to route '401-A'"):
        store.save_trip(make_summary("t1"), make_profile("401-B", "trip"))
    assert store.list_trips() == []


def test_save_trip_is_one_transaction(store: Store, make_summary: Any, make_profile: Any) -> None:
    _fail_on(store, "INSERT INTO TRIP_PROFILES")
    with pytest.raises(StoreError, match="cannot save trip t1 .*injected failure; nothing"):
        store.save_trip(make_summary("t1"), make_profile(kind="trip"))
    assert _count(store, schema.trips) == 0
    assert _count(store, schema.trip_profiles) == 0


def test_save_updated_profile_consumes_atomically(
    store: Store, make_summary: Any, make_profile: Any, assert_identical: Any
) -> None:
    for trip in ("t1", "t2", "t3"):
        store.save_trip(make_summary(trip), make_profile(kind="trip"))
    updated = make_profile(kind="updated", trip_count=2, provenance={"trips": ["t1", "t2"]})
    store.save_updated_profile(updated, ["t1", "t2"])
    assert_identical(store.load_profile("401-A", "updated"), updated)
    assert [t for t, _ in store.pending_trip_profiles("401-A")] == ["t3"]


def test_failure_after_insert_leaves_neither_profile_nor_consumed_marks(
    store: Store, make_summary: Any, make_profile: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    for trip in ("t1", "t2"):
        store.save_trip(make_summary(trip), make_profile(kind="trip"))
    inserted: list[int] = []
    driver = type(store)
    real_insert = driver._insert_profile

    def insert_then_note(self: StoreCore, conn: Any, values: dict[str, Any]) -> int:
        inserted.append(real_insert(self, conn, values))
        return inserted[-1]

    def crash(self: StoreCore, conn: Any, route_id: str, trips: Any) -> None:
        # mark the first trip, then die: the mark and the insert must both roll back
        _execute_sql(conn, "UPDATE trip_profiles SET consumed = true WHERE trip = 't1'")
        raise RuntimeError("simulated crash between insert and consume")

    monkeypatch.setattr(driver, "_insert_profile", insert_then_note)
    monkeypatch.setattr(driver, "_mark_consumed", crash)
    with pytest.raises(RuntimeError, match="simulated crash"):
        store.save_updated_profile(make_profile(kind="updated"), ["t1", "t2"])
    assert inserted, "the profile insert ran before the crash"
    assert store.load_profile("401-A", "updated") is None
    assert _count(store, schema.profiles) == 0
    assert [t for t, _ in store.pending_trip_profiles("401-A")] == ["t1", "t2"]


def test_database_failure_in_consume_step_rolls_back_the_insert(
    store: Store, make_summary: Any, make_profile: Any
) -> None:
    store.save_trip(make_summary("t1"), make_profile(kind="trip"))
    _fail_on(store, "UPDATE TRIP_PROFILES")
    with pytest.raises(StoreError, match="injected failure; nothing was written"):
        store.save_updated_profile(make_profile(kind="updated"), ["t1"])
    assert _count(store, schema.profiles) == 0
    assert [t for t, _ in store.pending_trip_profiles("401-A")] == ["t1"]


def test_consuming_trips_that_are_not_pending_writes_nothing(
    store: Store, make_summary: Any, make_profile: Any
) -> None:
    store.save_trip(make_summary("t1"), make_profile(kind="trip"))
    store.save_trip(make_summary("t2"), make_profile(kind="trip"))
    store.consume_trip_profiles("401-A", ["t2"])
    with pytest.raises(
        StoreError, match=r"not pending: t2 \(already consumed\), t9 \(not stored\); nothing"
    ):
        store.save_updated_profile(make_profile(kind="updated"), ["t1", "t2", "t9"])
    assert store.load_profile("401-A", "updated") is None
    assert [t for t, _ in store.pending_trip_profiles("401-A")] == ["t1"]
    with pytest.raises(StoreError, match=r"t1 \(not stored\)"):
        store.consume_trip_profiles("401-B", ["t1"])  # wrong route
    store.consume_trip_profiles("401-A", [])
    assert [t for t, _ in store.pending_trip_profiles("401-A")] == ["t1"]


def test_save_updated_profile_wants_an_updated_profile(store: Store, make_profile: Any) -> None:
    with pytest.raises(ProfileError, match="got a 'base' profile .*use save_profile"):
        store.save_updated_profile(make_profile(kind="base"), [])


def test_corrupt_trip_profile_names_the_trip(
    store: Store, make_summary: Any, make_profile: Any
) -> None:
    store.save_trip(make_summary("401-A-7-000001"), make_profile(kind="trip"))
    t = schema.trip_profiles
    with store.engine.begin() as conn:
        conn.execute(sa.update(t).values(checksum="0" * 64))
    with pytest.raises(
        ProfileError,
        match=r"trip profile of trip 401-A-7-000001 \(route 401-A\) is corrupt \(checksum",
    ):
        store.pending_trip_profiles("401-A")


def test_engine_style_cycle_matches_memory_store(
    store: Store, make_summary: Any, make_profile: Any
) -> None:
    # the sequence the engine runs after every second trip (records.ProfileStore)
    from busenergy.store.memory import MemoryStore

    memory = MemoryStore()
    for target in (memory, store):
        target.save_profile(make_profile(seed=1))
        for k in range(4):
            trip = f"t{k}"
            target.save_trip(make_summary(trip, start_time=float(k)), make_profile(kind="trip"))
            pending = target.pending_trip_profiles("401-A")
            if len(pending) >= 2:
                target.save_updated_profile(
                    make_profile(kind="updated", seed=10 + k), [t for t, _ in pending[:2]]
                )
    loaded_mem = memory.load_profile("401-A", "updated")
    loaded_sql = store.load_profile("401-A", "updated")
    assert loaded_mem is not None and loaded_sql is not None
    assert loaded_sql.provenance == loaded_mem.provenance
    np.testing.assert_array_equal(loaded_sql.rci_m_s2, loaded_mem.rci_m_s2)
    assert store.pending_trip_profiles("401-A") == memory.pending_trip_profiles("401-A") == []


def test_store_has_the_engine_protocol_signatures() -> None:
    # the engine talks to the store only through records.ProfileStore
    import inspect

    from busenergy.records import ProfileStore

    for name, member in vars(ProfileStore).items():
        if callable(member) and not name.startswith("_"):
            for driver in (StoreClass, LiteStore):
                assert inspect.signature(getattr(driver, name)) == inspect.signature(member), name


def test_stored_trip_estimates_of_a_row_holding_text_are_none(
    tmp_path: Any, make_summary: Any
) -> None:
    """Regression: a stored trip whose mass_kg held text (SQLite columns take any type)
    ended a rerun of that day in a ValueError traceback when the rerun handed the next trip
    the stored estimates. Expected: none found, so the rerun's own estimates are used."""
    with open_store(str(tmp_path / "s.db")) as store:
        trip = make_summary("401-A-7-000001", mass_kg=19_500.0, aux_gain=1.1)
        store.save_trip(trip, None)
        assert store.stored_trip_estimates("7", trip.start_time) == (19_500.0, 1.1)
        with store.engine.begin() as conn:
            conn.exec_driver_sql("UPDATE trips SET mass_kg = 'x'")
        assert store.stored_trip_estimates("7", trip.start_time) is None
