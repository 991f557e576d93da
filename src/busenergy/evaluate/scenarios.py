"""The source's test scenarios on a data set split into training and validation days.

1. base profile only: replay the training days with learning off;
2. updated profile: replay the training days with learning on (the profile is updated
   after every second trip); the trips that ran on an updated profile
   (Trips CSV ``profile == "updated"``) are the scenario's trips;
3. validation: replay the validation days on the store scenario 2 left, learning on.

The base profile of each route is built from the training days first. Scenario 3 is also
scored with the other projection form (``remainder`` vs the source's ``source``), either
from the extra ``remainder_kwh``/``source_kwh`` columns of one run or by a second run.

Every replay runs on its own copy of the store file, so one scenario cannot leak learned
profiles or pending trip profiles into another: ``base.sqlite`` (base profiles only) is
copied for scenarios 1 and 2, and scenario 2's store for scenario 3.

The engine is injected (:class:`EngineApi`), so this module imports, and is tested,
without it; :func:`default_api` binds the real functions lazily.

With a streaming engine (``EngineApi.streaming``, the default API) the train and
validation data may be streams (:class:`~busenergy.telemetry.stream.TelemetryStream`
views) and no run keeps its predictions: a :class:`TripScorer` buffers the prediction
columns the metrics need per trip while the trip runs and scores the trip when it ends
(the same :func:`~busenergy.evaluate.metrics.trip_metrics` on the same rows, so the
figures are those of scoring the whole predictions frame), so memory holds the trips in
progress, not the run.
"""

from __future__ import annotations

import dataclasses
import math
import shutil
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from busenergy.errors import InputError, ProfileError, StoreError
from busenergy.evaluate.metrics import (
    STATUS_COMPLETE,
    TripMetrics,
    evaluate_trips,
    metrics_frame,
    relative_error_pct,
    summarise,
    trip_metrics,
)
from busenergy.profiles.profile import RouteProfile

#: The scenarios and what they are (SYSTEM.md 5, 8; the source's test scenarios).
SCENARIOS: dict[str, str] = {
    "1": "training trips, base profile (learning off)",
    "2": "training trips, updated profile (learning on)",
    "3": "validation trips, updated profile (learning on)",
}

#: The two projection forms of the end-of-trip energy (SYSTEM.md 6).
PROJECTION_FORMS: tuple[str, ...] = ("remainder", "source")

#: Reason recorded for scenario-2 trips that still ran on the base profile.
REASON_BASE_PROFILE = "base profile (before the first update)"

#: Default largest |start time difference| when matching trips to ground truth [s].
TRUTH_TOLERANCE_S = 300.0


@dataclass(frozen=True)
class EngineApi:
    """The engine functions the evaluation calls (injected; fakes in tests).

    Attributes
    ----------
    build_profile : callable
        ``build_profile(table, routes, route_id, store) -> BaseProfileResult`` (fields
        ``profile``, ``rmse`` ...); saves the base profile in the store.
    replay : callable
        ``replay(table, routes, store, settings) -> ReplayResult`` (fields
        ``predictions``, ``trips``, ``counters``).
    open_store : callable
        ``open_store(path) -> Store`` with ``load_profile(route_id, kind)`` and ``close()``.
    streaming : bool
        Whether ``replay`` also takes ``on_rows``, ``on_trips``, ``keep_predictions`` and
        ``keep_trips`` (keyword arguments): the runs are then scored trip by trip while
        they stream (:class:`TripScorer`) and keep no predictions.
    """

    build_profile: Callable[..., Any]
    replay: Callable[..., Any]
    open_store: Callable[[str], Any]
    streaming: bool = False


def default_api() -> EngineApi:
    """The real engine and store, imported only when called."""
    from busenergy.engine import build_profile, replay
    from busenergy.store import open_store

    return EngineApi(
        build_profile=build_profile, replay=replay, open_store=open_store, streaming=True
    )


#: The prediction columns the metrics read (besides the scored projection).
_SCORED_COLUMNS: tuple[str, ...] = (
    "time",
    "progress",
    "estimated_kwh",
    "measured_kwh",
    "reliability",
)


@dataclass(frozen=True)
class ScoreSpec:
    """One way a run is scored: a projection column under a form's name.

    Attributes
    ----------
    forecast_column : str
        Prediction column holding the end-of-trip projection [kWh].
    form : str
        Form name carried into the metrics.
    exclude : callable or None
        ``exclude(trip_row) -> reason`` ("" to include) for complete trips.
    """

    forecast_column: str
    form: str
    exclude: Callable[[dict[str, Any]], str] | None = None


class TripScorer:
    """Scores a run's trips as they end, holding only the prediction rows of running trips.

    ``rows(batch)`` takes each batch of predictions (a list of Prediction tuples or a
    RecordBatch of PREDICTION_COLUMNS); ``trips(summaries)`` takes the trips as they end
    (TripSummary or anything with ``to_dict``) and scores each with every spec, in the
    order of ``specs``, as :func:`~busenergy.evaluate.metrics.evaluate_trips` would.

    Parameters
    ----------
    specs : sequence of ScoreSpec
        How to score (one list of metrics per spec).
    scenario : str
        Scenario label.
    route_ids : iterable of str, optional
        Score only trips of these routes.
    """

    def __init__(
        self, specs: Sequence[ScoreSpec], scenario: str, route_ids: Iterable[str] | None = None
    ) -> None:
        from busenergy.records import PREDICTION_COLUMNS

        self.specs = tuple(specs)
        self.scenario = scenario
        self.wanted = None if route_ids is None else {str(r) for r in route_ids}
        columns = list(_SCORED_COLUMNS)
        for spec in self.specs:
            if spec.forecast_column not in columns:
                columns.append(spec.forecast_column)
        missing = [c for c in columns if c not in PREDICTION_COLUMNS]
        if missing:
            raise KeyError(
                f"predictions have no column(s) {', '.join(missing)}; columns: "
                + ", ".join(PREDICTION_COLUMNS)
            )
        self.columns = tuple(columns)
        self._index = [PREDICTION_COLUMNS.index(c) for c in columns]
        self._trip_index = PREDICTION_COLUMNS.index("trip")
        self._buffers: dict[str, list[dict[str, np.ndarray]]] = {}
        self.metrics: list[list[TripMetrics]] = [[] for _ in self.specs]
        #: Prediction rows seen [1].
        self.prediction_rows = 0
        #: Prediction rows buffered at most at one time [1].
        self.peak_buffered_rows = 0
        self._buffered = 0

    def rows(self, batch: Any) -> None:
        """Buffer a batch of predictions by trip."""
        if isinstance(batch, list | tuple):
            if not batch:
                return
            cols = list(zip(*batch, strict=True))
            trip = pd.factorize(pd.Series(cols[self._trip_index], dtype=object))
            values = [np.asarray(cols[i], dtype=np.float64) for i in self._index]
        else:
            if batch.num_rows == 0:
                return
            trip = pd.factorize(pd.Series(batch.column("trip").to_pylist(), dtype=object))
            values = [
                np.asarray(batch.column(c).to_numpy(zero_copy_only=False), dtype=np.float64)
                for c in self.columns
            ]
        codes, names = trip
        n = len(codes)
        self.prediction_rows += n
        order = np.argsort(codes, kind="stable")
        bounds = np.searchsorted(codes[order], np.arange(len(names) + 1))
        for k, name in enumerate(names):
            idx = order[bounds[k] : bounds[k + 1]]
            piece = {c: v[idx] for c, v in zip(self.columns, values, strict=True)}
            self._buffers.setdefault(str(name), []).append(piece)
        self._buffered += n
        self.peak_buffered_rows = max(self.peak_buffered_rows, self._buffered)

    def trips(self, summaries: Iterable[Any]) -> None:
        """Score ended trips (and drop their rows)."""
        for summary in summaries:
            row = summary.to_dict() if hasattr(summary, "to_dict") else dict(summary)
            pieces = self._buffers.pop(str(row.get("trip")), [])
            n = sum(len(p["time"]) for p in pieces)
            self._buffered -= n
            if self.wanted is not None and str(row.get("route_id")) not in self.wanted:
                continue
            frame = pd.DataFrame(
                {
                    c: np.concatenate([p[c] for p in pieces]) if pieces else np.empty(0)
                    for c in self.columns
                }
            )
            status = str(row.get("status", "") or "")
            for spec, out in zip(self.specs, self.metrics, strict=True):
                reason = spec.exclude(row) if spec.exclude is not None else ""
                included = status == STATUS_COMPLETE and not reason
                out.append(
                    trip_metrics(
                        frame,
                        row,
                        spec.forecast_column,
                        scenario=self.scenario,
                        form=spec.form,
                        included=included,
                        excluded_reason=(
                            reason if status == STATUS_COMPLETE else status or "excluded"
                        ),
                    )
                )

    def results(self, order: Sequence[str] | None = None) -> list[TripMetrics]:
        """The metrics, spec by spec; each in ``order`` of trip ids when given (the run's
        trips frame: ``evaluate_trips`` follows it), else in the order the trips ended."""
        if order is None or len(set(order)) != len(order):
            return [m for out in self.metrics for m in out]
        rank = {str(t): i for i, t in enumerate(order)}
        return [
            m
            for out in self.metrics
            for m in sorted(out, key=lambda m: rank.get(m.trip, len(rank)))
        ]


@dataclass(frozen=True, eq=False)
class ScenarioRun:
    """One replay of the evaluation.

    Attributes
    ----------
    scenario : str
        ``1``, ``2`` or ``3``.
    form : str
        Projection form the engine ran with (``settings.projection``).
    settings : Any
        The ``EngineSettings`` of the run.
    predictions, trips : DataFrame
        The run's Predictions and Trips frames, as the engine returned them.
    counters : dict
        The engine's counters.
    store_path : Path
        The store file the run used.
    prediction_rows : int or None
        Prediction rows of the run when they were scored while streaming and not kept
        (``predictions`` is then empty); None when ``predictions`` holds them [1].
    """

    scenario: str
    form: str
    settings: Any
    predictions: pd.DataFrame
    trips: pd.DataFrame
    counters: dict[str, Any]
    store_path: Path
    prediction_rows: int | None = None

    @property
    def n_predictions(self) -> int:
        """Prediction rows of the run [1]."""
        return len(self.predictions) if self.prediction_rows is None else self.prediction_rows


@dataclass(frozen=True, eq=False)
class EvaluationResult:
    """Everything the evaluation found; :func:`busenergy.evaluate.write_report` renders it.

    Attributes
    ----------
    metrics : tuple of TripMetrics
        One per trip, scenario and scored form, abandoned and excluded trips included.
    summary : DataFrame
        :func:`busenergy.evaluate.metrics.summarise` of ``metrics``.
    runs : tuple of ScenarioRun
        The replays, in the order they ran.
    base_profiles : dict
        Route id -> base profile built from the training days.
    updated_profiles : dict
        Route id -> updated profile after scenario 2 (None when none was learned).
    rmse : dict
        Route id -> the base build's RMSE-vs-trip-count curve (``trip_count``,
        ``rmse_m_s2``), None when the build gave none.
    route_ids : tuple of str
        Routes evaluated.
    settings : Any
        The settings the evaluation started from.
    out_dir : Path
        Where the stores (and later the report) live.
    notes : tuple of str
        What the report should mention: skipped routes, how the other projection form was
        scored, how many trips matched the ground truth.
    """

    metrics: tuple[TripMetrics, ...]
    summary: pd.DataFrame
    runs: tuple[ScenarioRun, ...]
    base_profiles: dict[str, RouteProfile]
    updated_profiles: dict[str, RouteProfile | None]
    rmse: dict[str, Any]
    route_ids: tuple[str, ...]
    settings: Any
    out_dir: Path
    notes: tuple[str, ...] = field(default_factory=tuple)

    @property
    def per_trip(self) -> pd.DataFrame:
        """The per-trip table (one row per trip, scenario and form)."""
        return metrics_frame(self.metrics)

    def run(self, scenario: str, form: str | None = None) -> ScenarioRun:
        """The run of ``scenario`` (the first one, or the one with projection ``form``)."""
        for r in self.runs:
            if r.scenario == scenario and (form is None or r.form == form):
                return r
        known = ", ".join(f"{r.scenario}/{r.form}" for r in self.runs)
        raise KeyError(f"no run of scenario {scenario!r} form {form!r}; runs: {known}")


# --------------------------------------------------------------------------- day split
def split_days(
    table: Any,
    validation_fraction: float = 0.25,
    validation_days: int | None = None,
    *,
    utc_offset_h: float | None = None,
) -> tuple[Any, Any]:
    """Split a telemetry table into training and validation days, the last days validating.

    Deterministic: days are ordered by their label (ISO dates sort in time order).

    Parameters
    ----------
    table : TelemetryTable
        Anything with ``split_by_day() -> dict[date, table]`` whose type has a
        ``concat(list)`` class method.
    validation_fraction : float
        Share of the days used for validation, in (0, 1), rounded half up, at least one
        day, at most all days but one [1]. Ignored when ``validation_days`` is given.
    validation_days : int, optional
        Number of (last) days used for validation.
    utc_offset_h : float, optional
        Offset of the local day from UTC, passed to ``split_by_day`` when given [h].

    Returns
    -------
    tuple
        ``(train, validation)`` tables.
    """
    by_day = table.split_by_day() if utc_offset_h is None else table.split_by_day(utc_offset_h)
    days = sorted(by_day)
    n = len(days)
    if n < 2:
        found = ", ".join(days) or "none"
        raise InputError(
            f"splitting into training and validation needs telemetry of at least 2 days; "
            f"found {n} ({found}). Give more files, or evaluate on separate train/validation "
            "files."
        )
    if validation_days is not None:
        if not 1 <= validation_days <= n - 1:
            raise InputError(
                f"validation_days must be between 1 and {n - 1} for {n} days, got {validation_days}"
            )
        n_val = validation_days
    else:
        if not 0.0 < validation_fraction < 1.0:
            raise InputError(f"validation_fraction must be in (0, 1), got {validation_fraction}")
        n_val = min(max(1, math.floor(n * validation_fraction + 0.5)), n - 1)
    cls = type(table)
    train = cls.concat([by_day[d] for d in days[: n - n_val]])
    validation = cls.concat([by_day[d] for d in days[n - n_val :]])
    return train, validation


# --------------------------------------------------------------------------- ground truth
def match_truth(
    trips: pd.DataFrame,
    truth: pd.DataFrame,
    *,
    energy_column: str = "battery_kwh",
    tolerance_s: float = TRUTH_TOLERANCE_S,
) -> pd.Series:
    """Ground-truth trip energy for each detected trip [kWh].

    A trip matches the truth trip of the same vehicle (and route, when both frames name
    it) whose start time is nearest, if within ``tolerance_s``.

    Parameters
    ----------
    trips : DataFrame
        Trips CSV frame (``vehicle_id``, ``start_time``, optionally ``route_id``).
    truth : DataFrame
        Simulator ground truth: ``vehicle_id``, ``start_time``, ``energy_column``,
        optionally ``route_id``.
    energy_column : str
        Column of ``truth`` with the true battery energy of the trip [kWh].
    tolerance_s : float
        Largest start-time difference of a match [s].

    Returns
    -------
    Series
        Indexed like ``trips``; NaN where no truth trip matched [kWh].
    """
    missing = [c for c in ("vehicle_id", "start_time", energy_column) if c not in truth.columns]
    if missing:
        raise InputError(
            f"ground truth lacks column(s) {', '.join(missing)}; it has "
            + ", ".join(map(str, truth.columns))
        )
    use_route = "route_id" in truth.columns and "route_id" in trips.columns
    keys = ["vehicle_id", "route_id"] if use_route else ["vehicle_id"]
    candidates: dict[tuple[str, ...], tuple[np.ndarray, np.ndarray]] = {}
    for key, group in truth.groupby(keys, sort=False):
        k = tuple(str(v) for v in (key if isinstance(key, tuple) else (key,)))
        g = group.sort_values("start_time")
        candidates[k] = (
            g["start_time"].to_numpy(dtype=np.float64),
            g[energy_column].to_numpy(dtype=np.float64),
        )
    out = pd.Series(np.nan, index=trips.index, dtype=np.float64)
    for idx, row in trips.iterrows():
        k = tuple(str(row[c]) for c in keys)
        if k not in candidates:
            continue
        starts, energy = candidates[k]
        t = float(row["start_time"])
        j = int(np.argmin(np.abs(starts - t)))
        if abs(starts[j] - t) <= tolerance_s:
            out[idx] = energy[j]
    return out


# --------------------------------------------------------------------------- stores
def _remove_store(path: Path) -> None:
    for suffix in ("", "-wal", "-shm", "-journal"):
        p = path.with_name(path.name + suffix)
        if p.exists():
            p.unlink()


def _copy_store(src: Path, dst: Path) -> None:
    _remove_store(dst)
    if not src.exists():
        raise StoreError(
            f"store file {src} does not exist after its run; the evaluation needs a SQLite "
            "file store it can copy between scenarios"
        )
    shutil.copyfile(src, dst)


def _other_form(form: str) -> str | None:
    if form not in PROJECTION_FORMS:
        return None
    return next(f for f in PROJECTION_FORMS if f != form)


# --------------------------------------------------------------------------- orchestration
def run_evaluation(
    train: Any,
    validation: Any,
    routes: Any,
    route_ids: Iterable[str],
    out_dir: str | Path,
    settings: Any,
    truth: pd.DataFrame | None = None,
    *,
    api: EngineApi | None = None,
    compare_forms: bool = True,
    truth_energy_column: str = "battery_kwh",
    truth_tolerance_s: float = TRUTH_TOLERANCE_S,
) -> EvaluationResult:
    """Build base profiles from ``train`` and run the source's three scenarios.

    Parameters
    ----------
    train, validation : TelemetryTable
        Training and validation days (see :func:`split_days`).
    routes : RouteSet
        The routes (passed through to the engine).
    route_ids : iterable of str
        Routes to build profiles for and to evaluate. A route without a usable training
        trip (``build_profile`` raises :class:`ProfileError`) is skipped with a note; when
        no route is left, the error is raised.
    out_dir : str or Path
        Directory for the evaluation's stores (created; earlier stores there are replaced).
    settings : EngineSettings
        Engine settings; ``learning`` is set per scenario, ``projection`` names the form
        scored in every scenario.
    truth : DataFrame, optional
        Simulator ground truth (``vehicle_id``, ``start_time``, ``battery_kwh`` ...): adds
        the measurement error |measured - true| / true per trip.
    api : EngineApi, optional
        The engine functions; default :func:`default_api`.
    compare_forms : bool
        Also score scenario 3 with the other projection form.
    truth_energy_column, truth_tolerance_s :
        See :func:`match_truth`.
    """
    api = default_api() if api is None else api
    route_ids = tuple(str(r) for r in route_ids)
    if not route_ids:
        raise InputError("no route to evaluate; give at least one route id")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {
        "base": out / "base.sqlite",
        "1": out / "scenario1.sqlite",
        "2": out / "scenario2.sqlite",
        "3": out / "scenario3.sqlite",
        "3-other": out / "scenario3-other.sqlite",
    }
    for p in paths.values():
        _remove_store(p)

    # base profiles from the training days
    base_profiles: dict[str, RouteProfile] = {}
    rmse: dict[str, Any] = {}
    notes: list[str] = []
    skipped: list[str] = []
    store = api.open_store(str(paths["base"]))
    try:
        for route_id in route_ids:
            try:
                built = api.build_profile(train, routes, route_id, store)
            except ProfileError as exc:  # no usable trip of this route in the training days
                skipped.append(f"{route_id}: {exc}")
                continue
            base_profiles[route_id] = built.profile
            rmse[route_id] = getattr(built, "rmse", None)
    finally:
        store.close()
    if not base_profiles:
        raise ProfileError(
            "no base profile could be built from the training days; " + "; ".join(skipped)
        )
    notes += [f"route skipped, no base profile: {s}" for s in skipped]
    route_ids = tuple(r for r in route_ids if r in base_profiles)

    form = str(getattr(settings, "projection", "projected"))
    runs: list[ScenarioRun] = []
    updated_profiles: dict[str, RouteProfile | None] = {}

    streaming = bool(getattr(api, "streaming", False))
    scored: list[TripMetrics] = []

    def replay(
        scenario: str,
        table: Any,
        src: Path,
        dst_key: str,
        run_settings: Any,
        after: Callable[[Any], None] | None = None,
        specs: Sequence[ScoreSpec] = (),
    ) -> ScenarioRun:
        _copy_store(src, paths[dst_key])
        st = api.open_store(str(paths[dst_key]))
        scorer = TripScorer(specs, scenario, route_ids) if streaming and specs else None
        try:
            if scorer is not None:
                result = api.replay(
                    table,
                    routes,
                    st,
                    run_settings,
                    on_rows=scorer.rows,
                    keep_predictions=False,
                    on_trips=scorer.trips,
                )
                trips = result.trips
                order = [str(t) for t in trips["trip"]] if "trip" in trips.columns else None
                scored.extend(scorer.results(order))
            else:
                result = api.replay(table, routes, st, run_settings)
            if after is not None:
                after(st)
        finally:
            st.close()
        run = ScenarioRun(
            scenario=scenario,
            form=str(getattr(run_settings, "projection", form)),
            settings=run_settings,
            predictions=result.predictions,
            trips=result.trips,
            counters=dict(getattr(result, "counters", {}) or {}),
            store_path=paths[dst_key],
            prediction_rows=None if scorer is None else scorer.prediction_rows,
        )
        runs.append(run)
        return run

    def load_updated(st: Any) -> None:
        for route_id in route_ids:
            updated_profiles[route_id] = st.load_profile(route_id, "updated")

    def not_updated(row: dict[str, Any]) -> str:
        return "" if str(row.get("profile", "")) == "updated" else REASON_BASE_PROFILE

    learn_off = dataclasses.replace(settings, learning=False)
    learn_on = dataclasses.replace(settings, learning=True)
    other = _other_form(form) if compare_forms else None
    metrics: list[TripMetrics] = []
    if streaming:
        from busenergy.records import PREDICTION_COLUMNS

        column_forms = {f"{f}_kwh" for f in PROJECTION_FORMS} <= set(PREDICTION_COLUMNS)
        main = ScoreSpec("projected_kwh", form)
        replay("1", train, paths["base"], "1", learn_off, specs=[main])
        replay(
            "2",
            train,
            paths["base"],
            "2",
            learn_on,
            after=load_updated,
            specs=[ScoreSpec("projected_kwh", form, not_updated)],
        )
        specs3 = [main]
        if other is not None and column_forms:
            specs3.append(ScoreSpec(f"{other}_kwh", other))
        replay("3", validation, paths["2"], "3", learn_on, specs=specs3)
        if other is not None:
            if column_forms:
                notes.append(f"scenario 3 {other} form scored from the '{other}_kwh' column")
            else:
                other_settings = dataclasses.replace(learn_on, projection=other)
                replay(
                    "3",
                    validation,
                    paths["2"],
                    "3-other",
                    other_settings,
                    specs=[ScoreSpec("projected_kwh", other)],
                )
                notes.append(f"scenario 3 {other} form scored from a second replay")
        metrics = scored
    else:
        metrics = _score_kept(
            replay, train, validation, paths, learn_off, learn_on, load_updated, form, other,
            route_ids, notes,
        )  # fmt: skip

    if truth is not None:
        keys = pd.DataFrame(
            {
                "vehicle_id": [m.vehicle_id for m in metrics],
                "route_id": [m.route_id for m in metrics],
                "start_time": [m.start_time for m in metrics],
            }
        )
        true_kwh = match_truth(
            keys, truth, energy_column=truth_energy_column, tolerance_s=truth_tolerance_s
        ).to_numpy()
        metrics = [
            dataclasses.replace(
                m, true_kwh=float(t), measurement_error_pct=relative_error_pct(m.measured_kwh, t)
            )
            for m, t in zip(metrics, true_kwh, strict=True)
        ]
        n_matched = int(np.isfinite(true_kwh).sum())
        notes.append(f"ground truth matched for {n_matched} of {len(metrics)} scored trips")

    n_complete = sum(m.status == STATUS_COMPLETE for m in metrics)
    if n_complete == 0:
        notes.append("no complete trip was detected in any scenario")
    return EvaluationResult(
        metrics=tuple(metrics),
        summary=summarise(metrics),
        runs=tuple(runs),
        base_profiles=base_profiles,
        updated_profiles=updated_profiles,
        rmse=rmse,
        route_ids=route_ids,
        settings=settings,
        out_dir=out,
        notes=tuple(notes),
    )


def _score_kept(
    replay: Callable[..., ScenarioRun],
    train: Any,
    validation: Any,
    paths: dict[str, Path],
    learn_off: Any,
    learn_on: Any,
    load_updated: Callable[[Any], None],
    form: str,
    other: str | None,
    route_ids: tuple[str, ...],
    notes: list[str],
) -> list[TripMetrics]:
    """The scenarios scored from the predictions frames the runs kept (injected engines)."""
    run1 = replay("1", train, paths["base"], "1", learn_off)
    run2 = replay("2", train, paths["base"], "2", learn_on, after=load_updated)
    run3 = replay("3", validation, paths["2"], "3", learn_on)

    metrics: list[TripMetrics] = []
    metrics += evaluate_trips(
        run1.predictions, run1.trips, scenario="1", form=form, route_ids=route_ids
    )
    not_updated = {
        str(t.trip): REASON_BASE_PROFILE
        for t in run2.trips.itertuples()
        if str(getattr(t, "profile", "")) != "updated"
    }
    metrics += evaluate_trips(
        run2.predictions,
        run2.trips,
        scenario="2",
        form=form,
        route_ids=route_ids,
        exclude=not_updated,
    )
    metrics += evaluate_trips(
        run3.predictions, run3.trips, scenario="3", form=form, route_ids=route_ids
    )
    if other is not None:
        cols = set(run3.predictions.columns)
        if {f"{f}_kwh" for f in PROJECTION_FORMS} <= cols:
            metrics += evaluate_trips(
                run3.predictions,
                run3.trips,
                f"{other}_kwh",
                scenario="3",
                form=other,
                route_ids=route_ids,
            )
            notes.append(f"scenario 3 {other} form scored from the '{other}_kwh' column")
        else:
            other_settings = dataclasses.replace(learn_on, projection=other)
            run3b = replay("3", validation, paths["2"], "3-other", other_settings)
            metrics += evaluate_trips(
                run3b.predictions, run3b.trips, scenario="3", form=other, route_ids=route_ids
            )
            notes.append(f"scenario 3 {other} form scored from a second replay")
    return metrics


def scenario_order(result: EvaluationResult) -> Sequence[tuple[str, str]]:
    """(scenario, form) pairs in the order the summary shows them."""
    seen: list[tuple[str, str]] = []
    for m in result.metrics:
        if (m.scenario, m.form) not in seen:
            seen.append((m.scenario, m.form))
    return seen
