"""The routes file's optional mean load: the reference mass of the base profiles (issue 12
point 1)."""

from __future__ import annotations

import pytest

from busenergy.errors import RoutesError
from busenergy.routes.config import DEFAULT_MEAN_LOAD_KG, parse_routes

ZONE = {"lat": 51.4442, "lon": 5.4788, "heading": 278.0}


def _routes(**extra: object):
    table = {"id": "401-A", "unladen_mass_kg": 19000, "start": ZONE, "stop": ZONE, **extra}
    return parse_routes({"routes": [table]})


def test_reference_mass_is_unladen_plus_mean_load():
    assert _routes().get("401-A").reference_mass_kg == 19000.0 + DEFAULT_MEAN_LOAD_KG
    r = _routes(mean_load_kg=800).get("401-A")
    assert r.mean_load_kg == 800.0 and r.reference_mass_kg == 19800.0
    assert r.to_dict()["mean_load_kg"] == 800  # kept as read
    assert _routes(mean_load_kg=0).get("401-A").reference_mass_kg == 19000.0


@pytest.mark.parametrize("bad", [-1.0, float("nan"), "heavy", True])
def test_a_bad_mean_load_says_what_it_must_be(bad: object):
    with pytest.raises(RoutesError, match="mean_load_kg must be a number >= 0"):
        _routes(mean_load_kg=bad)
