"""Reference paths of routes and a bus's position along them (issue 12 point 8).

A route's reference path is the routes file's optional ``polyline`` key: a list of
``[lat, lon]`` pairs from the start zone to the stop zone (``busenergy simulate`` writes
it; :func:`busenergy.service.planning.route_polyline` draws the same line). Without it a
route has no path: nothing here applies to it and the engine behaves as before.

Two pieces:

- :class:`RoutePath`, the line in local metres (equirectangular around its first point,
  exact to well under a metre over a city route) with the cumulative distance along it;
  :meth:`RoutePath.nearest` finds the nearest point over a range of segments.
- :class:`PathTracker`, one bus on one path, a streaming state machine with O(1) work per
  sample amortised (a window of segments around the last match, by distance along the
  path)::

      ON  --farther than off_m from the path over off_after_m of odometer--> OFF (DIVERTED)
      OFF --within on_m of the path, heading agreeing, twice in a row--> ON (REJOINED)

  While OFF the tracker looks for the path only ahead of the last on-path point, up to as
  far as the bus has driven since (plus a margin): a bus cannot rejoin farther along than
  it drove; that search runs once per ``search_every_m`` of odometer (amortised O(1)).

The engine (``engine/vehicle.py``) uses a tracker per candidate route to recognise the
route at departure (candidates that leave their path are dropped) and the trip's own
tracker to freeze the distance progress during a diversion.
"""

from __future__ import annotations

import math
from bisect import bisect_left, bisect_right
from collections.abc import Sequence
from typing import Any

from busenergy.errors import RoutesError
from busenergy.routes.config import Route, heading_difference_deg

#: Mean Earth radius of the local projection [m].
EARTH_RADIUS_M = 6_371_008.8

#: Tracker events.
NONE = 0
DIVERTED = 1  # the bus left the path (at the last on-path point the tracker keeps)
REJOINED = 2  # the bus is back on the path (at ``s_m``)

#: Tracker states.
ON, OFF = 0, 1


class RoutePath:
    """A route's reference line in local metres.

    Parameters
    ----------
    route_id : str
        The route.
    lat_deg, lon_deg : sequence of float
        The line's points from start to stop, shape (n_points,), indexed by point [deg].

    Attributes
    ----------
    x_m, y_m : list of float
        East and north of the first point, shape (n_points,) [m].
    s_m : list of float
        Distance along the line at each point, from 0, non-decreasing [m].
    length_m : float
        Length of the line [m].
    """

    __slots__ = ("route_id", "lat0", "lon0", "kx", "ky", "x_m", "y_m", "s_m", "length_m")

    def __init__(self, route_id: str, lat_deg: Sequence[float], lon_deg: Sequence[float]) -> None:
        if len(lat_deg) != len(lon_deg) or len(lat_deg) < 2:
            raise RoutesError(f"route {route_id!r}: a polyline needs at least 2 [lat, lon] points")
        if not all(math.isfinite(v) for v in (*lat_deg, *lon_deg)):
            raise RoutesError(f"route {route_id!r}: the polyline has NaN or infinite positions")
        self.route_id = route_id
        self.lat0 = float(lat_deg[0])
        self.lon0 = float(lon_deg[0])
        self.ky = math.radians(1.0) * EARTH_RADIUS_M
        self.kx = self.ky * math.cos(math.radians(self.lat0))
        xs: list[float] = []
        ys: list[float] = []
        ss: list[float] = []
        s = 0.0
        for la, lo in zip(lat_deg, lon_deg, strict=True):
            x = (float(lo) - self.lon0) * self.kx
            y = (float(la) - self.lat0) * self.ky
            if xs:
                step = math.hypot(x - xs[-1], y - ys[-1])
                if step <= 0.0:  # a repeated point adds nothing
                    continue
                s += step
            xs.append(x)
            ys.append(y)
            ss.append(s)
        if len(xs) < 2:
            raise RoutesError(f"route {route_id!r}: the polyline has zero length")
        self.x_m = xs
        self.y_m = ys
        self.s_m = ss
        self.length_m = s

    def xy(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        """A position in the line's local metres (east, north) [m]."""
        return (lon_deg - self.lon0) * self.kx, (lat_deg - self.lat0) * self.ky

    def segments_between(self, s_lo_m: float, s_hi_m: float) -> tuple[int, int]:
        """Segments (index i: point i to i + 1) overlapping [s_lo, s_hi]: range (lo, hi)."""
        n_seg = len(self.s_m) - 1
        lo = bisect_right(self.s_m, s_lo_m) - 1
        hi = bisect_left(self.s_m, s_hi_m)
        if lo < 0:
            lo = 0
        if hi > n_seg:
            hi = n_seg
        if hi <= lo:
            hi = lo + 1 if lo < n_seg else lo
            if hi == lo:
                lo = hi - 1
        return lo, hi

    def nearest(self, x_m: float, y_m: float, lo: int, hi: int) -> tuple[float, float, int]:
        """Nearest point of segments lo..hi-1: (distance to the line, s there, segment)
        [m], [m], [1]."""
        xs, ys, ss = self.x_m, self.y_m, self.s_m
        best_d2 = math.inf
        best_s = ss[lo]
        best_i = lo
        for i in range(lo, hi):
            ax = xs[i]
            ay = ys[i]
            dx = xs[i + 1] - ax
            dy = ys[i + 1] - ay
            seg2 = dx * dx + dy * dy
            f = ((x_m - ax) * dx + (y_m - ay) * dy) / seg2
            if f < 0.0:
                f = 0.0
            elif f > 1.0:
                f = 1.0
            ex = ax + f * dx - x_m
            ey = ay + f * dy - y_m
            d2 = ex * ex + ey * ey
            if d2 < best_d2:
                best_d2 = d2
                best_i = i
                best_s = ss[i] + f * (ss[i + 1] - ss[i])
        return math.sqrt(best_d2), best_s, best_i

    def heading_deg(self, segment: int) -> float:
        """Direction of a segment, clockwise from north, 0..360 [deg]."""
        dx = self.x_m[segment + 1] - self.x_m[segment]
        dy = self.y_m[segment + 1] - self.y_m[segment]
        return math.degrees(math.atan2(dx, dy)) % 360.0


def path_of(route: Route) -> RoutePath | None:
    """The route's reference path from its ``polyline`` key, or None when it has none.

    Raises
    ------
    RoutesError
        When ``polyline`` is there but is not a list of at least 2 ``[lat, lon]`` pairs of
        finite numbers with a length (the message names the route).
    """
    line = route.extra.get("polyline")
    if line is None:
        return None
    if not isinstance(line, list | tuple):
        raise RoutesError(f"route {route.id!r}: polyline must be a list of [lat, lon] pairs")
    lat: list[float] = []
    lon: list[float] = []
    for p in line:
        if not (isinstance(p, list | tuple) and len(p) == 2):
            raise RoutesError(f"route {route.id!r}: polyline must be a list of [lat, lon] pairs")
        try:
            lat.append(float(p[0]))
            lon.append(float(p[1]))
        except (TypeError, ValueError):
            raise RoutesError(
                f"route {route.id!r}: polyline points must be numbers [lat, lon]"
            ) from None
    return RoutePath(route.id, lat, lon)


class PathTracker:
    """One bus following one reference path (module docstring).

    Parameters
    ----------
    path : RoutePath
        The path.
    on_m : float
        Within this distance of the line the bus is on it (rejoin) [m].
    off_m : float
        Farther than this from the line counts towards leaving it [m].
    off_after_m : float
        Odometer distance the bus must be farther than ``off_m`` before it has left (GPS
        noise and a jump are not a diversion) [m].
    search_every_m : float
        While off the path, look for it again once per this much odometer [m].

    Attributes
    ----------
    state : int
        ON or OFF.
    s_m : float
        Distance along the path of the last on-path match [m].
    offset_m : float
        Distance of the last sample from the line (NaN before the first fix) [m].
    last_on_odometer_m, last_on_time_s : float
        Odometer and time of the last sample within ``off_m`` of the line [m], [s].
    """

    __slots__ = (
        "path",
        "on_m",
        "off_m",
        "off_after_m",
        "search_every_m",
        "state",
        "s_m",
        "seg",
        "offset_m",
        "last_on_odometer_m",
        "last_on_time_s",
        "last_odometer_m",
        "next_search_m",
        "hits",
        "last_lat_deg",
        "last_lon_deg",
    )

    def __init__(
        self,
        path: RoutePath,
        on_m: float = 30.0,
        off_m: float = 60.0,
        off_after_m: float = 60.0,
        search_every_m: float = 10.0,
    ) -> None:
        self.path = path
        self.on_m = on_m
        self.off_m = off_m
        self.off_after_m = off_after_m
        self.search_every_m = search_every_m
        self.state = ON
        self.s_m = 0.0
        self.seg = 0
        self.offset_m = math.nan
        self.last_on_odometer_m = math.nan
        self.last_on_time_s = math.nan
        self.last_odometer_m = math.nan
        self.next_search_m = -math.inf
        self.hits = 0
        self.last_lat_deg = math.nan
        self.last_lon_deg = math.nan

    def start(self, odometer_m: float, time_s: float) -> None:
        """Begin at the path's start (the departure) [m], [s]."""
        self.state = ON
        self.s_m = 0.0
        self.seg = 0
        self.last_on_odometer_m = odometer_m
        self.last_on_time_s = time_s
        self.last_odometer_m = odometer_m
        self.next_search_m = -math.inf
        self.hits = 0

    def update(
        self, lat_deg: float, lon_deg: float, heading_deg: float, odometer_m: float, time_s: float
    ) -> int:
        """Take one sample; return NONE, DIVERTED or REJOINED. A NaN position changes
        nothing (a GPS dropout is not a diversion)."""
        if not (lat_deg == lat_deg and lon_deg == lon_deg):
            return NONE
        if lat_deg == self.last_lat_deg and lon_deg == self.last_lon_deg:
            # the same fix again: a held position (a dropout the cleaner bridged) says
            # nothing about where the bus is now; the odometer runs on
            return NONE
        self.last_lat_deg = lat_deg
        self.last_lon_deg = lon_deg
        path = self.path
        x, y = path.xy(lat_deg, lon_deg)
        moved = odometer_m - self.last_odometer_m
        if not moved > 0.0:
            moved = 0.0
        self.last_odometer_m = odometer_m
        if self.state == ON:
            # the window: from just behind the last match to as far as the bus has driven
            # since (a GPS dropout or a slow feed moves it far along at once)
            since = odometer_m - self.last_on_odometer_m
            if not since > 0.0:
                since = 0.0
            lo, hi = path.segments_between(
                self.s_m - 30.0, self.s_m + 60.0 + 1.5 * since + 3.0 * moved
            )
            dist, s, seg = path.nearest(x, y, lo, hi)
            self.offset_m = dist
            if dist <= self.off_m:
                if s > self.s_m:
                    self.s_m = s
                    self.seg = seg
                self.last_on_odometer_m = odometer_m
                self.last_on_time_s = time_s
                return NONE
            if odometer_m - self.last_on_odometer_m >= self.off_after_m:
                self.state = OFF
                self.hits = 0
                self.next_search_m = odometer_m
                return DIVERTED
            return NONE
        # OFF: look ahead of the last on-path point, as far as the bus has driven since
        if odometer_m < self.next_search_m:
            return NONE
        self.next_search_m = odometer_m + self.search_every_m
        ahead = odometer_m - self.last_on_odometer_m
        lo, hi = path.segments_between(self.s_m - 30.0, self.s_m + ahead + 100.0)
        dist, s, seg = path.nearest(x, y, lo, hi)
        self.offset_m = dist
        if (
            dist <= self.on_m
            and heading_deg == heading_deg
            and heading_difference_deg(heading_deg, path.heading_deg(seg)) < 60.0
        ):
            self.hits += 1
            if self.hits >= 2:
                self.state = ON
                self.s_m = s
                self.seg = seg
                self.last_on_odometer_m = odometer_m
                self.last_on_time_s = time_s
                return REJOINED
        else:
            self.hits = 0
        return NONE

    # ------------------------------------------------------------------ state (snapshots)
    def get_state(self) -> dict[str, Any]:
        """The tracker's fields as plain data (the path is named by its route id)."""
        return {
            "route": self.path.route_id,
            "on_m": self.on_m,
            "off_m": self.off_m,
            "off_after_m": self.off_after_m,
            "search_every_m": self.search_every_m,
            "state": self.state,
            "s_m": self.s_m,
            "seg": self.seg,
            "offset_m": self.offset_m,
            "last_on_odometer_m": self.last_on_odometer_m,
            "last_on_time_s": self.last_on_time_s,
            "last_odometer_m": self.last_odometer_m,
            "next_search_m": self.next_search_m,
            "hits": self.hits,
            "last_lat_deg": self.last_lat_deg,
            "last_lon_deg": self.last_lon_deg,
        }

    @classmethod
    def from_state(cls, state: dict[str, Any], path: RoutePath) -> PathTracker:
        """Inverse of :meth:`get_state` with the path its route id names."""
        t = cls(
            path,
            float(state["on_m"]),
            float(state["off_m"]),
            float(state["off_after_m"]),
            float(state["search_every_m"]),
        )
        t.state = int(state["state"])
        t.s_m = float(state["s_m"])
        t.seg = int(state["seg"])
        t.offset_m = float(state["offset_m"])
        t.last_on_odometer_m = float(state["last_on_odometer_m"])
        t.last_on_time_s = float(state["last_on_time_s"])
        t.last_odometer_m = float(state["last_odometer_m"])
        t.next_search_m = float(state["next_search_m"])
        t.hits = int(state["hits"])
        t.last_lat_deg = float(state["last_lat_deg"])
        t.last_lon_deg = float(state["last_lon_deg"])
        return t
