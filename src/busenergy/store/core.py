"""What every SQL store does, whatever drives the SQL: :class:`StoreCore`.

The logic of the profile store lives here once: which profile a trip uses, when a trip seen
again is skipped or replaces the stored one, which trip profiles are pending, and the
messages of every refusal. Two drivers run its statements on the same tables
(:mod:`busenergy.store.schema`):

- :class:`busenergy.store.sqlstore.Store` on SQLAlchemy Core, for PostgreSQL, ``:memory:``
  and ``sqlite://`` URLs;
- :class:`busenergy.store.lite.LiteStore` on the standard library's ``sqlite3``, for a
  SQLite file given by its path (what the commands get by default): the same rows and
  errors without SQLAlchemy's import (a third of a second of every command, issue 7) and
  its cost per statement.

A driver implements the ``_``-prefixed primitives (one statement or two each, on the
connection it is handed) and the transactions: :meth:`StoreCore._write` (one transaction,
or a savepoint of the one :meth:`StoreCore.batched` holds), :meth:`StoreCore._read`.
This module imports no SQL driver.
"""

from __future__ import annotations

import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator, Sequence
from contextlib import AbstractContextManager, contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime
from types import TracebackType
from typing import Any, Protocol

import numpy as np

from busenergy.errors import BusEnergyError, ProfileError, StoreError
from busenergy.profiles.profile import PROFILE_UNITS, RouteProfile
from busenergy.records import TripSummary, choose_profile, supersedes
from busenergy.store import codec

Clock = Callable[[], datetime]

#: Schema version of the tables (the number of migrations, :mod:`busenergy.store.migrations`).
SCHEMA_VERSION = 5

#: Kinds of reference profile the ``profiles`` table holds.
REFERENCE_KINDS: tuple[str, ...] = ("base", "updated", "prior")

#: The per-route and per-vehicle JSON state tables, and their key column.
STATE_TABLES: dict[str, str] = {"interval_states": "route_id", "bellow_states": "vehicle_id"}

_REBUILD = "rebuild it with 'busenergy profile build'"
_REBUILD_BASE = "rebuild the base profile with 'busenergy profile build'"

_TRIP_FLOAT_FIELDS: tuple[str, ...] = (
    "start_time",
    "end_time",
    "distance_m",
    "measured_kwh",
    "normative_kwh",
    "final_projected_kwh",
    "drive_kwh",
    "aux_kwh",
    "mass_kg",
    "aux_gain",
    "bridged_s",
    "bridged_kwh",
)

#: The columns of ``trips`` that hold a :class:`TripSummary` (all but ``created_at``).
TRIP_FIELDS: tuple[str, ...] = tuple(TripSummary.__dataclass_fields__)


def _utc_now() -> datetime:
    return datetime.now(UTC)


def _as_utc(value: datetime) -> datetime:
    """SQLite returns naive datetimes; they were written in UTC."""
    return value.replace(tzinfo=UTC) if value.tzinfo is None else value.astimezone(UTC)


@dataclass(frozen=True)
class ProfileInfo:
    """Metadata of one stored reference profile (no arrays).

    Attributes
    ----------
    id : int
        Row id; the newest profile of a kind has the highest id.
    route_id, kind : str
        Route and kind (``base``, ``updated``, ``prior``).
    created_at : datetime
        When the profile was saved (UTC).
    trip_count : int
        Trips averaged into the profile.
    mass_kg : float
        Mass the RCI was computed with [kg].
    measured_kwh : float
        Mean measured trip energy [kWh].
    grid_step_m : float
        Distance-grid step [m].
    n_points : int
        Number of grid points.
    checksum : str
        SHA-256 of the arrays blob, as stored.
    """

    id: int
    route_id: str
    kind: str
    created_at: datetime
    trip_count: int
    mass_kg: float
    measured_kwh: float
    grid_step_m: float
    n_points: int
    checksum: str

    @property
    def length_m(self) -> float:
        """Route length covered by the profile [m]."""
        return self.grid_step_m * max(self.n_points - 1, 0)


@dataclass(frozen=True)
class ActiveProfile:
    """The reference profile a trip should use, and why the better ones were not used.

    Attributes
    ----------
    profile : RouteProfile
        The profile to use.
    kind : str
        Its kind: ``updated``, ``base`` or ``prior``.
    profile_id : int
        Its row id in the store.
    skipped : tuple of str
        One sentence per better profile that was passed over (corrupt or unhealthy).
    """

    profile: RouteProfile
    kind: str
    profile_id: int
    skipped: tuple[str, ...] = ()


class Transaction(Protocol):
    """A driver's open transaction."""

    def commit(self) -> None: ...

    def rollback(self) -> None: ...


class StoreBatch:
    """The transaction :meth:`StoreCore.batched` holds; :meth:`commit_if_due` between chunks."""

    def __init__(
        self, store: StoreCore, begin: Callable[[], Transaction], every_s: float
    ) -> None:
        self._store = store
        self._begin = begin
        self._tx = begin()
        self.every_s = every_s
        self._since = time.monotonic()
        #: Transactions committed [1].
        self.commits = 0

    def commit_if_due(self) -> None:
        """Commit (and begin the next transaction) when ``every_s`` has passed."""
        if time.monotonic() - self._since >= self.every_s:
            self.commit(again=True)

    def commit(self, again: bool = False) -> None:
        """Commit what was written; with ``again`` begin the next transaction."""
        store = self._store
        try:
            self._tx.commit()
        except store._db_errors as exc:
            raise StoreError(
                f"cannot commit the replay's writes to store {store.description}: "
                f"{store._reason(exc)}; the trips since the last commit were not "
                "stored; run it again (trips stored already are skipped)"
            ) from exc
        self.commits += 1
        if again:
            self._tx = self._begin()
            self._since = time.monotonic()

    def rollback(self) -> None:
        """Undo what was written since the last commit."""
        try:
            self._tx.rollback()
        except self._store._db_errors:  # the connection is gone: nothing to undo in it
            pass


class StoreCore(ABC):
    """A profile store (:class:`busenergy.records.ProfileStore` and more) on some SQL driver.

    Open one with :func:`busenergy.store.open_store`; the subclasses say how the SQL runs.

    Parameters
    ----------
    description : str
        How error messages name the store (path or URL without password).
    clock : callable, optional
        Returns the current time as an aware datetime (``created_at`` columns).
    """

    #: The driver's exceptions: a store operation words them as :class:`StoreError`.
    _db_errors: tuple[type[BaseException], ...] = ()
    #: The driver's exceptions for a broken constraint (a trip stored twice).
    _integrity_errors: tuple[type[BaseException], ...] = ()

    def __init__(self, *, description: str, clock: Clock | None = None) -> None:
        self._description = description
        self._clock: Clock = clock if clock is not None else _utc_now
        self._closed = False
        #: The thread that holds :meth:`batched`'s connection, the connection, the batch.
        self._held: tuple[int, Any, StoreBatch] | None = None

    # ------------------------------------------------------------------ the driver's part
    def _reason(self, exc: BaseException) -> object:
        """What an error message says of a driver exception."""
        return exc

    @abstractmethod
    def _dispose(self) -> None:
        """Close every connection."""
        ...

    @abstractmethod
    def _open_batch(self, every_s: float) -> tuple[Any, StoreBatch]:
        """A connection of its own and a batch holding a transaction on it."""
        ...

    @abstractmethod
    def _close_batch(self, conn: Any) -> None:
        """Give back the connection of :meth:`_open_batch`."""
        ...

    @abstractmethod
    def _savepoint(self, conn: Any) -> AbstractContextManager[None]:
        """A savepoint of ``conn``'s transaction: released, or rolled back on an exception."""
        ...

    @abstractmethod
    def _transaction(self) -> AbstractContextManager[Any]:
        """A write transaction on a connection: committed, or rolled back on an exception."""
        ...

    @abstractmethod
    def _reading(self) -> AbstractContextManager[Any]:
        """A connection in a read transaction, ended when the block ends."""
        ...

    # One statement (or two) each, on the connection they are given.
    @abstractmethod
    def _newest_profile_row(self, conn: Any, route_id: str, kind: str) -> Any:
        ...

    @abstractmethod
    def _insert_profile(self, conn: Any, values: dict[str, Any]) -> int:
        ...

    @abstractmethod
    def _profile_rows(self, conn: Any, route_id: str | None) -> list[Any]:
        ...

    @abstractmethod
    def _insert_trip_counter(self, conn: Any, values: dict[str, Any]) -> int:
        ...

    @abstractmethod
    def _trip_row(self, conn: Any, vehicle_id: str, start_time: float) -> Any:
        ...

    @abstractmethod
    def _has_trip(self, conn: Any, trip: str) -> bool:
        ...

    @abstractmethod
    def _delete_trip(self, conn: Any, trip: str) -> None:
        ...

    @abstractmethod
    def _insert_trip(self, conn: Any, values: dict[str, Any]) -> None:
        ...

    @abstractmethod
    def _insert_trip_profile(self, conn: Any, values: dict[str, Any]) -> None:
        ...

    @abstractmethod
    def _trip_rows(self, conn: Any, route_id: str | None) -> list[dict[str, Any]]:
        ...

    @abstractmethod
    def _trip_profile_row(self, conn: Any, trip: str) -> Any:
        ...

    @abstractmethod
    def _pending_rows(self, conn: Any, route_id: str) -> list[Any]:
        ...

    @abstractmethod
    def _pending_trips(self, conn: Any, route_id: str) -> list[str]:
        ...

    @abstractmethod
    def _consumed_of(self, conn: Any, route_id: str, trips: list[str]) -> list[tuple[str, Any]]:
        ...

    @abstractmethod
    def _consume(self, conn: Any, route_id: str, trips: list[str]) -> int:
        ...

    @abstractmethod
    def _state_of(self, conn: Any, table: str, value: str) -> Any:
        ...

    @abstractmethod
    def _replace_state(
        self, conn: Any, table: str, value: str, state: str, updated_at: datetime
    ) -> None:
        ...

    # ------------------------------------------------------------------ lifecycle
    @property
    def description(self) -> str:
        """The store's path or URL (without password)."""
        return self._description

    def close(self) -> None:
        """Close every connection; the store cannot be used afterwards."""
        if not self._closed:
            self._closed = True
            self._dispose()

    def __enter__(self) -> StoreCore:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def __repr__(self) -> str:
        state = " (closed)" if self._closed else ""
        return f"{type(self).__name__}({self._description!r}){state}"

    def _check_open(self) -> None:
        if self._closed:
            raise StoreError(f"store {self._description} is closed; open it again")

    @contextmanager
    def batched(self, every_s: float = 1.0) -> Iterator[StoreBatch]:
        """Hold one transaction for this thread's writes (and reads) for a while.

        Every write made in the block is a savepoint of the held transaction: whole or,
        on an error, not at all, as on its own. :meth:`StoreBatch.commit_if_due` commits
        once ``every_s`` seconds have passed (a replay calls it between chunks); the end of
        the block commits. An exception in the block commits the writes completed before
        it (as separate transactions would have) and is re-raised; a process killed loses
        the writes since the last commit, whole trips with their profile updates (a
        replay run again makes them). Other writers of a SQLite store wait meanwhile.
        Nested, the outer batch is used (and commits).
        """
        self._check_open()
        me = threading.get_ident()
        if self._held is not None and self._held[0] == me:
            yield self._held[2]
            return
        try:
            conn, batch = self._open_batch(every_s)
        except self._db_errors as exc:
            raise StoreError(
                f"cannot begin writing to store {self._description}: {self._reason(exc)}"
            ) from exc
        self._held = (me, conn, batch)
        try:
            try:
                yield batch
            except BaseException:
                try:
                    batch.commit()
                except StoreError:
                    batch.rollback()
                raise
            batch.commit()
        finally:
            self._held = None
            self._close_batch(conn)

    def _held_conn(self) -> Any:
        held = self._held
        if held is not None and held[0] == threading.get_ident():
            return held[1]
        return None

    @contextmanager
    def _write(self, action: str) -> Iterator[Any]:
        """One transaction: committed when the block ends, rolled back on any exception.

        Inside :meth:`batched`: a savepoint of the held transaction, released or rolled
        back the same way.
        """
        self._check_open()
        held = self._held_conn()
        try:
            if held is not None:
                with self._savepoint(held):
                    yield held
                return
            with self._transaction() as conn:
                yield conn
        except self._db_errors as exc:
            raise StoreError(
                f"cannot {action} in store {self._description}: {self._reason(exc)}; "
                "nothing was written"
            ) from exc

    @contextmanager
    def _read(self, action: str) -> Iterator[Any]:
        self._check_open()
        held = self._held_conn()
        try:
            if held is not None:  # sees the held transaction's writes
                yield held
                return
            with self._reading() as conn:
                yield conn
        except self._db_errors as exc:
            raise StoreError(
                f"cannot {action} from store {self._description}: {self._reason(exc)}"
            ) from exc
        except ValueError as exc:
            if isinstance(exc, BusEnergyError):  # ProfileError of a corrupt row: as it is
                raise
            # a value that cannot be converted as it is fetched (text in a SQLite DATETIME
            # column: "Invalid isoformat string") was a traceback in every command
            raise StoreError(
                f"cannot {action} from store {self._description}: a stored value does not "
                f"decode ({exc}); the store is damaged: restore it from a backup or start a "
                "new one"
            ) from exc

    # ------------------------------------------------------------------ reference profiles
    def load_profile(self, route_id: str, kind: str) -> RouteProfile | None:
        """The newest profile of ``kind`` for ``route_id``, or None when there is none.

        Raises :class:`ProfileError` when that row is corrupt (checksum or shape).
        """
        _check_reference_kind(kind)
        with self._read("load a profile") as conn:
            row = self._newest_profile_row(conn, route_id, kind)
        return None if row is None else _profile_from_row(row, kind)

    def save_profile(self, profile: RouteProfile) -> None:
        """Store a base, prior or updated profile as the newest of its kind."""
        _check_reference_kind(profile.kind)
        values = self._profile_values(profile)
        with self._write(f"save the {profile.kind} profile of route {profile.route_id}") as conn:
            self._insert_profile(conn, values)

    def save_updated_profile(self, profile: RouteProfile, consumed_trips: list[str]) -> None:
        """Store an updated profile and mark ``consumed_trips`` consumed, atomically.

        Raises :class:`StoreError` (and writes nothing) when one of those trip profiles is
        not pending for the profile's route (unknown, or consumed by another process).
        """
        if profile.kind != "updated":
            raise ProfileError(
                f"save_updated_profile got a {profile.kind!r} profile of route "
                f"{profile.route_id!r}; it stores 'updated' profiles, use save_profile "
                "for base and prior"
            )
        values = self._profile_values(profile)
        with self._write(f"save the updated profile of route {profile.route_id}") as conn:
            self._insert_profile(conn, values)
            self._mark_consumed(conn, profile.route_id, consumed_trips)

    def list_profiles(
        self, route_id: str | None = None, *, corrupt: list[str] | None = None
    ) -> list[ProfileInfo]:
        """Metadata of the stored reference profiles, by route then id (oldest first).

        A row whose numbers do not decode raises :class:`ProfileError` naming it; with a
        ``corrupt`` list, it is left out and the message appended there instead (``profile
        show`` lists the others and warns).
        """
        with self._read("list profiles") as conn:
            rows = self._profile_rows(conn, route_id)
        out = []
        for r in rows:
            try:
                out.append(_profile_info(r))
            except ProfileError as exc:
                if corrupt is None:
                    raise
                corrupt.append(str(exc))
        return out

    def active_profile(self, route_id: str) -> ActiveProfile | None:
        """The profile a new trip of ``route_id`` should use (SYSTEM.md 8).

        The newest updated profile if it is intact and healthy, else the newest base
        profile if so, else the newest prior. None when the route has no profile at all.
        Raises :class:`ProfileError` naming every problem when profiles exist but none is
        usable.
        """
        ids: dict[str, int] = {}

        def load(kind: str) -> RouteProfile | None:
            row = self._newest_profile_row(conn, route_id, kind)
            if row is None:
                return None
            ids[kind] = int(row.id)
            return _profile_from_row(row, kind)

        with self._read("load the active profile") as conn:
            choice, skipped = choose_profile(load, route_id)
        if choice is not None:
            return ActiveProfile(choice.profile, choice.kind, ids[choice.kind], skipped)
        if skipped:
            advice = "" if skipped[-1].endswith(_REBUILD) else f"; {_REBUILD_BASE}"
            raise ProfileError(
                f"no usable profile for route {route_id}: " + "; ".join(skipped) + advice
            )
        return None

    # ------------------------------------------------------------------ trips
    def new_trip_id(self, vehicle_id: str, route_id: str, start_time: float) -> str:
        """A trip id unique within the store, also across processes: route-vehicle-n."""
        with self._write(f"allocate a trip id for vehicle {vehicle_id}") as conn:
            n = self._insert_trip_counter(
                conn,
                {
                    "vehicle_id": vehicle_id,
                    "route_id": route_id,
                    "start_time": _float_to_db(start_time),
                    "created_at": self._clock(),
                },
            )
        return f"{route_id}-{vehicle_id}-{n:06d}"

    def save_trip(self, summary: TripSummary, trip_profile: RouteProfile | None) -> bool:
        """Store the trip summary and (when given) its trip profile in one transaction.

        The trip profile then counts as pending. Returns False, storing nothing, when a trip
        of the same vehicle and departure time is already stored (the same data seen
        again), unless the new trip :func:`~busenergy.records.supersedes` the stored one
        (a trip cut off by the end of its data, now seen whole), which it then replaces.
        Raises :class:`StoreError` when the trip id is already stored and
        :class:`ProfileError` when the profile does not fit the trip.
        """
        profile_values: dict[str, Any] | None = None
        if trip_profile is not None:
            if trip_profile.kind != "trip":
                raise ProfileError(
                    f"trip profile of trip {summary.trip} has kind {trip_profile.kind!r}; "
                    "expected 'trip'"
                )
            if trip_profile.route_id != summary.route_id:
                raise ProfileError(
                    f"trip profile of trip {summary.trip} belongs to route "
                    f"{trip_profile.route_id!r}, the trip to route {summary.route_id!r}"
                )
            profile_values = _blob_values(trip_profile)
            profile_values.update(
                trip=summary.trip,
                vehicle_id=summary.vehicle_id,
                consumed=False,
                created_at=self._clock(),
            )
        trip_values = {f: getattr(summary, f) for f in TRIP_FIELDS}
        for name in _TRIP_FLOAT_FIELDS:
            trip_values[name] = _float_to_db(trip_values[name])
        trip_values["created_at"] = self._clock()
        vehicle_id, start_time = summary.vehicle_id, trip_values["start_time"]
        try:
            with self._write(f"save trip {summary.trip}") as conn:
                stored = self._trip_row(conn, vehicle_id, start_time)
                if stored is not None:
                    if not supersedes(summary, stored.status, stored.flags):
                        return False
                    self._delete_trip(conn, stored.trip)
                self._insert_trip(conn, trip_values)
                if profile_values is not None:
                    self._insert_trip_profile(conn, profile_values)
        except StoreError as exc:
            if isinstance(exc.__cause__, self._integrity_errors):
                if self._trip_exists(summary.trip):
                    raise StoreError(
                        f"trip {summary.trip} is already stored in {self._description}; "
                        "get trip ids from new_trip_id"
                    ) from exc
                with self._read("look up a trip") as conn:
                    if self._trip_row(conn, vehicle_id, start_time) is not None:
                        return False  # another process stored it meanwhile
            raise
        return True

    def _trip_exists(self, trip: str) -> bool:
        with self._read("look up a trip") as conn:
            return self._has_trip(conn, trip)

    def stored_trip_id(self, vehicle_id: str, start_time: float) -> str | None:
        """The id of the stored trip of this vehicle and departure time, or None.

        The Learner gives a trip seen again (a rerun) this id at its start, so that its
        predictions name the trip the store holds (issue 7).
        """
        row = self._stored_trip_row(vehicle_id, start_time)
        return None if row is None else str(row.trip)

    def stored_trip_estimates(
        self, vehicle_id: str, start_time: float
    ) -> tuple[float, float] | None:
        """(mass_kg, aux_gain) the stored trip of this vehicle and departure ended with.

        A rerun's trip the store already holds hands the next trip these, its first run's
        estimates, as the vehicle's recent state (issue 12 point 3), so that a rerun after
        a crash learns what the uninterrupted run learned.
        """
        row = self._stored_trip_row(vehicle_id, start_time)
        if row is None:
            return None
        try:
            return (
                codec.checked_number(row.mass_kg, "mass_kg"),
                codec.checked_number(row.aux_gain, "aux_gain"),
            )
        except codec.BlobError:  # text in the row (a SQLite column takes any type)
            return None  # the rerun's own estimates, as for a trip without a stored row

    def _stored_trip_row(self, vehicle_id: str, start_time: float) -> Any:
        """The stored trip row (trip, status, flags, mass_kg, aux_gain) of a vehicle's
        departure, or None."""
        with self._read("look up a trip") as conn:
            return self._trip_row(conn, vehicle_id, _float_to_db(start_time))

    def list_trips(self, route_id: str | None = None) -> list[TripSummary]:
        """Stored trip summaries, by start time then trip id."""
        with self._read("list trips") as conn:
            rows = self._trip_rows(conn, route_id)
        out = []
        for data in rows:
            for name in _TRIP_FLOAT_FIELDS:
                data[name] = codec.float_from_db(data[name])
            for name in ("bridged_s", "bridged_kwh"):  # NULL before schema version 2
                if data[name] != data[name]:
                    data[name] = 0.0
            data["n_samples"] = int(data["n_samples"])
            out.append(TripSummary(**data))
        return out

    def pending_trip_profiles(self, route_id: str) -> list[tuple[str, RouteProfile]]:
        """Trip profiles of ``route_id`` not yet consumed, oldest first, as (trip, profile).

        Raises :class:`ProfileError` naming the trip when a stored trip profile is corrupt.
        """
        with self._read("load pending trip profiles") as conn:
            rows = self._pending_rows(conn, route_id)
        out = []
        for row in rows:
            label = f"trip profile of trip {row.trip} (route {route_id})"
            out.append((row.trip, _decode_profile(row, route_id, "trip", label)))
        return out

    def load_trip_profile(self, trip: str) -> RouteProfile | None:
        """The trip profile of a stored trip, pending or consumed; None when it has none.

        Raises :class:`ProfileError` naming the trip when it is corrupt.
        """
        with self._read(f"load the trip profile of trip {trip}") as conn:
            row = self._trip_profile_row(conn, trip)
        if row is None:
            return None
        return _decode_profile(row, row.route_id, "trip", f"trip profile of trip {trip}")

    def pending_trip_ids(self, route_id: str) -> list[str]:
        """The trips of :meth:`pending_trip_profiles`, oldest first, without their profiles."""
        with self._read("list pending trip profiles") as conn:
            return [str(trip) for trip in self._pending_trips(conn, route_id)]

    def consume_trip_profiles(self, route_id: str, consumed_trips: list[str]) -> None:
        """Mark trip profiles consumed without storing a profile (their average was unusable).

        Raises :class:`StoreError` (and marks nothing) when one of them is not pending.
        """
        with self._write(f"mark trip profiles of route {route_id} consumed") as conn:
            self._mark_consumed(conn, route_id, consumed_trips)

    # ------------------------------------------------------------------ learned interval
    def load_interval_state(self, route_id: str) -> str | None:
        """The stored interval state of ``route_id`` (JSON text), or None (issue 12 point 6;
        :class:`busenergy.engine.interval.IntervalBook` checks and decodes it)."""
        return self._load_state("interval_states", route_id, "interval")

    def save_interval_state(self, route_id: str, state: str) -> None:
        """Replace the stored interval state of ``route_id``."""
        self._save_state("interval_states", route_id, state, "interval")

    # ------------------------------------------------------------------ bellow calibration
    def load_bellow_state(self, vehicle_id: str) -> str | None:
        """The stored bellow calibration of ``vehicle_id`` (JSON text), or None (issue 12
        point 2; :class:`busenergy.engine.bellows.BellowState` checks and decodes it)."""
        return self._load_state("bellow_states", vehicle_id, "bellow calibration")

    def save_bellow_state(self, vehicle_id: str, state: str) -> None:
        """Replace the stored bellow calibration of ``vehicle_id``."""
        self._save_state("bellow_states", vehicle_id, state, "bellow calibration")

    def _load_state(self, table: str, value: str, what: str) -> str | None:
        """One JSON state row of a per-route / per-vehicle state table, or None."""
        owner = STATE_TABLES[table].removesuffix("_id")
        with self._read(f"load the {what} of {owner} {value}") as conn:
            state = self._state_of(conn, table, value)
        return None if state is None else str(state)

    def _save_state(self, table: str, value: str, state: str, what: str) -> None:
        """Replace one JSON state row of a per-route / per-vehicle state table."""
        owner = STATE_TABLES[table].removesuffix("_id")
        with self._write(f"save the {what} of {owner} {value}") as conn:
            self._replace_state(conn, table, value, state, self._clock())

    # ------------------------------------------------------------------ helpers
    def _profile_values(self, profile: RouteProfile) -> dict[str, Any]:
        values = _blob_values(profile)
        values.update(kind=profile.kind, created_at=self._clock())
        return values

    def _mark_consumed(self, conn: Any, route_id: str, trips: Sequence[str]) -> None:
        """Mark pending trip profiles consumed; :class:`StoreError` unless all are pending."""
        wanted = sorted(set(trips))
        if not wanted:
            return
        found = self._consumed_of(conn, route_id, wanted)
        state = {trip: bool(consumed) for trip, consumed in found}
        problems = [
            f"{trip} (not stored)" if trip not in state else f"{trip} (already consumed)"
            for trip in wanted
            if trip not in state or state[trip]
        ]
        if not problems and self._consume(conn, route_id, wanted) != len(wanted):
            problems = ["some were consumed meanwhile by another process"]
        if problems:
            raise StoreError(
                f"trip profiles of route {route_id} are not pending: {', '.join(problems)}; "
                "nothing was written"
            )


def _check_reference_kind(kind: str) -> None:
    if kind not in REFERENCE_KINDS:
        raise ProfileError(
            f"profile kind {kind!r} is not a reference kind; use one of "
            f"{', '.join(REFERENCE_KINDS)} (trip profiles are saved with save_trip)"
        )


def _float_to_db(value: float) -> float:
    """A plain Python float (NumPy scalars too) for the driver; SQLite turns NaN into NULL."""
    return float(value)


def _blob_values(profile: RouteProfile) -> dict[str, Any]:
    """Columns shared by ``profiles`` and ``trip_profiles``."""
    try:
        provenance = codec.encode_json(dict(profile.provenance))
    except (TypeError, ValueError) as exc:
        raise ProfileError(
            f"provenance of the {profile.kind} profile of route {profile.route_id!r} cannot "
            f"be stored as JSON ({exc}); use strings, numbers, lists and dicts"
        ) from exc
    blob = codec.encode_arrays(profile)
    with np.errstate(invalid="ignore", over="ignore"):  # inf - inf in a broken profile
        grid_step_m = float(profile.grid_step_m)
    return {
        "route_id": profile.route_id,
        "trip_count": int(profile.trip_count),
        "mass_kg": float(profile.mass_kg),
        "measured_kwh": float(profile.measured_kwh),
        "grid_step_m": grid_step_m,
        "n_points": profile.n_points,
        "arrays": blob,
        "checksum": codec.checksum(blob),
        "provenance": provenance,
        "units": codec.encode_json(dict(PROFILE_UNITS)),
    }


def _profile_info(r: Any) -> ProfileInfo:
    """A profile's listing row; :class:`ProfileError` naming it when a number is not one."""
    try:
        return ProfileInfo(
            id=int(r.id),
            route_id=r.route_id,
            kind=r.kind,
            created_at=_as_utc(r.created_at),
            trip_count=codec.checked_number(r.trip_count, "trip_count", int),
            mass_kg=codec.checked_number(r.mass_kg, "mass_kg"),
            measured_kwh=codec.checked_number(r.measured_kwh, "measured_kwh"),
            grid_step_m=codec.checked_number(r.grid_step_m, "grid_step_m"),
            n_points=codec.checked_number(r.n_points, "n_points", int),
            checksum=r.checksum,
        )
    except codec.BlobError as exc:
        raise ProfileError(
            f"{r.kind} profile {r.id} of route {r.route_id} is corrupt ({exc}); {_REBUILD}"
        ) from None


def _profile_from_row(row: Any, kind: str) -> RouteProfile:
    label = f"{kind} profile {row.id} of route {row.route_id}"
    return _decode_profile(row, row.route_id, kind, label)


def _decode_profile(row: Any, route_id: str, kind: str, label: str) -> RouteProfile:
    """A profile from its row; :class:`ProfileError` ("... is corrupt (why); ...") if broken."""

    def corrupt(why: str) -> ProfileError:
        if kind == "trip":  # a trip's profile cannot be built again: the caller says what to do
            return ProfileError(f"{label} is corrupt ({why})")
        return ProfileError(f"{label} is corrupt ({why}); {_REBUILD}")

    blob = bytes(row.arrays)
    if codec.checksum(blob) != row.checksum:
        raise corrupt("checksum mismatch")
    try:
        arrays = codec.decode_arrays(blob, codec.checked_number(row.n_points, "n_points", int))
        provenance = codec.decode_json(row.provenance)
        units = codec.decode_json(row.units)
        trip_count = codec.checked_number(row.trip_count, "trip_count", int)
        mass_kg = codec.checked_number(row.mass_kg, "mass_kg")
        measured_kwh = codec.checked_number(row.measured_kwh, "measured_kwh")
    except codec.BlobError as exc:
        raise corrupt(str(exc)) from exc
    differ = sorted(name for name, unit in units.items() if PROFILE_UNITS.get(name, unit) != unit)
    if differ:
        raise ProfileError(
            f"{label} was stored in other units ({', '.join(differ)}) than this busenergy "
            f"uses; {_REBUILD}"
        )
    return RouteProfile(
        route_id=route_id,
        kind=kind,
        trip_count=trip_count,
        mass_kg=mass_kg,
        measured_kwh=measured_kwh,
        provenance=provenance,
        **arrays,
    )


