"""The display end to end (issue 10): real Chromium, ``busenergy serve``, a publishing fleet.

The tests share one live service and one published fleet (``conftest.py``) and run in
file order, following the fleet's day: bus2's CAN stretch (its second trip) comes ~30 s
after publishing starts, the first trips end after ~22 s, the data ends after ~90 s.
The service restart (stream drop) is last.
"""

from __future__ import annotations

import json
import signal
import time
from pathlib import Path
from typing import Any

import pytest
from numpy.testing import assert_allclose

from tests.web.conftest import VIEWPORTS, Live, Publishers, save_screenshot

AXE = Path(__file__).with_name("vendor") / "axe-core" / "axe.min.js"
pytestmark = pytest.mark.slow


def _open(page: Any, live: Live, hash_: str, ready: str, timeout_ms: int = 20_000) -> None:
    page.goto(f"{live.url}/{hash_}")
    page.wait_for_selector(ready, timeout=timeout_ms)


def _wait_api(live: Live, pred: Any, timeout_s: float = 30.0, what: str = "") -> Any:
    deadline = time.monotonic() + timeout_s
    last = None
    while time.monotonic() < deadline:
        last = live.get("/api/vehicles")
        if pred(last):
            return last
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what}; last /api/vehicles: {last}")


def test_fleet_view_lists_every_bus(page: Any, live: Live, publishers: Publishers) -> None:
    _wait_api(live, lambda vs: len(vs) == 3, what="three buses")
    _open(page, live, "#/", "#fleet-table tbody tr[data-vehicle]")
    page.wait_for_function(
        "document.querySelectorAll('#fleet-table tr[data-vehicle]').length === 3"
    )
    shown = page.eval_on_selector_all(
        "#fleet-table tr[data-vehicle]", "rows => rows.map(r => r.dataset.vehicle)"
    )
    assert sorted(shown) == sorted(live.fleet.vehicles)
    # the deviating bus (bus2 runs 8 t heavier) is on top once all are on a trip
    page.wait_for_function(
        "[...document.querySelectorAll('#fleet-table tr[data-vehicle]')]"
        ".every(r => r.dataset.state === 'on_trip')",
        timeout=20_000,
    )
    page.wait_for_function(
        "document.querySelector('#fleet-table tr[data-vehicle]').dataset.vehicle === 'bus2'",
        timeout=20_000,
    )
    # filtering by text keeps one bus; sorting by bus id puts bus1 first
    page.fill("#f-text", "bus3")
    page.wait_for_function(
        "document.querySelectorAll('#fleet-table tr[data-vehicle]').length === 1"
    )
    page.fill("#f-text", "")
    page.select_option("#f-sort", "vehicle_id")
    page.wait_for_function(
        "document.querySelector('#fleet-table tr[data-vehicle]').dataset.vehicle === 'bus1'"
    )
    assert page.get_attribute("th[data-key=vehicle_id]", "aria-sort") == "ascending"


def test_driver_view_numbers_equal_the_api(page: Any, live: Live, publishers: Publishers) -> None:
    _wait_api(
        live,
        lambda vs: any(v["vehicle_id"] == "bus1" and v["state"] == "on_trip" for v in vs),
        what="bus1 on a trip",
    )
    _open(page, live, "#/vehicle/bus1", "#trip-light[data-state=on]")
    procs = [publishers.fleet, publishers.bus3]
    for p in procs:
        p.send_signal(signal.SIGSTOP)  # freeze the fleet: the API's latest values hold still
    try:
        time.sleep(1.0)
        api = live.get("/api/vehicles/bus1")
        assert api["state"] == "on_trip"
        # the page polls every second and takes the newest prediction of stream and API
        page.wait_for_function(
            "t => document.querySelector('[data-field=measured]').dataset.value === String(t)",
            arg=api["measured_kwh"],
            timeout=5_000,
        )
        fields = {
            "normative": "normative_kwh",
            "projected": "projected_kwh",
            "measured": "measured_kwh",
            "estimated": "estimated_kwh",
            "reliability": "reliability",
            "done": "distance",
            "deviation": "deviation_pct",
            "soc": "soc",
        }
        shown = page.evaluate(
            """fields => Object.fromEntries(Object.keys(fields).map(f => {
                const el = document.querySelector(`[data-field=${f}]`);
                return [f, [el.dataset.value, el.textContent]];
            }))""",
            fields,
        )
        for field, key in fields.items():
            raw, text = shown[field]
            assert_allclose(float(raw), api[key], rtol=1e-12, err_msg=field)
        assert shown["projected"][1] == f"{api['projected_kwh']:.2f}"
        assert shown["normative"][1] == f"{api['normative_kwh']:.2f}"
        assert shown["measured"][1] == f"{api['measured_kwh']:.2f}"
        assert shown["done"][1] == f"{api['distance'] / 1000:.2f}"
        assert shown["reliability"][1] == f"{api['reliability']:.0f}"
        assert page.text_content("#d-route") == api["route_id"]
        assert page.text_content("#d-vehicle") == "bus1"
        meter = page.eval_on_selector("#rel-meter", "m => m.value")
        assert_allclose(meter, api["reliability"], rtol=1e-12)
    finally:
        for p in procs:
            p.send_signal(signal.SIGCONT)


def test_marker_moves_and_chart_grows(page: Any, live: Live, publishers: Publishers) -> None:
    _open(page, live, "#/vehicle/bus1", "#trip-light[data-state=on]")
    page.wait_for_function("+document.querySelector('#energy-chart').dataset.points > 0")
    state = """() => { const m = document.querySelector('#driver-map').dataset;
        const c = document.querySelector('#energy-chart').dataset;
        return [+m.lon || null, +c.points, c.trip]; }"""
    first = page.evaluate(state)
    # moved, and more points on the same trip's chart (or a new trip's chart begun)
    page.wait_for_function(
        f"""([lon, n, trip]) => {{ const [l, k, t] = ({state})();
            return l !== lon && (t === trip ? k > n : k > 0); }}""",
        arg=first,
        timeout=20_000,
    )
    # the marker is drawn where the API says the bus is
    lon = float(page.get_attribute("#driver-map", "data-lon"))
    assert page.locator("#driver-map .bus-icon").count() == 1
    assert abs(lon - live.get("/api/vehicles/bus1")["lon"]) < 0.01
    page.wait_for_function("+document.querySelector('#speed-chart').dataset.points > 2")


def test_failing_check_turns_its_light_red(page: Any, live: Live, publishers: Publishers) -> None:
    """bus2 sends only every fifth sample for a while in its second trip: CAN fails."""
    _open(page, live, "#/vehicle/bus2", "#check-lights .light[data-check=can_ok]")
    light = "#check-lights .light[data-check=can_ok]"
    page.wait_for_selector(f"{light}[data-state=ok]", timeout=30_000)
    # state, words and colour checked together (the light may turn green again soon after)
    page.wait_for_function(
        """sel => { const e = document.querySelector(sel);
            return e && e.dataset.state === 'fail' && e.textContent.includes('FAILED')
              && getComputedStyle(e.querySelector('.lamp')).backgroundColor
                 === 'rgb(239, 68, 68)'; }""",
        arg=light,
        timeout=60_000,
    )
    save_screenshot(page, "driver-failing-check-1366x768")
    # the other lights stay green, and it recovers when the full rate is back
    assert page.get_attribute("#check-lights .light[data-check=profile_ok]", "data-state") == "ok"
    page.wait_for_selector(f"{light}[data-state=ok]", timeout=60_000)


def test_stale_bus_is_marked(page: Any, live: Live, publishers: Publishers) -> None:
    _open(page, live, "#/", "#fleet-table tr[data-vehicle=bus3]")
    publishers.bus3.send_signal(signal.SIGSTOP)
    try:
        page.wait_for_selector(
            "#fleet-table tr[data-vehicle=bus3][data-stale=true]", timeout=15_000
        )
        assert live.get("/api/vehicles/bus3")["stale"] is True
        row = page.text_content("#fleet-table tr[data-vehicle=bus3]")
        assert "stale" in row
        # stale buses are on top
        top = page.get_attribute("#fleet-table tr[data-vehicle]", "data-vehicle")
        assert top == "bus3"
        save_screenshot(page, "fleet-stale-1366x768")
        page.goto(f"{live.url}/#/vehicle/bus3")
        page.wait_for_selector("#trip-light[data-state=stale]", timeout=10_000)
        assert "no data" in page.text_content("#trip-light")
    finally:
        publishers.bus3.send_signal(signal.SIGCONT)
    page.wait_for_selector("#trip-light:not([data-state=stale])", timeout=15_000)


def _finished_trip(live: Live) -> str:
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        trips = [t for t in live.get("/api/trips") if t["status"] == "complete"]
        if trips:
            return str(trips[-1]["trip"])
        time.sleep(0.5)
    raise AssertionError("no trip completed within 60 s")


def _views(live: Live) -> dict[str, tuple[str, str]]:
    trip = _finished_trip(live)
    return {
        "fleet": ("#/", "#fleet-table tr[data-vehicle]"),
        "driver": ("#/vehicle/bus1", "#check-lights .light"),
        "route": ("#/route/T-A", "#trips-table tbody tr th a"),
        "trip": (f"#/trip/{trip}", "#trip-chart[data-points]"),
    }


@pytest.mark.parametrize("viewport", list(VIEWPORTS))
def test_screenshots_of_every_view(
    browser: Any, live: Live, publishers: Publishers, viewport: str
) -> None:
    w, h = VIEWPORTS[viewport]
    ctx = browser.new_context(viewport={"width": w, "height": h})
    try:
        page = ctx.new_page()
        for name, (hash_, ready) in _views(live).items():
            _open(page, live, hash_, ready)
            page.wait_for_timeout(1500)  # charts and map settle
            # usable at this size: nothing wider than the window
            overflow = page.evaluate("document.documentElement.scrollWidth - window.innerWidth")
            assert overflow <= 0, f"{name} at {viewport} is {overflow} px wider than the window"
            path = save_screenshot(page, f"{name}-{viewport}")
            assert path.stat().st_size > 10_000
        page.goto(f"{live.url}/#/routes")
        page.wait_for_selector("text=T-B")
    finally:
        ctx.close()


def test_no_serious_accessibility_violation(
    browser: Any, live: Live, publishers: Publishers
) -> None:
    ctx = browser.new_context(viewport={"width": 1366, "height": 768})
    try:
        page = ctx.new_page()
        found = {}
        for name, (hash_, ready) in {**_views(live), "routes": ("#/routes", "text=T-B")}.items():
            _open(page, live, hash_, ready)
            page.wait_for_timeout(1000)
            page.add_script_tag(path=str(AXE))
            violations = page.evaluate(
                "async () => (await axe.run(document, {resultTypes: ['violations']})).violations"
                ".map(v => ({id: v.id, impact: v.impact, help: v.help, "
                "nodes: v.nodes.slice(0, 3).map(n => n.target.join(' '))}))"
            )
            bad = [v for v in violations if v["impact"] in ("serious", "critical")]
            if bad:
                found[name] = bad
        assert not found, json.dumps(found, indent=1)
    finally:
        ctx.close()


def test_page_recovers_after_the_stream_drops(
    page: Any, live: Live, publishers: Publishers
) -> None:
    """Restart the service: the banner shows, the stream resumes with Last-Event-ID."""
    requests: list[Any] = []
    page.on("request", lambda r: requests.append(r) if "/api/stream" in r.url else None)
    _open(page, live, "#/", "#fleet-table tr[data-vehicle]")
    page.wait_for_selector("#conn[data-state=live]")
    page.wait_for_function("+document.body.dataset.events > 0", timeout=20_000)
    assert page.is_hidden("#banner")
    live.stop()
    page.wait_for_selector("#banner", state="visible", timeout=15_000)
    assert "Connection lost" in page.text_content("#banner")
    assert page.get_attribute("#conn", "data-state") == "lost"
    save_screenshot(page, "fleet-connection-lost-1366x768")
    before = int(page.evaluate("+document.body.dataset.events"))
    live.start()
    page.wait_for_selector("#banner", state="hidden", timeout=30_000)
    assert page.get_attribute("#conn", "data-state") == "live"
    # the publishers resend what the restart missed; events flow again, no reload
    page.wait_for_function(f"+document.body.dataset.events > {before}", timeout=30_000)
    # EventSource resends the last id itself (header); after it gave up, the page reopens
    # the stream with the id as the last_event_id query parameter
    seen = [(r.url, r.all_headers().get("last-event-id")) for r in requests]
    resumed = [s for s in seen[1:] if s[1] or "last_event_id=" in s[0]]
    assert resumed, f"no reconnection sent Last-Event-ID: {seen}"
