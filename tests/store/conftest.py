"""Fixtures of the store tests: every store test runs on SQLite and on PostgreSQL.

PostgreSQL: ``BUSENERGY_TEST_PG_URL`` or ``postgresql://postgres@127.0.0.1:5432/test``.
Each test gets its own fresh PostgreSQL schema (``busenergy_test_<unix time>_<random>``,
reached through ``search_path``), dropped after the test; schemas left by a crashed run
more than :data:`STALE_SCHEMA_S` ago are dropped at session start. When the server cannot
be reached the PostgreSQL tests are skipped, or fail when the ``CI`` variable is set.
"""

from __future__ import annotations

import os
import secrets
import time
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import psycopg
import pytest
from psycopg import sql
from sqlalchemy.engine import make_url

from busenergy.profiles.profile import RouteProfile
from busenergy.records import TripSummary
from busenergy.store import StoreCore, open_store

PG_DEFAULT_URL = "postgresql://postgres@127.0.0.1:5432/test"
SCHEMA_PREFIX = "busenergy_test_"
STALE_SCHEMA_S = 6 * 3600


def _libpq_url(url: str) -> str:
    """The URL without a SQLAlchemy driver suffix, for psycopg.connect."""
    return make_url(url).set(drivername="postgresql").render_as_string(hide_password=False)


@pytest.fixture(scope="session")
def pg_base_url() -> str:
    """URL of the test PostgreSQL database; skips (or fails under CI) when unreachable."""
    url = os.environ.get("BUSENERGY_TEST_PG_URL", PG_DEFAULT_URL)
    try:
        with psycopg.connect(_libpq_url(url), connect_timeout=5, autocommit=True) as conn:
            _drop_stale_schemas(conn)
    except psycopg.Error as exc:
        message = f"PostgreSQL not reachable at {url}: {exc}"
        if os.environ.get("CI"):
            pytest.fail(message + " (CI is set, so PostgreSQL tests must run)")
        pytest.skip(message)
    return url


def _drop_stale_schemas(conn: psycopg.Connection[Any]) -> None:
    rows = conn.execute(
        "SELECT nspname FROM pg_namespace WHERE nspname LIKE %s", (SCHEMA_PREFIX + "%",)
    ).fetchall()
    now = time.time()
    for (name,) in rows:
        stamp = name[len(SCHEMA_PREFIX) :].split("_")[0]
        if stamp.isdigit() and now - int(stamp) > STALE_SCHEMA_S:
            conn.execute(sql.SQL("DROP SCHEMA IF EXISTS {} CASCADE").format(sql.Identifier(name)))


@pytest.fixture
def pg_url(pg_base_url: str) -> Iterator[str]:
    """URL of a fresh, empty PostgreSQL schema for this test (dropped afterwards)."""
    name = f"{SCHEMA_PREFIX}{int(time.time())}_{secrets.token_hex(4)}"
    libpq = _libpq_url(pg_base_url)
    with psycopg.connect(libpq, autocommit=True) as conn:
        conn.execute(sql.SQL("CREATE SCHEMA {}").format(sql.Identifier(name)))
    url = make_url(pg_base_url).update_query_dict({"options": f"-csearch_path={name}"})
    try:
        yield url.render_as_string(hide_password=False)
    finally:
        with psycopg.connect(libpq, autocommit=True) as conn:
            conn.execute("SET lock_timeout = '10s'")
            conn.execute(sql.SQL("DROP SCHEMA IF EXISTS {} CASCADE").format(sql.Identifier(name)))


@pytest.fixture(
    params=["sqlite", "sqlite-url", pytest.param("postgresql", marks=pytest.mark.postgres)]
)
def store_url(request: pytest.FixtureRequest, tmp_path: Path) -> str:
    """A store location that does not exist yet: a SQLite file by its path (``LiteStore``,
    on sqlite3), the same by a ``sqlite:///`` URL (``Store``, on SQLAlchemy), or an empty
    PostgreSQL schema."""
    if request.param == "postgresql":
        return str(request.getfixturevalue("pg_url"))
    if request.param == "sqlite-url":
        return f"sqlite:///{tmp_path / 'store.db'}"
    return str(tmp_path / "store.db")


@pytest.fixture
def store(store_url: str) -> Iterator[StoreCore]:
    """An open, empty store on each backend."""
    with open_store(store_url) as opened:
        yield opened


def _make_profile(
    route_id: str = "401-A",
    kind: str = "base",
    n_points: int = 51,
    seed: int = 0,
    **overrides: Any,
) -> RouteProfile:
    """A healthy profile on a 10 m grid with seeded random RCI and aux power."""
    rng = np.random.default_rng(seed)
    distance_m = np.arange(n_points) * 10.0
    rci_m_s2 = np.concatenate(([0.0], rng.uniform(0.05, 0.4, n_points - 1)))
    time_s = np.concatenate(([0.0], np.cumsum(rng.uniform(0.5, 3.0, n_points - 1))))
    aux_power_w = rng.uniform(3000.0, 9000.0, n_points)
    values: dict[str, Any] = {
        "route_id": route_id,
        "kind": kind,
        "distance_m": distance_m,
        "rci_m_s2": rci_m_s2,
        "time_s": time_s,
        "aux_power_w": aux_power_w,
        "trip_count": 1 if kind == "trip" else 5,
        "mass_kg": 14500.0,
        "measured_kwh": 12.5,
        "provenance": {"files": ["day1.csv"], "trips": ["t1", "t2"], "seed": seed},
    }
    values.update(overrides)
    return RouteProfile(**values)


def _make_summary(
    trip: str,
    route_id: str = "401-A",
    vehicle_id: str = "7",
    start_time: float | None = None,
    **overrides: Any,
) -> TripSummary:
    """A complete trip summary with plausible values.

    A trip is its vehicle and departure time (unique in the store): by default each trip
    id gets its own departure time.
    """
    if start_time is None:
        start_time = 1.7e9 + float(zlib.crc32(trip.encode()) % 1_000_000)
    values: dict[str, Any] = {
        "vehicle_id": vehicle_id,
        "route_id": route_id,
        "trip": trip,
        "start_time": start_time,
        "end_time": start_time + 1800.0,
        "distance_m": 9500.0,
        "measured_kwh": 13.1,
        "normative_kwh": 12.4,
        "final_projected_kwh": 13.0,
        "profile": "base",
        "status": "complete",
        "drive_kwh": 10.2,
        "aux_kwh": 2.9,
        "mass_kg": 15100.0,
        "aux_gain": 1.05,
        "flags": "gap_bridged",
        "n_samples": 1800,
    }
    values.update(overrides)
    return TripSummary(**values)


def _assert_profiles_identical(actual: RouteProfile | None, expected: RouteProfile) -> None:
    """Bit-equal arrays, equal scalars (NaN == NaN) and equal provenance."""
    assert actual is not None
    for name in ("distance_m", "rci_m_s2", "time_s", "aux_power_w"):
        a, e = getattr(actual, name), getattr(expected, name)
        assert a.dtype == np.float64 and a.shape == e.shape, name
        assert a.tobytes() == e.tobytes(), f"{name} differs bitwise"
    assert (actual.route_id, actual.kind, actual.trip_count) == (
        expected.route_id,
        expected.kind,
        expected.trip_count,
    )
    for name in ("mass_kg", "measured_kwh"):
        a, e = getattr(actual, name), getattr(expected, name)
        assert a == e or (np.isnan(a) and np.isnan(e)), name
    assert actual.provenance == expected.provenance


@pytest.fixture
def make_profile() -> Any:
    """The :func:`_make_profile` factory."""
    return _make_profile


@pytest.fixture
def make_summary() -> Any:
    """The :func:`_make_summary` factory."""
    return _make_summary


@pytest.fixture
def assert_identical() -> Any:
    """The :func:`_assert_profiles_identical` check."""
    return _assert_profiles_identical
