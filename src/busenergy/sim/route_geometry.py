"""The geometry of a simulated route: the shared type between route building and physics."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from busenergy.errors import SimulationError

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Stop:
    """A bus stop on a route.

    Attributes
    ----------
    distance_m : float
        Position along the route [m].
    name : str
        Stop name.
    lat_deg, lon_deg : float
        WGS84 position [deg].
    request : bool
        True for a request stop (skipped when nobody boards or alights).
    """

    distance_m: float
    name: str
    lat_deg: float
    lon_deg: float
    request: bool = False


@dataclass(frozen=True, eq=False)
class RouteGeometry:
    """A route as a polyline over distance, with what the physics needs.

    Every array has shape (n_points,), indexed by polyline point, ``distance_m[0] == 0``.
    ``grade[i]`` applies over (distance_m[i-1], distance_m[i]]; ``grade[0] == 0``.

    Attributes
    ----------
    route_id : str
        Route id used in the routes file and the telemetry (e.g. ``401-A``).
    name : str
        Human-readable name.
    distance_m : ndarray
        Distance along the path, strictly increasing [m].
    lat_deg, lon_deg : ndarray
        WGS84 position of each point [deg].
    elevation_m : ndarray
        Smoothed height above sea level [m].
    grade : ndarray
        Road grade rise/run over (d[i-1], d[i]] [1].
    heading_deg : ndarray
        Direction of travel at each point, clockwise from north, 0..360 [deg].
    speed_limit_m_s : ndarray
        Legal speed limit at each point [m/s].
    stops : tuple of Stop
        Stops in route order; the first is the start terminal, the last the end terminal.
    signals_m : ndarray
        Positions of traffic signals along the route [m].
    attribution : str
        Data attribution to carry with anything generated (OSM/SRTM/GTFS credits).
    """

    route_id: str
    name: str
    distance_m: FloatArray
    lat_deg: FloatArray
    lon_deg: FloatArray
    elevation_m: FloatArray
    grade: FloatArray
    heading_deg: FloatArray
    speed_limit_m_s: FloatArray
    stops: tuple[Stop, ...]
    signals_m: FloatArray = field(default_factory=lambda: np.zeros(0))
    attribution: str = ""

    def __post_init__(self) -> None:
        n = len(self.distance_m)
        for name in (
            "distance_m",
            "lat_deg",
            "lon_deg",
            "elevation_m",
            "grade",
            "heading_deg",
            "speed_limit_m_s",
            "signals_m",
        ):
            arr = np.ascontiguousarray(getattr(self, name), dtype=np.float64)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
            if name != "signals_m" and arr.shape != (n,):
                raise SimulationError(
                    f"route {self.route_id!r}: {name} has shape {arr.shape}, expected ({n},)"
                )
        if n < 2 or np.any(np.diff(self.distance_m) <= 0):
            raise SimulationError(
                f"route {self.route_id!r}: distance_m must have >= 2 strictly increasing points"
            )
        if len(self.stops) < 2:
            raise SimulationError(f"route {self.route_id!r}: needs at least 2 stops")

    @property
    def length_m(self) -> float:
        """Route length [m]."""
        return float(self.distance_m[-1])
