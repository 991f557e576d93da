"""Engine snapshots: bytes per vehicle and the time to take and restore one.

Run: ``python benchmarks/bench_snapshot.py [--route CNS-130] [--hz 10] [--seed 3]``.

Simulates one bus for two days on a built-in route pair, builds the base profiles from
the first day and runs the second through one engine (learning on). In every trip it
takes a snapshot (:mod:`busenergy.engine.snapshot`) at 5, 10, 20 and 30 minutes after the
departure (as far as the trip lasts) and prints its size: compressed (the default), not
compressed, and with the profile tables carried along. It then prints the time to take
and to restore a snapshot mid-trip against the engine's own time per sample (measured in
the same process), and checks that the restored engine goes on to the same numbers.
"""

from __future__ import annotations

import argparse
import copy
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from busenergy.engine import EngineSettings, build_profile  # noqa: E402
from busenergy.engine import vehicle as vehicle_module  # noqa: E402
from busenergy.engine.fleet import iter_samples  # noqa: E402
from busenergy.engine.learning import Learner, RouteProfiles  # noqa: E402
from busenergy.engine.snapshot import restore_engine, snapshot_engine  # noqa: E402
from busenergy.engine.vehicle import VehicleEngine  # noqa: E402
from busenergy.routes import load_routes  # noqa: E402
from busenergy.sim import FleetConfig, simulate_fleet  # noqa: E402
from busenergy.sim.cli import ROUTE_PAIRS, routes_for_geometries  # noqa: E402
from busenergy.sim.vehicles import get_bus_type  # noqa: E402
from busenergy.store.memory import MemoryStore  # noqa: E402
from busenergy.telemetry.readers import table_from_frame  # noqa: E402

MARKS_MIN = (5, 10, 20, 30)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--route", default="CNS-130")
    ap.add_argument("--hz", type=float, default=10.0)
    ap.add_argument("--seed", type=int, default=3)
    args = ap.parse_args(argv)
    compiled = not vehicle_module.__file__.endswith(".py")
    pair = ROUTE_PAIRS[args.route]
    geoms = pair.geometries()
    cfg = FleetConfig(
        routes=tuple(geoms.values()),
        n_buses=1,
        n_days=2,
        seed=args.seed,
        hz=args.hz,
        weather=pair.weather(args.seed),
        utc_offset_h=pair.utc_offset_h,
    )
    t0 = time.perf_counter()
    sim = simulate_fleet(cfg)
    tel = sim.telemetry
    tel = tel.assign(vehicle_id=tel["vehicle_id"].astype(str), route_id=tel["route_id"].astype(str))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "routes.toml"
        routes_for_geometries(
            list(geoms.values()), path, get_bus_type("18m").chassis.unladen_mass_kg, "18m"
        )
        routes = load_routes(path)
    day2 = float(sim.truth.loc[sim.truth["date"] == sim.truth["date"].max(), "start_time"].min())
    first = tel[tel["time"] < day2 - 600.0]
    second = tel[tel["time"] >= day2 - 600.0]
    store = MemoryStore()
    for rid in routes.ids:
        build_profile(table_from_frame(first), routes, rid, store)
    samples = list(iter_samples(table_from_frame(second)))
    settings = EngineSettings()
    print(
        f"route {args.route}, 1 bus, {args.hz:g} Hz, seed {args.seed}: {len(samples):,} samples "
        f"on day 2 (simulated and profiles built in {time.perf_counter() - t0:.0f} s); "
        f"engine {'compiled (mypyc)' if compiled else 'pure Python'}"
    )

    def fresh(st: MemoryStore) -> tuple[RouteProfiles, Learner]:
        prof = RouteProfiles(st, use_updated=settings.learning)
        return prof, Learner(st, prof, history_trips=settings.update_history_trips)

    prof, learner = fresh(store)
    eng = VehicleEngine("bus-000", routes, prof, learner, settings)
    sizes: dict[int, list[tuple[int, int, int]]] = {m: [] for m in MARKS_MIN}
    durations: list[float] = []
    marks_left: list[int] = []
    mid: tuple[int, bytes] | None = None
    t_step = 0.0
    for i, (_v, rid, t, lat, lon, hdg, v, odo, vb, ib, vd, idr) in enumerate(samples):
        before = eng.trip
        s0 = time.perf_counter()
        eng.step(t, lat, lon, hdg, v, odo, vb, ib, vd, idr, rid)
        t_step += time.perf_counter() - s0
        trip = eng.trip
        if trip is not None and trip is not before:
            marks_left = list(MARKS_MIN)
        if before is not None and trip is None:
            durations.append(eng.completed[-1].end_time - eng.completed[-1].start_time)
        if trip is not None and marks_left and t - trip.t0 >= 60.0 * marks_left[0]:
            m = marks_left.pop(0)
            sizes[m].append(
                (
                    len(snapshot_engine(eng)),
                    len(snapshot_engine(eng, compress=False)),
                    len(snapshot_engine(eng, embed_profile=True)),
                )
            )
            if mid is None and m == MARKS_MIN[-1]:
                mid = (i + 1, snapshot_engine(eng))
    eng.finish()
    per_sample_us = t_step / len(samples) * 1e6
    print(
        f"{len(durations)} trips, {statistics.mean(durations) / 60:.1f} min mean, "
        f"{max(durations) / 60:.1f} min longest; engine {per_sample_us:.2f} us per sample"
    )
    print("\nsnapshot size mid-trip [bytes]: median (min-max) over trips")
    print(f"{'after':>8} {'trips':>5} {'compressed':>22} {'uncompressed':>22} {'+profile':>22}")
    for m in MARKS_MIN:
        rows = sizes[m]
        if not rows:
            print(f"{m:>5} min {0:>5}   (no trip lasted this long)")
            continue
        cols = []
        for k in range(3):
            vals = [r[k] for r in rows]
            cols.append(f"{int(statistics.median(vals)):,} ({min(vals):,}-{max(vals):,})")
        print(f"{m:>5} min {len(rows):>5} {cols[0]:>22} {cols[1]:>22} {cols[2]:>22}")
    if mid is None:
        return
    cut, data = mid
    # time to take and restore, against a step, the same engine state
    store_b = MemoryStore()
    for rid in routes.ids:
        build_profile(table_from_frame(first), routes, rid, store_b)
    prof, learner = fresh(store_b)
    eng_b = VehicleEngine("bus-000", routes, prof, learner, settings)
    for _v, rid, t, lat, lon, hdg, v, odo, vb, ib, vd, idr in samples[:cut]:
        eng_b.step(t, lat, lon, hdg, v, odo, vb, ib, vd, idr, rid)
    store_c = copy.deepcopy(store_b)  # the restored engine's own copy of the store state
    n = 200
    for compress in (True, False):
        s0 = time.perf_counter()
        for _ in range(n):
            out = snapshot_engine(eng_b, compress=compress)
        take_us = (time.perf_counter() - s0) / n * 1e6
        s0 = time.perf_counter()
        for _ in range(n):
            restore_engine(out, routes, prof, learner, settings, True)
        back_us = (time.perf_counter() - s0) / n * 1e6
        print(
            f"\n{'compressed' if compress else 'uncompressed'} ({len(out):,} B): take "
            f"{take_us:.0f} us = {take_us / per_sample_us:.0f} samples' time, restore "
            f"{back_us:.0f} us = {back_us / per_sample_us:.0f} samples' time"
        )
    # the restored engine goes on to the same numbers as the one never stopped
    prof_c, learner_c = fresh(store_c)
    eng_c = restore_engine(data, routes, prof_c, learner_c, settings, True)
    rest = samples[cut:]
    same = 0
    for _v, rid, t, lat, lon, hdg, v, odo, vb, ib, vd, idr in rest:
        a = eng_b.step(t, lat, lon, hdg, v, odo, vb, ib, vd, idr, rid)
        b = eng_c.step(t, lat, lon, hdg, v, odo, vb, ib, vd, idr, rid)
        same += a == b
    print(f"\nrestored at sample {cut:,}: {same:,} of {len(rest):,} later outputs equal")


if __name__ == "__main__":
    main()
