"""Routes from the Cairns GTFS feed (Sunbus Cairns, TransLink Queensland).

The feed in ``tests/fixtures/public/gtfs`` holds every route and trip of the public feed and
the stop times, shapes and stops of route 130 (ORIGIN.md there).
"""

from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from busenergy.errors import SimulationError
from busenergy.sim.geo import geometry_from_gtfs, list_gtfs_routes
from busenergy.sim.geo.geodesy import cumulative_distance_m, haversine_m


@pytest.fixture(scope="module")
def feed_path(public_fixtures: Path) -> Path:
    return public_fixtures / "gtfs" / "cairns_gtfs.zip"


@pytest.fixture(scope="module")
def feed(feed_path):
    import gtfs_kit as gk

    return gk.read_feed(feed_path, dist_units="m")


def test_list_routes(feed_path):
    infos = list_gtfs_routes(feed_path)
    # SOURCES.md: "Sunbus Cairns (22 routes)".
    assert len({i.route_id for i in infos}) == 22
    r130 = [i for i in infos if i.route_short_name == "130"]
    assert [i.direction_id for i in r130] == [0, 1]
    assert all(i.n_trips > 0 and i.n_shapes >= 1 for i in r130)


@pytest.mark.parametrize("direction", [0, 1])
def test_route_length_matches_the_shape(feed_path, feed, direction):
    g = geometry_from_gtfs(feed_path, "130", direction)
    trips = feed.trips[(feed.trips.route_id == "130-423") & (feed.trips.direction_id == direction)]
    shape_id = trips.shape_id.value_counts().index[0]
    shape = feed.shapes[feed.shapes.shape_id == shape_id].sort_values("shape_pt_sequence")
    lat = shape.shape_pt_lat.to_numpy(float)
    lon = shape.shape_pt_lon.to_numpy(float)
    # Our great-circle length of the shape (the stops sit at its ends on this route) ...
    assert_allclose(g.length_m, cumulative_distance_m(lat, lon)[-1], rtol=1e-3)
    # ... and gtfs_kit's own shape_dist_traveled (UTM projection) agrees to 0.5 %.
    gk_len = feed.append_dist_to_shapes().shapes.query("shape_id == @shape_id")
    assert_allclose(g.length_m, gk_len.shape_dist_traveled.max(), rtol=5e-3)


def test_stops_come_from_the_trip_in_order(feed_path, feed):
    g = geometry_from_gtfs(feed_path, "130", 1)
    assert g.route_id == "130-B"
    d = np.array([s.distance_m for s in g.stops])
    assert d[0] == 0.0 and d[-1] == pytest.approx(g.length_m)
    assert np.all(np.diff(d) >= 0)
    trip = feed.trips[(feed.trips.route_id == "130-423") & (feed.trips.direction_id == 1)]
    n_stops = feed.stop_times[feed.stop_times.trip_id == trip.trip_id.iloc[0]].shape[0]
    assert len(g.stops) == n_stops
    # Snapped stops lie on the shape: each within a few metres of a GTFS stop position.
    stops = feed.stops
    for s in g.stops[:5]:
        gap = haversine_m(
            s.lat_deg, s.lon_deg, stops.stop_lat.to_numpy(float), stops.stop_lon.to_numpy(float)
        ).min()
        assert gap < 30.0
    assert "TransLink" in g.attribution


def test_unknown_route_lists_the_known_ones(feed_path):
    with pytest.raises(SimulationError, match=r"unknown GTFS route '999'.*130"):
        geometry_from_gtfs(feed_path, "999")


def test_route_id_is_accepted_too(feed_path):
    g = geometry_from_gtfs(feed_path, "130-423", 0, route_id="CNS-130-A")
    assert g.route_id == "CNS-130-A"
