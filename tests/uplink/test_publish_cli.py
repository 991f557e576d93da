"""``busenergy publish`` as a user runs it: one clear line and exit 2 when nothing answers."""

from __future__ import annotations

import subprocess

import pytest

from busenergy.telemetry import write_telemetry
from tests.service.conftest import BUSENERGY
from tests.uplink.brokers import free_port
from tests.uplink.cases import day_of


@pytest.fixture(scope="module")
def csv(tmp_path_factory):
    return write_telemetry(
        day_of("bus7", n_trips=1).head(50), tmp_path_factory.mktemp("p") / "d.csv"
    )


def publish(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(BUSENERGY), "publish", *args], capture_output=True, text=True, timeout=60, check=False
    )


@pytest.mark.parametrize(
    ("scheme", "detail"),
    [
        ("http", "cannot reach http://127.0.0.1:{port}"),
        ("nats", "cannot connect to NATS at nats://127.0.0.1:{port}"),
        ("mqtt", "cannot connect to the MQTT broker at mqtt://127.0.0.1:{port}"),
    ],
)
def test_unreachable_service_exits_2_with_one_line(csv, scheme, detail):
    port = free_port()
    url = f"{scheme}://127.0.0.1:{port}"
    done = publish("--to", url, "--speed", "0", "--timeout", "1", str(csv))
    assert done.returncode == 2, done.stderr
    errors = [line for line in done.stderr.splitlines() if line.startswith("busenergy: error:")]
    assert len(errors) == 1, done.stderr
    line = errors[0]
    assert f"nothing acknowledged by {url} for 1 s" in line
    assert detail.format(port=port) in line
    assert "check that" in line
    assert done.stdout == ""


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["--to", "ftp://x"], "give the service's http://HOST:PORT"),
        (["--to", "http://127.0.0.1:9", "--speed", "-1"], "speed must be >= 0"),
        (["--to", "http://127.0.0.1:9", "--decimals", "fine"], "decimals must be one of"),
    ],
)
def test_bad_options_exit_2(csv, args, match):
    done = publish(*args, str(csv))
    assert done.returncode == 2
    assert done.stderr.startswith("busenergy: error:") and match in done.stderr


def test_missing_file_exits_2(tmp_path):
    done = publish("--to", "http://127.0.0.1:9", str(tmp_path / "none.csv"))
    assert done.returncode == 2
    assert "busenergy: error:" in done.stderr
