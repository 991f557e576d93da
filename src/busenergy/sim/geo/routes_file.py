"""Routes-file entries (CONTRACT.md "Routes file") from route geometries.

The start zone sits on the first stop, the stop zone on the last, each with the path heading
there, so a bus driving the geometry passes through both.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from busenergy.routes.config import Route, Zone, write_routes
from busenergy.sim.geo.polyline import heading_at_deg
from busenergy.sim.route_geometry import RouteGeometry


def route_from_geometry(
    geom: RouteGeometry,
    unladen_mass_kg: float,
    lat_range: float = 0.0004,
    lon_range: float = 0.0004,
    heading_range: float = 50.0,
    extra: Mapping[str, Any] | None = None,
    *,
    start: Zone | None = None,
    stop: Zone | None = None,
    polyline_step_m: float | None = None,
) -> Route:
    """The routes-file entry of a geometry.

    Parameters
    ----------
    geom : RouteGeometry
        The route.
    unladen_mass_kg : float
        Unladen mass of the route's buses [kg].
    lat_range, lon_range : float
        Half-widths of the zones [deg].
    heading_range : float
        Heading window of the zones [deg].
    extra : mapping, optional
        More keys for the entry (e.g. ``bus_type``); ``length_m``, ``n_stops`` and
        ``attribution`` are always added from the geometry unless given here.
    start, stop : Zone, optional
        Zones to use instead of the computed ones (e.g. SYSTEM.md's zones for line 401).
    polyline_step_m : float, optional
        (issue 12 point 8) Add the route's reference path as the optional ``polyline`` key,
        ``[lat, lon]`` pairs about this far apart (the last point always kept), for the
        engine's path matching (:mod:`busenergy.routes.paths`) [m].
    """

    def zone_at(i: int) -> Zone:
        s = geom.stops[i]
        return Zone(
            lat=round(s.lat_deg, 6),
            lon=round(s.lon_deg, 6),
            heading=round(heading_at_deg(geom, s.distance_m), 1),
            lat_range=lat_range,
            lon_range=lon_range,
            heading_range=heading_range,
        )

    keys: dict[str, Any] = {
        "length_m": round(geom.length_m, 1),
        "n_stops": len(geom.stops),
    }
    if geom.attribution:
        keys["attribution"] = geom.attribution
    if polyline_step_m is not None:
        keys["polyline"] = polyline_points(geom, polyline_step_m)
    keys.update(extra or {})
    return Route(
        id=geom.route_id,
        name=geom.name,
        unladen_mass_kg=float(unladen_mass_kg),
        start=start if start is not None else zone_at(0),
        stop=stop if stop is not None else zone_at(-1),
        extra=keys,
    )


def polyline_points(geom: RouteGeometry, step_m: float) -> list[list[float]]:
    """The geometry's line as ``[lat, lon]`` pairs about ``step_m`` apart, rounded to 1e-6
    degrees (0.1 m), first and last point kept [deg]."""
    if not step_m > 0:
        raise ValueError(f"polyline step must be > 0 m, got {step_m}")
    d = np.asarray(geom.distance_m)
    s = np.append(np.arange(0.0, float(d[-1]), step_m), float(d[-1]))
    lat = np.interp(s, d, geom.lat_deg)
    lon = np.interp(s, d, geom.lon_deg)
    return [[round(float(a), 6), round(float(b), 6)] for a, b in zip(lat, lon, strict=True)]


def write_routes_file(
    geoms: Iterable[RouteGeometry],
    path: str | Path,
    unladen_mass_kg: float,
    zones: Mapping[str, tuple[Zone, Zone]] | None = None,
    extra: Mapping[str, Any] | None = None,
    polyline_step_m: float | None = None,
) -> list[Route]:
    """Write a routes file for the geometries; returns the routes written.

    Parameters
    ----------
    geoms : iterable of RouteGeometry
        Routes in file order.
    path : path
        File to write (atomically).
    unladen_mass_kg : float
        Unladen mass of every route's buses [kg].
    zones : mapping of route id to (start, stop), optional
        Zones that replace the computed ones for those routes.
    extra : mapping, optional
        Keys added to every entry.
    polyline_step_m : float, optional
        Add each route's ``polyline`` (:func:`route_from_geometry`) [m].
    """
    zones = zones or {}
    routes = []
    for g in geoms:
        start, stop = zones.get(g.route_id, (None, None))
        routes.append(
            route_from_geometry(
                g,
                unladen_mass_kg,
                extra=extra,
                start=start,
                stop=stop,
                polyline_step_m=polyline_step_m,
            )
        )
    write_routes(routes, path)
    return routes
