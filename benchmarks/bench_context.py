"""Context at departure: pre-trip and early forecast errors with the context model (issue 12).

    python benchmarks/bench_context.py [--cases 401:3:2026-01-19:2026-01-22,...]
                                       [--buses 2] [--days 3] [--eval-buses 3]
                                       [--engine sample|batch] [--settings prior,both]
                                       [--no-ambient]

Issue 12, points 4 and 5. Each case ``route:seed:train_start:eval_date[:mix_start]``
simulates ``--days`` training days of ``--buses`` buses from ``train_start`` (seed), and,
with ``mix_start``, as many days from that date too (seed + 500; a mixed-season
training set); builds the base profiles (and their context models) from them, then
replays ``--eval-buses`` buses on one held-out day ``eval_date`` (seed + 1000: other
buses, other weather) with learning on. Four engine settings, all else default:
``neither`` (no departure prior, no context), ``prior`` (the departure prior only, the
default), ``context`` (the context only) and ``both``. Prints per case and setting the
mean over trips of |forecast - measured| / measured [%] at departure (the trip's first
projection) and at 10, 25, 50 and 90 % of the distance, and the all-cases means as
ratios to ``prior`` (the departure prior alone) in the same process. ``--no-ambient``
drops the ``ambient_temperature`` column (telemetry without it).
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import pandas as pd

from busenergy.engine import EngineSettings, build_profile, replay
from busenergy.evaluate.guarantee import trip_errors
from busenergy.routes import load_routes
from busenergy.sim import FleetConfig, simulate_fleet
from busenergy.sim.cli import ROUTE_PAIRS, routes_for_geometries
from busenergy.sim.vehicles import get_bus_type
from busenergy.store import open_store
from busenergy.telemetry import table_from_frame

COLUMNS = ("forecast_0_pct", "forecast_10_pct", "forecast_25_pct")
COLUMNS += ("forecast_50_pct", "forecast_90_pct")
HEADS = ("departure", "10 %", "25 %", "50 %", "90 %")
AT = (0.0, 0.1, 0.25, 0.5, 0.9)
DEFAULT_CASES = (
    "401:3:2026-01-19:2026-01-22,"  # same season, other seed and buses
    "401:3:2026-01-19:2026-07-15,"  # other season
    "401:3:2026-01-19:2026-04-15:2026-07-06,"  # mixed training (Jan + Jul), April held out
    "BT:8:2026-01-19:2026-07-15"  # another route, other season
)


def _simulate(route: str, start: str, days: int, buses: int, seed: int) -> pd.DataFrame:
    pair = ROUTE_PAIRS[route]
    cfg = FleetConfig(
        routes=tuple(pair.geometries().values()),
        n_buses=buses,
        n_days=days,
        start_date=start,
        seed=seed,
        weather=pair.weather(seed),
        utc_offset_h=pair.utc_offset_h,
        vehicle_prefix=f"bus{seed}-",
    )
    tel = simulate_fleet(cfg).telemetry
    return tel.assign(
        vehicle_id=tel["vehicle_id"].astype(str), route_id=tel["route_id"].astype(str)
    )


SETTINGS = {
    "neither": EngineSettings(prior_recent_share=0.0, context_profiles=False),
    "prior": EngineSettings(context_profiles=False),
    "context": EngineSettings(prior_recent_share=0.0, context_profiles=True),
    "both": EngineSettings(context_profiles=True),
}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--cases", default=DEFAULT_CASES)
    ap.add_argument("--buses", type=int, default=2)
    ap.add_argument("--days", type=int, default=3)
    ap.add_argument("--eval-buses", type=int, default=3)
    ap.add_argument("--engine", default="sample", choices=("sample", "batch"))
    ap.add_argument("--settings", default=",".join(SETTINGS))
    ap.add_argument(
        "--no-ambient",
        action="store_true",
        help="drop the ambient_temperature column (training and held out)",
    )
    args = ap.parse_args(argv)
    names = args.settings.split(",")
    totals: dict[str, list[pd.DataFrame]] = {n: [] for n in names}
    for case in args.cases.split(","):
        parts = case.split(":")
        route, seed, start, eval_date = parts[0], int(parts[1]), parts[2], parts[3]
        mix = parts[4] if len(parts) > 4 else ""
        t0 = time.perf_counter()
        train = _simulate(route, start, args.days, args.buses, seed)
        if mix:
            train = pd.concat(
                [train, _simulate(route, mix, args.days, args.buses, seed + 500)],
                ignore_index=True,
            ).sort_values("time", kind="stable")
        valid = _simulate(route, eval_date, 1, args.eval_buses, seed + 1000)
        if args.no_ambient:
            train = train.drop(columns=["ambient_temperature"])
            valid = valid.drop(columns=["ambient_temperature"])
        print(
            f"\n{route} seed {seed}: train {args.buses} buses x {args.days} days from {start}"
            + (f" and from {mix}" if mix else "")
            + f"; held out {args.eval_buses} buses on {eval_date}"
            f" (simulated in {time.perf_counter() - t0:.0f} s)"
        )
        geoms = ROUTE_PAIRS[route].geometries()
        with tempfile.TemporaryDirectory() as tmp:
            routes_path = Path(tmp) / "routes.toml"
            routes_for_geometries(
                list(geoms.values()), routes_path, get_bus_type("18m").chassis.unladen_mass_kg,
                "18m",
            )  # fmt: skip
            route_set = load_routes(routes_path)
            base_store = f"{tmp}/base.sqlite"
            with open_store(base_store) as store:
                for rid in geoms:
                    res = build_profile(
                        table_from_frame(train, label="train"), route_set, rid, store
                    )
                    ctx = res.profile.provenance.get("context", {})
                    aux = ctx.get("aux")
                    print(
                        f"  {rid}: context from {ctx.get('trips')} trips; aux "
                        + ("constant" if aux is None else f"V {aux['coef']}")
                        + f", drive {'line' if ctx.get('drive') else 'constant'}, pace k="
                        f"{ctx.get('pace', {}).get('shrink')}, load k="
                        f"{ctx.get('load', {}).get('shrink')}"
                    )
            table = table_from_frame(valid, label="validation")
            print(f"  {'setting':>8s} {'trips':>6s} " + " ".join(f"{h:>9s}" for h in HEADS))
            for k, name in enumerate(names):
                path = f"{tmp}/s{k}.sqlite"
                shutil.copy(base_store, path)
                with open_store(path) as store:
                    out = replay(table, route_set, store, replace(SETTINGS[name]),
                                 engine=args.engine)  # fmt: skip
                errors = trip_errors(out.trips, out.predictions, at=AT).assign(case=case)
                totals[name].append(errors)
                m = errors[list(COLUMNS)].mean()
                print(f"  {name:>8s} {len(errors):6d} " + " ".join(f"{m[c]:9.2f}" for c in COLUMNS))
    print("\nall cases, mean over trips [%] (ratio to 'prior')")
    print(f"{'setting':>8s} " + " ".join(f"{h:>13s}" for h in HEADS))
    ref = pd.concat(totals["prior"])[list(COLUMNS)].mean() if "prior" in totals else None
    for name in names:
        m = pd.concat(totals[name])[list(COLUMNS)].mean()
        print(
            f"{name:>8s} "
            + " ".join(
                f"{m[c]:6.2f} ({m[c] / ref[c]:4.2f})" if ref is not None else f"{m[c]:13.2f}"
                for c in COLUMNS
            )
        )


if __name__ == "__main__":
    main()
