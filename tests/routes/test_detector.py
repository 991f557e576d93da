"""Trip detection by geofences (SYSTEM.md 4, CONTRACT.md departure/arrival rules)."""

from __future__ import annotations

import math

import hypothesis.strategies as st
import pytest
from hypothesis import given, settings

from busenergy.errors import RoutesError, UnknownRouteError
from busenergy.routes import Route, RouteSet, Zone, heading_difference_deg, parse_routes
from busenergy.routes.detector import (
    ABANDON,
    ANCHOR,
    ARM,
    DEPART,
    DISARM,
    END_BEFORE,
    END_HERE,
    NONE,
    RESTART,
    TripDetector,
)

START = Zone(51.4442, 5.4788, 278.0)
STOP = Zone(51.4567, 5.3933, 309.0)
ROUTE = Route("401-A", "Station - Airport", 19000.0, START, STOP)


def feed(det: TripDetector, samples):
    return [det.update(lat, lon, hdg, v, t, d) for (lat, lon, hdg, v, t, d) in samples]


def test_heading_difference_is_circular():
    # 359 vs 1 is 2 degrees (SYSTEM.md 4 [our call])
    assert heading_difference_deg(359.0, 1.0) == pytest.approx(2.0)
    assert heading_difference_deg(10.0, 350.0) == pytest.approx(20.0)
    assert heading_difference_deg(0.0, 180.0) == pytest.approx(180.0)
    assert START.contains(51.4442, 5.4788, 278.0 + 49.0)
    assert not START.contains(51.4442, 5.4788, 278.0 + 51.0)
    assert Zone(0.0, 0.0, 355.0, heading_range=10).contains(0.0, 0.0, 3.0)


def test_nan_never_matches():
    assert not START.contains(math.nan, 5.4788, 278.0)
    assert not START.contains(51.4442, 5.4788, math.nan)


def test_departure_after_standing_and_arrival_at_first_standstill():
    det = TripDetector([ROUTE])
    s = START
    events = feed(
        det,
        [
            (s.lat, s.lon, 278, 0.0, 0.0, 0.0),  # first in zone: not yet armed
            (s.lat, s.lon, 278, 0.0, 0.1, 0.0),  # second: armed, standing -> anchor
            (s.lat, s.lon, 278, 0.0, 60.0, 0.0),  # still standing (waiting/charging)
            (s.lat, s.lon, 278, 2.0, 60.1, 0.2),  # moves off: the trip departs
        ],
    )
    assert events == [NONE, ARM, ANCHOR, DEPART]
    det.begin(60.0, 0.0)
    p = STOP
    events = feed(
        det,
        [
            (51.45, 5.43, 300, 10.0, 300.0, 5000.0),  # on the way
            (p.lat, p.lon, 309, 5.0, 900.0, 8600.0),  # first sample in the stop zone
            (p.lat, p.lon, 309, 3.0, 900.1, 8600.3),  # second: arriving
            (p.lat, p.lon, 309, 0.1, 905.0, 8601.0),  # first standstill: trip ends here
        ],
    )
    assert events == [NONE, NONE, NONE, END_HERE]


def test_passing_through_departs_at_once_and_leaving_stop_zone_ends():
    det = TripDetector([ROUTE])
    s, p = START, STOP
    assert feed(det, [(s.lat, s.lon, 278, 8.0, 0.0, 0.0), (s.lat, s.lon, 278, 8.0, 0.1, 0.8)]) == [
        NONE,
        DEPART,
    ]
    det.begin(0.1, 0.8)
    events = feed(
        det,
        [
            (p.lat, p.lon, 309, 8.0, 800.0, 8000.0),
            (p.lat, p.lon, 309, 8.0, 800.1, 8000.8),
            (p.lat + 0.001, p.lon, 309, 8.0, 805.0, 8040.0),  # out of the zone, never stood
        ],
    )
    assert events == [NONE, NONE, END_BEFORE]


def test_one_sample_in_zone_is_not_enough():
    det = TripDetector([ROUTE])
    s = START
    assert feed(
        det,
        [
            (s.lat, s.lon, 278, 0.0, 0.0, 0.0),
            (0.0, 0.0, 278, 0.0, 0.1, 0.0),
            (s.lat, s.lon, 278, 0.0, 0.2, 0.0),
        ],
    ) == [NONE, NONE, NONE]


def test_wrong_heading_does_not_arm():
    det = TripDetector([ROUTE])
    s = START
    assert feed(det, [(s.lat, s.lon, 98, 5.0, 0.0, 0.0), (s.lat, s.lon, 98, 5.0, 0.1, 0.5)]) == [
        NONE,
        NONE,
    ]


def test_restart_when_bus_stops_again_in_start_zone():
    det = TripDetector([ROUTE])
    s = START
    feed(
        det,
        [
            (s.lat, s.lon, 278, 0.0, 0.0, 0.0),
            (s.lat, s.lon, 278, 0.0, 0.1, 0.0),
            (s.lat, s.lon, 278, 2.0, 0.2, 0.2),
        ],
    )
    det.begin(0.1, 0.0)
    assert det.update(s.lat, s.lon, 278, 0.0, 5.0, 5.0) == RESTART


def test_abandon_past_limits():
    det = TripDetector([ROUTE])
    s = START
    feed(det, [(s.lat, s.lon, 278, 8.0, 0.0, 0.0), (s.lat, s.lon, 278, 8.0, 0.1, 0.8)])
    det.begin(0.1, 0.8)
    det.set_limits(max_distance_m=10_000.0, max_duration_s=3600.0)
    assert det.update(51.5, 5.2, 0, 10.0, 100.0, 9000.0) == NONE
    assert det.update(51.5, 5.2, 0, 10.0, 200.0, 10_001.0) == ABANDON


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.tuples(st.booleans(), st.booleans(), st.floats(0, 15)), min_size=1, max_size=300)
)
def test_a_trip_never_starts_twice(steps):
    """Property: between two DEPART events there is always an end (or abandon)."""
    det = TripDetector([ROUTE])
    running = False
    d = 0.0
    for i, (in_start, in_stop, v) in enumerate(steps):
        z = START if in_start else STOP if in_stop else Zone(51.45, 5.43, 0.0)
        hdg = 278.0 if in_start else 309.0
        d += v * 0.1
        ev = det.update(z.lat, z.lon, hdg, v, i * 0.1, d)
        if ev == DEPART:
            assert not running, "a trip started while one was running"
            running = True
            det.begin(i * 0.1, d)
        elif ev in (END_HERE, END_BEFORE, ABANDON):
            assert running
            running = False


def test_routes_file_errors_name_the_problem():
    with pytest.raises(RoutesError, match="missing key 'stop'"):
        parse_routes({"routes": [{"id": "x", "start": {"lat": 1, "lon": 1, "heading": 1}}]})
    with pytest.raises(RoutesError, match="no \\[\\[routes\\]\\]"):
        parse_routes({})
    rs = RouteSet((ROUTE,))
    with pytest.raises(UnknownRouteError, match="unknown route '40'; known routes: 401-A"):
        rs.get("40")
    assert rs.matching("401") == (ROUTE,)
    assert rs.matching("40") == ()


def test_routes_file_without_unladen_mass_is_refused():
    """Issue 7 (5): a route without ``unladen_mass_kg`` silently took 19,000 kg."""
    zone = {"lat": 51.0, "lon": 5.0, "heading": 90}
    table = {"id": "12-X", "start": zone, "stop": {**zone, "lon": 5.1}}
    with pytest.raises(RoutesError, match=r"\(12-X\): missing key 'unladen_mass_kg'"):
        parse_routes({"routes": [table]})
    route = parse_routes({"routes": [{**table, "unladen_mass_kg": 13000}]}).get("12-X")
    assert route.unladen_mass_kg == 13000.0


def test_heading_at_standstill_is_not_used():
    """Issue 7 (3): GPS heading wanders while a bus stands; standing samples are tested by
    the zone's box, and the heading is checked when the bus moves off."""
    det = TripDetector([ROUTE])
    s, p = START, STOP
    events = feed(
        det,
        [
            (s.lat, s.lon, 98, 0.0, 0.0, 0.0),  # standing, heading opposite the zone's
            (s.lat, s.lon, 12, 0.0, 1.0, 0.0),  # armed all the same
            (s.lat, s.lon, 200, 0.0, 60.0, 0.0),  # the departure anchor
            (s.lat, s.lon, 278, 3.0, 61.0, 3.0),  # moves off on the route's heading
        ],
    )
    assert events == [NONE, ARM, ANCHOR, DEPART]
    det.begin(60.0, 0.0)
    # at 0.2 Hz one moving sample in the stop zone, then standing with a wandering heading
    events = feed(
        det,
        [
            (51.45, 5.43, 300, 10.0, 600.0, 5000.0),
            (p.lat, p.lon, 309, 4.0, 900.0, 8600.0),  # the last moving heading: 309
            (p.lat, p.lon, 120, 0.0, 905.0, 8605.0),  # first standstill: the trip ends
        ],
    )
    assert events == [NONE, NONE, END_HERE]


def test_moving_off_with_another_heading_is_no_departure():
    det = TripDetector([ROUTE])
    s = START
    events = feed(
        det,
        [
            (s.lat, s.lon, 98, 0.0, 0.0, 0.0),
            (s.lat, s.lon, 98, 0.0, 1.0, 0.0),
            (s.lat, s.lon, 98, 3.0, 2.0, 3.0),  # drives off the other way: not this route
            (s.lat, s.lon + 0.001, 98, 8.0, 5.0, 30.0),
        ],
    )
    assert events == [NONE, ARM, DISARM, NONE]


def test_creeping_in_the_start_zone_is_not_a_departure():
    """Issue 7 (4): departure is the last standstill inside the start zone before the bus
    leaves it; a standstill after it has left the zone's box restarts nothing."""
    det = TripDetector([ROUTE])
    s = START
    dlon = 0.0001  # about 7 m
    events = feed(
        det,
        [
            (s.lat, s.lon, 278, 0.0, 0.0, 0.0),
            (s.lat, s.lon, 278, 0.0, 1.0, 0.0),
            (s.lat, s.lon - dlon, 278, 2.0, 5.0, 7.0),  # creeps forward: estimated at once
        ],
    )
    assert events == [NONE, ARM, DEPART]
    det.begin(1.0, 0.0)
    # stops again inside the zone, heading wandering: the trip restarts there
    assert det.update(s.lat, s.lon - dlon, 40, 0.0, 9.0, 7.0) == RESTART
    det.begin(9.0, 7.0)
    assert det.update(s.lat, s.lon - dlon, 300, 0.0, 30.0, 7.0) == RESTART
    det.begin(30.0, 7.0)
    # leaves the box, turns and stands in it again (within 89 m): no restart any more
    assert det.update(s.lat, s.lon - 0.0005, 278, 8.0, 40.0, 40.0) == NONE
    assert det.update(s.lat, s.lon - 0.0003, 98, 3.0, 50.0, 60.0) == NONE
    assert det.update(s.lat, s.lon - 0.0003, 98, 0.0, 52.0, 61.0) == NONE
