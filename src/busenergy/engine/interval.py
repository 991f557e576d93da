"""The 90 % interval of a projection (issue 12 point 6): a pure function.

Two sources of doubt about the trip's final energy, added up:

- **past trips**: at each progress point the 5 % and 95 % quantiles of past trips'
  error of the projection in % of the trip's expected (normative) energy,
  (final measured - projected) / |normative|, tabulated at progress 0, 0.1, ..., 1.0
  (``EngineSettings.interval_low_pct`` / ``interval_high_pct``,
  calibrated by :func:`busenergy.evaluate.interval.calibrate_interval`). They carry
  everything the model does not know: load, weather, traffic, driver, the trip-to-trip
  spread of the remainder. They scale with the normative energy, not with the
  projection: that is fixed for the trip and positive, where a projection can pass near
  zero (a regenerating downhill direction) and a share of it would collapse the band.
- **the filters**: the mass and aux-gain variances P of the two estimators times the
  remaining reference integrals, s^2 = (psi_rest)^2 P_mass + (aux_rest)^2 P_gain [kWh^2],
  widening each side by z s (``EngineSettings.interval_filter_z``; 0 leaves it out).

Both engines (``engine/vehicle.py`` and the batch kernel ``engine/batch/_ckernel.c`` with
its Python reference ``engine/batch/_kernel.py``) compute this inline, operation for
operation; :func:`projection_interval` is the reference the tests hold them to.

Learned where the system runs (:class:`IntervalBook`): each engine records its own
projection at the first prediction at or past each table point (O(1) per sample); when a
complete trip ends, its errors (final measured - projected) / |normative| [%] at the points
join a fixed-size window of the route's last ``interval_window_trips`` trips
(:func:`trip_errors_pct`), kept in the store, and the route's tables are recalibrated from
the window as conformal order statistics (:func:`window_tables`). The coverage level of
each point adapts to the route's recent trips (adaptive conformal inference, Gibbs and
Candes 2021): after a trip whose final energy fell outside the band at a point the level
rises by ``interval_adapt_rate`` x 0.9, after one inside it falls by ``interval_adapt_rate``
x 0.1, so over time about 10 % fall outside even when the days change (season, load).
Until a route has ``interval_min_trips`` trips in its window its trips use the settings'
tables (by default the wide :data:`~busenergy.engine.settings.DEFAULT_INTERVAL_LOW_PCT` /
``HIGH_PCT`` band) and their predictions lack the ``interval_ok`` check bit.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

#: Spacing of the interval tables' progress points [1].
INTERVAL_STEP = 0.1


def table_share(table: Sequence[float], progress: float) -> float:
    """A progress table's value at ``progress``: linear between points 0, 0.1, ..., 1.0,
    the end values outside [0, 1] [%]."""
    last = len(table) - 1
    x = progress * last
    if not x > 0.0:  # also NaN
        return table[0]
    i = int(x)
    if i >= last:
        return table[last]
    v0 = table[i]
    return v0 + (x - i) * (table[i + 1] - v0)


def filter_sd_kwh(
    psi_rest_kwh_kg: float,
    mass_p_kg2: float,
    aux_rest_kwh: float,
    gain_p: float,
) -> float:
    """Standard deviation of the remainder from the filters' variances [kWh].

    Parameters
    ----------
    psi_rest_kwh_kg : float
        Reference drive integral still ahead, psi_tot - psi_so_far [kWh/kg].
    mass_p_kg2 : float
        The mass filter's P [kg^2].
    aux_rest_kwh : float
        Reference auxiliary energy still ahead (at the trip's pace) [kWh].
    gain_p : float
        The aux-gain filter's P [1]; 0 when the gain is not estimated (battery only).
    """
    v = psi_rest_kwh_kg * psi_rest_kwh_kg * mass_p_kg2 + aux_rest_kwh * aux_rest_kwh * gain_p
    return math.sqrt(v) if v > 0.0 else 0.0


def projection_interval(
    projected_kwh: float,
    normative_kwh: float,
    progress: float,
    low_pct: Sequence[float],
    high_pct: Sequence[float],
    filter_sd: float = 0.0,
    z: float = 0.0,
) -> tuple[float, float]:
    """The 90 % interval (low, high) of a projection [kWh].

    low = projected + |normative| low_pct(progress) / 100 - z s,
    high = projected + |normative| high_pct(progress) / 100 + z s.

    Parameters
    ----------
    projected_kwh : float
        The projection of the trip's energy [kWh].
    normative_kwh : float
        The trip's offline (normative) estimate [kWh].
    progress : float
        Distance over the reference length [1].
    low_pct, high_pct : sequence of float
        The 5 % and 95 % quantile tables at progress 0, 0.1, ..., 1.0 [%].
    filter_sd : float
        :func:`filter_sd_kwh` [kWh].
    z : float
        Filter standard deviations added on each side [1].
    """
    widen = z * filter_sd
    kwh_per_pct = 0.01 * abs(normative_kwh)
    lo = projected_kwh + kwh_per_pct * table_share(low_pct, progress) - widen
    hi = projected_kwh + kwh_per_pct * table_share(high_pct, progress) + widen
    return lo, hi


def record_points(
    points: list[float], next_k: int, progress: float, projected_kwh: float
) -> int:
    """Record ``projected_kwh`` at every table point ``k`` (progress k / (n - 1)) not yet
    recorded that ``progress`` reached (``progress * (n - 1) >= k``); the next point to
    record. Both engines do this inline after each projection."""
    last = len(points) - 1
    x = progress * last
    k = next_k
    while k <= last and x >= k:
        points[k] = projected_kwh
        k += 1
    return k


def trip_errors_pct(
    measured_kwh: float, normative_kwh: float, projections_kwh: Sequence[float]
) -> tuple[float, ...] | None:
    """A finished trip's errors (measured - projected) / |normative| at the table points
    [%] (NaN where the trip recorded none), or None when the trip cannot teach anything
    (no finite measured or normative energy, or no point recorded)."""
    norm = abs(normative_kwh)
    if not (math.isfinite(measured_kwh) and math.isfinite(norm) and norm > 0.0):
        return None
    out = tuple(
        (measured_kwh - p) / norm * 100.0 if math.isfinite(p) else math.nan
        for p in projections_kwh
    )
    return out if any(math.isfinite(e) for e in out) else None


def conformal_rank(n: int, q: float) -> int:
    """0-based index of the order statistic for quantile ``q`` of ``n`` values
    (rank ceil(q (n + 1)), clipped to the sample)."""
    k = math.ceil(q * (n + 1)) - 1
    return min(max(k, 0), n - 1)


def window_tables(
    window: Sequence[Sequence[float]], levels: Sequence[float]
) -> tuple[tuple[float, ...], tuple[float, ...]] | None:
    """Low and high tables from a window of trips' errors [%]: at point k the two-sided
    conformal order statistics holding ``levels[k]`` of the finite errors there; a point
    without any takes its nearest neighbour's values; None for no finite error at all."""
    n_pts = len(levels)
    lo: list[float] = []
    hi: list[float] = []
    for k in range(n_pts):
        v = sorted(e[k] for e in window if math.isfinite(e[k]))
        if not v:
            lo.append(math.nan)
            hi.append(math.nan)
            continue
        tail = 0.5 * (1.0 - levels[k])
        r = conformal_rank(len(v), 1.0 - tail)
        hi.append(v[r])
        lo.append(v[len(v) - 1 - r])
    if all(math.isnan(x) for x in lo):
        return None
    for seq in (lo, hi):  # fill points no trip reached from their neighbours
        for k in range(1, n_pts):
            if math.isnan(seq[k]):
                seq[k] = seq[k - 1]
        for k in range(n_pts - 2, -1, -1):
            if math.isnan(seq[k]):
                seq[k] = seq[k + 1]
    return tuple(lo), tuple(hi)


#: Format of a route's stored interval state (:meth:`RouteInterval.to_json`).
INTERVAL_STATE_VERSION = 1


@dataclass
class RouteInterval:
    """One route's learned interval: the window of its last trips' errors, the adaptive
    coverage level per point, and the tables they give."""

    window: deque[tuple[float, ...]]
    levels: list[float]
    trips_seen: int = 0
    tables: tuple[tuple[float, ...], tuple[float, ...]] | None = None
    #: per point, the running (exponentially weighted) mean of recent trips' errors the
    #: window's residuals are centred on (all 0 with ``interval_bias_rate`` 0) [%]
    bias: list[float] = field(default_factory=list)

    def recalibrate(self) -> None:
        """The tables from the window's residuals, shifted by the running bias."""
        t = window_tables(self.window, self.levels)
        if t is None or not any(self.bias):
            self.tables = t
            return
        b = self.bias
        self.tables = (
            tuple(x + b[k] for k, x in enumerate(t[0])),
            tuple(x + b[k] for k, x in enumerate(t[1])),
        )

    def to_json(self) -> str:
        """The stored form: JSON text (NaN as null) with a SHA-256 of its body."""
        body = {
            "version": INTERVAL_STATE_VERSION,
            "points": len(self.levels),
            "levels": self.levels,
            "bias": self.bias,
            "trips_seen": self.trips_seen,
            "errors_pct": [[None if math.isnan(x) else x for x in e] for e in self.window],
        }
        text = json.dumps(body, sort_keys=True, separators=(",", ":"))
        return json.dumps(
            {"body": text, "sha256": hashlib.sha256(text.encode()).hexdigest()},
            separators=(",", ":"),
        )

    @staticmethod
    def from_json(text: str, n_points: int, window_trips: int) -> RouteInterval:
        """Inverse of :meth:`to_json`; ValueError naming what is wrong for a corrupt or
        foreign state (checksum, version, shape, non-numbers)."""
        try:
            outer = json.loads(text)
            body_text = outer["body"]
            if hashlib.sha256(body_text.encode()).hexdigest() != outer["sha256"]:
                raise ValueError("checksum mismatch")
            body = json.loads(body_text)
            if body["version"] != INTERVAL_STATE_VERSION:
                raise ValueError(f"format version {body['version']}, not {INTERVAL_STATE_VERSION}")
            if body["points"] != n_points or len(body["levels"]) != n_points:
                raise ValueError(f"{body['points']} points, the engine's tables hold {n_points}")
            levels = [float(x) for x in body["levels"]]
            bias = [float(x) for x in body.get("bias", [0.0] * n_points)]
            if len(bias) != n_points or not all(math.isfinite(x) for x in bias):
                raise ValueError("the running bias must hold one finite value per point")
            errors = []
            for e in body["errors_pct"]:
                if len(e) != n_points:
                    raise ValueError("a trip's errors do not hold one value per point")
                errors.append(tuple(math.nan if x is None else float(x) for x in e))
            if not all(0.0 < x < 1.0 for x in levels):
                raise ValueError("coverage levels outside (0, 1)")
            if any(math.isinf(x) for e in errors for x in e):
                raise ValueError("infinite errors")
            trips_seen = int(body["trips_seen"])
        except (KeyError, TypeError, AttributeError, json.JSONDecodeError) as exc:
            raise ValueError(f"malformed ({type(exc).__name__}: {exc})") from exc
        window: deque[tuple[float, ...]] = deque(errors[-window_trips:], maxlen=window_trips)
        state = RouteInterval(window, levels, trips_seen, bias=bias)
        state.recalibrate()
        return state


@dataclass
class IntervalBook:
    """Per-route interval tables learned from the trips the engine scored, kept in a
    store (optional ``load_interval_state(route_id)`` / ``save_interval_state(route_id,
    text)``; a store without them learns in memory only).

    Parameters
    ----------
    store : Any
        The profile store, or None (in memory).
    default_low_pct, default_high_pct : sequence of float
        Tables used until a route has ``min_trips`` trips (and when learning is off) [%].
    window_trips, min_trips : int
        Trips kept per route; trips needed before the learned tables are used [1].
    adapt_rate : float
        Step of the adaptive coverage level per trip (0: fixed at ``coverage``) [1].
    coverage : float
        Nominal coverage [1].
    learned : bool
        False: always the default tables, flagged calibrated (``--interval FILE``).
    bias_rate : float
        Weight of each new trip in the running bias the band is centred on (0: none) [1].
    """

    store: Any
    default_low_pct: tuple[float, ...]
    default_high_pct: tuple[float, ...]
    window_trips: int = 60
    min_trips: int = 10
    adapt_rate: float = 0.1
    coverage: float = 0.9
    learned: bool = True
    bias_rate: float = 0.0
    routes: dict[str, RouteInterval] = field(default_factory=dict)
    #: Messages about refused stored states (the default was used instead).
    problems: list[str] = field(default_factory=list)
    #: per route, the stored text the cached state was read from or written as: a state
    #: the store still holds unchanged is not parsed again
    _texts: dict[str, str] = field(default_factory=dict, repr=False)

    def _route(self, route_id: str) -> RouteInterval:
        state = self.routes.get(route_id)
        if state is not None:
            return state
        n = len(self.default_low_pct)
        load = getattr(self.store, "load_interval_state", None)
        text = load(route_id) if load is not None else None
        if text is not None:
            try:
                state = RouteInterval.from_json(text, n, self.window_trips)
                self._texts[route_id] = text
            except ValueError as exc:
                self.problems.append(
                    f"interval of route {route_id!r} refused, the default band is used until "
                    f"it is learned again from new trips: the stored state is corrupt ({exc})"
                )
        if state is None:
            state = RouteInterval(
                deque(maxlen=self.window_trips), [self.coverage] * n, bias=[0.0] * n
            )
        self.routes[route_id] = state
        return state

    def tables(self, route_id: str) -> tuple[tuple[float, ...], tuple[float, ...], bool]:
        """(low, high, calibrated) for the next trip of ``route_id`` [%]."""
        if not self.learned:
            return self.default_low_pct, self.default_high_pct, True
        state = self._route(route_id)
        if state.tables is None or len(state.window) < self.min_trips:
            return self.default_low_pct, self.default_high_pct, False
        return state.tables[0], state.tables[1], True

    def observe(self, route_id: str, errors_pct: Sequence[float]) -> None:
        """A complete trip of ``route_id`` ended with these errors at the points [%]:
        adapt the levels (against the tables in use), add it to the window, recalibrate,
        and store the route's state."""
        if not self.learned:
            return
        load = getattr(self.store, "load_interval_state", None)
        if load is not None and (
            route_id not in self.routes or load(route_id) != self._texts.get(route_id)
        ):
            # the stored state is the truth: another process on the same store (a group
            # worker) may have learned from trips since this one cached it
            self.routes.pop(route_id, None)
            self._texts.pop(route_id, None)
        state = self._route(route_id)
        # changed from here on: the text matches again only once the change is stored
        self._texts.pop(route_id, None)
        errors = tuple(float(e) for e in errors_pct)
        lo, hi, calibrated = self.tables(route_id)
        rate = self.adapt_rate
        if calibrated and rate > 0.0:
            miss_target = 1.0 - self.coverage
            for k, e in enumerate(errors):
                if math.isfinite(e):
                    miss = 0.0 if lo[k] <= e <= hi[k] else 1.0
                    level = state.levels[k] + rate * (miss - miss_target)
                    state.levels[k] = min(max(level, 0.5), 0.995)
        # the window keeps residuals from the running bias (with bias_rate 0: the errors)
        b = state.bias
        state.window.append(tuple(e - b[k] for k, e in enumerate(errors)))
        beta = self.bias_rate
        if beta > 0.0:
            for k, e in enumerate(errors):
                if math.isfinite(e):
                    b[k] += beta * (e - b[k])
        state.trips_seen += 1
        state.recalibrate()
        save = getattr(self.store, "save_interval_state", None)
        if save is not None:
            text = state.to_json()
            save(route_id, text)
            self._texts[route_id] = text


def load_interval_file(path: Any) -> dict[str, Any]:
    """EngineSettings fields from an ``interval.json`` (``busenergy evaluate --compare``):
    its ``interval_low_pct`` and ``interval_high_pct`` for every trip, and
    ``interval_learned`` False (the file's tables are used, flagged calibrated).

    Raises :class:`~busenergy.errors.InputError` naming the file and what is wrong.
    """
    from pathlib import Path

    from busenergy.errors import InputError

    p = Path(path)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
        out = {
            "interval_low_pct": tuple(float(x) for x in data["interval_low_pct"]),
            "interval_high_pct": tuple(float(x) for x in data["interval_high_pct"]),
            "interval_learned": False,
        }
    except OSError as exc:
        raise InputError(f"cannot read interval file {p}: {exc.strerror or exc}") from exc
    except (ValueError, KeyError, TypeError) as exc:
        raise InputError(
            f"interval file {p} is not an interval.json (JSON with lists interval_low_pct and "
            f"interval_high_pct, as busenergy evaluate --compare writes): {exc}"
        ) from exc
    return out


def interval_book(store: Any, settings: Any) -> IntervalBook:
    """The fleet's :class:`IntervalBook` for ``store`` and ``EngineSettings``."""
    return IntervalBook(
        store,
        tuple(settings.interval_low_pct),
        tuple(settings.interval_high_pct),
        window_trips=settings.interval_window_trips,
        min_trips=settings.interval_min_trips,
        adapt_rate=settings.interval_adapt_rate,
        bias_rate=settings.interval_bias_rate,
        learned=settings.interval_learned,
    )


__all__ = [
    "INTERVAL_STATE_VERSION",
    "INTERVAL_STEP",
    "IntervalBook",
    "RouteInterval",
    "conformal_rank",
    "filter_sd_kwh",
    "interval_book",
    "load_interval_file",
    "projection_interval",
    "record_points",
    "table_share",
    "trip_errors_pct",
    "window_tables",
]
