"""Fixtures of the planning tests: the service tests' routes, days and profiled stores."""

from __future__ import annotations

from tests.service.conftest import (  # noqa: F401  (fixtures)
    history_day,
    live_day,
    memory_store,
    profiled_sqlite,
    routes,
    routes_file,
    sqlite_store,
)
