"""Reference paths and the path tracker (issue 12 point 8, busenergy.routes.paths)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from busenergy.errors import RoutesError
from busenergy.routes import Route, Zone
from busenergy.routes.paths import (
    DIVERTED,
    NONE,
    OFF,
    ON,
    REJOINED,
    PathTracker,
    RoutePath,
    path_of,
)

LAT0, LON0 = 51.44, 5.47
KY = math.radians(1.0) * 6_371_008.8
KX = KY * math.cos(math.radians(LAT0))


def l_path() -> RoutePath:
    """1000 m east, then 1000 m north (points every 100 m)."""
    east = [(LAT0, LON0 + x / KX) for x in range(0, 1001, 100)]
    north = [(LAT0 + y / KY, LON0 + 1000.0 / KX) for y in range(100, 1001, 100)]
    pts = east + north
    return RoutePath("L", [p[0] for p in pts], [p[1] for p in pts])


def pos(x_m: float, y_m: float) -> tuple[float, float]:
    return LAT0 + y_m / KY, LON0 + x_m / KX


def drive(tr: PathTracker, xy: list[tuple[float, float]], step_m: float, heading: float):
    """Feed positions one metre-step apart in odometer; return the events with odometer."""
    events = []
    for i, (x, y) in enumerate(xy):
        lat, lon = pos(x, y)
        ev = tr.update(lat, lon, heading, i * step_m, i * 1.0)
        if ev:
            events.append((ev, i * step_m, tr.s_m))
    return events


def test_path_geometry_and_nearest():
    p = l_path()
    assert p.length_m == pytest.approx(2000.0, rel=1e-9)
    x, y = p.xy(*pos(400.0, 30.0))
    dist, s, seg = p.nearest(x, y, 0, len(p.s_m) - 1)
    # 30 m north of the eastward leg at 400 m (reference: the construction above)
    assert dist == pytest.approx(30.0, abs=1e-6) and s == pytest.approx(400.0, abs=1e-6)
    assert p.heading_deg(seg) == pytest.approx(90.0, abs=1e-9)
    assert p.heading_deg(len(p.s_m) - 2) == pytest.approx(0.0, abs=1e-9)
    lo, hi = p.segments_between(950.0, 1150.0)
    assert (lo, hi) == (9, 12)


def test_following_the_path_is_never_a_diversion():
    tr = PathTracker(l_path())
    tr.start(0.0, 0.0)
    rng = np.random.default_rng(4)
    xy = [(float(x), float(rng.normal(0, 5))) for x in np.arange(0.0, 1000.0, 2.0)]
    xy += [(1000.0 + float(rng.normal(0, 5)), float(y)) for y in np.arange(0.0, 1000.0, 2.0)]
    assert drive(tr, xy, 2.0, 90.0) == []
    assert tr.state == ON and tr.s_m == pytest.approx(2000.0, abs=15.0)


def test_detour_is_flagged_and_rejoined_where_it_comes_back():
    tr = PathTracker(l_path(), on_m=30.0, off_m=60.0, off_after_m=60.0)
    tr.start(0.0, 0.0)
    # on the path to 300 m, 200 m north of it from 300 to 700 m, back on from 700 m
    xy = [(float(x), 200.0 if 300.0 < x < 700.0 else 0.0) for x in np.arange(0.0, 1000.0, 2.0)]
    events = drive(tr, xy, 2.0, 90.0)
    assert [e[0] for e in events] == [DIVERTED, REJOINED]
    # left at the last on-path sample (300 m), flagged 60 m of odometer later, and the
    # last on-path point kept
    assert events[0][1] == pytest.approx(300.0 + 60.0, abs=4.0)
    assert events[0][2] == pytest.approx(300.0, abs=2.5)
    # rejoined at the second on-path fix (a search per 10 m), at the path distance there
    assert events[1][1] == pytest.approx(700.0 + 10.0, abs=12.0)
    assert events[1][2] == pytest.approx(events[1][1], abs=3.0)
    assert tr.state == ON and tr.s_m == pytest.approx(998.0, abs=3.0)


def test_rejoin_needs_the_path_heading_and_a_place_ahead():
    # back on the line but driving the other way: not a rejoin
    tr = PathTracker(l_path())
    tr.start(0.0, 0.0)
    xy = [(float(x), 0.0 if x < 300 else 200.0) for x in np.arange(0.0, 600.0, 2.0)]
    xy += [(float(x), 0.0) for x in np.arange(600.0, 300.0, -2.0)]
    events = drive(tr, xy, 2.0, 90.0)  # (a heading that says forward: rejoins)
    assert [e[0] for e in events[:2]] == [DIVERTED, REJOINED]
    tr2 = PathTracker(l_path())
    tr2.start(0.0, 0.0)
    for i, (x, y) in enumerate(xy):
        heading = 90.0 if i < 300 else 270.0
        tr2.update(*pos(x, y), heading, i * 2.0, float(i))
    assert tr2.state == OFF


def test_held_and_missing_fixes_are_no_diversion():
    tr = PathTracker(l_path())
    tr.start(0.0, 0.0)
    held = pos(100.0, 0.0)
    for i in range(50):  # odometer runs 500 m on one held fix, then NaN fixes
        assert tr.update(*held, 90.0, 100.0 + 10.0 * i, float(i)) == NONE
    for i in range(20):
        assert tr.update(math.nan, math.nan, math.nan, 600.0 + i, 50.0 + i) == NONE
    # the next real fix is 600 m along: found, still on the path
    assert tr.update(*pos(620.0, 3.0), 90.0, 620.0, 80.0) == NONE
    assert tr.state == ON and tr.s_m == pytest.approx(620.0, abs=1.0)


def test_tracker_state_round_trips():
    p = l_path()
    tr = PathTracker(p)
    tr.start(0.0, 0.0)
    drive(
        tr, [(float(x), 0.0 if x < 300 else 200.0) for x in np.arange(0.0, 500.0, 2.0)], 2.0, 90.0
    )
    assert tr.state == OFF
    back = PathTracker.from_state(tr.get_state(), p)
    assert back.get_state() == tr.get_state()


def route(extra: dict) -> Route:
    return Route("R", "r", 19000.0, Zone(51.0, 5.0, 90.0), Zone(51.0, 5.01, 90.0), extra)


def test_polyline_key_is_checked_with_a_message_naming_the_route():
    assert path_of(route({})) is None
    good = path_of(route({"polyline": [[51.0, 5.0], [51.0, 5.01]]}))
    # 0.01 degrees of longitude at 51 degrees north: 0.01 * KY * cos(51 deg)
    assert good is not None
    assert good.length_m == pytest.approx(0.01 * KY * math.cos(math.radians(51.0)), rel=1e-9)
    with pytest.raises(RoutesError, match="route 'R': polyline must be a list of"):
        path_of(route({"polyline": "51,5"}))
    with pytest.raises(RoutesError, match="route 'R': polyline points must be numbers"):
        path_of(route({"polyline": [["a", 5.0], [51.0, 5.01]]}))
    with pytest.raises(RoutesError, match="at least 2"):
        path_of(route({"polyline": [[51.0, 5.0]]}))
    with pytest.raises(RoutesError, match="NaN or infinite"):
        path_of(route({"polyline": [[51.0, 5.0], [math.nan, 5.01]]}))
    with pytest.raises(RoutesError, match="zero length"):
        path_of(route({"polyline": [[51.0, 5.0], [51.0, 5.0]]}))
