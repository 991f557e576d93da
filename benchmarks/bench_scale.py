"""A worker group under load: 1 and 2 ``busenergy serve --group`` workers on a simulated fleet.

Run: ``make bench-scale`` (or ``python benchmarks/bench_scale.py [--buses N] [--seconds S]``).

It simulates line 401 (``busenergy simulate``, a published fleet), builds the base
profiles into a PostgreSQL database of its own (``--pg``, created and dropped), starts its
own ``nats-server`` (JetStream file storage, the group's mapping) and, for 1 and then 2
workers:

1. **backlog**: once the workers own their fair share of the partitions, every virtual
   bus's ``--seconds`` of 10 Hz telemetry (each around a departure of a simulated bus, so
   all are on a trip) is published as fast as the stream takes it: the sustained samples/s
   from the first publish until the workers processed everything, the CPU seconds per
   sample of each worker and per message of nats-server (``psutil``, the publisher's load
   on the server included);
2. **real time**: every bus sends one batch of ten samples a second for ``--live-s``:
   latency p50/p99 from the stream's timestamp of a message to its processing (the
   workers' ``/healthz``);
3. with 2 workers, **takeover**: one worker SIGKILLed during the real-time phase; the
   time until the survivor owns every partition, and until it has caught up (lag 0).

Then a short model from the measured per-sample costs: workers and NATS servers for
10,000 buses at 10 Hz. Prints figures; asserts nothing.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import math
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import httpx
import pandas as pd
import psutil

BIN = Path(sys.executable).parent
PARTITIONS = 8


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait(what: str, check: Any, timeout_s: float = 120.0, period_s: float = 0.05) -> float:
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < timeout_s:
        with contextlib.suppress(Exception):
            if check():
                return time.perf_counter() - t0
        time.sleep(period_s)
    raise SystemExit(f"timed out waiting for {what}")


@contextlib.contextmanager
def database(base: str) -> Iterator[str]:
    import psycopg
    from sqlalchemy.engine import make_url

    name = f"be_bench_{secrets.token_hex(4)}"
    url = make_url(base)
    libpq = url.set(drivername="postgresql").render_as_string(hide_password=False)
    with psycopg.connect(libpq, autocommit=True) as c:
        c.execute(f'CREATE DATABASE "{name}"')
    try:
        yield url.set(database=name).render_as_string(hide_password=False)
    finally:
        with psycopg.connect(libpq, autocommit=True) as c:
            c.execute(
                "SELECT pg_terminate_backend(pid) FROM pg_stat_activity WHERE datname = %s",
                (name,),
            )
            c.execute(f'DROP DATABASE IF EXISTS "{name}"')


@contextlib.contextmanager
def nats_server(folder: Path) -> Iterator[tuple[str, psutil.Process]]:
    from busenergy.service.cluster.settings import server_mapping

    port = free_port()
    conf = folder / "nats.conf"
    conf.write_text(
        f'listen: 127.0.0.1:{port}\njetstream {{ store_dir: "{folder / "js"}" }}\n'
        "max_payload: 8MB\n" + server_mapping(PARTITIONS)
    )
    nats = shutil.which("nats-server")
    if nats is None:
        raise SystemExit("nats-server is not installed (scripts/services.sh)")
    with (folder / "nats.log").open("wb") as log:
        proc = subprocess.Popen([nats, "-c", str(conf)], stdout=log, stderr=subprocess.STDOUT)
    try:
        wait("nats-server", lambda: socket.create_connection(("127.0.0.1", port)).close() is None)
        yield f"nats://127.0.0.1:{port}", psutil.Process(proc.pid)
    finally:
        proc.terminate()
        proc.wait(10)


def simulate(work: Path) -> Path:
    sim = work / "sim"
    subprocess.run(
        [
            str(BIN / "busenergy"),
            "simulate",
            "--out",
            str(sim),
            "--route",
            "401",
            "--buses",
            "4",
            "--days",
            "1",
        ],
        check=True,
        stdout=subprocess.DEVNULL,
    )
    return sim


def make_fleet(sim: Path, db_url: str, n_buses: int, seconds: float) -> tuple[Path, dict]:
    be = str(BIN / "busenergy")
    for route in ("401-A", "401-B"):
        subprocess.run(
            [
                be,
                "profile",
                "build",
                "--routes",
                str(sim / "routes.toml"),
                "--route",
                route,
                "--store",
                db_url,
                str(sim / "telemetry.parquet"),
            ],
            check=True,
            stdout=subprocess.DEVNULL,
        )
    tele = pd.read_csv(sim / "telemetry.csv")
    truth = pd.read_csv(sim / "truth.csv")
    by_bus = {vid: g.reset_index(drop=True) for vid, g in tele.groupby("vehicle_id")}
    deps = {vid: sorted(g["start_time"]) for vid, g in truth.groupby("vehicle_id")}
    ids = sorted(by_bus)
    frames = []
    for k in range(n_buses):
        sid = ids[k % len(ids)]
        g = by_bus[sid]
        starts = [d for d in deps[sid] if d + seconds + 10 < g["time"].iloc[-1]]
        t0 = starts[(k // len(ids)) % len(starts)] - 5.0
        part = g[(g["time"] >= t0) & (g["time"] < t0 + seconds)].copy()
        part["time"] = (part["time"] - t0 + 1_800_000_000.0).round(3)
        part["vehicle_id"] = f"v{k:05d}"
        frames.append(part)
    from busenergy.telemetry.readers import table_from_frame
    from busenergy.wire import batches_from_table

    table = table_from_frame(pd.concat(frames, ignore_index=True))
    return sim / "routes.toml", {
        vid: list(bs) for vid, bs in batches_from_table(table, boot_id="bench").items()
    }


async def publish(url: str, items: list[tuple[str, bytes]], window: int = 256) -> float:
    """Publish with ``window`` acks outstanding; returns the elapsed time [s]."""
    from busenergy.service.cluster.uplink import JetStreamUplink

    up = JetStreamUplink(url.replace("nats://", "jetstream://"), ack_timeout_s=30.0)
    sem = asyncio.Semaphore(window)
    t0 = time.perf_counter()

    async def one(vid: str, payload: bytes) -> None:
        async with sem:
            await up.send("telemetry", vid, payload)

    tasks = []
    for vid, payload in items:
        await sem.acquire()
        sem.release()
        tasks.append(asyncio.ensure_future(one(vid, payload)))
    await asyncio.gather(*tasks)
    dt = time.perf_counter() - t0
    await up.close()
    return dt


def start_worker(name: str, args: list[str], work: Path) -> tuple[subprocess.Popen, str]:
    port = free_port()
    log = (work / f"{name}.log").open("wb")
    proc = subprocess.Popen(
        [
            str(BIN / "busenergy"),
            "serve",
            *args,
            "--worker-id",
            name,
            "--listen",
            f"127.0.0.1:{port}",
            "--log-level",
            "warning",
        ],
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    log.close()
    return proc, f"http://127.0.0.1:{port}"


def health(url: str) -> dict:
    return dict(httpx.get(f"{url}/healthz", timeout=10).json())


def run(
    n_workers: int, args: argparse.Namespace, work: Path, routes: Path, db_url: str, batches: dict
) -> dict[str, float]:
    from busenergy.wire import encode_batch

    out: dict[str, float] = {}
    run_dir = work / f"w{n_workers}"
    run_dir.mkdir()
    with nats_server(run_dir) as (nats_url, nats_proc):
        warm_n = int(args.seconds)
        items = [
            (b.vehicle_id, encode_batch(b))
            for i in range(warm_n)
            for bs in batches.values()
            if i < len(bs)
            for b in [bs[i]]
        ]
        samples = sum(
            len(bs[i].samples) for bs in batches.values() for i in range(min(warm_n, len(bs)))
        )
        from busenergy.service.cluster.settings import ClusterSettings
        from busenergy.service.cluster.worker import prepare_group

        asyncio.run(prepare_group(nats_url, ClusterSettings(group="b", partitions=PARTITIONS)))
        wargs = [
            "--routes",
            str(routes),
            "--store",
            db_url,
            "--nats",
            nats_url,
            "--group",
            "b",
            "--partitions",
            str(PARTITIONS),
            "--lease",
            str(args.lease),
            "--checkpoint-every",
            str(args.checkpoint_every),
            "--checkpoint-interval",
            str(args.checkpoint_interval),
        ]
        # the workers settle on their fair share first, then the backlog goes in as fast as
        # the stream takes it (faster than they process it) and they drain it
        workers = [start_worker(f"w{k}", wargs, run_dir) for k in range(n_workers)]
        procs = [psutil.Process(p.pid) for p, _ in workers]
        try:
            wait("workers listening", lambda: all(health(u) for _, u in workers), 60)
            share = PARTITIONS // n_workers
            wait(
                "the fair share owned",
                lambda: all(len(health(u)["cluster"]["partitions"]) == share for _, u in workers),
                60,
            )
            cpu0 = [p.cpu_times() for p in procs]
            ncpu0 = nats_proc.cpu_times()
            t0 = time.perf_counter()
            dt_pub = asyncio.run(publish(nats_url, items))
            out["publish_msgs_per_s"] = len(items) / dt_pub

            def drained() -> bool:  # every sample processed, nothing left to pull
                hs = [health(u) for _, u in workers]
                done = sum(h["samples_processed"] for h in hs) >= samples
                return done and sum(h["cluster"]["lag"] for h in hs) == 0

            wait("backlog drained", drained, 600, 0.1)
            dt = time.perf_counter() - t0
            cpu = [sum(p.cpu_times()[:2]) - sum(c[:2]) for p, c in zip(procs, cpu0, strict=True)]
            ncpu = sum(nats_proc.cpu_times()[:2]) - sum(ncpu0[:2])
            per_worker = [health(u)["samples_processed"] for _, u in workers]
            out["samples"] = samples
            out["samples_per_s"] = samples / dt
            out["cpu_ms_per_sample"] = 1000.0 * sum(cpu) / samples
            for k, (c, n) in enumerate(zip(cpu, per_worker, strict=True)):
                out[f"w{k}_cpu_ms_per_sample"] = 1000.0 * c / max(1, n)
            out["nats_cpu_ms_per_msg"] = 1000.0 * ncpu / len(items)
            out["ckpt_bytes"] = max(health(u)["cluster"]["checkpoint_bytes"] for _, u in workers)
            # real time: one batch a second per bus, then (2 workers) the same with a SIGKILL
            n_live = int(args.live_s)
            killed: list[float] = []

            async def real_time(first: int, kill_at: int) -> None:
                from busenergy.service.cluster.uplink import JetStreamUplink

                up = JetStreamUplink(nats_url.replace("nats://", "jetstream://"), 30.0)
                for s in range(first, first + n_live):
                    t_s = time.perf_counter()
                    if s == kill_at:
                        workers[0][0].send_signal(signal.SIGKILL)
                        killed.append(time.perf_counter())
                    await asyncio.gather(
                        *(
                            up.send("telemetry", vid, encode_batch(bs[s]))
                            for vid, bs in batches.items()
                            if s < len(bs)
                        )
                    )
                    await asyncio.sleep(max(0.0, 1.0 - (time.perf_counter() - t_s)))
                await up.close()

            asyncio.run(real_time(warm_n, -1))
            time.sleep(1.0)
            lat = [health(u)["cluster"]["latency_ms"] for _, u in workers]
            out["latency_p50_ms"] = max(x["p50"] for x in lat)
            out["latency_p99_ms"] = max(x["p99"] for x in lat)

            async def takeover() -> None:
                first = warm_n + n_live
                task = asyncio.ensure_future(real_time(first, first + n_live // 3))
                while not killed:
                    await asyncio.sleep(0.01)
                survivor = workers[1][1]
                t_k = killed[0]
                while len(health(survivor)["cluster"]["partitions"]) < PARTITIONS:
                    await asyncio.sleep(0.05)
                out["takeover_owned_s"] = time.perf_counter() - t_k
                while (
                    health(survivor)["cluster"]["lag"] > 0
                    or health(survivor)["cluster"]["restores"] == 0
                ):
                    await asyncio.sleep(0.05)
                out["takeover_caught_up_s"] = time.perf_counter() - t_k
                await task

            if n_workers > 1:
                asyncio.run(takeover())
        finally:
            for p, _ in workers:
                if p.poll() is None:
                    p.send_signal(signal.SIGTERM)
                    try:
                        p.wait(20)
                    except subprocess.TimeoutExpired:
                        p.kill()
    return out


def model(r: dict[str, float], checkpoint_every: int) -> str:
    """Workers and NATS servers for 10,000 buses at 10 Hz from the measured costs."""
    buses, hz, util = 10_000, 10.0, 0.6
    samples_s = buses * hz
    batches_s = buses * 1.0  # one batch of ten samples a second per bus
    worker_cores = samples_s * r["cpu_ms_per_sample"] / 1000.0 / util
    # nats-server CPU per telemetry message as measured while the workers drained the
    # backlog: storing it, delivering it, its ack, its share of the checkpoints (1 in
    # checkpoint_every) and of the vehicle-state puts; the real-time state puts (1/s per
    # bus) counted again as one message each (an overestimate)
    nats_cores = (batches_s + buses) * r["nats_cpu_ms_per_msg"] / 1000.0 / util
    ckpt_mb_s = batches_s / checkpoint_every * r["ckpt_bytes"] / 1e6
    return (
        f"model, 10,000 buses at 10 Hz ({samples_s:,.0f} samples/s, {batches_s:,.0f} "
        "batches/s), each process at most 60 % busy:\n"
        f"  workers: {samples_s:,.0f} samples/s x {r['cpu_ms_per_sample']:.4f} ms = "
        f"{samples_s * r['cpu_ms_per_sample'] / 1000:.1f} cores -> "
        f"{math.ceil(worker_cores)} workers (one core each; Python runs one loop per process)\n"
        f"  NATS: {batches_s + buses:,.0f} msgs/s x {r['nats_cpu_ms_per_msg']:.4f} ms = "
        f"{(batches_s + buses) * r['nats_cpu_ms_per_msg'] / 1000:.1f} cores -> "
        f"{max(1, math.ceil(nats_cores / 4))} server(s) of 4 cores without replication, "
        f"{3 * max(1, math.ceil(nats_cores / 4))} for a 3-replica stream and buckets; "
        f"checkpoints {ckpt_mb_s:.1f} MB/s to storage (largest measured "
        f"{r['ckpt_bytes'] / 1e3:.1f} kB, every {checkpoint_every} batches per bus)"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--buses", type=int, default=100)
    ap.add_argument("--seconds", type=float, default=60.0, help="backlog per bus [s]")
    ap.add_argument("--live-s", type=float, default=15.0, help="real-time phase [s]")
    ap.add_argument("--checkpoint-every", type=int, default=30)
    ap.add_argument("--checkpoint-interval", type=float, default=10.0)
    ap.add_argument("--lease", type=float, default=6.0)
    ap.add_argument(
        "--pg",
        default=os.environ.get(
            "BUSENERGY_TEST_PG_URL", "postgresql://postgres@127.0.0.1:5432/test"
        ),
    )
    ap.add_argument("--workers", default="1,2")
    ap.add_argument("--keep", action="store_true", help="keep the work folder (logs)")
    args = ap.parse_args()
    folder: Any = (
        contextlib.nullcontext(tempfile.mkdtemp(prefix="bench-scale-"))
        if args.keep
        else tempfile.TemporaryDirectory(prefix="bench-scale-")
    )
    with folder as tmp:
        work = Path(tmp)
        results = {}
        sim = simulate(work)
        for n in [int(x) for x in args.workers.split(",")]:
            with database(args.pg) as db_url:
                routes, batches = make_fleet(
                    sim, db_url, args.buses, args.seconds + 2 * args.live_s + 2
                )
                batches = {
                    vid: [replace(b, seq=i) for i, b in enumerate(bs)]
                    for vid, bs in batches.items()
                }
                results[n] = run(n, args, work, routes, db_url, batches)
            r = results[n]
            print(f"{n} worker(s), {args.buses} buses, {r['samples']:,.0f} samples backlog:")
            print(
                f"  sustained {r['samples_per_s']:,.0f} samples/s; CPU "
                f"{r['cpu_ms_per_sample']:.4f} ms/sample over all workers ("
                + ", ".join(f"w{k} {r[f'w{k}_cpu_ms_per_sample']:.4f}" for k in range(n))
                + f"); nats-server {r['nats_cpu_ms_per_msg']:.4f} ms/msg; publish "
                f"{r['publish_msgs_per_s']:,.0f} msgs/s"
            )
            print(
                f"  real time ({args.buses} buses at 10 Hz): latency p50 "
                f"{r['latency_p50_ms']:.1f} ms, p99 {r['latency_p99_ms']:.1f} ms; "
                f"checkpoint {r['ckpt_bytes'] / 1e3:.0f} kB"
            )
            if "takeover_owned_s" in r:
                print(
                    f"  SIGKILL of w0: survivor owns every partition after "
                    f"{r['takeover_owned_s']:.2f} s, caught up after "
                    f"{r['takeover_caught_up_s']:.2f} s (lease {args.lease:g} s)"
                )
        if 1 in results and 2 in results:
            print(
                f"2 vs 1 worker: {results[2]['samples_per_s'] / results[1]['samples_per_s']:.2f}x"
                f" samples/s (this machine: {psutil.cpu_count()} cores shared)"
            )
        print(model(results[max(results)], args.checkpoint_every))


if __name__ == "__main__":
    main()
