"""A bus's service day as one continuous timeline of samples.

depot (standing) -> deadhead to the first terminal -> [layover at the start terminal
(standing, boarding, charging if a charger is there) -> trip (departure to the arrival
standstill at the last stop) -> alighting at the last stop -> (short deadhead when the
next trip starts elsewhere)] x trips -> deadhead back to the depot -> standing.

The timeline holds kinematics, position and what the physics and the auxiliaries need;
no energy. One Python loop per piece (stop, layover, trip), arrays inside.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from busenergy.errors import SimulationError
from busenergy.sim.driver import DriverProfile, Motion, plan_motion, sample_motion
from busenergy.sim.people import dwell_time_s, mass_kg, stop_flows
from busenergy.sim.route_geometry import RouteGeometry, Stop
from busenergy.sim.synthetic import _bearing_deg, _grade, local_xy_m, offset_latlon, path_geometry
from busenergy.sim.traffic import queue_halts, signal_halts, speed_factor
from busenergy.sim.vehicles import BusType

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class TripRecord:
    """Where a trip sits in a timeline.

    Attributes
    ----------
    trip_index : Trip number within the bus day, from 0 [1].
    route_id : Scheduled route.
    start_index : Sample of the departure from the start terminal: the last standstill
        there before the bus leaves the start zone, the detector's departure rule
        (busenergy.routes.detector); the layover, boarding and charging before it are not
        the trip's [1].
    end_index : Sample of the arrival standstill at the last stop (exclusive end of the
        trip's samples) [1].
    diverted : True when the trip left the route and never reached the stop zone.
    detour_m : (issue 12 point 8) Route distance where the trip left the route on a detour
        and came back to it ( :func:`detour_geometry`); NaN for no detour [m].
    """

    trip_index: int
    route_id: str
    start_index: int
    end_index: int
    diverted: bool
    detour_m: float = float("nan")


@dataclass
class Timeline:
    """Per-sample arrays of a bus day, shape (n,), indexed by sample (sample i covers
    [t_i, t_i + dt)). ``route_code`` indexes ``route_ids`` (-1: none)."""

    dt_s: float
    speed_m_s: FloatArray
    accel_m_s2: FloatArray
    distance_m: FloatArray
    lat_deg: FloatArray
    lon_deg: FloatArray
    heading_deg: FloatArray
    grade: FloatArray
    passengers: FloatArray
    doors_open: npt.NDArray[np.bool_]
    kneeling: npt.NDArray[np.bool_]
    charge_ok: npt.NDArray[np.bool_]
    route_code: npt.NDArray[np.int16]
    route_ids: tuple[str, ...]
    trips: tuple[TripRecord, ...]

    @property
    def n(self) -> int:
        """Number of samples [1]."""
        return len(self.speed_m_s)


def _circ_interp(x: FloatArray, xp: FloatArray, fp_deg: FloatArray) -> FloatArray:
    r = np.deg2rad(fp_deg)
    s = np.interp(x, xp, np.sin(r))
    c = np.interp(x, xp, np.cos(r))
    return np.asarray(np.mod(np.rad2deg(np.arctan2(s, c)), 360.0), dtype=float)


@dataclass
class _Builder:
    dt_s: float
    route_ids: list[str]
    parts: dict[str, list[npt.NDArray[np.generic]]] = field(default_factory=dict)
    n: int = 0
    pending_ds: float = 0.0
    trips: list[TripRecord] = field(default_factory=list)

    def code(self, route_id: str | None) -> int:
        if route_id is None:
            return -1
        if route_id not in self.route_ids:
            self.route_ids.append(route_id)
        return self.route_ids.index(route_id)

    def _add(self, **cols: npt.NDArray[np.generic]) -> None:
        for k, v in cols.items():
            self.parts.setdefault(k, []).append(v)
        self.n += len(cols["speed"])

    def stand(
        self,
        geometry: RouteGeometry,
        s_m: float,
        duration_s: float,
        route_id: str | None,
        passengers: FloatArray | float,
        doors: npt.NDArray[np.bool_] | None = None,
        charge: npt.NDArray[np.bool_] | None = None,
    ) -> int:
        n = max(1, int(round(duration_s / self.dt_s)))
        lat = float(np.interp(s_m, geometry.distance_m, geometry.lat_deg))
        lon = float(np.interp(s_m, geometry.distance_m, geometry.lon_deg))
        head = float(_circ_interp(np.array([s_m]), geometry.distance_m, geometry.heading_deg)[0])
        ds = np.zeros(n)
        ds[0] = self.pending_ds
        self.pending_ds = 0.0
        self._add(
            speed=np.zeros(n),
            accel=np.zeros(n),
            ds=ds,
            lat=np.full(n, lat),
            lon=np.full(n, lon),
            heading=np.full(n, head),
            grade=np.zeros(n),
            pax=np.broadcast_to(np.asarray(passengers, dtype=float), (n,)).copy(),
            doors=np.zeros(n, bool) if doors is None else doors[:n],
            kneel=np.zeros(n, bool),
            charge=np.zeros(n, bool) if charge is None else charge[:n],
            route=np.full(n, self.code(route_id), np.int16),
        )
        return n

    def drive(
        self,
        geometry: RouteGeometry,
        motion: Motion,
        route_id: str | None,
        passengers: FloatArray | float,
        doors: npt.NDArray[np.bool_] | None = None,
        kneel: npt.NDArray[np.bool_] | None = None,
    ) -> int:
        sm = sample_motion(motion, self.dt_s)
        n = len(sm.time_s)
        s = sm.distance_m
        ds = np.diff(s, prepend=motion.distance_m[0])
        ds[0] += self.pending_ds
        self.pending_ds = float(motion.distance_m[-1] - s[-1])
        gi = np.clip(
            np.searchsorted(geometry.distance_m, s, side="left"), 1, len(geometry.distance_m) - 1
        )
        self._add(
            speed=sm.speed_m_s,
            accel=sm.accel_m_s2,
            ds=ds,
            lat=np.interp(s, geometry.distance_m, geometry.lat_deg),
            lon=np.interp(s, geometry.distance_m, geometry.lon_deg),
            heading=_circ_interp(s, geometry.distance_m, geometry.heading_deg),
            grade=geometry.grade[gi],
            pax=np.broadcast_to(np.asarray(passengers, dtype=float), (n,)).copy(),
            doors=np.zeros(n, bool) if doors is None else doors,
            kneel=np.zeros(n, bool) if kneel is None else kneel,
            charge=np.zeros(n, bool),
            route=np.full(n, self.code(route_id), np.int16),
        )
        return n

    def build(self) -> Timeline:
        c = {k: np.concatenate(v) for k, v in self.parts.items()}
        return Timeline(
            dt_s=self.dt_s,
            speed_m_s=c["speed"],
            accel_m_s2=c["accel"],
            distance_m=np.cumsum(c["ds"]),
            lat_deg=c["lat"],
            lon_deg=c["lon"],
            heading_deg=c["heading"],
            grade=c["grade"],
            passengers=c["pax"],
            doors_open=c["doors"].astype(bool),
            kneeling=c["kneel"].astype(bool),
            charge_ok=c["charge"].astype(bool),
            route_code=c["route"].astype(np.int16),
            route_ids=tuple(self.route_ids),
            trips=tuple(self.trips),
        )


def connector(
    route_id: str,
    lat0: float,
    lon0: float,
    head0: float,
    lat1: float,
    lon1: float,
    head1: float,
    elev0: float,
    elev1: float,
    lead_m: float = 80.0,
) -> RouteGeometry:
    """A deadhead path: ahead of the start along ``head0``, then to a point behind the
    target, arriving along ``head1``."""
    h0, h1 = np.deg2rad(head0), np.deg2rad(head1)
    la_a, lo_a = offset_latlon(lat0, lon0, lead_m * np.sin(h0), lead_m * np.cos(h0))
    la_b, lo_b = offset_latlon(lat1, lon1, -lead_m * np.sin(h1), -lead_m * np.cos(h1))
    lat = np.array([lat0, float(la_a), float(la_b), lat1])
    lon = np.array([lon0, float(lo_a), float(lo_b), lon1])
    return path_geometry(route_id, lat, lon, np.array([elev0, elev0, elev1, elev1]))


def diverted_geometry(
    geometry: RouteGeometry, divert_at_m: float, offset_m: float = 300.0
) -> RouteGeometry:
    """The route up to ``divert_at_m``, then a path that drifts ``offset_m`` to the right
    over 200 m and runs parallel to the route to its end (never reaching the stop zone)."""
    d = np.arange(0.0, geometry.length_m, 5.0)
    lat = np.interp(d, geometry.distance_m, geometry.lat_deg)
    lon = np.interp(d, geometry.distance_m, geometry.lon_deg)
    head = np.deg2rad(_circ_interp(d, geometry.distance_m, geometry.heading_deg))
    ramp = offset_m * np.clip((d - divert_at_m) / 200.0, 0.0, 1.0)
    ramp = offset_m * 0.5 * (1 - np.cos(np.pi * ramp / offset_m))
    la, lo = offset_latlon(lat, lon, ramp * np.cos(head), -ramp * np.sin(head))
    g = path_geometry(
        f"{geometry.route_id}-diverted",
        la,
        lo,
        np.interp(d, geometry.distance_m, geometry.elevation_m),
        np.interp(d, geometry.distance_m, geometry.speed_limit_m_s),
        step_m=5.0,
    )
    stops = tuple(s for s in geometry.stops if s.distance_m < divert_at_m) + (
        Stop(g.length_m, "diversion end", float(g.lat_deg[-1]), float(g.lon_deg[-1])),
    )
    return RouteGeometry(
        route_id=g.route_id,
        name=g.name,
        distance_m=g.distance_m,
        lat_deg=g.lat_deg,
        lon_deg=g.lon_deg,
        elevation_m=g.elevation_m,
        grade=g.grade,
        heading_deg=g.heading_deg,
        speed_limit_m_s=g.speed_limit_m_s,
        stops=stops,
        signals_m=geometry.signals_m[geometry.signals_m < divert_at_m],
    )


def detour_geometry(
    geometry: RouteGeometry,
    at_m: float,
    span_m: float = 500.0,
    offset_m: float = 250.0,
    ramp_m: float = 150.0,
) -> RouteGeometry:
    """(issue 12 point 8) The route with a detour that comes back: from ``at_m`` the path
    moves ``offset_m`` to the right over ``ramp_m``, runs parallel to the route for
    ``span_m`` and returns over ``ramp_m``, then follows the route to its end (roadworks).

    The stops the detour passes by are skipped; the road's height and speed limits are
    the route's at the same route distance; the geometry is longer than the route by what
    the detour adds. Raises SimulationError when the detour does not fit in the route.
    """
    if not (0.0 < at_m and at_m + span_m + 2 * ramp_m < geometry.length_m):
        raise SimulationError(
            f"route {geometry.route_id!r}: a detour at {at_m:.0f} m of {span_m + 2 * ramp_m:.0f}"
            f" m does not fit in its {geometry.length_m:.0f} m"
        )
    base = np.append(np.arange(0.0, geometry.length_m, 5.0), geometry.length_m)
    lat = np.interp(base, geometry.distance_m, geometry.lat_deg)
    lon = np.interp(base, geometry.distance_m, geometry.lon_deg)
    head = np.deg2rad(_circ_interp(base, geometry.distance_m, geometry.heading_deg))
    end_m = at_m + span_m + 2 * ramp_m
    up = np.clip((base - at_m) / ramp_m, 0.0, 1.0)
    down = np.clip((end_m - base) / ramp_m, 0.0, 1.0)
    share = np.minimum(up, down)
    off = offset_m * 0.5 * (1.0 - np.cos(np.pi * share))
    la, lo = offset_latlon(lat, lon, off * np.cos(head), -off * np.sin(head))
    x, y = local_xy_m(la, lo, float(la[0]), float(lo[0]))
    d = np.concatenate(([0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))))
    elev = np.interp(base, geometry.distance_m, geometry.elevation_m)
    lim = np.interp(base, geometry.distance_m, geometry.speed_limit_m_s)

    def moved(route_m: float) -> float:
        return float(np.interp(route_m, base, d))

    stops = tuple(
        Stop(moved(st.distance_m), st.name, st.lat_deg, st.lon_deg, st.request)
        for st in geometry.stops
        if not (at_m <= st.distance_m <= end_m)
    )
    sig = geometry.signals_m[(geometry.signals_m < at_m) | (geometry.signals_m > end_m)]
    return RouteGeometry(
        route_id=geometry.route_id,
        name=geometry.name,
        distance_m=d,
        lat_deg=la,
        lon_deg=lo,
        elevation_m=elev,
        grade=_grade(d, elev),
        heading_deg=_bearing_deg(x, y),
        speed_limit_m_s=lim,
        stops=stops,
        signals_m=np.interp(sig, base, d),
        attribution=geometry.attribution,
    )


@dataclass(frozen=True)
class DayPlan:
    """What a bus does on a day.

    Attributes
    ----------
    trips : Route geometries of the trips in order.
    depot_lat, depot_lon : Depot position [deg].
    start_s : Seconds after local midnight when the log starts at the depot [s].
    diverted : Indices of the trips that divert.
    charger : True when the terminals have chargers.
    detours : (issue 12 point 8) (trip index, share of the route's length where it leaves
        the route) of the trips that take a detour and come back.
    load_factors : (issue 12 point 2) Demand factor of each trip (boarding at the start
        terminal and at the stops); empty: 1 for every trip.
    """

    trips: tuple[RouteGeometry, ...]
    depot_lat: float
    depot_lon: float
    start_s: float
    diverted: frozenset[int] = frozenset()
    charger: bool = False
    layover_s: tuple[float, float] = (360.0, 720.0)
    detours: tuple[tuple[int, float], ...] = ()
    load_factors: tuple[float, ...] = ()


def _far(a_lat: float, a_lon: float, b_lat: float, b_lon: float) -> bool:
    x, y = local_xy_m(b_lat, b_lon, a_lat, a_lon)
    return bool(np.hypot(x, y) > 30.0)


def _trip_piece(
    b: _Builder,
    bus: BusType,
    geometry: RouteGeometry,
    route_id: str,
    hour: float,
    driver: DriverProfile,
    rng: np.random.Generator,
    boarding0: int,
    flows_rest: list[int],
    diverted: bool,
    demand_scale: float = 1.0,
) -> tuple[int, int]:
    """Append a trip; returns (n samples, passengers on arrival)."""
    stops = geometry.stops
    n_st = len(stops)
    flows = stop_flows(n_st, hour, bus.capacity_passengers, rng, demand_scale=demand_scale)
    onboard = boarding0
    served: list[tuple[float, float, int, int, bool]] = []  # pos, dwell, board, alight, kneel
    pax_after: list[int] = []
    for i in range(1, n_st - 1):
        alight = int(min(onboard, rng.binomial(onboard, min(1.0, 1.0 / (n_st - 1 - i)))))
        board = int(min(flows.boarding[i], bus.capacity_passengers - (onboard - alight)))
        if stops[i].request and board == 0 and alight == 0:
            continue
        dwell = float(dwell_time_s(np.array([board]), np.array([alight]), rng)[0])
        onboard = onboard - alight + board
        served.append(
            (stops[i].distance_m, dwell, board, alight, bool(board > 0 and rng.random() < 0.25))
        )
        pax_after.append(onboard)
    end_m = geometry.length_m
    halts = [(p, w) for p, w, *_ in served]
    halts += [
        h
        for h in signal_halts(geometry.signals_m, 0.0, end_m, hour, rng)
        if all(abs(h[0] - p) > 20.0 for p, *_ in served)
    ]
    halts += queue_halts(0.0, end_m, hour, rng)
    mean_pax = 0.5 * (boarding0 + (np.mean(pax_after) if pax_after else boarding0))
    motion = plan_motion(
        geometry,
        0.0,
        end_m,
        halts,
        driver,
        float(speed_factor(hour)),
        float(mass_kg(bus, mean_pax)),
        bus.drivetrain.motor_power_max_w,
        rng,
        bus.chassis.rotating_mass_factor,
    )
    # door windows and passenger steps from the waits at served stops
    tk, sk = motion.time_s, motion.distance_m
    n = max(1, int(np.ceil(motion.duration_s / b.dt_s - 1e-9)))
    t = np.arange(n) * b.dt_s
    pax = np.full(n, float(boarding0))
    doors = np.zeros(n, bool)
    kneel = np.zeros(n, bool)
    wait_k = np.flatnonzero((np.diff(sk) == 0) & (np.diff(tk) > 0))
    for (pos, _dwell, _bd, _al, kn), after in zip(served, pax_after, strict=True):
        j = wait_k[np.argmin(np.abs(sk[wait_k] - pos))] if len(wait_k) else None
        if j is None or abs(sk[j] - pos) > 1.0:
            continue
        t0, t1 = tk[j], tk[j + 1]
        doors |= (t >= t0 + 1.5) & (t < t1 - 1.5)
        if kn:
            kneel |= (t >= t0 + 1.0) & (t < min(t1 - 2.0, t0 + 9.0))
        pax[t >= 0.5 * (t0 + t1)] = float(after)
    b.drive(geometry, motion, route_id, pax, doors, kneel)
    flows_rest.append(onboard)
    return n, onboard


def build_day(
    bus: BusType,
    plan: DayPlan,
    driver: DriverProfile,
    rng: np.random.Generator,
    dt_s: float = 0.1,
) -> Timeline:
    """Build the timeline of one bus day (see the module docstring)."""
    if not plan.trips:
        raise SimulationError("a service day needs at least one trip")
    b = _Builder(dt_s=dt_s, route_ids=[])
    first = plan.trips[0]
    depot_elev = float(first.elevation_m[0])
    # depot: stand, then deadhead to the first terminal
    depot_geom = connector(
        "depot",
        plan.depot_lat,
        plan.depot_lon,
        0.0,
        plan.depot_lat,
        plan.depot_lon + 1e-3,
        90.0,
        depot_elev,
        depot_elev,
    )
    b.stand(depot_geom, 0.0, 180.0, None, 0.0)
    prev_lat, prev_lon, prev_head, prev_elev = plan.depot_lat, plan.depot_lon, 0.0, depot_elev

    def clock_h() -> float:
        return (plan.start_s + b.n * dt_s) / 3600.0

    def deadhead(to: RouteGeometry, name: str) -> None:
        nonlocal prev_lat, prev_lon, prev_head, prev_elev
        g = connector(
            name,
            prev_lat,
            prev_lon,
            prev_head,
            float(to.lat_deg[0]),
            float(to.lon_deg[0]),
            float(to.heading_deg[0]),
            prev_elev,
            float(to.elevation_m[0]),
        )
        halts = queue_halts(0.0, g.length_m, clock_h(), rng)
        m = plan_motion(
            g,
            0.0,
            g.length_m,
            halts,
            driver,
            float(speed_factor(clock_h())),
            float(mass_kg(bus, 0)),
            bus.drivetrain.motor_power_max_w,
            rng,
        )
        b.drive(g, m, None, 0.0)

    detour_at = dict(plan.detours)
    for k, trip in enumerate(plan.trips):
        if _far(prev_lat, prev_lon, float(trip.lat_deg[0]), float(trip.lon_deg[0])):
            deadhead(trip, "deadhead")
        # layover at the start terminal: route id of the coming trip, boarding at the end
        lay = float(rng.uniform(*plan.layover_s)) if k else 480.0
        scale = plan.load_factors[k] if k < len(plan.load_factors) else 1.0
        board0 = int(
            min(
                stop_flows(2, clock_h(), bus.capacity_passengers, rng, demand_scale=scale)
                .boarding[0]
                * 1.5,
                bus.capacity_passengers,
            )
        )
        n_lay = max(1, int(round(lay / dt_s)))
        t = np.arange(n_lay) * dt_s
        board_s = 6.0 + 2.5 * board0
        doors = t >= lay - board_s - 3.0
        doors &= t < lay - 3.0
        pax = np.clip(np.floor((t - (lay - board_s - 3.0)) / 2.5), 0, board0)
        charge = (t >= 20.0) & (t < lay - board_s - 15.0) if plan.charger else None
        b.stand(trip, 0.0, lay, trip.route_id, pax, doors, charge)
        diverted = k in plan.diverted
        geom = trip
        detour_m = float("nan")
        if diverted:
            geom = diverted_geometry(trip, float(rng.uniform(0.35, 0.6)) * trip.length_m)
        elif k in detour_at:
            detour_m = detour_at[k] * trip.length_m
            geom = detour_geometry(trip, detour_m)
        i0 = b.n
        _n, onboard = _trip_piece(
            b, bus, geom, trip.route_id, clock_h(), driver, rng, board0, [], diverted, scale
        )
        b.trips.append(TripRecord(k, trip.route_id, i0, b.n, diverted, detour_m))
        # arrival: alighting at the last stop, still scheduled on this route
        alight_s = 6.0 + 1.2 * onboard + float(rng.uniform(2.0, 8.0))
        n_al = max(1, int(round(alight_s / dt_s)))
        t = np.arange(n_al) * dt_s
        pax = np.clip(onboard - np.floor(np.maximum(t - 2.0, 0.0) / 1.2), 0, onboard)
        doors = (t >= 2.0) & (t < alight_s - 2.0)
        b.stand(geom, geom.length_m, alight_s, trip.route_id, pax, doors)
        prev_lat, prev_lon = float(geom.lat_deg[-1]), float(geom.lon_deg[-1])
        prev_head, prev_elev = float(geom.heading_deg[-1]), float(geom.elevation_m[-1])
    # back to the depot
    home = connector(
        "depot",
        plan.depot_lat,
        plan.depot_lon,
        0.0,
        plan.depot_lat,
        plan.depot_lon + 1e-3,
        90.0,
        depot_elev,
        depot_elev,
    )
    g = connector(
        "deadhead",
        prev_lat,
        prev_lon,
        prev_head,
        plan.depot_lat,
        plan.depot_lon,
        float(
            np.rad2deg(np.arctan2(*local_xy_m(plan.depot_lat, plan.depot_lon, prev_lat, prev_lon)))
        )
        % 360.0,
        prev_elev,
        depot_elev,
    )
    m = plan_motion(
        g,
        0.0,
        g.length_m,
        [],
        driver,
        float(speed_factor(clock_h())),
        float(mass_kg(bus, 0)),
        bus.drivetrain.motor_power_max_w,
        rng,
    )
    b.drive(g, m, None, 0.0)
    b.stand(home, 0.0, 120.0, None, 0.0)
    return b.build()
