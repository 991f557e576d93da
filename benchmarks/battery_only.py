"""Battery-only telemetry on a hilly route: live forecast vs pre-trip estimate (issue 8).

    python benchmarks/battery_only.py [--route BT] [--buses 2] [--days 3] [--seed 8]
                                      [--faults no_drivetrain] [--rates 10,1]
                                      [--half-shares "0,0.8,0;0.3,0.8,0.4"]
                                      [--ramps 0.05,0.15,0.1,0.2] [--split]

Simulates the route pair (both directions) with the given faults (default: no drive-train
columns, total battery power only), builds the base profiles from all days but the last,
replays the last day (with learning) at each rate (10 Hz, and thinned to 1 Hz), and prints
per direction the pre-trip (offline) error and the end-of-trip forecast error at 10, 25,
50, 75 and 90 % of the distance, mean and worst trip, against the trip's measured energy.
``--faults none`` runs the same with drive-train columns.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from busenergy.engine import EngineSettings
from busenergy.evaluate.guarantee import direction_table, guarantee_study, violations
from busenergy.sim import FleetConfig, simulate_fleet
from busenergy.sim.cli import ROUTE_PAIRS, parse_faults, routes_for_geometries
from busenergy.sim.vehicles import get_bus_type


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--route", default="BT")
    ap.add_argument("--buses", type=int, default=2)
    ap.add_argument("--days", type=int, default=3)
    ap.add_argument("--seed", type=int, default=8)
    ap.add_argument("--faults", default="no_drivetrain")
    ap.add_argument("--rates", default="10,1")
    ap.add_argument(
        "--half-shares",
        default="",
        help="mass,battery_only,aux half-weight shares of EngineSettings (0,0,0: no bound, "
        "as before issue 8); several settings separated by ';' are each run on the same "
        "simulated days; default: the settings' defaults",
    )
    ap.add_argument(
        "--ramps",
        default="",
        help="mass_from,mass_to,aux_from,aux_to: the drive-train evidence ramps of "
        "EngineSettings (0,0,0,0: none, as before issue 8); default: the settings' defaults",
    )
    ap.add_argument(
        "--split",
        action="store_true",
        help="EngineSettings.battery_only_split: aux/drive split at standstills (issue 8)",
    )
    args = ap.parse_args(argv)
    ramps: dict[str, float] = {}
    if args.ramps:
        names = ("mass_ramp_from_share", "mass_ramp_to_share")
        names += ("aux_ramp_from_share", "aux_ramp_to_share")
        ramps = dict(zip(names, (float(v) for v in args.ramps.split(",")), strict=True))
    if args.split:
        ramps["battery_only_split"] = True
    pair = ROUTE_PAIRS[args.route]
    geoms = pair.geometries()
    cfg = FleetConfig(
        routes=tuple(geoms.values()),
        n_buses=args.buses,
        n_days=args.days,
        seed=args.seed,
        weather=pair.weather(args.seed),
        utc_offset_h=pair.utc_offset_h,
        faults=parse_faults(args.faults),
        vehicle_prefix="bus-",
    )
    all_settings = [EngineSettings(**ramps)]
    if args.half_shares:
        all_settings = []
        for spec in args.half_shares.split(";"):
            hm, hb, ha = (float(v) for v in spec.split(","))
            all_settings.append(
                EngineSettings(
                    mass_half_share=hm, battery_only_half_share=hb, aux_half_share=ha, **ramps
                )
            )
    t0 = time.perf_counter()
    sim = simulate_fleet(cfg)
    tel = sim.telemetry
    tel = tel.assign(vehicle_id=tel["vehicle_id"].astype(str), route_id=tel["route_id"].astype(str))
    last_day = sim.truth["date"].max()
    train_until = float(sim.truth.loc[sim.truth["date"] == last_day, "start_time"].min()) - 600.0
    print(
        f"route {args.route}, faults {args.faults}, {args.buses} buses x {args.days} days "
        f"(seed {args.seed}); base profiles from the first {args.days - 1} days, "
        f"evaluated: the last day; simulated in {time.perf_counter() - t0:.0f} s"
    )
    with tempfile.TemporaryDirectory() as tmp:
        routes = Path(tmp) / "routes.toml"
        routes_for_geometries(
            list(geoms.values()), routes, get_bus_type("18m").chassis.unladen_mass_kg, "18m"
        )
        for rate in (float(r) for r in args.rates.split(",")):
            for k, settings in enumerate(all_settings):
                t1 = time.perf_counter()
                errors, _trips = guarantee_study(
                    tel,
                    str(routes),
                    list(geoms),
                    train_until,
                    f"{tmp}/r{rate:g}_{k}.sqlite",
                    rate,
                    settings,
                )
                table = direction_table(errors)
                print(
                    f"\n{rate:g} Hz, half shares (mass, battery only, aux) "
                    f"{settings.mass_half_share:g}, {settings.battery_only_half_share:g}, "
                    f"{settings.aux_half_share:g}, ramps (mass, aux) "
                    f"{settings.mass_ramp_from_share:g}-{settings.mass_ramp_to_share:g}, "
                    f"{settings.aux_ramp_from_share:g}-{settings.aux_ramp_to_share:g} "
                    f"({time.perf_counter() - t1:.0f} s): "
                    "error vs measured [%]"
                )
                cols = [
                    "n",
                    "offline_pct",
                    *[c for c in table.columns if c.startswith("forecast_")],
                ]
                heads = ["trips", "pre-trip", *[c.split("_")[1] + " %" for c in cols[2:]]]
                print(f"{'direction':12s} {'stat':5s} " + " ".join(f"{h:>8s}" for h in heads))
                for (rid, stat), row in table.iterrows():
                    vals = [f"{int(row['n']):8d}", *[f"{row[c]:8.2f}" for c in cols[1:]]]
                    print(f"{rid:12s} {stat:5s} " + " ".join(vals))
                print(
                    f"trips flagged charging, left out: {errors.attrs.get('charging_excluded', 0)}"
                )
                bad = violations(errors)
                print("guarantee holds" if not bad else "guarantee fails: " + "; ".join(bad))


if __name__ == "__main__":
    main()
