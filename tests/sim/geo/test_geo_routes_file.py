"""Routes file from geometries: round trip through busenergy.routes.load_routes."""

import numpy as np
import pytest

from busenergy.routes.config import load_routes
from busenergy.sim.geo import (
    SYSTEM_MD_ZONES,
    builtin_routes,
    line_401,
    route_from_geometry,
    write_builtin_routes_file,
    write_routes_file,
)


def test_line_401_round_trips_with_system_md_zones(tmp_path):
    path = tmp_path / "routes.toml"
    written = write_builtin_routes_file(path, unladen_mass_kg=19000.0, include_public=False)
    loaded = load_routes(path)
    assert loaded.ids == ("401-A", "401-B")
    for rid in loaded.ids:
        r = loaded.get(rid)
        assert (r.start, r.stop) == SYSTEM_MD_ZONES[rid]
        assert r.unladen_mass_kg == 19000.0
        assert r.extra["length_m"] > 7000
        assert r.extra["n_stops"] >= 10
    assert [w.to_dict() for w in written] == [r.to_dict() for r in loaded]
    assert tuple(r.id for r in loaded.matching("401")) == ("401-A", "401-B")


@pytest.mark.slow
def test_all_builtins_round_trip_and_zones_hold_the_terminals(tmp_path):
    geoms = builtin_routes()
    path = tmp_path / "routes.toml"
    write_routes_file(geoms.values(), path, 18000.0, extra={"bus_type": "12 m BEV"})
    loaded = load_routes(path)
    assert set(loaded.ids) == set(geoms)
    for rid, g in geoms.items():
        r = loaded.get(rid)
        assert r.extra["bus_type"] == "12 m BEV"
        assert r.extra["attribution"] == g.attribution
        assert r.start.contains(g.lat_deg[0], g.lon_deg[0], g.heading_deg[0])
        assert r.stop.contains(g.lat_deg[-1], g.lon_deg[-1], g.heading_deg[-1])
        assert not r.stop.contains(g.lat_deg[0], g.lon_deg[0], g.heading_deg[0])


def test_start_zone_heading_is_the_path_heading_at_the_first_stop():
    g = line_401()["401-A"]
    r = route_from_geometry(g, 19000.0, heading_range=30.0)
    assert r.start.heading_range == 30.0
    assert abs(r.start.heading - float(np.round(g.heading_deg[0], 1))) < 0.2
