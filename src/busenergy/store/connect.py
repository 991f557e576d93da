"""From ``--store`` (a SQLite path, ``:memory:``, a ``sqlite://`` or ``postgresql://`` URL)
to a SQLAlchemy engine configured for the store.

SQLite: every write transaction starts with ``BEGIN IMMEDIATE`` (the write lock is taken
up front, so two processes wait for each other for up to :data:`SQLITE_TIMEOUT_S` instead
of failing with "database is locked" on a lock upgrade), reads marked with
:data:`READ_ONLY_OPTION` start with a plain ``BEGIN``, foreign keys are on, and
``:memory:`` shares one connection between threads. PostgreSQL goes through psycopg 3.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from busenergy.errors import StoreError

if TYPE_CHECKING:
    import sqlalchemy as sa

# SQLAlchemy is imported by the functions that need it: a SQLite file given by its path
# is checked here (sqlite_path) and opened without it (busenergy.store.lite).

#: How long a SQLite write waits for another process's write to finish [s].
SQLITE_TIMEOUT_S = 30.0

#: Execution option marking a read-only connection (SQLite: plain deferred BEGIN).
READ_ONLY_OPTION = "busenergy_read_only"

#: How long opening a PostgreSQL connection may take [s].
PG_CONNECT_TIMEOUT_S = 10


@dataclass(frozen=True)
class StoreTarget:
    """Where a store lives.

    Attributes
    ----------
    url : sqlalchemy.URL
        URL with the driver SQLAlchemy needs (``sqlite``, ``postgresql+psycopg``).
    description : str
        How error messages name it: the file path, ``:memory:`` or the URL without password.
    backend : str
        ``sqlite`` or ``postgresql``.
    """

    url: sa.URL
    description: str
    backend: str

    @property
    def in_memory(self) -> bool:
        """True for a SQLite database in memory."""
        return self.backend == "sqlite" and self.url.database in (None, "", ":memory:")


def resolve(url_or_path: str) -> StoreTarget:
    """Parse ``--store``; raises :class:`StoreError` on an unsupported URL or missing folder."""
    from sqlalchemy.engine import make_url
    from sqlalchemy.exc import ArgumentError

    text = url_or_path.strip()
    if not text:
        raise StoreError("empty store; give a SQLite file path or a postgresql:// URL")
    if text == ":memory:":
        return StoreTarget(make_url("sqlite://"), ":memory:", "sqlite")
    if "://" not in text:
        return _sqlite_file(Path(text).expanduser())
    try:
        url = make_url(text)
    except ArgumentError as exc:
        raise StoreError(
            f"cannot parse store URL {text!r} ({exc}); give a SQLite file path or "
            "a URL like postgresql://user@host/db"
        ) from exc
    name, _, driver = url.drivername.partition("+")
    if name == "sqlite" and driver in ("", "pysqlite"):
        if url.database in (None, "", ":memory:"):
            return StoreTarget(make_url("sqlite://"), ":memory:", "sqlite")
        return _sqlite_file(Path(url.database).expanduser())
    if name in ("postgresql", "postgres") and driver in ("", "psycopg"):
        description = url.set(drivername="postgresql").render_as_string(hide_password=True)
        url = url.set(drivername="postgresql+psycopg")
        if "connect_timeout" not in url.query:
            url = url.update_query_dict({"connect_timeout": str(PG_CONNECT_TIMEOUT_S)})
        return StoreTarget(url, description, "postgresql")
    raise StoreError(
        f"unsupported store URL scheme {url.drivername!r} in "
        f"{url.render_as_string(hide_password=True)!r}; give a SQLite file path, "
        "sqlite:///PATH or postgresql://user@host/db"
    )


def is_sqlite_path(url_or_path: str) -> bool:
    """True when ``--store`` is a SQLite file's path (not ``:memory:``, not a URL)."""
    text = url_or_path.strip()
    return bool(text) and text != ":memory:" and "://" not in text


def sqlite_path(path: Path, *, create: bool = True) -> Path:
    """A SQLite store's file, checked; :class:`StoreError` saying what to do if it cannot be.

    ``create=False`` (commands that only read) refuses a file that does not exist: a typo
    must not leave an empty store behind.
    """
    if path.is_dir():
        raise StoreError(f"store {str(path)!r} is a directory; give a file name inside it")
    parent = path.parent
    if not parent.is_dir():
        raise StoreError(
            f"cannot create store {str(path)!r}: directory {str(parent)!r} does not exist; "
            "create it first or give another path"
        )
    if not create and not path.exists():
        raise StoreError(
            f"store {str(path)!r} does not exist; check the path, or create "
            "the store with 'busenergy profile build' or 'busenergy replay'"
        )
    return path


def _sqlite_file(path: Path) -> StoreTarget:
    import sqlalchemy as sa

    sqlite_path(path)
    url = sa.URL.create("sqlite", database=str(path))
    return StoreTarget(url, str(path), "sqlite")


def create_engine(target: StoreTarget) -> sa.Engine:
    """A SQLAlchemy engine for ``target`` (no connection is made yet)."""
    import sqlalchemy as sa
    from sqlalchemy.pool import StaticPool

    if target.backend == "postgresql":
        return sa.create_engine(target.url, pool_pre_ping=True)
    if target.in_memory:
        engine = sa.create_engine(
            target.url, poolclass=StaticPool, connect_args={"check_same_thread": False}
        )
    else:
        engine = sa.create_engine(target.url, connect_args={"timeout": SQLITE_TIMEOUT_S})
    _sqlite_transactions(engine)
    return engine


def _sqlite_transactions(engine: sa.Engine) -> None:
    """Let SQLAlchemy, not the sqlite3 module, start transactions, with BEGIN IMMEDIATE."""
    import sqlalchemy as sa

    @sa.event.listens_for(engine, "connect")
    def _on_connect(dbapi_connection: Any, connection_record: Any) -> None:
        dbapi_connection.isolation_level = None  # the driver emits no BEGIN of its own
        cursor = dbapi_connection.cursor()
        try:
            cursor.execute("PRAGMA foreign_keys = ON")
        finally:
            cursor.close()

    @sa.event.listens_for(engine, "begin")
    def _on_begin(conn: sa.Connection) -> None:
        read_only = conn.get_execution_options().get(READ_ONLY_OPTION, False)
        conn.exec_driver_sql("BEGIN" if read_only else "BEGIN IMMEDIATE")
