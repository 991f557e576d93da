"""The store's tables (SQLAlchemy Core), one schema for SQLite and PostgreSQL.

These are the tables at the newest schema version (:data:`SCHEMA_VERSION`); the DDL that
creates and upgrades them lives in :mod:`busenergy.store.migrations`, and a test checks
that migrating an empty database gives exactly these tables.

Tables
------
``schema_version``
    One row per applied migration: ``version``, ``applied_at``.
``profiles``
    Reference profiles (kind ``base``, ``updated`` or ``prior``). The newest profile of a
    kind is the one with the highest ``id``. ``arrays`` is a blob of shape (4, n_points)
    (:mod:`busenergy.store.codec`), ``checksum`` its SHA-256; ``provenance`` and ``units``
    are JSON text.
``trips``
    One row per :class:`~busenergy.records.TripSummary`; NaN floats are NULL on
    SQLite (read back as NaN). ``bridged_s``/``bridged_kwh`` (version 2) are NULL for
    trips stored before version 2 (read back as 0: nothing was accounted then). A trip is
    identified by its vehicle and departure time: ``(vehicle_id, start_time)`` is unique
    (version 3), so data replayed twice stores and learns from no trip twice.
``trip_profiles``
    Single-trip profiles waiting to be averaged into an updated profile (``consumed``
    false) or already used; oldest first by ``id``; ``trip`` is unique.
``trip_counter``
    One row per :meth:`Store.new_trip_id` call; its autoincrement ``id`` makes trip ids
    unique across processes.
``interval_states``
    (version 4, issue 12 point 6) One row per route: its learned 90 % interval, the window
    of its last trips' forecast errors by progress and the adaptive coverage levels, as
    JSON text with a SHA-256 of its body
    (:meth:`busenergy.engine.interval.RouteInterval.to_json`); replaced as trips end.
``bellow_states``
    (version 5, issue 12 point 2) One row per vehicle: its bellow calibration (the
    history of (departure pressure, final mass estimate) pairs, the axles, whether it is
    learned again after a drift) as JSON text
    (:meth:`busenergy.engine.bellows.BellowState.to_json`); replaced as trips end.
"""

from __future__ import annotations

import sqlalchemy as sa

# The schema version these tables correspond to (the number of migrations) and the kinds
# of reference profile the ``profiles`` table holds live in core, which imports no driver.
from busenergy.store.core import REFERENCE_KINDS as REFERENCE_KINDS
from busenergy.store.core import SCHEMA_VERSION as SCHEMA_VERSION

metadata = sa.MetaData()


def _profile_columns() -> list[sa.Column[object]]:
    """The columns a stored profile has in ``profiles`` and ``trip_profiles`` alike."""
    return [
        sa.Column("trip_count", sa.Integer, nullable=False),
        sa.Column("mass_kg", sa.Double, nullable=True),
        sa.Column("measured_kwh", sa.Double, nullable=True),
        sa.Column("grid_step_m", sa.Double, nullable=True),
        sa.Column("n_points", sa.Integer, nullable=False),
        sa.Column("arrays", sa.LargeBinary, nullable=False),
        sa.Column("checksum", sa.String(64), nullable=False),
        sa.Column("provenance", sa.Text, nullable=False),
        sa.Column("units", sa.Text, nullable=False),
    ]


schema_version = sa.Table(
    "schema_version",
    metadata,
    sa.Column("version", sa.Integer, primary_key=True, autoincrement=False),
    sa.Column("applied_at", sa.DateTime(timezone=True), nullable=False),
)

profiles = sa.Table(
    "profiles",
    metadata,
    sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("route_id", sa.String(200), nullable=False),
    sa.Column("kind", sa.String(16), nullable=False),
    sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
    *_profile_columns(),
    sa.CheckConstraint("kind IN ('base', 'updated', 'prior')", name="ck_profiles_kind"),
    sa.Index("ix_profiles_route_kind_id", "route_id", "kind", "id"),
    sqlite_autoincrement=True,
)

trips = sa.Table(
    "trips",
    metadata,
    sa.Column("trip", sa.String(200), primary_key=True),
    sa.Column("vehicle_id", sa.String(200), nullable=False),
    sa.Column("route_id", sa.String(200), nullable=False),
    sa.Column("start_time", sa.Double, nullable=True),
    sa.Column("end_time", sa.Double, nullable=True),
    sa.Column("distance_m", sa.Double, nullable=True),
    sa.Column("measured_kwh", sa.Double, nullable=True),
    sa.Column("normative_kwh", sa.Double, nullable=True),
    sa.Column("final_projected_kwh", sa.Double, nullable=True),
    sa.Column("profile", sa.String(16), nullable=False),
    sa.Column("status", sa.String(16), nullable=False),
    sa.Column("drive_kwh", sa.Double, nullable=True),
    sa.Column("aux_kwh", sa.Double, nullable=True),
    sa.Column("mass_kg", sa.Double, nullable=True),
    sa.Column("aux_gain", sa.Double, nullable=True),
    sa.Column("flags", sa.Text, nullable=False),
    sa.Column("n_samples", sa.BigInteger, nullable=False),
    sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
    # version 2
    sa.Column("bridged_s", sa.Double, nullable=True),
    sa.Column("bridged_kwh", sa.Double, nullable=True),
    sa.Index("ix_trips_route_start", "route_id", "start_time"),
    sa.Index("uq_trips_vehicle_start", "vehicle_id", "start_time", unique=True),
)

trip_profiles = sa.Table(
    "trip_profiles",
    metadata,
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
    *_profile_columns(),
    sa.Index("ix_trip_profiles_route_consumed_id", "route_id", "consumed", "id"),
    sqlite_autoincrement=True,
)

trip_counter = sa.Table(
    "trip_counter",
    metadata,
    sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("vehicle_id", sa.String(200), nullable=False),
    sa.Column("route_id", sa.String(200), nullable=False),
    sa.Column("start_time", sa.Double, nullable=True),
    sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
    sqlite_autoincrement=True,
)

interval_states = sa.Table(
    "interval_states",
    metadata,
    sa.Column("route_id", sa.String(200), primary_key=True),
    sa.Column("state", sa.Text, nullable=False),
    sa.Column("updated_at", sa.DateTime(timezone=True), nullable=False),
)

bellow_states = sa.Table(
    "bellow_states",
    metadata,
    sa.Column("vehicle_id", sa.String(200), primary_key=True),
    sa.Column("state", sa.Text, nullable=False),
    sa.Column("updated_at", sa.DateTime(timezone=True), nullable=False),
)

#: Tables the store owns, besides ``schema_version``.
DATA_TABLES: tuple[str, ...] = (
    "profiles",
    "trips",
    "trip_profiles",
    "trip_counter",
    "interval_states",
    "bellow_states",
)
