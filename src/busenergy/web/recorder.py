"""What the display remembers of the live service: trip traces, tracks, forecasts.

The contract's API gives each bus's *latest* prediction; a chart over distance, a map
track and the errors of a trip's forecast at 50 % / 90 % of the route need the history.
:class:`TraceRecorder` is a :class:`~busenergy.service.core.Listener`: the service hands
it every prediction and every finished trip, and it keeps, per trip, a thinned trace (one
point per ``step_m`` of distance or ``max_gap_s`` of time, whichever comes first), the
bus's track (its position once per telemetry batch) and the projections made when the
trip passed 50 % and 90 % of the route. Running trips are kept whole; the last
``keep_trips`` finished trips stay for the trip view. Everything is in memory and bounded:
a trip from before the service started has no trace (the store keeps trip profiles, not
predictions), and the trip view then draws what the stored trip profile holds.
"""

from __future__ import annotations

import math
from collections import OrderedDict, deque
from dataclasses import dataclass, field
from typing import Any

from busenergy.records import Prediction, TripSummary

#: Columns of a trace, in order (predictions CSV names; ``speed`` from the samples) [units
#: as in the predictions CSV: m, s, kWh, %, bit mask].
TRACE_COLUMNS: tuple[str, ...] = (
    "distance",
    "time",
    "progress",
    "normative_kwh",
    "projected_kwh",
    "measured_kwh",
    "estimated_kwh",
    "projected_low_kwh",
    "projected_high_kwh",
    "reliability",
    "checks",
)

#: Fractions of the route at which a trip's projection is kept as its forecast [1].
FORECAST_FRACTIONS: tuple[float, ...] = (0.5, 0.9)

#: A prediction of the same trip this much closer to the start than the one before means
#: the engine re-anchored the trip (restarted it at the terminal): its trace starts again
#: (the page's driver view does the same) [m].
REANCHOR_M: float = 20.0


def _finite(value: float) -> float | None:
    return value if math.isfinite(value) else None


@dataclass
class TripTrace:
    """One trip's thinned prediction history, track and forecasts.

    Attributes
    ----------
    trip, vehicle_id, route_id : str
        The trip and its bus and route.
    columns : dict of str to list
        One list per :data:`TRACE_COLUMNS` name, indexed by kept point.
    track : list of [time, lat, lon, speed]
        Position once per telemetry batch [s, deg, deg, m/s].
    forecasts : dict of str to float
        ``"0.5"``/``"0.9"``: the projected energy when the trip first passed that fraction
        of the route [kWh].
    summary : TripSummary or None
        Set when the trip ended.
    """

    trip: str
    vehicle_id: str
    route_id: str
    columns: dict[str, list[float | None]] = field(
        default_factory=lambda: {c: [] for c in TRACE_COLUMNS}
    )
    track: list[list[float | None]] = field(default_factory=list)
    forecasts: dict[str, float] = field(default_factory=dict)
    summary: TripSummary | None = None
    _last_distance: float = -math.inf
    _last_time: float = -math.inf
    _seen_distance: float = -math.inf
    _pending: Prediction | None = None

    @property
    def n_points(self) -> int:
        return len(self.columns["distance"])

    def to_dict(self) -> dict[str, Any]:
        """The trace as the web API's JSON object (columns as arrays)."""
        self.flush()
        return {
            "trip": self.trip,
            "vehicle_id": self.vehicle_id,
            "route_id": self.route_id,
            "columns": list(TRACE_COLUMNS),
            "data": {c: list(v) for c, v in self.columns.items()},
            "track": [list(p) for p in self.track],
            "forecasts": dict(self.forecasts),
            "summary": self.summary.to_dict() if self.summary is not None else None,
        }

    def add(self, p: Prediction, step_m: float, max_gap_s: float) -> None:
        """Keep ``p`` if it is ``step_m`` past the last kept point or ``max_gap_s`` later.

        A prediction well behind the one before (the trip was re-anchored) drops the points
        and forecasts kept so far: they belong to a start that did not count.
        """
        if p.distance < self._seen_distance - REANCHOR_M:
            self.columns = {c: [] for c in TRACE_COLUMNS}
            self.forecasts.clear()
            self._last_distance = -math.inf
            self._last_time = -math.inf
            self._pending = None
        if math.isfinite(p.distance):
            self._seen_distance = p.distance
        for frac in FORECAST_FRACTIONS:
            key = f"{frac:g}"
            if key not in self.forecasts and p.progress >= frac and math.isfinite(p.projected_kwh):
                self.forecasts[key] = p.projected_kwh
        if p.distance - self._last_distance >= step_m or p.time - self._last_time >= max_gap_s:
            self._keep(p)
            self._pending = None
        else:
            self._pending = p  # the newest point is always shown (kept at flush)

    def flush(self) -> None:
        """Keep the newest prediction even if it was within ``step_m`` of the last kept."""
        if self._pending is not None:
            self._keep(self._pending)
            self._pending = None

    def _keep(self, p: Prediction) -> None:
        self._last_distance = p.distance
        self._last_time = p.time
        cols = self.columns
        for name in TRACE_COLUMNS:
            value = getattr(p, name, math.nan)
            if name == "checks":
                cols[name].append(int(value))
            else:
                cols[name].append(_finite(float(value)))

    def thin(self) -> None:
        """Halve the kept points (every other one), keeping the first and the last."""
        for name, values in self.columns.items():
            last = values[-1:]
            kept = values[:-1:2] + last
            self.columns[name] = kept
        if len(self.track) > 2:
            self.track = self.track[:-1:2] + self.track[-1:]


class TraceRecorder:
    """A service listener that keeps the display's history (see the module docstring).

    Parameters
    ----------
    position : callable
        ``position(vehicle_id)`` -> (time, lat, lon, speed) of the bus's latest sample
        [s, deg, deg, m/s], or None.
    step_m : float
        Distance between kept trace points [m].
    max_gap_s : float
        Longest sample time between kept trace points (a standing bus) [s].
    max_points : int
        A running trip's trace is thinned by half when it grows past this [1].
    keep_trips : int
        Finished trips kept [1].
    """

    def __init__(
        self,
        position: Any,
        step_m: float = 5.0,
        max_gap_s: float = 2.0,
        max_points: int = 4000,
        keep_trips: int = 200,
    ) -> None:
        if not (step_m > 0 and max_gap_s > 0 and max_points >= 10 and keep_trips >= 1):
            raise ValueError("step_m and max_gap_s must be > 0, max_points >= 10, keep_trips >= 1")
        self.position = position
        self.step_m = step_m
        self.max_gap_s = max_gap_s
        self.max_points = max_points
        self.keep_trips = keep_trips
        self.running: dict[str, TripTrace] = {}  # by vehicle id
        self.finished: OrderedDict[str, TripTrace] = OrderedDict()  # by trip id
        self.recent: dict[str, deque[list[float | None]]] = {}  # by vehicle: last positions

    # ------------------------------------------------------------ Listener protocol
    def on_predictions(self, vehicle_id: str, predictions: list[Prediction]) -> None:
        """Add a batch's predictions to the bus's running trip (a new trip starts one)."""
        for p in predictions:
            trace = self.running.get(vehicle_id)
            if trace is None or trace.trip != p.trip:
                if trace is not None:  # ended without a trip event (should not happen)
                    self._finish(trace)
                trace = TripTrace(p.trip, vehicle_id, p.route_id)
                self.running[vehicle_id] = trace
            trace.add(p, self.step_m, self.max_gap_s)
            if trace.n_points > self.max_points:
                trace.thin()
        pos = self.position(vehicle_id)
        trace = self.running.get(vehicle_id)
        if pos is not None:
            point = [_finite(float(v)) for v in pos]
            if trace is not None:
                trace.track.append(point)
            recent = self.recent.setdefault(vehicle_id, deque(maxlen=600))
            recent.append(point)

    def on_trip(self, summary: TripSummary) -> None:
        """The trip ended: move its trace to the finished ones."""
        trace = self.running.get(summary.vehicle_id)
        if trace is not None and trace.trip == summary.trip:
            del self.running[summary.vehicle_id]
        else:
            trace = self.finished.get(summary.trip) or TripTrace(
                summary.trip, summary.vehicle_id, summary.route_id
            )
        trace.summary = summary
        self._finish(trace)

    # ------------------------------------------------------------ queries
    def trace_of_vehicle(self, vehicle_id: str) -> TripTrace | None:
        """The running trip's trace of a bus, None when it is not on a trip."""
        return self.running.get(vehicle_id)

    def trace_of_trip(self, trip: str) -> TripTrace | None:
        """A running or finished trip's trace, None when it is not (or no longer) kept."""
        found = self.finished.get(trip)
        if found is not None:
            return found
        for trace in self.running.values():
            if trace.trip == trip:
                return trace
        return None

    def tracks(self, route_id: str | None = None) -> dict[str, list[list[float | None]]]:
        """Recent tracks of the buses (of trips of ``route_id`` when given), by vehicle."""
        out: dict[str, list[list[float | None]]] = {}
        if route_id is None:
            for vid, recent in self.recent.items():
                out[vid] = list(recent)
            return out
        for trace in list(self.finished.values())[-10:]:
            if trace.route_id == route_id and trace.track:
                out[trace.trip] = trace.track
        for trace in self.running.values():
            if trace.route_id == route_id and trace.track:
                out[trace.trip] = trace.track
        return out

    def _finish(self, trace: TripTrace) -> None:
        trace.flush()
        self.finished[trace.trip] = trace
        self.finished.move_to_end(trace.trip)
        while len(self.finished) > self.keep_trips:
            self.finished.popitem(last=False)


__all__ = ["FORECAST_FRACTIONS", "REANCHOR_M", "TRACE_COLUMNS", "TraceRecorder", "TripTrace"]
