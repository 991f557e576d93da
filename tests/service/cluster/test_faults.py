"""A group of ``busenergy serve --group`` workers under faults, with real processes.

Each test runs the same small fleet (two buses of tests/synth.py, each a day of T-A/T-B
trips at 10 Hz, published bus after bus so that the profile updates have one order) through
two workers, a nats-server of its own (JetStream file storage in tmp_path, the group's
mapping, 4 partitions) and a PostgreSQL database of its own, once without a fault (the
module's baseline) and once with one: a worker SIGKILLed mid-trip, the NATS server
restarted mid-run, PostgreSQL unreachable for a while, duplicated / reordered /
redelivered messages, a worker stopped (SIGSTOP) past its lease. In each, every stored
trip (energy, projection, every field but the trip id) and every profile (route, kind,
trip count, checksum) equals the baseline's, no trip is lost or stored twice, and no
partition is ever owned twice.
"""

from __future__ import annotations

import asyncio
import math
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import pandas as pd
import pytest

from busenergy.records import TelemetryBatch
from busenergy.routes import RouteSet
from busenergy.service.cluster.settings import server_partition
from busenergy.store import open_store
from tests.service.cluster.harness import (
    NATS_SERVER,
    TcpProxy,
    Worker,
    nats_server,
    partitions_owned,
    pg_database,
    publish,
    via,
    wait_for,
)
from tests.service.conftest import LENGTH_M, T0_S, batches_of, build_profiles
from tests.synth import make_day

pytestmark = [
    pytest.mark.postgres,
    pytest.mark.slow,
    pytest.mark.skipif(NATS_SERVER is None, reason="nats-server is not installed"),
]

PARTITIONS = 4
BUSES = ("bus1", "bus2")
N_TRIPS = 2


@pytest.fixture(scope="module")
def days() -> dict[str, pd.DataFrame]:
    """Each bus's day: 2 trips (T-A, T-B) of 1 km at 10 Hz."""
    return {
        vid: make_day(
            vehicle_id=vid,
            n_trips=N_TRIPS,
            t0=T0_S + 3600.0 * k,
            length_m=LENGTH_M,
            seed=20 + k,
            layover_s=30.0,
        )
        for k, vid in enumerate(BUSES)
    }


@dataclass
class Run:
    """What a run leaves in the store, and what happened on the way."""

    trips: dict[tuple[str, float], tuple[Any, ...]]
    trip_rows: int
    profiles: list[tuple[Any, ...]]
    health: list[dict[str, Any]] = field(default_factory=list)
    double_owned: int = 0


@dataclass
class Ctx:
    """The run's parts a fault acts on."""

    tmp: Path
    nats: Any
    workers: list[Worker]
    proxy: TcpProxy
    vehicle: str = ""
    double_owned: int = 0
    notes: dict[str, Any] = field(default_factory=dict)

    def owner_of_active(self) -> Worker:
        """The live worker that has vehicles now (one bus is active at a time)."""
        for w in self.workers:
            if w.proc.poll() is None and w.health()["cluster"]["vehicles"] > 0:
                return w
        raise AssertionError("no worker has a vehicle")


Fault = Callable[[Ctx, int, int], Any]


def _trip_key(t: Any) -> tuple[str, float]:
    return (t.vehicle_id, t.start_time)


def _trip_value(t: Any) -> tuple[Any, ...]:
    flags = ";".join(f for f in t.flags.split(";") if f and f != "already_stored")
    return (
        t.route_id,
        t.end_time,
        t.distance_m,
        t.measured_kwh,
        t.normative_kwh,
        t.final_projected_kwh,
        t.profile,
        t.status,
        t.mass_kg,
        t.aux_gain,
        t.n_samples,
        flags,
    )


def run_group(
    tmp: Path,
    pg_base_url: str,
    routes_file: Path,
    routes: RouteSet,
    history_day: pd.DataFrame,
    days: dict[str, pd.DataFrame],
    fault: Fault | None = None,
    *,
    worker_args: tuple[str, ...] = (),
    batches: Callable[[str, list[TelemetryBatch]], list[TelemetryBatch]] | None = None,
    extra_ids: Callable[[str, list[TelemetryBatch]], dict[int, str]] | None = None,
    prefix: str = "busenergy",
) -> Run:
    """The fleet through two workers; ``fault(ctx, i, n)`` runs after each published batch."""
    tmp.mkdir(parents=True, exist_ok=True)
    with pg_database(pg_base_url) as db_url, nats_server(tmp, PARTITIONS, prefix) as nats:
        with open_store(db_url) as store:
            build_profiles(store, routes, history_day)
        host, port = "127.0.0.1", 5432
        proxy = TcpProxy((host, port))
        proxy.start()
        store_url = via(db_url, proxy.port)
        args = [
            "--routes",
            str(routes_file),
            "--store",
            store_url,
            "--nats",
            nats.url,
            "--group",
            "g",
            "--partitions",
            str(PARTITIONS),
            "--lease",
            "2",
            "--checkpoint-every",
            "25",
            "--checkpoint-interval",
            "0.5",
            "--subject-prefix",
            prefix,
            *worker_args,
        ]
        workers = [Worker(f"w{k}", args, tmp / f"w{k}.log") for k in range(2)]
        ctx = Ctx(tmp, nats, workers, proxy)
        try:
            for w in workers:
                w.wait_ready()
            wait_for(  # the fair share: 2 partitions each, none twice
                "every partition owned once, 2 by each worker",
                lambda: (
                    partitions_owned(workers) == list(range(PARTITIONS))
                    and all(len(w.health()["cluster"]["partitions"]) == 2 for w in workers)
                ),
                timeout_s=30,
            )

            def check_once() -> None:
                with_repeats = partitions_owned(workers)
                if len(with_repeats) != len(set(with_repeats)):
                    ctx.double_owned += 1

            for vid, frame in days.items():
                ctx.vehicle = vid
                bs = batches_of(frame, boot_id=f"boot-{vid}")
                if batches is not None:
                    bs = batches(vid, bs)
                ids = extra_ids(vid, bs) if extra_ids is not None else None
                n = len(bs)

                async def step(i: int, n: int = n) -> None:
                    if fault is not None:
                        r = fault(ctx, i, n)
                        if asyncio.iscoroutine(r):
                            await r

                asyncio.run(publish(nats.url, bs, extra_ids=ids, on_progress=step, prefix=prefix))

                def stored(vid: str = vid) -> bool:
                    with open_store(db_url) as s:
                        return len([t for t in s.list_trips() if t.vehicle_id == vid]) >= N_TRIPS

                wait_for(f"{vid}'s trips stored", stored, timeout_s=90, period_s=0.5)
                check_once()
            # the last checkpoints and acks: nothing is left to replay
            time.sleep(1.5)
            health = [w.health() for w in workers if w.proc.poll() is None]
            with open_store(db_url) as s:
                trips = s.list_trips()
                profiles = [
                    (p.route_id, p.kind, p.trip_count, p.checksum) for p in s.list_profiles()
                ]
        finally:
            for w in workers:
                w.stop()
            proxy.stop()
    return Run(
        trips={_trip_key(t): _trip_value(t) for t in trips},
        trip_rows=len(trips),
        profiles=profiles,
        health=health,
        double_owned=ctx.double_owned,
    )


@pytest.fixture(scope="module")
def baseline(
    tmp_path_factory: pytest.TempPathFactory,
    pg_base_url: str,
    routes: RouteSet,
    history_day: pd.DataFrame,
    days: dict[str, pd.DataFrame],
) -> tuple[Run, Path]:
    from busenergy.routes import write_routes

    tmp = tmp_path_factory.mktemp("baseline")
    routes_file = tmp / "routes.toml"
    write_routes(routes, routes_file)
    run = run_group(tmp / "run", pg_base_url, routes_file, routes, history_day, days)
    return run, routes_file


def assert_same(run: Run, base: Run) -> None:
    assert run.trip_rows == len(run.trips), "a trip stored twice"
    assert set(run.trips) == set(base.trips), "trips lost or extra"
    for key, value in base.trips.items():
        assert run.trips[key] == value, f"trip {key} differs"
    assert run.profiles == base.profiles
    assert run.double_owned == 0


def test_baseline_is_complete(baseline: tuple[Run, Path]) -> None:
    """The fault-free run stores every trip once, learns, and ends healthy."""
    base, _ = baseline
    assert base.trip_rows == len(BUSES) * N_TRIPS == len(base.trips)
    assert all(v[7] == "complete" for v in base.trips.values())
    assert all(math.isfinite(v[5]) for v in base.trips.values())
    assert any(kind == "updated" for _, kind, _, _ in base.profiles)
    assert sum(len(h["cluster"]["partitions"]) for h in base.health) == PARTITIONS
    assert all(h["status"] == "ok" for h in base.health)


def test_worker_sigkilled_mid_trip(baseline, tmp_path, pg_base_url, routes, history_day, days):
    """The owner of the running bus is SIGKILLed mid-trip; the other takes over."""
    base, routes_file = baseline

    def fault(ctx: Ctx, i: int, n: int) -> None:
        if ctx.vehicle == "bus1" and i == n // 3:
            wait_for("bus1 processed so far", lambda: _on_trip(ctx, "bus1"), timeout_s=20)
            victim = ctx.owner_of_active()
            victim.signal(signal.SIGKILL)
            victim.proc.wait(5)
            ctx.notes["killed"] = victim.name

    run = run_group(tmp_path, pg_base_url, routes_file, routes, history_day, days, fault)
    assert_same(run, base)
    (survivor,) = run.health
    assert survivor["cluster"]["partitions"] == list(range(PARTITIONS))
    assert survivor["cluster"]["restores"] >= 1


def _on_trip(ctx: Ctx, vid: str) -> bool:
    for w in ctx.workers:
        if w.proc.poll() is None:
            r = httpx.get(f"{w.url}/api/vehicles/{vid}", timeout=5)
            if r.status_code == 200 and r.json()["state"] == "on_trip":
                if w.health()["cluster"]["vehicles"] > 0:  # its owner (others show it too)
                    return True
    return False


def test_nats_restarted_mid_run(baseline, tmp_path, pg_base_url, routes, history_day, days):
    """The NATS server is stopped mid-trip and started again on the same storage."""
    base, routes_file = baseline

    def fault(ctx: Ctx, i: int, n: int) -> None:
        if ctx.vehicle == "bus2" and i == n // 2:
            ctx.nats.stop()
            time.sleep(1.0)
            ctx.nats.start()

    run = run_group(tmp_path, pg_base_url, routes_file, routes, history_day, days, fault)
    assert_same(run, base)


def test_store_unreachable_for_a_while(baseline, tmp_path, pg_base_url, routes, history_day, days):
    """PostgreSQL is unreachable (its proxy stopped) across a trip's end; trips are written
    once it is back."""
    base, routes_file = baseline
    frame = days["bus1"]
    n_first = len(batches_of(frame[frame["route_id"] == frame["route_id"].iloc[0]]))

    def fault(ctx: Ctx, i: int, n: int) -> None:
        if ctx.vehicle == "bus1" and i == n_first // 2:
            ctx.proxy.stop()
        if ctx.vehicle == "bus1" and i == min(n - 1, n_first + 60):
            wait_for(
                "a worker to notice the store down",
                lambda: any(
                    w.health()["cluster"]["restarts"] > 0
                    for w in ctx.workers
                    if w.proc.poll() is None
                ),
                timeout_s=30,
            )
            h = [w.health() for w in ctx.workers]
            ctx.notes["degraded"] = [x["status"] for x in h]
            time.sleep(1.0)
            ctx.proxy.start()

    run = run_group(tmp_path, pg_base_url, routes_file, routes, history_day, days, fault)
    assert_same(run, base)
    assert sum(h["cluster"]["restarts"] for h in run.health) >= 1


def test_duplicated_reordered_redelivered(
    baseline, tmp_path, pg_base_url, routes, history_day, days
):
    """Every 7th batch twice (once the stream drops, once under another id it cannot
    recognise), neighbours swapped, and a worker paused past the ack wait so JetStream
    redelivers.

    The pause is deterministic: it starts right after the worker took in a batch that came
    before its predecessor (held in its reorder buffer: no checkpoint, so nothing of the
    vehicle is acked), and lasts past the ack wait; resumed, the worker still cannot
    checkpoint, so its next pull gets the redeliveries. The reorder wait is longer than
    the pause (the held batch waits for its predecessor, as in the baseline).
    """
    base, routes_file = baseline
    early: dict[str, list[int]] = {}  # positions of batches published before their predecessor

    def reorder(vid: str, bs: list[TelemetryBatch]) -> list[TelemetryBatch]:
        out = list(bs)
        for k in range(5, len(out) - 1, 11):
            out[k], out[k + 1] = out[k + 1], out[k]
        for k in range(3, len(out), 7):
            out.insert(k, out[k])  # the same message id: the stream's deduplication
        top = out[0].seq
        early[vid] = []
        for p, b in enumerate(out[1:], 1):
            if b.seq > top + 1:
                early[vid].append(p)
            top = max(top, b.seq)
        return out

    def extra(vid: str, bs: list[TelemetryBatch]) -> dict[int, str]:
        return {k: f"again-{vid}-{k}" for k in range(2, len(bs), 13)}

    def buffered(w: Worker) -> int:
        return int(w.health()["batches"]["buffered"])

    def fault(ctx: Ctx, i: int, n: int) -> None:
        if ctx.vehicle != "bus2":
            return
        target = next(p for p in early["bus2"] if p >= n // 2)
        if i == target - 1:
            n2 = server_partition(PARTITIONS, "bus2")
            w = next(x for x in ctx.workers if n2 in x.health()["cluster"]["partitions"])
            ctx.notes["owner"] = w
            ctx.notes["buffered"] = buffered(w)
        elif i == target:
            w = ctx.notes["owner"]
            wait_for("the early batch held", lambda: buffered(w) > ctx.notes["buffered"])
            assert w.health()["cluster"]["unacked"] > 0
            w.signal(signal.SIGSTOP)
            time.sleep(4.5)  # past the ack wait (3 s), within the lease (20 s)
            w.signal(signal.SIGCONT)
            wait_for("the redelivery", lambda: w.health()["cluster"]["redeliveries"] > 0)

    run = run_group(
        tmp_path,
        pg_base_url,
        routes_file,
        routes,
        history_day,
        days,
        fault,
        worker_args=("--lease", "20", "--ack-wait", "3", "--reorder-wait", "30"),
        batches=reorder,
        extra_ids=extra,
    )
    assert_same(run, base)
    assert sum(h["cluster"]["redeliveries"] for h in run.health) >= 1
    assert sum(h["batches"]["duplicate"] for h in run.health) >= 1


def test_slow_worker_is_fenced(baseline, tmp_path, pg_base_url, routes, history_day, days):
    """The running bus's owner stalls (SIGSTOP) past its lease: the other worker takes the
    partition over; the stalled one, resumed, finds its lease and consumer gone and drops it."""
    base, routes_file = baseline

    def fault(ctx: Ctx, i: int, n: int) -> None:
        if ctx.vehicle == "bus1" and i == n // 2:
            wait_for("bus1 on a trip", lambda: _on_trip(ctx, "bus1"), timeout_s=20)
            w = ctx.owner_of_active()
            w.signal(signal.SIGSTOP)
            others = [x for x in ctx.workers if x is not w]
            wait_for(
                "the other worker to own every partition",
                lambda: partitions_owned(others) == list(range(PARTITIONS)),
                timeout_s=30,
            )
            w.signal(signal.SIGCONT)
            ctx.notes["slow"] = w.name

    run = run_group(tmp_path, pg_base_url, routes_file, routes, history_day, days, fault)
    assert_same(run, base)
    assert sum(h["cluster"]["lost"] for h in run.health) >= 1


def test_hostile_messages_under_a_prefix(
    baseline, tmp_path, pg_base_url, routes, history_day, days
):
    """The group under its own subject prefix; hostile bytes published straight into the
    stream mid-trip (garbage, a batch of bus2 on bus1's subject, an over-limit message) go
    to the prefix's dead letters, counted and terminated; the worker keeps going and the
    trips equal the baseline's."""
    import nats as nats_py

    from busenergy.wire import encode_batch

    base, routes_file = baseline
    prefix = "t11hostile"
    other = batches_of(days["bus2"], boot_id="boot-bus2")[5]
    hostile = [
        b"\x0a\xff\xff\xff\xff\x0fnot a batch",
        encode_batch(other),
        b"\x00" * 70_000,  # over the default 65536-byte limit
    ]
    letters: list[str] = []

    async def inject(ctx: Ctx) -> None:
        nc = await nats_py.connect(ctx.nats.url)
        try:
            sub = await nc.subscribe(f"{prefix}.deadletter.>")
            js = nc.jetstream()
            for k, data in enumerate(hostile):
                await js.publish(
                    f"{prefix}.telemetry.bus1", data, headers={"Nats-Msg-Id": f"hostile-{k}"}
                )
            deadline = time.monotonic() + 20
            while len(letters) < len(hostile) and time.monotonic() < deadline:
                try:
                    msg = await sub.next_msg(timeout=1.0)
                except nats_py.errors.TimeoutError:
                    continue
                letters.append(msg.subject.rsplit(".", 1)[-1])
        finally:
            await nc.close()

    def fault(ctx: Ctx, i: int, n: int) -> Any:
        if ctx.vehicle == "bus1" and i == n // 3:
            return inject(ctx)
        return None

    run = run_group(
        tmp_path, pg_base_url, routes_file, routes, history_day, days, fault, prefix=prefix
    )
    assert_same(run, base)
    assert sorted(letters) == ["malformed", "too_large", "wrong_vehicle"]
    assert sum(h["cluster"]["dead_letters"] for h in run.health) == len(hostile)
    assert all(h["status"] == "ok" for h in run.health)
