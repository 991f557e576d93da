"""The routes file's optional numbers: out of range, a route is refused with one line
(bad-input sweep: a negative ``length_m`` was accepted without a word and then ignored)."""

from __future__ import annotations

import math

import pytest

from busenergy.errors import RoutesError
from busenergy.routes.config import parse_routes

ZONE = {"lat": 51.4442, "lon": 5.4788, "heading": 278.0}


def _routes(**extra: object):
    table = {"id": "401-A", "unladen_mass_kg": 19000, "start": ZONE, "stop": ZONE, **extra}
    return parse_routes({"routes": [table]})


@pytest.mark.parametrize(
    ("key", "good", "bad", "says"),
    [
        ("length_m", [8600, 0.5], [0, -8600, math.inf, math.nan, "8.6 km", True], "> 0"),
        ("battery_capacity_kwh", [350, 1e-3], [0, -1, math.inf, "big"], "> 0"),
        ("utc_offset_h", [-14, 0, 5.5, 14], [-14.5, 15, math.nan, "CET", False], "from -14 to 14"),
    ],
)
def test_optional_numbers_in_range_are_kept_and_others_refused(
    key: str, good: list[object], bad: list[object], says: str
) -> None:
    for value in good:
        assert _routes(**{key: value}).get("401-A").extra[key] == value
    for value in bad:
        with pytest.raises(RoutesError, match=rf"route '401-A': {key} must be a number {says}"):
            _routes(**{key: value})
