"""A group of workers as real processes: the whole fleet on every worker's stream, a
dead letter sent once across a takeover, a profile update missed while disconnected,
and a server mapping that does not match ``--partitions``.

Each test runs its own nats-server (the group's mapping, 4 partitions) and PostgreSQL
database; buses are named so that each worker owns one (partition ``n`` belongs to
worker ``n mod 2`` by name).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import signal
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import pandas as pd
import pytest

from busenergy.routes import RouteSet, write_routes
from busenergy.service.cluster.settings import server_partition
from busenergy.store import open_store
from tests.service.cluster.harness import (
    NATS_SERVER,
    NatsServer,
    TcpProxy,
    Worker,
    nats_server,
    partitions_owned,
    pg_database,
    publish,
    wait_for,
)
from tests.service.conftest import LENGTH_M, T0_S, batches_of, build_profiles
from tests.service.sse import frames
from tests.synth import make_day

pytestmark = [
    pytest.mark.postgres,
    pytest.mark.slow,
    pytest.mark.skipif(NATS_SERVER is None, reason="nats-server is not installed"),
]

PARTITIONS = 4


def bus_of(worker: int, k0: int = 0) -> str:
    """A vehicle id whose partition the ``worker``-th worker (by name) owns."""
    k = k0
    while server_partition(PARTITIONS, f"bus{k}") % 2 != worker:
        k += 1
    return f"bus{k}"


BUS0 = bus_of(0)  # on w0
BUS1 = bus_of(1)  # on w1


@dataclass
class Group:
    db_url: str
    nats: NatsServer
    workers: list[Worker]

    def stored(self, vid: str) -> list[Any]:
        with open_store(self.db_url) as s:
            return sorted(
                (t for t in s.list_trips() if t.vehicle_id == vid), key=lambda t: t.start_time
            )


@contextlib.contextmanager
def group(
    tmp: Path,
    pg_base_url: str,
    routes: RouteSet,
    history_day: pd.DataFrame,
    args: tuple[str, ...] = (),
    nats_urls: tuple[str | None, str | None] = (None, None),
    nats: NatsServer | None = None,
) -> Iterator[Group]:
    """Two workers w0, w1 (``nats_urls[k]``: worker k's NATS URL instead of the server's)."""
    routes_file = tmp / "routes.toml"
    write_routes(routes, routes_file)
    with contextlib.ExitStack() as stack:
        db_url = stack.enter_context(pg_database(pg_base_url))
        if nats is None:
            nats = stack.enter_context(nats_server(tmp, PARTITIONS))
        with open_store(db_url) as store:
            build_profiles(store, routes, history_day)
        workers = []
        for k in range(2):
            cmd = [
                "--routes",
                str(routes_file),
                "--store",
                db_url,
                "--nats",
                nats_urls[k] or nats.url,
                "--group",
                "g",
                "--partitions",
                str(PARTITIONS),
                "--checkpoint-interval",
                "0.5",
                "--subject-prefix",
                "busenergy",
                *args,
            ]
            workers.append(Worker(f"w{k}", cmd, tmp / f"w{k}.log"))
        try:
            for w in workers:
                w.wait_ready()
            wait_for(
                "every partition owned once, 2 by each worker",
                lambda: (
                    partitions_owned(workers) == list(range(PARTITIONS))
                    and all(len(w.health()["cluster"]["partitions"]) == 2 for w in workers)
                ),
                timeout_s=40,
            )
            yield Group(db_url, nats, workers)
        finally:
            for w in workers:
                w.stop()


def day(vid: str, k: int, n_trips: int = 2) -> pd.DataFrame:
    return make_day(
        vehicle_id=vid,
        n_trips=n_trips,
        t0=T0_S + 3600.0 * k,
        length_m=LENGTH_M,
        seed=30 + k,
        layover_s=30.0,
    )


async def _stream(url: str, query: str, want: set[tuple[str, str]], timeout_s: float) -> set:
    """(kind, vehicle) pairs seen on ``url``'s /api/stream (from the ring's start) until
    ``want`` is covered or ``timeout_s`` passed."""
    seen: set[tuple[str, str]] = set()

    async def read() -> None:
        async with httpx.AsyncClient(timeout=None) as client:
            async with client.stream("GET", f"{url}/api/stream?last_event_id=0&{query}") as r:
                assert r.status_code == 200
                async for f in frames(r):
                    if f.comment is None and f.data:
                        seen.add((f.event, json.loads(f.data)["vehicle_id"]))
                        if want <= seen:
                            return

    with contextlib.suppress(TimeoutError):
        await asyncio.wait_for(read(), timeout_s)
    return seen


def test_every_workers_stream_shows_the_whole_fleet(tmp_path, pg_base_url, routes, history_day):
    """w0 owns one bus and w1 the other: each worker's /api/stream, open while they run,
    has the predictions and trip events of both. A worker takes in the others' events
    only while it has a stream client."""
    import threading

    want = {(kind, vid) for kind in ("prediction", "trip") for vid in (BUS0, BUS1)}
    with group(tmp_path, pg_base_url, routes, history_day, ("--lease", "4")) as g:
        assert not any(w.health()["cluster"]["fan_in"] for w in g.workers)  # no client yet
        seen: dict[str, set[tuple[str, str]]] = {}

        def read(w: Worker) -> None:
            seen[w.name] = asyncio.run(_stream(w.url, "interval=30", want, 150.0))

        readers = [threading.Thread(target=read, args=(w,), daemon=True) for w in g.workers]
        for t in readers:
            t.start()
        wait_for(
            "both workers taking in the group's events",
            lambda: all(w.health()["cluster"]["fan_in"] for w in g.workers),
            timeout_s=20,
        )
        for k, vid in enumerate((BUS0, BUS1)):
            asyncio.run(publish(g.nats.url, batches_of(day(vid, k), boot_id=f"boot-{vid}")))
        for vid in (BUS0, BUS1):
            wait_for(f"{vid}'s trips", lambda vid=vid: len(g.stored(vid)) >= 2, timeout_s=90)
        owners = {w.name: w.health()["cluster"]["vehicles"] for w in g.workers}
        for t in readers:
            t.join(60)
        health = [w.health()["cluster"] for w in g.workers]
        wait_for(  # the clients gone, the subscriptions too
            "the events unsubscribed",
            lambda: not any(w.health()["cluster"]["fan_in"] for w in g.workers),
            timeout_s=20,
        )
    assert owners == {"w0": 1, "w1": 1}  # each worker runs one bus itself
    for name in ("w0", "w1"):
        assert want <= seen[name], (name, sorted(seen[name]))
    assert all(h["remote_events"] > 0 and h["bad_events"] == 0 for h in health)


def test_a_dead_letter_is_sent_once_across_a_takeover(
    tmp_path, pg_base_url, routes, history_day
):
    """A bad message refused (and terminated) by w0 while earlier messages of its partition
    wait for their checkpoint; w0 is killed; w1 takes the partition over and is handed the
    bad message again: it terminates it without a second dead letter."""
    import nats as nats_py

    from busenergy.wire import encode_batch

    args = ("--lease", "3", "--checkpoint-interval", "20", "--checkpoint-every", "100000")
    bs = batches_of(day(BUS0, 0), boot_id=f"boot-{BUS0}")[:20]
    with group(tmp_path, pg_base_url, routes, history_day, args) as g:
        w0, w1 = g.workers
        letters: list[str] = []

        async def scenario() -> dict[str, Any]:
            nc = await nats_py.connect(g.nats.url)
            try:

                async def on_letter(msg: Any) -> None:
                    letters.append(msg.subject)

                await nc.subscribe("busenergy.deadletter.>", cb=on_letter)
                await nc.flush()
                await publish(g.nats.url, bs)
                wait_for("w0 holds 20 unacked", lambda: w0.health()["cluster"]["unacked"] >= 20)
                js = nc.jetstream()
                await js.publish(
                    f"busenergy.telemetry.{BUS0}",
                    encode_batch(batches_of(day(BUS1, 1))[3]),  # another bus's batch
                    headers={"Nats-Msg-Id": "hostile-1"},
                )
                deadline = time.monotonic() + 15
                while not letters and time.monotonic() < deadline:
                    await asyncio.sleep(0.1)
                assert len(letters) == 1, "w0 sent no dead letter"
                assert w0.health()["cluster"]["unacked"] >= 20  # nothing checkpointed
                w0.signal(signal.SIGKILL)
                w0.proc.wait(5)
                deadline = time.monotonic() + 40
                while time.monotonic() < deadline:
                    h = w1.health()["cluster"]
                    if h["partitions"] == list(range(PARTITIONS)) and h["messages"] >= 21:
                        break
                    await asyncio.sleep(0.2)
                await asyncio.sleep(2.0)  # a second letter would be out by now
                out: dict[str, Any] = w1.health()["cluster"]
                return out
            finally:
                await nc.close()

        h1 = asyncio.run(scenario())
    assert h1["partitions"] == list(range(PARTITIONS))
    assert h1["messages"] >= 21 and h1["restores"] == 0  # all replayed: no checkpoint
    assert h1["dead_letters_again"] == 1 and h1["dead_letters"] == 0
    assert letters == ["busenergy.deadletter.wrong_vehicle"]


def test_a_profile_update_missed_while_disconnected_is_used(
    tmp_path, pg_base_url, routes, history_day
):
    """w1 runs BUS1's T-A trip (caching T-A's base profile), loses NATS; meanwhile w0's
    BUS0 ends a T-A trip and updates T-A's profile (the group's message is lost for w1).
    After w1 is back, BUS1's next T-A trip uses the updated profile."""
    with contextlib.ExitStack() as stack:
        nats = stack.enter_context(nats_server(tmp_path, PARTITIONS))
        proxy = TcpProxy(("127.0.0.1", nats.port))
        proxy.start()
        stack.callback(proxy.stop)
        via = f"nats://127.0.0.1:{proxy.port}"
        g = stack.enter_context(
            group(
                tmp_path,
                pg_base_url,
                routes,
                history_day,
                ("--lease", "30"),
                nats_urls=(None, via),
                nats=nats,
            )
        )
        w1 = g.workers[1]
        frame1 = day(BUS1, 1, n_trips=3)  # T-A, T-B, T-A
        bs1 = batches_of(frame1, boot_id=f"boot-{BUS1}")
        route = frame1["route_id"].to_numpy()
        first_end = int((route != route[0]).argmax())  # first sample of the second trip
        cut = int(first_end / 10) + 60  # one-second batches of 10 Hz samples
        asyncio.run(publish(nats.url, bs1[:cut]))
        wait_for(f"{BUS1}'s first trip", lambda: len(g.stored(BUS1)) >= 1, timeout_s=90)
        assert g.stored(BUS1)[0].route_id == route[0] == "T-A"

        proxy.stop()  # w1 loses NATS
        wait_for(
            "w1 to notice",
            lambda: "not connected to NATS" in w1.health()["cluster"]["reasons"],
            timeout_s=20,
        )
        asyncio.run(publish(nats.url, batches_of(day(BUS0, 0), boot_id=f"boot-{BUS0}")))

        def updated() -> bool:
            with open_store(g.db_url) as s:
                return any(p.route_id == "T-A" and p.kind == "updated" for p in s.list_profiles())

        wait_for("T-A's profile updated by w0", updated, timeout_s=90)
        proxy.start()
        wait_for(
            "w1 back on NATS",
            lambda: not w1.health()["cluster"]["reasons"],
            timeout_s=30,
        )
        asyncio.run(publish(nats.url, bs1[cut:]))
        wait_for(f"{BUS1}'s three trips", lambda: len(g.stored(BUS1)) >= 3, timeout_s=90)
        trips = g.stored(BUS1)
        health = w1.health()["cluster"]
    assert [t.route_id for t in trips] == ["T-A", "T-B", "T-A"]
    assert trips[0].profile == "base"
    assert trips[2].profile == "updated"
    assert health["profile_resets"] >= 1 and health["vehicles"] == 1


def _refused(tmp: Path, nats: NatsServer, pg_base_url: str, routes: RouteSet, n: int) -> str:
    routes_file = tmp / "routes.toml"
    write_routes(routes, routes_file)
    with pg_database(pg_base_url) as db_url:
        w = Worker(
            "w0",
            [
                "--routes",
                str(routes_file),
                "--store",
                db_url,
                "--nats",
                nats.url,
                "--group",
                "g",
                "--partitions",
                str(n),
                "--subject-prefix",
                "busenergy",
            ],
            tmp / f"refused-{n}.log",
        )
        try:
            rc = w.proc.wait(60)
        finally:
            w.stop()
    text = w.text()
    assert rc != 0, text
    assert "listening on" not in text
    return text


def test_partitions_other_than_the_servers_mapping_are_refused(tmp_path, pg_base_url, routes):
    """A worker started with --partitions 8 on a server mapping to 4, or on a server
    without the mapping, refuses to start and says what to change; the probes are gone
    from the stream."""
    import nats as nats_py

    with nats_server(tmp_path, PARTITIONS) as nats:
        text = _refused(tmp_path, nats, pg_base_url, routes, 8)

        async def left() -> int:
            nc = await nats_py.connect(nats.url)
            try:
                info = await nc.jetstream().stream_info("BUSENERGY_TELEMETRY")
                return int(info.state.messages)
            finally:
                await nc.close()

        messages = asyncio.run(left())
    assert "maps busenergy.telemetry.<vehicle_id> to 4 partitions" in text, text[-2000:]
    assert "--partitions 8" in text and "--partitions 4" in text
    assert messages == 0

    bare = tmp_path / "bare"
    bare.mkdir()
    server = NatsServer(bare, PARTITIONS)
    server.conf.write_text(server.conf.read_text().split("mappings")[0])
    server.start()
    try:
        text = _refused(bare, server, pg_base_url, routes, PARTITIONS)
    finally:
        server.stop()
    assert "does not map busenergy.telemetry.<vehicle_id> to partitions" in text, text[-2000:]
