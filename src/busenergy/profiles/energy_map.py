"""The energy map: a route's reference energy per segment (kWh/km), as GeoJSON.

A profile holds the drive-train energy per kg over distance (the RCI) and the auxiliary
power over trip *time*, with the time at which each distance-grid point is reached. The map
cuts the route into segments of ``segment_m`` and gives each segment

- drive energy: ``mass_kg * (psi(s1) - psi(s0))``, the cumulative drive energy per kg
  ``psi`` read linearly between grid points (as the engine reads it);
- auxiliary energy: the auxiliary energy spent between the reference times at which the bus
  reaches ``s0`` and ``s1``. Auxiliaries run with time, not distance; the profile's
  time-at-distance table says how long the reference bus spends on each stretch, so a
  stretch with a stop or a signal, where the bus stands, carries the auxiliary energy of
  the time stood there. The cumulative auxiliary energy at each grid point is the
  trapezoid integral of ``aux_power_w`` over ``time_s`` up to it (the integral
  :attr:`RouteProfile.aux_kwh` uses), read linearly between grid points.

Both are differences of cumulative sums at the segment boundaries, so the segments add up
to the profile's trip energy at the same mass, ``profile.normative_kwh(mass_kg)``, to
rounding (STYLE.md "integrate, interpolate the cumulative sum, then difference").

The geometry (a polyline of the route) is an input: the routes file holds only zones, so
the caller passes the line it has (a built-in route's polyline, a line from the routes
file, or the straight line between the zones). The polyline's own length is stretched to
the profile's length, so segment ``[s0, s1]`` of the profile is drawn at the same fraction
of the line.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from busenergy.errors import ProfileError
from busenergy.profiles.profile import RouteProfile

FloatArray = npt.NDArray[np.float64]

#: Default segment length of the map [m].
DEFAULT_SEGMENT_M: float = 200.0
#: Shortest and longest segment allowed [m].
SEGMENT_BOUNDS_M: tuple[float, float] = (10.0, 50_000.0)
#: Mean Earth radius used for polyline lengths [m].
EARTH_RADIUS_M: float = 6_371_000.0


@dataclass(frozen=True)
class Segment:
    """One segment of an energy map.

    Attributes
    ----------
    index : int
        Segment number along the route, from 0 [1].
    start_distance_m, end_distance_m : float
        Where the segment starts and ends along the profile [m].
    drive_kwh, aux_kwh : float
        Reference drive-train and auxiliary energy over the segment [kWh].
    """

    index: int
    start_distance_m: float
    end_distance_m: float
    drive_kwh: float
    aux_kwh: float

    def __post_init__(self) -> None:
        if not self.end_distance_m > self.start_distance_m:
            raise ProfileError(
                f"segment {self.index}: end_distance_m {self.end_distance_m} must be greater "
                f"than start_distance_m {self.start_distance_m}"
            )

    @property
    def length_m(self) -> float:
        """Segment length [m]."""
        return self.end_distance_m - self.start_distance_m

    @property
    def total_kwh(self) -> float:
        """Drive plus auxiliary energy [kWh]."""
        return self.drive_kwh + self.aux_kwh

    def per_km(self, energy_kwh: float) -> float:
        """``energy_kwh`` over this segment as kWh per km [kWh/km]."""
        return energy_kwh / (self.length_m / 1000.0)


@dataclass(frozen=True)
class EnergyMap:
    """A route's reference energy per segment.

    Attributes
    ----------
    route_id : str
        The route.
    mass_kg : float
        Mass the drive energy is given for (the route's unladen mass by default) [kg].
    segments : tuple of Segment
        Segments in route order, covering 0 to the profile length without gaps.
    profile_kind : str
        Kind of the profile the map is made from (``base``, ``updated``, ``prior``).
    profile_version : int or None
        The profile's id in the store (None when it did not come from a store).
    profile_trip_count : int
        Trips averaged into that profile [1].
    """

    route_id: str
    mass_kg: float
    segments: tuple[Segment, ...]
    profile_kind: str
    profile_version: int | None
    profile_trip_count: int

    @property
    def length_m(self) -> float:
        """Length covered by the segments [m]."""
        return self.segments[-1].end_distance_m if self.segments else 0.0

    @property
    def drive_kwh(self) -> float:
        """Drive energy summed over the segments [kWh]."""
        return math.fsum(s.drive_kwh for s in self.segments)

    @property
    def aux_kwh(self) -> float:
        """Auxiliary energy summed over the segments [kWh]."""
        return math.fsum(s.aux_kwh for s in self.segments)

    @property
    def total_kwh(self) -> float:
        """Trip energy summed over the segments [kWh]."""
        return self.drive_kwh + self.aux_kwh

    @property
    def mean_kwh_per_km(self) -> float:
        """Whole-route mean energy per km [kWh/km]."""
        return self.total_kwh / (self.length_m / 1000.0) if self.length_m > 0 else math.nan


def _check_segment(segment_m: float) -> float:
    lo, hi = SEGMENT_BOUNDS_M
    if not (math.isfinite(segment_m) and lo <= segment_m <= hi):
        raise ProfileError(
            f"segment length {segment_m} m is outside {lo:g}..{hi:g} m; "
            f"give --segment-m within it (default {DEFAULT_SEGMENT_M:g})"
        )
    return float(segment_m)


def cumulative_aux_kwh(profile: RouteProfile) -> FloatArray:
    """Reference auxiliary energy up to the time each grid point is reached, shape
    (n_points,), indexed by distance-grid point, trapezoid over ``time_s`` [kWh]."""
    if profile.n_points < 2:
        return np.zeros(profile.n_points)
    dt = np.diff(profile.time_s)
    mid = 0.5 * (profile.aux_power_w[1:] + profile.aux_power_w[:-1])
    return np.concatenate(([0.0], np.cumsum(mid * dt))) / 3.6e6


def segment_edges_m(length_m: float, segment_m: float) -> FloatArray:
    """Segment boundaries 0, segment_m, 2 segment_m, ..., length_m, shape (n_segments + 1,);
    a last piece shorter than a quarter segment is merged into the one before [m]."""
    n = int(math.floor(length_m / segment_m))
    if n == 0:
        return np.array([0.0, float(length_m)])
    edges = np.arange(n + 1, dtype=np.float64) * segment_m
    if length_m - edges[-1] > 0.25 * segment_m:
        edges = np.append(edges, float(length_m))
    else:
        edges[-1] = float(length_m)
    return edges


def energy_map(
    profile: RouteProfile,
    mass_kg: float,
    segment_m: float = DEFAULT_SEGMENT_M,
    profile_version: int | None = None,
) -> EnergyMap:
    """Cut a profile into segments of reference energy (see the module docstring).

    Parameters
    ----------
    profile : RouteProfile
        A healthy reference profile.
    mass_kg : float
        Mass the drive energy is scaled to [kg].
    segment_m : float
        Segment length [m].
    profile_version : int, optional
        The profile's store id, carried into the map.

    Returns
    -------
    EnergyMap
        Its segments add up to ``profile.normative_kwh(mass_kg)``.
    """
    segment_m = _check_segment(segment_m)
    if not (math.isfinite(mass_kg) and mass_kg > 0):
        raise ProfileError(f"mass_kg must be a positive number of kg, got {mass_kg}")
    problems = profile.health()
    if problems:
        raise ProfileError(
            f"profile {profile.kind!r} of route {profile.route_id!r} is unhealthy: "
            + "; ".join(problems)
            + ". Rebuild it with 'busenergy profile build'."
        )
    edges = segment_edges_m(profile.length_m, segment_m)
    drive_j_kg = np.interp(edges, profile.distance_m, profile.drive_energy_per_kg_j_kg)
    aux_kwh = np.interp(edges, profile.distance_m, cumulative_aux_kwh(profile))
    drive_kwh = mass_kg * drive_j_kg / 3.6e6
    segments = tuple(
        Segment(
            index=i,
            start_distance_m=float(edges[i]),
            end_distance_m=float(edges[i + 1]),
            drive_kwh=float(drive_kwh[i + 1] - drive_kwh[i]),
            aux_kwh=float(aux_kwh[i + 1] - aux_kwh[i]),
        )
        for i in range(len(edges) - 1)
    )
    return EnergyMap(
        route_id=profile.route_id,
        mass_kg=float(mass_kg),
        segments=segments,
        profile_kind=profile.kind,
        profile_version=profile_version,
        profile_trip_count=profile.trip_count,
    )


def polyline_distance_m(lat_deg: FloatArray, lon_deg: FloatArray) -> FloatArray:
    """Cumulative distance along a polyline, shape (n_points,), from 0 (equirectangular
    steps, exact enough for the metre-scale steps of a route line) [m]."""
    lat = np.radians(np.asarray(lat_deg, dtype=np.float64))
    lon = np.radians(np.asarray(lon_deg, dtype=np.float64))
    if lat.shape[0] < 2:
        return np.zeros(lat.shape[0])
    x = np.diff(lon) * np.cos(0.5 * (lat[1:] + lat[:-1]))
    y = np.diff(lat)
    return np.concatenate(([0.0], np.cumsum(EARTH_RADIUS_M * np.hypot(x, y))))


def _cut(
    line_s: FloatArray, lat: FloatArray, lon: FloatArray, s0: float, s1: float
) -> list[list[float]]:
    """The polyline between line distances s0 and s1 as GeoJSON [lon, lat] positions."""
    inner = np.nonzero((line_s > s0) & (line_s < s1))[0]
    s = np.concatenate(([s0], line_s[inner], [s1]))
    la = np.interp(s, line_s, lat)
    lo = np.interp(s, line_s, lon)
    return [[round(float(b), 6), round(float(a), 6)] for a, b in zip(la, lo, strict=True)]


def energy_map_geojson(
    emap: EnergyMap,
    lat_deg: npt.ArrayLike,
    lon_deg: npt.ArrayLike,
    geometry_source: str = "",
) -> dict[str, Any]:
    """The map as a GeoJSON FeatureCollection of LineString segments (RFC 7946).

    Parameters
    ----------
    emap : EnergyMap
        The segments.
    lat_deg, lon_deg : array_like
        The route's polyline from start to stop, shape (n_points,), indexed by polyline
        point [deg].
    geometry_source : str
        Where the line comes from (``builtin``, ``routes_file``, ``zones``), a property of
        the collection.

    Returns
    -------
    dict
        ``{"type": "FeatureCollection", "features": [...], "properties": {...}}``; each
        feature's properties: ``route_id``, ``segment``, ``start_distance_m``,
        ``end_distance_m``, ``length_m``, ``drive_kwh``, ``aux_kwh``, ``total_kwh``,
        ``drive_kwh_per_km``, ``aux_kwh_per_km``, ``total_kwh_per_km``, ``mass_kg``,
        ``profile_kind``, ``profile_version``.
    """
    lat = np.asarray(lat_deg, dtype=np.float64)
    lon = np.asarray(lon_deg, dtype=np.float64)
    if lat.shape != lon.shape or lat.ndim != 1 or lat.shape[0] < 2:
        raise ProfileError(
            "the route line needs at least 2 points with as many latitudes as longitudes"
        )
    if not (np.all(np.isfinite(lat)) and np.all(np.isfinite(lon))):
        raise ProfileError("the route line has NaN or infinite positions; give a clean line")
    line_s = polyline_distance_m(lat, lon)
    if not line_s[-1] > 0:
        raise ProfileError("the route line has zero length; give a line from start to stop")
    scale = line_s[-1] / emap.length_m
    features = []
    for seg in emap.segments:
        coords = _cut(line_s, lat, lon, seg.start_distance_m * scale, seg.end_distance_m * scale)
        features.append(
            {
                "type": "Feature",
                "geometry": {"type": "LineString", "coordinates": coords},
                "properties": {
                    "route_id": emap.route_id,
                    "segment": seg.index,
                    "start_distance_m": seg.start_distance_m,
                    "end_distance_m": seg.end_distance_m,
                    "length_m": seg.length_m,
                    "drive_kwh": seg.drive_kwh,
                    "aux_kwh": seg.aux_kwh,
                    "total_kwh": seg.total_kwh,
                    "drive_kwh_per_km": seg.per_km(seg.drive_kwh),
                    "aux_kwh_per_km": seg.per_km(seg.aux_kwh),
                    "total_kwh_per_km": seg.per_km(seg.total_kwh),
                    "mass_kg": emap.mass_kg,
                    "profile_kind": emap.profile_kind,
                    "profile_version": emap.profile_version,
                },
            }
        )
    return {
        "type": "FeatureCollection",
        "features": features,
        "properties": {
            "route_id": emap.route_id,
            "mass_kg": emap.mass_kg,
            "length_m": emap.length_m,
            "drive_kwh": emap.drive_kwh,
            "aux_kwh": emap.aux_kwh,
            "total_kwh": emap.total_kwh,
            "mean_kwh_per_km": emap.mean_kwh_per_km,
            "profile_kind": emap.profile_kind,
            "profile_version": emap.profile_version,
            "profile_trip_count": emap.profile_trip_count,
            "geometry_source": geometry_source,
            "line_length_m": float(line_s[-1]),
        },
    }
