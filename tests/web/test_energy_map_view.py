"""The route view draws the route's energy map (issue 12 point 9): coloured segments with
their kWh/km, the same figures as GET /api/routes/{id}/energy-map."""

from __future__ import annotations

from typing import Any

import httpx
import pytest

from tests.web.conftest import Live, Publishers

pytestmark = pytest.mark.slow


def test_route_view_draws_the_energy_map(page: Any, live: Live, publishers: Publishers) -> None:
    # the first map of a service run may import the simulator's built-in routes (to find a
    # line for the route): more than live.get's 5 s on a loaded machine
    r = httpx.get(f"{live.url}/api/routes/T-A/energy-map", timeout=60.0)
    r.raise_for_status()
    doc = r.json()
    per_km = [f["properties"]["total_kwh_per_km"] for f in doc["features"]]
    page.goto(f"{live.url}/#/route/T-A")
    page.wait_for_selector("#geo-note:has-text('kWh/km')", timeout=20_000)
    note = page.inner_text("#geo-note")
    assert f"green {min(per_km):.2f} to red {max(per_km):.2f} kWh/km" in note
    # one coloured path per segment, on top of the route line
    n = page.evaluate(
        "[...document.querySelectorAll('path.leaflet-interactive')]"
        ".filter((p) => (p.getAttribute('stroke') || '').startsWith('hsl')).length"
    )
    assert n == len(doc["features"])
