"""SRTM tiles and the smoothing of height profiles."""

import zipfile
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from busenergy.errors import SimulationError
from busenergy.sim.geo.elevation import (
    DEFAULT_MAX_GRADE,
    SrtmTiles,
    read_hgt,
    smooth_profile,
    tile_name,
)


@pytest.fixture(scope="module")
def srtm_dir(public_fixtures: Path) -> Path:
    """The two SRTM3 tiles north of Bayreuth, heights kept around the OSM extract
    (tests/fixtures/public/ORIGIN.md)."""
    return public_fixtures / "srtm"


def _write_plane_tile(path: Path, voids: bool = False) -> np.ndarray:
    """An SRTM3 tile whose height is a plane: 100 m + 1 m per row southward + 2 m per column."""
    n = 1201
    rows, cols = np.mgrid[0:n, 0:n]
    h = (100 + rows + 2 * cols).astype(">i2")
    if voids:
        h[600, 600] = -32768
        h[10:13, 20:23] = -32768
    path.write_bytes(h.tobytes())
    return h


def test_tile_names_follow_the_south_west_corner():
    assert tile_name(49.99, 11.5) == "N49E011"
    assert tile_name(50.0, 11.0) == "N50E011"
    assert tile_name(-16.9, 145.7) == "S17E145"
    assert tile_name(40.5, -3.7) == "N40W004"


def test_bilinear_interpolation_is_exact_on_a_plane(tmp_path):
    _write_plane_tile(tmp_path / "N10E020.hgt")
    tiles = SrtmTiles(tmp_path)
    # Row r = (11 - lat) * 1200, column c = (lon - 20) * 1200.
    lat = np.array([10.5, 10.9999, 10.123456])
    lon = np.array([20.5, 20.0001, 20.654321])
    expected = 100 + (11 - lat) * 1200 + 2 * (lon - 20) * 1200
    assert_allclose(tiles.elevation_m(lat, lon), expected, atol=1e-6)


def test_voids_are_filled_from_neighbours(tmp_path):
    _write_plane_tile(tmp_path / "N10E020.hgt", voids=True)
    with zipfile.ZipFile(tmp_path / "N11E020.hgt.zip", "w") as zf:
        zf.write(tmp_path / "N10E020.hgt", "N11E020.hgt")
    for name in ("N10E020.hgt", "N11E020.hgt.zip"):
        h = read_hgt(tmp_path / name)
        assert h.min() > 0
        # The nearest valid cell of a plane differs by at most a few metres.
        assert abs(h[600, 600] - (100 + 600 + 1200)) <= 3
        assert abs(h[11, 21] - (100 + 11 + 42)) <= 6


def test_missing_tile_says_where_it_looked(tmp_path):
    tiles = SrtmTiles(tmp_path)
    with pytest.raises(SimulationError, match=r"no SRTM tile N49E011\.hgt.*" + tmp_path.name):
        tiles.elevation_m(49.5, 11.5)


def test_not_a_tile_is_rejected(tmp_path):
    (tmp_path / "N10E020.hgt").write_bytes(b"\x00" * 100)
    with pytest.raises(SimulationError, match="not an SRTM tile"):
        read_hgt(tmp_path / "N10E020.hgt")


def test_shared_tiles_give_bayreuth_heights(srtm_dir):
    tiles = SrtmTiles(srtm_dir)
    h = read_hgt(srtm_dir / "N49E011.hgt.zip")
    assert h.shape == (1201, 1201)
    # The extract north of Bayreuth (49.972-50.047 N, 11.481-11.605 E): the Red Main valley
    # lies at ~310-340 m and the hills reach ~500 m (Bayreuth itself ~340 m).
    rng = np.random.default_rng(1)
    lat = rng.uniform(49.972, 50.047, 500)
    lon = rng.uniform(11.481, 11.605, 500)
    z = tiles.elevation_m(lat, lon)
    assert np.all((z > 300) & (z < 600))
    # The tiles share their edge row: heights just either side of 50 N agree.
    south = tiles.elevation_m(np.array([49.999999]), np.array([11.55]))
    north = tiles.elevation_m(np.array([50.0]), np.array([11.55]))
    assert_allclose(south, north, atol=0.5)


def test_smoothing_bounds_grades_and_keeps_height_consistent():
    rng = np.random.default_rng(7)
    d = np.arange(0.0, 3000.0, 5.0)
    # A 4 % climb plus SRTM-like noise of +/- 3 m.
    z = 300 + 0.04 * d + rng.normal(0.0, 3.0, d.size)
    zs, grade = smooth_profile(d, z)
    assert grade[0] == 0.0
    assert np.all(np.abs(grade) <= DEFAULT_MAX_GRADE + 1e-12)
    assert_allclose(np.diff(zs), grade[1:] * np.diff(d), atol=1e-9)
    # The noise is gone (raw differences give grades of 100 %), the climb is kept.
    assert np.abs(np.diff(z) / 5).max() > 0.5
    assert_allclose(np.median(grade[1:]), 0.04, atol=0.005)


def test_steep_ramp_is_clipped_to_max_grade():
    d = np.arange(0.0, 1000.0, 5.0)
    zs, grade = smooth_profile(d, 0.25 * d, window_m=0.0)
    assert_allclose(grade[1:], 0.12)
    assert_allclose(zs[-1] - zs[0], 0.12 * d[-1])
