"""Persistence of reference profiles, trip profiles and trip summaries.

One schema for SQLite (a file, the default, or ``:memory:``) and PostgreSQL (psycopg 3).
:func:`open_store` creates or migrates the store and returns a
:class:`~busenergy.store.core.StoreCore`, which implements
:class:`busenergy.records.ProfileStore`: a :class:`~busenergy.store.lite.LiteStore`
(``sqlite3``) for a SQLite file's path, a :class:`Store` (SQLAlchemy Core) otherwise.

Modules: ``opening`` (from ``--store`` to a store), ``core`` (what a store does, without a
driver), ``lite`` and ``sqlstore`` (the two drivers), ``connect`` (from ``--store`` to an
engine), ``schema`` (the tables), ``migrations`` (numbered DDL), ``codec`` (checksummed
array blobs). Importing this package imports no SQL driver: ``Store`` (SQLAlchemy) is
loaded when it is first named.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from busenergy.store.core import SCHEMA_VERSION, ActiveProfile, ProfileInfo, StoreCore
from busenergy.store.opening import open_store

if TYPE_CHECKING:
    from busenergy.store.lite import LiteStore
    from busenergy.store.sqlstore import Store

__all__ = [
    "SCHEMA_VERSION",
    "ActiveProfile",
    "LiteStore",
    "ProfileInfo",
    "Store",
    "StoreCore",
    "open_store",
]


def __getattr__(name: str) -> Any:
    """``Store`` and ``LiteStore`` on first use (``Store`` imports SQLAlchemy)."""
    if name == "Store":
        from busenergy.store.sqlstore import Store

        return Store
    if name == "LiteStore":
        from busenergy.store.lite import LiteStore

        return LiteStore
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
