"""The profile store on SQLAlchemy Core: PostgreSQL, ``:memory:`` and ``sqlite://`` URLs.

:class:`Store` runs :class:`~busenergy.store.core.StoreCore`'s statements through
SQLAlchemy, the same code for SQLite and PostgreSQL. Every write is one ``engine.begin()``
transaction, so a failure leaves nothing half-written; inside :meth:`Store.batched` (a
replay) the writes of up to a second share one transaction, each write a savepoint in it.
Every profile read verifies the blob's checksum and shape; a corrupt row raises
:class:`~busenergy.errors.ProfileError`. A SQLite file given by its path is opened by
:class:`~busenergy.store.lite.LiteStore` instead (the same tables, no SQLAlchemy import).
"""

from __future__ import annotations

import functools
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import datetime
from pathlib import Path
from typing import Any

import sqlalchemy as sa
from sqlalchemy.exc import DBAPIError, IntegrityError, SQLAlchemyError

from busenergy.errors import StoreError
from busenergy.store import connect, core, migrations, schema
from busenergy.store.core import ActiveProfile as ActiveProfile  # this module's before core
from busenergy.store.core import Clock, StoreBatch, StoreCore
from busenergy.store.core import ProfileInfo as ProfileInfo

# The statements a replay runs for every trip, built once with their values as bound
# parameters: a statement built on each call cost about 0.3 ms of Python (construction and
# its cache key), four times its execution on SQLite, about 0.2 s of a 32-trip bus-day.
_T, _TP, _P = schema.trips, schema.trip_profiles, schema.profiles
_INSERT_TRIP = sa.insert(_T)
_INSERT_TRIP_PROFILE = sa.insert(_TP)
_INSERT_PROFILE = sa.insert(_P)
_INSERT_TRIP_COUNTER = sa.insert(schema.trip_counter)
_TRIP_OF = sa.select(_T.c.trip, _T.c.status, _T.c.flags, _T.c.mass_kg, _T.c.aux_gain).where(
    _T.c.vehicle_id == sa.bindparam("vehicle_id"), _T.c.start_time == sa.bindparam("start_time")
)
_TRIP_BY_ID = sa.select(_T.c.trip).where(_T.c.trip == sa.bindparam("trip"))
_DELETE_TRIP = sa.delete(_T).where(_T.c.trip == sa.bindparam("trip"))
_DELETE_TRIP_PROFILE = sa.delete(_TP).where(_TP.c.trip == sa.bindparam("trip"))
_PENDING = _TP.c.route_id == sa.bindparam("route_id"), _TP.c.consumed == sa.false()
_PENDING_IDS = sa.select(_TP.c.trip).where(*_PENDING).order_by(_TP.c.id)
_TRIP_PROFILE = sa.select(_TP).where(_TP.c.trip == sa.bindparam("trip"))
_PENDING_PROFILES = sa.select(_TP).where(*_PENDING).order_by(_TP.c.id)
_IN_TRIPS = (  # not the column names: an UPDATE keeps those for its SET clause
    _TP.c.route_id == sa.bindparam("of_route"),
    _TP.c.trip.in_(sa.bindparam("of_trips", expanding=True)),
)
_CONSUMED_OF = sa.select(_TP.c.trip, _TP.c.consumed).where(*_IN_TRIPS)
_CONSUME = sa.update(_TP).where(*_IN_TRIPS, _TP.c.consumed == sa.false()).values(consumed=True)
_NEWEST_PROFILE = (
    sa.select(_P)
    .where(_P.c.route_id == sa.bindparam("route_id"), _P.c.kind == sa.bindparam("kind"))
    .order_by(_P.c.id.desc())
    .limit(1)
)
_PROFILE_LISTING = sa.select(
    _P.c.id,
    _P.c.route_id,
    _P.c.kind,
    _P.c.created_at,
    _P.c.trip_count,
    _P.c.mass_kg,
    _P.c.measured_kwh,
    _P.c.grid_step_m,
    _P.c.n_points,
    _P.c.checksum,
).order_by(_P.c.route_id, _P.c.id)
_TRIP_LISTING = sa.select(*(_T.c[n] for n in core.TRIP_FIELDS)).order_by(_T.c.start_time, _T.c.trip)


@functools.cache
def _state_statements(table: str) -> tuple[sa.Select[Any], sa.Delete, sa.Insert]:
    """(load, delete, insert) of one row of a per-route / per-vehicle state table."""
    t = schema.metadata.tables[table]
    where = t.c[core.STATE_TABLES[table]] == sa.bindparam("key")
    return sa.select(t.c.state).where(where), sa.delete(t).where(where), sa.insert(t)


class Store(StoreCore):
    """A profile store on a SQLAlchemy engine; open one with :func:`busenergy.store.open_store`.

    Parameters
    ----------
    engine : sqlalchemy.Engine
        Engine of a database already migrated to the current schema.
    description : str
        How error messages name the store (path or URL without password).
    clock : callable, optional
        Returns the current time as an aware datetime (``created_at`` columns).
    """

    _db_errors = (SQLAlchemyError,)
    _integrity_errors = (IntegrityError,)

    def __init__(self, engine: sa.Engine, *, description: str, clock: Clock | None = None) -> None:
        super().__init__(description=description, clock=clock)
        self._engine = engine

    @property
    def engine(self) -> sa.Engine:
        """The SQLAlchemy engine (for tools and tests)."""
        self._check_open()
        return self._engine

    # ------------------------------------------------------------------ transactions
    def _reason(self, exc: BaseException) -> object:
        return exc.orig if isinstance(exc, DBAPIError) else exc

    def _dispose(self) -> None:
        self._engine.dispose()

    def _open_batch(self, every_s: float) -> tuple[sa.Connection, StoreBatch]:
        conn = self._engine.connect()
        try:
            return conn, StoreBatch(self, conn.begin, every_s)
        except BaseException:
            conn.close()
            raise

    def _close_batch(self, conn: sa.Connection) -> None:
        conn.close()

    @contextmanager
    def _savepoint(self, conn: sa.Connection) -> Iterator[None]:
        with conn.begin_nested():
            yield

    @contextmanager
    def _transaction(self) -> Iterator[sa.Connection]:
        with self._engine.begin() as conn:
            yield conn

    @contextmanager
    def _reading(self) -> Iterator[sa.Connection]:
        with self._engine.connect() as conn:
            conn.execution_options(**{connect.READ_ONLY_OPTION: True})
            yield conn

    # ------------------------------------------------------------------ statements
    def _newest_profile_row(self, conn: sa.Connection, route_id: str, kind: str) -> Any:
        return conn.execute(_NEWEST_PROFILE, {"route_id": route_id, "kind": kind}).first()

    def _insert_profile(self, conn: sa.Connection, values: dict[str, Any]) -> int:
        pk = conn.execute(_INSERT_PROFILE, values).inserted_primary_key
        if pk is None:  # pragma: no cover - every supported backend returns it
            raise StoreError(f"store {self._description} returned no profile id")
        return int(pk[0])

    def _profile_rows(self, conn: sa.Connection, route_id: str | None) -> list[Any]:
        query = _PROFILE_LISTING
        if route_id is not None:
            query = query.where(_P.c.route_id == route_id)
        return list(conn.execute(query).all())

    def _insert_trip_counter(self, conn: sa.Connection, values: dict[str, Any]) -> int:
        pk = conn.execute(_INSERT_TRIP_COUNTER, values).inserted_primary_key
        if pk is None:  # pragma: no cover - every supported backend returns it
            raise StoreError(f"store {self._description} returned no trip counter id")
        return int(pk[0])

    def _trip_row(self, conn: sa.Connection, vehicle_id: str, start_time: float) -> Any:
        return conn.execute(_TRIP_OF, {"vehicle_id": vehicle_id, "start_time": start_time}).first()

    def _has_trip(self, conn: sa.Connection, trip: str) -> bool:
        return conn.execute(_TRIP_BY_ID, {"trip": trip}).first() is not None

    def _delete_trip(self, conn: sa.Connection, trip: str) -> None:
        conn.execute(_DELETE_TRIP_PROFILE, {"trip": trip})
        conn.execute(_DELETE_TRIP, {"trip": trip})

    def _insert_trip(self, conn: sa.Connection, values: dict[str, Any]) -> None:
        # values as parameters, not in the statement: one cached statement, no clause
        # built per value (a third of a trip's store time before)
        conn.execute(_INSERT_TRIP, values)

    def _insert_trip_profile(self, conn: sa.Connection, values: dict[str, Any]) -> None:
        conn.execute(_INSERT_TRIP_PROFILE, values)

    def _trip_rows(self, conn: sa.Connection, route_id: str | None) -> list[dict[str, Any]]:
        query = _TRIP_LISTING
        if route_id is not None:
            query = query.where(_T.c.route_id == route_id)
        return [dict(row) for row in conn.execute(query).mappings().all()]

    def _trip_profile_row(self, conn: sa.Connection, trip: str) -> Any:
        return conn.execute(_TRIP_PROFILE, {"trip": trip}).first()

    def _pending_rows(self, conn: sa.Connection, route_id: str) -> list[Any]:
        return list(conn.execute(_PENDING_PROFILES, {"route_id": route_id}).all())

    def _pending_trips(self, conn: sa.Connection, route_id: str) -> list[str]:
        return list(conn.execute(_PENDING_IDS, {"route_id": route_id}).scalars())

    def _consumed_of(
        self, conn: sa.Connection, route_id: str, trips: list[str]
    ) -> list[tuple[str, Any]]:
        rows = conn.execute(_CONSUMED_OF, {"of_route": route_id, "of_trips": trips}).all()
        return [(trip, consumed) for trip, consumed in rows]

    def _consume(self, conn: sa.Connection, route_id: str, trips: list[str]) -> int:
        return int(conn.execute(_CONSUME, {"of_route": route_id, "of_trips": trips}).rowcount)

    def _state_of(self, conn: sa.Connection, table: str, value: str) -> Any:
        load, _, _ = _state_statements(table)
        return conn.execute(load, {"key": value}).scalar()

    def _replace_state(
        self, conn: sa.Connection, table: str, value: str, state: str, updated_at: datetime
    ) -> None:
        _, delete, insert = _state_statements(table)
        conn.execute(delete, {"key": value})
        key = core.STATE_TABLES[table]
        conn.execute(insert, {key: value, "state": state, "updated_at": updated_at})


def open_sqlalchemy_store(
    url_or_path: str, *, clock: Clock | None = None, create: bool = True
) -> Store:
    """Open (and create or migrate) the store at ``url_or_path`` on SQLAlchemy.

    :func:`busenergy.store.open_store` calls it for URLs and ``:memory:``, and to create or
    migrate a SQLite file before :class:`~busenergy.store.lite.LiteStore` opens it; the
    parameters and the errors are :func:`~busenergy.store.open_store`'s.
    """
    target = connect.resolve(url_or_path)
    if target.backend == "sqlite" and not target.in_memory:
        connect.sqlite_path(Path(target.description), create=create)
    engine = connect.create_engine(target)
    try:
        migrations.migrate(engine, migrations.MIGRATIONS, description=target.description)
    except StoreError:
        engine.dispose()
        raise
    except DBAPIError as exc:
        engine.dispose()
        raise _open_error(target, exc) from exc
    except SQLAlchemyError as exc:
        engine.dispose()
        raise StoreError(f"cannot open store {target.description}: {exc}") from exc
    return Store(engine, description=target.description, clock=clock)


def _open_error(target: connect.StoreTarget, exc: DBAPIError) -> StoreError:
    reason = str(exc.orig).strip().splitlines()[0] if str(exc.orig).strip() else repr(exc.orig)
    if target.backend == "postgresql":
        if not isinstance(exc, sa.exc.OperationalError):
            return StoreError(f"cannot open PostgreSQL store {target.description}: {reason}")
        unreachable = ("refused", "timeout expired", "could not translate", "no route")
        hint = (
            "is the server running?"
            if any(word in reason.lower() for word in unreachable)
            else "check the user, password and database name in the URL"
        )
        return StoreError(f"cannot connect to PostgreSQL at {target.description}: {reason}; {hint}")
    if "not a database" in reason or "malformed" in reason:
        return StoreError(
            f"{target.description} is not a SQLite database ({reason}); give the path of a "
            "busenergy store or a new file name"
        )
    return StoreError(
        f"cannot open SQLite store {target.description}: {reason}; check that the file "
        "is readable and writable"
    )
