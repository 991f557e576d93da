"""Schema versions: creating, upgrading, refusing newer stores, rolling back failures."""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import pytest
import sqlalchemy as sa

from busenergy.errors import StoreError
from busenergy.store import SCHEMA_VERSION, core, migrations, open_store, schema
from busenergy.store.connect import create_engine, resolve


def _engine(url: str) -> sa.Engine:
    return create_engine(resolve(url))


def _versions(engine: sa.Engine) -> list[int]:
    with engine.connect() as conn:
        rows = conn.execute(sa.select(schema.schema_version.c.version).order_by("version"))
        return [int(v) for v in rows.scalars()]


def _add_note_column(conn: sa.Connection) -> None:
    """A test-only next version: a column with a default, as a later release might add."""
    conn.exec_driver_sql("ALTER TABLE trips ADD COLUMN note TEXT NOT NULL DEFAULT ''")


def test_migrated_database_matches_the_schema(store_url: str) -> None:
    # guards the frozen DDL of the migrations against drift from schema.py
    engine = _engine(store_url)
    try:
        assert migrations.migrate(engine) == (0, SCHEMA_VERSION)
        inspector = sa.inspect(engine)
        for table in schema.metadata.sorted_tables:
            columns = {c["name"]: c for c in inspector.get_columns(table.name)}
            assert list(columns) == [c.name for c in table.columns], table.name
            for column in table.columns:
                assert columns[column.name]["nullable"] == column.nullable, column
            indexes = {i["name"] for i in inspector.get_indexes(table.name)}
            assert {i.name for i in table.indexes} <= indexes, table.name
        assert _versions(engine) == list(range(1, SCHEMA_VERSION + 1))
        assert migrations.migrate(engine) == (SCHEMA_VERSION, SCHEMA_VERSION)  # idempotent
    finally:
        engine.dispose()


def test_empty_sqlite_file_is_a_version_0_store(tmp_path: Path) -> None:
    path = tmp_path / "empty.db"
    path.write_bytes(b"")
    with open_store(str(path)) as store:
        assert _versions(store.engine) == list(range(1, SCHEMA_VERSION + 1))
        assert store.list_trips() == []


def test_old_store_is_upgraded_when_opened(
    store_url: str, make_summary: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    # a store of the current version with data, opened by a (test) release one newer
    with open_store(store_url) as v1:
        v1.save_trip(make_summary("t1"), None)
    monkeypatch.setattr(migrations, "MIGRATIONS", (*migrations.MIGRATIONS, _add_note_column))
    # a release with one more migration has a schema version one higher (migrations.py
    # checks the two agree), which is what tells the sqlite3 store to migrate a file
    monkeypatch.setattr(core, "SCHEMA_VERSION", SCHEMA_VERSION + 1)
    with open_store(store_url) as v2:
        assert _versions(v2.engine) == list(range(1, SCHEMA_VERSION + 2))
        assert [t.trip for t in v2.list_trips()] == ["t1"]
        with v2.engine.connect() as conn:
            assert conn.exec_driver_sql("SELECT note FROM trips").scalar_one() == ""


def test_store_newer_than_the_code_is_refused(store_url: str) -> None:
    engine = _engine(store_url)
    try:
        migrations.migrate(engine, (*migrations.MIGRATIONS, _add_note_column))
    finally:
        engine.dispose()
    with pytest.raises(
        StoreError,
        match=rf"has schema version {SCHEMA_VERSION + 1}, newer than this busenergy "
        rf"supports \({SCHEMA_VERSION}\); up",
    ):
        open_store(store_url)


def test_failing_migration_rolls_back_completely(store_url: str) -> None:
    def half_done(conn: sa.Connection) -> None:
        _add_note_column(conn)
        raise RuntimeError("the next migration failed halfway")

    engine = _engine(store_url)
    try:
        migrations.migrate(engine)
        with pytest.raises(RuntimeError, match="halfway"):
            migrations.migrate(engine, (*migrations.MIGRATIONS, half_done))
        assert _versions(engine) == list(range(1, SCHEMA_VERSION + 1))
        columns = {c["name"] for c in sa.inspect(engine).get_columns("trips")}
        assert "note" not in columns
    finally:
        engine.dispose()


def test_version_0_migration_can_stop_early(store_url: str) -> None:
    engine = _engine(store_url)
    try:
        assert migrations.migrate(engine, target=0) == (0, 0)
        with engine.connect() as conn:
            assert migrations.current_version(conn) == 0
    finally:
        engine.dispose()


def test_foreign_tables_without_schema_version_are_refused(store_url: str) -> None:
    engine = _engine(store_url)
    try:
        with engine.begin() as conn:
            conn.exec_driver_sql("CREATE TABLE profiles (name TEXT)")
    finally:
        engine.dispose()
    with pytest.raises(StoreError, match="already holds tables profiles but no schema_version"):
        open_store(store_url)


def test_another_programs_sqlite_file_is_left_alone(tmp_path: Path) -> None:
    """Regression: ``--store`` naming another program's SQLite file (tables of its own,
    none of busenergy's) silently added busenergy's tables to it and stored trips there.

    Expected: a StoreError naming its tables, and the file byte for byte as it was. (A
    PostgreSQL database may be shared with other programs and is still migrated.)"""
    import sqlite3

    path = tmp_path / "app.db"
    with sqlite3.connect(path) as conn:
        conn.execute("CREATE TABLE settings (key TEXT, value TEXT)")
        conn.execute("INSERT INTO settings VALUES ('theme', 'dark')")
    conn.close()
    before = path.read_bytes()
    with pytest.raises(
        StoreError,
        match=r"app\.db is another program's SQLite database \(tables settings\).*give a new",
    ):
        open_store(str(path))
    assert path.read_bytes() == before


def test_version_1_store_with_trips_is_upgraded_to_trip_accounting(store_url: str) -> None:
    # guards migration 2: trips stored before it read back with nothing bridged
    engine = _engine(store_url)
    try:
        migrations.migrate(engine, target=1)
        with engine.begin() as conn:
            conn.exec_driver_sql(
                "INSERT INTO trips (trip, vehicle_id, route_id, start_time, end_time, "
                "distance_m, measured_kwh, normative_kwh, final_projected_kwh, profile, status, "
                "drive_kwh, aux_kwh, mass_kg, aux_gain, flags, n_samples, created_at) VALUES "
                "('old', 'bus', 'R', 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 'base', 'complete', "
                "1.0, 1.0, 19000.0, 1.0, '', 10, '2026-01-01 00:00:00')"
            )
    finally:
        engine.dispose()
    with open_store(store_url) as store:
        (old,) = store.list_trips()
        assert (old.trip, old.bridged_s, old.bridged_kwh) == ("old", 0.0, 0.0)


def test_version_2_store_with_duplicate_trips_keeps_the_first_of_each(store_url: str) -> None:
    """Issue 7 (8): a store filled by two replays of the same data held each trip twice;
    migration 3 keeps the first stored copy (with its trip profile) and makes a trip its
    vehicle and departure time."""
    engine = _engine(store_url)
    columns = (
        "trip, vehicle_id, route_id, start_time, end_time, distance_m, measured_kwh, "
        "normative_kwh, final_projected_kwh, profile, status, drive_kwh, aux_kwh, mass_kg, "
        "aux_gain, flags, n_samples, created_at"
    )
    rows = [  # (trip, vehicle, departure, stored at)
        ("first", "bus1", 100.0, "2026-01-01 00:00:00"),
        ("copy", "bus1", 100.0, "2026-01-02 00:00:00"),
        ("copy2", "bus1", 100.0, "2026-01-02 00:00:00"),
        ("other-bus", "bus2", 100.0, "2026-01-02 00:00:00"),
        ("later", "bus1", 200.0, "2026-01-02 00:00:00"),
    ]
    try:
        migrations.migrate(engine, target=2)
        with engine.begin() as conn:
            for trip, vehicle, start, created in rows:
                conn.exec_driver_sql(
                    f"INSERT INTO trips ({columns}) VALUES ('{trip}', '{vehicle}', 'R', "
                    f"{start}, 2.0, 3.0, 4.0, 5.0, 6.0, 'base', 'complete', 1.0, 1.0, "
                    f"19000.0, 1.0, '', 10, '{created}')"
                )
            for trip in ("first", "copy"):
                conn.exec_driver_sql(
                    "INSERT INTO trip_profiles (trip, route_id, vehicle_id, created_at, "
                    "consumed, trip_count, n_points, arrays, checksum, provenance, units) "
                    f"VALUES ('{trip}', 'R', 'bus1', '2026-01-01 00:00:00', false, 1, 2, "
                    "'x', 'c', '{}', '{}')"
                )
        assert migrations.migrate(engine) == (2, SCHEMA_VERSION)
        with engine.connect() as conn:
            trips = sorted(r[0] for r in conn.exec_driver_sql("SELECT trip FROM trips"))
            kept = [r[0] for r in conn.exec_driver_sql("SELECT trip FROM trip_profiles")]
        assert trips == ["first", "later", "other-bus"]
        assert kept == ["first"]
        indexes = {i["name"]: i for i in sa.inspect(engine).get_indexes("trips")}
        assert indexes["uq_trips_vehicle_start"]["unique"]
    finally:
        engine.dispose()


def test_a_trip_is_its_vehicle_and_departure_time(store_url: str, make_summary: Any) -> None:
    """Issue 7 (8): the same trip seen again is not stored (save_trip says so)."""
    with open_store(store_url) as store:
        assert store.save_trip(make_summary("a", vehicle_id="bus1", start_time=100.0), None)
        again = make_summary("b", vehicle_id="bus1", start_time=100.0, measured_kwh=99.0)
        assert store.save_trip(again, None) is False
        assert store.save_trip(make_summary("c", vehicle_id="bus2", start_time=100.0), None)
        trips = store.list_trips()
        assert sorted(t.trip for t in trips) == ["a", "c"]
        assert {t.measured_kwh for t in trips} == {13.1}
        # the unique key holds even when the check before the insert is bypassed
        with store.engine.begin() as conn, pytest.raises(sa.exc.IntegrityError):
            conn.execute(
                sa.insert(schema.trips).values(
                    **{**again.to_dict(), "created_at": datetime.now(UTC)}
                )
            )


def test_a_trip_cut_off_by_the_end_of_its_data_is_replaced_when_seen_whole(
    store_url: str, make_summary: Any
) -> None:
    """Issue 7 (8): overlapping files: a run over the morning stored the last trip as
    abandoned (stream_ended); a run over the whole day sees it complete and replaces it,
    once; a trip abandoned for another reason stays as stored."""
    cut = make_summary("cut", start_time=100.0, status="abandoned", flags="stream_ended")
    left = make_summary("left", start_time=300.0, status="abandoned", flags="left_route")
    with open_store(store_url) as store:
        assert store.save_trip(cut, None) and store.save_trip(left, None)
        whole = make_summary("whole", start_time=100.0)
        assert store.save_trip(whole, None)
        assert store.save_trip(make_summary("again", start_time=100.0), None) is False
        assert store.save_trip(make_summary("left2", start_time=300.0), None) is False
        trips = {t.trip: t.status for t in store.list_trips()}
        assert trips == {"whole": "complete", "left": "abandoned"}


def test_memory_store_keeps_the_same_trip_identity(make_summary: Any) -> None:
    from busenergy.store.memory import MemoryStore

    store = MemoryStore()
    cut = make_summary("cut", start_time=100.0, status="abandoned", flags="stream_ended")
    assert store.save_trip(cut, None)
    assert store.save_trip(make_summary("whole", start_time=100.0), None)
    assert store.save_trip(make_summary("again", start_time=100.0), None) is False
    assert [t.trip for t in store.trips] == ["whole"]
