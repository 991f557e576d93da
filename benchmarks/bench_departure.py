"""What is known at departure: pre-trip and early forecast errors with the departure prior.

    python benchmarks/bench_departure.py [--routes 401,BT] [--seeds 3,11] [--buses 2]
                                         [--days 3] [--start 2026-01-12]
                                         [--eval-date 2026-07-13] [--faults ""]
                                         [--shares 0,0.5,0.8] [--taus 3600,3600]
                                         [--plot docs/departure-prior.png]

Issue 12, point 3. Per route pair and seed: simulates ``--days`` service days from
``--start`` (both directions), builds the base profiles from all days but the last and
replays the last day with learning (``evaluate.guarantee.guarantee_study``). With
``--eval-date`` the evaluated day is simulated on its own on that date (other season and
weather, seed + 1000) and all ``--days`` days train. Every engine setting differs only in
``prior_recent_share`` (0 = the source's start: unladen mass, gain 1) and the decay times
``--taus`` (mass, aux) [s]. Prints, per setting, the mean over trips of the error of the
source's pre-trip (normative) estimate, of the forecast at departure (the trip's first
projection: from the prior) and of the forecast at 10, 25, 50 and 90 % of the distance,
|estimate - measured| / measured [%], and each as a ratio to share 0 in the same process.
``--plot`` draws the all-cases means of the first and the last share over the distance.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import pandas as pd

from busenergy.engine import EngineSettings, build_profile, replay
from busenergy.evaluate.guarantee import trip_errors
from busenergy.routes import load_routes
from busenergy.sim import FleetConfig, simulate_fleet
from busenergy.sim.cli import ROUTE_PAIRS, parse_faults, routes_for_geometries
from busenergy.sim.vehicles import get_bus_type
from busenergy.store import open_store
from busenergy.telemetry import table_from_frame

COLUMNS = ("offline_pct", "forecast_0_pct", "forecast_10_pct", "forecast_25_pct")
COLUMNS += ("forecast_50_pct", "forecast_90_pct")
HEADS = ("normative", "departure", "10 %", "25 %", "50 %", "90 %")
AT = (0.0, 0.1, 0.25, 0.5, 0.9)


def _simulate(route: str, seed: int, args: argparse.Namespace) -> tuple[pd.DataFrame, float]:
    pair = ROUTE_PAIRS[route]
    geoms = pair.geometries()

    def run(start: str, days: int, s: int) -> tuple[pd.DataFrame, pd.DataFrame]:
        cfg = FleetConfig(
            routes=tuple(geoms.values()),
            n_buses=args.buses,
            n_days=days,
            start_date=start,
            seed=s,
            weather=pair.weather(s),
            utc_offset_h=pair.utc_offset_h,
            faults=parse_faults(args.faults),
            vehicle_prefix="bus-",
        )
        sim = simulate_fleet(cfg)
        return sim.telemetry, sim.truth

    if args.eval_date:
        tel_a, _ = run(args.start, args.days, seed)
        tel_b, truth_b = run(args.eval_date, 1, seed + 1000)
        tel = pd.concat([tel_a, tel_b], ignore_index=True)
        train_until = float(truth_b["start_time"].min()) - 600.0
    else:
        tel, truth = run(args.start, args.days, seed)
        last_day = truth["date"].max()
        train_until = float(truth.loc[truth["date"] == last_day, "start_time"].min()) - 600.0
    tel = tel.assign(vehicle_id=tel["vehicle_id"].astype(str), route_id=tel["route_id"].astype(str))
    return tel, train_until


def _study(
    tel: pd.DataFrame,
    routes_path: Path,
    route_ids: list[str],
    train_until: float,
    store_path: str,
    settings: EngineSettings,
) -> pd.DataFrame:
    """Base profiles from the rows before ``train_until``, replay the rest (learning on)."""
    route_set = load_routes(routes_path)
    train = table_from_frame(tel[tel["time"] < train_until], label="train")
    valid = table_from_frame(tel[tel["time"] >= train_until], label="validation")
    with open_store(store_path) as store:
        for rid in route_ids:
            build_profile(train, route_set, rid, store, settings=settings)
        res = replay(valid, route_set, store, settings)
    return trip_errors(res.trips, res.predictions, at=AT)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--routes", default="401,BT")
    ap.add_argument("--seeds", default="3,11")
    ap.add_argument("--buses", type=int, default=2)
    ap.add_argument("--days", type=int, default=3)
    ap.add_argument("--start", default="2026-01-12")
    ap.add_argument("--eval-date", default="")
    ap.add_argument("--faults", default="")
    ap.add_argument("--shares", default="0,0.5,0.8")
    ap.add_argument("--taus", default="3600,3600")
    ap.add_argument("--plot", default="")
    args = ap.parse_args(argv)
    tau_m, tau_a = (float(v) for v in args.taus.split(","))
    base = EngineSettings(prior_mass_tau_s=tau_m, prior_aux_tau_s=tau_a)
    shares = [float(v) for v in args.shares.split(",")]
    totals: dict[float, list[pd.DataFrame]] = {s: [] for s in shares}
    for route in args.routes.split(","):
        for seed in (int(v) for v in args.seeds.split(",")):
            t0 = time.perf_counter()
            tel, train_until = _simulate(route, seed, args)
            geoms = ROUTE_PAIRS[route].geometries()
            print(
                f"\n{route} seed {seed}: {args.buses} buses, {args.days} day(s) from "
                f"{args.start}"
                + (f", evaluated on {args.eval_date}" if args.eval_date else "")
                + f", faults {args.faults or 'none'}"
                + f" (simulated in {time.perf_counter() - t0:.0f} s)"
            )
            print(f"{'share':>6s} {'trips':>6s} " + " ".join(f"{h:>9s}" for h in HEADS))
            with tempfile.TemporaryDirectory() as tmp:
                routes = Path(tmp) / "routes.toml"
                routes_for_geometries(
                    list(geoms.values()),
                    routes,
                    get_bus_type("18m").chassis.unladen_mass_kg,
                    "18m",
                )
                for k, share in enumerate(shares):
                    settings = replace(base, prior_recent_share=share)
                    errors = _study(tel, routes, list(geoms), train_until, f"{tmp}/s{k}.sqlite",
                                    settings)  # fmt: skip
                    errors = errors.assign(case=f"{route}/{seed}")
                    totals[share].append(errors)
                    m = errors[list(COLUMNS)].mean()
                    print(
                        f"{share:6.2f} {len(errors):6d} "
                        + " ".join(f"{m[c]:9.2f}" for c in COLUMNS)
                    )
    print("\nall cases, mean over trips [%] (ratio to share 0)")
    print(f"{'share':>6s} " + " ".join(f"{h:>13s}" for h in HEADS))
    ref = pd.concat(totals[shares[0]])[list(COLUMNS)].mean()
    means = {}
    for share in shares:
        m = pd.concat(totals[share])[list(COLUMNS)].mean()
        means[share] = m
        print(f"{share:6.2f} " + " ".join(f"{m[c]:6.2f} ({m[c] / ref[c]:4.2f})" for c in COLUMNS))
    if args.plot:
        _plot(means, shares, args)


def _plot(means: dict[float, pd.Series], shares: list[float], args: argparse.Namespace) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = [0, 10, 25, 50, 90]
    cols = COLUMNS[1:]
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    for share, style, label in (
        (shares[0], "o--", "each trip starts from the route profile"),
        (shares[-1], "o-", "each trip starts from what the bus's last trip showed"),
    ):
        ax.plot(x, [means[share][c] for c in cols], style, label=label)
    ax.set_xlabel("forecast made at this share of the trip's distance [%] (0: at departure)")
    ax.set_ylabel("error of the trip-energy forecast [%]")
    ax.set_title(f"routes {args.routes}, seeds {args.seeds}: mean over held-out trips", fontsize=9)
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(args.plot, dpi=110)
    print(f"plot: {args.plot}")


if __name__ == "__main__":
    main()
