"""Prior reference profiles from a route's geometry (``busenergy profile prior``)."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_array_equal
from typer.testing import CliRunner

from busenergy.cli import app
from busenergy.errors import InputError
from busenergy.routes.config import DEFAULT_MEAN_LOAD_KG, Route, Zone
from busenergy.sim import simulate_trip
from busenergy.sim.cli import routes_for_geometries
from busenergy.sim.geo import line_401
from busenergy.sim.prior import build_prior_profile, prior_conditions, trip_record
from busenergy.sim.vehicles import get_bus_type
from busenergy.store import open_store


@pytest.fixture(scope="module")
def geoms():
    return line_401()


@pytest.fixture(scope="module")
def route_a(geoms, tmp_path_factory):
    path = tmp_path_factory.mktemp("routes") / "routes.toml"
    routes = routes_for_geometries(list(geoms.values()), path, 19000.0, "18m")
    return routes[0], path


@pytest.fixture(scope="module")
def prior_a(route_a):
    return build_prior_profile(route_a[0], n_trips=8, seed=3)


def test_kind_health_length(prior_a, geoms):
    assert prior_a.kind == "prior"
    assert prior_a.healthy, prior_a.health()
    assert prior_a.trip_count == 8
    assert prior_a.mass_kg == 19000.0 + DEFAULT_MEAN_LOAD_KG  # the reference mass (issue 12)
    assert prior_a.length_m == pytest.approx(geoms["401-A"].length_m, rel=0.02)
    prov = prior_a.provenance
    assert prov["source"] == "busenergy profile prior"
    assert (prov["bus_type"], prov["n_trips"], prov["seed"]) == ("18m", 8, 3)
    # an 18 m e-bus on 8.6 km: roughly 1..2.5 kWh/km (the source's 401 data: ~1.5)
    kwh_km = prior_a.normative_kwh(19000.0) / (prior_a.length_m / 1e3)
    assert 0.8 < kwh_km < 2.5


def test_deterministic_for_a_seed(route_a, prior_a):
    again = build_prior_profile(route_a[0], n_trips=8, seed=3)
    for name in ("distance_m", "rci_m_s2", "time_s", "aux_power_w"):
        assert_array_equal(getattr(again, name), getattr(prior_a, name))
    other = build_prior_profile(route_a[0], n_trips=8, seed=4)
    assert other.measured_kwh != prior_a.measured_kwh


def test_conditions_spread_over_load_year_and_hour():
    bus = get_bus_type("18m")
    cond = prior_conditions("401-A", bus, 16, seed=1)
    temps = np.array([c.ambient_c for c in cond])
    masses = np.array([c.mass_kg for c in cond])
    hours = np.array([c.hour for c in cond])
    assert temps.max() - temps.min() > 10.0  # winter and summer days
    assert masses.min() > bus.chassis.unladen_mass_kg
    assert masses.max() - masses.min() > 0.3 * 75.0 * bus.capacity_passengers
    assert hours.min() < 10.0 and hours.max() > 17.0
    # the same seed and count give the same conditions
    assert prior_conditions("401-A", bus, 16, seed=1) == cond


def test_trip_record_conserves_energy(geoms):
    sim = simulate_trip(geoms["401-B"], seed=2)
    rec = trip_record(sim, "401-B", "t", 19000.0)
    assert rec.health() == []
    assert rec.measured_kwh == pytest.approx(sim.energy_kwh("battery"), rel=1e-12)
    assert rec.length_m == pytest.approx(sim.distance_m[-1], abs=2.0)


def test_unknown_route_without_geometry():
    r = Route(
        id="77-X",
        name="x",
        unladen_mass_kg=19000.0,
        start=Zone(lat=51.0, lon=5.0, heading=0.0),
        stop=Zone(lat=51.1, lon=5.0, heading=0.0),
    )
    with pytest.raises(InputError, match=r"'77-X' has no built-in geometry .*401-A, 401-B"):
        build_prior_profile(r)


def test_geometry_given_for_any_route_id(geoms):
    r = Route(
        id="77-X",
        name="x",
        unladen_mass_kg=13000.0,
        start=Zone(lat=51.0, lon=5.0, heading=0.0),
        stop=Zone(lat=51.1, lon=5.0, heading=0.0),
    )
    prof = build_prior_profile(r, bus_type="12m", n_trips=2, geometry=geoms["401-B"])
    assert prof.route_id == "77-X" and prof.kind == "prior" and prof.mass_kg == r.reference_mass_kg


def test_cli_stores_the_prior(route_a, tmp_path):
    _, routes_path = route_a
    store = tmp_path / "s.sqlite"
    result = CliRunner().invoke(
        app,
        [
            "profile",
            "prior",
            "--routes",
            str(routes_path),
            "--route",
            "401-A",
            "--store",
            str(store),
            "--trips",
            "4",
        ],
    )
    assert result.exit_code == 0, result.output
    assert "stored prior profile of route 401-A" in result.output
    with open_store(str(store)) as st:
        prof = st.load_profile("401-A", "prior")
    assert prof is not None
    assert prof.kind == "prior" and prof.trip_count == 4


def test_cli_unknown_route_exits_2(tmp_path):
    routes = tmp_path / "r.toml"
    routes.write_text(
        '[[routes]]\nid = "77-X"\nname = "x"\nunladen_mass_kg = 19000\n'
        "start = { lat = 51.0, lon = 5.0, heading = 0 }\n"
        "stop = { lat = 51.1, lon = 5.0, heading = 0 }\n"
    )
    store = tmp_path / "s.sqlite"
    cases = (("77-X", "has no built-in geometry"), ("401-A", "unknown route '401-A'"))
    for route, message in cases:  # no geometry / not in the routes file
        result = CliRunner().invoke(
            app,
            ["profile", "prior", "--routes", str(routes), "--route", route, "--store", str(store)],
        )
        assert result.exit_code == 2, route
        text = " ".join(result.stderr.split())
        assert text.startswith("busenergy: error:") and message in text, text
