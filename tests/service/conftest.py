"""Fixtures of the service tests: small synthetic days, profiled stores, live servers.

The telemetry is ``tests/synth.py``'s: a bus shuttling on the 1 km routes T-A (west) and
T-B (east) at 10 Hz, with known true trip energies. Base profiles of both routes are built
from a day of the same bus (``busenergy.engine.build_profile``, as tests/engine does), so
the live engines estimate from the first trip on.

Servers: :class:`LiveServer` runs an app with uvicorn inside the test's event loop on a
free port (its service and clock stay reachable from the test); :class:`ServeProcess`
runs ``busenergy serve`` as a subprocess, its log in a file, always stopped in a finally.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import re
import signal
import socket
import subprocess
import sys
import time
import warnings
from collections.abc import AsyncIterator, Generator, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import pandas as pd
import pytest

# FastAPI 0.163 imports opentelemetry._logs, which warns that it is deprecated (a third-party
# import-time DeprecationWarning that pyproject's filterwarnings=error would turn into a
# collection error); import it once here with that one warning ignored.
with warnings.catch_warnings():
    warnings.filterwarnings(
        "ignore",
        message="The opentelemetry._logs module is deprecated",
        category=DeprecationWarning,
    )
    import fastapi  # noqa: F401
import uvicorn

from busenergy.engine import build_profile
from busenergy.records import TelemetryBatch
from busenergy.routes import RouteSet, write_routes
from busenergy.store import open_store
from busenergy.store.memory import MemoryStore
from busenergy.telemetry.readers import table_from_frame
from tests.store.conftest import pg_base_url, pg_url  # noqa: F401  (PostgreSQL fixtures)
from tests.synth import make_day, route_set

LENGTH_M = 1000.0
T0_S = 1_700_000_000.0
BUSENERGY = Path(sys.executable).with_name("busenergy")


class FakeClock:
    """A wall clock the test moves by hand [s]."""

    def __init__(self, now: float = 1_800_000_000.0) -> None:
        self.now = now

    def __call__(self) -> float:
        return self.now

    def advance(self, dt_s: float) -> None:
        self.now += dt_s


@pytest.fixture(scope="session", autouse=True)
def broker_prefix() -> Iterator[str]:
    """This run's subject prefix (tests.uplink.brokers.RUN_PREFIX), also in the environment
    of every command the tests start (serve, publish, onboard read BUSENERGY_SUBJECT_PREFIX),
    so runs sharing the machine's brokers never answer each other's requests."""
    from tests.uplink.brokers import RUN_PREFIX

    old = os.environ.get("BUSENERGY_SUBJECT_PREFIX")
    os.environ["BUSENERGY_SUBJECT_PREFIX"] = RUN_PREFIX
    try:
        yield RUN_PREFIX
    finally:
        if old is None:
            os.environ.pop("BUSENERGY_SUBJECT_PREFIX", None)
        else:
            os.environ["BUSENERGY_SUBJECT_PREFIX"] = old


@pytest.fixture(scope="session")
def routes() -> RouteSet:
    """Routes T-A and T-B of 1 km."""
    return route_set(length_m=LENGTH_M)


@pytest.fixture(scope="session")
def history_day() -> pd.DataFrame:
    """The day the base profiles are built from (4 trips, T-A, T-B, T-A, T-B)."""
    return make_day(vehicle_id="bus0", n_trips=4, length_m=LENGTH_M, seed=11, layover_s=30.0)


@pytest.fixture(scope="session")
def live_day() -> pd.DataFrame:
    """What the buses send live: bus1's day of 2 trips (T-A then T-B), 30 s layovers."""
    return make_day(
        vehicle_id="bus1", n_trips=2, t0=T0_S, length_m=LENGTH_M, seed=5, layover_s=30.0
    )


def build_profiles(store: Any, routes: RouteSet, history: pd.DataFrame) -> None:
    """Base profiles of T-A and T-B from ``history``."""
    table = table_from_frame(history)
    for rid in ("T-A", "T-B"):
        build_profile(table, routes, rid, store)


@pytest.fixture
def memory_store(routes: RouteSet, history_day: pd.DataFrame) -> MemoryStore:
    """A memory store holding the base profiles."""
    store = MemoryStore()
    build_profiles(store, routes, history_day)
    return store


@pytest.fixture(scope="session")
def profiled_sqlite(
    tmp_path_factory: pytest.TempPathFactory, routes: RouteSet, history_day: pd.DataFrame
) -> Path:
    """A SQLite store file with the base profiles (copied per test by ``sqlite_store``)."""
    path = tmp_path_factory.mktemp("store") / "base.sqlite"
    with open_store(str(path)) as store:
        build_profiles(store, routes, history_day)
    return path


@pytest.fixture
def sqlite_store(profiled_sqlite: Path, tmp_path: Path) -> Path:
    """A fresh copy of the profiled SQLite store for this test."""
    path = tmp_path / "store.sqlite"
    path.write_bytes(profiled_sqlite.read_bytes())
    return path


@pytest.fixture
def routes_file(routes: RouteSet, tmp_path: Path) -> Path:
    """The routes written as a routes file."""
    path = tmp_path / "routes.toml"
    write_routes(routes, path)
    return path


def batches_of(frame: pd.DataFrame, boot_id: str = "boot-1") -> list[TelemetryBatch]:
    """One vehicle's samples as one-second batches, as the bus sends them."""
    from busenergy.wire.batching import batches_from_table

    per_vehicle = batches_from_table(table_from_frame(frame), boot_id)
    assert len(per_vehicle) == 1
    return list(next(iter(per_vehicle.values())))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


# ------------------------------------------------------------------ in-process server
class _QuietServer(uvicorn.Server):
    """uvicorn without its signal handlers (the test process keeps its own)."""

    @contextlib.contextmanager
    def capture_signals(self) -> Generator[None, None, None]:
        yield


@dataclass
class LiveServer:
    """An app served by uvicorn on a free port of 127.0.0.1, in the running loop."""

    url: str
    server: uvicorn.Server
    task: asyncio.Task[None]


@contextlib.asynccontextmanager
async def live_server(app: Any) -> AsyncIterator[LiveServer]:
    """Serve ``app`` until the block ends; the server is always shut down."""
    # IPPROTO_TCP so that asyncio sets TCP_NODELAY (see busenergy.service.run._bind)
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM, socket.IPPROTO_TCP)
    sock.bind(("127.0.0.1", 0))
    sock.listen(128)
    sock.setblocking(False)
    port = sock.getsockname()[1]
    server = _QuietServer(
        uvicorn.Config(app, lifespan="off", log_config=None, timeout_graceful_shutdown=2)
    )
    task = asyncio.create_task(server.serve(sockets=[sock]))
    try:
        deadline = time.monotonic() + 5.0
        while not server.started:
            if task.done():
                task.result()
            if time.monotonic() > deadline:
                raise TimeoutError("uvicorn did not start within 5 s")
            await asyncio.sleep(0.01)
        yield LiveServer(f"http://127.0.0.1:{port}", server, task)
    finally:
        server.should_exit = True
        try:
            await asyncio.wait_for(task, 5.0)
        except TimeoutError:
            server.force_exit = True
            task.cancel()
        sock.close()


# ------------------------------------------------------------------ busenergy serve
@dataclass
class ServeProcess:
    """A ``busenergy serve`` subprocess; its stderr goes to ``log``."""

    proc: subprocess.Popen[bytes]
    log: Path
    url: str = ""
    _handle: Any = field(default=None, repr=False)

    def text(self) -> str:
        return self.log.read_text(errors="replace")

    def wait_ready(self, timeout_s: float = 20.0) -> str:
        """Wait for the 'listening on URL' line; return the URL."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            m = re.search(r"listening on (http://\S+)", self.text())
            if m:
                self.url = m.group(1)
                return self.url
            if self.proc.poll() is not None:
                raise AssertionError(
                    f"busenergy serve exited with {self.proc.returncode}:\n{self.text()}"
                )
            time.sleep(0.05)
        raise AssertionError(f"busenergy serve not ready in {timeout_s} s:\n{self.text()}")

    def terminate(self, sig: int = signal.SIGTERM, timeout_s: float = 20.0) -> int:
        """Send ``sig`` and wait for the exit status."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            return self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5)
            raise AssertionError(f"busenergy serve ignored {sig} for {timeout_s} s") from None


@contextlib.contextmanager
def serve_process(
    args: list[str], log: Path, env: dict[str, str] | None = None
) -> Iterator[ServeProcess]:
    """Start ``busenergy serve ARGS``; always stopped (SIGKILL if need be) at the end."""
    handle = log.open("wb")
    proc = subprocess.Popen(
        [str(BUSENERGY), "serve", *args],
        stdout=handle,
        stderr=subprocess.STDOUT,
        env={**os.environ, **(env or {})},
    )
    sp = ServeProcess(proc, log, _handle=handle)
    try:
        yield sp
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)
        handle.close()


def post_batches(
    client: httpx.Client, batches: list[TelemetryBatch], url: str = "/api/telemetry"
) -> list[str]:
    """POST each batch as protobuf; return the outcomes (asserting 202)."""
    from busenergy.wire import encode_batch

    out = []
    for b in batches:
        r = client.post(
            url, content=encode_batch(b), headers={"content-type": "application/x-protobuf"}
        )
        assert r.status_code == 202, r.text
        out.append(r.json()["outcome"])
    return out
