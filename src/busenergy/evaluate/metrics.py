"""Error metrics of one trip's predictions (SYSTEM.md 5, 7), as pure functions.

Every function takes plain arrays of one trip's prediction rows, sorted by time, plus the
trip's final measured energy, and returns percentages of that energy. The frame-level
helpers (:func:`trip_metrics`, :func:`evaluate_trips`, :func:`summarise`) only pick the
columns of the Predictions and Trips CSVs (CONTRACT.md) and call them.

Metrics, all absolute values, in percent and (our call, issue 8) in kWh:

- offline error: |E_offline - E_measured| / E_measured of the normative estimate, fixed
  for the whole trip (SYSTEM.md 5; the source: 18.5 % mean, up to 40 %).
- accumulated tracking error: |sum_k E_est(k) - sum_k E_meas(k)| / sum_k E_meas(k) over
  the samples of the trip, with E(k) the energy *so far* (SYSTEM.md 7, the source's
  eq. 6.4: 1.2 % mean, < 4 % worst).
- forecast error at f: |E_projected(k_f) - E_final| / E_final, with k_f the first sample
  whose progress is >= f; the error of the end-of-trip prediction made part-way
  (SYSTEM.md 7 (our call)).
- error progression: either error against distance fraction, averaged in bins.

Eq. 6.4 (and the instantaneous error so far) divide by energy *so far*, which says little
where that passes near zero (a downhill direction regenerating most of the way: a few
kWh net for the whole trip). So every error is also given in kWh, and the tracking error
also relative to the trip's total energy:

- ``*_kwh``: the absolute error in kWh (offline, forecasts at f, final forecast);
- tracking deviation: mean and worst over the trip's samples of |E_est(k) - E_meas(k)|
  in kWh, and the same relative to the trip's final measured energy (``*_total_pct``).
  The offline and forecast errors already are relative to the trip's total energy.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd

#: Distance fractions at which the end-of-trip forecast is scored [1].
FORECAST_FRACTIONS: tuple[float, ...] = (0.1, 0.25, 0.5, 0.75, 0.9)

#: Reliability a sample needs to count as reliable (SYSTEM.md 10, PER-4) [%].
RELIABILITY_REQUIRED_PCT = 80.0

#: Number of distance-fraction bins of the error progression [1].
PROGRESSION_BINS = 20

#: Trip statuses of the Trips CSV; only complete trips enter a summary.
STATUS_COMPLETE = "complete"
STATUS_ABANDONED = "abandoned"

#: The source's published figures (SYSTEM.md 5, 7), shown beside ours in the report [%].
SOURCE_FIGURES: dict[str, str] = {
    "offline error": "18.5 % mean, up to 40 %",
    "accumulated tracking error (eq. 6.4)": "1.2 % mean, < 4 % worst",
    "reliability": "> 80 % required (PER-4)",
}

FloatArray = npt.NDArray[np.float64]


def _as_float(values: npt.ArrayLike) -> FloatArray:
    return np.asarray(values, dtype=np.float64).reshape(-1)


def relative_error_pct(estimate_kwh: float, reference_kwh: float) -> float:
    """Absolute relative error |estimate - reference| / |reference| * 100 [%].

    NaN when either value is not finite or the reference is zero.
    """
    if not (math.isfinite(estimate_kwh) and math.isfinite(reference_kwh)) or reference_kwh == 0:
        return math.nan
    return abs(estimate_kwh - reference_kwh) / abs(reference_kwh) * 100.0


def absolute_error_kwh(estimate_kwh: float, reference_kwh: float) -> float:
    """Absolute error |estimate - reference| (NaN when either is not finite) [kWh]."""
    if not (math.isfinite(estimate_kwh) and math.isfinite(reference_kwh)):
        return math.nan
    return abs(estimate_kwh - reference_kwh)


def signed_error_pct(estimate_kwh: float, reference_kwh: float) -> float:
    """Signed relative error (estimate - reference) / |reference| * 100 [%].

    Positive when the estimate is too high; NaN as in :func:`relative_error_pct`.
    """
    if not (math.isfinite(estimate_kwh) and math.isfinite(reference_kwh)) or reference_kwh == 0:
        return math.nan
    return (estimate_kwh - reference_kwh) / abs(reference_kwh) * 100.0


def offline_error_pct(normative_kwh: float, measured_kwh: float) -> float:
    """Error of the offline (normative) estimate against the trip's measured energy [%].

    Parameters
    ----------
    normative_kwh : float
        Offline estimate for the whole trip [kWh].
    measured_kwh : float
        Battery energy measured over the whole trip [kWh].
    """
    return relative_error_pct(normative_kwh, measured_kwh)


def accumulated_tracking_error_pct(
    estimated_kwh: npt.ArrayLike, measured_kwh: npt.ArrayLike
) -> float:
    """Accumulated absolute tracking error of SYSTEM.md 7 (the source's eq. 6.4) [%].

    |sum_k est(k) - sum_k meas(k)| / sum_k meas(k) * 100, summed over the trip's samples.

    Parameters
    ----------
    estimated_kwh : array_like
        The model's estimate of energy since trip start, shape (n_samples,), indexed by
        sample in time order [kWh].
    measured_kwh : array_like
        Measured battery energy since trip start, shape (n_samples,) [kWh].

    Returns
    -------
    float
        The error, NaN without samples, with non-finite samples only, or a zero sum [%].
    """
    est = _as_float(estimated_kwh)
    meas = _as_float(measured_kwh)
    if est.shape != meas.shape:
        raise ValueError(
            f"estimated_kwh has {est.shape[0]} samples and measured_kwh {meas.shape[0]}; "
            "pass the same trip's rows for both"
        )
    ok = np.isfinite(est) & np.isfinite(meas)
    if not np.any(ok):
        return math.nan
    return relative_error_pct(float(np.sum(est[ok])), float(np.sum(meas[ok])))


def tracking_deviation_kwh(
    estimated_kwh: npt.ArrayLike, measured_kwh: npt.ArrayLike
) -> tuple[float, float]:
    """Mean and worst absolute deviation of the energy-so-far estimate [kWh].

    mean_k |est(k) - meas(k)| and max_k |est(k) - meas(k)| over the trip's samples with
    both values finite: the tracking error in kWh, meaningful where energy so far is
    near zero (eq. 6.4 divides by it).

    Parameters
    ----------
    estimated_kwh : array_like
        The model's estimate of energy since trip start, shape (n_samples,) [kWh].
    measured_kwh : array_like
        Measured battery energy since trip start, shape (n_samples,) [kWh].

    Returns
    -------
    (float, float)
        Mean and maximum; NaN without finite samples [kWh].
    """
    est = _as_float(estimated_kwh)
    meas = _as_float(measured_kwh)
    if est.shape != meas.shape:
        raise ValueError(
            f"estimated_kwh has {est.shape[0]} samples and measured_kwh {meas.shape[0]}; "
            "pass the same trip's rows for both"
        )
    dev = np.abs(est - meas)
    dev = dev[np.isfinite(dev)]
    if not dev.size:
        return math.nan, math.nan
    return float(np.mean(dev)), float(np.max(dev))


def share_of_total_pct(error_kwh: float, total_kwh: float) -> float:
    """An error in kWh relative to the trip's total energy, error / |total| * 100 [%].

    NaN when either is not finite or the total is zero.
    """
    if not (math.isfinite(error_kwh) and math.isfinite(total_kwh)) or total_kwh == 0:
        return math.nan
    return abs(error_kwh) / abs(total_kwh) * 100.0


def _forecast_indices(
    progress: npt.ArrayLike, projected_kwh: npt.ArrayLike, at: Sequence[float]
) -> tuple[FloatArray, dict[float, int]]:
    """The projections and, per fraction, the index of the first usable sample past it."""
    prog = _as_float(progress)
    proj = _as_float(projected_kwh)
    if prog.shape != proj.shape:
        raise ValueError(
            f"progress has {prog.shape[0]} samples and projected_kwh {proj.shape[0]}; "
            "pass the same trip's rows for both"
        )
    usable = np.isfinite(proj) & np.isfinite(prog)
    out: dict[float, int] = {}
    for f in at:
        hits = np.flatnonzero(usable & (prog >= f))
        out[float(f)] = int(hits[0]) if hits.size else -1
    return proj, out


def forecast_errors_kwh(
    progress: npt.ArrayLike,
    projected_kwh: npt.ArrayLike,
    final_kwh: float,
    at: Sequence[float] = FORECAST_FRACTIONS,
) -> dict[float, float]:
    """:func:`forecast_errors_pct` in kWh: |E_projected(k_f) - E_final| [kWh].

    Parameters
    ----------
    progress : array_like
        Distance / reference route length, shape (n_samples,), in time order [1].
    projected_kwh : array_like
        Online estimate of the whole trip's energy, shape (n_samples,) [kWh].
    final_kwh : float
        The trip's final measured energy [kWh].
    at : sequence of float
        Distance fractions [1].

    Returns
    -------
    dict
        Fraction -> absolute error [kWh]; NaN where the trip never reached the fraction.
    """
    proj, idx = _forecast_indices(progress, projected_kwh, at)
    return {
        f: absolute_error_kwh(float(proj[i]), final_kwh) if i >= 0 else math.nan
        for f, i in idx.items()
    }


def forecast_errors_pct(
    progress: npt.ArrayLike,
    projected_kwh: npt.ArrayLike,
    final_kwh: float,
    at: Sequence[float] = FORECAST_FRACTIONS,
) -> dict[float, float]:
    """Error of the end-of-trip forecast made part-way through the trip [%].

    For each fraction f the forecast is the projection of the first sample (in the given
    order, which must be time order) whose progress is >= f and whose projection is finite.

    Parameters
    ----------
    progress : array_like
        Distance / reference route length, shape (n_samples,), in time order [1].
    projected_kwh : array_like
        Online estimate of the whole trip's energy, shape (n_samples,) [kWh].
    final_kwh : float
        The trip's final measured energy [kWh].
    at : sequence of float
        Distance fractions [1].

    Returns
    -------
    dict
        Fraction -> absolute error [%]; NaN where the trip never reached the fraction.
    """
    proj, idx = _forecast_indices(progress, projected_kwh, at)
    return {
        f: relative_error_pct(float(proj[i]), final_kwh) if i >= 0 else math.nan
        for f, i in idx.items()
    }


def error_progression(
    progress: npt.ArrayLike,
    estimate_kwh: npt.ArrayLike,
    reference_kwh: float | npt.ArrayLike,
    bins: int = PROGRESSION_BINS,
) -> FloatArray:
    """Mean absolute error against distance fraction, in equal bins of progress [%].

    With ``estimate_kwh`` the projected trip energy and ``reference_kwh`` the final measured
    energy (a scalar) this is the forecast error over distance; with the estimated and
    measured energy so far (two arrays) it is the instantaneous tracking error.

    Parameters
    ----------
    progress : array_like
        Distance fraction of each sample, shape (n_samples,) [1].
    estimate_kwh : array_like
        Estimate per sample, shape (n_samples,) [kWh].
    reference_kwh : float or array_like
        The reference: a scalar or shape (n_samples,) [kWh].
    bins : int
        Bin i covers progress [i/bins, (i+1)/bins); samples at progress >= 1 fall in the
        last bin, samples below 0 are ignored.

    Returns
    -------
    ndarray
        Shape (bins,), indexed by bin; NaN for bins without a sample [%].
    """
    if bins < 1:
        raise ValueError(f"bins must be >= 1, got {bins}")
    prog = _as_float(progress)
    est = _as_float(estimate_kwh)
    ref = _as_float(reference_kwh)
    if np.ndim(reference_kwh) == 0:
        ref = np.full(est.shape, ref[0])
    if prog.shape != est.shape or ref.shape != est.shape:
        raise ValueError("progress, estimate_kwh and reference_kwh must have one length")
    with np.errstate(divide="ignore", invalid="ignore"):
        err = np.abs(est - ref) / np.abs(ref) * 100.0
    ok = np.isfinite(err) & np.isfinite(prog) & (prog >= 0) & (ref != 0)
    idx = np.minimum((prog[ok] * bins).astype(np.int64), bins - 1)
    sums = np.bincount(idx, weights=err[ok], minlength=bins)
    counts = np.bincount(idx, minlength=bins)
    out = np.full(bins, np.nan)
    has = counts > 0
    out[has] = sums[has] / counts[has]
    return out


def mean_reliability_pct(reliability_pct: npt.ArrayLike) -> float:
    """Mean reliability over the trip's samples (NaN without finite samples) [%]."""
    rel = _as_float(reliability_pct)
    rel = rel[np.isfinite(rel)]
    return float(np.mean(rel)) if rel.size else math.nan


def reliable_fraction(
    reliability_pct: npt.ArrayLike, required_pct: float = RELIABILITY_REQUIRED_PCT
) -> float:
    """Fraction of the trip's samples whose reliability is > ``required_pct`` [1]."""
    rel = _as_float(reliability_pct)
    rel = rel[np.isfinite(rel)]
    return float(np.mean(rel > required_pct)) if rel.size else math.nan


def _forecast_key(fraction: float, unit: str = "pct") -> str:
    return f"forecast_error_{round(fraction * 100):d}_{unit}"


@dataclass(frozen=True)
class TripMetrics:
    """The metrics of one trip in one scenario.

    Attributes
    ----------
    scenario : str
        Scenario label (``1``, ``2``, ``3``) or empty outside a scenario run.
    form : str
        Projection form scored (``remainder``, ``source``, or the column name).
    vehicle_id, route_id, trip : str
        Bus, route, trip identifier.
    status : str
        ``complete`` or ``abandoned``.
    profile : str
        Reference profile the trip used (``base``, ``updated``, ``prior``).
    included : bool
        Whether the trip enters the summary (complete and in the scenario).
    excluded_reason : str
        Why not, when not included (``abandoned``, ``base profile``, ...).
    start_time : float
        Trip start [s].
    distance_m : float
        Distance travelled in the trip [m].
    measured_kwh, normative_kwh, final_projected_kwh : float
        From the Trips CSV [kWh].
    n_samples : int
        Prediction rows of the trip.
    offline_error_pct : float
        |normative - measured| / measured [%].
    offline_signed_error_pct : float
        (normative - measured) / measured; > 0 when the offline estimate is too high [%].
    tracking_error_pct : float
        Accumulated tracking error, eq. 6.4 [%].
    final_forecast_error_pct : float
        Error of the last projection of the trip [%].
    forecast_error_pct : dict[float, float]
        Distance fraction [1] -> error of the projection made there [%].
    mean_reliability_pct : float
        Mean reliability over the samples [%].
    reliable_fraction : float
        Fraction of samples with reliability > 80 % [1].
    forecast_progression_pct : tuple[float, ...]
        Forecast error per progress bin, shape (bins,) [%].
    tracking_progression_pct : tuple[float, ...]
        Instantaneous tracking error per progress bin, shape (bins,) [%].
    true_kwh : float
        Simulator ground-truth battery energy of the trip, NaN when unknown [kWh].
    measurement_error_pct : float
        |measured - true| / true, NaN when unknown [%].
    offline_error_kwh : float
        |normative - measured| [kWh].
    tracking_error_kwh, tracking_error_max_kwh : float
        Mean and worst |estimated - measured| energy so far over the samples [kWh].
    tracking_error_total_pct, tracking_error_max_total_pct : float
        The same relative to the trip's measured energy [%].
    final_forecast_error_kwh : float
        |last projection - measured| [kWh].
    forecast_error_kwh : dict[float, float]
        Distance fraction [1] -> |projection made there - measured| [kWh].
    """

    scenario: str
    form: str
    vehicle_id: str
    route_id: str
    trip: str
    status: str
    profile: str
    included: bool
    excluded_reason: str
    start_time: float
    distance_m: float
    measured_kwh: float
    normative_kwh: float
    final_projected_kwh: float
    n_samples: int
    offline_error_pct: float
    offline_signed_error_pct: float
    tracking_error_pct: float
    final_forecast_error_pct: float
    forecast_error_pct: dict[float, float] = field(default_factory=dict)
    mean_reliability_pct: float = math.nan
    reliable_fraction: float = math.nan
    forecast_progression_pct: tuple[float, ...] = ()
    tracking_progression_pct: tuple[float, ...] = ()
    true_kwh: float = math.nan
    measurement_error_pct: float = math.nan
    offline_error_kwh: float = math.nan
    tracking_error_kwh: float = math.nan
    tracking_error_max_kwh: float = math.nan
    tracking_error_total_pct: float = math.nan
    tracking_error_max_total_pct: float = math.nan
    final_forecast_error_kwh: float = math.nan
    forecast_error_kwh: dict[float, float] = field(default_factory=dict)

    def to_row(self) -> dict[str, Any]:
        """One flat row for ``per_trip.csv``: scalars only, forecasts as columns.

        The columns of the fields added for issue 8 (errors in kWh, the tracking error
        relative to the trip's energy) come after the earlier ones, in field order, with
        the forecasts in kWh (``forecast_error_<pct>_kwh``) last.
        """
        row = asdict(self)
        row.pop("forecast_progression_pct")
        row.pop("tracking_progression_pct")
        forecasts = row.pop("forecast_error_pct")
        forecasts_kwh = row.pop("forecast_error_kwh")
        added = {name: row.pop(name) for name in _ADDED_FIELDS}
        for f, err in forecasts.items():
            row[_forecast_key(f)] = err
        row.update(added)
        for f, err in forecasts_kwh.items():
            row[_forecast_key(f, "kwh")] = err
        return row

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form, every field."""
        return asdict(self)


#: Scalar fields added for issue 8; ``per_trip.csv`` keeps its earlier columns first.
_ADDED_FIELDS: tuple[str, ...] = (
    "offline_error_kwh",
    "tracking_error_kwh",
    "tracking_error_max_kwh",
    "tracking_error_total_pct",
    "tracking_error_max_total_pct",
    "final_forecast_error_kwh",
)


def _text(value: Any) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return ""
    return str(value)


def _float(value: Any) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError):
        return math.nan
    return out


def trip_metrics(
    pred_rows: pd.DataFrame,
    trip_row: Mapping[str, Any] | pd.Series,
    forecast_column: str = "projected_kwh",
    *,
    scenario: str = "",
    form: str | None = None,
    included: bool | None = None,
    excluded_reason: str = "",
    at: Sequence[float] = FORECAST_FRACTIONS,
    bins: int = PROGRESSION_BINS,
) -> TripMetrics:
    """All metrics of one trip.

    Parameters
    ----------
    pred_rows : DataFrame
        The trip's rows of the predictions frame (Predictions CSV columns); sorted by
        ``time`` here, so any order is accepted. May be empty.
    trip_row : mapping or Series
        The trip's row of the trips frame (Trips CSV columns).
    forecast_column : str
        Column holding the end-of-trip projection to score [kWh].
    scenario, form : str
        Labels carried into the result (``form`` defaults to ``forecast_column``).
    included : bool, optional
        Whether the trip enters the summary; default: when its status is complete.
    excluded_reason : str
        Reason recorded when not included (default ``status`` for incomplete trips).
    at, bins :
        See :func:`forecast_errors_pct` and :func:`error_progression`.
    """
    status = _text(trip_row.get("status", ""))
    complete = status == STATUS_COMPLETE
    if included is None:
        included = complete
    if not included and not excluded_reason:
        excluded_reason = status or "excluded"
    final_kwh = _float(trip_row.get("measured_kwh"))
    normative = _float(trip_row.get("normative_kwh"))
    rows = pred_rows.sort_values("time", kind="stable") if len(pred_rows) else pred_rows
    n = len(rows)
    if forecast_column not in rows.columns and n:
        raise KeyError(
            f"predictions have no column {forecast_column!r}; columns: "
            + ", ".join(map(str, rows.columns))
        )

    def col(name: str) -> FloatArray:
        if n == 0 or name not in rows.columns:
            return np.full(n, np.nan)
        return np.asarray(rows[name].to_numpy(dtype=np.float64, na_value=np.nan))

    progress = col("progress")
    projected = col(forecast_column)
    estimated = col("estimated_kwh")
    measured = col("measured_kwh")
    reliability = col("reliability")
    finite_proj = projected[np.isfinite(projected)]
    last_projection = (
        float(finite_proj[-1]) if finite_proj.size else _float(trip_row.get("final_projected_kwh"))
    )
    dev_mean_kwh, dev_max_kwh = tracking_deviation_kwh(estimated, measured)
    return TripMetrics(
        scenario=scenario,
        form=forecast_column if form is None else form,
        vehicle_id=_text(trip_row.get("vehicle_id", "")),
        route_id=_text(trip_row.get("route_id", "")),
        trip=_text(trip_row.get("trip", "")),
        status=status,
        profile=_text(trip_row.get("profile", "")),
        included=bool(included),
        excluded_reason="" if included else excluded_reason,
        start_time=_float(trip_row.get("start_time")),
        distance_m=_float(trip_row.get("distance_m")),
        measured_kwh=final_kwh,
        normative_kwh=normative,
        final_projected_kwh=_float(trip_row.get("final_projected_kwh")),
        n_samples=n,
        offline_error_pct=offline_error_pct(normative, final_kwh),
        offline_signed_error_pct=signed_error_pct(normative, final_kwh),
        tracking_error_pct=accumulated_tracking_error_pct(estimated, measured),
        final_forecast_error_pct=relative_error_pct(last_projection, final_kwh),
        forecast_error_pct=forecast_errors_pct(progress, projected, final_kwh, at=at),
        mean_reliability_pct=mean_reliability_pct(reliability),
        reliable_fraction=reliable_fraction(reliability),
        forecast_progression_pct=tuple(
            error_progression(progress, projected, final_kwh, bins=bins).tolist()
        ),
        tracking_progression_pct=tuple(
            error_progression(progress, estimated, measured, bins=bins).tolist()
        ),
        offline_error_kwh=absolute_error_kwh(normative, final_kwh),
        tracking_error_kwh=dev_mean_kwh,
        tracking_error_max_kwh=dev_max_kwh,
        tracking_error_total_pct=share_of_total_pct(dev_mean_kwh, final_kwh),
        tracking_error_max_total_pct=share_of_total_pct(dev_max_kwh, final_kwh),
        final_forecast_error_kwh=absolute_error_kwh(last_projection, final_kwh),
        forecast_error_kwh=forecast_errors_kwh(progress, projected, final_kwh, at=at),
    )


def evaluate_trips(
    predictions: pd.DataFrame,
    trips: pd.DataFrame,
    forecast_column: str = "projected_kwh",
    *,
    scenario: str = "",
    form: str | None = None,
    route_ids: Iterable[str] | None = None,
    exclude: Mapping[str, str] | None = None,
) -> list[TripMetrics]:
    """:func:`trip_metrics` for every trip of a run, in the trips frame's order.

    Parameters
    ----------
    predictions : DataFrame
        Prediction rows of the run (Predictions CSV columns, at least ``trip`` and ``time``).
    trips : DataFrame
        Trips of the run (Trips CSV columns).
    forecast_column : str
        Projection column to score.
    scenario, form : str
        Labels carried into the results.
    route_ids : iterable of str, optional
        Keep only trips of these routes.
    exclude : mapping, optional
        Trip id -> reason, for complete trips that do not belong to the scenario (they are
        still scored, and counted, but not summarised).
    """
    wanted = None if route_ids is None else {str(r) for r in route_ids}
    exclude = dict(exclude or {})
    if len(predictions) and "trip" in predictions.columns:
        groups = {str(k): g for k, g in predictions.groupby("trip", sort=False)}
    else:
        groups = {}
    empty = predictions.iloc[0:0]
    out: list[TripMetrics] = []
    for _, row in trips.iterrows():
        if wanted is not None and str(row.get("route_id")) not in wanted:
            continue
        trip_id = str(row.get("trip"))
        status = _text(row.get("status", ""))
        reason = exclude.get(trip_id, "")
        included = status == STATUS_COMPLETE and not reason
        out.append(
            trip_metrics(
                groups.get(trip_id, empty),
                row,
                forecast_column,
                scenario=scenario,
                form=form,
                included=included,
                excluded_reason=reason if status == STATUS_COMPLETE else status or "excluded",
            )
        )
    return out


def metrics_frame(metrics: Iterable[TripMetrics]) -> pd.DataFrame:
    """The per-trip table: one row per :class:`TripMetrics` (see :meth:`TripMetrics.to_row`)."""
    rows = [m.to_row() for m in metrics]
    if not rows:
        return pd.DataFrame(columns=list(TripMetrics.__dataclass_fields__))
    return pd.DataFrame(rows)


#: Metrics summarised by :func:`summarise` (mean and max over included trips).
SUMMARY_METRICS: tuple[str, ...] = (
    "offline_error_pct",
    "tracking_error_pct",
    *(_forecast_key(f) for f in FORECAST_FRACTIONS),
    "final_forecast_error_pct",
    "mean_reliability_pct",
    "reliable_fraction",
    "measurement_error_pct",
    "offline_error_kwh",
    "tracking_error_kwh",
    "tracking_error_max_kwh",
    "tracking_error_total_pct",
    "tracking_error_max_total_pct",
    *(_forecast_key(f, "kwh") for f in FORECAST_FRACTIONS),
    "final_forecast_error_kwh",
)


def summarise(
    metrics: Iterable[TripMetrics], by: Sequence[str] = ("scenario", "form")
) -> pd.DataFrame:
    """Summary per scenario (and form): counts, then mean and max of each metric.

    Only included trips (complete, and in the scenario) enter the means and maxima;
    ``n_excluded`` counts the others (``n_trips - n_included``: abandoned trips, and
    complete trips outside the scenario), ``n_abandoned`` the abandoned ones among them.
    The minimum of ``mean_reliability_pct`` is also given (its worst trip).

    Returns
    -------
    DataFrame
        One row per group, columns ``by``, ``n_trips``, ``n_included``, ``n_complete``,
        ``n_abandoned``, ``n_excluded``, then ``<metric>_mean`` and ``<metric>_max`` for
        each of :data:`SUMMARY_METRICS` [% or 1]. Metrics that are NaN for every trip
        (e.g. ``measurement_error_pct`` without ground truth) are left out.
    """
    table = metrics_frame(metrics)
    by = list(by)
    if table.empty:
        return pd.DataFrame(columns=[*by, "n_trips", "n_included"])
    rows: list[dict[str, Any]] = []
    for key, group in table.groupby(by, sort=True, dropna=False):
        keys = key if isinstance(key, tuple) else (key,)
        row: dict[str, Any] = dict(zip(by, keys, strict=True))
        inc = group[group["included"].astype(bool)]
        row["n_trips"] = len(group)
        row["n_included"] = len(inc)
        row["n_complete"] = int((group["status"] == STATUS_COMPLETE).sum())
        row["n_abandoned"] = int((group["status"] == STATUS_ABANDONED).sum())
        row["n_excluded"] = len(group) - len(inc)
        for name in SUMMARY_METRICS:
            if name not in table.columns or not table[name].notna().any():
                continue
            values = inc[name].to_numpy(dtype=np.float64, na_value=np.nan)
            values = values[np.isfinite(values)]
            row[f"{name}_mean"] = float(np.mean(values)) if values.size else math.nan
            row[f"{name}_max"] = float(np.max(values)) if values.size else math.nan
            if name == "mean_reliability_pct":
                row[f"{name}_min"] = float(np.min(values)) if values.size else math.nan
        rows.append(row)
    return pd.DataFrame(rows)


#: Columns of the per-direction table: pre-trip error, then the forecasts, in % and kWh.
DIRECTION_METRICS: tuple[str, ...] = (
    "offline_error_pct",
    *(_forecast_key(f) for f in FORECAST_FRACTIONS),
    "offline_error_kwh",
    *(_forecast_key(f, "kwh") for f in FORECAST_FRACTIONS),
)


def direction_summary(
    metrics: Iterable[TripMetrics], by: Sequence[str] = ("scenario", "form")
) -> pd.DataFrame:
    """Per direction (route id): pre-trip and forecast errors, mean and worst trip.

    The issue-8 view of a run: is the end-of-trip forecast made at 10/25/50/75/90 % of
    the distance better than the pre-trip (offline) estimate, in each direction? Over the
    included trips only, as :func:`summarise`.

    Parameters
    ----------
    metrics : iterable of TripMetrics
        The trips.
    by : sequence of str
        Grouping columns before ``route_id``.

    Returns
    -------
    DataFrame
        One row per group, route id and statistic: columns ``by``, ``route_id``, ``stat``
        (``mean`` or ``max``), ``n`` (included trips), then :data:`DIRECTION_METRICS`
        (``offline_error_pct``, ``forecast_error_<pct>_pct``, the same in ``_kwh``)
        [1, %, kWh]. Sorted by the grouping columns and route id, ``mean`` before ``max``.
    """
    table = metrics_frame(metrics)
    keys = [*by, "route_id"]
    columns = [*keys, "stat", "n", *DIRECTION_METRICS]
    if table.empty:
        return pd.DataFrame(columns=columns)
    inc = table[table["included"].astype(bool)]
    rows: list[dict[str, Any]] = []
    for key, group in inc.groupby(keys, sort=True, dropna=False):
        values = key if isinstance(key, tuple) else (key,)
        for stat in ("mean", "max"):
            row: dict[str, Any] = dict(zip(keys, values, strict=True))
            row["stat"] = stat
            row["n"] = len(group)
            for name in DIRECTION_METRICS:
                if name not in group.columns:
                    row[name] = math.nan
                    continue
                v = group[name].to_numpy(dtype=np.float64, na_value=np.nan)
                v = v[np.isfinite(v)]
                if not v.size:
                    row[name] = math.nan
                else:
                    row[name] = float(np.mean(v)) if stat == "mean" else float(np.max(v))
            rows.append(row)
    return pd.DataFrame(rows, columns=columns)
