"""Engine throughput and memory per vehicle, against the source's per-sample algorithm.

Run: ``make bench`` (or ``python benchmarks/bench_engine.py [--trips N] [--vehicles N]``).

Prints, measured in this process on the same data:

- samples per second per core through :class:`busenergy.engine.VehicleEngine` (cleaning,
  trip detection, both filters, projections, checks, trip recording; learning off),
- samples per second of a straightforward implementation of the source's algorithm, which
  recomputes the reference integrals from the profile on every sample (its O(profile)
  loop, here as numpy sums over the profile prefix, already faster than a Python loop),
- their ratio,
- memory per vehicle: tracemalloc's bytes for 200 engines mid-trip, divided by 200.
"""

from __future__ import annotations

import argparse
import gc
import math
import sys
import time
import tracemalloc
from pathlib import Path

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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trips", type=int, default=8, help="trips in the synthetic day")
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
    if not math.isfinite(rate):
        raise SystemExit(1)


if __name__ == "__main__":
    main()
