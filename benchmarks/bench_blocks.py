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
route's training trips), layovers the same as ours; both convert with the nameplate,
SoC falls by 100 * kWh / 350 kWh (the 18 m bus's battery). **ours, learned today**: the
same energies converted with the kWh per percent of SoC that trips show (measured battery
energy over SoC drop, :func:`busenergy.planning.soc_capacity_kwh`): at block start the
training trips' figure, at a later departure (and at 50 % of a trip) the bus's own trips
finished earlier that day, as the live service learns it. The simulator's SoC counts charge
through the pack's internal resistance and its kWh per percent moves with the season, so
the nameplate conversion is part of the error of the first two.
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from dataclasses import replace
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
    day_factor,
    forecast_block,
    soc_capacity_kwh,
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


def fleet(
    geoms: dict[str, Any], date: str, seed: int, buses: int, charger: bool, trips: int = 8
) -> Any:
    pair = ROUTE_PAIRS["401"]
    cfg = FleetConfig(
        routes=tuple(geoms.values()),
        n_buses=buses,
        start_date=date,
        n_days=1,
        bus_type="18m",
        seed=seed,
        trips_per_bus_day=trips,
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


def _learned(
    k: int,
    live: bool,
    base: PlanSettings,
    kwh: list[float],
    soc_start: list[float],
    soc_end: list[float],
    normative: list[float],
) -> tuple[PlanSettings, float]:
    """kWh per SoC % and the energy factor from the bus's own trips before trip k today (as
    the live service learns them); else the training figure and 1."""
    if not live or k == 0:
        return base, 1.0
    cap = soc_capacity_kwh(kwh[:k], [soc_start[i] - soc_end[i] for i in range(k)])
    factor = day_factor(kwh[:k], normative[:k])
    return (base if cap is None else replace(base, capacity_kwh=cap)), factor


def evaluate(
    blocks: list[Block],
    tel: pd.DataFrame,
    truth: pd.DataFrame,
    methods: dict[str, tuple[Any, PlanSettings]],
    halfway: dict[str, dict[str, Any]],
) -> dict[str, dict[str, list[float]]]:
    """Errors (predicted - simulated SoC, percent points) per method and forecast kind."""
    err: dict[str, dict[str, list[float]]] = {m: {} for m in methods}
    inside: dict[str, list[bool]] = {m: [] for m in methods}
    t_true = truth.sort_values("start_time").groupby("vehicle_id", observed=True)
    ours = methods["ours"][0]
    for b in blocks:
        rows = t_true.get_group(b.vehicle_id)
        start_true = rows["start_time"].to_numpy()
        end_true = rows["end_time"].to_numpy()
        soc_end = [soc_at(tel, b.vehicle_id, t) for t in end_true]
        soc_start = [soc_at(tel, b.vehicle_id, t) for t in start_true]
        kwh_true = [float(x) for x in rows["battery_kwh"]]
        normative = [ours[r].profile.normative_kwh(ours[r].mass_kg) for r in rows["route_id"]]
        for name, (bases, settings) in methods.items():
            e = err[name]
            live = name.startswith("ours, learned")

            day = (kwh_true, soc_start, soc_end, normative)
            fc = forecast_block(b, soc_start[0], start_true[0], bases, settings, 0)
            for k, leg in enumerate(fc.legs):
                e.setdefault(f"block start, trip {k + 1}", []).append(leg.soc_end_pct - soc_end[k])
                e.setdefault("block start, all trip ends", []).append(leg.soc_end_pct - soc_end[k])
                inside[name].append(leg.soc_end_low_pct <= soc_end[k] <= leg.soc_end_high_pct)
            for k in range(len(b.legs)):
                st, f = _learned(k, live, settings, *day)
                fk = forecast_block(b, soc_start[k], start_true[k], bases, st, k, None, f)
                e.setdefault("at departure, this trip's end", []).append(
                    fk.legs[0].soc_end_pct - soc_end[k]
                )
                e.setdefault("at departure, block end", []).append(
                    fk.legs[-1].soc_end_pct - soc_end[-1]
                )
                if k >= 2:
                    e.setdefault("at departure of trips 3-8, block end", []).append(
                        fk.legs[-1].soc_end_pct - soc_end[-1]
                    )
            if not name.startswith("ours"):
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
                st, f = _learned(k, live, settings, *day)
                fk = forecast_block(
                    b, soc_at(tel, b.vehicle_id, p.time), p.time, bases, st, k, run, f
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


def plot_block(
    path: Path,
    geoms: dict[str, Any],
    running_s: dict[str, float],
    bases: dict[str, RouteBasis],
    learned: PlanSettings,
    mean_kwh: dict[str, float],
) -> None:
    """One bus's 11-trip January block (seed 404, no chargers): the simulated SoC, the
    forecast at block start and the one at the 5th departure, a 30 % reserve."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    res = fleet(geoms, "2026-01-22", 404, 1, charger=False, trips=11)
    truth = res.truth[~res.truth["diverted"]].sort_values("start_time")
    tel = res.telemetry
    (block,) = schedule_of(truth, running_s)
    vid = block.vehicle_id
    settings = replace(learned, reserve_pct=30.0)
    start = truth["start_time"].to_numpy()
    end = truth["end_time"].to_numpy()
    soc0 = [soc_at(tel, vid, t) for t in start]
    soc1 = [soc_at(tel, vid, t) for t in end]
    t_ref = start[0]
    v = tel[tel["vehicle_id"] == vid]
    hours = (v["time"].to_numpy() - t_ref) / 3600.0
    fig, ax = plt.subplots(figsize=(8.0, 4.2), dpi=110)
    keep = (hours > -0.3) & (hours < (end[-1] - t_ref) / 3600.0 + 0.2)
    ax.plot(hours[keep], v["soc"].to_numpy()[keep], color="0.35", lw=1.2, label="simulated SoC")
    first = forecast_block(block, soc0[0], start[0], bases, settings, 0)
    x = [(leg.arrival_s - t_ref) / 3600.0 for leg in first.legs]
    ax.fill_between(
        x,
        [leg.soc_end_low_pct for leg in first.legs],
        [leg.soc_end_high_pct for leg in first.legs],
        color="tab:blue",
        alpha=0.15,
        label="90 % band (past trips' spread)",
    )
    ax.plot(x, [leg.soc_end_pct for leg in first.legs], "o-", color="tab:blue", ms=4,
            label="forecast at block start")  # fmt: skip
    k = 4
    norm = [bases[r].profile.normative_kwh(bases[r].mass_kg) for r in truth["route_id"]]
    kwh = [float(e) for e in truth["battery_kwh"]]
    st, f = _learned(k, True, settings, kwh, soc0, soc1, norm)
    later = forecast_block(block, soc0[k], start[k], bases, st, k, None, f)
    ax.plot(
        [(leg.arrival_s - t_ref) / 3600.0 for leg in later.legs],
        [leg.soc_end_pct for leg in later.legs],
        "s--",
        color="tab:orange",
        ms=4,
        label=f"forecast at departure {k + 1} (learned from trips 1-{k})",
    )
    ax.axhline(settings.reserve_pct, color="tab:red", ls=":", lw=1.5, label="reserve 30 %")
    below = first.first_below
    if below is not None:
        ax.annotate(
            f"below reserve at the end of trip {below.index + 1}:\nre-scheduling message",
            ((below.arrival_s - t_ref) / 3600.0, below.soc_end_pct),
            xytext=(-150, -40),
            textcoords="offset points",
            arrowprops={"arrowstyle": "->", "color": "tab:red"},
            color="tab:red",
            fontsize=8,
        )
    ax.set_xlabel("hours since the first departure")
    ax.set_ylabel("state of charge [%]")
    ax.set_title("Line 401, one bus's block of 11 trips (simulated January day, no charging)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, metadata={"Software": None})
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--buses", type=int, default=3, help="buses per simulated day")
    ap.add_argument("--plot", type=Path, help="PNG: one 11-trip block, forecasts and SoC")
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
    # the SoC gauge's kWh per percent, from the training trips (as the service learns it)
    drops = [
        soc_at(tel_train, r.vehicle_id, r.start_time) - soc_at(tel_train, r.vehicle_id, r.end_time)
        for r in truth_train.itertuples()
    ]
    cap = soc_capacity_kwh(truth_train["battery_kwh"].tolist(), drops)
    assert cap is not None
    learned = PlanSettings(capacity_kwh=cap, reserve_pct=20.0)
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
                r.vehicle_id,
                rid,
                f"{rid}-{i}",
                r.start_time,
                r.end_time,
                r.distance_m,
                r.battery_kwh,
                prof.normative_kwh(m0),
                math.nan,
                "base",
                "complete",
            )  # fmt: skip
            for i, r in enumerate(tr.itertuples())
        ]
        bases[rid] = RouteBasis(prof, m0, trip_spread(past, rid, settings))
        mean_kwh[rid] = float(tr["battery_kwh"].mean())
        running_s[rid] = float(tr["duration_s"].median())
    console.print(
        f"learned: {cap:.1f} kWh per 100 % of the SoC gauge (nameplate {CAPACITY_KWH:g} kWh)"
    )
    console.print(
        f"training: {len(truth_train)} trips on {', '.join(d for d, _ in TRAIN)}; profiles "
        + ", ".join(
            f"{rid} normative {bases[rid].profile.normative_kwh(bases[rid].mass_kg):.2f} kWh "
            f"(mean measured {mean_kwh[rid]:.2f}, band {bases[rid].spread.low:+.1%}.."
            f"{bases[rid].spread.high:+.1%})"
            for rid in routes.ids
        )
    )
    shown = (
        "block start, trip 1",
        "block start, trip 4",
        "block start, trip 8",
        "block start, all trip ends",
        "at departure, this trip's end",
        "at departure, block end",
        "at departure of trips 3-8, block end",
        "at 50 % of trip, this trip's end",
        "at 50 % of trip, block end",
    )
    names = ("fixed", "ours", "ours, learned today")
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
        methods: dict[str, tuple[Any, PlanSettings]] = {
            "fixed": (fixed_bases(bases, mean_kwh), settings),
            "ours": (bases, settings),
            "ours, learned today": (bases, learned),
        }
        err = evaluate(blocks, res.telemetry, truth, methods, halfway)
        ambient = float(truth["mean_ambient_c"].mean())
        out = Table(
            title=f"{label}, {date}, {ambient:.1f} degC, {len(blocks)} blocks of 8 trips: "
            "end-of-trip SoC error, MAE (mean) in percent points"
        )
        out.add_column("forecast")
        out.add_column("n", justify="right")
        for name in names:
            out.add_column(name, justify="right")
        for k in shown:
            cells = []
            n = 0
            for name in names:
                v = np.asarray(err[name].get(k, []))
                n = max(n, v.size)
                cells.append(f"{np.abs(v).mean():.2f} ({v.mean():+.2f})" if v.size else "-")
            out.add_row(k, str(n), *cells)
        out.add_row(
            "block start: simulated SoC inside the 90 % band",
            "",
            *(f"{err[name]['_band_coverage'][0]:.0%}" for name in names),
        )
        console.print(out)
    if args.plot is not None:
        plot_block(args.plot, geoms, running_s, bases, learned, mean_kwh)
        console.print(f"plot: {args.plot}")
    console.print(f"whole run {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
