"""Brokers for the transport tests: the machine's shared ones, and private ones for faults.

The shared NATS (127.0.0.1:4222, JetStream) and Mosquitto (127.0.0.1:1883) are used as they
are and never stopped or reconfigured. A test that needs a broker to go away starts its own
``nats-server`` / ``mosquitto`` on a free port with its own config and data folder in
``tmp_path`` (:class:`PrivateNats`, :class:`PrivateMosquitto`), restarts it on the same port,
and always stops it (``with`` block).

Shared brokers carry other engineers' traffic too, so every test uses vehicle ids of its own
(:func:`unique_vehicle`) and every run its own subject prefix (:data:`RUN_PREFIX`, also set
as ``BUSENERGY_SUBJECT_PREFIX`` for the commands the tests start): another run's service
subscribed to ``busenergy.telemetry.*`` would otherwise answer this run's requests.
"""

from __future__ import annotations

import contextlib
import secrets
import shutil
import socket
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

#: This test run's subject/topic prefix on the brokers (``<prefix>.telemetry.<vehicle>``).
RUN_PREFIX = f"bt{secrets.token_hex(5)}"

SHARED_NATS = "nats://127.0.0.1:4222"
SHARED_MQTT = "mqtt://127.0.0.1:1883"


def free_port() -> int:
    """A TCP port of 127.0.0.1 free right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def unique_vehicle(prefix: str = "bus") -> str:
    """A vehicle id no other test (or engineer) uses on the shared brokers."""
    return f"{prefix}-{secrets.token_hex(4)}"


def port_open(port: int, host: str = "127.0.0.1") -> bool:
    with socket.socket() as s:
        s.settimeout(0.2)
        return s.connect_ex((host, port)) == 0


def require_shared(port: int, name: str) -> None:
    """Skip (with the reason) when a shared broker is not running."""
    if not port_open(port):
        pytest.skip(f"the machine's {name} is not running on 127.0.0.1:{port}")


def _wait_port(
    port: int, proc: subprocess.Popen[bytes], log: Path, timeout_s: float = 10.0
) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise AssertionError(f"broker exited with {proc.returncode}:\n{log.read_text()}")
        if port_open(port):
            return
        time.sleep(0.02)
    raise AssertionError(f"broker not listening on {port} after {timeout_s} s:\n{log.read_text()}")


class _Private:
    """A broker process of the test's own, restartable on its port."""

    name = "broker"

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.port = free_port()
        self.proc: subprocess.Popen[bytes] | None = None
        self.log = folder / f"{self.name}.log"
        self.starts = 0

    def command(self) -> list[str]:
        raise NotImplementedError

    def start(self) -> None:
        exe = self.command()[0]
        if shutil.which(exe) is None:
            pytest.skip(f"{exe} is not installed")
        handle = self.log.open("ab")
        self.proc = subprocess.Popen(self.command(), stdout=handle, stderr=subprocess.STDOUT)
        handle.close()
        self.starts += 1
        _wait_port(self.port, self.proc, self.log)

    def stop(self, kill: bool = True) -> None:
        """Stop the broker (SIGKILL by default: a crash, no goodbye to the clients)."""
        proc, self.proc = self.proc, None
        if proc is None or proc.poll() is not None:
            return
        if kill:
            proc.kill()
        else:
            proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
        deadline = time.monotonic() + 5
        while port_open(self.port) and time.monotonic() < deadline:
            time.sleep(0.02)

    def restart(self, down_s: float = 0.5) -> None:
        """Crash the broker, stay down ``down_s``, start it again on the same port."""
        self.stop()
        time.sleep(down_s)
        self.start()


class PrivateNats(_Private):
    """``nats-server -js`` of the test's own (JetStream data in the test's folder)."""

    name = "nats-server"

    @property
    def url(self) -> str:
        return f"nats://127.0.0.1:{self.port}"

    def command(self) -> list[str]:
        return [
            "nats-server",
            "-a",
            "127.0.0.1",
            "-p",
            str(self.port),
            "-js",
            "-sd",
            str(self.folder / "jetstream"),
        ]


class PrivateMosquitto(_Private):
    """``mosquitto`` of the test's own, with a config file in the test's folder."""

    name = "mosquitto"

    @property
    def url(self) -> str:
        return f"mqtt://127.0.0.1:{self.port}"

    def command(self) -> list[str]:
        conf = self.folder / "mosquitto.conf"
        conf.write_text(
            f"listener {self.port} 127.0.0.1\n"
            "allow_anonymous true\n"
            "persistence false\n"
            "set_tcp_nodelay true\n"
        )
        return ["mosquitto", "-c", str(conf)]


@contextlib.contextmanager
def private_broker(kind: str, folder: Path) -> Iterator[PrivateNats | PrivateMosquitto]:
    """A running private ``nats`` or ``mqtt`` broker, always stopped at the end."""
    folder.mkdir(parents=True, exist_ok=True)
    broker: PrivateNats | PrivateMosquitto = (
        PrivateNats(folder) if kind == "nats" else PrivateMosquitto(folder)
    )
    broker.start()
    try:
        yield broker
    finally:
        broker.stop()
