"""Calibrating and scoring the 90 % interval of the projection (issue 12 point 6).

- :class:`PointCollector` takes a replay's predictions as they stream (``on_rows``) and
  its trips as they end (``on_trips``), and keeps per complete trip only the projection
  and its interval at the progress points (0, 0.1, ..., 1.0 and the forecast fractions)
  plus the accumulated tracking error: memory holds the trips in progress.
- :func:`calibrate_interval` turns training trips' relative errors at the interval
  tables' points (0, 0.1, ..., 1.0) into ``EngineSettings.interval_low_pct`` /
  ``interval_high_pct``: at each point the 5 % and 95 % quantiles of
  (final measured - projected) / |normative|, as conformal order statistics (rank
  ceil(0.95 (n + 1)) of n trips, so that with few trips the band is the widest seen, not
  narrower than the data can support).
- :func:`coverage` is the share of trips whose final energy lies inside the interval.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from busenergy.engine.split import CHARGING
from busenergy.evaluate.metrics import FORECAST_FRACTIONS, accumulated_tracking_error_pct

#: Progress points of the interval tables (EngineSettings.INTERVAL_POINTS of them) [1].
TABLE_POINTS: tuple[float, ...] = tuple(round(0.1 * k, 1) for k in range(11))
#: Points scored: pre-trip (0) and the forecast fractions [1].
SCORED_POINTS: tuple[float, ...] = (0.0, *FORECAST_FRACTIONS)
#: Nominal coverage of the interval [1].
NOMINAL_COVERAGE = 0.9

_COLUMNS = (
    "progress",
    "projected_kwh",
    "projected_low_kwh",
    "projected_high_kwh",
    "estimated_kwh",
    "measured_kwh",
)


@dataclass(frozen=True)
class TripPoints:
    """One complete trip's projection and interval at the progress points.

    Attributes
    ----------
    vehicle_id, route_id, trip : str
        The trip.
    start_time : float
        Departure [s].
    measured_kwh : float
        The trip's final measured energy [kWh].
    normative_kwh : float
        The trip's offline estimate, the unit of the interval tables [kWh].
    points : dict
        Progress point -> (projected, low, high) at the first prediction whose progress
        is >= the point (the first prediction for 0); NaNs where the trip never got there
        [kWh].
    tracking_pct : float
        Accumulated tracking error (SYSTEM.md 7, eq. 6.4) [%].
    """

    vehicle_id: str
    route_id: str
    trip: str
    start_time: float
    measured_kwh: float
    normative_kwh: float = math.nan
    points: dict[float, tuple[float, float, float]] = field(default_factory=dict)
    tracking_pct: float = math.nan

    def error_pct(self, point: float) -> float:
        """(final measured - projected) / |normative| at ``point`` [%] (signed)."""
        proj = self.points.get(point, (math.nan,) * 3)[0]
        norm = abs(self.normative_kwh)
        if not (math.isfinite(proj) and math.isfinite(norm) and norm > 0.0):
            return math.nan
        return (self.measured_kwh - proj) / norm * 100.0


def trip_points(
    frame: pd.DataFrame | dict[str, np.ndarray],
    row: dict[str, Any],
    points: Sequence[float] = tuple(sorted(set(TABLE_POINTS) | set(SCORED_POINTS))),
) -> TripPoints:
    """The :class:`TripPoints` of one trip's prediction rows (in time order) and trips row.

    Parameters
    ----------
    frame : DataFrame or dict of arrays
        The trip's prediction columns (``progress``, ``projected_kwh``, and, when present,
        ``projected_low_kwh``, ``projected_high_kwh``, ``estimated_kwh``,
        ``measured_kwh``).
    row : dict
        The trips CSV row (``measured_kwh``, ``vehicle_id`` ...).
    points : sequence of float
        Progress points [1].
    """
    n = len(frame["progress"])
    nan = np.full(n, np.nan)

    def col(name: str) -> np.ndarray:
        return np.asarray(frame[name], dtype=np.float64) if name in frame else nan

    prog = col("progress")
    proj = col("projected_kwh")
    low = col("projected_low_kwh")
    high = col("projected_high_kwh")
    usable = np.isfinite(prog) & np.isfinite(proj)
    out: dict[float, tuple[float, float, float]] = {}
    for p in points:
        hits = np.flatnonzero(usable & (prog >= p)) if p > 0.0 else np.flatnonzero(usable)
        if hits.size:
            i = int(hits[0])
            out[float(p)] = (float(proj[i]), float(low[i]), float(high[i]))
        else:
            out[float(p)] = (math.nan, math.nan, math.nan)
    est = col("estimated_kwh")
    meas = col("measured_kwh")
    tracking = (
        accumulated_tracking_error_pct(est, meas) if n and np.isfinite(est).any() else math.nan
    )
    return TripPoints(
        vehicle_id=str(row.get("vehicle_id", "")),
        route_id=str(row.get("route_id", "")),
        trip=str(row.get("trip", "")),
        start_time=float(row.get("start_time", math.nan)),
        measured_kwh=float(row.get("measured_kwh", math.nan)),
        normative_kwh=float(row.get("normative_kwh", math.nan)),
        points=out,
        tracking_pct=float(tracking),
    )


class PointCollector:
    """Streams a replay's predictions and trips into one :class:`TripPoints` per complete
    trip (``rows`` as ``on_rows``, ``trips`` as ``on_trips``).

    Parameters
    ----------
    route_ids : iterable of str, optional
        Keep only trips of these routes.
    """

    def __init__(self, route_ids: Iterable[str] | None = None) -> None:
        self.wanted = None if route_ids is None else {str(r) for r in route_ids}
        self._buffers: dict[str, list[dict[str, np.ndarray]]] = {}
        self.trips_points: list[TripPoints] = []
        #: Trips that ended other than complete, or of other routes [1].
        self.skipped = 0
        #: Complete trips left out because a charger fed the battery during them (flag
        #: ``charging``): their measured energy is not the trip's, so no forecast of it can
        #: be scored (as :func:`busenergy.evaluate.guarantee.trip_errors` leaves them out) [1].
        self.charging_excluded = 0

    def rows(self, batch: Any) -> None:
        """Buffer a batch of predictions (Prediction tuples or a RecordBatch) by trip."""
        from busenergy.records import PREDICTION_COLUMNS

        if isinstance(batch, list | tuple):
            if not batch:
                return
            cols = list(zip(*batch, strict=True))
            trip = np.asarray(cols[PREDICTION_COLUMNS.index("trip")], dtype=object)
            values = {
                c: np.asarray(cols[PREDICTION_COLUMNS.index(c)], dtype=np.float64) for c in _COLUMNS
            }
        else:
            if batch.num_rows == 0:
                return
            trip = np.asarray(batch.column("trip").to_pylist(), dtype=object)
            values = {
                c: np.asarray(batch.column(c).to_numpy(zero_copy_only=False), dtype=np.float64)
                for c in _COLUMNS
            }
        codes, names = pd.factorize(pd.Series(trip, dtype=object))
        order = np.argsort(codes, kind="stable")
        bounds = np.searchsorted(codes[order], np.arange(len(names) + 1))
        for k, name in enumerate(names):
            idx = order[bounds[k] : bounds[k + 1]]
            self._buffers.setdefault(str(name), []).append({c: v[idx] for c, v in values.items()})

    def trips(self, summaries: Iterable[Any]) -> None:
        """Reduce the ended trips to their points (and drop their rows)."""
        for summary in summaries:
            row = summary.to_dict() if hasattr(summary, "to_dict") else dict(summary)
            pieces = self._buffers.pop(str(row.get("trip")), [])
            if str(row.get("status")) != "complete" or not pieces:
                self.skipped += 1
                continue
            if self.wanted is not None and str(row.get("route_id")) not in self.wanted:
                self.skipped += 1
                continue
            if CHARGING in str(row.get("flags", "") or "").split(";"):
                self.charging_excluded += 1
                continue
            frame = {c: np.concatenate([p[c] for p in pieces]) for c in _COLUMNS}
            self.trips_points.append(trip_points(frame, row))


def _conformal_rank(n: int, q: float) -> int:
    """0-based index of the order statistic for quantile ``q`` of ``n`` values."""
    k = math.ceil(q * (n + 1)) - 1
    return min(max(k, 0), n - 1)


def quantile_band(
    values: Sequence[float] | np.ndarray, coverage: float = NOMINAL_COVERAGE
) -> tuple[float, float]:
    """The (low, high) conformal order statistics holding ``coverage`` of ``values``
    between them (NaNs ignored; NaN, NaN for no value)."""
    v = np.sort(np.asarray(values, dtype=np.float64))
    v = v[np.isfinite(v)]
    if v.size == 0:
        return math.nan, math.nan
    tail = 0.5 * (1.0 - coverage)
    hi = v[_conformal_rank(v.size, 1.0 - tail)]
    lo = -np.sort(-v)[_conformal_rank(v.size, 1.0 - tail)]
    return float(lo), float(hi)


def calibrate_interval(
    trips: Sequence[TripPoints], coverage: float = NOMINAL_COVERAGE
) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """``interval_low_pct`` and ``interval_high_pct`` from training trips [%].

    At each point of :data:`TABLE_POINTS` the low and high conformal order statistics of
    the trips' relative errors (:meth:`TripPoints.error_pct`). A point no trip reached
    takes its neighbour's values (the tables must be complete). Raises ValueError when
    no trip has a finite error anywhere.
    """
    lows: list[float] = []
    highs: list[float] = []
    for p in TABLE_POINTS:
        lo, hi = quantile_band([t.error_pct(p) for t in trips], coverage)
        lows.append(lo)
        highs.append(hi)
    lo_a = pd.Series(lows).ffill().bfill()
    hi_a = pd.Series(highs).ffill().bfill()
    if lo_a.isna().any() or hi_a.isna().any():
        raise ValueError(
            "no training trip has a finite projection error: the interval cannot be "
            "calibrated; give training days with complete trips"
        )
    return tuple(float(x) for x in lo_a), tuple(float(x) for x in hi_a)


def coverage(trips: Sequence[TripPoints], point: float) -> float:
    """Share of trips whose final measured energy lies in [low, high] at ``point`` [1]
    (trips without a finite interval there are not counted; NaN for none)."""
    inside = []
    for t in trips:
        _, lo, hi = t.points.get(point, (math.nan,) * 3)
        if math.isfinite(lo) and math.isfinite(hi) and math.isfinite(t.measured_kwh):
            inside.append(lo <= t.measured_kwh <= hi)
    return float(np.mean(inside)) if inside else math.nan


__all__ = [
    "NOMINAL_COVERAGE",
    "SCORED_POINTS",
    "TABLE_POINTS",
    "PointCollector",
    "TripPoints",
    "calibrate_interval",
    "coverage",
    "quantile_band",
    "trip_points",
]
