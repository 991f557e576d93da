"""The live service under load: a simulated fleet published at 10 Hz per bus, per transport.

Run: ``make bench-live`` (or ``python benchmarks/bench_live.py [--buses N] [--seconds S]
[--transports nats,mqtt,http]``).

For each transport it starts its own broker (``nats-server``, ``mosquitto``) on a free
port and a fresh ``busenergy serve`` process, then:

1. **warm-up at full speed**: every bus's data from 10 s before a departure to 10 s into
   the trip, sent as fast as the service acknowledges (bounded in-flight window): the
   sustained samples/s, per wall second and per second of the service's CPU time
   (``psutil``), i.e. per service core;
2. **real time**: every bus then sends one batch of ten samples per second (10 Hz) for
   ``--seconds``, all buses on a trip (payloads encoded beforehand; over NATS and MQTT
   published without asking for an ack, as a telematics box may, so that one Python
   process can offer the load; over HTTP posted and acknowledged); a subscriber on the
   transport's prediction output for ``--latency-buses`` of them (NATS
   ``busenergy.predictions.<bus>``, MQTT ``busenergy/predictions/<bus>``, the SSE stream
   filtered by vehicle for HTTP) measures the end-to-end latency from a batch's send to
   its prediction's arrival (p50, p99), and the service's CPU share at that load;
3. memory per vehicle: the service's resident memory after the warm-up minus before the
   first batch, over the number of buses.

The fleet: ``--sim-buses`` simulated buses on line 401 (one day); bus k of the ``--buses``
virtual buses replays simulated bus k mod M around its (k div M)-th departure, so every
virtual bus is on a trip during the measurement. Prints figures; asserts nothing.
"""

from __future__ import annotations

import argparse
import asyncio
import bisect
import contextlib
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import psutil

BIN = Path(sys.executable).parent
#: The warm-up covers each bus's data from this long before a departure to this long after
#: it (sent at full speed), so every bus is on a trip when the real-time phase starts [s].
WARM_BEFORE_S = 10.0
WARM_AFTER_S = 10.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_port(port: int, timeout_s: float = 20.0) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port), 0.2):
            return
        time.sleep(0.05)
    raise RuntimeError(f"nothing listens on 127.0.0.1:{port} after {timeout_s} s")


@contextlib.contextmanager
def process(
    args: list[str], log: Path, env: dict[str, str] | None = None
) -> Iterator[subprocess.Popen[bytes]]:
    with log.open("wb") as out:
        proc = subprocess.Popen(args, stdout=out, stderr=subprocess.STDOUT, env=env)
        try:
            yield proc
        finally:
            proc.terminate()
            try:
                proc.wait(20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


# ---------------------------------------------------------------------------- the fleet
@dataclass
class Fleet:
    routes: Path
    store: Path
    # per virtual bus: its samples' frame (times shifted so every bus starts at 0)
    buses: dict[str, pd.DataFrame] = field(default_factory=dict)


def make_fleet(work: Path, n_buses: int, sim_buses: int, seconds: float) -> Fleet:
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
            str(sim_buses),
            "--days",
            "1",
            "--seed",
            "21",
        ],
        check=True,
        stdout=subprocess.DEVNULL,
    )
    store = work / "template.sqlite"
    for route in ("401-A", "401-B"):
        subprocess.run(
            [
                str(BIN / "busenergy"),
                "profile",
                "build",
                "--routes",
                str(sim / "routes.toml"),
                "--route",
                route,
                "--store",
                str(store),
                str(sim / "telemetry.parquet"),
            ],
            check=True,
            stdout=subprocess.DEVNULL,
        )
    # the CSV is what a bus would send (rounded as the wire's exact decimals)
    tele = pd.read_csv(sim / "telemetry.csv")
    truth = pd.read_csv(sim / "truth.csv")
    fleet = Fleet(sim / "routes.toml", store)
    by_bus = {vid: g.reset_index(drop=True) for vid, g in tele.groupby("vehicle_id")}
    deps = {vid: sorted(g["start_time"]) for vid, g in truth.groupby("vehicle_id")}
    sim_ids = sorted(by_bus)
    span = WARM_BEFORE_S + WARM_AFTER_S + seconds
    for k in range(n_buses):
        sid = sim_ids[k % len(sim_ids)]
        starts = [d for d in deps[sid] if d + span < by_bus[sid]["time"].iloc[-1]]
        dep = starts[(k // len(sim_ids)) % len(starts)]
        g = by_bus[sid]
        t0 = dep - WARM_BEFORE_S
        part = g[(g["time"] >= t0) & (g["time"] < t0 + span)].copy()
        part["time"] = (part["time"] - t0).round(3)
        vid = f"v{k:05d}"
        part["vehicle_id"] = vid
        fleet.buses[vid] = part
    return fleet


def batches_for(fleet: Fleet, start_s: float, stop_s: float) -> dict[str, list]:
    """Per bus, its one-second batches with sample times in [start_s, stop_s)."""
    from busenergy.telemetry.readers import table_from_frame
    from busenergy.wire import batches_from_table

    frames = [b[(b["time"] >= start_s) & (b["time"] < stop_s)] for b in fleet.buses.values()]
    table = table_from_frame(pd.concat(frames, ignore_index=True))
    return {vid: list(it) for vid, it in batches_from_table(table, boot_id="bench").items()}


def renumber(batches: dict[str, list], start: dict[str, int]) -> None:
    """Continue each bus's seq after the warm-up's."""
    from dataclasses import replace

    for vid, bs in batches.items():
        first = start.get(vid, 0)
        bs[:] = [replace(b, seq=first + i) for i, b in enumerate(bs)]


# ---------------------------------------------------------------------------- latency
class Latency:
    """Send times per bus and batch; latencies of predictions matched to their batch."""

    def __init__(self) -> None:
        self.sent: dict[str, tuple[list[float], list[float], list[float]]] = defaultdict(
            lambda: ([], [], [])
        )
        self.values: list[float] = []

    def on_send(self, vid: str, first_s: float, last_s: float, wall_s: float) -> None:
        firsts, lasts, walls = self.sent[vid]
        firsts.append(first_s)
        lasts.append(last_s)
        walls.append(wall_s)

    def on_prediction(self, vid: str, time_s: float, wall_s: float) -> None:
        got = self.sent.get(vid)
        if got is None:
            return
        firsts, lasts, walls = got
        i = bisect.bisect_right(firsts, time_s) - 1
        if i >= 0 and time_s <= lasts[i] + 1e-6:
            self.values.append(wall_s - walls[i])

    def summary(self) -> str:
        if not self.values:
            return "no prediction matched"
        v = np.array(self.values) * 1000.0
        return (
            f"p50 {np.percentile(v, 50):7.1f} ms   p99 {np.percentile(v, 99):7.1f} ms   "
            f"max {v.max():7.1f} ms   ({len(v):,} predictions)"
        )


async def subscribe(
    transport: str, url: str, lat: Latency, stop: asyncio.Event, vids: list[str]
) -> None:
    """Receive the predictions of the sampled buses ``vids`` (one subscription each)."""
    from busenergy.wire import decode_prediction_batch

    if transport == "nats":
        import nats

        nc = await nats.connect(url)

        async def on_msg(msg) -> None:  # type: ignore[no-untyped-def]
            wall = time.time()
            preds, _ = decode_prediction_batch(msg.data)
            if preds:
                p = preds[-1]
                lat.on_prediction(p.vehicle_id, p.time, wall)

        for vid in vids:
            await nc.subscribe(f"busenergy.predictions.{vid}", cb=on_msg)
        await stop.wait()
        await nc.drain()
    elif transport == "mqtt":
        import aiomqtt

        host, port = url.removeprefix("mqtt://").split(":")
        async with aiomqtt.Client(host, int(port), identifier=f"bench-{os.getpid()}") as client:
            for vid in vids:
                await client.subscribe(f"busenergy/predictions/{vid}", qos=0)
            async for message in _until(client.messages, stop):
                wall = time.time()
                preds, _ = decode_prediction_batch(bytes(message.payload))  # type: ignore[arg-type]
                if preds:
                    p = preds[-1]
                    lat.on_prediction(p.vehicle_id, p.time, wall)
    else:
        import httpx
        from httpx_sse import aconnect_sse

        async with (
            httpx.AsyncClient(timeout=None) as client,
            aconnect_sse(
                client, "GET", f"{url}/api/stream", params={"vehicle_id": ",".join(vids)}
            ) as source,
        ):
            # plain iteration: cancelling a pending __anext__ (as a timeout would) ends an
            # async generator for good; events arrive at 10 Hz, so the stop check is prompt
            async for sse in source.aiter_sse():
                if stop.is_set():
                    break
                if sse.event == "prediction":
                    wall = time.time()
                    d = json.loads(sse.data)
                    lat.on_prediction(d["vehicle_id"], d["time"], wall)


async def _until(aiter, stop: asyncio.Event):  # type: ignore[no-untyped-def]
    it = aiter.__aiter__()
    while not stop.is_set():
        try:
            item = await asyncio.wait_for(it.__anext__(), 0.5)
        except TimeoutError:
            continue
        except StopAsyncIteration:
            return
        yield item


# ---------------------------------------------------------------------------- publishing
async def send_all(uplink, batches: dict[str, list], window: int, lat: Latency | None) -> None:
    """Every batch, each bus's in order, with at most ``window`` unacknowledged at once."""
    from busenergy.wire import encode_batch

    sem = asyncio.Semaphore(window)

    async def bus(vid: str, bs: list) -> None:
        for b in bs:
            payload = encode_batch(b)
            async with sem:
                if lat is not None:
                    lat.on_send(vid, b.samples[0].time, b.samples[-1].time, time.time())
                await send_retrying(uplink, vid, payload)

    await asyncio.gather(*(bus(v, bs) for v, bs in batches.items()))


async def send_retrying(uplink, vid: str, payload: bytes, tries: int = 50) -> None:
    """Send; on a transient failure (the service's broker subscription not up yet) retry.

    Sending a batch again is safe: the service ignores a (boot, seq) it has seen.
    """
    from busenergy.uplink import UplinkError

    for attempt in range(tries):
        try:
            await uplink.send("telemetry", vid, payload)
            return
        except UplinkError as exc:
            if not exc.transient or attempt == tries - 1:
                raise
            await asyncio.sleep(0.2)


async def send_real_time(
    uplink, batches: dict[str, list], lat: Latency, sampled: set[str], tick_s: float = 0.01
) -> None:
    """One batch per bus per second, spread over the second; every bus in step.

    Payloads are encoded beforehand, and the batches due are sent every ``tick_s``, so the
    publisher's own cost stays small; send times are recorded for the ``sampled`` buses.
    """
    from busenergy.wire import encode_batch

    vids = list(batches)
    n = len(vids)
    schedule = []  # (due offset [s], vehicle, batch, payload), in due order
    for r in range(max(len(b) for b in batches.values())):
        for j, vid in enumerate(vids):
            bs = batches[vid]
            if r < len(bs):
                schedule.append((r + j / n, vid, bs[r], encode_batch(bs[r])))
    pending: set[asyncio.Task[None]] = set()
    start = time.monotonic()
    i = 0
    while i < len(schedule):
        now = time.monotonic() - start
        while i < len(schedule) and schedule[i][0] <= now:
            _, vid, b, payload = schedule[i]
            i += 1
            if vid in sampled:
                lat.on_send(vid, b.samples[0].time, b.samples[-1].time, time.time())
            task = asyncio.create_task(uplink.send("telemetry", vid, payload))
            pending.add(task)
            task.add_done_callback(pending.discard)
        await asyncio.sleep(tick_s)
    await asyncio.gather(*pending)


class FireAndForget:
    """NATS or MQTT telemetry published without asking for an ack (as a bus's box may send).

    The load generator then costs little per batch, so 2,000 buses at 10 Hz can be offered
    from one Python process; delivery is still checked by the service's counters.
    """

    def __init__(self, transport: str, url: str) -> None:
        self.transport = transport
        self.url = url
        self.client = None

    async def open(self) -> None:
        if self.transport == "nats":
            import nats

            self.client = await nats.connect(self.url, pending_size=64 * 2**20)
        else:
            import aiomqtt

            host, port = self.url.removeprefix("mqtt://").split(":")
            self.client = aiomqtt.Client(
                host,
                int(port),
                identifier=f"bench-pub-{os.getpid()}",
                max_queued_outgoing_messages=0,
            )
            await self.client.__aenter__()

    async def send(self, kind: str, vid: str, payload: bytes) -> None:
        if self.transport == "nats":
            await self.client.publish(f"busenergy.telemetry.{vid}", payload)
        else:
            await self.client.publish(f"busenergy/telemetry/{vid}", payload, qos=0)

    async def close(self) -> None:
        if self.transport == "nats":
            await self.client.flush()
            await self.client.drain()
        else:
            await self.client.__aexit__(None, None, None)


def health(port: int) -> dict:
    import httpx

    return httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=10).json()


async def run_transport(transport: str, fleet: Fleet, work: Path, args: argparse.Namespace) -> None:
    from busenergy.uplink import open_uplink

    http_port = free_port()
    tdir = work / transport
    tdir.mkdir()
    store = tdir / "live.sqlite"
    shutil.copy(fleet.store, store)
    serve = [
        str(BIN / "busenergy"),
        "serve",
        "--routes",
        str(fleet.routes),
        "--store",
        str(store),
        "--listen",
        f"127.0.0.1:{http_port}",
        "--log-level",
        "warning",
    ]
    broker: contextlib.AbstractContextManager[object] = contextlib.nullcontext()
    if transport == "nats":
        port = free_port()
        url = f"nats://127.0.0.1:{port}"
        broker = process(["nats-server", "-a", "127.0.0.1", "-p", str(port)], tdir / "nats.log")
        serve += ["--nats", url]
    elif transport == "mqtt":
        port = free_port()
        url = f"mqtt://127.0.0.1:{port}"
        conf = tdir / "mosquitto.conf"
        conf.write_text(
            f"listener {port} 127.0.0.1\nallow_anonymous true\npersistence false\n"
            "max_inflight_messages 0\nmax_queued_messages 100000\n"
        )
        broker = process(["mosquitto", "-c", str(conf)], tdir / "mosquitto.log")
        serve += ["--mqtt", url]
    else:
        url = f"http://127.0.0.1:{http_port}"
    warm = batches_for(fleet, 0.0, WARM_BEFORE_S + WARM_AFTER_S)
    live = batches_for(
        fleet, WARM_BEFORE_S + WARM_AFTER_S, WARM_BEFORE_S + WARM_AFTER_S + args.seconds
    )
    renumber(live, {vid: len(bs) for vid, bs in warm.items()})
    n_warm = sum(len(b.samples) for bs in warm.values() for b in bs)
    with broker:
        if transport != "http":
            wait_port(port)
        with process(serve, tdir / "serve.log") as proc:
            wait_port(http_port)
            ps = psutil.Process(proc.pid)
            rss0 = ps.memory_info().rss
            uplink = open_uplink(url, ack_timeout_s=30.0, max_in_flight=args.window)
            cpu0 = sum(ps.cpu_times()[:2])
            t0 = time.perf_counter()
            await send_all(uplink, warm, args.window, None)
            wall = time.perf_counter() - t0
            cpu = sum(ps.cpu_times()[:2]) - cpu0
            processed = health(http_port)["samples_processed"]
            rss1 = ps.memory_info().rss
            print(
                f"{transport:5s} warm-up, as fast as acknowledged: {n_warm:,} samples"
                f" in {wall:.1f} s"
                f" = {n_warm / wall:,.0f} samples/s; service CPU {cpu:.1f} s ="
                f" {processed / max(cpu, 1e-9):,.0f} samples/s per service core"
            )
            print(
                f"{transport:5s} memory:"
                f" {(rss1 - rss0) / len(fleet.buses) / 1024:.1f} kB per vehicle (resident"
                f" {rss0 / 2**20:.0f} -> {rss1 / 2**20:.0f} MB for {len(fleet.buses):,} buses)"
            )
            lat = Latency()
            stop = asyncio.Event()
            sampled = sorted(fleet.buses)[:: max(1, len(fleet.buses) // args.latency_buses)]
            sub = asyncio.create_task(subscribe(transport, url, lat, stop, sampled))
            await asyncio.sleep(1.0)
            cpu0 = sum(ps.cpu_times()[:2])
            t0 = time.perf_counter()
            if transport == "http":
                sender = uplink
            else:
                sender = FireAndForget(transport, url)
                await sender.open()
            await send_real_time(sender, live, lat, set(sampled))
            if sender is not uplink:
                await sender.close()
            wall = time.perf_counter() - t0
            cpu = sum(ps.cpu_times()[:2]) - cpu0
            await asyncio.sleep(1.0)
            stop.set()
            with contextlib.suppress(Exception):
                await asyncio.wait_for(sub, 10)
            n_live = sum(len(b.samples) for bs in live.values() for b in bs)
            print(
                f"{transport:5s} real time, {len(fleet.buses):,} buses at 10 Hz:"
                f" {n_live / wall:,.0f} samples/s offered for {wall:.0f} s;"
                f" service CPU {100 * cpu / wall:.0f} % of a core"
            )
            print(f"{transport:5s} latency batch sent -> prediction received: {lat.summary()}")
            h = health(http_port)
            print(
                f"{transport:5s} service: {h['samples_processed']:,} of {h['samples_received']:,}"
                f" samples processed; batches {h['batches']}"
            )
            await uplink.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--buses", type=int, default=2000, help="virtual buses at 10 Hz")
    ap.add_argument("--seconds", type=float, default=30.0, help="real-time phase [s]")
    ap.add_argument("--sim-buses", type=int, default=6, help="simulated buses to draw from")
    ap.add_argument("--window", type=int, default=256, help="unacknowledged batches at most")
    ap.add_argument("--transports", default="nats,mqtt,http")
    ap.add_argument("--latency-buses", type=int, default=50, help="buses whose latency is measured")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench_live_") as tmp:
        work = Path(tmp)
        print(f"simulating {args.sim_buses} buses, building profiles ...", flush=True)
        fleet = make_fleet(work, args.buses, args.sim_buses, args.seconds)
        print(
            f"fleet: {len(fleet.buses):,} virtual buses,"
            f" {WARM_BEFORE_S + WARM_AFTER_S:.0f} s warm-up"
            f" + {args.seconds:.0f} s real time each",
            flush=True,
        )
        for transport in args.transports.split(","):
            asyncio.run(run_transport(transport.strip(), fleet, work, args))


if __name__ == "__main__":
    main()
