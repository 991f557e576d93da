"""The predictions CSV writer: contract header, rounding, nothing left on failure."""

from __future__ import annotations

import pandas as pd
import pytest

from busenergy.output import PredictionCsvWriter
from busenergy.records import PREDICTION_COLUMNS


def row(t: float, trip: str = "T-A-bus1-000001") -> tuple[object, ...]:
    # a value per PREDICTION_COLUMNS, in order; floats with more digits than are written
    return (
        t,
        "bus1",
        "T-A",
        trip,
        12.3456789,
        0.123456789,
        10.0,
        10.1234567,
        1.0,
        1.01,
        95.0,
        19123.4567891,
        1.000000049,
        1.0,
        1.2345678,
        10.1234567,
        10.2,
        0.6,
        0.4,
        511,
        0.0,
        9.1234567,
        11.1234567,
    )


def test_writes_contract_header_and_rounded_values(tmp_path):
    path = tmp_path / "pred.csv"
    with PredictionCsvWriter(path) as w:
        w.write([row(1.0001234), row(1.1)])
        w.write([])
        w.write([row(1.2, trip="T-A-bus1-000002")])
    assert w.rows == 3
    df = pd.read_csv(path)
    assert list(df.columns) == list(PREDICTION_COLUMNS)
    assert df["time"].tolist() == [1.0, 1.1, 1.2]  # to the millisecond
    assert df["mass_kg"].iloc[0] == pytest.approx(19123.456789, abs=1e-9)  # 6 decimals
    assert df["aux_gain"].iloc[0] == 1.0
    assert df["checks"].dtype.kind == "i"
    assert not (tmp_path / "pred.csv.tmp").exists()


def test_failure_leaves_no_file(tmp_path):
    path = tmp_path / "pred.csv"
    with pytest.raises(RuntimeError, match="boom"), PredictionCsvWriter(path) as w:
        w.write([row(1.0)])
        raise RuntimeError("boom")
    assert not path.exists() and not (tmp_path / "pred.csv.tmp").exists()


@pytest.mark.parametrize("name", ["pred.csv", "pred.parquet"])
def test_background_writer_writes_the_same_file(tmp_path, name):
    from busenergy.output import prediction_writer

    paths = []
    for background in (False, True):
        path = tmp_path / ("bg-" if background else "fg-") / name
        path.parent.mkdir()
        with prediction_writer(path, background=background) as w:
            for k in range(7):  # more batches than the writer holds: write waits
                w.write([row(k + 0.1 * j, trip=f"T-A-bus1-{k:06d}") for j in range(50)])
        assert w.rows == 350
        assert not path.with_name(name + ".tmp").exists()
        paths.append(path)
    assert paths[0].read_bytes() == paths[1].read_bytes()


def test_background_write_error_is_raised_and_leaves_no_file(tmp_path, monkeypatch):
    path = tmp_path / "pred.csv"

    def fail(self, batch):
        raise OSError("disk full")

    monkeypatch.setattr(PredictionCsvWriter, "_prepare", fail)
    with pytest.raises(OSError, match="disk full"):
        with PredictionCsvWriter(path, background=True) as w:
            for _ in range(5):  # the error surfaces in a later write or on exit
                w.write([row(1.0)])
    assert not path.exists() and not (tmp_path / "pred.csv.tmp").exists()


def test_trips_csv_has_the_bytes_pandas_wrote(tmp_path):
    # the trips CSV is written without pandas; its bytes are those of DataFrame.to_csv
    import math

    import pandas as pd

    from busenergy.output import TripsCsvWriter
    from busenergy.records import TripSummary

    odd = [1e16, 1e-7, 0.1, -0.0, math.inf, math.nan, 5e-324, 1.2345678901234568e17, 19000]
    trips = [
        TripSummary(
            vehicle_id=f"bus,{k}" if k % 3 == 0 else f"bus{k}",
            route_id='R "1"' if k == 4 else "R1",
            trip=f"R1-bus-{k:06d}",
            start_time=1.7e9 + k,
            end_time=1.7e9 + k + 0.1 * k,
            distance_m=odd[k % len(odd)],
            measured_kwh=odd[(k + 1) % len(odd)],
            normative_kwh=odd[(k + 2) % len(odd)],
            final_projected_kwh=math.nan,
            profile="base",
            status="complete",
            flags="" if k % 2 else "a;b",
            n_samples=k,
            mass_kg=odd[(k + 3) % len(odd)],
        )
        for k in range(12)
    ]
    path = tmp_path / "trips.csv"
    with TripsCsvWriter(path) as w:
        w.write(trips[:5])
        w.write([])
        w.write(trips[5:])
    frame = pd.DataFrame([t.to_dict() for t in trips])[TripsCsvWriter.columns()]
    assert path.read_bytes() == frame.to_csv(index=False).encode()
    empty = tmp_path / "none.csv"
    with TripsCsvWriter(empty):
        pass
    want = pd.DataFrame(columns=TripsCsvWriter.columns()).to_csv(index=False)
    assert empty.read_bytes() == want.encode()
