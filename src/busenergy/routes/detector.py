"""Geofence trip detection for one vehicle (SYSTEM.md 4, CONTRACT.md "Routes file").

A streaming state machine, O(routes) per sample (the candidate routes of the bus)::

    IDLE --2 samples in a start zone--> ARMED --moves off (speed > v_move)--> RUNNING
    ARMED --leaves the zone without moving--> RUNNING (passed through)
    ARMED --moves off or leaves with the wrong heading--> IDLE (DISARM: not this route)
    RUNNING --stands still again before it has left the start zone--> RUNNING (RESTART)
    RUNNING --2 samples in the stop zone--> ARRIVING
    ARRIVING --first standstill in the zone, or leaving it--> IDLE (trip ended)
    RUNNING/ARRIVING --distance or time far beyond the reference--> IDLE (abandoned)
    RUNNING --2 samples in another route's start zone--> IDLE (abandoned: left its route)

**Departure** (CONTRACT.md: "the moment it starts moving on the route after standing in,
or passing through, the start zone"): the trip starts at the *last standstill inside the
start zone before the bus leaves the zone*, or, when it never stands still there, at the
sample that armed it. While ARMED every standstill in the zone is the new departure
anchor; a bus that creeps a few metres inside the zone and stops again has not departed:
once moving the trip is estimated at once, but a standstill still inside the start zone
(RESTART) moves its start there. The restart test is positional only and ends for good
once the bus has been outside the zone's box. Waiting, charging or creeping at the
terminal is never trip energy.

**Arrival**: the first standstill in the stop zone, or the last sample inside it when it
never stands still there.

**Heading at standstill.** GPS heading wanders while a bus stands, so no decision depends
on a standing sample's heading: in IDLE and ARMED a standing sample is tested by the
zone's box alone, and the heading is checked when the bus moves off (a bus that moves
off with the wrong heading has not departed on this route: DISARM, or the route whose
start zone matches the heading when zones share a box); while RUNNING a standing sample
is tested with the last heading measured while moving (speed above ``stand_speed_m_s``).

The detector only classifies samples; the engine keeps the energies and the anchors.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from busenergy.routes.config import Route, Zone, heading_difference_deg

#: Detector states.
IDLE, ARMED, RUNNING, ARRIVING = 0, 1, 2, 3
STATE_NAMES = ("idle", "armed", "running", "arriving")

#: Events returned by :meth:`TripDetector.update`.
NONE = 0
ARM = 1  # armed at a start zone: this sample is the departure anchor
ANCHOR = 2  # still standing in the start zone: this sample is the new departure anchor
DEPART = 3  # the trip started at the anchor; this sample is its first moving sample
END_HERE = 4  # the trip ended at this sample (standstill in the stop zone)
END_BEFORE = 5  # the trip ended at the previous sample (the bus left the stop zone)
ABANDON = 6  # the trip is abandoned at this sample (left its route / far too long)
RESTART = 7  # stood still again in the start zone after departing: new anchor, trip restarts
DISARM = 8  # armed, but moved off with another route's heading: no trip, forget the anchor
EVENT_NAMES = (
    "none",
    "arm",
    "anchor",
    "depart",
    "end_here",
    "end_before",
    "abandon",
    "restart",
    "disarm",
)


def _in_box(zone: Zone, lat_deg: float, lon_deg: float) -> bool:
    """The zone's position test alone (no heading); NaN never matches."""
    return abs(lat_deg - zone.lat) < zone.lat_range and abs(lon_deg - zone.lon) < zone.lon_range


class TripDetector:
    """Trip detector for one vehicle over a set of candidate routes.

    Parameters
    ----------
    routes : sequence of Route
        Routes the bus may drive (all routes, or those matching its scheduled id).
    stand_speed_m_s : float
        At or below this speed the bus stands still [m/s].
    move_speed_m_s : float
        Above this speed the bus has departed [m/s].

    Attributes
    ----------
    state : int
        One of IDLE, ARMED, RUNNING, ARRIVING.
    route : Route or None
        Route of the armed or running trip.
    abandon_reason : str
        Why the last ABANDON was returned: ``too_long`` (past the distance or duration
        limit) or ``left_route`` (armed at another route's start).
    """

    __slots__ = (
        "routes",
        "stand_speed_m_s",
        "move_speed_m_s",
        "state",
        "route",
        "_start_hits",
        "_stop_hits",
        "_prev_in_start",
        "_moving_heading_deg",
        "_left_start",
        "max_distance_m",
        "max_duration_s",
        "start_time_s",
        "start_distance_m",
        "abandon_reason",
    )

    def __init__(
        self, routes: Sequence[Route], stand_speed_m_s: float = 0.3, move_speed_m_s: float = 1.0
    ) -> None:
        self.routes = tuple(routes)
        self.stand_speed_m_s = stand_speed_m_s
        self.move_speed_m_s = move_speed_m_s
        self.state = IDLE
        self.route: Route | None = None
        self._start_hits = [0] * len(self.routes)
        self._stop_hits = 0
        self._prev_in_start = False
        # the last heading measured while moving (NaN before the first moving sample)
        self._moving_heading_deg = math.nan
        self._left_start = False
        self.max_distance_m = math.inf
        self.max_duration_s = math.inf
        self.start_time_s = math.nan
        self.start_distance_m = math.nan
        self.abandon_reason = ""

    def set_routes(self, routes: Sequence[Route]) -> None:
        """Change the candidate routes (a new scheduled route id); only while IDLE."""
        if self.state == IDLE:
            self.routes = tuple(routes)
            self._start_hits = [0] * len(self.routes)

    def set_limits(self, max_distance_m: float, max_duration_s: float) -> None:
        """Distance and duration after which the running trip is abandoned [m], [s]."""
        self.max_distance_m = max_distance_m
        self.max_duration_s = max_duration_s

    def begin(self, time_s: float, distance_m: float) -> None:
        """Record where the trip starts (the departure anchor) [s], [m]."""
        self.start_time_s = time_s
        self.start_distance_m = distance_m

    def _depart(self) -> int:
        self.state = RUNNING
        self._stop_hits = 0
        self._left_start = False
        return DEPART

    def update(
        self,
        lat_deg: float,
        lon_deg: float,
        heading_deg: float,
        speed_m_s: float,
        time_s: float,
        distance_m: float,
    ) -> int:
        """Classify one cleaned sample; return an event code (module constants)."""
        state = self.state
        standing = not speed_m_s > self.stand_speed_m_s  # NaN speed counts as standing
        if not standing:
            self._moving_heading_deg = heading_deg
        if state == IDLE:
            hits = self._start_hits
            for i, r in enumerate(self.routes):
                z = r.start
                # standing: the box alone (the heading is checked when the bus moves off)
                if _in_box(z, lat_deg, lon_deg) and (
                    standing or heading_difference_deg(heading_deg, z.heading) < z.heading_range
                ):
                    hits[i] += 1
                    if hits[i] >= 2:
                        self.state = ARMED
                        self.route = r
                        self._prev_in_start = True
                        for j in range(len(hits)):
                            hits[j] = 0
                        if speed_m_s > self.move_speed_m_s:
                            # passing through: depart right away from this sample
                            return self._depart()
                        return ARM
                else:
                    hits[i] = 0
            return NONE
        route = self.route
        if route is None:  # cannot happen: every non-IDLE state has a route
            self._reset()
            return NONE
        if state == ARMED:
            inside = _in_box(route.start, lat_deg, lon_deg)
            if standing:
                # a standstill in the box is the new anchor, whatever the heading says; a
                # standing sample outside it (a GPS jump) is no departure
                return ANCHOR if inside else NONE
            if speed_m_s > self.move_speed_m_s or not inside:
                # moving off or leaving: now the heading must say this route
                z = route.start
                if heading_difference_deg(heading_deg, z.heading) < z.heading_range:
                    return self._depart()
                for r in self.routes:
                    if r is not route and r.start.contains(lat_deg, lon_deg, heading_deg):
                        self.route = r  # zones sharing a box: the heading picks the route
                        return self._depart()
                self._reset()
                return DISARM
            return NONE  # creeping inside the zone: not departed yet
        if standing:
            heading_deg = self._moving_heading_deg  # the standing sample's own is noise
        # RUNNING or ARRIVING
        if (
            distance_m - self.start_distance_m > self.max_distance_m
            or time_s - self.start_time_s > self.max_duration_s
        ):
            self._reset()
            self.abandon_reason = "too_long"
            return ABANDON
        stop = route.stop
        if state == RUNNING:
            # box test first (cheap), heading only inside the box
            if (
                -stop.lat_range < lat_deg - stop.lat < stop.lat_range
                and -stop.lon_range < lon_deg - stop.lon < stop.lon_range
                and stop.contains(lat_deg, lon_deg, heading_deg)
            ):
                self._stop_hits += 1
                if self._stop_hits >= 2:
                    self.state = ARRIVING
                    if speed_m_s <= self.stand_speed_m_s:
                        self._reset()
                        return END_HERE
            else:
                self._stop_hits = 0
                # the bus armed at another route's start: it left this route (diversion,
                # a route it does not know) and must not take the next trip along
                if len(self.routes) > 1 and self._other_start(route, lat_deg, lon_deg, heading_deg):
                    self._reset()
                    self.abandon_reason = "left_route"
                    return ABANDON
                # stood still again before leaving the start zone: it crept, the real
                # departure is later (position only; over once it has left the box)
                if not self._left_start:
                    if not _in_box(route.start, lat_deg, lon_deg):
                        self._left_start = True
                    elif standing:
                        return RESTART
            return NONE
        # ARRIVING
        inside = (
            abs(lat_deg - stop.lat) < stop.lat_range and abs(lon_deg - stop.lon) < stop.lon_range
        )
        if not inside:
            self._reset()
            return END_BEFORE
        if speed_m_s <= self.stand_speed_m_s:
            self._reset()
            return END_HERE
        return NONE

    def _other_start(
        self, route: Route, lat_deg: float, lon_deg: float, heading_deg: float
    ) -> bool:
        """Count samples in other routes' start zones; True at the second in a row."""
        hits = self._start_hits
        found = False
        for i, r in enumerate(self.routes):
            if r is route or r.start == route.start:
                continue
            if r.start.contains(lat_deg, lon_deg, heading_deg):
                hits[i] += 1
                if hits[i] >= 2:
                    found = True
            else:
                hits[i] = 0
        if found:
            for j in range(len(hits)):
                hits[j] = 0
        return found

    def cancel(self) -> None:
        """Drop the armed or running trip (the engine abandoned it)."""
        self._reset()

    def _reset(self) -> None:
        self.state = IDLE
        self.route = None
        self._stop_hits = 0
        self.max_distance_m = math.inf
        self.max_duration_s = math.inf

    # ------------------------------------------------------------------ state (snapshots)
    def get_state(self) -> dict[str, Any]:
        """Every field of the detector as plain data, for :mod:`busenergy.engine.snapshot`.

        Routes are named by id (``routes``: the candidates in order; ``route``: the armed
        or running one, ``""`` for none).
        """
        route = self.route
        return {
            "routes": [r.id for r in self.routes],
            "route": "" if route is None else route.id,
            "stand_speed_m_s": self.stand_speed_m_s,
            "move_speed_m_s": self.move_speed_m_s,
            "state": self.state,
            "start_hits": list(self._start_hits),
            "stop_hits": self._stop_hits,
            "prev_in_start": self._prev_in_start,
            "moving_heading_deg": self._moving_heading_deg,
            "left_start": self._left_start,
            "max_distance_m": self.max_distance_m,
            "max_duration_s": self.max_duration_s,
            "start_time_s": self.start_time_s,
            "start_distance_m": self.start_distance_m,
            "abandon_reason": self.abandon_reason,
        }

    def set_state(
        self, state: dict[str, Any], routes: Sequence[Route], route: Route | None
    ) -> None:
        """Inverse of :meth:`get_state`, with the routes its ids name (the caller resolves
        them, so that they are the very objects of the engine's route set).

        Raises KeyError, TypeError or ValueError for a state that is incomplete or
        inconsistent.
        """
        hits = [int(h) for h in state["start_hits"]]
        if len(hits) != len(routes):
            raise ValueError(f"{len(hits)} start-zone counts for {len(routes)} routes")
        code = int(state["state"])
        if not 0 <= code < len(STATE_NAMES):
            raise ValueError(f"unknown detector state {code}")
        if code != IDLE and route is None:
            raise ValueError(f"detector state {STATE_NAMES[code]} without a route")
        self.routes = tuple(routes)
        self.route = route
        self.stand_speed_m_s = float(state["stand_speed_m_s"])
        self.move_speed_m_s = float(state["move_speed_m_s"])
        self.state = code
        self._start_hits = hits
        self._stop_hits = int(state["stop_hits"])
        self._prev_in_start = bool(state["prev_in_start"])
        self._moving_heading_deg = float(state["moving_heading_deg"])
        self._left_start = bool(state["left_start"])
        self.max_distance_m = float(state["max_distance_m"])
        self.max_duration_s = float(state["max_duration_s"])
        self.start_time_s = float(state["start_time_s"])
        self.start_distance_m = float(state["start_distance_m"])
        self.abandon_reason = str(state["abandon_reason"])
