"""Built-in routes: line 401 against SYSTEM.md 4, and the routes from the public data."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from busenergy.errors import SimulationError
from busenergy.routes.config import Zone
from busenergy.sim.geo import (
    SYSTEM_MD_ZONES,
    builtin_routes,
    line_401,
    public_data_dir,
    route_from_geometry,
)
from busenergy.sim.geo.elevation import DEFAULT_MAX_GRADE
from busenergy.sim.geo.geodesy import circular_difference_deg, haversine_m


@pytest.fixture(scope="module")
def line() -> dict:
    return line_401()


def test_system_md_zones_are_the_documented_ones():
    # SYSTEM.md 4, verbatim.
    a_start, a_stop = SYSTEM_MD_ZONES["401-A"]
    assert a_start == Zone(51.4442, 5.4788, 278.0, 0.0004, 0.0004, 50.0)
    assert a_stop == Zone(51.4567, 5.3933, 309.0, 0.0004, 0.0004, 50.0)
    b_start, b_stop = SYSTEM_MD_ZONES["401-B"]
    assert b_start == Zone(51.4501, 5.4027, 154.0, 0.0003, 0.0003, 50.0)
    assert b_stop == Zone(51.4442, 5.4788, 72.0, 0.0004, 0.0004, 5.0)


def test_401_a_is_8_6_km(line):
    # SYSTEM.md 4: "line 401 in Eindhoven, 8.6 km, station to airport".
    assert_allclose(line["401-A"].length_m, 8600.0, rtol=0.05)


@pytest.mark.parametrize("rid", ["401-A", "401-B"])
def test_401_passes_the_system_md_zones_with_its_headings(line, rid):
    g = line[rid]
    start, stop = SYSTEM_MD_ZONES[rid]
    assert start.contains(g.lat_deg[0], g.lon_deg[0], g.heading_deg[0])
    assert stop.contains(g.lat_deg[-1], g.lon_deg[-1], g.heading_deg[-1])
    # A bus driving it is inside each zone for at least two consecutive 1 s samples
    # (the trip detector's rule) at 10 m/s: the path stays >= 20 m in the zone.
    for zone, end in ((start, 0), (stop, -1)):
        inside = np.array(
            [
                zone.contains(la, lo, h)
                for la, lo, h in zip(g.lat_deg, g.lon_deg, g.heading_deg, strict=True)
            ]
        )
        d_in = g.distance_m[inside]
        assert d_in.max() - d_in.min() >= 20.0
        assert inside[end]


def test_401_b_starts_on_the_a_path_and_ends_at_the_station(line):
    a, b = line["401-A"], line["401-B"]
    gap = haversine_m(b.lat_deg[0], b.lon_deg[0], a.lat_deg, a.lon_deg).min()
    assert gap < 5.0
    assert haversine_m(b.lat_deg[-1], b.lon_deg[-1], a.lat_deg[0], a.lon_deg[0]) < 1.0
    assert b.stops[0].name == "Flight Forum" and b.stops[-1].name == "Eindhoven Centraal"


def test_401_is_flat_and_labelled_synthetic(line):
    for g in line.values():
        assert g.elevation_m.min() > 16.5 and g.elevation_m.max() < 22.5
        assert np.abs(g.grade).max() < 0.01
        assert "synthetic" in g.attribution
        assert len(g.stops) >= 10 and len(g.signals_m) >= 5
        assert np.all(np.diff([s.distance_m for s in g.stops]) > 0)


def test_computed_zones_contain_the_terminals(line):
    g = line["401-A"]
    r = route_from_geometry(g, 19000.0)
    assert r.start.contains(g.lat_deg[0], g.lon_deg[0], g.heading_deg[0])
    assert r.stop.contains(g.lat_deg[-1], g.lon_deg[-1], g.heading_deg[-1])
    assert circular_difference_deg(r.start.heading, 278.0) < 10.0
    assert r.extra["length_m"] == pytest.approx(g.length_m, abs=0.1)


def test_missing_public_data_says_where_it_looked(tmp_path):
    with pytest.raises(
        SimulationError, match=f"public data folder not found; looked in {tmp_path}"
    ):
        public_data_dir(tmp_path)


def test_public_data_dir_from_environment(monkeypatch, public_fixtures):
    monkeypatch.setenv("BUSENERGY_PUBLIC_DATA", str(public_fixtures))
    assert public_data_dir() == public_fixtures
    explicit = public_fixtures / "osm" / ".."
    assert public_data_dir(explicit) == explicit  # an explicit folder wins over the variable


def test_builtin_routes_need_no_public_data(monkeypatch, tmp_path):
    # A clone without ../shared: the search finds nothing, and the built-ins still load.
    monkeypatch.setenv("BUSENERGY_PUBLIC_DATA", str(tmp_path / "nowhere"))
    monkeypatch.chdir(tmp_path)
    import busenergy.sim.geo.builtin as builtin

    def refuse(*_args, **_kwargs):
        raise AssertionError("the built-in routes must not look for raw public data")

    monkeypatch.setattr(builtin, "public_data_dir", refuse)
    routes = builtin.builtin_routes()
    assert set(routes) == {"401-A", "401-B", "BT-A", "BT-B", "CNS-130-A", "CNS-130-B"}


def test_all_builtin_routes():
    routes = builtin_routes()  # package data only
    assert {"401-A", "401-B", "BT-A", "BT-B", "CNS-130-A", "CNS-130-B"} <= set(routes)
    for rid, g in routes.items():
        assert g.route_id == rid
        assert g.attribution
        assert np.all(np.abs(g.grade) <= DEFAULT_MAX_GRADE + 1e-12)
        assert g.stops[0].distance_m == 0.0
        assert g.stops[-1].distance_m == pytest.approx(g.length_m)
    assert routes["BT-A"].attribution == (
        "Road geometry (C) OpenStreetMap contributors, ODbL; elevation SRTM, NASA/USGS."
    )
    assert "TransLink" in routes["CNS-130-A"].attribution
