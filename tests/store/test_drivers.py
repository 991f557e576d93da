"""The two drivers of a SQLite store write the same rows: LiteStore (sqlite3, a file's path)
and Store (SQLAlchemy, a sqlite:/// URL) read what the other wrote, value for value; a
file at the current schema opens without importing SQLAlchemy."""

from __future__ import annotations

import math
import subprocess
import sys
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st
from sqlalchemy.dialects import sqlite

from busenergy.store import LiteStore, Store, StoreCore, open_store
from busenergy.store.lite import _datetime_from_db, _datetime_to_db


def _ticking_clock() -> Any:
    now = [datetime(2026, 12, 17, 8, 0, 0, 123456, tzinfo=UTC)]

    def clock() -> datetime:
        now[0] += timedelta(seconds=1, microseconds=7)
        return now[0]

    return clock


def _fill(store: StoreCore, make_profile: Any, make_summary: Any) -> None:
    """A bit of everything a replay writes: profiles, trips, pending and consumed trip
    profiles, a NaN, a replaced cut-off trip, both state tables."""
    store.save_profile(make_profile(seed=1))
    store.save_profile(make_profile("401-B", "prior", seed=2, mass_kg=math.nan))
    for k in range(3):
        trip = store.new_trip_id("7", "401-A", 100.0 * k)
        summary = make_summary(trip, start_time=100.0 * k, aux_gain=math.nan if k == 1 else 1.1)
        assert store.save_trip(summary, make_profile(kind="trip", seed=10 + k))
    cut = make_summary(
        "cut", vehicle_id="8", start_time=5.0, status="abandoned", flags="stream_ended"
    )
    assert store.save_trip(cut, None)
    assert store.save_trip(make_summary("whole", vehicle_id="8", start_time=5.0), None)
    pending = [t for t, _ in store.pending_trip_profiles("401-A")]
    store.save_updated_profile(make_profile(kind="updated", seed=3), pending[:2])
    store.save_interval_state("401-A", '{"interval": 1}')
    store.save_bellow_state("7", '{"bellow": 2}')


def _everything(store: StoreCore) -> dict[str, Any]:
    """All a store gives back, in comparable form (NaN as a string)."""

    def plain(x: Any) -> Any:
        return "nan" if isinstance(x, float) and math.isnan(x) else x

    profiles = []
    for info in store.list_profiles():
        profile = store.load_profile(info.route_id, info.kind)
        assert profile is not None
        profiles.append((info, profile.rci_m_s2.tobytes(), profile.provenance))
    return {
        "listing": [tuple(plain(v) for v in vars(i).values()) for i, _, _ in profiles],
        "profiles": [(blob, prov) for _, blob, prov in profiles],
        "trips": [tuple(plain(v) for v in vars(t).values()) for t in store.list_trips()],
        "pending": [
            (t, p.rci_m_s2.tobytes()) for t, p in store.pending_trip_profiles("401-A")
        ],
        "pending_ids": store.pending_trip_ids("401-A"),
        "active": (store.active_profile("401-A") or None).kind,  # type: ignore[union-attr]
        "states": (store.load_interval_state("401-A"), store.load_bellow_state("7")),
        "estimates": store.stored_trip_estimates("7", 0.0),
        "trip_of": store.stored_trip_id("8", 5.0),
        "trip_profiles": [
            None if (p := store.load_trip_profile(t.trip)) is None else p.rci_m_s2.tobytes()
            for t in store.list_trips()
        ],
    }


@pytest.mark.parametrize("writer", ["path", "url"])
def test_each_driver_reads_what_the_other_wrote(
    tmp_path: Path, writer: str, make_profile: Any, make_summary: Any
) -> None:
    path = tmp_path / "store.db"
    by = {"path": str(path), "url": f"sqlite:///{path}"}
    with open_store(by[writer], clock=_ticking_clock()) as store:
        _fill(store, make_profile, make_summary)
        written = _everything(store)
    reader = "url" if writer == "path" else "path"
    with open_store(by[reader]) as other:
        assert isinstance(other, Store if reader == "url" else LiteStore)
        assert _everything(other) == written
        # and the other driver goes on writing in the same file
        other.save_trip(make_summary("t9", start_time=900.0), make_profile(kind="trip"))
    with open_store(by[writer]) as store:
        assert [t.trip for t in store.list_trips()][-1] == "t9"
        assert store.load_trip_profile("t9") is not None
        assert store.load_trip_profile("no such trip") is None
    # 3 trip profiles, 2 of them consumed: load_trip_profile has all 3; "whole" (5 s) none
    assert len(written["pending_ids"]) == 1
    assert [p is None for p in written["trip_profiles"]] == [False, True, False, False]
    assert written["listing"][0][3] == datetime(2026, 12, 17, 8, 0, 1, 123463, tzinfo=UTC)


def test_a_path_opens_on_sqlite3_and_a_url_on_sqlalchemy(tmp_path: Path) -> None:
    path = tmp_path / "s.db"
    with open_store(str(path)) as by_path:
        assert isinstance(by_path, LiteStore) and by_path.path == path
    with open_store(f"sqlite:///{path}") as by_url, open_store(":memory:") as memory:
        assert isinstance(by_url, Store) and isinstance(memory, Store)


@given(
    st.datetimes(
        min_value=datetime(1, 1, 1),
        max_value=datetime(9999, 12, 31, 23, 59, 59, 999999),
        timezones=st.sampled_from([None, UTC]),
    )
)
def test_datetimes_are_written_and_read_as_sqlalchemy_does(value: datetime) -> None:
    dialect = sqlite.dialect()
    column = sqlite.DATETIME()
    text = _datetime_to_db(value)
    assert text == column.bind_processor(dialect)(value)
    assert _datetime_from_db(text) == column.result_processor(dialect, None)(text)


_NO_SQLALCHEMY = """
import sys
from busenergy.store import open_store
with open_store(sys.argv[1]) as store:
    store.active_profile("401-A")
    store.new_trip_id("7", "401-A", 1.0)
print(sorted(m for m in sys.modules if m.split(".")[0] == "sqlalchemy"))
"""


def test_a_store_file_at_the_current_schema_opens_without_sqlalchemy(
    tmp_path: Path, make_profile: Any
) -> None:
    path = tmp_path / "s.db"
    with open_store(str(path)) as store:  # new: created by SQLAlchemy's migrations
        store.save_profile(make_profile())
    out = subprocess.run(
        [sys.executable, "-c", _NO_SQLALCHEMY, str(path)],
        check=True,
        capture_output=True,
        text=True,
    )
    assert out.stdout.strip() == "[]"
