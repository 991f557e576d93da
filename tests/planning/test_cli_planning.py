"""``busenergy profile map`` and ``busenergy plan``, and the service's planning start-up."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
from typer.testing import CliRunner, Result

from busenergy.cli import app
from busenergy.errors import InputError, ScheduleError
from busenergy.service import FleetService
from busenergy.service.planning import capacity_of, monitor_for, start_planning
from busenergy.store import open_store
from busenergy.store.memory import MemoryStore


def run(*args: object) -> Result:
    return CliRunner().invoke(app, [str(a) for a in args])


def schedule_file(tmp_path: Path) -> Path:
    p = tmp_path / "schedule.csv"
    p.write_text(
        "block_id,vehicle_id,route_id,departure,arrival,deadhead_km,deadhead_min,layover_min\n"
        "B1,bus1,T-A,06:00,06:03,1.5,4,\n"
        "B1,bus1,T-B,06:10,06:13,,,\n"
        "B1,bus1,,06:13,06:20,3,7,0\n"
        "B2,bus2,T-A,06:30,06:33,,,\n",
        encoding="utf-8",
    )
    return p


def test_profile_map_writes_geojson_that_adds_up(tmp_path, routes_file, sqlite_store, routes):
    out = tmp_path / "map.geojson"
    r = run(
        "profile", "map", "--routes", routes_file, "--store", sqlite_store,
        "--route", "T-A", "--segment-m", 250, "--out", out,
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    assert "4 segments of 250 m" in r.output
    doc = json.loads(out.read_text())
    assert doc["type"] == "FeatureCollection" and len(doc["features"]) == 4
    with open_store(str(sqlite_store), create=False) as st:
        prof = st.active_profile("T-A").profile
    total = sum(f["properties"]["total_kwh"] for f in doc["features"])
    assert total == pytest.approx(prof.normative_kwh(prof.mass_kg))
    assert doc["features"][0]["properties"]["profile_version"] is not None


def test_profile_map_unknown_route_is_a_clear_error(tmp_path, routes_file, sqlite_store):
    r = run(
        "profile", "map", "--routes", routes_file, "--store", sqlite_store,
        "--route", "T-Z", "--out", tmp_path / "m.geojson",
    )  # fmt: skip
    assert r.exit_code == 2
    assert "unknown route 'T-Z'; known routes: T-A, T-B" in r.output
    assert not (tmp_path / "m.geojson").exists()


def test_plan_prints_and_writes_each_leg(tmp_path, routes_file, sqlite_store):
    out = tmp_path / "plan.csv"
    r = run(
        "plan", "--schedule", schedule_file(tmp_path), "--routes", routes_file,
        "--store", sqlite_store, "--soc-pct", 60, "--capacity-kwh", 20, "--out", out,
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    assert "block B1 (vehicle bus1)" in r.output and "2 blocks, 4 legs" in r.output
    with out.open() as fh:
        rows = list(csv.DictReader(fh))
    assert [x["trip_id"] for x in rows] == ["B1-1", "B1-2", "B1-3", "B2-1"]
    b1 = [x for x in rows if x["block_id"] == "B1"]
    soc = [float(x["soc_end_pct"]) for x in b1]
    energy = [float(x["energy_kwh"]) for x in b1]
    for k in range(3):
        assert soc[k] == pytest.approx(60.0 - 100.0 * sum(energy[: k + 1]) / 20.0)
    assert float(b1[0]["deadhead_kwh"]) > 0 and float(b1[1]["layover_kwh"]) > 0
    assert float(b1[2]["trip_kwh"]) == 0.0 and float(b1[2]["deadhead_kwh"]) > 0
    # a small battery: below the reserve, said on the terminal
    r = run(
        "plan", "--schedule", schedule_file(tmp_path), "--routes", routes_file,
        "--store", sqlite_store, "--soc-pct", 30, "--capacity-kwh", 5,
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    assert "re-schedule: block B1" in r.output and "below the 20 % reserve" in r.output


def test_plan_needs_a_capacity(tmp_path, routes_file, sqlite_store):
    r = run(
        "plan", "--schedule", schedule_file(tmp_path), "--routes", routes_file,
        "--store", sqlite_store,
    )  # fmt: skip
    assert r.exit_code == 2 and "--capacity-kwh" in r.output


def test_start_planning(tmp_path, routes):
    service = FleetService(routes, MemoryStore())
    with pytest.raises(InputError, match="--capacity-kwh"):
        start_planning(service, schedule_file(tmp_path))
    bad = tmp_path / "bad.csv"
    bad.write_text("block_id,route_id\nB,T-A\n", encoding="utf-8")
    with pytest.raises(ScheduleError, match="missing column"):
        start_planning(service, bad, capacity_kwh=100.0)
    m = start_planning(service, schedule_file(tmp_path), reserve_pct=25.0, capacity_kwh=100.0)
    assert monitor_for(service) is m and m in service.listeners
    assert m.settings.reserve_pct == 25.0 and [b.block_id for b in m.blocks] == ["B1", "B2"]


def test_capacity_from_the_routes_file():
    from busenergy.routes.config import Route, RouteSet, Zone

    z = Zone(51.0, 5.0, 0.0)
    plain = Route("A", "a", 19_000.0, z, z)
    typed = Route("B", "b", 12_000.0, z, z, {"bus_type": "12m"})
    given = Route("C", "c", 12_000.0, z, z, {"battery_capacity_kwh": 420})
    assert capacity_of(RouteSet((plain,))) is None
    assert capacity_of(RouteSet((plain, typed))) == 240.0
    assert capacity_of(RouteSet((typed, given))) == 420.0
