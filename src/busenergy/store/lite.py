"""The profile store on the standard library's ``sqlite3``: a SQLite file given by its path.

:class:`LiteStore` runs :class:`~busenergy.store.core.StoreCore`'s statements on the
tables of :mod:`busenergy.store.schema` with ``sqlite3`` directly, as
:class:`~busenergy.store.sqlstore.Store` runs them through SQLAlchemy: the same rows (a
datetime as SQLAlchemy's SQLite text, a boolean as 0 or 1, NaN as NULL), the same
transactions (``BEGIN IMMEDIATE`` for writes, savepoints inside :meth:`~StoreCore.batched`,
foreign keys on, a 30 s wait for another writer) and the same errors. What it saves is
SQLAlchemy: its import is a third of a second of every command, and each statement costs
about 0.1 ms of Python in it against 0.02 ms here (issue 7: the whole ``replay`` command).

A file that is new, of an older schema or not a busenergy store is handed to SQLAlchemy's
migrations first (:func:`busenergy.store.sqlstore.open_sqlalchemy_store`), which create,
upgrade or refuse it with their messages; an up-to-date file opens without that import.
"""

from __future__ import annotations

import functools
import sqlite3
import threading
from collections import namedtuple
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

from busenergy.store import connect, core
from busenergy.store.core import Clock, StoreBatch, StoreCore

if TYPE_CHECKING:
    import sqlalchemy as sa

# The rows the store reads, as the attribute rows core expects (SQLAlchemy's rows have them).
_ProfileRow = namedtuple(
    "_ProfileRow",
    "id route_id kind created_at trip_count mass_kg measured_kwh grid_step_m n_points arrays "
    "checksum provenance units",
)
_TripProfileRow = namedtuple(
    "_TripProfileRow",
    "id trip route_id vehicle_id created_at consumed trip_count mass_kg measured_kwh "
    "grid_step_m n_points arrays checksum provenance units",
)
_ListingRow = namedtuple(
    "_ListingRow",
    (
        "id",
        "route_id",
        "kind",
        "created_at",
        "trip_count",
        "mass_kg",
        "measured_kwh",
        "grid_step_m",
        "n_points",
        "checksum",
    ),
)
_TripRow = namedtuple("_TripRow", ("trip", "status", "flags", "mass_kg", "aux_gain"))

_NEWEST_PROFILE = (
    f"SELECT {', '.join(_ProfileRow._fields)} FROM profiles "
    "WHERE route_id = ? AND kind = ? ORDER BY id DESC LIMIT 1"
)
_PROFILE_LISTING = f"SELECT {', '.join(_ListingRow._fields)} FROM profiles"
_TRIP_OF = (
    f"SELECT {', '.join(_TripRow._fields)} FROM trips WHERE vehicle_id = ? AND start_time = ?"
)
_TRIP_LISTING = f"SELECT {', '.join(core.TRIP_FIELDS)} FROM trips"
_PENDING = "FROM trip_profiles WHERE route_id = ? AND consumed = 0 ORDER BY id"
_PENDING_PROFILES = f"SELECT {', '.join(_TripProfileRow._fields)} {_PENDING}"
_TRIP_PROFILE = f"SELECT {', '.join(_TripProfileRow._fields)} FROM trip_profiles WHERE trip = ?"
_PENDING_IDS = f"SELECT trip {_PENDING}"

#: How a :class:`~datetime.datetime` is written: SQLAlchemy's SQLite ``DATETIME`` text.
_DATETIME_TEXT = "%04d-%02d-%02d %02d:%02d:%02d.%06d"


def _datetime_to_db(value: datetime) -> str:
    """SQLAlchemy's SQLite text of a datetime (its fields as they are, as SQLAlchemy does)."""
    return _DATETIME_TEXT % (
        value.year,
        value.month,
        value.day,
        value.hour,
        value.minute,
        value.second,
        value.microsecond,
    )


def _datetime_from_db(value: object) -> datetime:
    """A naive datetime from its text; ValueError (as SQLAlchemy raises) if it is not one."""
    if not isinstance(value, str):
        raise ValueError(f"Invalid isoformat string: {value!r}")
    return datetime.fromisoformat(value)


def _trip_profile_row(row: tuple[Any, ...]) -> Any:
    """A ``trip_profiles`` row with its datetime and boolean decoded, as SQLAlchemy's."""
    profile = _TripProfileRow._make(row)
    created_at = _datetime_from_db(profile.created_at)
    return profile._replace(created_at=created_at, consumed=bool(profile.consumed))


def _to_db(values: dict[str, Any]) -> dict[str, Any]:
    """Column values as sqlite3 binds them: datetimes as text, booleans as 0 or 1."""
    out = dict(values)
    for name, value in values.items():
        if isinstance(value, datetime):
            out[name] = _datetime_to_db(value)
        elif isinstance(value, bool):
            out[name] = int(value)
    return out


@functools.cache
def _insert_sql(table: str, columns: tuple[str, ...]) -> str:
    """``INSERT INTO table (columns) VALUES (:column, ...)``: internal names only."""
    return (
        f"INSERT INTO {table} ({', '.join(columns)}) "
        f"VALUES ({', '.join(':' + name for name in columns)})"
    )


def _insert(conn: sqlite3.Connection, table: str, values: dict[str, Any]) -> int:
    """Insert one row; its rowid (the autoincrement id where the table has one)."""
    cursor = conn.execute(_insert_sql(table, tuple(values)), _to_db(values))
    return int(cursor.lastrowid or 0)


def _in(trips: list[str]) -> str:
    return ", ".join("?" * len(trips))


class _Transaction:
    """A write transaction of :meth:`LiteStore.batched`: ``BEGIN IMMEDIATE`` ... ``COMMIT``."""

    def __init__(self, conn: sqlite3.Connection) -> None:
        self._conn = conn
        conn.execute("BEGIN IMMEDIATE")

    def commit(self) -> None:
        self._conn.execute("COMMIT")

    def rollback(self) -> None:
        if self._conn.in_transaction:
            self._conn.execute("ROLLBACK")


class LiteStore(StoreCore):
    """A profile store in a SQLite file, on ``sqlite3``; open one with
    :func:`busenergy.store.open_store` (which migrates the file first when it must).

    Parameters
    ----------
    path : Path
        The SQLite file, already at the current schema version.
    description : str
        How error messages name the store.
    clock : callable, optional
        Returns the current time as an aware datetime (``created_at`` columns).
    """

    _db_errors = (sqlite3.Error,)
    _integrity_errors = (sqlite3.IntegrityError,)

    def __init__(self, path: Path, *, description: str, clock: Clock | None = None) -> None:
        super().__init__(description=description, clock=clock)
        self._path = path
        self._lock = threading.Lock()
        #: Connections not in use (one per thread that used the store at once, at most).
        self._idle: list[sqlite3.Connection] = []
        self._engine: sa.Engine | None = None

    @property
    def path(self) -> Path:
        """The SQLite file."""
        return self._path

    @property
    def engine(self) -> sa.Engine:
        """A SQLAlchemy engine on the same file (for tools and tests; imports SQLAlchemy)."""
        self._check_open()
        if self._engine is None:
            self._engine = connect.create_engine(connect.resolve(str(self._path)))
        return self._engine

    # ------------------------------------------------------------------ connections
    def _connect(self) -> sqlite3.Connection:
        """A new connection: transactions begun by this class, foreign keys on."""
        conn = sqlite3.connect(
            self._path,
            timeout=connect.SQLITE_TIMEOUT_S,
            isolation_level=None,  # the module emits no BEGIN of its own
            check_same_thread=False,  # the pool hands it to one thread at a time
        )
        conn.execute("PRAGMA foreign_keys = ON")
        return conn

    def _checkout(self) -> sqlite3.Connection:
        with self._lock:
            if self._idle:
                return self._idle.pop()
        return self._connect()

    def _checkin(self, conn: sqlite3.Connection) -> None:
        if conn.in_transaction:  # a failed COMMIT or ROLLBACK left it open: do not reuse it
            try:
                conn.execute("ROLLBACK")
            except sqlite3.Error:
                conn.close()
                return
        with self._lock:
            if not self._closed:
                self._idle.append(conn)
                return
        conn.close()

    @contextmanager
    def _connection(self) -> Iterator[sqlite3.Connection]:
        conn = self._checkout()
        try:
            yield conn
        finally:
            self._checkin(conn)

    # ------------------------------------------------------------------ transactions
    def _dispose(self) -> None:
        with self._lock:
            idle, self._idle = self._idle, []
        for conn in idle:
            conn.close()
        if self._engine is not None:
            self._engine.dispose()

    def _open_batch(self, every_s: float) -> tuple[sqlite3.Connection, StoreBatch]:
        conn = self._checkout()
        try:
            return conn, StoreBatch(self, lambda: _Transaction(conn), every_s)
        except BaseException:
            self._checkin(conn)
            raise

    def _close_batch(self, conn: sqlite3.Connection) -> None:
        self._checkin(conn)

    @contextmanager
    def _savepoint(self, conn: sqlite3.Connection) -> Iterator[None]:
        conn.execute("SAVEPOINT busenergy_write")
        try:
            yield
        except BaseException:
            conn.execute("ROLLBACK TO busenergy_write")
            conn.execute("RELEASE busenergy_write")
            raise
        conn.execute("RELEASE busenergy_write")

    @contextmanager
    def _transaction(self) -> Iterator[sqlite3.Connection]:
        with self._connection() as conn:
            conn.execute("BEGIN IMMEDIATE")
            try:
                yield conn
            except BaseException:
                if conn.in_transaction:
                    conn.execute("ROLLBACK")
                raise
            conn.execute("COMMIT")

    @contextmanager
    def _reading(self) -> Iterator[sqlite3.Connection]:
        with self._connection() as conn:
            conn.execute("BEGIN")  # one snapshot for the block's reads
            try:
                yield conn
            finally:
                if conn.in_transaction:
                    conn.execute("ROLLBACK")

    # ------------------------------------------------------------------ statements
    def _newest_profile_row(self, conn: sqlite3.Connection, route_id: str, kind: str) -> Any:
        row = conn.execute(_NEWEST_PROFILE, (route_id, kind)).fetchone()
        if row is None:
            return None
        profile = _ProfileRow._make(row)  # created_at decoded as SQLAlchemy decodes it
        return profile._replace(created_at=_datetime_from_db(profile.created_at))

    def _insert_profile(self, conn: sqlite3.Connection, values: dict[str, Any]) -> int:
        return _insert(conn, "profiles", values)

    def _profile_rows(self, conn: sqlite3.Connection, route_id: str | None) -> list[Any]:
        if route_id is None:
            rows = conn.execute(_PROFILE_LISTING + " ORDER BY route_id, id").fetchall()
        else:
            sql = _PROFILE_LISTING + " WHERE route_id = ? ORDER BY route_id, id"
            rows = conn.execute(sql, (route_id,)).fetchall()
        listing = [_ListingRow._make(row) for row in rows]
        return [r._replace(created_at=_datetime_from_db(r.created_at)) for r in listing]

    def _insert_trip_counter(self, conn: sqlite3.Connection, values: dict[str, Any]) -> int:
        return _insert(conn, "trip_counter", values)

    def _trip_row(self, conn: sqlite3.Connection, vehicle_id: str, start_time: float) -> Any:
        row = conn.execute(_TRIP_OF, (vehicle_id, start_time)).fetchone()
        return None if row is None else _TripRow._make(row)

    def _has_trip(self, conn: sqlite3.Connection, trip: str) -> bool:
        return conn.execute("SELECT 1 FROM trips WHERE trip = ?", (trip,)).fetchone() is not None

    def _delete_trip(self, conn: sqlite3.Connection, trip: str) -> None:
        conn.execute("DELETE FROM trip_profiles WHERE trip = ?", (trip,))
        conn.execute("DELETE FROM trips WHERE trip = ?", (trip,))

    def _insert_trip(self, conn: sqlite3.Connection, values: dict[str, Any]) -> None:
        _insert(conn, "trips", values)

    def _insert_trip_profile(self, conn: sqlite3.Connection, values: dict[str, Any]) -> None:
        _insert(conn, "trip_profiles", values)

    def _trip_rows(self, conn: sqlite3.Connection, route_id: str | None) -> list[dict[str, Any]]:
        if route_id is None:
            rows = conn.execute(_TRIP_LISTING + " ORDER BY start_time, trip").fetchall()
        else:
            sql = _TRIP_LISTING + " WHERE route_id = ? ORDER BY start_time, trip"
            rows = conn.execute(sql, (route_id,)).fetchall()
        return [dict(zip(core.TRIP_FIELDS, row, strict=True)) for row in rows]

    def _trip_profile_row(self, conn: sqlite3.Connection, trip: str) -> Any:
        row = conn.execute(_TRIP_PROFILE, (trip,)).fetchone()
        return None if row is None else _trip_profile_row(row)

    def _pending_rows(self, conn: sqlite3.Connection, route_id: str) -> list[Any]:
        rows = conn.execute(_PENDING_PROFILES, (route_id,)).fetchall()
        return [_trip_profile_row(row) for row in rows]

    def _pending_trips(self, conn: sqlite3.Connection, route_id: str) -> list[str]:
        return [trip for (trip,) in conn.execute(_PENDING_IDS, (route_id,)).fetchall()]

    def _consumed_of(
        self, conn: sqlite3.Connection, route_id: str, trips: list[str]
    ) -> list[tuple[str, Any]]:
        sql = (
            "SELECT trip, consumed FROM trip_profiles "
            f"WHERE route_id = ? AND trip IN ({_in(trips)})"
        )
        return [(trip, consumed) for trip, consumed in conn.execute(sql, (route_id, *trips))]

    def _consume(self, conn: sqlite3.Connection, route_id: str, trips: list[str]) -> int:
        sql = (
            "UPDATE trip_profiles SET consumed = 1 "
            f"WHERE route_id = ? AND trip IN ({_in(trips)}) AND consumed = 0"
        )
        return int(conn.execute(sql, (route_id, *trips)).rowcount)

    def _state_of(self, conn: sqlite3.Connection, table: str, value: str) -> Any:
        key = core.STATE_TABLES[table]
        row = conn.execute(f"SELECT state FROM {table} WHERE {key} = ?", (value,)).fetchone()
        return None if row is None else row[0]

    def _replace_state(
        self, conn: sqlite3.Connection, table: str, value: str, state: str, updated_at: datetime
    ) -> None:
        key = core.STATE_TABLES[table]
        conn.execute(f"DELETE FROM {table} WHERE {key} = ?", (value,))
        _insert(conn, table, {key: value, "state": state, "updated_at": updated_at})


def schema_version(path: Path) -> int | None:
    """The schema version of an existing busenergy SQLite file; None when the file is new,
    not a busenergy store or cannot be read (SQLAlchemy's migrations then say which)."""
    if not path.is_file():
        return None
    try:
        conn = sqlite3.connect(path, timeout=connect.SQLITE_TIMEOUT_S)
        try:
            row = conn.execute("SELECT max(version) FROM schema_version").fetchone()
        finally:
            conn.close()
    except sqlite3.Error:
        return None
    return row[0] if row is not None and isinstance(row[0], int) else None


def open_lite_store(path: Path, *, clock: Clock | None = None, create: bool = True) -> LiteStore:
    """Open the SQLite store at ``path`` on ``sqlite3``, created or migrated first if it must be.

    Raises :class:`~busenergy.errors.StoreError` as
    :func:`busenergy.store.sqlstore.open_sqlalchemy_store` does.
    """
    connect.sqlite_path(path, create=create)
    if schema_version(path) != core.SCHEMA_VERSION:
        from busenergy.store.sqlstore import open_sqlalchemy_store

        open_sqlalchemy_store(str(path), clock=clock, create=create).close()
    return LiteStore(path, description=str(path), clock=clock)
