"""Reading telemetry files into a TelemetryTable: columns, dtypes, order, duplicates, counts."""

from __future__ import annotations

import gzip
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from busenergy.errors import TelemetryError
from busenergy.telemetry import (
    DRIVETRAIN,
    NAMES,
    OPTIONAL,
    REQUIRED,
    TelemetryTable,
    read_telemetry,
    write_telemetry,
)

HEADER_REQUIRED = ",".join(REQUIRED)


def make_frame(n: int = 30, seed: int = 0, vehicles: int = 2) -> pd.DataFrame:
    """A small realistic frame with every contract column, in time order."""
    rng = np.random.default_rng(seed)
    vid = np.array([f"bus{i % vehicles}" for i in range(n)], dtype=object)
    data = {
        "time": 1_700_000_000.0 + np.arange(n) * 0.1,
        "vehicle_id": vid,
        "route_id": np.array(["401-A" if i % 3 else "" for i in range(n)], dtype=object),
        "lat": 51.4442 + rng.normal(0, 1e-3, n),
        "lon": 5.4788 + rng.normal(0, 1e-3, n),
        "heading": rng.uniform(0, 360, n),
        "speed": rng.uniform(0, 15, n),
        "distance": np.cumsum(rng.uniform(0, 1.5, n)),
        "battery_voltage": rng.normal(650, 5, n),
        "battery_current": rng.normal(50, 60, n),
        "drive_voltage": rng.normal(650, 5, n),
        "drive_current": rng.normal(40, 60, n),
        "bellow_front": rng.normal(400, 20, n),
        "bellow_rear": rng.normal(500, 20, n),
        "bellow_middle": rng.normal(450, 20, n),
        "ambient_temperature": np.full(n, 12.5),
        "soc": rng.uniform(20, 90, n),
    }
    return pd.DataFrame({k: pd.Series(v, dtype=v.dtype) for k, v in data.items()})


def write_text(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


def minimal_csv(rows: list[str], header: str = HEADER_REQUIRED) -> str:
    return header + "\n" + "\n".join(rows) + "\n"


# --------------------------------------------------------------------------- errors


def test_missing_required_columns_names_file_columns_and_required_set(tmp_path: Path) -> None:
    header = "time,vehicle_id,heading,speed,battery_voltage,battery_current"
    path = write_text(tmp_path / "x.csv", minimal_csv(["1,a,0,0,600,10"], header))
    expected = (
        f"telemetry file {path} lacks required columns: lat, lon; "
        "required: time, vehicle_id, lat, lon, heading, speed, battery_voltage, battery_current"
    )
    with pytest.raises(TelemetryError) as info:
        read_telemetry([path])
    assert str(info.value) == expected


def test_missing_required_columns_in_parquet(tmp_path: Path) -> None:
    path = tmp_path / "x.parquet"
    make_frame().drop(columns=["speed"]).to_parquet(path)
    with pytest.raises(TelemetryError, match=r"x\.parquet lacks required columns: speed; "):
        read_telemetry([path])


@pytest.mark.parametrize(
    ("name", "content", "match"),
    [
        ("empty.csv", "", "is empty; expected a header row"),
        ("blank.csv", "\n\n", "has no header row"),
        ("x.txt", "time\n", r"unknown format '\.txt'; use a \.csv, \.csv\.gz or \.parquet"),
        ("bad.parquet", "not parquet", "cannot be read as Parquet"),
        ("bad.csv.gz", "not gzip", "cannot be read"),
    ],
)
def test_unreadable_files_say_what_to_do(
    tmp_path: Path, name: str, content: str, match: str
) -> None:
    path = write_text(tmp_path / name, content)
    with pytest.raises(TelemetryError, match=match):
        read_telemetry([path])


def test_missing_file_and_no_files(tmp_path: Path) -> None:
    with pytest.raises(TelemetryError, match="does not exist; check the path"):
        read_telemetry([tmp_path / "nope.csv"])
    with pytest.raises(TelemetryError, match="no telemetry files given"):
        read_telemetry([])


def test_doubled_contract_column_is_an_error(tmp_path: Path) -> None:
    path = write_text(
        tmp_path / "d.csv", minimal_csv(["1,a,0,0,0,0,600,10,3"], HEADER_REQUIRED + ",speed")
    )
    with pytest.raises(TelemetryError, match="names columns more than once: speed"):
        read_telemetry([path])


# --------------------------------------------------------------------------- columns


def test_missing_optional_columns_are_nan_and_not_present(tmp_path: Path) -> None:
    path = write_text(
        tmp_path / "min.csv",
        minimal_csv(["2,b,51.4,5.4,90,3.5,600,10", "1,a,51.4,5.4,90,3.0,601,-5"]),
    )
    table = read_telemetry([path])
    assert tuple(table.frame.columns) == NAMES
    assert table.present == frozenset(REQUIRED)
    assert not table.has_drivetrain
    for col in OPTIONAL:
        if col == "route_id":
            assert table.frame[col].tolist() == ["", ""]
        else:
            assert table.frame[col].dtype == np.float64
            assert table.frame[col].isna().all(), col
    assert table.report.files[0].columns_missing == OPTIONAL
    assert any("no drive-train columns" in n for n in table.report.notes)
    assert table.frame["time"].tolist() == [1.0, 2.0]


def test_present_is_the_union_over_files(tmp_path: Path) -> None:
    a = write_text(tmp_path / "a.csv", minimal_csv(["1,a,51.4,5.4,90,3,600,10"]))
    frame = make_frame(4)[list(REQUIRED) + list(DRIVETRAIN)]
    b = write_telemetry(frame, tmp_path / "b.parquet")
    table = read_telemetry([a, b])
    assert table.present == frozenset(REQUIRED) | frozenset(DRIVETRAIN)
    assert table.has_drivetrain
    assert table.frame["drive_current"].isna().sum() == 1  # the row from a.csv


def test_dtypes_extra_columns_and_text(tmp_path: Path) -> None:
    header = "extra," + HEADER_REQUIRED + ",route_id,other"
    rows = [
        "x,3,007,51.4,5.4,90,3,600,10, 401-A ,y",  # vehicle id with leading zeros stays text
        "x,1,8,51.4,5.4,90,3,600,10,,y",  # empty route_id -> ""
        "x,2,8,51.4,5.4,90,3,600,10,NA,y",  # a route may be called NA: text is kept
    ]
    table = read_telemetry([write_text(tmp_path / "t.csv", minimal_csv(rows, header))])
    f = table.frame
    assert tuple(f.columns) == NAMES
    assert f["vehicle_id"].dtype == object and f["route_id"].dtype == object
    assert f["vehicle_id"].tolist() == ["8", "8", "007"]
    assert f["route_id"].tolist() == ["", "NA", "401-A"]
    assert all(type(v) is str for v in f["vehicle_id"]) and all(
        type(v) is str for v in f["route_id"]
    )
    assert all(f[c].dtype == np.float64 for c in NAMES if c not in ("vehicle_id", "route_id"))
    assert table.vehicles() == ["007", "8"]


def test_junk_values_become_nan_and_are_counted(tmp_path: Path) -> None:
    rows = [
        "1,a,51.4,5.4,90,abc,600,10",
        "2,a,,5.4,NaN,3,600,10",  # empty and NaN are missing values, not junk
        "3,a,51.4,5.4,90,1;5,x,10",
        "oops,a,51.4,5.4,90,3,600,10",  # junk time: counted and the row dropped
        "5,,51.4,5.4,90,3,600,10",  # no vehicle: dropped
        "inf,a,51.4,5.4,90,3,600,10",  # non-finite time: dropped
    ]
    table = read_telemetry([write_text(tmp_path / "j.csv", minimal_csv(rows))])
    r = table.report
    assert r.unparseable == {"time": 1, "speed": 2, "battery_voltage": 1}
    assert r.dropped_no_vehicle == 1
    assert r.dropped_bad_time == 2
    assert (r.rows_read, r.rows_kept) == (6, 3)
    f = table.frame
    assert f["time"].tolist() == [1.0, 2.0, 3.0]
    assert np.isnan(f["speed"][0]) and f["speed"][1] == 3.0 and np.isnan(f["speed"][2])
    assert np.isnan(f["lat"][1]) and np.isnan(f["heading"][1])
    assert any("'abc'" in n for n in r.notes)
    assert any("unparseable values set to NaN: time 1, speed 2" in ln for ln in r.to_lines())


def test_malformed_lines_are_skipped_and_noted(tmp_path: Path) -> None:
    rows = ["1,a,51.4,5.4,90,3,600,10", "2,a,51.4,5.4", "3,a,51.4,5.4,90,3,600,10,9,9"]
    table = read_telemetry([write_text(tmp_path / "m.csv", minimal_csv(rows))])
    assert table.frame["time"].tolist() == [1.0]
    assert any("skipped 2 malformed line(s)" in n for n in table.report.notes)


def test_invalid_utf8_falls_back_to_the_c_engine(tmp_path: Path) -> None:
    path = tmp_path / "latin.csv"
    path.write_bytes(minimal_csv(["1,b\xe9,51.4,5.4,90,3,600,10"]).encode("latin-1"))
    table = read_telemetry([path])
    assert table.report.files[0].engine == "c"
    assert len(table) == 1 and table.frame["vehicle_id"][0].startswith("b")


# --------------------------------------------------------------------------- order and duplicates


def test_unsorted_input_is_sorted_stably_and_reordering_counted(tmp_path: Path) -> None:
    rows = [
        "3,a,1,1,1,1,1,1",
        "1,a,1,1,1,1,1,1",  # out of order for a (below 3)
        "2,b,1,1,1,1,1,1",  # b's first row: in order for b
        "2,c,1,1,1,1,1,1",  # equal time: keeps input order b, c
        "1,b,1,1,1,1,1,1",  # out of order for b
    ]
    table = read_telemetry([write_text(tmp_path / "u.csv", minimal_csv(rows))])
    f = table.frame
    assert list(zip(f["time"], f["vehicle_id"], strict=True)) == [
        (1.0, "a"), (1.0, "b"), (2.0, "b"), (2.0, "c"), (3.0, "a"),
    ]  # fmt: skip
    assert table.report.reordered == 2
    assert table.report.files[0].reordered == 2
    assert list(f.index) == list(range(5))


def test_duplicates_dropped_and_counted(tmp_path: Path) -> None:
    rows = [
        "1,a,51.4,5.4,90,3,600,10",
        "1,a,51.4,5.4,90,3,600,10",  # exact duplicate
        "1,a,51.4,5.4,90,4,600,10",  # same vehicle and time, other speed: conflict
        "1,b,51.4,5.4,90,4,600,10",  # other vehicle: kept
        "2,a,,5.4,90,3,600,10",
        "2,a,,5.4,90,3,600,10",  # exact duplicate with NaN
    ]
    table = read_telemetry([write_text(tmp_path / "d.csv", minimal_csv(rows))])
    r = table.report
    assert (r.dropped_duplicates, r.conflicting_duplicates) == (2, 1)
    f = table.frame
    assert list(zip(f["time"], f["vehicle_id"], f["speed"], strict=True)) == [
        (1.0, "a", 3.0), (1.0, "b", 4.0), (2.0, "a", 3.0),
    ]  # fmt: skip


def test_duplicates_across_files(tmp_path: Path) -> None:
    frame = make_frame(20)
    a = write_telemetry(frame.iloc[:12], tmp_path / "a.csv")
    b = write_telemetry(frame.iloc[8:], tmp_path / "b.csv.gz")
    table = read_telemetry([a, b])
    assert table.report.dropped_duplicates == 4
    pd.testing.assert_frame_equal(table.frame, frame)


# --------------------------------------------------------------------------- formats


def test_csv_gz_and_parquet_of_the_same_data_give_identical_frames(tmp_path: Path) -> None:
    frame = make_frame(50, seed=3, vehicles=3)
    frame.loc[5, "lat"] = np.nan
    frame.loc[7, "route_id"] = ""
    csv = write_telemetry(frame.iloc[:25], tmp_path / "a.csv")
    pq_ = write_telemetry(frame.iloc[25:], tmp_path / "b.parquet")
    gz = write_telemetry(frame.iloc[25:], tmp_path / "b.csv.gz")
    with gzip.open(gz, "rt") as fh:
        assert fh.readline().startswith('"time","vehicle_id"')
    mixed = read_telemetry([csv, pq_])
    csv_only = read_telemetry([csv, gz])
    all_parquet = read_telemetry([write_telemetry(frame, tmp_path / "all.parquet")])
    pd.testing.assert_frame_equal(mixed.frame, csv_only.frame)
    pd.testing.assert_frame_equal(mixed.frame, all_parquet.frame)
    pd.testing.assert_frame_equal(mixed.frame, frame)  # floats round-trip exactly
    assert [f.engine for f in mixed.report.files] == ["pyarrow", "parquet"]


def test_parquet_with_odd_types(tmp_path: Path) -> None:
    frame = pd.DataFrame(
        {
            "time": np.array([2, 1], dtype=np.int64),
            "vehicle_id": np.array([7, 8], dtype=np.int64),  # ids stored as numbers
            "lat": ["51.4", "junk"],  # numbers stored as text
            "lon": [5.4, 5.4],
            "heading": [1.0, 2.0],
            "speed": [1.0, 2.0],
            "battery_voltage": np.array([600, 601], dtype=np.int32),
            "battery_current": [1.0, None],
            "route_id": pd.Categorical(["401-A", None]),
        }
    )
    path = tmp_path / "odd.parquet"
    frame.to_parquet(path)
    f = read_telemetry([path]).frame
    assert f["vehicle_id"].tolist() == ["8", "7"]
    assert f["route_id"].tolist() == ["", "401-A"]
    assert np.isnan(f["lat"][0]) and f["lat"][1] == 51.4
    assert f["battery_voltage"].tolist() == [601.0, 600.0]


def test_write_is_atomic_and_leaves_no_temp_files(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import busenergy.telemetry.readers as readers

    frame = make_frame(5)
    target = tmp_path / "out.csv"
    target.write_text("old", encoding="utf-8")

    def fail_midway(table: object, sink: object) -> None:
        sink.write(b"time,vehic")  # type: ignore[attr-defined]
        raise OSError("disk full")

    with monkeypatch.context() as m:
        m.setattr(readers.pacsv, "write_csv", fail_midway)
        with pytest.raises(OSError, match="disk full"):
            write_telemetry(frame, target)
    assert target.read_text(encoding="utf-8") == "old"  # the old file survives untouched
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.csv"]  # no temp file left
    write_telemetry(frame, target)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.csv"]
    pd.testing.assert_frame_equal(read_telemetry([target]).frame, frame)
    with pytest.raises(TelemetryError, match="unknown format"):
        write_telemetry(frame, tmp_path / "out.xlsx")


def test_write_table_writes_present_columns_only(tmp_path: Path) -> None:
    src = write_text(tmp_path / "min.csv", minimal_csv(["1,a,51.4,5.4,90,3,600,10"]))
    table = read_telemetry([src])
    back = read_telemetry([write_telemetry(table, tmp_path / "again.parquet")])
    assert back.present == table.present
    pd.testing.assert_frame_equal(back.frame, table.frame)


# --------------------------------------------------------------------------- table methods


def test_select_split_by_day_and_concat(tmp_path: Path) -> None:
    day = 86400.0
    frame = make_frame(6, vehicles=2)
    # two samples just before and after UTC midnight of 2024-01-02, one the next day
    frame["time"] = [1704153599.0, 1704153600.0, 1704153600.5, 1704240000.0, 1704240001.0, 1e9]
    table = read_telemetry([write_telemetry(frame, tmp_path / "d.parquet")])
    days = table.split_by_day()
    assert list(days) == ["2001-09-09", "2024-01-01", "2024-01-02", "2024-01-03"]
    assert [len(t) for t in days.values()] == [1, 1, 2, 2]
    local = table.split_by_day(utc_offset_h=1.0)  # 23:59:59 UTC is 00:59:59 next day
    assert [len(t) for t in local.values()] == [1, 3, 2]
    assert all(tuple(t.frame.columns) == NAMES for t in days.values())
    assert days["2024-01-02"].frame["time"].min() >= 1704153600.0
    assert days["2024-01-02"].frame["time"].max() < 1704153600.0 + day

    bus0 = table.select(vehicles=["bus0"])
    assert bus0.vehicles() == ["bus0"]
    assert list(bus0.frame.index) == list(range(len(bus0)))
    fast = table.select(table.frame["speed"].to_numpy() > 5, vehicles="bus1")
    assert set(fast.frame["vehicle_id"]) <= {"bus1"} and (fast.frame["speed"] > 5).all()
    with pytest.raises(ValueError, match="mask must be booleans of shape"):
        table.select([True])

    joined = TelemetryTable.concat(days.values())
    pd.testing.assert_frame_equal(joined.frame, table.frame)
    twice = TelemetryTable.concat([table, table])
    pd.testing.assert_frame_equal(twice.frame, table.frame)
    assert twice.report.dropped_duplicates == len(table)
    assert len(twice.report.files) == 2
    assert len(TelemetryTable.concat([])) == 0


def test_report_lines_and_dict(tmp_path: Path) -> None:
    rows = ["1,a,1,1,1,1,1,1", "1,a,1,1,1,1,1,1", "0,a,1,1,1,1,1,1"]
    table = read_telemetry([write_text(tmp_path / "r.csv", minimal_csv(rows))])
    lines = table.report.to_lines()
    assert lines[0] == "read 3 rows from 1 file(s); kept 2"
    assert "  exact duplicates dropped: 1" in lines
    assert "  rows out of time order per vehicle (sorted): 1" in lines
    d = table.report.to_dict()
    assert d["rows_kept"] == 2 and d["files"][0]["rows"] == 3


def test_progress_prints_to_stderr(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = write_text(tmp_path / "p.csv", minimal_csv(["1,a,1,1,1,1,1,1"]))
    read_telemetry([path], progress=True)
    err = capsys.readouterr().err
    assert "reading telemetry 1/1" in err and "1 rows" in err


# --------------------------------------------------------------------------- property


BASE = make_frame(12, seed=7, vehicles=3)


@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    order=st.permutations(range(len(BASE))),
    extra=st.lists(st.integers(0, len(BASE) - 1), max_size=10),
    parquet=st.booleans(),
)
def test_shuffled_and_duplicated_rows_read_back_sorted_and_deduplicated(
    tmp_path: Path, order: list[int], extra: list[int], parquet: bool
) -> None:
    """Invariant: any shuffle plus exact duplicates of a time-sorted frame reads back as it."""
    rows = BASE.iloc[list(order) + extra].reset_index(drop=True)
    path = tmp_path / ("h.parquet" if parquet else "h.csv")
    table = read_telemetry([write_telemetry(rows, path)])
    pd.testing.assert_frame_equal(table.frame, BASE)
    assert table.report.dropped_duplicates == len(extra)
    assert table.report.conflicting_duplicates == 0
    assert table.report.rows_kept == len(BASE)


# ------------------------------------------------------------ regressions of the bad-input sweep


def _disguised(tmp_path: Path) -> dict[str, tuple[bytes, str]]:
    """Files named ``.csv`` that are something else: content -> the message's words."""
    text = minimal_csv(["1,bus1,51.4,5.4,0,1,600,1"]).encode()
    frame = make_frame(3)
    frame.to_parquet(tmp_path / "real.parquet")
    return {
        "gzip": (gzip.compress(text), r"is gzip-compressed, not CSV text; name it \.csv\.gz"),
        "parquet": ((tmp_path / "real.parquet").read_bytes(), r"is a Parquet file.*\.parquet"),
        "zip": (b"PK\x03\x04" + bytes(40), "is a zip archive, not CSV text; unpack it"),
    }


@pytest.mark.parametrize("kind", ["gzip", "parquet", "zip"])
@pytest.mark.parametrize("reader", ["table", "stream"])
def test_a_csv_named_file_of_another_format_says_what_it_is(
    tmp_path: Path, kind: str, reader: str
) -> None:
    """Regression: a gzipped CSV named ``.csv`` crashed the header parse with a traceback
    (csv.Error: new-line character seen in unquoted field), in replay, build and evaluate."""
    from busenergy.telemetry.stream import open_telemetry

    content, match = _disguised(tmp_path)[kind]
    path = tmp_path / "day.csv"
    path.write_bytes(content)
    with pytest.raises(TelemetryError, match=match):
        if reader == "table":
            read_telemetry([path])
        else:
            open_telemetry([path]).close()


def test_a_first_line_the_csv_module_rejects_is_a_telemetry_error(tmp_path: Path) -> None:
    """Regression: a header with a bare carriage return inside a quoted name raised
    csv.Error (a traceback) instead of saying the first line is not a header."""
    path = tmp_path / "cr.csv"
    path.write_bytes(b'time,vehicle_id\r"x,y\n1,bus1\n')
    with pytest.raises(TelemetryError, match="first line is not a CSV header"):
        read_telemetry([path])


@pytest.mark.parametrize(
    ("arrow_type", "scale"),
    [("timestamp[ns]", 1e9), ("timestamp[ms, tz=Europe/Amsterdam]", 1e3), ("duration[us]", 1e6)],
)
def test_a_parquet_time_column_of_timestamps_is_read_as_seconds(
    tmp_path: Path, arrow_type: str, scale: float
) -> None:
    """Regression: a Parquet ``time`` stored as timestamps (what pandas writes for a
    datetime64 column) was read as text, NaN in every row: every row dropped, exit 0.

    Expected: the same seconds as the float file, to the tick (UNIX epoch; a timestamp
    with a time zone is its UTC instant)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    frame = make_frame(20)
    ticks = np.round(frame["time"].to_numpy() * scale).astype(np.int64)
    unit = arrow_type.split("[")[1].split(",")[0].rstrip("]")
    if arrow_type.startswith("timestamp"):
        tz = arrow_type.split("tz=")[1].rstrip("]") if "tz=" in arrow_type else None
        typ = pa.timestamp(unit, tz=tz)
    else:
        typ = pa.duration(unit)
    table = pa.Table.from_pandas(frame, preserve_index=False)
    table = table.set_column(0, "time", pa.array(ticks, pa.int64()).cast(typ))
    pq.write_table(table, tmp_path / "ts.parquet")
    got = read_telemetry([tmp_path / "ts.parquet"])
    assert got.report.dropped_bad_time == 0 and not got.report.unparseable
    np.testing.assert_allclose(got.frame["time"], ticks / scale, rtol=0, atol=0.5 / scale)
    assert got.frame["time"].iloc[0] == pytest.approx(1_700_000_000.0, abs=1e-3)


def _iso(seconds: float, offset_h: int | None) -> str:
    """``seconds`` as ISO 8601 text: without an offset (UTC), with Z (0) or +hh:00."""
    import datetime as dt

    zone = dt.timezone(dt.timedelta(hours=offset_h or 0))
    text = dt.datetime.fromtimestamp(seconds, zone).isoformat(timespec="milliseconds")
    if offset_h is None:
        return text[: -len("+00:00")]
    return text.replace("+00:00", "Z") if offset_h == 0 else text


@pytest.mark.parametrize("reader", ["table", "stream"])
@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_iso_8601_text_in_time_is_read_as_epoch_seconds(
    tmp_path: Path, reader: str, fmt: str
) -> None:
    """Regression (bad-input sweep): a telematics export's ``time`` as ISO 8601 text
    (``2023-11-14T22:13:20.000``) was "not a number" in every row: every row dropped, exit 0.

    Expected: the same seconds as the numeric file, to the millisecond, whether the text has
    no offset (taken as UTC), Z or +02:00, mixed in one column; a cell that is neither a
    number nor a time is still counted and named."""
    from busenergy.telemetry.stream import open_telemetry

    frame = make_frame(30)
    offsets = [None, 0, 2] * 10
    text = [_iso(t, o) for t, o in zip(frame["time"], offsets, strict=True)]
    text[7] = "not a time"
    odd = frame.assign(time=text)
    path = tmp_path / f"iso.{fmt}"
    if fmt == "csv":
        odd.to_csv(path, index=False)
    else:
        odd.to_parquet(path, index=False)
    if reader == "table":
        got = read_telemetry([path])
        times, report = got.frame["time"].to_numpy(), got.report
    else:
        with open_telemetry([path]) as stream:
            chunks = [c for c in stream.chunks()]
            report = stream.report
        times = np.concatenate([c.frame["time"].to_numpy() for c in chunks])
    wanted = np.delete(np.round(frame["time"].to_numpy(), 3), 7)
    np.testing.assert_allclose(np.sort(times), np.sort(wanted), rtol=0, atol=5e-4)
    assert report.unparseable == {"time": 1}, report.unparseable
    assert any("'not a time'" in n for n in report.notes), report.notes


@pytest.mark.parametrize("reader", ["table", "stream"])
def test_time_in_milliseconds_is_noted(tmp_path: Path, reader: str) -> None:
    """Regression: a file with UNIX milliseconds in ``time`` was read without a word; the
    engine saw samples 100 s apart and abandoned every trip (left_route;too_long)."""
    from busenergy.telemetry.stream import open_telemetry

    frame = make_frame(20)
    frame.to_csv(tmp_path / "s.csv", index=False)
    frame.assign(time=frame["time"] * 1000.0).to_csv(tmp_path / "ms.csv", index=False)
    wanted = f"{tmp_path / 'ms.csv'}: time goes up to 1.7e+12, which is not seconds"
    for name, noted in (("s.csv", False), ("ms.csv", True)):
        path = tmp_path / name
        if reader == "table":
            notes = read_telemetry([path]).report.notes
        else:
            with open_telemetry([path]) as stream:
                rows = sum(len(c) for c in stream.chunks())
                notes = stream.report.notes
            assert rows == 20
        assert any(n.startswith(wanted) for n in notes) == noted, notes


@pytest.mark.parametrize("reader", ["table", "stream"])
def test_a_float32_time_column_is_noted(tmp_path: Path, reader: str) -> None:
    """Regression: a Parquet ``time`` stored as float32 (epoch seconds 128 s apart) lost
    all but one sample per 128 s as "conflicting duplicates" without saying why."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from busenergy.telemetry.stream import open_telemetry

    frame = make_frame(40, vehicles=1)
    table = pa.Table.from_pandas(frame, preserve_index=False)
    for name, typ in (("f64.parquet", pa.float64()), ("f32.parquet", pa.float32())):
        t = table.set_column(0, "time", table.column("time").cast(typ))
        pq.write_table(t, tmp_path / name)
    for name, noted in (("f64.parquet", False), ("f32.parquet", True)):
        path = tmp_path / name
        if reader == "table":
            report = read_telemetry([path]).report
        else:
            with open_telemetry([path]) as stream:
                for _ in stream.chunks():
                    pass
                report = stream.report
        wanted = f"{path}: time is stored as float (about 7 digits): near 1.7e+09 s its values"
        assert any(n.startswith(wanted) for n in report.notes) == noted, report.notes
        assert report.conflicting_duplicates == (39 if noted else 0)
        assert ("values are 128 s apart" in " ".join(report.notes)) == noted


@pytest.mark.parametrize(
    "values",
    [
        ["bus-1"] * 5,  # one value: the comparison, no hash
        ["a", "b", "a", "c", "b"],
        ["a", "b", "b", "a"],  # first and last equal, another value between
        ["x"],
        ["", "", "r"],
    ],
)
def test_arrow_codes_number_values_as_pandas_factorize(values):
    import pyarrow as pa

    from busenergy.telemetry.readers import arrow_codes

    codes, uniques = arrow_codes(pa.array(values, pa.string()))
    want_codes, want_uniques = pd.factorize(pd.Series(values))
    assert codes.tolist() == want_codes.tolist()
    assert uniques == list(want_uniques)
