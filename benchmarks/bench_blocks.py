"""Block end-of-trip state-of-charge error on simulated data (issue 12 point 7).

Prints figures, asserts nothing. Run: ``python benchmarks/bench_blocks.py [--buses 3]``.

Training: a fleet of ``--buses`` 18 m buses on line 401 (8 trips a day, opportunity
chargers on) on two January days, seed 101: the base profiles of 401-A and 401-B are
learned from it (``busenergy.engine.build_profile``) and the spread of its trips' measured
energy around the normative one (the simulator's true battery energy per trip, what the
engine's trips table would hold) gives the band.

Held out: other seeds and other days, chargers **off** (so the SoC only falls through the
block): a January day (seed 202) and a July day (seed 303, another season than training).
Each bus's day is a block of 8 trips. Its schedule, as a planner would write it: departures
at the simulated departure rounded to the minute, arrivals at departure + the route's median
training running time rounded to the minute (so the planned durations are *not* the true
ones), layovers the gaps between them.

Forecasts, compared with the simulated SoC (the telemetry's ``soc`` column) at each trip's
arrival:

- **at block start**: from the SoC at the first departure, every trip of the block;
- **at each departure**: from the SoC at trip k's departure, the end of trip k and of the
  block;
- **at 50 % of each trip** (ours only): the running trip's remainder from the engine's own
  projection (the replay of the held-out telemetry through ``busenergy.engine``, as the live
  service does), then the planned trips.

Methods: **ours** (busenergy.planning: the route profile's normative drive energy at the
unladen mass plus the auxiliaries over the planned duration, layovers at the profile's mean
aux power) and **fixed**: a planner's fixed kWh per trip (the mean measured energy of the
route's training trips), layovers the same as ours. SoC falls by 100 * kWh / 350 kWh (the
18 m bus's battery); the simulator's SoC counts charge (Ah), so a kWh at a pack voltage
above nominal moves it less: part of the error below is that conversion, for both methods.
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from rich.console import Console
from rich.table import Table

from busenergy.engine import EngineSettings, build_profile, replay
from busenergy.planning import (
    Block,
    PlannedLeg,
    PlanSettings,
    RouteBasis,
    RunningTrip,
    Spread,
    forecast_block,
    trip_spread,
)
from busenergy.records import Prediction, TripSummary
from busenergy.routes import RouteSet
from busenergy.sim import FleetConfig, simulate_fleet
from busenergy.sim.cli import ROUTE_PAIRS, routes_for_geometries
from busenergy.store.memory import MemoryStore
from busenergy.telemetry import table_from_frame

CAPACITY_KWH = 350.0
TRAIN = (("2026-01-13", 101), ("2026-01-14", 102))
HELD_OUT = {"Jan (seed 202)": ("2026-01-21", 202), "Jul (seed 303)": ("2026-07-15", 303)}


def fleet(geoms: dict[str, Any], date: str, seed: int, buses: int, charger: bool) -> Any:
    pair = ROUTE_PAIRS["401"]
    cfg = FleetConfig(
        routes=tuple(geoms.values()),
        n_buses=buses,
        start_date=date,
        n_days=1,
        bus_type="18m",
        seed=seed,
        trips_per_bus_day=8,
        charger_at_terminals=charger,
        utc_offset_h=pair.utc_offset_h,
        weather=pair.weather(seed),
        vehicle_prefix=f"s{seed}-",
    )
    return simulate_fleet(cfg)


def _minute(t: float) -> float:
    return 60.0 * round(t / 60.0)


def schedule_of(truth: pd.DataFrame, running_s: dict[str, float]) -> list[Block]:
    """Each bus's day as a block, as a planner writes it (see the module docstring)."""
    blocks = []
    for vid, rows in truth.sort_values("start_time").groupby("vehicle_id", observed=True):
        legs = []
        prev_arr = None
        for k, r in enumerate(rows.itertuples()):
            dep = _minute(r.start_time)
            arr = dep + _minute(running_s[r.route_id])
            layover = 0.0 if prev_arr is None else max(0.0, dep - prev_arr)
            legs.append(PlannedLeg(f"{vid}-{k + 1}", r.route_id, dep, arr, layover_s=layover))
            prev_arr = arr
        # planned arrival may pass the next planned departure when a trip runs long
        for k in range(1, len(legs)):
            if legs[k].departure_s < legs[k - 1].arrival_s:
                a = legs[k - 1]
                legs[k - 1] = PlannedLeg(a.trip_id, a.route_id, a.departure_s, legs[k].departure_s)
        blocks.append(Block(str(vid), str(vid), tuple(legs)))
    return blocks


def soc_at(tel: pd.DataFrame, vid: str, t: float) -> float:
    v = tel[tel["vehicle_id"] == vid]
    i = int(np.searchsorted(v["time"].to_numpy(), t))
    i = min(max(i, 0), len(v) - 1)
    return float(v["soc"].to_numpy()[i])


def fixed_bases(bases: dict[str, RouteBasis], mean_kwh: dict[str, float]) -> dict[str, Any]:
    """A planner's fixed kWh per trip, with the same layover power as ours."""

    class Fixed:
        def __init__(self, basis: RouteBasis, kwh: float) -> None:
            self.basis = basis
            self.kwh = kwh
            self.spread = basis.spread
            self.route_id = basis.route_id

        def trip_kwh(self, duration_s: float) -> float:
            return self.kwh

        @property
        def kwh_per_km(self) -> float:
            return self.basis.kwh_per_km

        @property
        def aux_power_w(self) -> float:
            return self.basis.aux_power_w

    return {rid: Fixed(b, mean_kwh[rid]) for rid, b in bases.items()}


def halfway_predictions(preds: pd.DataFrame, trips: pd.DataFrame) -> dict[str, dict[str, Any]]:
    """Per replayed trip: its start time and its prediction at 50 % of the distance."""
    out: dict[str, dict[str, Any]] = {}
    for t in trips.itertuples():
        p = preds[(preds["trip"] == t.trip) & (preds["progress"] >= 0.5)]
        if p.empty:
            continue
        out[t.trip] = {"start": t.start_time, "vid": t.vehicle_id, "row": p.iloc[0]}
    return out


def evaluate(
    blocks: list[Block],
    tel: pd.DataFrame,
    truth: pd.DataFrame,
    methods: dict[str, Any],
    settings: PlanSettings,
    halfway: dict[str, dict[str, Any]],
) -> dict[str, dict[str, list[float]]]:
    """Errors (predicted - simulated SoC, percent points) per method and forecast kind."""
    err: dict[str, dict[str, list[float]]] = {m: {} for m in methods}
    inside: dict[str, list[bool]] = {m: [] for m in methods}
    t_true = truth.sort_values("start_time").groupby("vehicle_id", observed=True)
    for b in blocks:
        rows = t_true.get_group(b.vehicle_id)
        start_true = rows["start_time"].to_numpy()
        end_true = rows["end_time"].to_numpy()
        soc_end = [soc_at(tel, b.vehicle_id, t) for t in end_true]
        for name, bases in methods.items():
            e = err[name]
            fc = forecast_block(
                b, soc_at(tel, b.vehicle_id, start_true[0]), start_true[0], bases, settings, 0
            )
            for k, leg in enumerate(fc.legs):
                e.setdefault(f"block start, trip {k + 1}", []).append(leg.soc_end_pct - soc_end[k])
                e.setdefault("block start, all trip ends", []).append(
                    leg.soc_end_pct - soc_end[k]
                )
                inside[name].append(leg.soc_end_low_pct <= soc_end[k] <= leg.soc_end_high_pct)
            for k in range(len(b.legs)):
                fk = forecast_block(
                    b, soc_at(tel, b.vehicle_id, start_true[k]), start_true[k], bases, settings, k
                )
                e.setdefault("at departure, this trip's end", []).append(
                    fk.legs[0].soc_end_pct - soc_end[k]
                )
                e.setdefault("at departure, block end", []).append(
                    fk.legs[-1].soc_end_pct - soc_end[-1]
                )
            if name != "ours":
                continue
            for k in range(len(b.legs)):
                hit = [
                    h
                    for h in halfway.values()
                    if h["vid"] == b.vehicle_id and abs(h["start"] - start_true[k]) < 30.0
                ]
                if not hit:
                    continue
                row = hit[0]["row"]
                p = Prediction(**{f: row[f] for f in Prediction._fields})
                run = RunningTrip.from_prediction(p, hit[0]["start"])
                fk = forecast_block(
                    b, soc_at(tel, b.vehicle_id, p.time), p.time, bases, settings, k, run
                )
                e.setdefault("at 50 % of trip, this trip's end", []).append(
                    fk.legs[0].soc_end_pct - soc_end[k]
                )
                e.setdefault("at 50 % of trip, block end", []).append(
                    fk.legs[-1].soc_end_pct - soc_end[-1]
                )
    for name in methods:
        err[name]["_band_coverage"] = [float(np.mean(inside[name]))]
    return err


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--buses", type=int, default=3, help="buses per simulated day")
    args = ap.parse_args()
    console = Console()
    t0 = time.perf_counter()
    geoms = ROUTE_PAIRS["401"].geometries()
    with tempfile.TemporaryDirectory() as tmp:
        route_list = routes_for_geometries(
            list(geoms.values()), Path(tmp) / "routes.toml", 19000.0, "18m"
        )
    routes = RouteSet(tuple(route_list))
    train = [fleet(geoms, d, s, args.buses, charger=True) for d, s in TRAIN]
    tel_train = pd.concat([r.telemetry for r in train], ignore_index=True)
    truth_train = pd.concat([r.truth for r in train], ignore_index=True)
    truth_train = truth_train[~truth_train["diverted"]]
    table = table_from_frame(tel_train, "training")
    store = MemoryStore()
    for rid in routes.ids:
        build_profile(table, routes, rid, store)
    settings = PlanSettings(capacity_kwh=CAPACITY_KWH, reserve_pct=20.0)
    bases: dict[str, RouteBasis] = {}
    mean_kwh: dict[str, float] = {}
    running_s: dict[str, float] = {}
    for rid in routes.ids:
        prof = store.load_profile(rid, "base")
        assert prof is not None
        m0 = routes.get(rid).unladen_mass_kg
        tr = truth_train[truth_train["route_id"] == rid]
        past = [
            TripSummary(
                r.vehicle_id, rid, f"{rid}-{i}", r.start_time, r.end_time, r.distance_m,
                r.battery_kwh, prof.normative_kwh(m0), math.nan, "base", "complete",
            )  # fmt: skip
            for i, r in enumerate(tr.itertuples())
        ]
        bases[rid] = RouteBasis(prof, m0, trip_spread(past, rid, settings))
        mean_kwh[rid] = float(tr["battery_kwh"].mean())
        running_s[rid] = float(tr["duration_s"].median())
    console.print(
        f"training: {len(truth_train)} trips on {', '.join(d for d, _ in TRAIN)}; profiles "
        + ", ".join(
            f"{rid} normative {bases[rid].profile.normative_kwh(bases[rid].mass_kg):.2f} kWh "
            f"(mean measured {mean_kwh[rid]:.2f}, band {bases[rid].spread.low:+.1%}.."
            f"{bases[rid].spread.high:+.1%})"
            for rid in routes.ids
        )
    )
    out = Table(
        title=f"Block SoC error, predicted - simulated, percent points ({args.buses} buses x "
        "8 trips per held-out day, 350 kWh)"
    )
    for col in ("held-out day", "forecast", "method", "n", "mean", "MAE", "max |err|"):
        out.add_column(col, justify="right")
    for label, (date, seed) in HELD_OUT.items():
        res = fleet(geoms, date, seed, args.buses, charger=False)
        truth = res.truth[~res.truth["diverted"]]
        blocks = schedule_of(truth, running_s)
        # the engine's own projections at 50 % of each trip (replay, learning off)
        rstore = MemoryStore()
        for rid in routes.ids:
            prof = store.load_profile(rid, "base")
            assert prof is not None
            rstore.save_profile(prof)
        rep = replay(
            table_from_frame(res.telemetry, label), routes, rstore, EngineSettings(learning=False)
        )
        halfway = halfway_predictions(rep.predictions, rep.trips)
        methods: dict[str, Any] = {"ours": bases, "fixed": fixed_bases(bases, mean_kwh)}
        err = evaluate(blocks, res.telemetry, truth, methods, settings, halfway)
        ambient = float(truth["mean_ambient_c"].mean())
        keys = [k for k in err["ours"] if not k.startswith("_") and "trip " not in k[-7:]]
        keys = [k for k in err["ours"] if not k.startswith("_")]
        for k in keys:
            for name in methods:
                v = np.asarray(err[name].get(k, []))
                if v.size == 0:
                    continue
                out.add_row(
                    f"{label} {ambient:.0f} degC",
                    k,
                    name,
                    str(v.size),
                    f"{v.mean():+.2f}",
                    f"{np.abs(v).mean():.2f}",
                    f"{np.abs(v).max():.2f}",
                )
        for name in methods:
            out.add_row(
                f"{label} {ambient:.0f} degC",
                "block start: simulated SoC inside the band",
                name,
                "",
                f"{err[name]['_band_coverage'][0]:.0%}",
                "",
                "",
            )
        out.add_section()
    console.print(out)
    console.print(f"whole run {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
