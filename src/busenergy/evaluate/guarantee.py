"""Is the live forecast ever worse than the pre-trip estimate? (issue 8)

A dispatcher should never do better by ignoring the live correction. This module runs the
chain on simulated days (base profiles from the training days, the validation days
replayed with learning) and compares, per trip and per direction:

- the pre-trip (offline, normative) error ``|normative - measured| / measured``;
- the end-of-trip forecast error made at 10/25/50/75/90 % of the distance
  (:func:`busenergy.evaluate.metrics.forecast_errors_pct`).

The guarantee of issue 8: per direction, the mean forecast error at every progress point
is no worse than the mean pre-trip error, and the worst trip's no worse than the worst
pre-trip error. ``benchmarks/battery_only.py`` prints the figures;
``tests/evaluate/test_guarantee.py`` holds the guarantee.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pandas as pd

from busenergy.engine.split import CHARGING
from busenergy.evaluate.metrics import FORECAST_FRACTIONS, forecast_errors_pct, relative_error_pct
from busenergy.evaluate.rates import change_rate


def _key(fraction: float) -> str:
    return f"forecast_{round(fraction * 100):d}_pct"


def trip_errors(
    trips: pd.DataFrame, predictions: pd.DataFrame, at: Sequence[float] = FORECAST_FRACTIONS
) -> pd.DataFrame:
    """Per complete trip: pre-trip error and end-of-trip forecast errors.

    Parameters
    ----------
    trips : pandas.DataFrame
        Trips CSV rows (``trip``, ``route_id``, ``status``, ``measured_kwh``,
        ``normative_kwh``).
    predictions : pandas.DataFrame
        Predictions CSV rows of the same trips, in time order.
    at : sequence of float
        Distance fractions [1].

    Returns
    -------
    pandas.DataFrame
        Columns ``trip``, ``route_id``, ``measured_kwh``, ``offline_pct``, then
        ``forecast_<pct>_pct`` per fraction [kWh, %]. Complete trips flagged ``charging``
        (a charger fed the battery during the trip: its measured energy is not the
        trip's) are left out; ``attrs["charging_excluded"]`` counts them [1].
    """
    by_trip = dict(tuple(predictions.groupby("trip", sort=False)))
    rows = []
    complete = trips[trips["status"] == "complete"]
    flags = complete["flags"].fillna("").astype(str) if "flags" in complete else None
    charging = (
        flags.map(lambda f: CHARGING in f.split(";")).to_numpy(dtype=bool)
        if flags is not None
        else np.zeros(len(complete), dtype=bool)
    )
    for row in complete[~charging].itertuples():
        p = by_trip.get(row.trip)
        final = float(row.measured_kwh)
        out = {
            "trip": row.trip,
            "route_id": row.route_id,
            "measured_kwh": final,
            "offline_pct": relative_error_pct(float(row.normative_kwh), final),
        }
        if p is None or not len(p):
            errs = {float(f): math.nan for f in at}
        else:
            errs = forecast_errors_pct(
                p["progress"].to_numpy(), p["projected_kwh"].to_numpy(), final, at=at
            )
        for f, e in errs.items():
            out[_key(f)] = e
        rows.append(out)
    table = pd.DataFrame(rows)
    table.attrs["charging_excluded"] = int(charging.sum())
    return table


def direction_table(errors: pd.DataFrame) -> pd.DataFrame:
    """Mean and worst of each error per route (direction) [%].

    Returns
    -------
    pandas.DataFrame
        Indexed by ``(route_id, stat)`` with stat ``mean`` or ``max``; columns
        ``offline_pct`` and ``forecast_<pct>_pct``; plus ``n`` (trips) [%, 1].
    """
    cols = [c for c in errors.columns if c == "offline_pct" or c.startswith("forecast_")]
    g = errors.groupby("route_id")[cols]
    mean = g.mean().assign(stat="mean")
    worst = g.max().assign(stat="max")
    n = errors.groupby("route_id").size()
    table = pd.concat([mean, worst]).reset_index()
    table["n"] = table["route_id"].map(n)
    return table.set_index(["route_id", "stat"]).sort_index()


def violations(errors: pd.DataFrame, slack_pct: float = 0.0) -> list[str]:
    """Where the guarantee fails: per direction, mean and worst forecast vs pre-trip.

    Parameters
    ----------
    errors : pandas.DataFrame
        :func:`trip_errors`'s table.
    slack_pct : float
        Percentage points the forecast may exceed the pre-trip figure by [%].

    Returns
    -------
    list of str
        One readable line per failure; empty when the guarantee holds.
    """
    out = []
    table = direction_table(errors)
    for (rid, stat), row in table.iterrows():
        for col in table.columns:
            if not col.startswith("forecast_") or not np.isfinite(row[col]):
                continue
            if row[col] > row["offline_pct"] + slack_pct:
                out.append(
                    f"{rid} {stat}: {col} {row[col]:.2f} % > pre-trip {row['offline_pct']:.2f} %"
                )
    return out


def guarantee_study(
    telemetry: pd.DataFrame,
    routes_path: str,
    route_ids: Sequence[str],
    train_until_s: float,
    store_path: str,
    rate_hz: float = 10.0,
    settings: object | None = None,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Base profiles from rows before ``train_until_s``, then replay the rest.

    Parameters
    ----------
    telemetry : pandas.DataFrame
        Contract telemetry at 10 Hz (the simulator's), drive-train columns or not.
    routes_path : str
        Routes file (TOML).
    route_ids : sequence of str
        Routes to build base profiles for.
    train_until_s : float
        Rows before this time build the base profiles; the rows from it on are replayed
        (with learning) and evaluated [s].
    store_path : str
        SQLite store to create.
    rate_hz : float
        Rate to thin the telemetry to first (10 / an integer) [Hz].
    settings : EngineSettings or None
        Engine settings (default: the defaults).

    Returns
    -------
    (errors, trips)
        :func:`trip_errors`'s table and the replay's trips table.
    """
    from busenergy.engine import EngineSettings, build_profile, replay
    from busenergy.routes import load_routes
    from busenergy.store import open_store
    from busenergy.telemetry import table_from_frame

    s = settings if isinstance(settings, EngineSettings) else EngineSettings()
    frame = change_rate(telemetry, rate_hz)
    route_set = load_routes(routes_path)
    train = table_from_frame(frame[frame["time"] < train_until_s], label="train")
    valid = table_from_frame(frame[frame["time"] >= train_until_s], label="validation")
    with open_store(store_path) as store:
        for rid in route_ids:
            build_profile(train, route_set, rid, store, settings=s)
        res = replay(valid, route_set, store, s)
    return trip_errors(res.trips, res.predictions), res.trips
