"""Load at departure from the bellows (issue 12 point 2, MR-7): pre-trip and mass errors.

    python benchmarks/bellow_mass.py [--route 401] [--seed 3] [--buses 2] [--days 4]
                                     [--start 2026-01-12] [--load-variation 0.5]
                                     [--fault-day 2] [--drift 60] [--plot docs/bellow-mass.png]

Per case: simulates ``--days`` service days of the route pair with a per-trip demand
factor (``FleetConfig.load_variation``), builds the base profiles from day 0 and replays
days 1.. with learning on (the per-sample engine), once with ``bellow_mass`` off and once
on. The calibration learns on day 1 (and from every complete trip after); the scored trips
are those of the days from ``--fault-day`` on (the same trips in every run). Three
telemetries: clean, the rear bellow sensor drifting ``--drift`` kPa/day from
``--fault-day``, the rear sensor dead from ``--fault-day``.

Printed per run, over the scored complete trips: the pre-trip error (the trip's first
projection against its measured energy, mean |.| [%]), the forecast error at 10 % and 25 %
of the distance, the mass at departure (the first prediction's ``mass_kg``) against the
simulator's true mean trip mass - its mean offset (``pre bias``: the filters' mass is an
effective mass, it absorbs rolling resistance, slope and drag deviations too) and the
spread of (estimate - true) over trips (``pre sd``: whether it follows the load) [kg] -,
the same spread of the trips' final mass estimates (``end sd``) and the trips flagged
``bellows_unusable`` / ``bellow_drift``. ``--plot`` draws, for the clean case, the mass
at departure with and without the bellows and the pre-trip error against the true mass.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd

from busenergy.engine import EngineSettings, build_profile, replay
from busenergy.evaluate.guarantee import trip_errors
from busenergy.routes import load_routes
from busenergy.sim import FleetConfig, simulate_fleet
from busenergy.sim.cli import ROUTE_PAIRS, routes_for_geometries
from busenergy.sim.faults import FaultConfig
from busenergy.sim.vehicles import get_bus_type
from busenergy.store import open_store
from busenergy.telemetry import table_from_frame

AT = (0.0, 0.1, 0.25)


def simulate(a: argparse.Namespace, faults: FaultConfig) -> tuple[pd.DataFrame, pd.DataFrame]:
    pair = ROUTE_PAIRS[a.route]
    cfg = FleetConfig(
        routes=tuple(pair.geometries().values()),
        n_buses=a.buses,
        n_days=a.days,
        start_date=a.start,
        seed=a.seed,
        weather=pair.weather(a.seed),
        utc_offset_h=pair.utc_offset_h,
        faults=faults,
        vehicle_prefix="bus-",
        load_variation=a.load_variation,
    )
    sim = simulate_fleet(cfg)
    tel = sim.telemetry
    tel = tel.assign(vehicle_id=tel["vehicle_id"].astype(str), route_id=tel["route_id"].astype(str))
    return tel, sim.truth


def match_truth(trips: pd.DataFrame, truth: pd.DataFrame) -> pd.DataFrame:
    """Each engine trip with the simulator's trip of the same vehicle departing nearest
    (within 120 s)."""
    rows = []
    for vid, group in trips.groupby("vehicle_id"):
        tv = truth[truth["vehicle_id"] == vid]
        if tv.empty:
            continue
        starts = tv["start_time"].to_numpy(dtype=float)
        for row in group.itertuples():
            k = int(np.argmin(np.abs(starts - float(row.start_time))))
            if abs(starts[k] - float(row.start_time)) < 120.0:
                t = tv.iloc[k]
                rows.append(
                    {
                        "trip": row.trip,
                        "true_mass_kg": float(t["mean_mass_kg"]),
                        "departure_mass_kg": float(t["departure_mass_kg"]),
                        "date": str(t["date"]),
                    }
                )
    return pd.DataFrame(rows)


def run_case(
    tel: pd.DataFrame,
    truth: pd.DataFrame,
    routes: Path,
    route_ids: list[str],
    store_path: str,
    settings: EngineSettings,
    scored_dates: set[str],
) -> pd.DataFrame:
    """Base profiles from day 0, replay the rest; one row per scored complete trip."""
    first = truth["date"].min()
    train_until = float(truth.loc[truth["date"] > first, "start_time"].min()) - 600.0
    route_set = load_routes(routes)
    train = table_from_frame(tel[tel["time"] < train_until], label="train")
    valid = table_from_frame(tel[tel["time"] >= train_until], label="replay")
    with open_store(store_path) as store:
        for rid in route_ids:
            build_profile(train, route_set, rid, store, settings=settings)
        res = replay(valid, route_set, store, settings, engine="sample")
    errors = trip_errors(res.trips, res.predictions, at=AT)
    preds = res.predictions
    first_mass = preds.groupby("trip", sort=False)["mass_kg"].first()
    trips = res.trips.set_index("trip")
    errors = errors.assign(
        pre_mass_kg=errors["trip"].map(first_mass),
        end_mass_kg=errors["trip"].map(trips["mass_kg"]),
        flags=errors["trip"].map(trips["flags"].fillna("").astype(str)),
    )
    matched = match_truth(res.trips, truth)
    errors = errors.merge(matched, on="trip", how="inner")
    return errors[errors["date"].isin(scored_dates)].reset_index(drop=True)


def summary(e: pd.DataFrame) -> dict[str, float]:
    flags = e["flags"].str.split(";")
    return {
        "trips": float(len(e)),
        "pre-trip %": float(e["forecast_0_pct"].mean()),
        "10 % %": float(e["forecast_10_pct"].mean()),
        "25 % %": float(e["forecast_25_pct"].mean()),
        # the filters' mass is an effective mass (it absorbs rolling resistance, slope and
        # drag deviations too): its offset from the true mass is the bias, the spread of
        # (estimate - true) over trips is what says whether it follows the load
        "pre bias kg": float((e["pre_mass_kg"] - e["true_mass_kg"]).mean()),
        "pre sd kg": float((e["pre_mass_kg"] - e["true_mass_kg"]).std()),
        "end sd kg": float((e["end_mass_kg"] - e["true_mass_kg"]).std()),
        "unusable": float(flags.map(lambda f: "bellows_unusable" in f).sum()),
        "drift": float(flags.map(lambda f: "bellow_drift" in f).sum()),
    }


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--route", default="401")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--buses", type=int, default=2)
    ap.add_argument("--days", type=int, default=4)
    ap.add_argument("--start", default="2026-01-12")
    ap.add_argument("--load-variation", type=float, default=0.5)
    ap.add_argument("--fault-day", type=int, default=2)
    ap.add_argument("--drift", type=float, default=60.0)
    ap.add_argument("--cases", default="clean,drift,dead")
    ap.add_argument("--plot", default="")
    a = ap.parse_args(argv)
    geoms = ROUTE_PAIRS[a.route].geometries()
    faults = {
        "clean": FaultConfig(),
        "drift": FaultConfig(bellow_drift_kpa_per_day=a.drift, bellow_fault_day=a.fault_day),
        "dead": FaultConfig(bellow_dead=True, bellow_fault_day=a.fault_day),
    }
    print(
        f"{a.route} seed {a.seed}: {a.buses} buses x {a.days} days from {a.start}, load "
        f"variation {a.load_variation}; profiles from day 0, scored days {a.fault_day}.."
    )
    heads = ("trips", "pre-trip %", "10 % %", "25 % %", "pre bias kg", "pre sd kg", "end sd kg")
    heads += ("unusable", "drift")
    print(f"{'case':>8s} {'bellows':>8s} " + " ".join(f"{h:>11s}" for h in heads))
    kept: dict[str, pd.DataFrame] = {}
    with tempfile.TemporaryDirectory() as tmp:
        routes = Path(tmp) / "routes.toml"
        routes_for_geometries(
            list(geoms.values()), routes, get_bus_type("18m").chassis.unladen_mass_kg, "18m"
        )
        for case in a.cases.split(","):
            t0 = time.perf_counter()
            tel, truth = simulate(a, faults[case])
            dates = sorted(truth["date"].unique())
            scored = set(dates[a.fault_day :])
            for on in (False, True):
                settings = replace(EngineSettings(), bellow_mass=on)
                e = run_case(
                    tel, truth, routes, list(geoms), f"{tmp}/{case}-{on}.sqlite", settings, scored
                )
                kept[f"{case}-{on}"] = e
                s = summary(e)
                print(
                    f"{case:>8s} {'on' if on else 'off':>8s} "
                    + " ".join(
                        f"{s[h]:11.0f}"
                        if h in ("trips", "unusable", "drift") or "kg" in h
                        else f"{s[h]:11.2f}"
                        for h in heads
                    )
                )
            print(f"{'':>8s} ({time.perf_counter() - t0:.0f} s)")
    if a.plot and "clean-True" in kept:
        plot(kept["clean-False"], kept["clean-True"], a)


def plot(off: pd.DataFrame, on: pd.DataFrame, a: argparse.Namespace) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 4.2))
    lo = min(off["true_mass_kg"].min(), on["pre_mass_kg"].min()) - 300
    hi = max(off["true_mass_kg"].max(), on["pre_mass_kg"].max()) + 300
    ax[0].plot([lo, hi], [lo, hi], color="0.6", lw=1)
    ax[0].scatter(off["true_mass_kg"], off["pre_mass_kg"], s=14, label="without bellows")
    ax[0].scatter(on["true_mass_kg"], on["pre_mass_kg"], s=14, label="with bellows")
    ax[0].set_xlabel("true mean mass of the trip [kg]")
    ax[0].set_ylabel("mass at departure [kg]")
    ax[0].set_title("Mass known at departure")
    ax[0].legend()
    ax[1].scatter(off["true_mass_kg"], off["forecast_0_pct"], s=14, label="without bellows")
    ax[1].scatter(on["true_mass_kg"], on["forecast_0_pct"], s=14, label="with bellows")
    ax[1].set_xlabel("true mean mass of the trip [kg]")
    ax[1].set_ylabel("pre-trip error |forecast - measured| [%]")
    ax[1].set_title("Pre-trip energy forecast")
    ax[1].legend()
    fig.suptitle(
        f"line {a.route}, seed {a.seed}, {a.buses} buses, load variation {a.load_variation}"
    )
    fig.tight_layout()
    fig.savefig(a.plot, dpi=110)
    print(f"plot: {a.plot}")


if __name__ == "__main__":
    main()
