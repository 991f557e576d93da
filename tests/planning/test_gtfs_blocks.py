"""Blocks from a GTFS feed: trips by block_id, times from stop_times, routes mapped."""

from __future__ import annotations

import zipfile
from pathlib import Path

import pytest
from typer.testing import CliRunner

from busenergy.cli import app
from busenergy.errors import ScheduleError
from busenergy.planning import blocks_from_gtfs

TRIPS = """route_id,service_id,trip_id,direction_id,block_id
G1,WK,t1,0,b7
G1,WK,t2,1,b7
G1,WK,t3,0,b7
G1,SA,t4,0,b8
G2,WK,t5,0,
"""
STOP_TIMES = """trip_id,arrival_time,departure_time,stop_id,stop_sequence
t1,06:00:00,06:00:00,s1,1
t1,06:09:00,06:09:30,s2,2
t1,06:20:00,06:20:00,s3,3
t2,06:30:00,06:30:00,s3,1
t2,06:52:00,06:52:00,s1,2
t3,25:10:00,25:10:00,s1,1
t3,25:30:00,25:30:00,s3,2
t4,07:00:00,07:00:00,s1,1
t4,07:20:00,07:20:00,s3,2
t5,08:00:00,08:00:00,s1,1
t5,08:20:00,08:20:00,s3,2
"""


def feed(tmp_path: Path, trips: str = TRIPS) -> Path:
    p = tmp_path / "feed.zip"
    with zipfile.ZipFile(p, "w") as z:
        z.writestr("trips.txt", trips)
        z.writestr("stop_times.txt", STOP_TIMES)
    return p


def test_blocks_from_a_feed(tmp_path):
    blocks = blocks_from_gtfs(feed(tmp_path), {"G1:0": "T-A", "G1:1": "T-B"}, "WK")
    (b,) = blocks  # b8 is Saturday's, t5 has no block
    assert b.block_id == "b7" and b.vehicle_id == ""
    assert [leg.trip_id for leg in b.legs] == ["t1", "t2", "t3"]
    assert [leg.route_id for leg in b.legs] == ["T-A", "T-B", "T-A"]
    assert b.legs[0].departure_s == 6 * 3600.0 and b.legs[0].arrival_s == 6 * 3600.0 + 1200.0
    assert b.legs[1].layover_s == 600.0  # 06:20 to 06:30
    assert b.legs[2].departure_s == 25 * 3600.0 + 600.0  # past midnight
    every = blocks_from_gtfs(feed(tmp_path), {"G1": "T-A"})
    assert sorted(x.block_id for x in every) == ["b7", "b8"]
    assert {leg.route_id for x in every for leg in x.legs} == {"T-A"}


def test_feed_without_blocks_is_a_clear_error(tmp_path, public_fixtures):
    with pytest.raises(ScheduleError, match="has a block_id; give the blocks as a schedule"):
        blocks_from_gtfs(public_fixtures / "gtfs" / "cairns_gtfs.zip", {})
    with pytest.raises(ScheduleError, match="of service 'SU'"):
        blocks_from_gtfs(feed(tmp_path), {}, "SU")
    with pytest.raises(ScheduleError, match="cannot read GTFS feed"):
        blocks_from_gtfs(tmp_path / "none.zip", {})


def test_plan_from_gtfs(tmp_path, routes_file, sqlite_store):
    r = CliRunner().invoke(
        app,
        [
            "plan", "--gtfs", str(feed(tmp_path)), "--gtfs-service", "WK",
            "--gtfs-route", "G1:0=T-A", "--gtfs-route", "G1:1=T-B",
            "--routes", str(routes_file), "--store", str(sqlite_store),
            "--capacity-kwh", "50", "--soc-pct", "90",
        ],
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    assert "block b7" in r.output and "1 blocks, 3 legs" in r.output
    r = CliRunner().invoke(
        app, ["plan", "--routes", str(routes_file), "--store", str(sqlite_store)]
    )
    assert r.exit_code == 2 and "--schedule FILE.csv or --gtfs FEED.zip" in r.output
