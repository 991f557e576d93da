"""Replay: feed recorded telemetry, in time order, through the real-time engine.

:func:`replay` drives a :class:`~busenergy.engine.fleet.Fleet` (one
:class:`VehicleEngine` per vehicle, exactly as the live service does) from a
:class:`TelemetryTable` or, chunk by chunk, from a
:class:`~busenergy.telemetry.stream.TelemetryStream` (files read a time window at a time:
memory bounded by the fleet, not by the data), and :func:`build_profile` drives it in
record-only mode to cut a route's trips for its base profile.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any, Union

import numpy as np

from busenergy.engine.fleet import STEP_COLUMNS, Fleet, iter_samples
from busenergy.engine.settings import EngineSettings
from busenergy.errors import InputError, ProfileError
from busenergy.profiles import (
    BaseProfileResult,
    TripFacts,
    TripRecord,
    TripSpill,
    build_base_profile_streaming,
)
from busenergy.profiles.context import fit_context
from busenergy.records import (
    PREDICTION_COLUMNS,
    TRIPS_COLUMNS,
    ProfileStore,
    TripSummary,
)
from busenergy.routes.config import RouteSet
from busenergy.telemetry import TelemetryTable

if TYPE_CHECKING:
    import pandas as pd

    from busenergy.routes.hints import Extent
    from busenergy.telemetry.stream import TableStream, TelemetryStream

#: What the replay and the profile build read: a whole table or a stream of chunks.
Telemetry = Union[TelemetryTable, "TelemetryStream", "TableStream"]

__all__ = [
    "STEP_COLUMNS",
    "Fleet",
    "ReplayResult",
    "build_profile",
    "cut_trips",
    "iter_samples",
    "feed_stream",
    "replay",
    "run_replay",
    "seed_interval",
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
    import pandas as pd

    if not trips:
        cols = list(TRIPS_COLUMNS) + [
            f for f in TripSummary.__dataclass_fields__ if f not in TRIPS_COLUMNS
        ]
        return pd.DataFrame(columns=cols)
    df = pd.DataFrame([t.to_dict() for t in trips])
    extra = [c for c in df.columns if c not in TRIPS_COLUMNS]
    return df[list(TRIPS_COLUMNS) + extra]


def feed_stream(
    data: Telemetry,
    fleet: Fleet,
    on_batch: Callable[[Any], None] | None = None,
    progress: Callable[[int, int], None] | None = None,
    on_trips: Callable[[list[TripSummary]], None] | None = None,
    after_chunk: Callable[[], None] | None = None,
) -> None:
    """Feed a table or stream chunk by chunk through ``fleet``, then end the stream.

    ``fleet.feed`` is called once per chunk (a time window over all vehicles) and
    ``fleet.finish`` once at the end. When ``on_trips`` is given the trips completed are
    drained after every chunk (and after the end) and handed to it.

    Parameters
    ----------
    data : TelemetryTable or TelemetryStream
        The telemetry.
    fleet : Fleet
        The engines.
    on_batch : callable, optional
        Handed each batch of predictions.
    progress : callable, optional
        Called as progress(done_samples, total_samples), total over the whole stream.
    on_trips : callable, optional
        Handed the trips completed so far, in order of their end.
    after_chunk : callable, optional
        Called after each chunk (its trips handed on): where a store may commit.
    """
    from busenergy.telemetry.stream import as_stream

    stream = as_stream(data)
    total = max(int(stream.rows), 1)
    done = 0
    for chunk in stream.chunks(columnar=getattr(fleet, "columnar", False)):
        offset = done

        def step(d: int, _t: int, offset: int = offset) -> None:
            if progress is not None:
                progress(min(offset + d, total), total)

        fleet.feed(chunk, on_batch=on_batch, progress=step if progress is not None else None)
        done += len(chunk)
        if on_trips is not None:
            trips = fleet.drain_trips()
            if trips:
                on_trips(trips)
        if after_chunk is not None:
            after_chunk()
    fleet.finish()
    if on_trips is not None:
        trips = fleet.drain_trips()
        if trips:
            on_trips(trips)
    if progress is not None:
        progress(total, total)


def replay(
    table: Telemetry,
    routes: RouteSet,
    store: ProfileStore,
    settings: EngineSettings | None = None,
    progress: Callable[[int, int], None] | None = None,
    on_rows: Callable[[Any], None] | None = None,
    keep_predictions: bool = True,
    on_trips: Callable[[list[TripSummary]], None] | None = None,
    keep_trips: bool = True,
    engine: str = "sample",
) -> ReplayResult:
    """Feed every sample through the engine, in time order, with learning into ``store``.

    Parameters
    ----------
    table : TelemetryTable or TelemetryStream
        Telemetry of any number of vehicles, sorted by time: a whole table, or a stream
        fed chunk by chunk (:func:`busenergy.telemetry.stream.open_telemetry`).
    routes : RouteSet
        Known routes.
    store : ProfileStore
        Where profiles are read and trips and updated profiles are written.
    settings : EngineSettings, optional
        Engine settings (default settings when omitted).
    progress : callable, optional
        Called as progress(done_samples, total_samples) every 100,000 samples.
    on_rows : callable, optional
        Called with each batch of predictions, a list of prediction tuples (or a
        ``pyarrow.RecordBatch`` of PREDICTION_COLUMNS from a columnar engine), for
        streaming them to a file.
    keep_predictions : bool
        Keep the predictions in the result frame (False for very long replays).
    on_trips : callable, optional
        Called with the trips completed, chunk by chunk, as they end.
    keep_trips : bool
        Keep the trips in the result frame (False when ``on_trips`` writes them).
    engine : str
        ``sample`` (the per-sample engine, as the live service runs it) or ``batch`` (the
        compiled kernel of :mod:`busenergy.engine.batch`: the same trips and predictions,
        handed out as RecordBatches). Settings the kernel cannot run fall back to ``sample``,
        said in ``problems``.
    """
    rows: list[Any] = []
    trips: list[TripSummary] = []

    def handle(batch: Any) -> None:
        if on_rows is not None:
            on_rows(batch)
        if keep_predictions:
            rows.append(batch)

    def ended(batch: list[TripSummary]) -> None:
        if on_trips is not None:
            on_trips(batch)
        if keep_trips:
            trips.extend(batch)

    counters, problems = run_replay(
        table, routes, store, settings, progress, on_rows=handle, on_trips=ended, engine=engine
    )
    if keep_trips:
        trips.sort(key=lambda s: s.end_time)  # as one drain at the end sorts them
    return ReplayResult(_predictions_frame(rows), trips_frame(trips), counters, problems)


def run_replay(
    table: Telemetry,
    routes: RouteSet,
    store: ProfileStore,
    settings: EngineSettings | None = None,
    progress: Callable[[int, int], None] | None = None,
    on_rows: Callable[[Any], None] | None = None,
    on_trips: Callable[[list[TripSummary]], None] | None = None,
    engine: str = "sample",
    commit_every_s: float | None = None,
) -> tuple[dict[str, int], list[str]]:
    """:func:`replay` without result frames (no pandas): returns (counters, problems).

    The predictions go to ``on_rows`` and the trips to ``on_trips`` only. A store with
    ``batched`` (the SQL store) takes the writes of the replay in transactions of at most
    ``commit_every_s`` seconds (default :data:`COMMIT_EVERY_S`), committed between chunks:
    each trip with the trip profile and profile update it causes is in one of them, all
    or nothing, and a trip id allocated in a transaction lost with the process is never
    seen outside it.
    """
    settings = settings or EngineSettings()
    if engine not in ENGINES:
        raise InputError(f"unknown engine {engine!r}; choose one of {', '.join(ENGINES)}")
    notice = ""
    fleet: Any
    if engine == "batch":
        from busenergy.engine.batch import BatchFleet, unsupported

        why = unsupported(settings)
        if why is None:
            fleet = BatchFleet(routes, store, settings, table.has_drivetrain)
        else:
            notice = (
                f"batch kernel: {why}; ran the per-sample engine instead (same results, slower)"
            )
    if notice or engine == "sample":
        fleet = Fleet(routes, store, settings, table.has_drivetrain)
    batched = getattr(store, "batched", None)
    if batched is None:
        feed_stream(table, fleet, on_batch=on_rows, progress=progress, on_trips=on_trips)
    else:
        every = COMMIT_EVERY_S if commit_every_s is None else commit_every_s
        with batched(every) as batch:
            feed_stream(
                table, fleet, on_batch=on_rows, progress=progress, on_trips=on_trips,
                after_chunk=batch.commit_if_due,
            )  # fmt: skip
    return fleet.counters(), list(fleet.profiles.problems) + ([notice] if notice else [])


def telemetry_extent(data: Telemetry) -> Extent:
    """The range of positions and speeds in ``data``: one more pass over it (a command runs it
    only when it found no trip, for :func:`busenergy.routes.hints.no_trip_hint`)."""
    from busenergy.routes.hints import Extent
    from busenergy.telemetry.readers import arrow_numbers
    from busenergy.telemetry.stream import as_stream

    extent = Extent()
    for chunk in as_stream(data).chunks(columnar=True):
        if hasattr(chunk, "table"):
            columns = [arrow_numbers(chunk.table.column(c)) for c in ("lat", "lon", "speed")]
        else:
            columns = [chunk.frame[c].to_numpy(dtype=np.float64) for c in ("lat", "lon", "speed")]
        ranges = []
        for values in columns:
            finite = values[np.isfinite(values)]
            ranges += [float(finite.min()), float(finite.max())] if len(finite) else [np.nan] * 2
        extent = extent.merge(Extent(*ranges))
    return extent


#: How long the replay's store writes are held in one transaction at most [s] (other
#: writers of a SQLite store wait meanwhile; a process killed loses at most this much).
COMMIT_EVERY_S = 1.0


#: The engines :func:`replay` can run.
ENGINES = ("batch", "sample")


def _predictions_frame(batches: list[Any]) -> pd.DataFrame:
    """Batches of prediction tuples (or RecordBatches) as one frame of PREDICTION_COLUMNS."""
    import pandas as pd

    if any(not isinstance(b, list | tuple) for b in batches):
        import pyarrow as pa

        from busenergy.output import predictions_batch

        arrow = [b if isinstance(b, pa.RecordBatch) else predictions_batch(b) for b in batches]
        if arrow:
            frame: pd.DataFrame = pa.Table.from_batches(arrow).to_pandas()
            return frame
    flat = [p for b in batches for p in b]
    return pd.DataFrame(flat, columns=list(PREDICTION_COLUMNS))


def cut_trips(
    table: Telemetry,
    routes: RouteSet,
    route_id: str,
    settings: EngineSettings | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[list[TripRecord], Fleet]:
    """Complete trips of ``route_id`` in the table (or stream), cut by the route's geofences.

    Runs the same cleaner and detector as the engine, without estimation or storage.
    Holds every trip in memory: :func:`build_profile` uses :func:`each_trip` instead.
    """
    records: list[TripRecord] = []
    fleet = each_trip(table, routes, route_id, records.append, settings, progress)
    return records, fleet


def each_trip(
    table: Telemetry,
    routes: RouteSet,
    route_id: str,
    keep: Callable[[TripRecord], object],
    settings: EngineSettings | None = None,
    progress: Callable[[int, int], None] | None = None,
    seen: set[str] | None = None,
) -> Fleet:
    """Hand each complete trip of ``route_id`` to ``keep`` as it ends (one pass, streamed).

    The trip summaries are drained chunk by chunk (the route ids of every trip go into
    ``seen`` when given), so memory holds the trips in progress, not the run's.
    """
    routes.get(route_id)  # raises UnknownRouteError naming the known routes
    # offline: keep every sample, so the grid step is the mean sample spacing (SYSTEM.md 5.2)
    settings = settings or EngineSettings(learning=False, record_step_m=0.0, record_every_s=0.0)
    settings = replace(settings, learning=False, record_step_m=0.0, record_every_s=0.0)

    def on_record(record: TripRecord, summary: TripSummary) -> None:
        if summary.route_id == route_id and summary.status == "complete":
            keep(record)

    def ended(trips: list[TripSummary]) -> None:
        if seen is not None:
            seen.update(s.route_id for s in trips)

    fleet = Fleet(routes, None, settings, table.has_drivetrain, on_record=on_record)
    feed_stream(table, fleet, progress=progress, on_trips=ended)
    return fleet


def build_profile(
    table: Telemetry,
    routes: RouteSet,
    route_id: str,
    store: ProfileStore | None = None,
    grid_step_m: float | None = None,
    provenance: dict[str, Any] | None = None,
    settings: EngineSettings | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> BaseProfileResult:
    """Build the base reference profile of a route from the trips in ``table`` (or a stream).

    The profile is saved in ``store`` (when given) as the route's newest base profile.
    ``settings`` (optional) says how the telemetry is cleaned (``power_sampling``, gaps);
    the trips are cut without learning and with every sample kept. ``progress`` is called
    as progress(done_samples, total_samples) while they are cut.
    Raises :class:`ProfileError` when the data holds no usable trip of the route.

    Memory is bounded by the fleet and the grid, not by the data (issue 7 point 7): the
    trips are cut in one streamed pass and written to a temporary file as they end
    (:class:`~busenergy.profiles.spill.TripSpill`), keeping a few numbers per trip; the
    length outliers, the grid step and the length follow from those numbers; the trips
    are then read back one at a time into running sums
    (:func:`~busenergy.profiles.build_base_profile_streaming`). The result's
    ``trip_profiles`` is empty.
    """
    route = routes.get(route_id)
    seen: set[str] = set()
    with TripSpill() as spill:
        each_trip(table, routes, route_id, spill.add, settings, progress, seen)
        facts = spill.facts
        if not facts:
            raise ProfileError(
                f"no complete trip of route {route_id!r} found in the telemetry"
                + (f" (trips found of: {', '.join(sorted(seen))})" if seen else "")
                + "; check the routes file's geofences and that the files hold that route"
            )
        facts, outliers = _drop_length_outliers(facts)
        prov = {
            "source": "busenergy profile build",
            "trips": [f.trip_id for f in facts],
            "length_outliers": outliers,
            "vehicles": sorted({f.vehicle_id for f in facts}),
        }
        if provenance:
            prov.update(provenance)
        result = build_base_profile_streaming(
            facts,
            spill.records({f.key for f in facts}),
            route_id=route_id,
            unladen_mass_kg=route.reference_mass_kg,
            grid_step_m=grid_step_m,
            provenance=prov,
        )
        result = _with_context(result, facts, route)
    if store is not None:
        store.save_profile(result.profile)
    return result


def _with_context(
    result: BaseProfileResult, facts: list[TripFacts], route: Any
) -> BaseProfileResult:
    """The result with the route's context model in its profile's provenance (issue 12).

    Fitted from the facts of the trips the profile averaged (:mod:`busenergy.profiles.context`);
    ``provenance["context"]`` is what the engines read at each trip start.
    """
    skipped = {(s["vehicle_id"], s["trip_id"]) for s in result.skipped}
    used = [f for f in facts if f.key not in skipped and f.route_id == route.id]
    lk = result.profile.lookup()
    offset = route.extra.get("utc_offset_h", 0.0)
    model = fit_context(
        route.id,
        np.array([f.start_time_s for f in used]),
        np.array([f.ambient_c for f in used]),
        np.array([f.aux_power_w for f in used]),
        np.array([f.drive_kwh_kg for f in used]),
        np.array([f.duration_s for f in used]),
        utc_offset_h=float(offset) if isinstance(offset, int | float) else 0.0,
        base=(lk.duration_s, lk.aux_power_mean_w, lk.psi_drive_total_kwh_kg),
    )
    prov = dict(result.profile.provenance, context=model.to_dict())
    return dataclasses.replace(result, profile=dataclasses.replace(result.profile, provenance=prov))


#: Trips longer or shorter than the median trip by more than this fraction are not used
#: for a base profile (a diversion that merged trips, a short cut) [1].
LENGTH_OUTLIER_FRACTION = 0.15


def _drop_length_outliers(records: list[TripFacts]) -> tuple[list[TripFacts], list[str]]:
    """Split trips (their facts) into those near the median length and the ids of the others."""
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


def seed_interval(
    table: Any,
    routes: Any,
    route_id: str,
    store: Any,
    settings: Any = None,
    engine: str = "sample",
) -> int:
    """Seed a route's learned interval from training days (``profile build``): replay
    ``table`` through the engine on a scratch in-memory store holding only the route's
    newest base profile from ``store`` (learning on, as in service: the trips are scored
    as the engine would have scored them), and store the state it learned in ``store``
    (replacing the route's). Returns the number of trips learned from (0: nothing stored).
    """
    import json

    from busenergy.store.memory import MemoryStore

    base = store.load_profile(route_id, "base")
    if base is None:
        return 0
    scratch = MemoryStore()
    scratch.save_profile(base)
    run_settings = replace(
        settings if settings is not None else EngineSettings(), learning=True,
        interval_learned=True,
    )  # fmt: skip
    replay(
        table, routes, scratch, run_settings, keep_predictions=False, keep_trips=False,
        engine=engine,
    )  # fmt: skip
    text = scratch.load_interval_state(route_id)
    if text is None:
        return 0
    store.save_interval_state(route_id, text)
    return int(json.loads(json.loads(text)["body"])["trips_seen"])
