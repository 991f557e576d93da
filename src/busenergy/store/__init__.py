"""Persistence of reference profiles, trip profiles and trip summaries.

One schema for SQLite (a file, the default, or ``:memory:``) and PostgreSQL (psycopg 3),
through SQLAlchemy Core. :func:`open_store` creates or migrates the store and returns a
:class:`Store`, which implements :class:`busenergy.records.ProfileStore`.

Modules: ``connect`` (from ``--store`` to an engine), ``schema`` (the tables),
``migrations`` (numbered DDL), ``codec`` (checksummed array blobs), ``sqlstore`` (the store).
"""

from busenergy.store.schema import SCHEMA_VERSION
from busenergy.store.sqlstore import ActiveProfile, ProfileInfo, Store, open_store

__all__ = ["SCHEMA_VERSION", "ActiveProfile", "ProfileInfo", "Store", "open_store"]
