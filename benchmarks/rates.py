"""The engine at 0.2, 1, 10 and 20 Hz on the same simulated days (issue 7): print figures.

    python benchmarks/rates.py [--buses 3] [--days 4] [--seed 7]

Simulated line 401 (as ``make demo``); base profiles from all days but the last, built at
each rate from that rate's data; every day replayed at that rate with learning; the last
day's trips are evaluated: measured trip energy against the same trip at 10 Hz, and the
end-of-trip forecast error at 50 % and 90 % of the distance against the trip's own final
measured energy.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from busenergy.evaluate.rates import rate_study
from busenergy.sim import FleetConfig, simulate_fleet
from busenergy.sim.cli import ROUTE_PAIRS, routes_for_geometries
from busenergy.sim.vehicles import get_bus_type

RATES = (
    ("10 Hz", 10.0, False, "instant"),
    ("20 Hz", 20.0, False, "instant"),
    ("1 Hz snapshots", 1.0, False, "instant"),
    ("1 Hz irregular snapshots", 1.0, True, "instant"),
    ("0.2 Hz snapshots", 0.2, False, "instant"),
    ("1 Hz interval means", 1.0, False, "interval_mean"),
    ("1 Hz irregular means", 1.0, True, "interval_mean"),
    ("0.2 Hz interval means", 0.2, False, "interval_mean"),
)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--buses", type=int, default=3)
    ap.add_argument("--days", type=int, default=4)
    ap.add_argument("--seed", type=int, default=7)
    args = ap.parse_args(argv)
    pair = ROUTE_PAIRS["401"]
    geoms = pair.geometries()
    cfg = FleetConfig(
        routes=tuple(geoms.values()),
        n_buses=args.buses,
        n_days=args.days,
        seed=args.seed,
        weather=pair.weather(args.seed),
        utc_offset_h=pair.utc_offset_h,
        vehicle_prefix="bus-",
    )
    t0 = time.perf_counter()
    sim = simulate_fleet(cfg)
    tel = sim.telemetry
    tel = tel.assign(vehicle_id=tel["vehicle_id"].astype(str), route_id=tel["route_id"].astype(str))
    last_day = sim.truth["date"].max()
    train_until = float(sim.truth.loc[sim.truth["date"] == last_day, "start_time"].min()) - 600.0
    with tempfile.TemporaryDirectory() as tmp:
        routes = Path(tmp) / "routes.toml"
        routes_for_geometries(
            list(geoms.values()), routes, get_bus_type("18m").chassis.unladen_mass_kg, "18m"
        )
        results = rate_study(tel, str(routes), list(geoms), train_until, RATES, tmp)
    print(
        f"line 401, {args.buses} buses x {args.days} days (seed {args.seed}), evaluated: "
        f"last day; {time.perf_counter() - t0:.0f} s"
    )
    header = (
        f"{'rate':28s} {'samples':>9s} {'trips':>5s} {'meas vs 10 Hz mean/max %':>25s} "
        f"{'fcst 50 %':>9s} {'fcst 90 %':>9s} {'reliab %':>8s} {'gaps':>5s} {'bridged kWh':>11s}"
    )
    print(header)
    for r in results:
        s = r.summary()
        print(
            f"{r.label:28s} {r.samples:9d} {int(s['trips']):5d} "
            f"{s['measured_vs_10hz_mean_pct']:12.3f} / {s['measured_vs_10hz_max_pct']:6.3f}    "
            f"{s['forecast_50_pct']:9.2f} {s['forecast_90_pct']:9.2f} {s['reliability_pct']:8.1f} "
            f"{int(s['gaps']):5d} {s['bridged_kwh']:11.3f}"
        )
    sys.stdout.flush()


if __name__ == "__main__":
    main()
