"""The bus side and the fleet service together, over a real broker that goes away mid-day.

``busenergy onboard --mode forward`` sends a bus day (a CSV source replayed fast) through its
disk queue to a private ``nats-server``; ``busenergy serve --nats`` takes it from there. The
broker is killed for a few seconds while the bus drives and started again on the same port.
The agent keeps its batches on disk meanwhile and sends the backlog, in order, when the link
returns (issue 6: "the on-board agent's outage and backlog"). Afterwards the service has
processed every sample once, set nothing aside as late, and stored the trips that
``busenergy replay`` finds in the same file, with the same measured energies to the wire's
sensor resolution (the agent sends at the sensors' decimals: 0.01 V and A).
"""

from __future__ import annotations

import re
import shutil
import subprocess
import time

import httpx
import pytest

from busenergy.store import open_store
from tests.service.conftest import BUSENERGY, serve_process
from tests.uplink.brokers import PrivateNats, unique_vehicle
from tests.uplink.cases import day_of

pytestmark = pytest.mark.slow


def _health(url: str) -> dict:
    return httpx.get(f"{url}/healthz", timeout=10).json()


def test_forwarding_bus_survives_a_broker_outage(tmp_path, profiled_sqlite, routes_file):
    vid = unique_vehicle()
    day = day_of(vid, n_trips=2)
    csv = tmp_path / "day.csv"
    day.to_csv(csv, index=False)
    live_store = tmp_path / "live.sqlite"
    replay_store = tmp_path / "replay.sqlite"
    shutil.copy(profiled_sqlite, live_store)
    shutil.copy(profiled_sqlite, replay_store)
    duration_s = float(day["time"].iloc[-1] - day["time"].iloc[0])
    speed = duration_s / 20.0  # the day in about 20 s

    nats = PrivateNats(tmp_path)
    nats.start()
    try:
        args = ["--routes", str(routes_file), "--store", str(live_store)]
        args += ["--listen", "127.0.0.1:0", "--nats", nats.url]
        with serve_process(args, tmp_path / "serve.log") as serve:
            url = serve.wait_ready()
            onboard_log = (tmp_path / "onboard.log").open("wb")
            agent = subprocess.Popen(
                [
                    str(BUSENERGY),
                    "onboard",
                    "--to",
                    nats.url,
                    "--vehicle-id",
                    vid,
                    "--mode",
                    "forward",
                    "--csv",
                    str(csv),
                    "--speed",
                    f"{speed:.3f}",
                    "--queue",
                    str(tmp_path / "queue.sqlite"),
                ],
                stdout=onboard_log,
                stderr=subprocess.STDOUT,
            )
            try:
                # the broker dies while the bus is on its first trip, for 4 s
                time.sleep(6.0)
                before = _health(url)["samples_processed"]
                assert 0 < before < len(day), "the outage must fall inside the day"
                nats.stop(kill=True)
                time.sleep(4.0)
                nats.start()
                assert agent.wait(120) == 0, (tmp_path / "onboard.log").read_text()
                summary = (tmp_path / "onboard.log").read_text()
                retried = re.search(r"(\d+) retried, 0 dropped", summary)
                assert retried and int(retried.group(1)) > 0, summary  # the outage was felt
            finally:
                if agent.poll() is None:
                    agent.kill()
                onboard_log.close()
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline:
                health = _health(url)
                if health["samples_processed"] >= len(day):
                    break
                time.sleep(0.2)
            assert health["samples_processed"] == len(day), (health, serve.text())
            assert health["batches"]["late"] == 0, health
            assert serve.terminate() == 0, serve.text()
    finally:
        nats.stop()

    replayed = subprocess.run(
        [
            str(BUSENERGY),
            "replay",
            "--routes",
            str(routes_file),
            "--store",
            str(replay_store),
            "--out",
            str(tmp_path / "predictions.csv"),
            str(csv),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert replayed.returncode == 0, replayed.stderr
    with open_store(str(live_store)) as st:
        live = [t for t in st.list_trips() if t.vehicle_id == vid]
    with open_store(str(replay_store)) as st:
        want = [t for t in st.list_trips() if t.vehicle_id == vid]
    assert len(want) == 2
    assert [(t.route_id, t.status) for t in live] == [(t.route_id, t.status) for t in want]
    for got, ref in zip(live, want, strict=True):
        assert got.start_time == pytest.approx(ref.start_time, abs=0.11)
        assert got.measured_kwh == pytest.approx(ref.measured_kwh, rel=1e-3)
