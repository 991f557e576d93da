"""The display's own read-only endpoints, and the page served at ``/``.

The contract's API (:mod:`busenergy.service.api`) gives the buses' latest state, the
stored trips and the live stream. The page also needs, beyond that:

=============================================  ============================================
endpoint                                       returns
=============================================  ============================================
``GET /api/checks``                            the system checks (bits of ``checks``):
                                               name, bit, label, what a pass and what a
                                               failure means
``GET /api/routes``                            every route: name, mass, zones, its stored
                                               profiles' metadata, buses on it, trip count
``GET /api/routes/{route_id}``                 one route: base and updated profiles (RCI,
                                               aux power and time over distance, binned to
                                               at most ``points`` points), trip count, age,
                                               and the errors of its past trips (offline,
                                               final, forecast at 50 % and 90 %)
``GET /api/routes/{route_id}/geometry``        GeoJSON: the route line and stops (when the
                                               route is one of the simulator's built-in
                                               routes), the start/stop zones, recent tracks
``GET /api/vehicles/{vehicle_id}/trace``       the running trip's prediction history over
                                               distance and the bus's track (for the chart
                                               and the map when a page opens mid-trip)
``GET /api/trips/{trip}/replay``               a finished trip: its summary, its recorded
                                               predictions over distance (trips of this
                                               service run), its stored trip profile's
                                               energy over distance, and the reference
=============================================  ============================================

Where the geometry comes from: the routes file holds only the start and stop zones. The
simulator's built-in routes (``busenergy.sim``) have full polylines; a route whose id is one
of them and whose start zone lies on that polyline's start gets its line and stops. Every
other route is drawn as its zones plus the tracks the buses drove on it during this
service run (:class:`~busenergy.web.recorder.TraceRecorder`).

Everything runs on the service's event loop (``async def``), except loading a built-in
geometry, which runs once per route in a worker thread (it touches no service state).
"""

from __future__ import annotations

import functools
import math
import time
import weakref
from importlib import resources
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import numpy.typing as npt
from fastapi import APIRouter, FastAPI, HTTPException, Query
from fastapi.responses import FileResponse, Response
from fastapi.staticfiles import StaticFiles
from starlette.concurrency import run_in_threadpool
from starlette.routing import Route as StarletteRoute

from busenergy.engine.checks import CHECKS
from busenergy.errors import BusEnergyError
from busenergy.profiles.profile import RouteProfile
from busenergy.records import TripSummary
from busenergy.routes.config import Route, Zone
from busenergy.service.core import FleetService
from busenergy.service.stream import dumps
from busenergy.web.recorder import TraceRecorder

FloatArray = npt.NDArray[np.float64]

#: The page's folder inside the package.
STATIC_DIR: Path = Path(str(resources.files("busenergy.web") / "static"))

#: What each check means, for the lights' labels and tooltips (SYSTEM.md 9; the bits are
#: :data:`busenergy.engine.checks.CHECKS`): label, what a pass means, what a failure means
#: (shown under a red light: "FAILED: samples complete" would read as the opposite).
CHECK_TEXT: dict[str, tuple[str, str, str]] = {
    "can_ok": ("CAN data", "samples complete, at the feed's own rate", "samples missing or late"),
    "preprocess_ok": ("Pre-processing", "no GPS or power repair needed", "GPS or power repaired"),
    "estimation_active": ("Estimating", "a trip is being estimated", "no trip being estimated"),
    "drive_ok": ("Drive-train", "drive estimate within 20 %", "drive estimate off by > 20 %"),
    "aux_ok": ("Auxiliaries", "auxiliary estimate within 20 %", "aux estimate off by > 20 %"),
    "total_ok": ("Total", "total estimate within 20 %", "total estimate off by > 20 %"),
    "reliability_ok": ("Reliability", "reliability above 80 %", "reliability 80 % or less"),
    "profile_ok": (
        "RCI profile",
        "reference profile healthy, none passed over",
        "profile missing, unhealthy or a newer one passed over",
    ),
    "output_ok": ("Output", "prediction produced, values finite", "no finite prediction"),
    "on_path_ok": (
        "On route",
        "on the route's path (or none to compare)",
        "diversion: off the path",
    ),
    "route_ok": ("Route", "route certain", "route not yet told apart from another"),
    "interval_ok": (
        "Interval",
        "90 % interval calibrated on the route's past trips",
        "interval not yet calibrated: the wide default band",
    ),
}

#: Most points a profile array is binned to for the page [1].
MAX_PROFILE_POINTS: int = 800
#: A built-in geometry is used when its first point is this close to the start zone [m].
GEOMETRY_MATCH_M: float = 300.0

_RECORDERS: weakref.WeakKeyDictionary[FleetService, TraceRecorder] = weakref.WeakKeyDictionary()


def _json(content: Any, status_code: int = 200) -> Response:
    return Response(dumps(content), status_code=status_code, media_type="application/json")


def recorder_for(service: FleetService) -> TraceRecorder:
    """The service's trace recorder, made and registered as its listener on first use."""
    found = _RECORDERS.get(service)
    if found is None:

        def position(vehicle_id: str) -> tuple[float, float, float, float] | None:
            status = service.vehicle(vehicle_id)
            s = status.sample if status is not None else None
            return None if s is None else (s.time, s.lat, s.lon, s.speed)

        found = TraceRecorder(position)
        service.listeners.append(found)
        _RECORDERS[service] = found
    return found


# ---------------------------------------------------------------- profiles as page data
def _bin_edges(n: int, max_points: int) -> npt.NDArray[np.intp]:
    """Indices splitting ``n`` points into at most ``max_points`` consecutive bins."""
    bins = min(n, max_points)
    return np.linspace(0, n, bins + 1).round().astype(np.intp)


def binned_profile(
    profile: RouteProfile, max_points: int = MAX_PROFILE_POINTS, mass_kg: float | None = None
) -> dict[str, Any]:
    """A profile's arrays binned for drawing, each of shape (n_bins,).

    ``distance_m`` is each bin's last grid point [m]; ``rci_m_s2`` the bin's mean RCI (so
    the bins' energies add up to the profile's) [m/s^2]; ``aux_power_w`` the bin's mean
    auxiliary power [W]; ``time_s`` the time the bin's end is reached [s];
    ``normative_kwh`` the cumulative energy at ``mass_kg`` (default: the profile's mass
    [kg]) up to the bin's end
    (drive-train RCI times mass plus auxiliary energy over time) [kWh].
    """
    d = profile.distance_m
    n = d.shape[0]
    if n == 0:
        return {k: [] for k in ("distance_m", "rci_m_s2", "aux_power_w", "time_s")}
    edges = _bin_edges(n, max_points)
    lo, hi = edges[:-1], edges[1:]
    keep = hi > lo
    lo, hi = lo[keep], hi[keep]
    rci = profile.rci_m_s2
    aux = profile.aux_power_w
    t = profile.time_s
    cs_rci = np.concatenate(([0.0], np.cumsum(rci)))
    cs_aux = np.concatenate(([0.0], np.cumsum(aux)))
    count = (hi - lo).astype(np.float64)
    step = float(profile.grid_step_m) if n > 1 else 0.0
    # drive energy per kg over (d[i-1], d[i]] is rci[i] * step; aux energy over time
    drive_j_kg = np.cumsum(rci) * step
    dt = np.diff(t, prepend=t[0])
    aux_mid = np.concatenate(([aux[0]], 0.5 * (aux[1:] + aux[:-1])))
    aux_j = np.cumsum(aux_mid * dt)
    mass = profile.mass_kg if mass_kg is None else mass_kg
    normative = (mass * drive_j_kg + aux_j) / 3.6e6
    last = hi - 1
    return {
        "distance_m": d[last].tolist(),
        "rci_m_s2": ((cs_rci[hi] - cs_rci[lo]) / count).tolist(),
        "aux_power_w": ((cs_aux[hi] - cs_aux[lo]) / count).tolist(),
        "time_s": t[last].tolist(),
        "normative_kwh": normative[last].tolist(),
    }


def _profile_meta(info: Any, now: float) -> dict[str, Any]:
    created = info.created_at.timestamp()
    return {
        "id": info.id,
        "kind": info.kind,
        "created_at": created,
        "age_s": max(0.0, now - created),
        "trip_count": info.trip_count,
        "mass_kg": info.mass_kg,
        "measured_kwh": info.measured_kwh,
        "grid_step_m": info.grid_step_m,
        "n_points": info.n_points,
        "length_m": info.length_m,
    }


def _profile_metas(store: Any, route_id: str) -> dict[str, dict[str, Any]]:
    """The newest stored profile of each kind of a route: its metadata (no arrays)."""
    lister = getattr(store, "list_profiles", None)
    out: dict[str, dict[str, Any]] = {}
    now = time.time()
    if lister is not None:
        for info in lister(route_id):
            out[info.kind] = _profile_meta(info, now)  # oldest first: the newest wins
        return out
    for kind in ("base", "updated", "prior"):  # a store without metadata (memory)
        p = _load(store, route_id, kind)
        if p is not None:
            out[kind] = {
                "kind": kind,
                "trip_count": p.trip_count,
                "mass_kg": p.mass_kg,
                "measured_kwh": p.measured_kwh,
                "grid_step_m": p.grid_step_m,
                "n_points": p.n_points,
                "length_m": p.length_m,
                "created_at": None,
                "age_s": None,
            }
    return out


def _load(store: Any, route_id: str, kind: str) -> RouteProfile | None:
    loader = getattr(store, "load_profile", None)
    if loader is None:
        return None
    found: RouteProfile | None = loader(route_id, kind)
    return found


def load_trip_profile(store: Any, trip: str) -> RouteProfile | None:
    """A stored trip's trip profile (pending or consumed), None when the store has none.

    Uses the store's ``load_trip_profile`` (the SQL stores have it); a memory store keeps
    only pending trip profiles.
    """
    loader = getattr(store, "load_trip_profile", None)
    if loader is not None:
        found: RouteProfile | None = loader(trip)
        return found
    pending = getattr(store, "pending", None)
    if isinstance(pending, dict):
        for items in pending.values():
            for tid, prof in items:
                if tid == trip:
                    return prof  # type: ignore[no-any-return]
    return None


# ---------------------------------------------------------------- geometry
def _zone_polygon(zone: Zone) -> list[list[float]]:
    la, lo = zone.lat, zone.lon
    dla, dlo = zone.lat_range, zone.lon_range
    return [
        [lo - dlo, la - dla],
        [lo + dlo, la - dla],
        [lo + dlo, la + dla],
        [lo - dlo, la + dla],
        [lo - dlo, la - dla],
    ]


def _distance_m(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    k = math.pi / 180.0
    x = (lon2 - lon1) * k * math.cos(0.5 * (lat1 + lat2) * k)
    y = (lat2 - lat1) * k
    return 6_371_000.0 * math.hypot(x, y)


def builtin_line(route: Route) -> dict[str, Any] | None:
    """The built-in polyline and stops of ``route``, None when it has none that fits."""
    return _builtin_line(route.id, route.start.lat, route.start.lon)


@functools.lru_cache(maxsize=32)
def _builtin_line(route_id: str, start_lat: float, start_lon: float) -> dict[str, Any] | None:
    try:
        from busenergy.sim.cli import BUILTIN_ROUTE_IDS, builtin_geometry
    except ImportError:  # the simulator's dependencies are not installed
        return None
    if route_id not in BUILTIN_ROUTE_IDS:
        return None
    try:
        g = builtin_geometry(route_id)
    except (BusEnergyError, OSError, ValueError):
        return None
    if len(g.lat_deg) < 2:
        return None
    gap = _distance_m(start_lat, start_lon, float(g.lat_deg[0]), float(g.lon_deg[0]))
    if gap > GEOMETRY_MATCH_M:
        return None
    step = max(1, len(g.lat_deg) // 1500)
    lat = np.asarray(g.lat_deg)[::step]
    lon = np.asarray(g.lon_deg)[::step]
    coords = [[round(float(a), 6), round(float(b), 6)] for a, b in zip(lon, lat, strict=True)]
    coords.append([round(float(g.lon_deg[-1]), 6), round(float(g.lat_deg[-1]), 6)])
    stops = [
        {"name": s.name, "lat": s.lat_deg, "lon": s.lon_deg, "distance_m": s.distance_m}
        for s in g.stops
    ]
    return {"coordinates": coords, "stops": stops, "length_m": float(g.length_m)}


def route_geojson(
    route: Route, line: dict[str, Any] | None, tracks: dict[str, list[list[float | None]]]
) -> dict[str, Any]:
    """The route as a GeoJSON FeatureCollection: line, stops, zones, tracks."""
    features: list[dict[str, Any]] = []
    if line is not None:
        features.append(
            {
                "type": "Feature",
                "properties": {"kind": "route", "route_id": route.id, "source": "builtin"},
                "geometry": {"type": "LineString", "coordinates": line["coordinates"]},
            }
        )
        for stop in line["stops"]:
            features.append(
                {
                    "type": "Feature",
                    "properties": {"kind": "stop", "name": stop["name"]},
                    "geometry": {"type": "Point", "coordinates": [stop["lon"], stop["lat"]]},
                }
            )
    for kind, zone in (("start_zone", route.start), ("stop_zone", route.stop)):
        features.append(
            {
                "type": "Feature",
                "properties": {"kind": kind, "heading": zone.heading},
                "geometry": {"type": "Polygon", "coordinates": [_zone_polygon(zone)]},
            }
        )
    for key, track in tracks.items():
        coords = [[p[2], p[1]] for p in track if p[1] is not None and p[2] is not None]
        if len(coords) >= 2:
            features.append(
                {
                    "type": "Feature",
                    "properties": {"kind": "track", "trip": key},
                    "geometry": {"type": "LineString", "coordinates": coords},
                }
            )
    return {
        "type": "FeatureCollection",
        "properties": {
            "route_id": route.id,
            "source": "builtin" if line is not None else "zones+tracks",
        },
        "features": features,
    }


# ---------------------------------------------------------------- trips
def _pct(estimate: float | None, measured: float) -> float | None:
    if estimate is None or not (math.isfinite(estimate) and math.isfinite(measured)):
        return None
    if abs(measured) < 1e-9:
        return None
    return (estimate - measured) / measured * 100.0


def trip_errors(t: TripSummary, forecasts: dict[str, float]) -> dict[str, Any]:
    """One past trip's errors [%]: offline (normative), final projection, forecasts."""
    m = t.measured_kwh
    return {
        "trip": t.trip,
        "vehicle_id": t.vehicle_id,
        "start_time": t.start_time,
        "status": t.status,
        "profile": t.profile,
        "measured_kwh": m,
        "normative_kwh": t.normative_kwh,
        "final_projected_kwh": t.final_projected_kwh,
        "offline_error_pct": _pct(t.normative_kwh, m),
        "final_error_pct": _pct(t.final_projected_kwh, m),
        "forecast_50_error_pct": _pct(forecasts.get("0.5"), m),
        "forecast_90_error_pct": _pct(forecasts.get("0.9"), m),
    }


def trip_energy_curve(
    profile: RouteProfile, max_points: int = MAX_PROFILE_POINTS
) -> dict[str, Any]:
    """What a stored trip used, over distance: drive + aux energy from its trip profile.

    The trip profile's RCI was recomputed with the trip's estimated mass (SYSTEM.md 8), so
    mass times the RCI integral is the drive-train energy the trip used [kWh].
    """
    data = binned_profile(profile, max_points)
    return {"distance_m": data["distance_m"], "used_kwh": data["normative_kwh"]}


# ---------------------------------------------------------------- the router
#: Error answers of the display's API, documented in /openapi.json.
_NOT_FOUND: dict[int | str, dict[str, Any]] = {
    404: {"description": "Unknown route, vehicle or trip (the detail lists the known ones)."}
}
_STORE_DOWN: dict[int | str, dict[str, Any]] = {503: {"description": "The store cannot be read."}}


def make_router(service: FleetService) -> APIRouter:
    """The display's read-only endpoints on ``service`` (see the module docstring)."""
    router = APIRouter(tags=["display"])
    rec = recorder_for(service)

    def route_or_404(route_id: str) -> Route:
        for r in service.routes:
            if r.id == route_id:
                return r  # type: ignore[no-any-return]
        known = ", ".join(r.id for r in service.routes)
        raise HTTPException(404, f"unknown route {route_id!r}; known routes: {known or '(none)'}")

    def trips_of(route_id: str | None = None) -> list[TripSummary]:
        try:
            return service.trips(route_id=route_id)
        except BusEnergyError as exc:
            raise HTTPException(503, f"cannot read trips: {exc}") from None

    @router.get("/api/checks", responses=_STORE_DOWN)
    async def checks() -> Response:
        """The system checks, in bit order: name, bit, label, what a pass / a failure means."""
        return _json(
            [
                {
                    "name": n,
                    "bit": b,
                    "label": CHECK_TEXT[n][0],
                    "meaning": CHECK_TEXT[n][1],
                    "failure": CHECK_TEXT[n][2],
                }
                for n, b in CHECKS.items()
            ]
        )

    @router.get("/api/routes")
    async def routes() -> Response:
        """Every route with its profiles' metadata, buses and stored trip count."""
        vehicles = service.vehicles()
        trips = trips_of()
        out = []
        for r in service.routes:
            try:
                profiles = _profile_metas(service.store, r.id)
            except BusEnergyError as exc:
                profiles = {"error": {"detail": str(exc)}}
            out.append(
                {
                    "route_id": r.id,
                    "name": r.name,
                    "unladen_mass_kg": r.unladen_mass_kg,
                    "start": r.start.to_dict(),
                    "stop": r.stop.to_dict(),
                    "profiles": profiles,
                    "vehicles": sorted(v.vehicle_id for v in vehicles if v.route_id == r.id),
                    "trips": sum(1 for t in trips if t.route_id == r.id),
                }
            )
        return _json(out)

    @router.get("/api/routes/{route_id}", responses=_NOT_FOUND | _STORE_DOWN)
    async def route_detail(
        route_id: str,
        points: Annotated[
            int, Query(ge=10, le=20_000, description="Most points per profile array.")
        ] = MAX_PROFILE_POINTS,
    ) -> Response:
        """A route's base and updated profiles over distance and its past trips' errors."""
        r = route_or_404(route_id)
        profiles: dict[str, Any] = {}
        try:
            metas = _profile_metas(service.store, r.id)
            for kind in ("base", "updated", "prior"):
                p = _load(service.store, r.id, kind)
                if p is None:
                    continue
                entry = dict(metas.get(kind, {}))
                entry.update(
                    kind=kind,
                    healthy=p.healthy,
                    normative_kwh=p.normative_kwh(p.mass_kg),
                    duration_s=p.duration_s,
                    data=binned_profile(p, points),
                )
                profiles[kind] = entry
        except BusEnergyError as exc:
            raise HTTPException(503, f"cannot read the profiles of {r.id}: {exc}") from None
        past = []
        for t in trips_of(r.id):
            trace = rec.trace_of_trip(t.trip)
            past.append(trip_errors(t, trace.forecasts if trace is not None else {}))
        return _json(
            {
                "route_id": r.id,
                "name": r.name,
                "unladen_mass_kg": r.unladen_mass_kg,
                "start": r.start.to_dict(),
                "stop": r.stop.to_dict(),
                "profiles": profiles,
                "trips": past,
                "vehicles": sorted(v.vehicle_id for v in service.vehicles() if v.route_id == r.id),
            }
        )

    @router.get("/api/routes/{route_id}/geometry", responses=_NOT_FOUND)
    async def route_geometry(route_id: str) -> Response:
        """The route as GeoJSON: line and stops (built-in routes), zones, recent tracks."""
        r = route_or_404(route_id)
        line = await run_in_threadpool(builtin_line, r)
        return _json(route_geojson(r, line, rec.tracks(r.id)))

    @router.get("/api/vehicles/{vehicle_id}/trace", responses=_NOT_FOUND)
    async def vehicle_trace(vehicle_id: str) -> Response:
        """The bus's running trip: predictions over distance so far and its track."""
        if service.vehicle(vehicle_id) is None:
            raise HTTPException(404, f"unknown vehicle {vehicle_id!r}")
        trace = rec.trace_of_vehicle(vehicle_id)
        recent = rec.tracks().get(vehicle_id, [])
        return _json(
            {
                "vehicle_id": vehicle_id,
                "trace": trace.to_dict() if trace is not None else None,
                "recent": recent,
            }
        )

    @router.get("/api/trips/{trip}/replay", responses=_NOT_FOUND | _STORE_DOWN)
    async def trip_replay(trip: str) -> Response:
        """A trip replayed: its recorded predictions and what its stored profile says."""
        summary = next((t for t in trips_of() if t.trip == trip), None)
        trace = rec.trace_of_trip(trip)
        if summary is None and trace is None:
            raise HTTPException(404, f"unknown trip {trip!r}")
        route_id = summary.route_id if summary is not None else trace.route_id  # type: ignore[union-attr]
        used = None
        reference = None
        try:
            tp = load_trip_profile(service.store, trip)
            if tp is not None:
                used = trip_energy_curve(tp)
                used["mass_kg"] = tp.mass_kg
                used["length_m"] = tp.length_m
            kind = summary.profile if summary is not None else "base"
            ref = _load(service.store, route_id, kind) or _load(service.store, route_id, "base")
            if ref is not None:
                # (issue 12 point 1) at the profile's reference mass, as the engine
                data = binned_profile(ref, mass_kg=ref.mass_kg)
                reference = {
                    "kind": ref.kind,
                    "mass_kg": ref.mass_kg,
                    "trip_count": ref.trip_count,
                    "distance_m": data["distance_m"],
                    "rci_m_s2": data["rci_m_s2"],
                    "normative_kwh": data["normative_kwh"],
                }
        except BusEnergyError as exc:
            raise HTTPException(503, f"cannot read trip {trip}: {exc}") from None
        return _json(
            {
                "trip": trip,
                "route_id": route_id,
                "summary": summary.to_dict() if summary is not None else None,
                "trace": trace.to_dict() if trace is not None else None,
                "used": used,
                "reference": reference,
            }
        )

    return router


# ---------------------------------------------------------------- mounting
def _drop_route(app: FastAPI, path: str) -> None:
    """Remove the app's plain GET routes at ``path`` (the API's placeholder page)."""
    app.router.routes[:] = [
        r
        for r in app.router.routes
        if not (isinstance(r, StarletteRoute) and r.path == path and "GET" in (r.methods or ()))
    ]


def mount_web(app: FastAPI, service: FleetService) -> None:
    """Serve the display on ``app``: its endpoints, the page at ``/``, files at ``/static``.

    The API's placeholder page at ``/`` (if any) is replaced by the display.
    """
    app.include_router(make_router(service))
    _drop_route(app, "/")
    index = STATIC_DIR / "index.html"

    @app.get("/", include_in_schema=False)
    async def page() -> FileResponse:
        """The display (a single page; views by hash route)."""
        return FileResponse(index, media_type="text/html", headers={"Cache-Control": "no-cache"})

    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")


__all__ = [
    "CHECK_TEXT",
    "STATIC_DIR",
    "binned_profile",
    "load_trip_profile",
    "make_router",
    "mount_web",
    "recorder_for",
    "route_geojson",
    "trip_errors",
]
