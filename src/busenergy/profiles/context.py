"""Context of a route's trips: temperature, time of day, day type (issue 12 point 4).

A route's base profile is an average over its training trips. What the trips' context
says on top of it is fitted here, at ``profile build``, from a few numbers per trip
(:class:`~busenergy.profiles.build.TripFacts`, collected during the streaming pass), and
stored in the base profile's provenance (``provenance["context"]``,
:meth:`ContextModel.to_dict`). The engine turns it into factors at each trip start
(:func:`busenergy.engine.context.start_prior`).

The model (our call), every part kept only where the data supports it:

- **Auxiliary power vs ambient temperature**: a V around :data:`V_KNEE_C`, heating below
  and cooling above, ``P = a + b_h max(T0 - T, 0) + b_c max(T - T0, 0)`` [W] (a side
  without training trips on it is left out: flat there). Kept only when its
  leave-one-out error is below a constant's by :data:`MIN_LOO_GAIN`.
- **Drive energy per kg vs ambient temperature** (rolling resistance, tyres): a line, fitted
  only over a span of training temperatures of at least :data:`MIN_DRIVE_SPAN_K` and kept
  only when it beats a constant in leave-one-out.
- **Running time** and **drive energy per kg** (load) per time-of-day band
  (:data:`BAND_EDGES_H`) and day type (weekday, Saturday, Sunday): the log ratio of each
  trip to the route's mean, averaged per cell and shrunk to the route's general value
  (0) with strength ``k``: ``cell = sum / (n + k)``. ``k`` is chosen from
  :data:`SHRINK_GRID` by leave-one-out (``inf``: no cell correction).

Every factor is a ratio to the model's own mean over the training trips, so a context
equal to the average one gives factor 1 exactly: the model corrects for the context, not
for a level the base profile already has (the previous attempt's same-season pre-trip
error rose 6.84 -> 8.01 % that way). Temperatures are clipped to the training range
widened by :data:`EXTRAPOLATE_K`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

#: Knee of the auxiliary-power V: below it the heating works, above it the cooling [degC].
V_KNEE_C = 16.0
#: Smallest span of training temperatures a drive-energy slope is fitted over [K].
MIN_DRIVE_SPAN_K = 12.0
#: Fewest trips with the features for any fit [1].
MIN_TRIPS = 6
#: A temperature model is kept when its leave-one-out RMS error is below the constant's
#: times (1 - this) [1].
MIN_LOO_GAIN = 0.05
#: Temperatures are clipped to the training range widened by this on both sides [K].
EXTRAPOLATE_K = 10.0
#: Time-of-day band edges, local hours: [0, 7), [7, 9), [9, 15), [15, 19), [19, 24) [h].
BAND_EDGES_H = (7.0, 9.0, 15.0, 19.0)
#: Day types: Monday-Friday, Saturday, Sunday.
DAY_TYPES = ("weekday", "saturday", "sunday")
#: Shrinkage strengths tried (pseudo-trips of the general value) [1].
SHRINK_GRID = (0.0, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0, math.inf)
#: Cell factors are bounded to this range [1].
FACTOR_RANGE = (0.7, 1.4)


def cell_of(start_time_s: float, utc_offset_h: float = 0.0) -> str:
    """The context cell ``<day type>/<band>`` of a departure time (epoch [s]).

    ``utc_offset_h`` shifts epoch time to local time [h]. NaN gives ``""``.
    """
    if not math.isfinite(start_time_s):
        return ""
    local = start_time_s + utc_offset_h * 3600.0
    days = math.floor(local / 86400.0)
    hour = (local - days * 86400.0) / 3600.0
    weekday = (days + 3) % 7  # 1970-01-01 was a Thursday (3 with Monday = 0)
    day = DAY_TYPES[0] if weekday < 5 else DAY_TYPES[weekday - 4]
    band = int(np.searchsorted(np.asarray(BAND_EDGES_H), hour, side="right"))
    return f"{day}/{band}"


@dataclass(frozen=True)
class TemperatureFit:
    """A fitted model of a per-trip quantity vs ambient temperature.

    Attributes
    ----------
    kind : str
        ``v`` (auxiliary power: intercept, heating and cooling slopes) or ``line``.
    coef : tuple of float
        ``v``: (a, b_heat, b_cool) with P = a + b_heat max(T0 - T, 0) + b_cool max(T -
        T0, 0); ``line``: (a, b) with y = a + b T [unit of the quantity, per K].
    mean : float
        The quantity's mean over the training trips (factor 1) [any].
    t_min_c, t_max_c : float
        Training temperature range [degC].
    loo_rms, const_loo_rms : float
        Leave-one-out RMS error of the fit and of a constant [any].
    """

    kind: str
    coef: tuple[float, ...]
    mean: float
    t_min_c: float
    t_max_c: float
    loo_rms: float
    const_loo_rms: float

    def __post_init__(self) -> None:
        if self.kind not in ("v", "line"):
            raise ValueError(f"temperature fit kind must be 'v' or 'line', got {self.kind!r}")
        want = 3 if self.kind == "v" else 2
        if len(self.coef) != want or not all(math.isfinite(c) for c in self.coef):
            raise ValueError(f"a {self.kind!r} fit has {want} finite coefficients")
        if not (math.isfinite(self.mean) and self.mean > 0.0):
            raise ValueError(f"temperature fit mean must be finite and > 0, got {self.mean}")

    def value(self, ambient_c: float) -> float:
        """The fitted quantity at ``ambient_c`` (clipped to the widened training range)."""
        t = min(max(ambient_c, self.t_min_c - EXTRAPOLATE_K), self.t_max_c + EXTRAPOLATE_K)
        x = _design(np.array([t]), self.kind)[0]
        return float(np.dot(x, np.asarray(self.coef)))

    def factor(self, ambient_c: float) -> float:
        """Ratio of the fitted value at ``ambient_c`` to the training mean; 1 for NaN [1]."""
        if not math.isfinite(ambient_c):
            return 1.0
        f = self.value(ambient_c) / self.mean
        return min(max(f, 0.2), 5.0)

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form."""
        return {
            "kind": self.kind,
            "coef": list(self.coef),
            "mean": self.mean,
            "t_min_c": self.t_min_c,
            "t_max_c": self.t_max_c,
            "loo_rms": self.loo_rms,
            "const_loo_rms": self.const_loo_rms,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TemperatureFit:
        """Inverse of :meth:`to_dict`."""
        return cls(
            str(data["kind"]),
            tuple(float(c) for c in data["coef"]),
            float(data["mean"]),
            float(data["t_min_c"]),
            float(data["t_max_c"]),
            float(data["loo_rms"]),
            float(data["const_loo_rms"]),
        )


@dataclass(frozen=True)
class CellFactors:
    """Factors per context cell, shrunk to the route's general value.

    Attributes
    ----------
    factors : dict
        Cell (:func:`cell_of`) -> factor; a cell not in it has factor 1 [1].
    shrink : float
        The leave-one-out chosen strength k (``inf``: no correction) [1].
    loo_rms, const_loo_rms : float
        Leave-one-out RMS error of the log ratios with k and without cells [1].
    """

    factors: dict[str, float] = field(default_factory=dict)
    shrink: float = math.inf
    loo_rms: float = math.nan
    const_loo_rms: float = math.nan

    def factor(self, cell: str) -> float:
        """The factor of ``cell`` (1 when unknown) [1]."""
        return self.factors.get(cell, 1.0)

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form (``inf`` as None)."""
        return {
            "factors": dict(self.factors),
            "shrink": None if math.isinf(self.shrink) else self.shrink,
            "loo_rms": self.loo_rms,
            "const_loo_rms": self.const_loo_rms,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> CellFactors:
        """Inverse of :meth:`to_dict`."""
        k = data.get("shrink")
        return cls(
            {str(c): float(f) for c, f in dict(data.get("factors", {})).items()},
            math.inf if k is None else float(k),
            float(data.get("loo_rms", math.nan)),
            float(data.get("const_loo_rms", math.nan)),
        )


@dataclass(frozen=True)
class ContextModel:
    """A route's context corrections (see the module docstring).

    Attributes
    ----------
    route_id : str
        The route.
    trips : int
        Training trips the fit saw with the features [1].
    utc_offset_h : float
        Offset of local time the cells are in [h].
    aux : TemperatureFit or None
        Auxiliary power vs temperature [W]; None: not supported by the data.
    drive : TemperatureFit or None
        Drive energy per kg vs temperature [kWh/kg]; None: not supported.
    pace : CellFactors
        Running time per cell [1].
    load : CellFactors
        Drive energy per kg per cell [1].
    base_duration_s, base_aux_power_w, base_drive_kwh_kg : float
        The base profile's reference duration, mean aux power and drive energy per kg
        (NaN: unknown): an updated profile that has moved away from them has learned part
        of the context already, and the factors are scaled back by its ratio to them
        [s], [W], [kWh/kg].
    """

    route_id: str
    trips: int
    utc_offset_h: float = 0.0
    aux: TemperatureFit | None = None
    drive: TemperatureFit | None = None
    pace: CellFactors = field(default_factory=CellFactors)
    load: CellFactors = field(default_factory=CellFactors)
    base_duration_s: float = math.nan
    base_aux_power_w: float = math.nan
    base_drive_kwh_kg: float = math.nan

    @property
    def empty(self) -> bool:
        """No correction at all (every factor 1)."""
        return (
            self.aux is None
            and self.drive is None
            and not self.pace.factors
            and not self.load.factors
        )

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form (JSON)."""
        return {
            "route_id": self.route_id,
            "trips": self.trips,
            "utc_offset_h": self.utc_offset_h,
            "aux": None if self.aux is None else self.aux.to_dict(),
            "drive": None if self.drive is None else self.drive.to_dict(),
            "pace": self.pace.to_dict(),
            "load": self.load.to_dict(),
            "base_duration_s": self.base_duration_s,
            "base_aux_power_w": self.base_aux_power_w,
            "base_drive_kwh_kg": self.base_drive_kwh_kg,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ContextModel:
        """Inverse of :meth:`to_dict`; KeyError/TypeError/ValueError when malformed."""
        aux = data.get("aux")
        drive = data.get("drive")
        return cls(
            str(data["route_id"]),
            int(data["trips"]),
            float(data.get("utc_offset_h", 0.0)),
            None if aux is None else TemperatureFit.from_dict(aux),
            None if drive is None else TemperatureFit.from_dict(drive),
            CellFactors.from_dict(data.get("pace", {})),
            CellFactors.from_dict(data.get("load", {})),
            float(data.get("base_duration_s", math.nan)),
            float(data.get("base_aux_power_w", math.nan)),
            float(data.get("base_drive_kwh_kg", math.nan)),
        )


# --------------------------------------------------------------------------- fitting
def _design(t: FloatArray, kind: str) -> FloatArray:
    one = np.ones_like(t)
    if kind == "v":
        return np.column_stack((one, np.maximum(V_KNEE_C - t, 0.0), np.maximum(t - V_KNEE_C, 0.0)))
    return np.column_stack((one, t))


def _loo_rms_linear(x: FloatArray, y: FloatArray) -> tuple[FloatArray, float]:
    """Least-squares coefficients and the leave-one-out RMS error (hat-matrix form)."""
    fit = np.linalg.lstsq(x, y, rcond=None)
    coef: FloatArray = np.asarray(fit[0], dtype=np.float64)
    resid = y - x @ coef
    h = np.einsum("ij,ji->i", x, np.linalg.pinv(x))
    ok = h < 1.0 - 1e-9
    if not np.all(ok):
        return coef, math.inf
    loo = resid / (1.0 - h)
    return coef, float(np.sqrt(np.mean(loo * loo)))


def fit_temperature(
    ambient_c: FloatArray, y: FloatArray, kind: str, min_span_k: float = 0.0
) -> TemperatureFit | None:
    """A temperature model of ``y`` if it beats a constant in leave-one-out, else None.

    Parameters
    ----------
    ambient_c : ndarray
        Per trip, ambient temperature at departure, shape (n_trips,) [degC].
    y : ndarray
        Per trip, the quantity, shape (n_trips,) [any].
    kind : str
        ``v`` or ``line``.
    min_span_k : float
        Smallest span of temperatures to fit over (else None) [K].
    """
    ok = np.isfinite(ambient_c) & np.isfinite(y)
    t, v = ambient_c[ok], y[ok]
    if len(t) < MIN_TRIPS or not float(np.mean(v)) > 0.0:
        return None
    span = float(t.max() - t.min())
    if span < max(min_span_k, 1e-6):
        return None
    x = _design(t, kind)
    used = [0] + [j for j in range(1, x.shape[1]) if np.ptp(x[:, j]) > 1e-9]
    if len(used) < 2:
        return None
    coef_u, loo = _loo_rms_linear(x[:, used], v)
    _, const = _loo_rms_linear(x[:, :1], v)
    if not loo < const * (1.0 - MIN_LOO_GAIN):
        return None
    coef = np.zeros(x.shape[1])
    coef[used] = coef_u
    return TemperatureFit(
        kind,
        tuple(float(c) for c in coef),
        float(np.mean(v)),
        float(t.min()),
        float(t.max()),
        loo,
        const,
    )


def fit_cells(cells: Sequence[str], values: FloatArray) -> CellFactors:
    """Per-cell factors of positive ``values`` shrunk to their mean, k by leave-one-out.

    The log ratio r_i = log(v_i / mean) of trip i is predicted, without trip i, as its
    cell's sum of r over (its count + k) (the general value being 0), for every k of
    :data:`SHRINK_GRID`; the k with the smallest RMS error wins (ties: the larger k).
    """
    ok = np.isfinite(values) & (values > 0.0) & np.array([bool(c) for c in cells], dtype=bool)
    v = values[ok]
    cs = [c for c, k in zip(cells, ok.tolist(), strict=True) if k]
    if len(v) < MIN_TRIPS:
        return CellFactors()
    r = np.log(v / np.mean(v))
    names = sorted(set(cs))
    idx = np.array([names.index(c) for c in cs])
    sums = np.bincount(idx, weights=r, minlength=len(names))
    counts = np.bincount(idx, minlength=len(names)).astype(np.float64)
    n = len(r)
    # leave-one-out: the general value without trip i, and its cell without it
    gen = (r.sum() - r) / (n - 1)
    best_k, best = math.inf, math.inf
    results = {}
    for k in SHRINK_GRID:
        rest_n = counts[idx] - 1.0
        if math.isinf(k):
            pred = gen
        else:
            rest = sums[idx] - r
            # shrink the cell's mean deviation from the general value towards it
            with np.errstate(invalid="ignore", divide="ignore"):
                dev = np.where(rest_n + k > 0.0, (rest - rest_n * gen) / (rest_n + k), 0.0)
            pred = gen + dev
        rms = float(np.sqrt(np.mean((r - pred) ** 2)))
        results[k] = rms
    const = results[math.inf]
    for k in sorted(SHRINK_GRID, reverse=True):
        if results[k] < best * (1.0 - 1e-9):
            best, best_k = results[k], k
    if math.isinf(best_k):
        return CellFactors({}, math.inf, const, const)
    mean_r = r.mean()
    lo, hi = FACTOR_RANGE
    factors = {
        name: float(np.clip(np.exp((sums[j] - counts[j] * mean_r) / (counts[j] + best_k)), lo, hi))
        for j, name in enumerate(names)
    }
    return CellFactors(factors, best_k, best, const)


def fit_context(
    route_id: str,
    start_time_s: FloatArray,
    ambient_c: FloatArray,
    aux_power_w: FloatArray,
    drive_kwh_kg: FloatArray,
    duration_s: FloatArray,
    utc_offset_h: float = 0.0,
    base: tuple[float, float, float] = (math.nan, math.nan, math.nan),
) -> ContextModel:
    """A route's :class:`ContextModel` from its training trips' features.

    Parameters
    ----------
    route_id : str
        The route.
    start_time_s, ambient_c, aux_power_w, drive_kwh_kg, duration_s : ndarray
        Per training trip (shape (n_trips,), NaN where unknown): departure time (epoch)
        [s], ambient temperature at departure [degC], mean auxiliary power [W], drive
        energy per kg [kWh/kg], running time [s].
    utc_offset_h : float
        Local time offset for the cells [h].
    base : tuple of float
        The base profile's (duration [s], mean aux power [W], drive energy per kg
        [kWh/kg]).
    """
    arrays = [np.asarray(a, dtype=np.float64) for a in (
        start_time_s, ambient_c, aux_power_w, drive_kwh_kg, duration_s
    )]  # fmt: skip
    t0, temp, aux, drive, dur = arrays
    if len({a.shape for a in arrays}) != 1 or t0.ndim != 1:
        raise ValueError("the context features must be 1-D arrays of one length (one per trip)")
    aux_fit = fit_temperature(temp, aux, "v")
    drive_fit = fit_temperature(temp, drive, "line", MIN_DRIVE_SPAN_K)
    cells = [cell_of(float(s), utc_offset_h) for s in t0]
    load_y = drive.copy()
    if drive_fit is not None:  # the load per cell on top of the temperature's part
        with np.errstate(invalid="ignore"):
            load_y = drive / np.array([drive_fit.factor(float(x)) for x in temp])
    n_feat = int(np.sum(np.isfinite(t0) & np.isfinite(dur)))
    return ContextModel(
        route_id,
        n_feat,
        float(utc_offset_h),
        aux_fit,
        drive_fit,
        fit_cells(cells, dur),
        fit_cells(cells, load_y),
        float(base[0]),
        float(base[1]),
        float(base[2]),
    )
