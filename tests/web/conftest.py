"""Fixtures of the display's end-to-end tests: a live service, a publishing fleet, Chromium.

- ``fleet``: routes, a SQLite store with base profiles and three buses' telemetry
  (:mod:`tests.web.fleet`), in a session tmp folder;
- ``live``: ``busenergy serve`` as a subprocess on a free port (through
  :mod:`tests.web.serve_web`, which adds the display if the API does not serve it yet),
  restartable on the same port; its log in the tmp folder;
- ``publishers``: the fleet published as the buses would, ``busenergy publish --speed 10``
  (or, while that command is not registered, the same :func:`publish_files` it runs): one
  process for bus1 and bus2, one for bus3 (paused with SIGSTOP to make bus3 stale);
- ``browser``: Debian's Chromium (``/usr/bin/chromium``) driven by Playwright. Without it
  the tests are skipped with a message, except under ``CI``, where they fail.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.web.fleet import FleetFiles, make_fleet

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
ROOT = Path(__file__).resolve().parents[2]
BUSENERGY = Path(sys.executable).with_name("busenergy")
#: Publishing speed: 10 times real time [1].
SPEED = 10.0
#: The service shows a bus silent for this long as stale [s].
STALE_AFTER_S = 2.0
VIEWPORTS = {"1366x768": (1366, 768), "1024x768": (1024, 768)}
SCREENSHOTS = ROOT / "out" / "screenshots"
DOCS_SCREENSHOTS = ROOT / "docs" / "screenshots"


def _need(what: str, why: str) -> None:
    msg = f"{what} is missing ({why}); `make test` installs it (apt-get install -y chromium)"
    if os.environ.get("CI"):
        pytest.fail(msg + " — under CI the display tests must run", pytrace=False)
    pytest.skip(msg)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


@pytest.fixture(scope="session")
def fleet(tmp_path_factory: pytest.TempPathFactory) -> FleetFiles:
    return make_fleet(tmp_path_factory.mktemp("webfleet"))


@dataclass
class Live:
    """A ``busenergy serve`` subprocess on a fixed port (so it can be restarted)."""

    fleet: FleetFiles
    port: int
    log: Path
    proc: subprocess.Popen[bytes] | None = None
    starts: int = 0
    publishers: list[subprocess.Popen[bytes]] = field(default_factory=list)
    #: more ``busenergy serve`` options (e.g. ``--read-token``) and the headers its
    #: readiness probe then needs
    extra_args: list[str] = field(default_factory=list)
    headers: dict[str, str] = field(default_factory=dict)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self) -> None:
        self.starts += 1
        cmd = [
            sys.executable,
            "-m",
            "tests.web.serve_web",
            "serve",
            "--routes",
            str(self.fleet.routes),
            "--store",
            str(self.fleet.store),
            "--listen",
            f"127.0.0.1:{self.port}",
            "--stale-after",
            str(STALE_AFTER_S),
            "--keepalive",
            "2",
            *self.extra_args,
        ]
        with self.log.open("ab") as log:
            self.proc = subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"busenergy serve exited: {self.log.read_text()[-2000:]}")
            try:
                r = httpx.get(f"{self.url}/healthz", headers=self.headers, timeout=1.0)
                if r.status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            time.sleep(0.1)
        raise TimeoutError(f"busenergy serve did not answer within 30 s: {self.log}")

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self.proc = None

    def get(self, path: str) -> Any:
        r = httpx.get(f"{self.url}{path}", timeout=5.0)
        r.raise_for_status()
        return r.json()


@pytest.fixture(scope="session")
def live(fleet: FleetFiles, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Live]:
    if not CHROMIUM.exists():
        _need(str(CHROMIUM), "Debian's chromium package")
    server = Live(fleet, free_port(), tmp_path_factory.mktemp("serve") / "serve.log")
    server.start()
    try:
        yield server
    finally:
        for p in server.publishers:
            if p.poll() is None:
                p.send_signal(signal.SIGCONT)
                p.terminate()
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
        server.stop()


def _publish_cmd(url: str, files: list[Path]) -> list[str]:
    """``busenergy publish`` when the command exists, else the function it runs."""
    probe = subprocess.run(
        [str(BUSENERGY), "publish", "--help"], capture_output=True, timeout=60, check=False
    )
    if probe.returncode == 0:
        return [str(BUSENERGY), "publish", "--to", url, "--speed", str(SPEED), *map(str, files)]
    code = (
        "import sys; from pathlib import Path; "
        "from busenergy.uplink.publish import PublishSettings, publish_files; "
        "r = publish_files([Path(f) for f in sys.argv[3:]], sys.argv[1], "
        "PublishSettings(speed=float(sys.argv[2]), give_up_s=60.0)); print(r.summary())"
    )
    return [sys.executable, "-c", code, url, str(SPEED), *map(str, files)]


@dataclass
class Publishers:
    fleet: subprocess.Popen[bytes]
    bus3: subprocess.Popen[bytes]
    started: float


def start_publisher(live: Live, path: Path, log_path: Path) -> subprocess.Popen[bytes]:
    """``busenergy publish`` of one file to the live service, stopped with it."""
    with log_path.open("wb") as log:
        proc = subprocess.Popen(
            _publish_cmd(live.url, [path]), cwd=ROOT, stdout=log, stderr=subprocess.STDOUT
        )
    live.publishers.append(proc)
    return proc


@pytest.fixture(scope="session")
def publishers(live: Live, tmp_path_factory: pytest.TempPathFactory) -> Publishers:
    logs = tmp_path_factory.mktemp("publish")
    fleet = start_publisher(live, live.fleet.fleet_csv, logs / "fleet.log")
    bus3 = start_publisher(live, live.fleet.bus3_csv, logs / "bus3.log")
    return Publishers(fleet, bus3, time.monotonic())


@pytest.fixture(scope="session")
def browser() -> Iterator[Any]:
    if not CHROMIUM.exists():
        _need(str(CHROMIUM), "Debian's chromium package")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        _need("playwright", "pip install playwright==1.66.0")
    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            b.close()


@pytest.fixture
def page(browser: Any) -> Iterator[Any]:
    ctx = browser.new_context(viewport={"width": 1366, "height": 768})
    pg = ctx.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    pg.errors = errors
    try:
        yield pg
    finally:
        ctx.close()
    assert not errors, f"JavaScript errors on the page: {errors}"


def save_screenshot(pg: Any, name: str) -> Path:
    """Write ``out/screenshots/NAME.png``; also to docs/screenshots when asked to."""
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    path = SCREENSHOTS / f"{name}.png"
    pg.screenshot(path=str(path))
    if os.environ.get("BUSENERGY_UPDATE_DOCS_SCREENSHOTS") and name.endswith("1366x768"):
        DOCS_SCREENSHOTS.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(path, DOCS_SCREENSHOTS / path.name.replace("-1366x768", ""))
    return path
