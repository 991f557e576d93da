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

import httpx
import pytest
from numpy.testing import assert_allclose

from tests.web.conftest import VIEWPORTS, Live, Publishers, save_screenshot, start_publisher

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


def _held_still(live: Live, path: str, timeout_s: float = 10.0) -> Any:
    """``path``'s answer once two answers 0.5 s apart are equal (the publishers are paused,
    and what they had sent is processed)."""
    deadline = time.monotonic() + timeout_s
    last = live.get(path)
    while time.monotonic() < deadline:
        time.sleep(0.5)
        now = live.get(path)
        if now == last:
            return now
        last = now
    raise AssertionError(f"{path} kept changing for {timeout_s} s: {last}")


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
        api = _held_still(live, "/api/vehicles/bus1")
        assert api["state"] == "on_trip"
        # the page polls every second and takes the newest prediction of stream and API;
        # the prediction (measured) and the latest sample (soc) may come in different polls
        page.wait_for_function(
            """([m, soc]) => {
                const v = (f) => document.querySelector(`[data-field=${f}]`).dataset.value;
                return v('measured') === String(m) && v('soc') === String(soc); }""",
            arg=[api["measured_kwh"], api["soc"]],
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


def _mid_trip(
    live: Live, vehicle_id: str, lo_m: float = 300.0, hi_m: float = 1000.0, timeout_s: float = 90.0
) -> dict[str, Any]:
    """The bus's API object once it is on a trip between ``lo_m`` and ``hi_m`` into it."""
    deadline = time.monotonic() + timeout_s
    v: dict[str, Any] = {}
    while time.monotonic() < deadline:
        try:
            v = live.get(f"/api/vehicles/{vehicle_id}")
        except httpx.HTTPStatusError:  # not reported yet
            time.sleep(0.2)
            continue
        if v["state"] == "on_trip" and v["distance"] is not None and lo_m < v["distance"] < hi_m:
            return v
        time.sleep(0.2)
    raise AssertionError(f"{vehicle_id} was not {lo_m:.0f}-{hi_m:.0f} m into a trip: {v}")


#: The driver view's trip label, its chart's trip, points and first/last distance [m].
_DRIVER_STATE = """() => { const c = document.querySelector('#energy-chart').dataset;
    return { label: document.querySelector('#d-trip').textContent, trip: c.trip || '',
             points: +c.points, from: c.from === '' ? null : +c.from,
             to: c.to === '' ? null : +c.to }; }"""


def _wait_chart_from_start(page: Any, live: Live, vehicle_id: str, timeout_s: float = 20.0) -> None:
    """Wait until the chart draws the running trip from its start to about where the bus is.

    The trip label must be the API's trip; the chart more than 20 points, from the first
    tenth of the distance done to at least 80 % of it.
    """
    deadline = time.monotonic() + timeout_s
    shown: dict[str, Any] = {}
    api: dict[str, Any] = {}
    while time.monotonic() < deadline:
        api = live.get(f"/api/vehicles/{vehicle_id}")
        shown = page.evaluate(_DRIVER_STATE)
        done = api["distance"]
        if (
            api["state"] == "on_trip"
            and done is not None
            and done > 200.0
            and shown["label"] == f"trip {api['trip']}"
            and shown["trip"] == api["trip"]
            and shown["points"] > 20
            and shown["from"] is not None
            and shown["from"] <= 0.1 * done
            and shown["to"] >= 0.8 * done
        ):
            return
        page.wait_for_timeout(200)
    raise AssertionError(f"the chart does not span the trip: shown {shown}, API {api}")


def test_driver_view_shows_only_its_bus(page: Any, live: Live, publishers: Publishers) -> None:
    """Leaving bus3's view for bus1's before bus3's had started: bus1's shows only bus1.

    The view left is held mid-setup (its trace request answered only after the switch);
    once answered it must start nothing (no poll, no stream writing into bus1's page).
    """
    _mid_trip(live, "bus1")
    held: list[Any] = []
    page.route("**/api/vehicles/bus3/trace", held.append)
    page.goto(f"{live.url}/#/vehicle/bus3")
    deadline = time.monotonic() + 10.0
    while not held and time.monotonic() < deadline:
        page.wait_for_timeout(20)
    assert held, "bus3's view did not ask for its trace"
    page.goto(f"{live.url}/#/vehicle/bus1")
    page.wait_for_selector("#trip-light[data-state=on]", timeout=10_000)
    try:
        held[0].continue_()  # bus3's left view gets its answer now
    except Exception:  # noqa: BLE001 - aborted by the view when it was left: also fine
        pass
    page.unroute("**/api/vehicles/bus3/trace")
    # every label shown over 3 s (sampled every 20 ms) is one of bus1's trips
    labels = page.evaluate(
        """() => new Promise(done => { const seen = new Set(); const t0 = Date.now();
            const iv = setInterval(() => { seen.add(document.querySelector('#d-trip').textContent);
              if (Date.now() - t0 > 3000) { clearInterval(iv); done([...seen]); } }, 20); })"""
    )
    bus1_trips = {t["trip"] for t in live.get("/api/trips?vehicle_id=bus1")}
    bus1_trips.add(live.get("/api/vehicles/bus1")["trip"])
    shown_trips = {
        lab.split()[-1] if lab.startswith("trip ") else lab.split()[2].rstrip(":")
        for lab in labels
        if lab.startswith(("trip ", "last trip "))
    }
    assert shown_trips and shown_trips <= bus1_trips, f"bus1's view showed {labels}"
    assert page.text_content("#d-vehicle") == "bus1"
    _wait_chart_from_start(page, live, "bus1")


def test_driver_view_opened_mid_trip_draws_it_from_the_start(
    page: Any, live: Live, publishers: Publishers
) -> None:
    """Opened mid-trip, the chart draws the trip from 0 km (the recorder's trace), also
    when the first trace request fails (it is asked again when the predictions come)."""
    _mid_trip(live, "bus1")
    failed: list[str] = []

    def fail_once(route: Any) -> None:
        if not failed:
            failed.append(route.request.url)
            route.abort()
        else:
            route.continue_()

    page.route("**/api/vehicles/bus1/trace", fail_once)
    _open(page, live, "#/vehicle/bus1", "#trip-light[data-state=on]")
    _wait_chart_from_start(page, live, "bus1")
    assert failed, "the trace request was not made"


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
        "driver": ("#/vehicle/bus1", "#energy-chart:not([data-points='0'])"),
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
    page: Any, live: Live, publishers: Publishers, tmp_path: Path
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
    if publishers.fleet.poll() is not None and publishers.bus3.poll() is not None:
        # on a slow machine the fleet's files were sent before this test: a bus starting
        # again (a new boot) gives the restarted service something to stream
        start_publisher(live, live.fleet.bus3_csv, tmp_path / "bus3-again.log")
    # the publishers resend what the restart missed; events flow again, no reload
    page.wait_for_function(f"+document.body.dataset.events > {before}", timeout=30_000)
    # EventSource resends the last id itself (header); after it gave up, the page reopens
    # the stream with the id as the last_event_id query parameter
    seen = [(r.url, r.all_headers().get("last-event-id")) for r in requests]
    resumed = [s for s in seen[1:] if s[1] or "last_event_id=" in s[0]]
    assert resumed, f"no reconnection sent Last-Event-ID: {seen}"
