"""The live service's planning hook: block SoC forecasts, re-scheduling alerts, energy maps.

:class:`PlanningMonitor` is one more :class:`~busenergy.service.core.Listener` of the fleet
service: it sees every vehicle's predictions and finished trips, follows where each bus is
in its block (the schedule's leg its running trip matches, the legs it finished), and
re-forecasts the block (:func:`busenergy.planning.forecast_block`) from the bus's latest
SoC sample

- when a trip starts or ends, and
- at most once per ``recompute_s`` of sample time while a trip runs.

When a forecast first has a leg ending below the reserve (or that leg changes), or no longer
has one, it publishes an :class:`~busenergy.planning.Alert` once: as an ``alert`` event on
the event hub (the SSE stream) and to every listener with an ``on_alert`` method (the NATS
and MQTT transports: ``busenergy.alerts.<vehicle_id>``, ``busenergy/alerts/<vehicle_id>``,
JSON). The API reads :func:`monitor_for` (``GET /api/vehicles/{id}/plan``,
``GET /api/alerts``).

Also here, for the API and the CLI: the route line an energy map is drawn on
(:func:`route_polyline`) and the map of a route's active profile (:func:`route_energy_map`).
"""

from __future__ import annotations

import logging
import math
import weakref
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from fastapi import FastAPI, HTTPException, Query
from fastapi.responses import Response
from starlette.concurrency import run_in_threadpool

from busenergy.errors import BusEnergyError, InputError, ProfileError
from busenergy.planning import (
    Alert,
    Block,
    BlockForecast,
    PlanSettings,
    RouteBasis,
    RunningTrip,
    alert_change,
    block_of_vehicle,
    day_factor,
    forecast_block,
    read_schedule,
    soc_capacity_kwh,
    trip_spread,
)
from busenergy.profiles.energy_map import DEFAULT_SEGMENT_M, energy_map, energy_map_geojson
from busenergy.profiles.profile import RouteProfile
from busenergy.records import Prediction, ProfileStore, TripSummary, choose_profile
from busenergy.routes.config import Route, RouteSet
from busenergy.service.core import FleetService

log = logging.getLogger("busenergy.service.planning")

#: Battery capacity of the simulator's bus types, used when the routes file names a
#: ``bus_type`` but no ``battery_capacity_kwh`` (busenergy.sim.vehicles) [kWh].
BUS_TYPE_CAPACITY_KWH: dict[str, float] = {"18m": 350.0, "12m": 240.0}
#: Finished trips this recent say what the bus does today (energy factor) [s].
DAY_S: float = 12 * 3600.0
#: Alerts kept for ``GET /api/alerts`` (raised and cleared, newest last) [1].
ALERT_HISTORY: int = 1000


def capacity_of(routes: RouteSet, route_ids: Sequence[str] = ()) -> float | None:
    """Battery capacity from the routes file: ``battery_capacity_kwh`` of a route (the
    given ones first), else the capacity of its ``bus_type``; None when none says [kWh]."""
    ordered = [r for r in routes if r.id in route_ids] + [r for r in routes]
    for r in ordered:
        v = r.extra.get("battery_capacity_kwh")
        if isinstance(v, int | float) and v > 0:
            return float(v)
    for r in ordered:
        bt = r.extra.get("bus_type")
        if isinstance(bt, str) and bt in BUS_TYPE_CAPACITY_KWH:
            return BUS_TYPE_CAPACITY_KWH[bt]
    return None


# ---------------------------------------------------------------- energy maps
def route_polyline(route: Route) -> tuple[np.ndarray, np.ndarray, str]:
    """The line of ``route`` from start to stop: (lat, lon, source) [deg].

    The routes file's optional ``polyline`` key (a list of ``[lat, lon]`` pairs), else the
    simulator's built-in polyline when the route is one of them and starts at its start
    zone (as the display draws it), else the straight line between the zones.
    """
    line = route.extra.get("polyline")
    if isinstance(line, list) and len(line) >= 2:
        try:
            arr = np.asarray(line, dtype=np.float64)
        except (TypeError, ValueError):
            arr = np.zeros((0, 2))
        if arr.ndim == 2 and arr.shape[1] == 2 and np.all(np.isfinite(arr)):
            return arr[:, 0], arr[:, 1], "routes_file"
        log.warning("route %s: polyline is not a list of [lat, lon] pairs; ignored", route.id)
    from busenergy.web.routes import builtin_line

    found = builtin_line(route)
    if found is not None:
        coords = np.asarray(found["coordinates"], dtype=np.float64)
        return coords[:, 1], coords[:, 0], "builtin"
    return (
        np.array([route.start.lat, route.stop.lat]),
        np.array([route.start.lon, route.stop.lon]),
        "zones",
    )


def active_profile(store: Any, route_id: str) -> tuple[RouteProfile, int | None]:
    """The profile a new trip of the route uses and its store id (None when the store has
    no ids); :class:`ProfileError` when the route has none."""
    getter = getattr(store, "active_profile", None)
    if getter is not None:
        active = getter(route_id)
        if active is not None:
            return active.profile, int(active.profile_id)
    else:
        choice, _ = choose_profile(lambda kind: store.load_profile(route_id, kind), route_id)
        if choice is not None:
            return choice.profile, None
    raise ProfileError(
        f"route {route_id!r} has no profile yet; build one with 'busenergy profile build' "
        "(or 'busenergy profile prior')"
    )


def route_energy_map(
    routes: RouteSet,
    store: Any,
    route_id: str,
    segment_m: float = DEFAULT_SEGMENT_M,
    mass_kg: float | None = None,
) -> dict[str, Any]:
    """The GeoJSON energy map of a route's active profile, at its reference mass by default
    (the mass the engine's normative estimate is for, issue 12 point 1).

    Raises :class:`~busenergy.errors.UnknownRouteError` (naming the known routes) and
    :class:`ProfileError` (no or no usable profile).
    """
    route = routes.get(route_id)
    profile, version = active_profile(store, route_id)
    emap = energy_map(
        profile, profile.mass_kg if mass_kg is None else mass_kg, segment_m, version
    )
    lat, lon, source = route_polyline(route)
    return energy_map_geojson(emap, lat, lon, source)


# ---------------------------------------------------------------- the monitor
@dataclass
class _Progress:
    """Where one bus is in its block."""

    block: Block
    done: int = -1  # index of the last leg finished
    trip: str = ""  # running trip id
    running: int | None = None  # index of the leg it matches
    trip_start_s: float = math.nan
    latest: Prediction | None = None
    last_forecast_s: float = -math.inf
    forecast: BlockForecast | None = None
    alert: Alert | None = None
    flags: set[str] = field(default_factory=set)
    soc_at_start: float = math.nan  # SoC when the running trip started
    trip_kwh: list[float] = field(default_factory=list)  # finished trips' measured energy
    trip_soc_drop: list[float] = field(default_factory=list)  # and their SoC drop
    trip_normative: list[float] = field(default_factory=list)  # and normative energy
    trip_end_s: list[float] = field(default_factory=list)  # and when they ended


_MONITORS: weakref.WeakKeyDictionary[FleetService, PlanningMonitor] = weakref.WeakKeyDictionary()


def monitor_for(service: FleetService) -> PlanningMonitor | None:
    """The planning monitor attached to ``service``; None when it runs without a schedule."""
    return _MONITORS.get(service)


class PlanningMonitor:
    """Block forecasts and re-scheduling alerts of the service's buses.

    Parameters
    ----------
    service : FleetService
        The service (the monitor adds itself to its listeners).
    blocks : sequence of Block
        The schedule; a bus is followed when a block names its vehicle id.
    settings : PlanSettings
        Capacity, reserve, deadhead and layover energy, band.
    recompute_s : float
        Sample time between forecasts while a trip runs [s].
    learn_capacity : bool
        Convert kWh to SoC with what each bus's finished trips show (measured kWh per
        percent of SoC drop, :func:`~busenergy.planning.soc_capacity_kwh`) once they add
        up to 2 % of SoC; ``settings.capacity_kwh`` until then. (The planned legs are also
        scaled by its trips' measured over normative energy of the last 12 h,
        :meth:`energy_factor`.)
    """

    def __init__(
        self,
        service: FleetService,
        blocks: Sequence[Block],
        settings: PlanSettings,
        recompute_s: float = 30.0,
        learn_capacity: bool = True,
    ) -> None:
        if not (math.isfinite(recompute_s) and recompute_s >= 0):
            raise ValueError(f"recompute_s must be >= 0 s, got {recompute_s}")
        self.service = service
        self.blocks = tuple(blocks)
        self.settings = settings
        self.recompute_s = recompute_s
        self.learn_capacity = learn_capacity
        self.alerts: list[Alert] = []
        self._progress: dict[str, _Progress] = {}
        self._bases: dict[str, RouteBasis | None] = {}
        service.listeners.append(self)
        _MONITORS[service] = self

    # ------------------------------------------------------------ listener calls
    def on_predictions(self, vehicle_id: str, predictions: list[Prediction]) -> None:
        """Follow the running trip; re-forecast on a new trip or every ``recompute_s``."""
        prog = self._follow(vehicle_id, predictions[-1].time)
        if prog is None:
            return
        p = predictions[-1]
        new_trip = p.trip != prog.trip
        if new_trip:
            prog.trip = p.trip
            prog.trip_start_s = predictions[0].time
            prog.running = prog.block.locate(p.route_id, prog.trip_start_s, prog.done)
            prog.soc_at_start = self._soc(vehicle_id)
        prog.latest = p
        if new_trip or p.time - prog.last_forecast_s >= self.recompute_s:
            self._forecast(vehicle_id, prog, p.time)

    def on_trip(self, summary: TripSummary) -> None:
        """A trip ended: the leg it matched is done; refresh that route's spread; re-forecast."""
        prog = self._follow(summary.vehicle_id, summary.end_time)
        self._bases.pop(summary.route_id, None)  # its profile and spread may have changed
        if prog is None:
            return
        idx = prog.running
        if idx is None or prog.trip != summary.trip:
            idx = prog.block.locate(summary.route_id, summary.start_time, prog.done)
        if idx is not None:
            prog.done = max(prog.done, idx)
        if summary.status == "complete" and summary.trip == prog.trip:
            prog.trip_kwh.append(summary.measured_kwh)
            prog.trip_soc_drop.append(prog.soc_at_start - self._soc(summary.vehicle_id))
            prog.trip_normative.append(summary.normative_kwh)
            prog.trip_end_s.append(summary.end_time)
        prog.trip, prog.running, prog.latest = "", None, None
        self._forecast(summary.vehicle_id, prog, summary.end_time)

    # ------------------------------------------------------------ queries
    def plan(self, vehicle_id: str) -> BlockForecast | None:
        """A fresh forecast of the bus's block (None when no block names it)."""
        prog = self._follow(vehicle_id, None)
        if prog is None:
            return None
        status = self.service.vehicle(vehicle_id)
        now = status.sample.time if status is not None and status.sample is not None else None
        return self._forecast(vehicle_id, prog, now, publish=False)

    def block(self, vehicle_id: str) -> Block | None:
        """The block the bus is followed on."""
        prog = self._follow(vehicle_id, None)
        return None if prog is None else prog.block

    def active_alerts(self) -> list[Alert]:
        """The raised alerts not cleared since, by vehicle."""
        return [
            p.alert
            for _, p in sorted(self._progress.items())
            if p.alert is not None and p.alert.state == "raised"
        ]

    # ------------------------------------------------------------ internals
    def _follow(self, vehicle_id: str, now_s: float | None) -> _Progress | None:
        prog = self._progress.get(vehicle_id)
        if prog is None:
            block = block_of_vehicle(self.blocks, vehicle_id, now_s)
            if block is None:
                return None
            prog = _Progress(block)
            if now_s is not None:  # legs planned to have arrived already count as done
                prog.done = sum(1 for leg in block.legs if leg.arrival_s < now_s) - 1
            self._progress[vehicle_id] = prog
        return prog

    def _soc(self, vehicle_id: str) -> float:
        status = self.service.vehicle(vehicle_id)
        sample = status.sample if status is not None else None
        return sample.soc if sample is not None else math.nan

    def capacity_kwh(self, vehicle_id: str) -> tuple[float, str]:
        """The battery energy per 100 % SoC the bus's forecasts use, and where it comes
        from (``learned`` from its trips, or ``configured``) [kWh]."""
        prog = self._progress.get(vehicle_id)
        if self.learn_capacity and prog is not None:
            learned = soc_capacity_kwh(prog.trip_kwh, prog.trip_soc_drop)
            if learned is not None:
                return learned, "learned"
        return self.settings.capacity_kwh, "configured"

    def energy_factor(self, vehicle_id: str, now_s: float) -> float:
        """Measured over normative energy of the bus's trips of the last ``DAY_S``, shrunk
        towards 1 (:func:`~busenergy.planning.day_factor`) [1]."""
        prog = self._progress.get(vehicle_id)
        if prog is None:
            return 1.0
        recent = [i for i, t in enumerate(prog.trip_end_s) if now_s - t <= DAY_S]
        return day_factor(
            [prog.trip_kwh[i] for i in recent], [prog.trip_normative[i] for i in recent]
        )

    def _basis(self, route_id: str) -> RouteBasis | None:
        if route_id in self._bases:
            return self._bases[route_id]
        basis: RouteBasis | None = None
        try:
            self.service.routes.get(route_id)  # an unknown route raises
            store: ProfileStore = self.service.store
            profile, _ = active_profile(store, route_id)
            spread = trip_spread(self.service.trips(route_id=route_id), route_id, self.settings)
            basis = RouteBasis(profile, profile.mass_kg, spread)
        except BusEnergyError as exc:
            log.warning("planning: route %s cannot be forecast: %s", route_id, exc)
        self._bases[route_id] = basis
        return basis

    def _forecast(
        self, vehicle_id: str, prog: _Progress, now_s: float | None, publish: bool = True
    ) -> BlockForecast | None:
        status = self.service.vehicle(vehicle_id)
        sample = status.sample if status is not None else None
        soc = sample.soc if sample is not None else math.nan
        if now_s is None:
            now_s = sample.time if sample is not None else math.nan
        if not (math.isfinite(soc) and 0.0 <= soc <= 100.0):
            prog.flags.add("no_soc")
            return None
        prog.flags.discard("no_soc")
        routes = {leg.route_id for leg in prog.block.legs if leg.is_trip}
        bases = {rid: b for rid in routes if (b := self._basis(rid)) is not None}
        running = None
        start = prog.done + 1
        if prog.latest is not None and prog.running is not None:
            running = RunningTrip.from_prediction(prog.latest, prog.trip_start_s)
            start = prog.running
        capacity, _ = self.capacity_kwh(vehicle_id)
        settings = replace(self.settings, capacity_kwh=capacity)
        try:
            fc = forecast_block(
                prog.block,
                soc,
                now_s,
                bases,
                settings,
                min(start, len(prog.block.legs)),
                running,
                self.energy_factor(vehicle_id, now_s),
            )
        except BusEnergyError as exc:
            log.warning("planning: vehicle %s not forecast: %s", vehicle_id, exc)
            return None
        if not publish:
            return fc
        prog.forecast = fc
        prog.last_forecast_s = now_s
        change = alert_change(fc, prog.alert)
        if change is not None:
            prog.alert = change
            self._publish(change)
        return fc

    def _publish(self, alert: Alert) -> None:
        self.alerts.append(alert)
        del self.alerts[:-ALERT_HISTORY]
        log.warning("planning alert: %s", alert.message)
        self.service.hub.publish("alert", alert)
        for lst in self.service.listeners:
            send = getattr(lst, "on_alert", None)
            if send is not None and lst is not self:
                try:
                    send(alert)
                except Exception:  # one failing publisher must not stop the others
                    log.exception("publishing alert on %r failed", lst)


def start_planning(
    service: FleetService,
    schedule: str | Path,
    reserve_pct: float = 20.0,
    capacity_kwh: float | None = None,
    recompute_s: float = 30.0,
) -> PlanningMonitor:
    """Read the schedule and attach a :class:`PlanningMonitor` to ``service``.

    Raises :class:`~busenergy.errors.ScheduleError` for a bad schedule and
    :class:`~busenergy.errors.InputError` when no battery capacity is known.
    """
    blocks = read_schedule(schedule)
    unknown = sorted(
        {leg.route_id for b in blocks for leg in b.legs if leg.is_trip} - set(service.routes.ids)
    )
    if unknown:
        log.warning(
            "schedule %s names routes the routes file does not hold: %s (their legs are "
            "flagged no_profile)",
            schedule,
            ", ".join(unknown),
        )
    if capacity_kwh is None:
        used = sorted({leg.route_id for b in blocks for leg in b.legs if leg.is_trip})
        capacity_kwh = capacity_of(service.routes, used)
    if capacity_kwh is None:
        raise InputError(
            "no battery capacity known for the block forecasts: give --capacity-kwh or "
            "battery_capacity_kwh (or bus_type) in the routes file"
        )
    settings = PlanSettings(capacity_kwh=capacity_kwh, reserve_pct=reserve_pct)
    monitor = PlanningMonitor(service, blocks, settings, recompute_s)
    log.info(
        "planning: %d blocks from %s, reserve %g %%, battery %g kWh",
        len(blocks),
        schedule,
        reserve_pct,
        capacity_kwh,
    )
    return monitor


# ---------------------------------------------------------------- HTTP endpoints
def add_planning_routes(app: FastAPI, service: FleetService) -> None:
    """``GET /api/vehicles/{id}/plan``, ``GET /api/alerts`` and
    ``GET /api/routes/{route_id}/energy-map`` on the service's FastAPI app."""
    from busenergy.errors import UnknownRouteError
    from busenergy.service.stream import dumps

    def _json(content: Any) -> Response:
        return Response(dumps(content), media_type="application/json")

    def _monitor() -> PlanningMonitor:
        m = monitor_for(service)
        if m is None:
            raise HTTPException(
                404, "the service runs without a schedule; start it with --schedule FILE.csv"
            )
        return m

    from busenergy.service.schemas import ErrorModel

    def _errors(**codes: str) -> dict[int | str, dict[str, Any]]:
        return {int(c[1:]): {"model": ErrorModel, "description": d} for c, d in codes.items()}

    @app.get(
        "/api/vehicles/{vehicle_id}/plan",
        tags=["planning"],
        responses=_errors(
            c404="No schedule, or no block of the schedule names the vehicle.",
            c409="The vehicle has sent no state of charge yet.",
        ),
    )
    async def vehicle_plan(vehicle_id: str) -> Response:
        """SoC predicted at the end of each remaining leg of the bus's block."""
        m = _monitor()
        if m.block(vehicle_id) is None:
            raise HTTPException(404, f"no block of the schedule names vehicle {vehicle_id!r}")
        fc = m.plan(vehicle_id)
        if fc is None:
            raise HTTPException(
                409,
                f"vehicle {vehicle_id!r} has sent no state of charge yet (telemetry column "
                "'soc'); its block cannot be forecast",
            )
        body = fc.to_dict()
        body["capacity_source"] = m.capacity_kwh(vehicle_id)[1]
        return _json(body)

    @app.get("/api/alerts", tags=["planning"])
    async def alerts(
        history: bool = Query(False, description="Every alert published (raised and cleared)."),
    ) -> Response:
        """Re-scheduling alerts: the raised ones not cleared since (or the whole history)."""
        m = monitor_for(service)
        if m is None:
            return _json([])
        found = m.alerts if history else m.active_alerts()
        return _json([a.to_dict() for a in found])

    @app.get(
        "/api/routes/{route_id}/energy-map",
        tags=["planning"],
        responses=_errors(
            c400="A segment length out of range.",
            c404="Unknown route, or no profile of the route yet.",
        ),
    )
    async def route_map(
        route_id: str,
        segment_m: float = Query(DEFAULT_SEGMENT_M, description="Segment length [m]."),
    ) -> Response:
        """GeoJSON of the route's reference energy per segment (kWh/km)."""
        try:
            doc = await run_in_threadpool(
                route_energy_map, service.routes, service.store, route_id, segment_m
            )
        except UnknownRouteError as exc:
            raise HTTPException(404, str(exc)) from None
        except ProfileError as exc:
            code = 400 if "segment length" in str(exc) else 404
            raise HTTPException(code, str(exc)) from None
        return Response(dumps(doc), media_type="application/geo+json")
