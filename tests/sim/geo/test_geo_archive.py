"""Geometry archives: exact round trip, deterministic bytes, and the packaged built-ins
against the routes built from the raw-data extracts in tests/fixtures/public."""

from dataclasses import replace
from importlib import resources

import numpy as np
import pytest

from busenergy.errors import SimulationError
from busenergy.sim import synthetic_route_pair
from busenergy.sim.geo import build_bayreuth_routes, build_cairns_routes
from busenergy.sim.geo.archive import (
    ARRAY_FIELDS,
    geometries_equal,
    packaged_geometry,
    read_geometry_archive,
    write_geometry_archive,
)


def test_round_trip_is_exact_and_bytes_are_deterministic(tmp_path):
    geoms = synthetic_route_pair("T9", length_m=1500.0, seed=4)
    a = write_geometry_archive(tmp_path / "a.npz", geoms, {"made": "test"})
    back = read_geometry_archive(a)
    assert list(back) == [g.route_id for g in geoms]
    for g in geoms:
        assert geometries_equal(back[g.route_id], g)
        for f in ARRAY_FIELDS:
            assert getattr(back[g.route_id], f).tobytes() == getattr(g, f).tobytes()
    b = write_geometry_archive(tmp_path / "b.npz", geoms, {"made": "test"})
    assert a.read_bytes() == b.read_bytes()
    # The members are plain .npy files: numpy reads the arrays too.
    with np.load(a) as npz:
        np.testing.assert_array_equal(npz["r0_grade"], geoms[0].grade)


def test_not_an_archive_is_refused(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(SimulationError, match="cannot read geometry archive"):
        read_geometry_archive(bad)
    with pytest.raises(SimulationError, match="no packaged geometry for route pair 'XX'"):
        packaged_geometry("XX")


@pytest.mark.parametrize(
    ("pair", "build"), [("BT", build_bayreuth_routes), ("CNS-130", build_cairns_routes)]
)
def test_packaged_routes_are_the_ones_built_from_the_raw_data(pair, build, public_fixtures):
    # The package data was written by scripts/build_builtin_routes.py from the full public
    # files; the extracts in tests/fixtures/public (scripts/make_test_fixtures.py) hold
    # everything those routes touch, so building from them must give the same routes: to
    # 1e-9 (the last bits of sin/atan2/exp differ between machines' maths libraries; seen:
    # 4e-12 m of elevation). A failure means the readers or the route builders changed:
    # regenerate the package data (docs/development.md) and say so in the changelog.
    packaged = packaged_geometry(pair)
    built = build(public_fixtures)
    assert list(packaged) == list(built)
    for rid in built:
        assert geometries_equal(packaged[rid], built[rid], rtol=1e-9, atol=1e-9), rid


def test_a_tolerance_admits_last_bit_differences_only():
    a, _ = synthetic_route_pair("T9", length_m=1500.0, seed=4)
    nudged = replace(a, elevation_m=a.elevation_m * (1.0 + 1e-13))
    moved = replace(a, elevation_m=a.elevation_m + 1e-6)
    assert not geometries_equal(a, nudged)
    assert geometries_equal(a, nudged, rtol=1e-9, atol=1e-9)
    assert not geometries_equal(a, moved, rtol=1e-9, atol=1e-9)


def test_packaged_archives_carry_their_licences():
    data = resources.files("busenergy").joinpath("data")
    text = data.joinpath("LICENSES.md").read_text(encoding="utf-8")
    for needle in ("ODbL", "OpenStreetMap contributors", "SRTM", "TransLink", "route_401.json"):
        assert needle in text
    for name in ("routes_BT.npz", "routes_CNS-130.npz", "route_401.json"):
        assert name in text and data.joinpath(name).is_file()
    assert "opendatacommons.org/licenses/odbl/1-0" in text
