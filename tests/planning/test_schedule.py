"""Schedule CSV: time forms, derived layovers, and errors that say what is wrong."""

from __future__ import annotations

from pathlib import Path

import pytest

from busenergy.errors import ScheduleError
from busenergy.planning import block_of_vehicle, parse_time_s, read_schedule, write_schedule

HEADER = "block_id,vehicle_id,route_id,departure,arrival,deadhead_km,deadhead_min,layover_min\n"


def _write(tmp_path: Path, body: str, header: str = HEADER) -> Path:
    p = tmp_path / "s.csv"
    p.write_text(header + body, encoding="utf-8")
    return p


def test_time_forms():
    assert parse_time_s("1700000000.5") == 1_700_000_000.5
    assert parse_time_s("06:30") == 6 * 3600 + 30 * 60
    assert parse_time_s("25:01:30") == 25 * 3600 + 60 + 30  # GTFS: after midnight
    assert parse_time_s("2024-01-15T06:00:00+01:00") == parse_time_s("2024-01-15T05:00:00")
    with pytest.raises(ScheduleError, match="not seconds, HH:MM"):
        parse_time_s("soon")
    with pytest.raises(ScheduleError, match=">= 60"):
        parse_time_s("06:75")


def test_blocks_layovers_and_order(tmp_path):
    p = _write(
        tmp_path,
        # rows out of order; the second leg's layover derived: 07:00 - 06:40 - 5 min = 15 min
        "B1,bus7,R-B,07:00,07:30,2.0,5,\n"
        "B1,bus7,R-A,06:00,06:40,,,10\n"
        "B2,bus8,R-A,06:10,06:50,,,\n"
        "B1,bus7,,07:30,07:45,3.5,15,0\n",
    )
    blocks = read_schedule(p)
    assert [b.block_id for b in blocks] == ["B1", "B2"]
    b1 = blocks[0]
    assert [leg.route_id for leg in b1.legs] == ["R-A", "R-B", ""]
    assert b1.legs[0].layover_s == 600.0  # given
    assert b1.legs[1].layover_s == pytest.approx(15 * 60.0)  # derived
    assert b1.legs[1].deadhead_km == 2.0 and b1.legs[1].deadhead_s == 300.0
    assert not b1.legs[2].is_trip and b1.legs[2].deadhead_km == 3.5
    assert blocks[1].legs[0].layover_s == 0.0  # a block's first leg without layover_min
    assert [leg.trip_id for leg in b1.legs] == ["B1-2", "B1-1", "B1-3"]  # by row order
    assert block_of_vehicle(blocks, "bus8") is blocks[1]
    assert block_of_vehicle(blocks, "bus9") is None
    # round trip through write_schedule
    again = read_schedule(_roundtrip(blocks, tmp_path))
    assert [leg.to_dict() for leg in again[0].legs] == [leg.to_dict() for leg in b1.legs]


def _roundtrip(blocks, tmp_path: Path) -> Path:
    p = tmp_path / "again.csv"
    write_schedule(blocks, p)
    return p


def test_locate_and_next_index(tmp_path):
    p = _write(tmp_path, "B,v,R-A,100,200,,,\nB,v,R-B,300,400,,,\nB,v,R-A,500,600,,,\n")
    (b,) = read_schedule(p)
    assert b.locate("R-A", 480.0) == 2
    assert b.locate("R-A", 90.0) == 0
    assert b.locate("R-A", 90.0, after=0) == 2  # leg 0 already done
    assert b.locate("R-C", 90.0) is None
    assert b.next_index(250.0) == 1
    assert b.next_index(700.0) == 3


@pytest.mark.parametrize(
    ("body", "header", "match"),
    [
        ("B,v,R-A,06:00,06:30,,,\n", "block_id,route_id,departure\n", "missing column"),
        ("B,v,R-A,06:30,06:00,,,\n", HEADER, "before its departure"),
        ("B,v,R-A,06:00,06:40,,,\nB,v,R-B,06:30,07:00,,,\n", HEADER, "before leg"),
        ("B,v,R-A,06:00,06:40,-1,,\n", HEADER, "deadhead_km must be a number >= 0"),
        ("B,v,R-A,06:00,06:40,x,,\n", HEADER, "is not a number of km"),
        (",v,R-A,06:00,06:40,,,\n", HEADER, "empty block_id"),
        ("B,v,R-A,06:00,06:40,,,\nB,w,R-B,07:00,07:40,,,\n", HEADER, "one block is one bus"),
        ("", HEADER, "no rows"),
    ],
)
def test_bad_schedules_say_what_is_wrong(tmp_path, body, header, match):
    with pytest.raises(ScheduleError, match=match):
        read_schedule(_write(tmp_path, body, header))


def test_unreadable_file(tmp_path):
    with pytest.raises(ScheduleError, match="cannot read schedule"):
        read_schedule(tmp_path / "missing.csv")


@pytest.mark.parametrize(
    ("content", "match"),
    [
        (b"\x1f\x8b\x08\x00 gzip", r"is not UTF-8 text \(byte 0x8b at offset 1\); give a UTF-8"),
        (
            b'block_id,route_id,departure,arrival\nB1,"' + b"x" * 200_000 + b"\n",
            r"is not a CSV file \(field larger than field limit",
        ),
    ],
)
def test_a_schedule_that_is_not_csv_text_is_a_schedule_error(
    tmp_path: Path, content: bytes, match: str
) -> None:
    """Regression: ``plan --schedule`` of a binary (here gzipped) file ended in a
    UnicodeDecodeError traceback; an unterminated quote in a csv.Error one."""
    path = tmp_path / "blocks.csv"
    path.write_bytes(content)
    with pytest.raises(ScheduleError, match=match):
        read_schedule(path)
