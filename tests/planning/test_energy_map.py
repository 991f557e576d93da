"""The energy map: segments conserve the profile's trip energy; valid GeoJSON; clear errors."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from busenergy.errors import ProfileError, UnknownRouteError
from busenergy.profiles.energy_map import (
    energy_map,
    energy_map_geojson,
    polyline_distance_m,
    segment_edges_m,
)
from busenergy.routes.config import Route, RouteSet, Zone
from busenergy.service.planning import route_energy_map, route_polyline
from busenergy.store.memory import MemoryStore
from tests.planning.helpers import flat_profile


def test_segments_add_up_to_the_normative_energy_at_that_mass():
    prof = flat_profile(length_m=2050.0, stand_at_m=700.0, stand_s=40.0)
    for mass in (12_000.0, 19_000.0, 25_500.0):
        emap = energy_map(prof, mass, 200.0)
        assert_allclose(emap.total_kwh, prof.normative_kwh(mass), rtol=1e-12)
        assert_allclose(emap.drive_kwh, mass * prof.drive_kwh_per_kg, rtol=1e-12)
        assert_allclose(emap.aux_kwh, prof.aux_kwh, rtol=1e-12)


def test_segments_cover_the_route_without_gaps():
    prof = flat_profile(length_m=2050.0)
    emap = energy_map(prof, 19_000.0, 200.0)
    starts = [s.start_distance_m for s in emap.segments]
    ends = [s.end_distance_m for s in emap.segments]
    assert starts[0] == 0.0 and ends[-1] == pytest.approx(2050.0)
    assert starts[1:] == ends[:-1]
    # 2050 m = 10 x 200 m + 50 m: the 50 m rest (< a quarter segment) joins the last one
    assert len(emap.segments) == 10 and emap.segments[-1].length_m == pytest.approx(250.0)


def test_drive_per_km_is_mass_times_rci():
    # RCI 0.1 m/s^2 = 0.1 J per m per kg: at 20,000 kg 2,000 J/m = 0.5556 kWh/km
    prof = flat_profile(rci_m_s2=0.1)
    emap = energy_map(prof, 20_000.0, 100.0)
    per_km = [s.per_km(s.drive_kwh) for s in emap.segments]
    assert_allclose(per_km, 0.1 * 20_000.0 * 1000.0 / 3.6e6, rtol=1e-9)


def test_aux_follows_the_time_spent_on_each_segment():
    # 10 kW aux; 10 m/s gives 20 s per 200 m: 0.0556 kWh per segment; standing 60 s at
    # 700 m adds 60 s of aux (0.1667 kWh) to the segment (600, 800] only
    prof = flat_profile(aux_w=10_000.0, speed_m_s=10.0, stand_at_m=700.0, stand_s=60.0)
    emap = energy_map(prof, 19_000.0, 200.0)
    aux = np.array([s.aux_kwh for s in emap.segments])
    moving = 10_000.0 * 20.0 / 3.6e6
    want = np.full(len(aux), moving)
    want[3] += 10_000.0 * 60.0 / 3.6e6
    assert_allclose(aux, want, rtol=1e-9)


def test_segment_edges():
    assert_allclose(segment_edges_m(1000.0, 200.0), [0, 200, 400, 600, 800, 1000])
    # a rest over a quarter segment is a segment of its own; a shorter one joins the last
    assert_allclose(segment_edges_m(1100.0, 200.0), [0, 200, 400, 600, 800, 1000, 1100])
    assert_allclose(segment_edges_m(1040.0, 200.0), [0, 200, 400, 600, 800, 1040])
    assert_allclose(segment_edges_m(150.0, 200.0), [0.0, 150.0])


def test_bad_segment_length_and_mass_are_clear_errors():
    prof = flat_profile()
    with pytest.raises(ProfileError, match="outside 10..50000 m"):
        energy_map(prof, 19_000.0, 1.0)
    with pytest.raises(ProfileError, match="mass_kg must be a positive"):
        energy_map(prof, 0.0, 200.0)


def _valid_feature_collection(doc: dict) -> None:
    """RFC 7946 shape: a FeatureCollection of LineString features of [lon, lat] pairs."""
    assert doc["type"] == "FeatureCollection"
    assert doc["features"]
    for f in doc["features"]:
        assert f["type"] == "Feature"
        assert f["geometry"]["type"] == "LineString"
        coords = f["geometry"]["coordinates"]
        assert len(coords) >= 2
        for lon, lat in coords:
            assert -180 <= lon <= 180 and -90 <= lat <= 90
        for key in (
            "start_distance_m",
            "end_distance_m",
            "drive_kwh_per_km",
            "aux_kwh_per_km",
            "total_kwh_per_km",
            "profile_kind",
            "profile_version",
        ):
            assert key in f["properties"]
    json.dumps(doc, allow_nan=False)  # strict JSON


def test_geojson_segments_follow_the_line_in_order():
    prof = flat_profile(length_m=2000.0)
    emap = energy_map(prof, 19_000.0, 500.0, profile_version=7)
    # an L-shaped line of about 1 km + 1 km (the profile's 2 km stretched onto it)
    lat = np.array([51.0, 51.0, 51.009])
    lon = np.array([5.0, 5.0143, 5.0143])
    doc = energy_map_geojson(emap, lat, lon, "test")
    _valid_feature_collection(doc)
    feats = doc["features"]
    assert len(feats) == 4
    for a, b in zip(feats, feats[1:], strict=False):  # contiguous: each starts where one ends
        assert a["geometry"]["coordinates"][-1] == b["geometry"]["coordinates"][0]
    assert feats[0]["geometry"]["coordinates"][0] == [5.0, 51.0]
    assert feats[-1]["geometry"]["coordinates"][-1] == [5.0143, 51.009]
    assert feats[0]["properties"]["profile_version"] == 7
    assert doc["properties"]["geometry_source"] == "test"
    # the line's corner (at about half its length) lies between segment 1 and 2
    line_s = polyline_distance_m(lat, lon)
    half = line_s[1] / line_s[-1]
    assert 0.45 < half < 0.55
    assert [5.0143, 51.0] in feats[1]["geometry"]["coordinates"] + feats[2]["geometry"][
        "coordinates"
    ]


def test_geojson_rejects_a_bad_line():
    emap = energy_map(flat_profile(), 19_000.0)
    with pytest.raises(ProfileError, match="at least 2 points"):
        energy_map_geojson(emap, [51.0], [5.0])
    with pytest.raises(ProfileError, match="NaN"):
        energy_map_geojson(emap, [51.0, math.nan], [5.0, 5.1])


def _routes() -> RouteSet:
    a = Route("R-A", "a", 19_000.0, Zone(51.0, 5.0, 90.0), Zone(51.0, 5.03, 90.0))
    line = [[51.0, 5.0], [51.001, 5.015], [51.0, 5.03]]
    b = Route(
        "R-B", "b", 19_000.0, Zone(51.0, 5.03, 270.0), Zone(51.0, 5.0, 270.0), {"polyline": line}
    )
    return RouteSet((a, b))


def test_route_energy_map_from_a_store_and_unknown_route():
    store = MemoryStore()
    store.save_profile(flat_profile("R-A"))
    routes = _routes()
    doc = route_energy_map(routes, store, "R-A", 250.0)
    _valid_feature_collection(doc)
    assert doc["properties"]["geometry_source"] == "zones"  # no line: start to stop zone
    assert_allclose(
        sum(f["properties"]["total_kwh"] for f in doc["features"]),
        flat_profile("R-A").normative_kwh(19_000.0),
        rtol=1e-12,
    )
    with pytest.raises(UnknownRouteError, match="known routes: R-A, R-B"):
        route_energy_map(routes, store, "R-X")
    with pytest.raises(ProfileError, match="has no profile yet"):
        route_energy_map(routes, store, "R-B")


def test_route_polyline_prefers_the_routes_file_line():
    lat, lon, source = route_polyline(_routes().get("R-B"))
    assert source == "routes_file"
    assert_allclose(lat, [51.0, 51.001, 51.0])
    assert_allclose(lon, [5.0, 5.015, 5.03])
