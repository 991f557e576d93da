"""Routes from OpenStreetMap: parsing, one-way streets, speed limits, signals, stops.

Real data: the corridor of the OSM extract north of Bayreuth around the BT route in
``tests/fixtures/public/osm`` (ORIGIN.md there; (C) OpenStreetMap contributors, ODbL).
"""

from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from busenergy.errors import SimulationError
from busenergy.sim.geo import SrtmTiles
from busenergy.sim.geo.builtin import BAYREUTH_WAYPOINTS
from busenergy.sim.geo.elevation import DEFAULT_MAX_GRADE
from busenergy.sim.geo.geodesy import haversine_m
from busenergy.sim.geo.osm import (
    OSM_ATTRIBUTION,
    geometry_from_osm,
    load_osm_graph,
    parse_maxspeed_kmh,
    route_nodes,
)


@pytest.fixture(scope="module")
def public(public_fixtures: Path) -> Path:
    return public_fixtures


@pytest.fixture(scope="module")
def road(public):
    return load_osm_graph(public / "osm" / "north-bayreuth.osm.gz")


@pytest.mark.parametrize(
    ("value", "highway", "expected"),
    [
        ("50", "primary", 50.0),
        ("50 km/h", "primary", 50.0),
        ("30 mph", "residential", 30 * 1.609344),
        ("DE:urban", "primary", 50.0),
        ("DE:rural", "tertiary", 100.0),
        ("walk", "service", 7.0),
        ("70;50", "secondary", 50.0),
        ("none", "motorway", 120.0),
        ("signals", "primary", 100.0),
        (None, "residential", 30.0),
        (None, "no_such_type", 50.0),
    ],
)
def test_maxspeed_values(value, highway, expected):
    assert parse_maxspeed_kmh(value, highway) == pytest.approx(expected)


_OSM = """<?xml version='1.0' encoding='UTF-8'?>
<osm version="0.6" generator="test">
 <node id="1" lat="50.0000" lon="11.5000" version="1"/>
 <node id="2" lat="50.0000" lon="11.5100" version="1">
  <tag k="highway" v="traffic_signals"/></node>
 <node id="3" lat="50.0050" lon="11.5050" version="1"/>
 <node id="4" lat="50.0001" lon="11.5050" version="1">
  <tag k="highway" v="bus_stop"/><tag k="name" v="Middle"/></node>
 <node id="5" lat="50.0000" lon="11.5050" version="1"/>
 <node id="6" lat="50.0100" lon="11.5000" version="1"/>
 <way id="10" version="1"><nd ref="1"/><nd ref="5"/><nd ref="2"/>
  <tag k="highway" v="primary"/><tag k="oneway" v="yes"/><tag k="maxspeed" v="30"/></way>
 <way id="11" version="1"><nd ref="2"/><nd ref="3"/><nd ref="1"/>
  <tag k="highway" v="residential"/></way>
 <way id="12" version="1"><nd ref="1"/><nd ref="6"/>
  <tag k="highway" v="track"/></way>
</osm>
"""


@pytest.fixture
def tiny(tmp_path):
    p = tmp_path / "tiny.osm"
    p.write_text(_OSM, encoding="utf-8")
    return load_osm_graph(p)


def test_oneway_is_respected(tiny):
    # 1 -> 2 may use the one-way street (715 m); 2 -> 1 must take the residential detour.
    assert route_nodes(tiny, [(50.0, 11.5), (50.0, 11.51)]) == [1, 5, 2]
    assert route_nodes(tiny, [(50.0, 11.51), (50.0, 11.5)]) == [2, 3, 1]
    # Tracks are not for buses.
    assert 6 not in tiny.graph


def test_tiny_route_has_signal_stop_and_limits(tiny):
    g = geometry_from_osm(
        tiny, [(50.0, 11.5), (50.0, 11.51)], "T", "West - East", waypoint_names=["West", "East"]
    )
    assert [s.name for s in g.stops] == ["West", "Middle", "East"]
    assert_allclose(g.signals_m, [g.length_m])
    assert_allclose(g.speed_limit_m_s, 30 / 3.6)
    assert g.attribution == OSM_ATTRIBUTION + "."
    back = geometry_from_osm(tiny, [(50.0, 11.51), (50.0, 11.5)], "T2", "East - West")
    assert_allclose(back.speed_limit_m_s, 30 / 3.6)  # residential default
    assert back.length_m > g.length_m


def test_waypoint_outside_the_extract(tiny):
    with pytest.raises(SimulationError, match="is it inside the extract"):
        geometry_from_osm(tiny, [(50.0, 11.5), (48.0, 11.5)], "T", "T")


def test_bayreuth_route_is_connected_and_real(road, public):
    wps = [(la, lo) for _, la, lo in BAYREUTH_WAYPOINTS]
    nodes = route_nodes(road, wps)
    assert all(road.graph.has_edge(u, v) for u, v in zip(nodes[:-1], nodes[1:], strict=True))
    g = geometry_from_osm(
        road, wps, "BT-A", "Neudrossenfeld - Unterkonnersreuth", SrtmTiles(public / "srtm")
    )
    # Terminals at the waypoints, and every waypoint (a bus stop node) beside the path.
    for la, lo in wps:
        assert haversine_m(la, lo, g.lat_deg, g.lon_deg).min() < 30.0
    names = [s.name for s in g.stops]
    assert {"Altenplos", "Unterwaiz", "Dürrwiesen"} <= set(names)
    assert len(g.signals_m) >= 1
    assert len(np.unique(np.round(g.speed_limit_m_s, 3))) >= 3  # tags and defaults
    assert g.elevation_m.min() > 300 and g.elevation_m.max() < 600
    assert np.abs(g.grade).max() <= DEFAULT_MAX_GRADE + 1e-12
    assert np.abs(g.grade).max() > 0.03  # real hills
    assert g.attribution.startswith("Road geometry (C) OpenStreetMap contributors, ODbL")
    assert np.all(np.diff(g.distance_m) <= 5.0 + 1e-9)


def test_route_without_bus_stops_gets_default_spacing(tmp_path):
    # A straight 2.1 km road with no bus stop nodes (0.03 deg of longitude at 50 N).
    nodes = "".join(
        f'<node id="{i + 1}" lat="50.0" lon="{11.5 + 0.003 * i:.3f}" version="1"/>'
        for i in range(11)
    )
    nds = "".join(f'<nd ref="{i + 1}"/>' for i in range(11))
    xml = (
        f'<?xml version="1.0"?><osm version="0.6">{nodes}<way id="1" version="1">{nds}'
        '<tag k="highway" v="secondary"/></way></osm>'
    )
    (tmp_path / "road.osm").write_text(xml, encoding="utf-8")
    road = load_osm_graph(tmp_path / "road.osm")
    g = geometry_from_osm(road, [(50.0, 11.5), (50.0, 11.53)], "X", "West - East")
    d = np.diff([s.distance_m for s in g.stops])
    assert all(s.name.startswith("X stop ") for s in g.stops)
    assert len(g.stops) >= 3
    assert_allclose(d, 400.0, rtol=0.25)
