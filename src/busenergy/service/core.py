"""The fleet service's core: batches in, per-vehicle engines, predictions and trips out.

:class:`FleetService` knows no socket, broker or HTTP: transports hand it decoded
:class:`~busenergy.records.TelemetryBatch` objects (``submit``) or report bad messages
(``reject``); it orders them per vehicle (:mod:`busenergy.service.ingest`), feeds every
sample through that vehicle's :class:`~busenergy.engine.VehicleEngine` (the very
engine and :class:`~busenergy.engine.Fleet` that ``busenergy replay`` runs), keeps each
vehicle's latest state, publishes predictions and trip events on its
:class:`~busenergy.service.hub.EventHub` and to its listeners (broker publishers), and
counts everything in :class:`~busenergy.service.metrics.ServiceMetrics`.

Everything runs on one event loop; the clock is injected (STYLE.md "Services").
"""

from __future__ import annotations

import logging
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

from busenergy.engine import EngineSettings, Fleet, VehicleEngine
from busenergy.errors import BusEnergyError
from busenergy.records import (
    PREDICTION_COLUMNS,
    Prediction,
    ProfileStore,
    Sample,
    TelemetryBatch,
    TripSummary,
)
from busenergy.routes.config import RouteSet
from busenergy.service.hub import EventHub
from busenergy.service.ingest import OrderSettings, Outcome, Sequencer
from busenergy.service.metrics import ServiceMetrics

log = logging.getLogger("busenergy.service")

#: Vehicle states of the API.
STATES: tuple[str, ...] = ("idle", "on_trip")


@dataclass(frozen=True)
class ServiceSettings:
    """Settings of the fleet service, validated once at start-up.

    Attributes
    ----------
    order : OrderSettings
        Per-vehicle reorder window.
    stale_after_s : float
        A vehicle silent for longer is shown stale [s].
    ring_size : int
        Events kept for stream resumption [1].
    subscriber_queue : int
        Events a stream client may have waiting before it is dropped as too slow [1].
    set_aside_kept : int
        Late batches kept in memory for inspection (all are counted) [1].
    """

    order: OrderSettings = field(default_factory=OrderSettings)
    stale_after_s: float = 5.0
    ring_size: int = 20_000
    subscriber_queue: int = 5_000
    set_aside_kept: int = 1_000

    def __post_init__(self) -> None:
        if not self.stale_after_s > 0.0:
            raise ValueError(f"stale_after_s must be > 0 s, got {self.stale_after_s}")
        for name in ("ring_size", "subscriber_queue", "set_aside_kept"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")


class Listener(Protocol):
    """What a broker publisher implements to receive the service's outputs."""

    def on_predictions(self, vehicle_id: str, predictions: list[Prediction]) -> None: ...

    def on_trip(self, summary: TripSummary) -> None: ...


@dataclass(frozen=True)
class VehicleStatus:
    """A vehicle as the API shows it.

    Attributes
    ----------
    vehicle_id, route_id, trip : str
        The bus, its route (of the trip, else as scheduled), its running trip (``""``).
    state : str
        ``idle`` or ``on_trip``.
    last_seen : float
        Wall-clock time its last batch arrived (UNIX epoch) [s].
    stale : bool
        Silent for longer than the service's ``stale_after_s``.
    sample : Sample or None
        Its latest sample.
    prediction : Prediction or None
        Its latest prediction of the running trip (None when idle).
    """

    vehicle_id: str
    route_id: str
    trip: str
    state: str
    last_seen: float
    stale: bool
    sample: Sample | None
    prediction: Prediction | None

    def to_dict(self) -> dict[str, Any]:
        """The API's vehicle object: identity, state, position, then prediction fields."""
        s = self.sample
        out: dict[str, Any] = {
            "vehicle_id": self.vehicle_id,
            "route_id": self.route_id,
            "trip": self.trip,
            "state": self.state,
            "last_seen": self.last_seen,
            "stale": self.stale,
            "sample_time": s.time if s else math.nan,
            "lat": s.lat if s else math.nan,
            "lon": s.lon if s else math.nan,
            "heading": s.heading if s else math.nan,
            "speed": s.speed if s else math.nan,
            "soc": s.soc if s else math.nan,
        }
        p = self.prediction
        for name in PREDICTION_COLUMNS:
            if name not in out:
                out[name] = getattr(p, name) if p is not None else None
        return out


class _Vehicle:
    __slots__ = ("engine", "sequencer", "last_seen", "last_sample", "latest", "route_id")

    def __init__(self, engine: VehicleEngine, sequencer: Sequencer) -> None:
        self.engine = engine
        self.sequencer = sequencer
        self.last_seen = math.nan
        self.last_sample: Sample | None = None
        self.latest: Prediction | None = None
        self.route_id = ""


class FleetService:
    """One engine per vehicle behind an ordered, idempotent ingest.

    Parameters
    ----------
    routes : RouteSet
        Known routes.
    store : ProfileStore
        Profiles and trips (SQLite, PostgreSQL or memory).
    engine_settings : EngineSettings, optional
        The engines' settings (those of ``replay`` by default).
    settings : ServiceSettings, optional
        The service's own settings.
    clock : callable, optional
        Wall clock [s] (``time.time``); injected in tests.
    """

    def __init__(
        self,
        routes: RouteSet,
        store: ProfileStore,
        engine_settings: EngineSettings | None = None,
        settings: ServiceSettings | None = None,
        clock: Callable[[], float] = time.time,
    ) -> None:
        self.routes = routes
        self.store = store
        self.settings = settings or ServiceSettings()
        self.clock = clock
        self.fleet = Fleet(routes, store, engine_settings or EngineSettings())
        self.hub = EventHub(self.settings.ring_size, self.settings.subscriber_queue)
        self.metrics = ServiceMetrics(self._ages)
        self.listeners: list[Listener] = []
        self.set_aside: deque[TelemetryBatch] = deque(maxlen=self.settings.set_aside_kept)
        self.started_at = clock()
        self.stopped = False
        self._vehicles: dict[str, _Vehicle] = {}
        # arrival times of batches held for reordering, until they are processed
        self._arrived: dict[tuple[str, str, int], float] = {}
        self._received = 0
        self._processed = 0
        self._counts: dict[str, int] = {o.value: 0 for o in Outcome}
        self._bad = 0
        self._errors = 0

    # ------------------------------------------------------------------ ingest
    def submit(self, batch: TelemetryBatch, transport: str = "http") -> Outcome:
        """Take one decoded batch; process it (and any it unblocks) in per-vehicle order."""
        if self.stopped:
            raise BusEnergyError("the service is stopping; no more telemetry is taken")
        now = self.clock()
        n = len(batch.samples)
        self._received += n
        self.metrics.samples_received.inc(n)
        veh = self._vehicles.get(batch.vehicle_id)
        if veh is None:
            veh = self._new_vehicle(batch)
        veh.last_seen = now
        outcome, ready = veh.sequencer.offer(batch, now)
        self._counts[outcome.value] += 1
        self.metrics.batches.labels(outcome.value).inc()
        if outcome is Outcome.BUFFERED:  # its wait in the reorder buffer counts as lag
            self._arrived[(batch.vehicle_id, batch.boot_id, batch.seq)] = now
        if outcome is Outcome.LATE:
            self.set_aside.append(batch)
            log.warning(
                "late batch set aside: vehicle %s boot %s seq %d (%s), %d samples",
                batch.vehicle_id,
                batch.boot_id,
                batch.seq,
                transport,
                n,
            )
        elif outcome is Outcome.DUPLICATE:
            log.debug("duplicate batch ignored: vehicle %s seq %d", batch.vehicle_id, batch.seq)
        for b in ready:
            self._process(veh, b, now)
        return outcome

    def reject(self, transport: str, reason: str) -> None:
        """Count and log a message that could not be decoded (it is dropped)."""
        self._bad += 1
        self.metrics.bad_messages.labels(transport).inc()
        log.warning("bad message dropped (%s): %s", transport, reason)

    def tick(self) -> None:
        """Periodic work (about once a second): release reorder buffers that waited too long."""
        now = self.clock()
        for veh in self._vehicles.values():
            if veh.sequencer.held:
                skipped = veh.sequencer.skipped_total
                ready = veh.sequencer.expire(now)
                if ready:
                    self.metrics.skipped_batches.inc(veh.sequencer.skipped_total - skipped)
                    log.warning(
                        "vehicle %s: gave up waiting for %d missing batch(es)",
                        veh.engine.vehicle_id,
                        veh.sequencer.skipped_total - skipped,
                    )
                for b in ready:
                    self._process(veh, b, now)
        self._update_gauges(now)

    def _new_vehicle(self, batch: TelemetryBatch) -> _Vehicle:
        engine = self.fleet.engine(batch.vehicle_id, has_drivetrain=batch.has_drivetrain)
        veh = _Vehicle(engine, Sequencer(self.settings.order))
        self._vehicles[batch.vehicle_id] = veh
        log.info(
            "new vehicle %s%s",
            batch.vehicle_id,
            "" if batch.has_drivetrain else " (battery only: no drive-train columns)",
        )
        return veh

    def _process(self, veh: _Vehicle, batch: TelemetryBatch, now: float) -> None:
        samples = batch.samples
        if not samples:
            return
        eng = veh.engine
        step = eng.step
        preds: list[Prediction] = []
        i = 0
        n = len(samples)
        while i < n:
            try:
                while i < n:
                    s = samples[i]
                    i += 1
                    p = step(
                        s.time,
                        s.lat,
                        s.lon,
                        s.heading,
                        s.speed,
                        s.distance,
                        s.battery_voltage,
                        s.battery_current,
                        s.drive_voltage,
                        s.drive_current,
                        s.route_id,
                        s.ambient_temperature,
                        s.bellow_front,
                        s.bellow_rear,
                        s.bellow_middle,
                    )
                    if p is not None:
                        preds.append(p)
            except BusEnergyError as exc:  # the store failed while a trip was stored
                self._errors += 1
                log.error("vehicle %s: %s", eng.vehicle_id, exc)
        self._processed += n
        self.metrics.samples_processed.inc(n)
        arrived = self._arrived.pop((batch.vehicle_id, batch.boot_id, batch.seq), now)
        self.metrics.ingest_lag.observe(max(0.0, self.clock() - arrived))
        veh.last_sample = samples[-1]
        veh.route_id = samples[-1].route_id
        if preds:
            veh.latest = preds[-1]
            self.metrics.predictions.inc(len(preds))
            self.hub.publish_many("prediction", preds)
            for lst in self.listeners:
                lst.on_predictions(eng.vehicle_id, preds)
        if eng.trip is None:
            veh.latest = None
        if eng.completed:
            self._trips_done(eng)

    def _trips_done(self, eng: VehicleEngine) -> None:
        done = list(eng.completed)
        eng.completed.clear()
        for summary in done:
            self.metrics.trips.labels(summary.status).inc()
            log.info(
                "trip %s %s: vehicle %s, %.0f m, %.3f kWh measured, %.3f kWh projected%s",
                summary.trip,
                summary.status,
                summary.vehicle_id,
                summary.distance_m,
                summary.measured_kwh,
                summary.final_projected_kwh,
                f" [{summary.flags}]" if summary.flags else "",
            )
            self.hub.publish("trip", summary)
            for lst in self.listeners:
                lst.on_trip(summary)

    # ------------------------------------------------------------------ queries
    def vehicles(self) -> list[VehicleStatus]:
        """Every known vehicle's status, by vehicle id."""
        now = self.clock()
        return [self._status(vid, v, now) for vid, v in sorted(self._vehicles.items())]

    def vehicle(self, vehicle_id: str) -> VehicleStatus | None:
        """One vehicle's status, None when unknown."""
        v = self._vehicles.get(vehicle_id)
        return None if v is None else self._status(vehicle_id, v, self.clock())

    def _status(self, vid: str, v: _Vehicle, now: float) -> VehicleStatus:
        trip = v.engine.trip
        return VehicleStatus(
            vehicle_id=vid,
            route_id=trip.route.id if trip is not None else v.route_id,
            trip=trip.trip_id if trip is not None else "",
            state="on_trip" if trip is not None else "idle",
            last_seen=v.last_seen,
            stale=not now - v.last_seen <= self.settings.stale_after_s,
            sample=v.last_sample,
            prediction=v.latest if trip is not None else None,
        )

    def trips(
        self,
        vehicle_id: str | None = None,
        route_id: str | None = None,
        status: str | None = None,
    ) -> list[TripSummary]:
        """Stored trips (all the store holds, this run's and earlier), filtered."""
        lister = getattr(self.store, "list_trips", None)
        if lister is not None:
            found: list[TripSummary] = lister(route_id)
        else:
            found = list(getattr(self.store, "trips", []))
        return [
            t
            for t in found
            if (vehicle_id is None or t.vehicle_id == vehicle_id)
            and (route_id is None or t.route_id == route_id)
            and (status is None or t.status == status)
        ]

    def health(self) -> dict[str, Any]:
        """The ``/healthz`` document."""
        now = self.clock()
        states = self._state_counts(now)
        return {
            "status": "stopping" if self.stopped else "ok",
            "samples_received": self._received,
            "samples_processed": self._processed,
            "vehicles": len(self._vehicles),
            "vehicles_on_trip": states["on_trip"],
            "vehicles_stale": states["stale"],
            "batches": dict(self._counts),
            "bad_messages": self._bad,
            "store_errors": self._errors,
            "uptime_s": now - self.started_at,
            "last_event_id": self.hub.last_id,
        }

    def counters(self) -> dict[str, int]:
        """The engines' cleaning counters summed over vehicles (as ``replay`` prints)."""
        return self.fleet.counters()

    def _ages(self) -> dict[str, float]:
        now = self.clock()
        return {vid: now - v.last_seen for vid, v in self._vehicles.items()}

    def _state_counts(self, now: float) -> dict[str, int]:
        counts = {"idle": 0, "on_trip": 0, "stale": 0}
        for v in self._vehicles.values():
            counts["on_trip" if v.engine.trip is not None else "idle"] += 1
            if not now - v.last_seen <= self.settings.stale_after_s:
                counts["stale"] += 1
        return counts

    def _update_gauges(self, now: float) -> None:
        for state, n in self._state_counts(now).items():
            self.metrics.vehicles.labels(state).set(n)
        self.metrics.stream_clients.set(len(self.hub.subscriptions))

    # ------------------------------------------------------------------ shutdown
    def stop(self) -> list[TripSummary]:
        """Stop taking telemetry; release buffers, store running trips, end the streams.

        Trips still running are stored as ``abandoned`` with the flag ``stream_ended``
        (their data so far is kept; nothing is half-written). Returns the trips so ended.
        """
        if self.stopped:
            return []
        now = self.clock()
        for veh in self._vehicles.values():
            for b in veh.sequencer.expire(math.inf):
                self._process(veh, b, now)
        self.stopped = True
        ended: list[TripSummary] = []
        for veh in self._vehicles.values():
            eng = veh.engine
            running = eng.trip is not None
            try:
                eng.finish()
            except BusEnergyError as exc:
                self._errors += 1
                log.error("vehicle %s: trip not stored at shutdown: %s", eng.vehicle_id, exc)
            if running:
                ended.extend(eng.completed)
            self._trips_done(eng)
            veh.latest = None
        self.hub.close()
        return ended
