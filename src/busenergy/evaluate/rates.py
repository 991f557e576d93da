"""The same telemetry at other sample rates, and what the engine makes of it (issue 7).

Real feeds come at 1 Hz or slower, irregularly; the simulator writes 10 Hz. This module
derives other rates from one 10 Hz log and runs the whole chain at each of them:

- :func:`change_rate` thins a 10 Hz log (every k-th row, or irregular intervals drawn
  per vehicle) or densifies it to 20 Hz (a mid-point row between each pair of rows, power
  interpolated and current = power / voltage, so V * I = P, as the simulator's
  ``high_rate`` fault does);
- :func:`rate_study` builds base profiles from the training days *at that rate*, replays
  every day at that rate with learning, and compares each trip with the same trip at
  10 Hz (measured energy) and with its own final energy (the end-of-trip forecast made at
  50 % and 90 % of the distance).

``benchmarks/rates.py`` prints the figures; ``tests/evaluate/test_rates.py`` holds the
issue's tolerances.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from busenergy.evaluate.metrics import forecast_errors_pct

#: Rate of the simulator's output [Hz].
NATIVE_RATE_HZ = 10.0


def change_rate(
    frame: pd.DataFrame,
    rate_hz: float,
    *,
    irregular: bool = False,
    seed: int = 0,
    power_sampling: str = "instant",
) -> pd.DataFrame:
    """Contract telemetry of a 10 Hz log at another rate.

    Parameters
    ----------
    frame : pandas.DataFrame
        Contract telemetry at :data:`NATIVE_RATE_HZ`, rows in time order per vehicle.
    rate_hz : float
        Target rate: 20 (densified) or 10 / k for an integer k (thinned) [Hz].
    irregular : bool
        Thinned rows at irregular intervals, uniform between 0.5 and 1.5 of the mean
        interval (a telematics box that sends "about" at that rate).
    seed : int
        Seed of the irregular intervals.
    power_sampling : str
        ``instant``: the kept rows as they are (snapshots of V and I); ``interval_mean``:
        each kept row's currents are set so that V * I is the mean power since the
        previous kept row (trapezoid over the 10 Hz rows), as a box that aggregates the
        CAN stream reports it.

    Returns
    -------
    pandas.DataFrame
        The rows at the new rate, same columns.
    """
    if rate_hz == 2 * NATIVE_RATE_HZ:
        return _densify(frame)
    k = NATIVE_RATE_HZ / rate_hz
    if rate_hz <= 0 or abs(k - round(k)) > 1e-9:
        raise ValueError(f"rate {rate_hz} Hz: use 20 Hz or 10 Hz / an integer")
    step = int(round(k))
    if step == 1 and not irregular and power_sampling == "instant":
        return frame.reset_index(drop=True)
    if power_sampling not in ("instant", "interval_mean"):
        raise ValueError(f"power_sampling {power_sampling!r}: use instant or interval_mean")
    rng = np.random.default_rng(seed)
    keep = np.zeros(len(frame), bool)
    means: list[tuple[np.ndarray, dict[str, np.ndarray]]] = []
    for _vid, idx in frame.groupby("vehicle_id", observed=True, sort=False).indices.items():
        n = len(idx)
        if irregular:
            lo, hi = max(1, int(round(0.5 * step))), max(1, int(round(1.5 * step)))
            gaps = rng.integers(lo, hi + 1, size=n // lo + 2)
            pos = np.cumsum(np.concatenate(([0], gaps)))
            pos = pos[pos < n]
        else:
            pos = np.arange(0, n, step)
        keep[idx[pos]] = True
        if power_sampling == "interval_mean":
            means.append((idx[pos], _interval_means(frame, idx, pos)))
    out = frame.copy()
    for rows, currents in means:
        for col, values in currents.items():
            out.loc[rows, col] = values
    return out.loc[keep].reset_index(drop=True)


def _interval_means(frame: pd.DataFrame, idx: np.ndarray, pos: np.ndarray) -> dict[str, np.ndarray]:
    """Currents at rows ``idx[pos]`` whose power is the mean since the previous kept row."""
    t = frame["time"].to_numpy()[idx]
    out: dict[str, np.ndarray] = {}
    for v, i in (("battery_voltage", "battery_current"), ("drive_voltage", "drive_current")):
        if v not in frame or i not in frame:
            continue
        volts = frame[v].to_numpy()[idx]
        p = volts * frame[i].to_numpy()[idx]
        e = np.concatenate(([0.0], np.cumsum(0.5 * (p[1:] + p[:-1]) * np.diff(t))))
        mean_p = p[pos].copy()
        mean_p[1:] = np.diff(e[pos]) / np.diff(t[pos])
        out[i] = mean_p / volts[pos]
    return out


def _densify(frame: pd.DataFrame) -> pd.DataFrame:
    """A mid-point row between each two rows of a vehicle 0.5 s apart or less (20 Hz)."""
    parts = []
    for _vid, part in frame.groupby("vehicle_id", observed=True, sort=False):
        t = part["time"].to_numpy()
        close = np.flatnonzero(np.diff(t) <= 0.5)  # no mid-point inside a gap (overnight)
        a = part.iloc[close].reset_index(drop=True)
        b = part.iloc[close + 1].reset_index(drop=True)
        mid = a.copy()
        for col in part.columns:
            if part[col].dtype.kind == "f":
                mid[col] = 0.5 * (a[col].to_numpy() + b[col].to_numpy())
        for v, i in (("battery_voltage", "battery_current"), ("drive_voltage", "drive_current")):
            if v in part and i in part:
                p = 0.5 * (a[v] * a[i] + b[v] * b[i])
                mid[i] = p / mid[v]
        if "heading" in part:
            ra, rb = np.deg2rad(a["heading"].to_numpy()), np.deg2rad(b["heading"].to_numpy())
            mid["heading"] = np.mod(
                np.rad2deg(np.arctan2(np.sin(ra) + np.sin(rb), np.cos(ra) + np.cos(rb))), 360.0
            )
        both = pd.concat([part.reset_index(drop=True), mid], ignore_index=True)
        order = np.argsort(
            np.concatenate((np.arange(len(part)) * 2.0, close * 2.0 + 1.0)), kind="stable"
        )
        parts.append(both.iloc[order])
    out = pd.concat(parts, ignore_index=True)
    return out.sort_values("time", kind="stable").reset_index(drop=True)


@dataclass(frozen=True)
class RateResult:
    """One rate's run of :func:`rate_study`.

    Attributes
    ----------
    label : str
        E.g. ``"1 Hz"`` or ``"1 Hz irregular"``.
    rate_hz : float
        Mean sample rate [Hz].
    samples : int
        Samples fed [1].
    trips : pandas.DataFrame
        The trips of the evaluated days: trips CSV columns, then ``measured_10hz_kwh``,
        ``measured_vs_10hz_pct`` (signed), ``forecast_50_pct``, ``forecast_90_pct``,
        ``mean_reliability``.
    gaps : int
        Intervals counted as gaps by the cleaner [1].
    """

    label: str
    rate_hz: float
    samples: int
    trips: pd.DataFrame
    gaps: int

    def summary(self) -> dict[str, float]:
        """Means (and the worst measured-energy deviation) over complete trips [%], [1]."""
        t = self.trips[self.trips["status"] == "complete"]
        dev = t["measured_vs_10hz_pct"].abs()
        return {
            "trips": float(len(t)),
            "measured_vs_10hz_mean_pct": float(dev.mean()),
            "measured_vs_10hz_max_pct": float(dev.max()),
            "forecast_50_pct": float(t["forecast_50_pct"].mean()),
            "forecast_90_pct": float(t["forecast_90_pct"].mean()),
            "reliability_pct": float(t["mean_reliability"].mean()),
            "bridged_kwh": float(t["bridged_kwh"].sum()),
            "gaps": float(self.gaps),
        }


def rate_study(
    telemetry: pd.DataFrame,
    routes_path: str,
    route_ids: Sequence[str],
    train_until_s: float,
    rates: Sequence[tuple[str, float, bool, str]],
    store_dir: str,
) -> list[RateResult]:
    """Build profiles and replay at each rate; compare the trips with the 10 Hz run.

    Parameters
    ----------
    telemetry : pandas.DataFrame
        Contract telemetry at 10 Hz (the simulator's).
    routes_path : str
        Routes file (TOML).
    route_ids : sequence of str
        Routes to build base profiles for.
    train_until_s : float
        Rows before this time build the base profiles; trips departing at or after it
        are evaluated [s].
    rates : sequence of (label, rate_hz, irregular, power_sampling)
        The runs; the first must be 10 Hz regular with instantaneous samples (the
        reference). ``power_sampling`` is used for :func:`change_rate` and the engine.
    store_dir : str
        Folder for one SQLite store per run.

    Returns
    -------
    list of RateResult
        In the order of ``rates``.
    """
    from busenergy.engine import EngineSettings, build_profile, replay
    from busenergy.routes import load_routes
    from busenergy.store import open_store
    from busenergy.telemetry import table_from_frame

    if not rates or rates[0][1:] != (NATIVE_RATE_HZ, False, "instant"):
        raise ValueError("the first rate must be the regular 10 Hz reference")
    route_set = load_routes(routes_path)
    reference: pd.DataFrame | None = None
    results: list[RateResult] = []
    for i, (label, rate_hz, irregular, sampling) in enumerate(rates):
        frame = change_rate(
            telemetry, rate_hz, irregular=irregular, seed=i, power_sampling=sampling
        )
        settings = EngineSettings(power_sampling=sampling)
        train = table_from_frame(frame[frame["time"] < train_until_s], label=f"{label} train")
        table = table_from_frame(frame, label=label)
        with open_store(f"{store_dir}/rate_{i}.sqlite") as store:
            for rid in route_ids:
                build_profile(train, route_set, rid, store, settings=settings)
            res = replay(table, route_set, store, settings)
        trips = res.trips[res.trips["start_time"] >= train_until_s].reset_index(drop=True)
        trips = _with_forecasts(trips, res.predictions)
        if reference is None:
            reference = trips
        trips = _with_reference(trips, reference)
        results.append(
            RateResult(label, _mean_rate(frame), len(frame), trips, res.counters.get("gaps", 0))
        )
    return results


def _mean_rate(frame: pd.DataFrame) -> float:
    dts = [
        float(np.median(np.diff(g["time"].to_numpy())))
        for _v, g in frame.groupby("vehicle_id", observed=True)
        if len(g) > 1
    ]
    return 1.0 / float(np.mean(dts)) if dts else math.nan


def _with_forecasts(trips: pd.DataFrame, predictions: pd.DataFrame) -> pd.DataFrame:
    by_trip = dict(tuple(predictions.groupby("trip", sort=False)))
    f50, f90, rel = [], [], []
    for row in trips.itertuples():
        p = by_trip.get(row.trip)
        if p is None or not len(p):
            f50.append(math.nan)
            f90.append(math.nan)
            rel.append(math.nan)
            continue
        err = forecast_errors_pct(
            p["progress"].to_numpy(),
            p["projected_kwh"].to_numpy(),
            float(row.measured_kwh),
            at=(0.5, 0.9),
        )
        f50.append(err[0.5])
        f90.append(err[0.9])
        rel.append(float(p["reliability"].mean()))
    out = trips.copy()
    out["forecast_50_pct"] = f50
    out["forecast_90_pct"] = f90
    out["mean_reliability"] = rel
    return out


def _with_reference(trips: pd.DataFrame, reference: pd.DataFrame) -> pd.DataFrame:
    """The same trip at 10 Hz: same vehicle and route, departure within 30 s."""
    ref_kwh = []
    for row in trips.itertuples():
        cand = reference[
            (reference["vehicle_id"] == row.vehicle_id)
            & (reference["route_id"] == row.route_id)
            & ((reference["start_time"] - row.start_time).abs() < 30.0)
        ]
        ref_kwh.append(float(cand["measured_kwh"].iloc[0]) if len(cand) else math.nan)
    out = trips.copy()
    out["measured_10hz_kwh"] = ref_kwh
    out["measured_vs_10hz_pct"] = (
        (out["measured_kwh"] - out["measured_10hz_kwh"]) / out["measured_10hz_kwh"] * 100.0
    )
    return out
