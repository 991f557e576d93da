"""Context at departure: pre-trip and early forecast errors with the context model (issue 12).

    python benchmarks/bench_context.py [--cases 401:3:2026-01-19:2026-01-22,...]
                                       [--buses 2] [--days 3] [--eval-buses 3]
                                       [--engine sample|batch] [--settings prior,both]
                                       [--no-ambient] [--plot docs/context-departure.png]
                                       [--trips-out trips.csv] [--replot trips.csv]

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
drops the ``ambient_temperature`` column (telemetry without it). ``--plot`` draws, for
the first and the last setting, the mean error at departure of all cases' trips by the
outside temperature at departure and by the local departure time; ``--trips-out`` writes
every trip's errors, ``--replot`` draws ``--plot`` again from such a file.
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
from busenergy.sim import simulate_fleet
from busenergy.sim.cli import ROUTE_PAIRS, routes_for_geometries
from busenergy.sim.vehicles import get_bus_type
from busenergy.store import open_store
from busenergy.telemetry import table_from_frame

COLUMNS = ("forecast_0_pct", "forecast_10_pct", "forecast_25_pct")
COLUMNS += ("forecast_50_pct", "forecast_90_pct")
HEADS = ("departure", "10 %", "25 %", "50 %", "90 %")
AT = (0.0, 0.1, 0.25, 0.5, 0.9)
#: Bands of the plot: outside temperature at departure [degC] and local departure hour [h].
TEMP_BANDS_C = (-40.0, -5.0, 0.0, 5.0, 10.0, 15.0, 20.0, 25.0, 60.0)
HOUR_BANDS_H = (0.0, 6.0, 7.0, 8.0, 9.0, 10.0, 12.0, 15.0, 19.0, 24.0)
DEFAULT_CASES = (
    "401:3:2026-01-19:2026-01-22,"  # same season, other seed and buses
    "401:3:2026-01-19:2026-07-15,"  # other season
    "401:3:2026-01-19:2026-04-15:2026-07-06,"  # mixed training (Jan + Jul), April held out
    "BT:8:2026-01-19:2026-07-15"  # another route, other season
)


def _simulate(route: str, start: str, days: int, buses: int, seed: int) -> pd.DataFrame:
    cfg = ROUTE_PAIRS[route].fleet_config(
        seed, n_buses=buses, n_days=days, start_date=start, vehicle_prefix=f"bus{seed}-"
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
    ap.add_argument("--plot", default="", help="PNG to draw (see above)")
    ap.add_argument("--trips-out", default="", help="CSV of every trip's errors per setting")
    ap.add_argument("--replot", default="", help="draw --plot from a --trips-out CSV, run nothing")
    ap.add_argument(
        "--no-ambient",
        action="store_true",
        help="drop the ambient_temperature column (training and held out)",
    )
    args = ap.parse_args(argv)
    names = args.settings.split(",")
    if args.replot:
        saved = pd.read_csv(args.replot)
        _plot({n: saved[saved["setting"] == n] for n in names}, names, args)
        return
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
            offset_s = 3600.0 * ROUTE_PAIRS[route].utc_offset_h
            print(f"  {'setting':>8s} {'trips':>6s} " + " ".join(f"{h:>9s}" for h in HEADS))
            for k, name in enumerate(names):
                path = f"{tmp}/s{k}.sqlite"
                shutil.copy(base_store, path)
                with open_store(path) as store:
                    out = replay(table, route_set, store, replace(SETTINGS[name]),
                                 engine=args.engine)  # fmt: skip
                errors = trip_errors(out.trips, out.predictions, at=AT).assign(case=case)
                errors = _with_departure(errors, out.trips, valid, offset_s)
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
    per_trip = {n: pd.concat(totals[n], ignore_index=True) for n in names}
    if args.trips_out:
        pd.concat([t.assign(setting=n) for n, t in per_trip.items()]).to_csv(args.trips_out)
    if args.plot:
        _plot(per_trip, names, args)


def _with_departure(
    errors: pd.DataFrame, trips: pd.DataFrame, valid: pd.DataFrame, offset_s: float
) -> pd.DataFrame:
    """``errors`` with each trip's outside temperature at departure [degC] (the bus's first
    telemetry row from the trip's start, NaN without the column) and local hour [h]."""
    start = trips.set_index("trip")["start_time"].astype(float)
    veh = trips.set_index("trip")["vehicle_id"].astype(str)
    temp, hour = [], []
    for trip in errors["trip"]:
        t0 = float(start[trip])
        hour.append(((t0 + offset_s) % 86400.0) / 3600.0)
        if "ambient_temperature" not in valid:
            temp.append(float("nan"))
            continue
        rows = valid[(valid["vehicle_id"] == veh[trip]) & (valid["time"] >= t0)]
        temp.append(float(rows["ambient_temperature"].iloc[0]) if len(rows) else float("nan"))
    return errors.assign(ambient_c=temp, local_hour=hour)


def band_means(values: pd.Series, errors: pd.Series, edges: tuple[float, ...]) -> pd.DataFrame:
    """Mean of ``errors`` and trip count per band of ``values`` (left-closed bands)."""
    band = pd.cut(values, list(edges), right=False)
    g = errors.groupby(band, observed=False)
    return pd.DataFrame({"mean": g.mean(), "trips": g.size()})


def _plot(errors: dict[str, pd.DataFrame], names: list[str], args: argparse.Namespace) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    labels = {
        "neither": "route profile only",
        "prior": "without context (last trip only)",
        "context": "context only",
        "both": "with context (temperature, time of day)",
    }
    shown = [names[0], names[-1]] if len(names) > 1 else names
    fig, axes = plt.subplots(1, 2, figsize=(8.6, 3.8), sharey=True)
    panels = (
        ("ambient_c", TEMP_BANDS_C, "outside temperature at departure [°C]"),
        ("local_hour", HOUR_BANDS_H, "local departure time [h]"),
    )
    for ax, (col, edges, xlabel) in zip(axes, panels, strict=True):
        bands = {n: band_means(errors[n][col], errors[n]["forecast_0_pct"], edges) for n in shown}
        keep = (bands[shown[0]]["trips"] > 0).to_numpy()  # bands with no trip are left out
        ticks = [
            f"{lo:g} to {hi:g}\n({n} trips)"
            for lo, hi, n in zip(edges[:-1], edges[1:], bands[shown[0]]["trips"], strict=True)
        ]
        x = np.arange(int(keep.sum()))
        width = 0.8 / len(shown)
        for k, name in enumerate(shown):
            ax.bar(x + (k - (len(shown) - 1) / 2) * width, bands[name]["mean"][keep], width,
                   label=labels.get(name, name))  # fmt: skip
        ax.set_xticks(x, [t for t, ok in zip(ticks, keep, strict=True) if ok], fontsize=7)
        ax.set_xlabel(xlabel)
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_ylabel("error of the forecast at departure [%]")
    handles, names_ = axes[0].get_legend_handles_labels()
    fig.legend(handles, names_, fontsize=8, loc="upper right", ncol=len(shown))
    cases = args.cases.split(",")
    routes = ", ".join(dict.fromkeys(c.split(":")[0] for c in cases))
    fig.suptitle(f"{len(cases)} held-out cases, routes {routes}: mean over trips", fontsize=9,
                 x=0.01, ha="left")  # fmt: skip
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 0.93))
    fig.savefig(args.plot, dpi=100)
    print(f"plot: {args.plot}")


if __name__ == "__main__":
    main()
