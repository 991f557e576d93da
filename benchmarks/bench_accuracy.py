"""Issue 12's accuracy aims and interval coverage for ours, over cases and settings.

    python benchmarks/bench_accuracy.py [--cases NAME,...] [--set name=k=v;k=v ...]
                                        [--cache DIR] [--diagnose]

Each case simulates training days and one held-out day (``busenergy simulate``'s model:
:func:`busenergy.sim.simulate_fleet`, cached as parquet under ``--cache``), builds the base
profiles from the training days, then, per engine setting: replays the training days
(learning on: profile updates, the learned interval) and the held-out day on the store the
training left, as ``busenergy evaluate --compare`` does for ours, with the batch engine.
Prints per case and setting the mean |forecast - final| / final [%] before departure and
at 10/25/50/75/90 % of the distance, and the 90 % interval's coverage at these points; then
the means over the cases. ``--diagnose`` also prints, per case, where the error at 25/50/90
% comes from (remaining drive vs remaining aux energy) and what an oracle could do: see
:func:`diagnose`.

Cases ``route:seed:train_start:eval_date[:train_buses:train_days:eval_buses:eval_seed]``;
the named ones (:data:`CASES`) are the training cases (tuned on); the held-out
measurement is ``busenergy evaluate --compare`` on other seeds (README, "How sure is a
trip forecast").
"""

from __future__ import annotations

import argparse
import math
import shutil
import tempfile
import time
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from busenergy.engine import EngineSettings, build_profile, replay
from busenergy.evaluate.interval import PointCollector, TripPoints, coverage
from busenergy.routes import load_routes
from busenergy.sim import simulate_fleet
from busenergy.sim.cli import ROUTE_PAIRS, routes_for_geometries
from busenergy.sim.vehicles import get_bus_type
from busenergy.store import open_store
from busenergy.telemetry import table_from_frame

POINTS = (0.0, 0.1, 0.25, 0.5, 0.75, 0.9)
#: The training cases: every choice of this benchmark's settings is made on these (the
#: held-out measurement is ``busenergy evaluate --compare`` on other seeds: README).
CASES: dict[str, str] = {
    "401s3-jan": "401:3:2026-01-19:2026-01-22",
    "401s7-jul": "401:7:2026-01-19:2026-07-15",
    "BTs8-apr": "BT:8:2026-01-19:2026-04-15",
    "CNSs7-jan": "CNS-130:7:2026-01-19:2026-01-22",
    "401s7-apr": "401:7:2026-01-19:2026-04-15",
}
TRAINING = ("401s3-jan", "401s7-jul", "BTs8-apr", "CNSs7-jan", "401s7-apr")


def _simulate(route: str, start: str, days: int, buses: int, seed: int, cache: Path) -> Any:
    path = cache / f"{route}-{start}-{days}d-{buses}b-s{seed}.parquet"
    if path.exists():
        return pd.read_parquet(path)
    cfg = ROUTE_PAIRS[route].fleet_config(
        seed, n_buses=buses, n_days=days, start_date=start, vehicle_prefix=f"bus{seed}-"
    )
    tel = simulate_fleet(cfg).telemetry
    tel = tel.assign(vehicle_id=tel["vehicle_id"].astype(str), route_id=tel["route_id"].astype(str))
    cache.mkdir(parents=True, exist_ok=True)
    tel.to_parquet(path)
    return tel


def parse_set(text: str) -> tuple[str, EngineSettings]:
    """``name=k=v;k=v`` -> (name, EngineSettings with those fields)."""
    name, _, rest = text.partition("=")
    kinds = {f.name: f.type for f in fields(EngineSettings)}
    kw: dict[str, Any] = {}
    for item in filter(None, rest.split(";")):
        k, _, v = item.partition("=")
        default = getattr(EngineSettings(), k)
        if isinstance(default, bool):
            kw[k] = v.lower() in ("1", "true", "yes")
        elif isinstance(default, int):
            kw[k] = int(v)
        elif isinstance(default, float):
            kw[k] = float(v)
        elif isinstance(default, tuple):
            kw[k] = tuple(float(x) for x in v.split(","))
        else:
            kw[k] = v
        assert k in kinds
    return name, EngineSettings(**kw)


def score(trips: list[TripPoints]) -> dict[str, float]:
    """Mean |forecast - final| / |final| [%] and coverage at :data:`POINTS`, over the trips
    whose final energy is at least a quarter of half the normative one (a direction that
    regenerates about as much as it uses, CNS-130-B, has near-zero final energies, and
    errors in % of them say nothing)."""
    trips = [t for t in trips if abs(t.measured_kwh) >= 0.5 * abs(t.normative_kwh)]
    out: dict[str, float] = {"trips": float(len(trips))}
    for p in POINTS:
        e = [abs(t.points[p][0] - t.measured_kwh) / abs(t.measured_kwh) * 100.0 for t in trips]
        out[f"e{p:g}"] = float(np.nanmean(e)) if e else math.nan
        out[f"c{p:g}"] = coverage(trips, p)
    return out


def diagnose(pred: pd.DataFrame, trips: pd.DataFrame) -> pd.DataFrame:
    """Where the error at 25/50/90 % comes from, per direction, over the held-out trips.

    At each point p, per trip: the energy still to come R = final - measured so far, split
    into drive Rd and aux Ra (final drive/aux of the trip minus their measured values at
    p); ours' error e = final - projected. Reported over the trips [% of the final energy]:
    mean |e|; the trip-to-trip spread (mean absolute deviation from the direction's mean
    over these trips) of R, Rd and Ra as shares of the final energy: what a forecast that
    knew everything but the trip's own deviation from the mean remainder would still miss
    (an oracle of the mean); and the leave-one-out residual of a least-squares fit of R on
    the measured drive and aux so far and the elapsed time (an oracle using the trip so
    far ideally, linearly, with the other held-out trips as its training).
    """
    rows = []
    tr = trips[trips["status"] == "complete"].set_index("trip")
    for route_id, g in pred[pred["trip"].isin(tr.index)].groupby("route_id"):
        for p in (0.25, 0.5, 0.9):
            recs = []
            for trip, h in g.groupby("trip"):
                h = h[h["progress"] >= p]
                if h.empty:
                    continue
                r = h.iloc[0]
                t = tr.loc[trip]
                final = float(t["measured_kwh"])
                recs.append(
                    {
                        "final": final,
                        "e": final - float(r["projected_kwh"]),
                        "R": final - float(r["measured_kwh"]),
                        "Rd": float(t["drive_kwh"]) - float(r["drive_measured_kwh"]),
                        "Ra": float(t["aux_kwh"]) - float(r["aux_measured_kwh"]),
                        "md": float(r["drive_measured_kwh"]),
                        "ma": float(r["aux_measured_kwh"]),
                        "el": float(r["time"]) - float(t["start_time"]),
                    }
                )
            if len(recs) < 4:
                continue
            d = pd.DataFrame(recs)
            f = d["final"].abs()
            mad = {
                k: float(((d[k] - d[k].mean()).abs() / f).mean() * 100.0) for k in ("R", "Rd", "Ra")
            }
            x = np.column_stack([np.ones(len(d)), d["md"], d["ma"], d["el"]])
            y = d["R"].to_numpy()
            loo = []
            for i in range(len(d)):
                keep = np.arange(len(d)) != i
                beta, *_ = np.linalg.lstsq(x[keep], y[keep], rcond=None)
                loo.append(abs(y[i] - x[i] @ beta) / f.iloc[i] * 100.0)
            rows.append(
                {
                    "route": route_id,
                    "point": p,
                    "trips": len(d),
                    "ours_abs": float((d["e"].abs() / f).mean() * 100.0),
                    "ours_bias": float((d["e"] / f).mean() * 100.0),
                    "R_share": float((d["R"] / f).mean() * 100.0),
                    "Ra_share": float((d["Ra"] / f).mean() * 100.0),
                    "mad_R": mad["R"],
                    "mad_Rd": mad["Rd"],
                    "mad_Ra": mad["Ra"],
                    "oracle_loo": float(np.mean(loo)),
                }
            )
    return pd.DataFrame(rows)


def run_case(
    name: str, spec: str, settings: dict[str, EngineSettings], cache: Path, diag: bool
) -> dict[str, dict[str, float]]:
    parts = spec.split(":")
    route, seed, start, eval_date = parts[0], int(parts[1]), parts[2], parts[3]
    tb, td, eb = (int(x) for x in (parts[4:7] if len(parts) > 4 else (2, 3, 3)))
    eseed = int(parts[7]) if len(parts) > 7 else seed + 1000
    t0 = time.perf_counter()
    train = _simulate(route, start, td, tb, seed, cache)
    valid = _simulate(route, eval_date, 1, eb, eseed, cache)
    geoms = ROUTE_PAIRS[route].geometries()
    out: dict[str, dict[str, float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        routes_path = Path(tmp) / "routes.toml"
        routes_for_geometries(
            list(geoms.values()), routes_path, get_bus_type("18m").chassis.unladen_mass_kg, "18m"
        )
        route_set = load_routes(routes_path)
        base = f"{tmp}/base.sqlite"
        train_t = table_from_frame(train, label="train")
        valid_t = table_from_frame(valid, label="validation")
        with open_store(base) as store:
            for rid in geoms:
                build_profile(train_t, route_set, rid, store)
        for k, (sname, s) in enumerate(settings.items()):
            path = f"{tmp}/s{k}.sqlite"
            shutil.copy(base, path)
            s = replace(s, learning=True)
            with open_store(path) as store:
                replay(train_t, route_set, store, s, keep_predictions=False, engine="batch")
                col = PointCollector(list(geoms))
                res = replay(
                    valid_t, route_set, store, s, on_rows=col.rows, on_trips=col.trips,
                    keep_predictions=diag, engine="batch",
                )  # fmt: skip
            out[sname] = score(col.trips_points)
            if diag and k == 0:
                d = diagnose(res.predictions, res.trips)
                with pd.option_context("display.width", 200, "display.precision", 2):
                    print(f"  diagnosis ({sname}):\n{d.to_string(index=False)}")
    print(f"  ({time.perf_counter() - t0:.0f} s)")
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--cases", default=",".join(TRAINING))
    ap.add_argument("--set", action="append", default=[], help="name=k=v;k=v (repeatable)")
    ap.add_argument("--cache", default="/tmp/busenergy-bench-accuracy")
    ap.add_argument("--diagnose", action="store_true")
    args = ap.parse_args(argv)
    settings = dict(parse_set(s) for s in args.set) or {"default": EngineSettings()}
    heads = [f"e{p:g}" for p in POINTS] + [f"c{p:g}" for p in POINTS]
    total: dict[str, list[dict[str, float]]] = {n: [] for n in settings}
    for case in args.cases.split(","):
        spec = CASES.get(case, case)
        print(f"\ncase {case} ({spec})")
        res = run_case(case, spec, settings, Path(args.cache), args.diagnose)
        print(f"  {'setting':>14s} {'trips':>5s} " + " ".join(f"{h:>6s}" for h in heads))
        for n, r in res.items():
            total[n].append(r)
            print(
                f"  {n:>14s} {r['trips']:5.0f} "
                + " ".join(
                    f"{r[h]:6.2f}" if h.startswith("e") else f"{100 * r[h]:6.0f}" for h in heads
                )
            )
    print("\nmean over cases (errors %, coverage %; coverage outside 85-95 marked *)")
    print(f"  {'setting':>14s} " + " ".join(f"{h:>6s}" for h in heads))
    for n, rs in total.items():
        m = {h: float(np.mean([r[h] for r in rs])) for h in heads}
        miss = sum(1 for r in rs for h in heads if h.startswith("c") and not 0.85 <= r[h] <= 0.95)
        print(
            f"  {n:>14s} "
            + " ".join(f"{m[h]:6.2f}" if h.startswith("e") else f"{100 * m[h]:6.1f}" for h in heads)
            + f"   coverage points outside 85-95 %: {miss}"
        )


if __name__ == "__main__":
    main()
