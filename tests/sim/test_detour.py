"""The simulator's detours and route-id faults (issue 12 point 8)."""

from __future__ import annotations

import numpy as np
import pytest

from busenergy.errors import SimulationError
from busenergy.sim import FleetConfig, simulate_fleet
from busenergy.sim.cli import parse_faults
from busenergy.sim.faults import FaultConfig
from busenergy.sim.service import detour_geometry
from busenergy.sim.synthetic import local_xy_m


def off_route_m(geom, lat, lon) -> np.ndarray:
    """Distance of each point to the nearest point of the route's polyline [m]."""
    x, y = local_xy_m(
        np.asarray(lat), np.asarray(lon), float(geom.lat_deg[0]), float(geom.lon_deg[0])
    )
    rx, ry = local_xy_m(geom.lat_deg, geom.lon_deg, float(geom.lat_deg[0]), float(geom.lon_deg[0]))
    return np.array([np.min(np.hypot(rx - a, ry - b)) for a, b in zip(x, y, strict=True)])


def test_detour_leaves_the_route_and_comes_back(route_pair):
    g = route_pair[0]
    d = detour_geometry(g, 1000.0, span_m=500.0, offset_m=250.0, ramp_m=150.0)
    off = off_route_m(g, d.lat_deg, d.lon_deg)
    assert off.max() == pytest.approx(250.0, abs=10.0)
    # on the route (within the 10 m spacing of its points) before 1000 m and after
    # 1000 + 500 + 2 * 150 m of route distance
    before = d.distance_m < 990.0
    assert off[before].max() < 6.0
    assert off[d.distance_m > d.length_m - (g.length_m - 1810.0)].max() < 6.0
    assert d.lat_deg[-1] == pytest.approx(g.lat_deg[-1]) and d.lon_deg[-1] == pytest.approx(
        g.lon_deg[-1]
    )
    # longer by what the two ramps add (each at least the 250 m it moves sideways... less
    # the along-route part it replaces): between 0 and 2 * 250 m
    assert 50.0 < d.length_m - g.length_m < 500.0
    # stops along the detour are skipped, the others kept in order
    skipped = [s for s in g.stops if 1000.0 <= s.distance_m <= 1800.0]
    assert len(d.stops) == len(g.stops) - len(skipped)
    assert np.all(np.diff([s.distance_m for s in d.stops]) > 0)
    with pytest.raises(SimulationError, match="does not fit"):
        detour_geometry(g, g.length_m - 300.0)


def test_fleet_with_detours_and_blank_route_ids(route_pair):
    faults = FaultConfig(detour_trips=1, blank_route_ids=True)
    cfg = FleetConfig(routes=route_pair, n_buses=1, trips_per_bus_day=4, seed=3, faults=faults)
    res = simulate_fleet(cfg)
    plain = simulate_fleet(FleetConfig(routes=route_pair, n_buses=1, trips_per_bus_day=4, seed=3))
    tel, truth = res.telemetry, res.truth
    assert tel["route_id"].isna().all()
    det = truth[truth["detour_m"].notna()]
    assert len(det) == 1 and not truth["diverted"].any()
    k = int(det.index[0])
    # the same day as without the detour up to the detour trip's departure (the energies
    # to 1e-4: the auxiliaries' noise is drawn over the whole day's samples)
    cols = ["start_time", "battery_kwh", "distance_m"]
    assert np.allclose(truth[cols].iloc[:k], plain.truth[cols].iloc[:k], rtol=1e-4)
    assert truth["start_time"].iloc[k] == plain.truth["start_time"].iloc[k]
    # the detour trip drives farther, goes 200+ m off its route and ends at its stop
    assert truth["distance_m"].iloc[k] > plain.truth["distance_m"].iloc[k] + 50.0
    row = truth.iloc[k]
    geom = route_pair[0] if row["route_id"].endswith("A") else route_pair[1]
    sel = (tel["time"] >= row["start_time"]) & (tel["time"] <= row["end_time"])
    trip = tel[sel]
    off = off_route_m(geom, trip["lat"].to_numpy()[::50], trip["lon"].to_numpy()[::50])
    assert off.max() > 200.0 and off[-3:].max() < 20.0


def test_wrong_route_ids_name_the_other_route(route_pair):
    faults = FaultConfig(wrong_route_ids=True)
    cfg = FleetConfig(routes=route_pair, n_buses=1, trips_per_bus_day=2, seed=3, faults=faults)
    res = simulate_fleet(cfg)
    for row in res.truth.itertuples():
        sel = (res.telemetry["time"] >= row.start_time) & (res.telemetry["time"] <= row.end_time)
        ids = set(res.telemetry.loc[sel, "route_id"].astype(str))
        assert ids == {"T1-B" if row.route_id == "T1-A" else "T1-A"}


def test_fault_names():
    assert parse_faults("detour") == FaultConfig(detour_trips=1)
    assert parse_faults("no_route_id,wrong_route_id") == FaultConfig(
        blank_route_ids=True, wrong_route_ids=True
    )
    with pytest.raises(SimulationError, match="blank_route_ids must be true or false"):
        FaultConfig(blank_route_ids=1)  # type: ignore[arg-type]
