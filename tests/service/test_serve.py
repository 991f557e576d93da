"""``busenergy serve`` end to end, as a subprocess (CONTRACT.md "Live service").

Telemetry goes in over the service's own HTTP ingest (protobuf), results are read back
through the API, the stream and the store. Each test starts its own service on a free port
with a fresh copy of a store holding the base profiles; every process is stopped in a
finally (``serve_process``).
"""

from __future__ import annotations

import signal
import socket
import subprocess
import time
from pathlib import Path

import httpx
import pytest
from google.transit import gtfs_realtime_pb2

from busenergy.store import open_store
from tests.service.conftest import (
    BUSENERGY,
    batches_of,
    build_profiles,
    post_batches,
    serve_process,
)
from tests.service.sse import Reader


@pytest.fixture(scope="module")
def bus1(live_day):
    return batches_of(live_day)


def serve_args(routes_file: Path, store: str, *extra: str) -> list[str]:
    return ["--routes", str(routes_file), "--store", store, "--listen", "127.0.0.1:0", *extra]


def wait_for(predicate, timeout_s: float, what: str, step_s: float = 0.05):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        got = predicate()
        if got:
            return got
        time.sleep(step_s)
    raise AssertionError(f"{what} not within {timeout_s} s")


async def test_serve_ingest_stream_queries_and_feeds(routes_file, sqlite_store, tmp_path, bus1):
    half = len(bus1) // 4
    with serve_process(
        serve_args(routes_file, str(sqlite_store), "--keepalive", "0.5"), tmp_path / "serve.log"
    ) as sp:
        url = sp.wait_ready()
        with httpx.Client(base_url=url, timeout=10) as client:
            assert post_batches(client, bus1[:half]) == ["accepted"] * half
            v = client.get("/api/vehicles/bus1").json()
            assert (v["state"], v["route_id"]) == ("on_trip", "T-A")
            assert v["projected_kwh"] > 0 and v["trip"]
            assert client.get("/api/vehicles/nobody").status_code == 404
            health = client.get("/healthz").json()
            assert health["status"] == "ok"
            assert health["samples_received"] == health["samples_processed"] > 0
            assert "busenergy_samples_processed_total" in client.get("/metrics").text
            assert "/api/stream" in client.get("/openapi.json").json()["paths"]
            feed = gtfs_realtime_pb2.FeedMessage()
            feed.ParseFromString(client.get("/gtfs-rt/vehicle-positions").content)
            assert [e.vehicle.vehicle.id for e in feed.entity] == ["bus1"]
        async with (
            httpx.AsyncClient(base_url=url, timeout=10) as aclient,
            aclient.stream("GET", "/api/stream", params={"vehicle_id": "bus1"}) as r,
        ):
            reader = Reader(r)
            [snap] = await reader.events(1)
            assert snap.event == "prediction" and snap.json()["trip"] == v["trip"]
            async with httpx.AsyncClient(base_url=url, timeout=10) as poster:
                from busenergy.wire import encode_batch

                for b in bus1[half:]:
                    resp = await poster.post(
                        "/api/telemetry",
                        content=encode_batch(b),
                        headers={"content-type": "application/x-protobuf"},
                    )
                    assert resp.status_code == 202
            kinds: list[str] = []
            while kinds.count("trip") < 2:
                f = await reader.next(10.0)
                if f.comment is None and f.data:
                    kinds.append(f.event)
            last_id = int(f.id)
            assert kinds.count("prediction") > 100
        # resume after the last id seen: nothing missed, only keep-alives
        async with (
            httpx.AsyncClient(base_url=url, timeout=10) as aclient,
            aclient.stream("GET", "/api/stream", headers={"Last-Event-ID": str(last_id)}) as r,
        ):
            frames = await Reader(r).until_comment("keep-alive", timeout_s=3.0)
            assert all(f.data == "" for f in frames)
        with httpx.Client(base_url=url, timeout=10) as client:
            trips = client.get("/api/trips", params={"vehicle_id": "bus1"}).json()
            assert [(t["route_id"], t["status"]) for t in trips] == [
                ("T-A", "complete"),
                ("T-B", "complete"),
            ]
        assert sp.terminate() == 0
    log = sp.text()
    assert "new vehicle bus1" in log
    assert log.count("complete: vehicle bus1") == 2
    assert "stopped (SIGTERM)" in log


async def test_bus_going_silent_is_stale_within_seconds_and_comes_back_clean(
    routes_file, sqlite_store, tmp_path, bus1
):
    half = len(bus1) // 4
    with serve_process(
        serve_args(routes_file, str(sqlite_store), "--stale-after", "1"), tmp_path / "serve.log"
    ) as sp:
        url = sp.wait_ready()
        with httpx.Client(base_url=url, timeout=10) as client:
            post_batches(client, bus1[:half])
            assert client.get("/api/vehicles/bus1").json()["stale"] is False
            t0 = time.monotonic()
            wait_for(
                lambda: client.get("/api/vehicles/bus1").json()["stale"],
                timeout_s=5.0,
                what="stale: true",
            )
            assert time.monotonic() - t0 < 3.0
            assert client.get("/healthz").json()["vehicles_stale"] == 1
            wait_for(lambda: "bus1 silent" in sp.text(), 3.0, "the stale log line")
            # the bus comes back where it left off: fresh at once, the trip goes on
            post_batches(client, bus1[half : half + 1])
            v = client.get("/api/vehicles/bus1").json()
            assert v["stale"] is False and v["state"] == "on_trip"
            post_batches(client, bus1[half + 1 :])
            trips = client.get("/api/trips").json()
            assert [t["status"] for t in trips] == ["complete", "complete"]
            assert "gap" not in trips[0]["flags"]
            wait_for(lambda: "bus1 is back" in sp.text(), 3.0, "the back log line")
        assert sp.terminate() == 0


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_mid_trip_exits_0_and_stores_the_running_trip_as_abandoned(
    routes_file, sqlite_store, tmp_path, bus1, sig
):
    half = len(bus1) // 4
    with serve_process(serve_args(routes_file, str(sqlite_store)), tmp_path / "serve.log") as sp:
        url = sp.wait_ready()
        with httpx.Client(base_url=url, timeout=10) as client:
            post_batches(client, bus1[:half])
            running = client.get("/api/vehicles/bus1").json()
            assert running["state"] == "on_trip"
        assert sp.terminate(sig) == 0, sp.text()
    with open_store(str(sqlite_store)) as store:
        [trip] = store.list_trips()
    assert (trip.vehicle_id, trip.route_id, trip.trip) == ("bus1", "T-A", running["trip"])
    assert trip.status == "abandoned" and "stream_ended" in trip.flags
    # its data so far is kept: distance and energy up to the last sample sent
    assert trip.distance_m == pytest.approx(running["distance"], rel=0.02)
    assert trip.measured_kwh == pytest.approx(running["measured_kwh"], rel=0.02)
    assert trip.n_samples > 100
    log = sp.text()
    assert f"running trip {trip.trip} of vehicle bus1 stored as abandoned" in log
    assert f"stopped ({sig.name})" in log


@pytest.mark.postgres
def test_serve_on_postgresql_stores_trips_there(
    routes_file, routes, history_day, pg_url, tmp_path, bus1
):
    with open_store(pg_url) as store:
        build_profiles(store, routes, history_day)
    with serve_process(serve_args(routes_file, pg_url), tmp_path / "serve.log") as sp:
        url = sp.wait_ready()
        with httpx.Client(base_url=url, timeout=10) as client:
            post_batches(client, bus1)
            api_trips = client.get("/api/trips").json()
        assert sp.terminate() == 0, sp.text()
    assert "PostgreSQL" in sp.text() or "postgresql" in sp.text()
    with open_store(pg_url) as store:
        stored = store.list_trips()
    assert [(t.route_id, t.status) for t in stored] == [("T-A", "complete"), ("T-B", "complete")]
    assert [t["trip"] for t in api_trips] == [t.trip for t in stored]


def run_cli(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(BUSENERGY), "serve", *args], capture_output=True, text=True, timeout=60, env=env
    )


def test_bad_input_is_one_line_and_exit_2(routes_file, tmp_path):
    store = str(tmp_path / "s.db")
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen(1)
        port = taken.getsockname()[1]
        cases = {
            "missing routes": (
                ["--routes", str(tmp_path / "none.toml"), "--store", store],
                "none.toml",
            ),
            "listen": (["--routes", str(routes_file), "--listen", "localhost"], "HOST:PORT"),
            "stale": (["--routes", str(routes_file), "--stale-after", "0"], "stale_after_s"),
            "port taken": (
                ["--routes", str(routes_file), "--store", store, "--listen", f"127.0.0.1:{port}"],
                f"cannot listen on http://127.0.0.1:{port}",
            ),
        }
        procs = {
            name: subprocess.Popen(
                [
                    str(BUSENERGY),
                    "serve",
                    *args,
                    *([] if "--store" in args else ["--store", store]),
                ],
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
            for name, (args, _) in cases.items()
        }
        try:
            done = {name: p.communicate(timeout=60) for name, p in procs.items()}
        finally:
            for p in procs.values():
                if p.poll() is None:
                    p.kill()
                    p.wait(5)
    for name, (_, match) in cases.items():
        _, stderr = done[name]
        assert procs[name].returncode == 2, (name, stderr)
        assert stderr.startswith("busenergy: error: ") and stderr.count("\n") == 1, (name, stderr)
        assert match in stderr, (name, stderr)


def test_settings_come_from_the_environment(routes_file, sqlite_store, tmp_path):
    import os

    env = {
        "BUSENERGY_ROUTES": str(routes_file),
        "BUSENERGY_STORE": str(sqlite_store),
        "BUSENERGY_LISTEN": "127.0.0.1:0",
        "BUSENERGY_STALE_AFTER": "-1",
    }
    bad = run_cli(env={**os.environ, **env})
    assert bad.returncode == 2 and "stale_after_s must be > 0 s, got -1.0" in bad.stderr
    env["BUSENERGY_STALE_AFTER"] = "2"
    with serve_process([], tmp_path / "serve.log", env=env) as sp:
        sp.wait_ready()
        assert sp.url.startswith("http://127.0.0.1:")
        assert sp.terminate() == 0
