"""Replay: feed recorded telemetry, in time order, through the real-time engine.

:func:`replay` drives a :class:`~busenergy.engine.fleet.Fleet` (one
:class:`VehicleEngine` per vehicle, exactly as the live service does) from a
:class:`TelemetryTable`, and :func:`build_profile` drives it in record-only mode to cut a
route's trips for its base profile.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import pandas as pd

from busenergy.engine.fleet import STEP_COLUMNS, Fleet, iter_samples
from busenergy.engine.settings import EngineSettings
from busenergy.errors import InputError, ProfileError
from busenergy.profiles import BaseProfileResult, TripRecord, build_base_profile
from busenergy.records import (
    PREDICTION_COLUMNS,
    TRIPS_COLUMNS,
    Prediction,
    ProfileStore,
    TripSummary,
)
from busenergy.routes.config import RouteSet
from busenergy.telemetry import TelemetryTable

__all__ = [
    "STEP_COLUMNS",
    "Fleet",
    "ReplayResult",
    "build_profile",
    "cut_trips",
    "iter_samples",
    "replay",
    "trips_frame",
]


@dataclass(frozen=True)
class ReplayResult:
    """What a replay produced.

    Attributes
    ----------
    predictions : pandas.DataFrame
        One row per sample while a trip was estimated (PREDICTION_COLUMNS).
    trips : pandas.DataFrame
        One row per trip (TRIPS_COLUMNS, then extra fields).
    counters : dict
        Rejected/repaired samples by reason, and engine counters.
    problems : list of str
        Profiles that were passed over (corrupt, unhealthy), with the reason.
    """

    predictions: pd.DataFrame
    trips: pd.DataFrame
    counters: dict[str, int]
    problems: list[str] = field(default_factory=list)


def trips_frame(trips: list[TripSummary]) -> pd.DataFrame:
    """Trip summaries as a frame with the contract's columns first."""
    if not trips:
        cols = list(TRIPS_COLUMNS) + [
            f for f in TripSummary.__dataclass_fields__ if f not in TRIPS_COLUMNS
        ]
        return pd.DataFrame(columns=cols)
    df = pd.DataFrame([t.to_dict() for t in trips])
    extra = [c for c in df.columns if c not in TRIPS_COLUMNS]
    return df[list(TRIPS_COLUMNS) + extra]


def replay(
    table: TelemetryTable,
    routes: RouteSet,
    store: ProfileStore,
    settings: EngineSettings | None = None,
    progress: Callable[[int, int], None] | None = None,
    on_rows: Callable[[Any], None] | None = None,
    keep_predictions: bool = True,
    engine: str = "sample",
) -> ReplayResult:
    """Feed every sample through the engine, in time order, with learning into ``store``.

    Parameters
    ----------
    table : TelemetryTable
        Telemetry of any number of vehicles, sorted by time.
    routes : RouteSet
        Known routes.
    store : ProfileStore
        Where profiles are read and trips and updated profiles are written.
    settings : EngineSettings, optional
        Engine settings (default settings when omitted).
    progress : callable, optional
        Called as progress(done_samples, total_samples) every 100,000 samples.
    on_rows : callable, optional
        Called with each batch of predictions (for streaming them to a file): a list of
        :class:`Prediction` tuples (``engine="sample"``) or a ``pyarrow.RecordBatch``
        (``engine="batch"``); ``PredictionCsvWriter.write`` takes both.
    keep_predictions : bool
        Keep the predictions in the result frame (False for very long replays).
    engine : str
        ``sample`` (the per-sample engine, as the live service runs it) or ``batch`` (the
        compiled kernel of :mod:`busenergy.engine.batch`: the same trips and predictions).
        Settings the kernel cannot run fall back to ``sample``, said in ``problems``.
    """
    settings = settings or EngineSettings()
    if engine not in ENGINES:
        raise InputError(f"unknown engine {engine!r}; choose one of {', '.join(ENGINES)}")
    if engine == "batch":
        from busenergy.engine.batch import unsupported

        why = unsupported(settings)
        if why is None:
            return _replay_batch(
                table, routes, store, settings, progress, on_rows, keep_predictions
            )
        notice = f"batch kernel: {why}; ran the per-sample engine instead (same results, slower)"
    else:
        notice = ""
    fleet = Fleet(routes, store, settings, table.has_drivetrain)
    rows: list[Prediction] = []

    def handle(batch: list[Prediction]) -> None:
        if on_rows is not None:
            on_rows(batch)
        if keep_predictions:
            rows.extend(batch)

    fleet.feed(table, on_batch=handle, progress=progress)
    trips = fleet.drain_trips()
    predictions = pd.DataFrame(rows, columns=list(PREDICTION_COLUMNS))
    problems = list(fleet.profiles.problems) + ([notice] if notice else [])
    return ReplayResult(predictions, trips_frame(trips), fleet.counters(), problems)


#: The engines :func:`replay` can run.
ENGINES = ("batch", "sample")


def _replay_batch(
    table: TelemetryTable,
    routes: RouteSet,
    store: ProfileStore,
    settings: EngineSettings,
    progress: Callable[[int, int], None] | None,
    on_rows: Callable[[Any], None] | None,
    keep_predictions: bool,
) -> ReplayResult:
    """:func:`replay` through the compiled kernel (:class:`~busenergy.engine.batch.BatchFleet`)."""
    import pyarrow as pa

    from busenergy.engine.batch import BatchFleet
    from busenergy.output import PREDICTION_SCHEMA

    fleet = BatchFleet(routes, store, settings, table.has_drivetrain)
    batches: list[pa.RecordBatch] = []

    def handle(batch: pa.RecordBatch) -> None:
        if on_rows is not None:
            on_rows(batch)
        if keep_predictions:
            batches.append(batch)

    fleet.feed(table, on_batch=handle, progress=progress)
    fleet.finish()
    trips = fleet.drain_trips()
    if batches:
        predictions = pa.Table.from_batches(batches, schema=PREDICTION_SCHEMA).to_pandas()
    else:
        predictions = pd.DataFrame([], columns=list(PREDICTION_COLUMNS))
    return ReplayResult(
        predictions, trips_frame(trips), fleet.counters(), list(fleet.profiles.problems)
    )


def cut_trips(
    table: TelemetryTable, routes: RouteSet, route_id: str, settings: EngineSettings | None = None
) -> tuple[list[TripRecord], Fleet]:
    """Complete trips of ``route_id`` in the table, cut by the route's geofences.

    Runs the same cleaner and detector as the engine, without estimation or storage.
    """
    routes.get(route_id)  # raises UnknownRouteError naming the known routes
    # offline: keep every sample, so the grid step is the mean sample spacing (SYSTEM.md 5.2)
    settings = settings or EngineSettings(learning=False, record_step_m=0.0, record_every_s=0.0)
    settings = replace(settings, learning=False, record_step_m=0.0, record_every_s=0.0)
    records: list[TripRecord] = []

    def keep(record: TripRecord, summary: TripSummary) -> None:
        if summary.route_id == route_id and summary.status == "complete":
            records.append(record)

    fleet = Fleet(routes, None, settings, table.has_drivetrain, on_record=keep)
    fleet.feed(table)
    return records, fleet


def build_profile(
    table: TelemetryTable,
    routes: RouteSet,
    route_id: str,
    store: ProfileStore | None = None,
    grid_step_m: float | None = None,
    provenance: dict[str, Any] | None = None,
    settings: EngineSettings | None = None,
) -> BaseProfileResult:
    """Build the base reference profile of a route from the trips in ``table``.

    The profile is saved in ``store`` (when given) as the route's newest base profile.
    ``settings`` (optional) says how the telemetry is cleaned (``power_sampling``, gaps);
    the trips are cut without learning and with every sample kept.
    Raises :class:`ProfileError` when the data holds no usable trip of the route.
    """
    route = routes.get(route_id)
    records, fleet = cut_trips(table, routes, route_id, settings)
    if not records:
        seen = sorted({s.route_id for s in fleet.drain_trips()})
        raise ProfileError(
            f"no complete trip of route {route_id!r} found in the telemetry"
            + (f" (trips found of: {', '.join(seen)})" if seen else "")
            + "; check the routes file's geofences and that the files hold that route"
        )
    records, outliers = _drop_length_outliers(records)
    prov = {
        "source": "busenergy profile build",
        "trips": [r.trip_id for r in records],
        "length_outliers": outliers,
        "vehicles": sorted({r.vehicle_id for r in records}),
    }
    if provenance:
        prov.update(provenance)
    result = build_base_profile(
        records,
        route_id=route_id,
        unladen_mass_kg=route.unladen_mass_kg,
        grid_step_m=grid_step_m,
        provenance=prov,
    )
    if store is not None:
        store.save_profile(result.profile)
    return result


#: Trips longer or shorter than the median trip by more than this fraction are not used
#: for a base profile (a diversion that merged trips, a short cut) [1].
LENGTH_OUTLIER_FRACTION = 0.15


def _drop_length_outliers(records: list[TripRecord]) -> tuple[list[TripRecord], list[str]]:
    """Split records into those near the median length and the ids of the others."""
    if len(records) < 3:
        return records, []
    lengths = np.array([r.length_m for r in records])
    median = float(np.median(lengths))
    ok = np.abs(lengths - median) <= LENGTH_OUTLIER_FRACTION * median
    kept = [r for r, k in zip(records, ok.tolist(), strict=True) if k]
    dropped = [
        f"{r.trip_id} ({r.length_m:.0f} m vs median {median:.0f} m)"
        for r, k in zip(records, ok.tolist(), strict=True)
        if not k
    ]
    return kept, dropped
