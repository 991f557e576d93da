"""Schemathesis against the API's own /openapi.json: generated requests to every documented
endpoint (the SSE stream left out: it never ends) must get documented answers, never a
5xx, in the documented shape and content type. A bounded number of examples per endpoint
keeps it well under a minute.

One check is left out for ``POST /api/telemetry``: "schema-valid data is accepted". Its
protobuf body is bytes to the schema, and the JSON batch's rules that JSON Schema cannot
say (time order, span) are checked by the service: such a request is rightly a 400.
"""

from __future__ import annotations

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from schemathesis.specs.openapi.checks import positive_data_acceptance

# Imported here, at collection, not lazily inside the fixture: pytest rewrites schemathesis'
# modules (it is a pytest plugin) as they are imported, and CPython 3.11.7's compile() can
# fail with "AST constructor recursion depth mismatch" (python/cpython#106905) when that
# happens deep in a test's stack with other tests' threads still running (seen once).
from schemathesis.specs.openapi.schemas import OpenApiSchema  # noqa: F401

from busenergy.service import FleetService
from busenergy.service.api import create_app
from busenergy.store.memory import MemoryStore
from tests.service.conftest import build_profiles


@pytest.fixture(scope="module")
def api_schema(routes, history_day):
    store = MemoryStore()
    build_profiles(store, routes, history_day)
    app = create_app(FleetService(routes, store))
    return schemathesis.openapi.from_asgi("/openapi.json", app)


def fuzz(op, excluded):
    @given(case=op.as_strategy())
    @settings(max_examples=20, deadline=None, suppress_health_check=list(HealthCheck))
    def check(case):
        case.call_and_validate(excluded_checks=excluded)

    check()


def test_api_answers_as_documented(api_schema):
    ops = [r.ok() for r in api_schema.get_all_operations()]
    ops = [op for op in ops if op.path != "/api/stream"]
    assert len(ops) >= 10, [op.label for op in ops]
    for op in ops:
        fuzz(op, [positive_data_acceptance] if op.path == "/api/telemetry" else [])
