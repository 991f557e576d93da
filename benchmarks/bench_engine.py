"""Engine throughput and memory per vehicle, against the source's per-sample algorithm.

Run: ``make bench`` (or ``python benchmarks/bench_engine.py [--trips N] [--vehicles N]``).

Prints, measured in this process on the same data:

- samples per second per core through :class:`busenergy.engine.VehicleEngine` (cleaning,
  trip detection, both filters, projections, checks, trip recording; learning off),
- samples per second of a straightforward implementation of the source's algorithm, which
  recomputes the reference integrals from the profile on every sample (its O(profile)
  loop, here as numpy sums over the profile prefix, already faster than a Python loop),
- their ratio,
- memory per vehicle: tracemalloc's bytes for 200 engines mid-trip, divided by 200,
- the batch kernel (:mod:`busenergy.engine.batch`, issue 7 point 6) on the same data:
  samples per second inside the compiled loop alone and through the whole
  :class:`BatchFleet` (its Python orchestration and columnar output included), the
  per-sample engine's ``Fleet.feed`` on the same data, and their ratios; its first feed's
  time (the C kernel has no start-up of its own),
- the whole ``busenergy replay`` command on one bus's service day at 10 Hz (line 401,
  ``--trips-per-day`` trips, simulated here): ``--engine sample`` against the batch
  default, wall and CPU time of the command as a user runs it, medians of ``--runs``
  interleaved runs each, with ratios; the outputs (predictions and trips CSV) are
  compared byte for byte. Beside them the fixed costs that bound the batch command from
  below: the interpreter with the command's imports (the C kernel included), the kernel
  loop on the day's samples (at the rate measured above).
"""

from __future__ import annotations

import argparse
import copy
import filecmp
import gc
import math
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from busenergy.engine import EngineSettings, build_profile  # noqa: E402
from busenergy.engine.fleet import STEP_COLUMNS  # noqa: E402
from busenergy.engine.learning import RouteProfiles  # noqa: E402
from busenergy.engine.vehicle import VehicleEngine  # noqa: E402
from busenergy.store.memory import MemoryStore
from busenergy.telemetry.readers import table_from_frame  # noqa: E402
from tests.synth import make_day, route_set  # noqa: E402


def engine_rate(rows: list[tuple[float, ...]], routes, profiles, settings) -> tuple[float, int]:
    eng = VehicleEngine("bus1", routes, profiles, None, settings)
    step = eng.step
    n_out = 0
    t0 = time.perf_counter()
    for r in rows:
        if step(*r) is not None:
            n_out += 1
    return len(rows) / (time.perf_counter() - t0), n_out


def source_rate(
    rows: list[tuple[float, ...]], routes, profiles, python_loop: bool
) -> tuple[float, int]:
    """A straightforward implementation of the source's per-sample algorithm.

    Per sample: battery/drive energy by the rectangle rule, distance by integrating speed,
    the geofence test (two consecutive samples in the zone), and while a trip runs the
    reference integrals recomputed from the profile up to "now" (the source's
    O(profile length) loop), the Kalman update and the projection. ``python_loop``
    selects a plain loop over the profile points; else numpy sums over the prefix.
    """
    r1, r2 = 2.5e3, 1.0
    prof = {r.id: profiles.active(r.id).profile for r in routes}
    rci = {k: p.rci_m_s2.tolist() for k, p in prof.items()}
    aux = {k: p.aux_power_w.tolist() for k, p in prof.items()}
    tim = {k: p.time_s.tolist() for k, p in prof.items()}
    e_bat = e_drv = dist = 0.0
    t_last = None
    trip = None
    hits = dict.fromkeys(prof, 0)
    stop_hits = 0
    n_out = 0
    t0 = time.perf_counter()
    for t, lat, lon, hdg, v, _odo, vb, ib, vd, idr, _rid in rows:
        dt = 0.0 if t_last is None else t - t_last
        t_last = t
        if ib == ib:
            e_bat += vb * ib * dt
            e_drv += vd * idr * dt
        dist += v * dt
        if trip is None:
            for r in routes:
                z = r.start
                inside = (
                    abs(lat - z.lat) < z.lat_range
                    and abs(lon - z.lon) < z.lon_range
                    and min(abs(hdg - z.heading), 360 - abs(hdg - z.heading)) < z.heading_range
                )
                hits[r.id] = hits[r.id] + 1 if inside else 0
                if hits[r.id] >= 2 and v > 1.0:
                    trip = [r, t, dist, e_bat, e_drv, r.unladen_mass_kg, 1.0]
                    stop_hits = 0
            continue
        r, ts, ds, eb0, ed0, m, p = trip
        key = r.id
        d = dist - ds
        el = t - ts
        p_obj = prof[key]
        step = p_obj.grid_step_m
        i = min(int(d / step), p_obj.n_points - 1)
        if python_loop:
            psi = 0.0
            for k in range(i + 1):
                psi += rci[key][k] * step
            psi_a = 0.0
            tt = tim[key]
            k = 1
            while k < len(tt) and tt[k] <= el:
                psi_a += aux[key][k] * (tt[k] - tt[k - 1])
                k += 1
            total = 0.0
            for k in range(p_obj.n_points):
                total += rci[key][k] * step
        else:
            psi = float(np.sum(p_obj.rci_m_s2[: i + 1])) * step
            j = int(np.searchsorted(p_obj.time_s, el))
            psi_a = float(np.sum(p_obj.aux_power_w[1 : j + 1] * np.diff(p_obj.time_s[: j + 1])))
            total = float(np.sum(p_obj.rci_m_s2)) * step
        psi /= 3.6e6
        y = (e_drv - ed0) / 3.6e6
        q = p / (r2 + psi * p * psi)
        m += q * psi * (y - psi * m)
        p = p * r2 / (r2 + psi * p * psi) + r1
        trip[5], trip[6] = m, p
        _ = m * total / 3.6e6 + psi_a / 3.6e6
        n_out += 1
        z = r.stop
        if abs(lat - z.lat) < z.lat_range and abs(lon - z.lon) < z.lon_range:
            stop_hits += 1
            if stop_hits >= 2 and v < 0.3:
                trip = None
        else:
            stop_hits = 0
    return len(rows) / (time.perf_counter() - t0), n_out


def memory_per_vehicle(rows, routes, profiles, settings, n: int = 200) -> float:
    # feed each engine up to the middle of its first trip
    mid = next(i for i in range(len(rows)) if rows[i][-1] == "T-A" and rows[i][4] > 5.0) + 6000
    part = rows[:mid]
    gc.collect()
    tracemalloc.start()
    before = tracemalloc.take_snapshot()
    engines = []
    for k in range(n):
        eng = VehicleEngine(f"bus{k}", routes, profiles, None, settings)
        for r in part:
            eng.step(*r)
        if eng.trip is None:
            raise RuntimeError("benchmark setup: the engine is not in a trip")
        engines.append(eng)
    after = tracemalloc.take_snapshot()
    tracemalloc.stop()
    size = sum(s.size_diff for s in after.compare_to(before, "filename"))
    return size / n


#: The clock of the batch section: this process's CPU time, so that the per-core rates do not
#: depend on what else the machine runs (wall time on a shared machine does).
CLOCK = time.process_time


def batch_rates(table, routes, store, settings) -> dict[str, float]:
    """The batch kernel on ``table``: first-call time, kernel-only and whole-fleet rates."""
    from busenergy.engine.batch import _kernel as kn
    from busenergy.engine.batch import fleet as batch_fleet
    from busenergy.engine.fleet import Fleet

    inner = batch_fleet.kernel_run
    spent = [0.0]

    def timed(*args):  # the compiled loop alone (a handful of calls per vehicle and window)
        t0 = CLOCK()
        ret = inner(*args)
        spent[0] += CLOCK() - t0
        return ret

    def one_run(with_start: bool = False) -> tuple[float, float, int]:
        data = copy.deepcopy(store)
        t_start = CLOCK()
        fleet = batch_fleet.BatchFleet(routes, data, settings, True)
        rows = [0]
        spent[0] = 0.0
        t0 = t_start if with_start else CLOCK()
        fleet.feed(table, on_batch=lambda b: rows.__setitem__(0, rows[0] + b.num_rows))
        fleet.finish()
        return CLOCK() - t0, spent[0], rows[0]

    batch_fleet.kernel_run = timed
    try:
        first, _, _ = one_run(with_start=True)  # the first feed (warm-up of the caches)
        runs = [one_run() for _ in range(3)]
    finally:
        batch_fleet.kernel_run = inner
    if inner is kn.run:
        print("(the batch kernel runs its Python reference: built without a C compiler)")
    n = len(table)
    whole = min(r[0] for r in runs)
    kernel = min(r[1] for r in runs)
    fleet_rates = []
    for _ in range(3):
        f = Fleet(routes, copy.deepcopy(store), settings, True)
        t0 = CLOCK()
        f.feed(table, on_batch=lambda b: None)
        fleet_rates.append(n / (CLOCK() - t0))
    return {
        "first_s": first,
        "kernel": n / kernel,
        "batch_fleet": n / whole,
        "sample_fleet": max(fleet_rates),
        "rows": runs[0][2],
    }


def command_times(trips_per_day: int, keep: Path | None = None, runs: int = 3) -> dict[str, Any]:
    """Wall and CPU time of ``busenergy replay`` on one bus's 10 Hz service day, per engine:
    medians of ``runs`` interleaved runs; the predictions and trips CSV compared."""
    exe = str(Path(sys.executable).with_name("busenergy"))
    tmp = Path(keep) if keep else Path(tempfile.mkdtemp(prefix="bench-replay-"))
    tmp.mkdir(parents=True, exist_ok=True)
    sim = tmp / "sim"

    def run(
        *args: str, env: dict[str, str] | None = None, argv0: str | None = None
    ) -> tuple[float, float]:
        """(wall, CPU) seconds of one command; CPU = the child's user + system time."""
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        subprocess.run(
            [argv0 or exe, *args], check=True, stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL, env={**os.environ, **(env or {})},
        )  # fmt: skip
        wall = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
        return wall, cpu

    try:
        if not (sim / "telemetry.parquet").exists():
            run(
                "simulate", "--out", str(sim), "--route", "401", "--buses", "1", "--days", "1",
                "--seed", "3", "--trips-per-day", str(trips_per_day), "--format", "parquet",
            )  # fmt: skip
            for rid in ("401-A", "401-B"):
                run(
                    "profile", "build", "--routes", str(sim / "routes.toml"), "--route", rid,
                    "--store", str(tmp / "base.sqlite"), str(sim / "telemetry.parquet"),
                )  # fmt: skip
        import pyarrow.parquet as pq

        n = pq.read_metadata(sim / "telemetry.parquet").num_rows

        def replay(
            engine: str, tag: str, env: dict[str, str] | None = None
        ) -> tuple[float, float]:
            shutil.copy(tmp / "base.sqlite", tmp / f"{tag}.sqlite")
            return run(
                "replay", "--routes", str(sim / "routes.toml"), "--store",
                str(tmp / f"{tag}.sqlite"), "--out", str(tmp / f"{tag}.csv"), "--trips",
                str(tmp / f"{tag}-trips.csv"), "--engine", engine,
                str(sim / "telemetry.parquet"), env=env,
            )  # fmt: skip

        warm, sample = [], []
        for _ in range(runs):  # interleaved: a busy machine slows each kind alike
            warm.append(replay("batch", "batch"))
            sample.append(replay("sample", "sample"))
        same = filecmp.cmp(tmp / "batch.csv", tmp / "sample.csv", shallow=False) and (
            filecmp.cmp(tmp / "batch-trips.csv", tmp / "sample-trips.csv", shallow=False)
        )
        py = sys.executable
        imports = [
            run("-c", "import busenergy.cli, busenergy.engine.replay, busenergy.store, "
                "busenergy.output, busenergy.telemetry.stream, busenergy.engine.batch.fleet",
                argv0=py)
            for _ in range(runs)
        ]  # fmt: skip
        bare = [run("-c", "pass", argv0=py) for _ in range(runs)]

        def median(xs: list[tuple[float, float]]) -> tuple[float, float]:
            return statistics.median(x[0] for x in xs), statistics.median(x[1] for x in xs)

        return {
            "samples": n,
            "sample": median(sample),
            "warm": median(warm),
            "same": same,
            "interpreter": median(bare),
            "imports": median(imports),
        }
    finally:
        if keep is None:
            shutil.rmtree(tmp, ignore_errors=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trips", type=int, default=8, help="trips in the synthetic day")
    ap.add_argument(
        "--command-trips",
        type=int,
        default=32,
        help="trips in the simulated 10 Hz service day of the whole-command timing "
        "(32 on line 401: about 16 h); 0 skips it",
    )
    ap.add_argument("--keep", type=Path, default=None, help="keep the command's files here")
    ap.add_argument("--runs", type=int, default=3, help="runs per command timing (median)")
    args = ap.parse_args()
    routes = route_set(length_m=8600.0)
    frame = make_day(n_trips=args.trips, length_m=8600.0, seed=11)
    table = table_from_frame(frame)
    store = MemoryStore()
    build_profile(table, routes, "T-A", store)
    build_profile(table, routes, "T-B", store)
    profiles = RouteProfiles(store)
    cols = [table.frame[c].to_numpy(dtype=float).tolist() for c in STEP_COLUMNS]
    rid = table.frame["route_id"].astype(str).tolist()
    rows = [(*vals, r) for *vals, r in zip(*cols, rid, strict=True)]
    settings = EngineSettings(learning=False)
    import busenergy.engine.vehicle as vehicle_module

    compiled = not vehicle_module.__file__.endswith(".py")
    print(f"data: {len(rows):,} samples of one bus, {args.trips} trips of 8.6 km, 10 Hz")
    print(
        "engine build: "
        + (
            "mypyc-compiled hot path"
            if compiled
            else "pure Python (BUSENERGY_PURE_PYTHON=1 or no compiler)"
        )
    )
    rates = [engine_rate(rows, routes, profiles, settings) for _ in range(3)]
    rate, n_pred = max(rates)
    src_np, _ = source_rate(rows, routes, profiles, python_loop=False)
    part = rows[: len(rows) // 4]  # the plain loop is slow: a quarter of the day
    src_py, _ = source_rate(part, routes, profiles, python_loop=True)
    mem = memory_per_vehicle(rows, routes, profiles, settings)
    print(
        f"engine:                     {rate:12,.0f} samples/s per core "
        f"({n_pred:,} prediction rows; best of 3)"
    )
    print(
        f"source algorithm, numpy:    {src_np:12,.0f} samples/s per core "
        f"(O(profile) numpy sums per sample)"
    )
    print(
        f"source algorithm, loop:     {src_py:12,.0f} samples/s per core "
        f"(O(profile) Python loop per sample, first quarter of the day)"
    )
    print(f"ratio engine/source numpy:  {rate / src_np:12,.1f} x")
    print(f"ratio engine/source loop:   {rate / src_py:12,.1f} x")
    print(
        f"memory:                     {mem / 1024:12,.1f} kB per vehicle mid-trip "
        f"(tracemalloc, 200 engines)"
    )
    print()
    print("batch kernel (busenergy.engine.batch), same data, learning off (CPU time):")
    br = batch_rates(table, routes, store, settings)
    print(
        f"kernel loop alone:          {br['kernel']:12,.0f} samples/s per core "
        f"(best of 3; aim >= 2,000,000)"
    )
    print(
        f"BatchFleet.feed:            {br['batch_fleet']:12,.0f} samples/s per core "
        f"({br['rows']:,} prediction rows as RecordBatches)"
    )
    print(f"per-sample Fleet.feed:      {br['sample_fleet']:12,.0f} samples/s per core")
    print(f"ratio kernel/per-sample:    {br['kernel'] / br['sample_fleet']:12,.1f} x")
    print(f"ratio BatchFleet/Fleet:     {br['batch_fleet'] / br['sample_fleet']:12,.1f} x")
    print(f"first feed (BatchFleet built, first window): {br['first_s']:.2f} s")
    if args.command_trips > 0:
        ct = command_times(args.command_trips, args.keep, args.runs)
        n = ct["samples"]
        print()
        print(
            f"busenergy replay, one bus, 10 Hz, line 401, {args.command_trips} trips "
            f"({n:,} samples), the whole command, medians of {args.runs} runs:"
        )
        print("                              wall [s]   CPU [s] (user + system of the command)")
        for label, key in (("--engine sample:", "sample"), ("batch (C kernel):", "warm")):
            wall, cpu = ct[key]
            print(f"{label:28s}{wall:10,.2f}{cpu:10,.2f}")
        base_wall, base_cpu = ct["sample"]
        wall, cpu = ct["warm"]
        print(f"{'ratio sample/batch:':28s}{base_wall / wall:9,.1f}x{base_cpu / cpu:9,.1f}x"
              "  (aim >= 4)")  # fmt: skip
        print("fixed costs of the batch command (floor):")
        kernel_s = n / br["kernel"]
        for label, key in (
            ("interpreter alone:", "interpreter"),
            ("interpreter + imports:", "imports"),
        ):
            wall, cpu = ct[key]
            print(f"{label:28s}{wall:10,.2f}{cpu:10,.2f}")
        print(f"{'kernel loop, these samples:':28s}{kernel_s:10,.2f}{kernel_s:10,.2f}"
              "  (at the kernel rate above)")  # fmt: skip
        floor = ct["imports"][1] + kernel_s
        print(
            f"CPU floor (imports + kernel): {floor:.2f} s -> at most "
            f"{base_cpu / floor:.1f}x the per-sample command's CPU"
        )
        print(f"predictions and trips CSV identical: {'yes' if ct['same'] else 'NO'}")
        if not ct["same"]:
            raise SystemExit(1)
    if not math.isfinite(rate):
        raise SystemExit(1)


if __name__ == "__main__":
    main()
