"""The display on a service whose API needs a read token (real Chromium).

The page is opened once as ``/?token=<read token>#/``: the token leaves the address bar,
stays in the tab's sessionStorage, goes with every API request as ``Authorization:
Bearer`` and with the event stream as ``access_token``; a reload without it still
works. A page opened without the token gets 401s and no events.
"""

from __future__ import annotations

import secrets
import signal
import subprocess
from collections.abc import Iterator
from typing import Any

import httpx
import pytest

from tests.web.conftest import ROOT, Live, _publish_cmd, free_port

pytestmark = pytest.mark.slow

TOKEN = secrets.token_urlsafe(24)


@pytest.fixture(scope="module")
def guarded(fleet: Any, tmp_path_factory: pytest.TempPathFactory, browser: Any) -> Iterator[Live]:
    tmp = tmp_path_factory.mktemp("token")
    copy = tmp / "store.sqlite"
    copy.write_bytes(fleet.store.read_bytes())
    from dataclasses import replace

    server = Live(
        replace(fleet, store=copy),
        free_port(),
        tmp / "serve.log",
        extra_args=["--read-token", TOKEN],
        headers={"Authorization": f"Bearer {TOKEN}"},
    )
    server.start()
    with (tmp / "publish.log").open("wb") as log:
        pub = subprocess.Popen(
            _publish_cmd(server.url, [fleet.fleet_csv]),
            cwd=ROOT,
            stdout=log,
            stderr=subprocess.STDOUT,
        )
    try:
        yield server
    finally:
        if pub.poll() is None:
            pub.send_signal(signal.SIGTERM)
            try:
                pub.wait(10)
            except subprocess.TimeoutExpired:
                pub.kill()
        server.stop()


def _statuses(pg: Any) -> list[tuple[str, int]]:
    seen: list[tuple[str, int]] = []
    pg.on("response", lambda r: seen.append((r.url, r.status)) if "/api/" in r.url else None)
    return seen


def test_the_page_uses_a_token_given_once(browser: Any, guarded: Live) -> None:
    ctx = browser.new_context(viewport={"width": 1366, "height": 768})
    try:
        pg = ctx.new_page()
        errors: list[str] = []
        pg.on("pageerror", lambda e: errors.append(str(e)))
        seen = _statuses(pg)
        pg.goto(f"{guarded.url}/?token={TOKEN}#/")
        pg.wait_for_selector("#fleet-table tbody tr[data-vehicle]", timeout=30_000)
        pg.wait_for_function("+(document.body.dataset.events || 0) > 0", timeout=30_000)
        assert "token" not in pg.url and pg.url.endswith("#/")
        assert pg.evaluate("sessionStorage.getItem('busenergy.token')") == TOKEN
        stream = [(u, s) for u, s in seen if "/api/stream" in u]
        assert stream and all("access_token=" in u and s == 200 for u, s in stream)
        assert all(s == 200 for u, s in seen if "/api/stream" not in u), seen
        # a reload without the token in the address: still from sessionStorage
        before = len(seen)
        pg.reload()
        pg.wait_for_function("+(document.body.dataset.events || 0) > 0", timeout=30_000)
        assert any("/api/vehicles" in u and s == 200 for u, s in seen[before:])
        assert not errors, errors
    finally:
        ctx.close()


def test_without_the_token_the_page_gets_nothing(browser: Any, guarded: Live) -> None:
    ctx = browser.new_context(viewport={"width": 1366, "height": 768})
    try:
        pg = ctx.new_page()
        seen = _statuses(pg)
        pg.goto(f"{guarded.url}/#/")
        pg.wait_for_timeout(4000)
        assert seen and all(s == 401 for _, s in seen), seen
        assert pg.evaluate("document.body.dataset.events") is None
    finally:
        ctx.close()
    # the stream takes the token as a query parameter, no other path does
    r = httpx.get(f"{guarded.url}/api/vehicles?access_token={TOKEN}", timeout=5)
    assert r.status_code == 401
    with httpx.stream(
        "GET", f"{guarded.url}/api/stream?access_token={TOKEN}", timeout=5
    ) as r:
        assert r.status_code == 200
    with httpx.stream("GET", f"{guarded.url}/api/stream?access_token=wrong-token", timeout=5) as r:
        assert r.status_code == 403
