"""Fixtures of the uplink tests: the service tests' routes, days and stores."""

from tests.service.conftest import (  # noqa: F401  (fixtures, found by name)
    broker_prefix,
    history_day,
    live_day,
    profiled_sqlite,
    routes,
    routes_file,
    sqlite_store,
)
