"""The on-board agent's footprint: memory, CPU per second of bus time, uplink bytes per second.

Run: ``python benchmarks/bench_onboard.py [--trips N] [--length-m M]``.

Builds a synthetic day (``tests/synth.py``: N alternating trips of M metres at 10 Hz),
writes it as a CAN log (``.blf``, every fms.dbc message at 10 Hz, about 100 frames/s),
builds both routes' base profiles into a SQLite store, then runs, each in a fresh
subprocess so that memory figures are not mixed:

- ``engine`` mode: CAN log -> decoder -> assembler -> VehicleEngine (local SQLite store,
  learning on) -> thinned predictions (1/s) and trip events -> disk queue -> fake uplink;
- ``forward`` mode: CAN log -> decoder -> assembler -> one-second telemetry batches ->
  disk queue -> fake uplink.

Printed per mode (no asserts): CPU time per second of bus time (process time over the run,
replayed as fast as possible, so it includes CAN decoding, the engine, protobuf encoding
and the queue's fsyncs; the source's target is an ARM9 at 400 MHz, this machine is far
faster), RSS after the agent's imports, after start-up (engine and store loaded), at the
end and its peak (psutil, sampled every 20 ms), the Python
heap's peak during a run (tracemalloc, a second run), and uplink payload bytes per second
of bus time (aim: under 1 kB/s per bus on 2G).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import subprocess
import sys
import tempfile
import threading
import time
import tracemalloc
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "src"))


def prepare(folder: Path, trips: int, length_m: float) -> dict[str, object]:
    """Write the CAN log, the routes file and the store with both base profiles."""
    import can

    from busenergy.engine import build_profile
    from busenergy.onboard import encode_samples_to_can
    from busenergy.records import SAMPLE_FIELDS, Sample
    from busenergy.routes import write_routes
    from busenergy.store import open_store
    from busenergy.telemetry.readers import table_from_frame
    from tests.synth import make_day, route_set

    frame = make_day(n_trips=trips, length_m=length_m, seed=11)
    cols = [
        frame[c].tolist() if c in frame.columns else [float("nan")] * len(frame)
        for c in SAMPLE_FIELDS
    ]
    samples = [Sample._make(r) for r in zip(*cols, strict=True)]
    samples = [s._replace(bellow_front=310.0, bellow_rear=420.0) for s in samples]
    log = folder / "bus.blf"
    with can.Logger(str(log)) as logger:
        for k in range(0, len(samples), 1000):
            for f in encode_samples_to_can(samples[k : k + 1000]):
                logger.on_message_received(f)
    routes = route_set(length_m)
    write_routes(routes, folder / "routes.toml")
    table = table_from_frame(frame)
    with open_store(str(folder / "store.sqlite")) as st:
        build_profile(table, routes, "T-A", st)
        build_profile(table, routes, "T-B", st)
    return {"samples": len(samples), "bus_s": (samples[-1].time - samples[0].time)}


def child(folder: Path, mode: str, trace: bool) -> dict[str, float]:
    """One run of the agent in this process; its figures."""
    from contextlib import ExitStack

    import psutil

    from busenergy.onboard import CanLogSource, DiskQueue, MemoryUplink, OnboardAgent

    proc = psutil.Process()
    rss_imports = proc.memory_info().rss
    run_dir = Path(tempfile.mkdtemp(dir=folder))
    with ExitStack() as stack:
        q = stack.enter_context(DiskQueue(run_dir / "q.sqlite"))
        engine = None
        if mode == "engine":  # only engine mode loads the engine (pandas) and the store
            from busenergy.engine import EngineSettings, Fleet
            from busenergy.routes import load_routes
            from busenergy.store import open_store

            st = stack.enter_context(open_store(str(folder / "store.sqlite")))
            fleet = Fleet(load_routes(folder / "routes.toml"), st, EngineSettings())
            engine = fleet.engine("bus1")
        source = CanLogSource(folder / "bus.blf", "bus1", speed=0.0)
        uplink = MemoryUplink()
        agent = OnboardAgent(source, uplink, q, mode=mode, engine=engine)
        rss_start = proc.memory_info().rss
        peak = [rss_start]
        done = threading.Event()

        def sample_rss() -> None:  # getrusage's maxrss would include the parent's, pre-exec
            while not done.wait(0.02):
                peak[0] = max(peak[0], proc.memory_info().rss)

        sampler = threading.Thread(target=sample_rss, daemon=True)
        sampler.start()
        if trace:
            tracemalloc.start()
        cpu0 = time.process_time()
        wall0 = time.perf_counter()
        counters = asyncio.run(agent.run())
        cpu = time.process_time() - cpu0
        wall = time.perf_counter() - wall0
        peak_py = tracemalloc.get_traced_memory()[1] if trace else 0
        if trace:
            tracemalloc.stop()
        rss_end = proc.memory_info().rss
        done.set()
        sampler.join()
    return {
        "cpu_s": cpu,
        "wall_s": wall,
        "rss_imports": rss_imports,
        "rss_start": rss_start,
        "rss_end": rss_end,
        "rss_peak": max(peak[0], rss_end),
        "py_peak": peak_py,
        "samples": counters.samples,
        "messages": counters.sent,
        "bytes": uplink.bytes_accepted,
        "queued": counters.queued,
    }


def run_child(folder: Path, mode: str, trace: bool) -> dict[str, float]:
    out = subprocess.run(
        [sys.executable, __file__, "--child", mode, "--folder", str(folder)]
        + (["--trace"] if trace else []),
        check=True,
        capture_output=True,
        text=True,
    )
    result: dict[str, float] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trips", type=int, default=4)
    ap.add_argument("--length-m", type=float, default=3000.0)
    ap.add_argument("--child", choices=("engine", "forward"))
    ap.add_argument("--folder", type=Path)
    ap.add_argument("--trace", action="store_true")
    args = ap.parse_args()
    if args.child:
        print(json.dumps(child(args.folder, args.child, args.trace)))
        return
    mib = 1024 * 1024
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        info = prepare(folder, args.trips, args.length_m)
        bus_s = float(info["bus_s"])  # type: ignore[arg-type]
        print(
            f"synthetic day: {args.trips} trips of {args.length_m:.0f} m, "
            f"{info['samples']:,} samples at 10 Hz = {bus_s:,.0f} s of bus time; "
            f"CAN log {(folder / 'bus.blf').stat().st_size / mib:.1f} MiB"
        )
        print(
            f"{'mode':8} {'CPU ms per bus s':>17} {'x real time':>12} {'RSS agent imports':>18} "
            f"{'RSS start MiB':>14} "
            f"{'RSS end MiB':>12} {'RSS peak MiB':>13} {'py heap peak MiB':>17} "
            f"{'msgs/s':>7} {'uplink B/s':>11}"
        )
        for mode in ("engine", "forward"):
            r = run_child(folder, mode, trace=False)
            t = run_child(folder, mode, trace=True)
            print(
                f"{mode:8} {1000 * r['cpu_s'] / bus_s:17.2f} {bus_s / r['wall_s']:12.0f} "
                f"{r['rss_imports'] / mib:18.1f} {r['rss_start'] / mib:14.1f} "
                f"{r['rss_end'] / mib:12.1f} "
                f"{r['rss_peak'] / mib:13.1f} {t['py_peak'] / mib:17.2f} "
                f"{r['messages'] / bus_s:7.2f} {r['bytes'] / bus_s:11.0f}"
            )


if __name__ == "__main__":
    main()
