"""Numbered schema migrations, applied in order inside one transaction.

``MIGRATIONS[k]`` takes a store from schema version ``k`` to ``k + 1`` (version 0 is an
empty database). Each migration's DDL is frozen here, written out in full, and never edited
once released: a later change to :mod:`busenergy.store.schema` gets a new migration that
upgrades the tables (``ALTER TABLE``, a table copy), so that old stores and new stores end
with the same tables. A test migrates an empty database and compares it with the schema.

:func:`migrate` applies the missing migrations and records each in ``schema_version``; a
store whose version is newer than the code raises :class:`~busenergy.errors.StoreError`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from datetime import UTC, datetime

import sqlalchemy as sa

from busenergy.errors import StoreError
from busenergy.store import schema

Migration = Callable[[sa.Connection], None]

#: Key of the PostgreSQL advisory lock that serialises concurrent migrations.
_PG_MIGRATION_LOCK = 0x62757365_6E657267  # "busenerg"


def _v1_initial(conn: sa.Connection) -> None:
    """Version 1: profiles, trips, trip profiles and the trip counter (frozen DDL)."""
    md = sa.MetaData()
    sa.Table(
        "profiles",
        md,
        sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
        sa.Column("route_id", sa.String(200), nullable=False),
        sa.Column("kind", sa.String(16), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("trip_count", sa.Integer, nullable=False),
        sa.Column("mass_kg", sa.Double, nullable=True),
        sa.Column("measured_kwh", sa.Double, nullable=True),
        sa.Column("grid_step_m", sa.Double, nullable=True),
        sa.Column("n_points", sa.Integer, nullable=False),
        sa.Column("arrays", sa.LargeBinary, nullable=False),
        sa.Column("checksum", sa.String(64), nullable=False),
        sa.Column("provenance", sa.Text, nullable=False),
        sa.Column("units", sa.Text, nullable=False),
        sa.CheckConstraint("kind IN ('base', 'updated', 'prior')", name="ck_profiles_kind"),
        sa.Index("ix_profiles_route_kind_id", "route_id", "kind", "id"),
        sqlite_autoincrement=True,
    )
    sa.Table(
        "trips",
        md,
        sa.Column("trip", sa.String(200), primary_key=True),
        sa.Column("vehicle_id", sa.String(200), nullable=False),
        sa.Column("route_id", sa.String(200), nullable=False),
        *(
            sa.Column(name, sa.Double, nullable=True)
            for name in (
                "start_time",
                "end_time",
                "distance_m",
                "measured_kwh",
                "normative_kwh",
                "final_projected_kwh",
            )
        ),
        sa.Column("profile", sa.String(16), nullable=False),
        sa.Column("status", sa.String(16), nullable=False),
        *(
            sa.Column(name, sa.Double, nullable=True)
            for name in ("drive_kwh", "aux_kwh", "mass_kg", "aux_gain")
        ),
        sa.Column("flags", sa.Text, nullable=False),
        sa.Column("n_samples", sa.BigInteger, nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Index("ix_trips_route_start", "route_id", "start_time"),
    )
    sa.Table(
        "trip_profiles",
        md,
        sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
        sa.Column(
            "trip",
            sa.String(200),
            sa.ForeignKey("trips.trip", name="fk_trip_profiles_trip", ondelete="CASCADE"),
            nullable=False,
            unique=True,
        ),
        sa.Column("route_id", sa.String(200), nullable=False),
        sa.Column("vehicle_id", sa.String(200), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("consumed", sa.Boolean, nullable=False),
        sa.Column("trip_count", sa.Integer, nullable=False),
        sa.Column("mass_kg", sa.Double, nullable=True),
        sa.Column("measured_kwh", sa.Double, nullable=True),
        sa.Column("grid_step_m", sa.Double, nullable=True),
        sa.Column("n_points", sa.Integer, nullable=False),
        sa.Column("arrays", sa.LargeBinary, nullable=False),
        sa.Column("checksum", sa.String(64), nullable=False),
        sa.Column("provenance", sa.Text, nullable=False),
        sa.Column("units", sa.Text, nullable=False),
        sa.Index("ix_trip_profiles_route_consumed_id", "route_id", "consumed", "id"),
        sqlite_autoincrement=True,
    )
    sa.Table(
        "trip_counter",
        md,
        sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
        sa.Column("vehicle_id", sa.String(200), nullable=False),
        sa.Column("route_id", sa.String(200), nullable=False),
        sa.Column("start_time", sa.Double, nullable=True),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sqlite_autoincrement=True,
    )
    md.create_all(conn)


def _v2_trip_accounting(conn: sa.Connection) -> None:
    """Version 2: per trip, the time and energy bridged over gaps (frozen DDL)."""
    for name in ("bridged_s", "bridged_kwh"):
        conn.exec_driver_sql(f"ALTER TABLE trips ADD COLUMN {name} DOUBLE PRECISION")


def _v3_trip_identity(conn: sa.Connection) -> None:
    """Version 3: a trip is its vehicle and departure time (frozen DDL).

    Stores written before it may hold the same trip twice (the same data replayed twice,
    issue 7 (8)); of each such group the first stored row (lowest ``created_at``, then trip
    id) is kept and the later copies are deleted with their trip profiles, then the unique
    index ``uq_trips_vehicle_start`` on ``(vehicle_id, start_time)`` is created.
    """
    later_copies = (
        "SELECT t.trip FROM trips t WHERE EXISTS (SELECT 1 FROM trips o "
        "WHERE o.vehicle_id = t.vehicle_id AND o.start_time = t.start_time "
        "AND (o.created_at < t.created_at OR (o.created_at = t.created_at AND o.trip < t.trip)))"
    )
    # trip profiles first, while the subquery still sees every copy
    conn.exec_driver_sql(f"DELETE FROM trip_profiles WHERE trip IN ({later_copies})")
    conn.exec_driver_sql(f"DELETE FROM trips WHERE trip IN ({later_copies})")
    conn.exec_driver_sql(
        "CREATE UNIQUE INDEX uq_trips_vehicle_start ON trips (vehicle_id, start_time)"
    )


def _v4_interval_states(conn: sa.Connection) -> None:
    """Version 4: per route, the learned interval's state (issue 12 point 6; frozen DDL)."""
    md = sa.MetaData()
    sa.Table(
        "interval_states",
        md,
        sa.Column("route_id", sa.String(200), primary_key=True),
        sa.Column("state", sa.Text, nullable=False),
        sa.Column("updated_at", sa.DateTime(timezone=True), nullable=False),
    )
    md.create_all(conn)


def _v5_bellow_states(conn: sa.Connection) -> None:
    """Version 5: per vehicle, the bellow calibration (issue 12 point 2; frozen DDL)."""
    md = sa.MetaData()
    sa.Table(
        "bellow_states",
        md,
        sa.Column("vehicle_id", sa.String(200), primary_key=True),
        sa.Column("state", sa.Text, nullable=False),
        sa.Column("updated_at", sa.DateTime(timezone=True), nullable=False),
    )
    md.create_all(conn)


#: Every migration, in order; ``len(MIGRATIONS)`` is the code's schema version.
MIGRATIONS: tuple[Migration, ...] = (
    _v1_initial,
    _v2_trip_accounting,
    _v3_trip_identity,
    _v4_interval_states,
    _v5_bellow_states,
)

if len(MIGRATIONS) != schema.SCHEMA_VERSION:  # pragma: no cover - guards a code edit
    raise RuntimeError("schema.SCHEMA_VERSION must equal len(migrations.MIGRATIONS)")


def current_version(conn: sa.Connection) -> int:
    """Schema version of the database behind ``conn`` (0 when it has no ``schema_version``)."""
    if not sa.inspect(conn).has_table("schema_version"):
        return 0
    version = conn.execute(sa.select(sa.func.max(schema.schema_version.c.version))).scalar()
    return int(version) if version is not None else 0


def migrate(
    engine: sa.Engine,
    migrations: Sequence[Migration] = MIGRATIONS,
    *,
    description: str = "the store",
    target: int | None = None,
) -> tuple[int, int]:
    """Bring the database up to ``target`` (default: the newest) in one transaction.

    Parameters
    ----------
    engine : sqlalchemy.Engine
        The store's engine.
    migrations : sequence of callables
        ``migrations[k]`` upgrades version ``k`` to ``k + 1``.
    description : str
        How to name the store in error messages (a path or a URL without password).
    target : int, optional
        Version to stop at (tests build old stores with it).

    Returns
    -------
    (int, int)
        The version found and the version reached.

    Raises
    ------
    StoreError
        When the store is newer than the code, or holds busenergy's tables without a
        ``schema_version`` (not made by busenergy).
    """
    newest = len(migrations) if target is None else target
    with engine.begin() as conn:
        if conn.dialect.name == "postgresql":
            conn.execute(sa.select(sa.func.pg_advisory_xact_lock(_PG_MIGRATION_LOCK)))
        found = current_version(conn)
        if found > len(migrations):
            raise StoreError(
                f"{description} has schema version {found}, newer than this busenergy "
                f"supports ({len(migrations)}); upgrade busenergy to use it"
            )
        if found == 0:
            tables = set(sa.inspect(conn).get_table_names())
            clash = sorted(tables & set(schema.DATA_TABLES))
            if clash:
                raise StoreError(
                    f"{description} already holds tables {', '.join(clash)} but no "
                    "schema_version, so it was not made by busenergy; use a new file or "
                    "an empty database"
                )
            others = sorted(t for t in tables if not t.startswith("sqlite_"))
            if others and conn.dialect.name == "sqlite":
                # a SQLite file is one program's database (a PostgreSQL database may be
                # shared): busenergy's tables were once added to another program's file
                shown = ", ".join(others[:5]) + (", ..." if len(others) > 5 else "")
                raise StoreError(
                    f"{description} is another program's SQLite database (tables {shown}) "
                    "without a busenergy schema_version; busenergy does not write into it: "
                    "give a new file name"
                )
            schema.schema_version.create(conn, checkfirst=True)
        for version in range(found + 1, newest + 1):
            migrations[version - 1](conn)
            conn.execute(
                sa.insert(schema.schema_version).values(
                    version=version, applied_at=datetime.now(UTC)
                )
            )
    return found, max(found, newest)
