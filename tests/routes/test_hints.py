"""Why no trip was found: the hint from the telemetry's extent (bad-input sweep: swapped
lat/lon or a flipped speed gave 0 trips with no word on why)."""

from __future__ import annotations

import math

from busenergy.routes.config import parse_routes
from busenergy.routes.hints import Extent, no_trip_hint

A = {"lat": 51.4442, "lon": 5.4788, "heading": 278.0}
B = {"lat": 51.4501, "lon": 5.3901, "heading": 90.0}
ROUTES = parse_routes(
    {"routes": [{"id": "401-A", "unladen_mass_kg": 19000, "start": A, "stop": B}]}
)
ON_ROUTE = Extent(51.44, 51.46, 5.38, 5.49, 0.0, 17.0)


def test_no_hint_when_the_positions_and_speeds_look_right() -> None:
    assert no_trip_hint(ROUTES, ON_ROUTE) is None
    # one zone inside the box (the other 1 km off its edge) is enough
    assert no_trip_hint(ROUTES, Extent(51.43, 51.445, 5.47, 5.48, 0.0, 12.0)) is None


def test_swapped_lat_and_lon_are_named() -> None:
    swapped = Extent(5.38, 5.49, 51.44, 51.46, 0.0, 17.0)
    hint = no_trip_hint(ROUTES, swapped)
    assert hint is not None and "would be with lat and lon swapped" in hint
    assert "lat 5.3800..5.4900, lon 51.4400..51.4600" in hint


def test_a_routes_file_for_elsewhere_is_named() -> None:
    hint = no_trip_hint(ROUTES, Extent(52.3, 52.4, 4.8, 4.95, 0.0, 15.0))
    assert hint is not None and "none of the routes file's zones lies where the buses drove" in hint


def test_a_flipped_speed_is_named() -> None:
    flipped = Extent(51.44, 51.46, 5.38, 5.49, -17.3, 0.0)
    hint = no_trip_hint(ROUTES, flipped)
    assert hint is not None and "speed is never positive (it goes down to -17.3 m/s)" in hint
    assert no_trip_hint(ROUTES, Extent(51.44, 51.46, 5.38, 5.49, -0.1, 3.0)) is None


def test_no_gps_at_all_is_named() -> None:
    assert "no sample has a GPS position" in (no_trip_hint(ROUTES, Extent()) or "")


def test_extents_merge_ignoring_nan() -> None:
    a = Extent(1.0, 2.0, 3.0, 4.0, math.nan, math.nan)
    b = Extent(0.5, 1.5, 3.5, 5.0, -1.0, 2.0)
    assert a.merge(b) == Extent(0.5, 2.0, 3.0, 5.0, -1.0, 2.0)
    assert Extent().merge(a) == a
