"""Real processes for the group tests: a nats-server with JetStream file storage, a
PostgreSQL database of the test's own, a TCP proxy in front of it, ``busenergy serve
--group`` workers, and a publisher into the stream.

Everything listens on free ports of 127.0.0.1 and lives in the test's tmp_path; every
process is stopped (and the database dropped) when its context ends.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import secrets
import select
import shutil
import signal
import socket
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import psycopg
from psycopg import sql
from sqlalchemy.engine import make_url

from busenergy.records import TelemetryBatch
from busenergy.service.cluster.settings import server_mapping
from tests.service.conftest import BUSENERGY, free_port

NATS_SERVER = shutil.which("nats-server")


# ------------------------------------------------------------------ nats-server
class NatsServer:
    """``nats-server -js`` with file storage in ``folder``, the group's mapping, on a free port."""

    def __init__(
        self, folder: Path, partitions: int, prefix: str = "busenergy", extra_conf: str = ""
    ) -> None:
        assert NATS_SERVER is not None, "nats-server is not installed (scripts/services.sh)"
        self.folder = folder
        self.port = free_port()
        self.url = f"nats://127.0.0.1:{self.port}"
        conf = folder / "nats.conf"
        conf.write_text(
            f"listen: 127.0.0.1:{self.port}\n"
            f'jetstream {{ store_dir: "{folder / "js"}" }}\n'
            "max_payload: 8MB\n" + server_mapping(partitions, prefix) + extra_conf
        )
        self.conf = conf
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        with (self.folder / "nats.log").open("ab") as log:
            self.proc = subprocess.Popen(
                [str(NATS_SERVER), "-c", str(self.conf)], stdout=log, stderr=subprocess.STDOUT
            )
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", self.port)):
                return
            time.sleep(0.05)
        raise AssertionError("nats-server did not start")

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self.proc = None


@contextlib.contextmanager
def nats_server(
    folder: Path, partitions: int, prefix: str = "busenergy", extra_conf: str = ""
) -> Iterator[NatsServer]:
    server = NatsServer(folder, partitions, prefix, extra_conf)
    server.start()
    try:
        yield server
    finally:
        server.stop()


# ------------------------------------------------------------------ PostgreSQL
@contextlib.contextmanager
def pg_database(base_url: str) -> Iterator[str]:
    """A database of its own on the local server (CREATE DATABASE; dropped afterwards)."""
    name = f"be_cluster_{int(time.time())}_{secrets.token_hex(3)}"
    base = make_url(base_url)
    libpq = base.set(drivername="postgresql").render_as_string(hide_password=False)
    with psycopg.connect(libpq, autocommit=True) as conn:
        conn.execute(sql.SQL("CREATE DATABASE {}").format(sql.Identifier(name)))
    try:
        yield base.set(database=name).render_as_string(hide_password=False)
    finally:
        with psycopg.connect(libpq, autocommit=True) as conn:
            conn.execute(
                "SELECT pg_terminate_backend(pid) FROM pg_stat_activity WHERE datname = %s",
                (name,),
            )
            conn.execute(sql.SQL("DROP DATABASE IF EXISTS {}").format(sql.Identifier(name)))


def via(url: str, port: int) -> str:
    """``url`` with its host and port replaced by 127.0.0.1:``port`` (a proxy)."""
    return make_url(url).set(host="127.0.0.1", port=port).render_as_string(hide_password=False)


class TcpProxy:
    """A TCP forwarder on a fixed free port; :meth:`stop` closes it and every connection
    (the store is unreachable), :meth:`start` listens again."""

    def __init__(self, target: tuple[str, int]) -> None:
        self.target = target
        self.port = free_port()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        self._stop.clear()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()
        time.sleep(0.1)

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5)
        self._thread = None

    def _serve(self) -> None:
        lsock = socket.socket()
        lsock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        lsock.bind(("127.0.0.1", self.port))
        lsock.listen(64)
        lsock.setblocking(False)
        pairs: dict[socket.socket, socket.socket] = {}
        try:
            while not self._stop.is_set():
                ready, _, _ = select.select([lsock, *pairs], [], [], 0.05)
                for s in ready:
                    if s is lsock:
                        client, _ = lsock.accept()
                        try:
                            upstream = socket.create_connection(self.target, timeout=5)
                        except OSError:
                            client.close()
                            continue
                        pairs[client] = upstream
                        pairs[upstream] = client
                        continue
                    other = pairs.get(s)
                    try:
                        data = s.recv(65536)
                    except OSError:
                        data = b""
                    if not data or other is None:
                        for x in (s, other):
                            if x is not None:
                                pairs.pop(x, None)
                                x.close()
                        continue
                    other.sendall(data)
        finally:
            for s in list(pairs):
                s.close()
            lsock.close()


# ------------------------------------------------------------------ workers
class Worker:
    """A ``busenergy serve --group`` subprocess on a free port; its log in ``log``."""

    def __init__(self, name: str, args: list[str], log: Path) -> None:
        self.name = name
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.log = log
        self._handle = log.open("ab")
        self.proc = subprocess.Popen(
            [
                str(BUSENERGY),
                "serve",
                *args,
                "--worker-id",
                name,
                "--listen",
                f"127.0.0.1:{self.port}",
            ],
            stdout=self._handle,
            stderr=subprocess.STDOUT,
            env={**os.environ, "BUSENERGY_LOG_LEVEL": "info"},
        )

    def text(self) -> str:
        return self.log.read_text(errors="replace")

    def health(self) -> dict[str, Any]:
        r = httpx.get(f"{self.url}/healthz", timeout=5)
        out: dict[str, Any] = r.json()
        return out

    def wait_ready(self, timeout_s: float = 30.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise AssertionError(f"worker {self.name} exited:\n{self.text()}")
            if "listening on" in self.text():
                return
            time.sleep(0.05)
        raise AssertionError(f"worker {self.name} not ready:\n{self.text()}")

    def signal(self, sig: int) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)

    def stop(self, timeout_s: float = 20.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGCONT)
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self._handle.close()
        return int(self.proc.returncode)


def wait_for(
    what: str, check: Callable[[], bool], timeout_s: float = 60.0, period_s: float = 0.2
) -> None:
    deadline = time.monotonic() + timeout_s
    last: Exception | None = None
    while time.monotonic() < deadline:
        try:
            if check():
                return
        except Exception as exc:  # a server restarting: try again
            last = exc
        time.sleep(period_s)
    raise AssertionError(f"timed out waiting for {what} (last error: {last})")


def partitions_owned(workers: list[Worker]) -> list[int]:
    """Partitions owned over the live workers, with repeats when owned twice."""
    out: list[int] = []
    for w in workers:
        if w.proc.poll() is None:
            out.extend(w.health()["cluster"]["partitions"])
    return sorted(out)


# ------------------------------------------------------------------ publishing
async def publish(
    url: str,
    batches: list[TelemetryBatch],
    *,
    extra_ids: dict[int, str] | None = None,
    on_progress: Callable[[int], Any] | None = None,
    retry_s: float = 60.0,
    prefix: str = "busenergy",
) -> None:
    """Publish the batches in order into the stream (retrying while NATS is away).

    ``extra_ids[i]`` publishes batch i once more under another message id (a duplicate
    the stream cannot recognise: the worker's ordering must).
    """
    from busenergy.service.cluster.uplink import JetStreamUplink
    from busenergy.uplink.protocol import UplinkError
    from busenergy.wire import encode_batch

    up = JetStreamUplink(url.replace("nats://", "jetstream://"), ack_timeout_s=2.0, prefix=prefix)
    try:
        for i, b in enumerate(batches):
            payload = encode_batch(b)
            deadline = time.monotonic() + retry_s
            while True:
                try:
                    await up.send("telemetry", b.vehicle_id, payload)
                    if extra_ids and i in extra_ids:
                        js = await up._connection()
                        await js.publish(
                            f"{prefix}.telemetry.{b.vehicle_id}",
                            payload,
                            headers={"Nats-Msg-Id": extra_ids[i]},
                        )
                    break
                except (UplinkError, Exception):
                    if time.monotonic() > deadline:
                        raise
                    await asyncio.sleep(0.2)
            if on_progress is not None:
                r = on_progress(i)
                if asyncio.iscoroutine(r):
                    await r
    finally:
        await up.close()
