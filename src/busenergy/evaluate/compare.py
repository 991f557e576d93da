"""Side by side on held-out days: the source's algorithm, a planner's fixed kWh per trip,
and ours (issue 12 "Done when"; ``busenergy evaluate --compare``).

1. Base profiles of every route from the training days (``base.sqlite``).
2. Training replays, learning on: ours (the given settings) and the source's algorithm
   (:data:`SOURCE_SETTINGS`: the source's projection m * whole-route RCI + n * reference
   aux, the plain two-trip profile average, none of issue 8's corrections), each on its own
   copy of the base store. Ours' training trips calibrate the 90 % interval
   (:func:`busenergy.evaluate.interval.calibrate_interval`); the planner's fixed figure is
   the mean measured energy of the route's training trips (ours' trips table), its
   interval the conformal 5-95 % band of those trips' energies.
3. Held-out replays on the stores the training left (learning on, as in service): ours
   with the calibrated interval, the source's algorithm. The fixed planner forecasts its
   figure at every point of every held-out trip ours detected.

Scored per method, over the complete held-out trips of the routes: the mean absolute error
of the end-of-trip forecast before departure (the first prediction of the trip) and at
10/25/50/75/90 % of the distance, the accumulated tracking error (eq. 6.4), the 90 %
interval's coverage at each of these points (the source has no interval), and the block
end-of-trip SoC error of the pre-trip forecasts (:func:`block_soc_errors`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from busenergy.errors import ProfileError
from busenergy.evaluate.interval import (
    SCORED_POINTS,
    PointCollector,
    TripPoints,
    calibrate_interval,
    coverage,
    quantile_band,
)
from busenergy.evaluate.scenarios import EngineApi, _copy_store, _remove_store, default_api
from busenergy.planning.forecast import soc_capacity_kwh

#: The source's algorithm as engine settings (SYSTEM.md 6, 8): its projection form, the
#: plain average of two trips in a profile update, no floor, no evidence weights or ramps.
SOURCE_SETTINGS: dict[str, Any] = {
    "projection": "source",
    "update_history_trips": 0,
    "reliability_floor_share": 0.0,
    "mass_half_share": 0.0,
    "battery_only_half_share": 0.0,
    "aux_half_share": 0.0,
    "mass_ramp_from_share": 0.0,
    "mass_ramp_to_share": 0.0,
    "aux_ramp_from_share": 0.0,
    "aux_ramp_to_share": 0.0,
    # issue 12 points 4-5: the source knew no context
    "context_profiles": False,
    # issue 12 point 3: each of the source's trips starts from the reference (mass, gain 1),
    # not from the bus's last trip
    "prior_recent_share": 0.0,
}

#: Methods in the order the tables show them.
METHODS: tuple[str, ...] = ("source", "fixed", "ours")

#: The issue's aims for ours: mean absolute forecast error below these [%], by point.
AIMS_PCT: dict[float, float] = {0.0: 6.0, 0.25: 3.0, 0.5: 2.0, 0.9: 0.7}
#: The issue's aim for the interval's coverage at every point [1].
AIM_COVERAGE: tuple[float, float] = (0.85, 0.95)


def point_label(point: float) -> str:
    """``pre-trip`` for 0, else e.g. ``25 %``."""
    return "pre-trip" if point == 0.0 else f"{point * 100:.0f} %"


@dataclass(frozen=True, eq=False)
class ComparisonResult:
    """What :func:`run_comparison` found.

    Attributes
    ----------
    table : DataFrame
        One row per method: ``trips``, ``error_<label>`` (mean absolute forecast error at
        each scored point [%]), ``tracking`` (mean accumulated tracking error [%]) and
        ``coverage_<label>`` [1].
    per_trip : DataFrame
        One row per method and held-out trip: signed errors, interval ends, inside or not.
    held_out : dict
        Method -> list of :class:`TripPoints` of the held-out trips.
    interval_low_pct, interval_high_pct : tuple of float
        The calibrated interval tables (``interval.json``) [%].
    fixed_kwh : dict
        Route id -> the planner's fixed kWh per trip (and its band) [kWh].
    notes : tuple of str
        Skipped routes, trip counts.
    settings : Any
        Ours' settings with the calibrated interval.
    """

    table: pd.DataFrame
    per_trip: pd.DataFrame
    held_out: dict[str, list[TripPoints]]
    interval_low_pct: tuple[float, ...]
    interval_high_pct: tuple[float, ...]
    fixed_kwh: dict[str, tuple[float, float, float]]
    notes: tuple[str, ...] = field(default_factory=tuple)
    settings: Any = None

    def aims(self) -> list[str]:
        """One line per aim of the issue for ours: met or not, with the figure."""
        row = self.table.set_index("method").loc["ours"]
        lines = []
        for p, aim in AIMS_PCT.items():
            v = float(row[f"error_{point_label(p)}"])
            ok = "met" if v < aim else "NOT met"
            lines.append(f"{point_label(p)} error {v:.2f} % (aim < {aim:g} %): {ok}")
        lo, hi = AIM_COVERAGE
        for p in SCORED_POINTS:
            c = float(row[f"coverage_{point_label(p)}"])
            ok = "met" if lo <= c <= hi else "NOT met"
            lines.append(
                f"{point_label(p)} coverage {c * 100:.0f} % (aim {lo * 100:.0f}-{hi * 100:.0f} %): "
                f"{ok}"
            )
        return lines


def _fixed_points(
    trips: Sequence[TripPoints], fixed: dict[str, tuple[float, float, float]]
) -> list[TripPoints]:
    """The planner's constant forecast (and band) at every point of each trip."""
    out = []
    for t in trips:
        kwh, lo, hi = fixed.get(t.route_id, (math.nan,) * 3)
        out.append(
            dataclasses.replace(
                t, points={p: (kwh, lo, hi) for p in t.points}, tracking_pct=math.nan
            )
        )
    return out


def summarise_methods(held_out: dict[str, list[TripPoints]]) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The comparison table and the per-trip frame of :class:`ComparisonResult`."""
    rows = []
    per_trip = []
    for method in [m for m in METHODS if m in held_out] + [m for m in held_out if m not in METHODS]:
        trips = held_out[method]
        row: dict[str, Any] = {"method": method, "trips": len(trips)}
        for p in SCORED_POINTS:
            # relative to the final energy, as evaluate's forecast errors are
            abs_final = np.array(
                [
                    abs(t.points[p][0] - t.measured_kwh) / abs(t.measured_kwh) * 100.0
                    if p in t.points and t.measured_kwh
                    else math.nan
                    for t in trips
                ],
                dtype=np.float64,
            )
            row[f"error_{point_label(p)}"] = (
                float(np.nanmean(abs_final)) if np.isfinite(abs_final).any() else math.nan
            )
        track = np.array([t.tracking_pct for t in trips], dtype=np.float64)
        row["tracking"] = float(np.nanmean(track)) if np.isfinite(track).any() else math.nan
        for p in SCORED_POINTS:
            row[f"coverage_{point_label(p)}"] = coverage(trips, p)
        rows.append(row)
        for t in trips:
            for p in SCORED_POINTS:
                proj, lo, hi = t.points.get(p, (math.nan,) * 3)
                per_trip.append(
                    {
                        "method": method,
                        "vehicle_id": t.vehicle_id,
                        "route_id": t.route_id,
                        "trip": t.trip,
                        "start_time": t.start_time,
                        "point": p,
                        "measured_kwh": t.measured_kwh,
                        "normative_kwh": t.normative_kwh,
                        "projected_kwh": proj,
                        "projected_low_kwh": lo,
                        "projected_high_kwh": hi,
                        "error_pct": (proj - t.measured_kwh) / t.measured_kwh * 100.0
                        if t.measured_kwh
                        else math.nan,
                        "inside": bool(lo <= t.measured_kwh <= hi)
                        if math.isfinite(lo) and math.isfinite(hi)
                        else None,
                    }
                )
    return pd.DataFrame(rows), pd.DataFrame(per_trip)


def soc_lookup(table: Any) -> Any:
    """``soc_at(vehicle_id, time_s)`` from a telemetry table's ``soc`` column (linear in
    time), or None when the table has no SoC [%]."""
    frame = getattr(table, "frame", None)
    if frame is None and hasattr(table, "chunks"):  # a stream: one more pass, 3 columns
        parts = [c.frame[["vehicle_id", "time", "soc"]] for c in table.chunks()]
        frame = pd.concat(parts, ignore_index=True) if parts else None
    if frame is None or "soc" not in frame.columns:
        return None
    series: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for vid, g in frame[["vehicle_id", "time", "soc"]].groupby("vehicle_id", sort=False):
        g = g[np.isfinite(g["soc"].to_numpy(dtype=np.float64))]
        if len(g):
            series[str(vid)] = (
                g["time"].to_numpy(dtype=np.float64),
                g["soc"].to_numpy(dtype=np.float64),
            )
    if not series:
        return None

    def soc_at(vehicle_id: str, time_s: float) -> float:
        if vehicle_id not in series or not math.isfinite(time_s):
            return math.nan
        t, v = series[vehicle_id]
        return float(np.interp(time_s, t, v))

    return soc_at


def block_soc_errors(
    trips: Sequence[TripPoints], trip_end_s: dict[str, float], soc_at: Any, kwh_per_pct: float
) -> tuple[float, float]:
    """Mean |SoC error| at the trips' ends and at the blocks' ends, in SoC points [%].

    A block is a vehicle's held-out trips of one day (time order). From its first
    departure's SoC, each trip's SoC drop is forecast as the method's pre-trip energy over
    ``kwh_per_pct`` (the training trips' measured energy per % of SoC drop), the SoC changes
    between trips (layovers, charging) taken as measured; the error at trip k's end is the
    forecast SoC there minus the telemetry's.
    """
    if soc_at is None or not (math.isfinite(kwh_per_pct) and kwh_per_pct > 0):
        return math.nan, math.nan
    blocks: dict[tuple[str, int], list[TripPoints]] = {}
    for t in trips:
        blocks.setdefault((t.vehicle_id, int(t.start_time // 86400)), []).append(t)
    ends: list[float] = []
    last: list[float] = []
    for legs in blocks.values():
        legs = sorted(legs, key=lambda t: t.start_time)
        err = 0.0
        ok = True
        for t in legs:
            s0 = soc_at(t.vehicle_id, t.start_time)
            s1 = soc_at(t.vehicle_id, trip_end_s.get(t.trip, math.nan))
            e = t.points.get(0.0, (math.nan,) * 3)[0]
            if not (math.isfinite(s0) and math.isfinite(s1) and math.isfinite(e)):
                ok = False
                break
            err += (s0 - e / kwh_per_pct) - s1  # this trip's part of the forecast's error
            ends.append(abs(err))
        if ok and legs:
            last.append(abs(err))
    mean_end = float(np.mean(ends)) if ends else math.nan
    mean_last = float(np.mean(last)) if last else math.nan
    return mean_end, mean_last


def run_comparison(
    train: Any,
    held_out: Any,
    routes: Any,
    route_ids: Iterable[str],
    out_dir: str | Path,
    settings: Any,
    *,
    api: EngineApi | None = None,
    fixed_interval: bool = False,
) -> ComparisonResult:
    """Train on ``train``, score the three methods on ``held_out`` (see the module docstring).

    Parameters
    ----------
    train, held_out : TelemetryTable
        Training days and held-out days.
    routes : RouteSet
        The routes.
    route_ids : iterable of str
        Routes to build and score; one without a usable training trip is skipped.
    out_dir : str or Path
        Folder for the stores (replaced).
    settings : EngineSettings
        Ours' settings (its interval tables are replaced by the calibrated ones).
    api : EngineApi, optional
        The engine (streaming); default :func:`~busenergy.evaluate.scenarios.default_api`.
    fixed_interval : bool
        The settings' interval tables were given (``--interval FILE``): ours uses them as
        they are. Otherwise, with ``interval_learned`` (the default) ours uses the tables
        each route learned in the training replay's store and goes on learning on the
        held-out days (as in service); without it, the tables calibrated once on the
        training trips (``interval.json`` holds these in every case).
    """
    api = default_api() if api is None else api
    route_ids = tuple(str(r) for r in route_ids)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    names = ("base", "train-ours", "train-source", "held-ours", "held-source")
    paths = {k: out / f"compare-{k}.sqlite" for k in names}
    for p in paths.values():
        _remove_store(p)
    notes: list[str] = []
    store = api.open_store(str(paths["base"]))
    built: list[str] = []
    try:
        for rid in route_ids:
            try:
                api.build_profile(train, routes, rid, store)
                built.append(rid)
            except ProfileError as exc:
                notes.append(f"route skipped, no base profile: {rid}: {exc}")
    finally:
        store.close()
    if not built:
        raise ProfileError(
            "no base profile could be built from the training days; " + "; ".join(notes)
        )
    route_ids = tuple(built)

    def replay(table: Any, src: str, dst: str, run_settings: Any) -> tuple[PointCollector, Any]:
        _copy_store(paths[src], paths[dst])
        collector = PointCollector(route_ids)
        st = api.open_store(str(paths[dst]))
        try:
            result = api.replay(
                table,
                routes,
                st,
                run_settings,
                on_rows=collector.rows,
                keep_predictions=False,
                on_trips=collector.trips,
            )
        finally:
            st.close()
        return collector, result

    ours = dataclasses.replace(settings, learning=True)
    source = dataclasses.replace(settings, learning=True, **SOURCE_SETTINGS)
    train_ours, train_result = replay(train, "base", "train-ours", ours)
    train_source, _ = replay(train, "base", "train-source", source)
    low, high = calibrate_interval(train_ours.trips_points)
    if not (fixed_interval or settings.interval_learned):
        ours = dataclasses.replace(ours, interval_low_pct=low, interval_high_pct=high)
    fixed: dict[str, tuple[float, float, float]] = {}
    for rid in route_ids:
        energies = [t.measured_kwh for t in train_ours.trips_points if t.route_id == rid]
        if energies:
            lo, hi = quantile_band(energies)
            fixed[rid] = (float(np.mean(energies)), lo, hi)
    held_ours, held_ours_result = replay(held_out, "train-ours", "held-ours", ours)
    held_source, held_source_result = replay(held_out, "train-source", "held-source", source)
    # the source gives no interval: its rows carry the default tables, not scored
    no_interval = [
        dataclasses.replace(t, points={p: (v[0], math.nan, math.nan) for p, v in t.points.items()})
        for t in held_source.trips_points
    ]
    results = {
        "source": no_interval,
        "fixed": _fixed_points(held_ours.trips_points, fixed),
        "ours": held_ours.trips_points,
    }
    notes.append(
        f"training trips: ours {len(train_ours.trips_points)}, source "
        f"{len(train_source.trips_points)}; held-out trips: ours {len(held_ours.trips_points)}, "
        f"source {len(held_source.trips_points)}"
    )
    if held_ours.charging_excluded or train_ours.charging_excluded:
        notes.append(
            f"trips a charger fed during the trip (flag charging) not scored, their measured "
            f"energy is not the trip's: training {train_ours.charging_excluded}, held out "
            f"{held_ours.charging_excluded}"
        )
    table, per_trip = summarise_methods(results)
    # block end-of-trip SoC: the training trips' kWh per % of SoC, the held-out SoC trace
    train_soc = soc_lookup(train)
    kwh_per_pct = math.nan
    if train_soc is not None:
        tt = train_result.trips
        tt = tt[tt["status"] == "complete"]
        drops = [
            train_soc(str(r.vehicle_id), float(r.start_time))
            - train_soc(str(r.vehicle_id), float(r.end_time))
            for r in tt.itertuples()
        ]
        cap = soc_capacity_kwh(tt["measured_kwh"].to_numpy(dtype=np.float64), drops)
        kwh_per_pct = math.nan if cap is None else cap / 100.0
    held_soc = soc_lookup(held_out)
    ends: dict[str, float] = {}
    for res in (held_ours_result, held_source_result):
        for r in res.trips.itertuples():
            ends[str(r.trip)] = float(r.end_time)
    soc_end = []
    soc_block = []
    for m in table["method"]:
        a, b = block_soc_errors(results[str(m)], ends, held_soc, kwh_per_pct)
        soc_end.append(a)
        soc_block.append(b)
    table["soc_trip_end"] = soc_end
    table["soc_block_end"] = soc_block
    if held_soc is None:
        notes.append("no soc column in the held-out telemetry: no block SoC error")
    else:
        notes.append(
            f"block SoC: {kwh_per_pct:.3f} kWh per % of SoC from the training trips; pre-trip "
            "forecasts from each block's first departure, SoC changes between trips as measured"
        )
    return ComparisonResult(
        table=table,
        per_trip=per_trip,
        held_out=results,
        interval_low_pct=low,
        interval_high_pct=high,
        fixed_kwh=fixed,
        notes=tuple(notes),
        settings=ours,
    )


__all__ = [
    "AIMS_PCT",
    "AIM_COVERAGE",
    "METHODS",
    "SOURCE_SETTINGS",
    "ComparisonResult",
    "point_label",
    "run_comparison",
    "summarise_methods",
]
