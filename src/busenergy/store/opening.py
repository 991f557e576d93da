"""From ``--store`` to an open store: :func:`open_store`.

A SQLite file given by its path opens on ``sqlite3``
(:class:`~busenergy.store.lite.LiteStore`), without importing SQLAlchemy when the file is
at the current schema; ``:memory:``, ``sqlite://`` and ``postgresql://`` URLs open on
SQLAlchemy (:class:`~busenergy.store.sqlstore.Store`). Both hold the same tables and give
the same rows and errors, so a file written by one is read by the other.
"""

from __future__ import annotations

from pathlib import Path

from busenergy.store import connect
from busenergy.store.core import Clock, StoreCore


def open_store(
    url_or_path: str, *, clock: Clock | None = None, create: bool = True
) -> StoreCore:
    """Open (and create or migrate) the store at ``url_or_path``.

    Parameters
    ----------
    url_or_path : str
        A SQLite file path (created when missing; its folder must exist), ``:memory:``,
        ``sqlite:///PATH`` or ``postgresql://user@host/db`` (driven by psycopg 3).
    clock : callable, optional
        Returns the current time as an aware datetime (default: UTC now).
    create : bool
        False for commands that only read: a SQLite file that does not exist is refused
        (a typo must not leave an empty store behind) instead of created.

    Raises
    ------
    StoreError
        When the store cannot be reached, is not a busenergy store, is newer than the
        code, or (``create=False``) does not exist; the message says what to do.
    """
    if connect.is_sqlite_path(url_or_path):
        from busenergy.store.lite import open_lite_store

        path = Path(url_or_path.strip()).expanduser()
        return open_lite_store(path, clock=clock, create=create)
    from busenergy.store.sqlstore import open_sqlalchemy_store

    return open_sqlalchemy_store(url_or_path, clock=clock, create=create)
