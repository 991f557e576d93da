"""Simulator throughput: rows per second to simulate a fleet day and to write it.

Run: ``python benchmarks/bench_sim.py [--buses 20] [--trips 8] [--length-m 8600]``.

Simulates ``--buses`` buses for one day of ``--trips`` trips each on a synthetic route
pair, writes the outputs (CSV and Parquet) to a temporary folder and prints rows, seconds,
rows per second and file sizes. (It was a test that measured and asserted nothing.)
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from busenergy.sim import FleetConfig, simulate_fleet, write_outputs  # noqa: E402
from busenergy.sim.synthetic import synthetic_route_pair  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--buses", type=int, default=20)
    ap.add_argument("--trips", type=int, default=8, help="trips per bus and day")
    ap.add_argument("--length-m", type=float, default=8600.0, help="route length [m]")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    a, b = synthetic_route_pair("T8", length_m=args.length_m, seed=args.seed)
    cfg = FleetConfig(
        routes=(a, b), n_buses=args.buses, trips_per_bus_day=args.trips, seed=args.seed
    )
    t0 = time.perf_counter()
    res = simulate_fleet(cfg)
    t1 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        paths = write_outputs(res, Path(tmp))
        t2 = time.perf_counter()
        csv_mb = paths["telemetry.csv"].stat().st_size / 1e6
        pq_mb = paths["telemetry.parquet"].stat().st_size / 1e6
    rows = len(res.telemetry)
    print(
        f"{args.buses} buses x 1 day x {args.trips} trips of {args.length_m / 1000:.1f} km: "
        f"{rows:,} rows; simulate {t1 - t0:.1f} s ({rows / (t1 - t0):,.0f} rows/s), "
        f"write {t2 - t1:.1f} s ({rows / (t2 - t1):,.0f} rows/s); "
        f"csv {csv_mb:.0f} MB, parquet {pq_mb:.0f} MB"
    )


if __name__ == "__main__":
    main()
