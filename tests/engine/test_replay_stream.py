"""Streamed replay (files fed chunk by chunk) == whole-table replay: same trips, same
predictions, same counters; the profile build and the output writers stream too."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from busenergy.engine import EngineSettings, build_profile, replay
from busenergy.engine.fleet import Fleet
from busenergy.engine.replay import trips_frame
from busenergy.output import (
    PredictionCsvWriter,
    PredictionParquetWriter,
    TripsCsvWriter,
    predictions_batch,
)
from busenergy.records import PREDICTION_COLUMNS, Prediction, TripSummary
from busenergy.store.memory import MemoryStore
from busenergy.telemetry import read_telemetry
from busenergy.telemetry.stream import open_telemetry
from tests.synth import make_day, route_set

T0 = 1_700_000_000.0


def _files(tmp_path: Path) -> list[Path]:
    """Three buses in three files: Parquet row groups of 200 rows (a trip is ~1,100), a
    CSV with rows out of order, and a gzipped CSV overlapping the first file."""
    a = make_day("bus1", n_trips=4, dt=0.5, t0=T0, seed=1)
    b = make_day("bus2", n_trips=4, dt=0.5, t0=T0 + 250.0, seed=2)
    c = make_day("bus3", n_trips=4, dt=0.5, t0=T0 + 40.0, seed=3)
    pq.write_table(
        pa.Table.from_pandas(pd.concat([a, c]), preserve_index=False),
        tmp_path / "ac.parquet",
        row_group_size=200,
    )
    idx = np.arange(len(b))
    idx[10::97], idx[12::97] = idx[12::97].copy(), idx[10::97].copy()
    b.iloc[idx].to_csv(tmp_path / "b.csv", index=False)
    a.iloc[2000:2600].to_csv(tmp_path / "a-again.csv.gz", index=False)
    return [tmp_path / "ac.parquet", tmp_path / "b.csv", tmp_path / "a-again.csv.gz"]


def test_streamed_replay_equals_whole_table_replay(tmp_path: Path) -> None:
    files = _files(tmp_path)
    routes = route_set()
    whole = read_telemetry(files)
    assert whole.report.reordered > 0 and whole.report.dropped_duplicates == 600

    results = []
    for data in ("table", "stream"):
        store = MemoryStore()
        if data == "table":
            for r in ("T-A", "T-B"):
                build_profile(whole, routes, r, store)
            results.append(replay(whole, routes, store, EngineSettings()))
            continue
        with open_telemetry(files, unit_rows=150, chunk_rows=300) as stream:
            for r in ("T-A", "T-B"):
                build_profile(stream, routes, r, store)
            seen: list[int] = []
            ended: list[TripSummary] = []
            results.append(
                replay(
                    stream,
                    routes,
                    store,
                    EngineSettings(),
                    progress=lambda d, t, seen=seen: seen.append(d),
                    on_trips=ended.extend,
                )
            )
            assert seen == sorted(seen) and seen[-1] == stream.rows
            assert len(ended) == len(results[-1].trips)
    table_run, stream_run = results
    assert len(table_run.trips) == 12 and (table_run.trips["status"] == "complete").all()
    pd.testing.assert_frame_equal(stream_run.trips, table_run.trips)
    pd.testing.assert_frame_equal(stream_run.predictions, table_run.predictions)
    assert stream_run.counters == table_run.counters
    assert stream_run.counters["profile_updates"] > 0


def test_fleet_feed_many_chunks_then_finish(tmp_path: Path) -> None:
    day = make_day("bus1", n_trips=2, dt=0.5, t0=T0)
    day.to_parquet(tmp_path / "d.parquet", index=False)
    routes = route_set()
    store = MemoryStore()
    table = read_telemetry([tmp_path / "d.parquet"])
    build_profile(table, routes, "T-A", store)
    fleet = Fleet(routes, store, EngineSettings(learning=False))
    # the last trip still runs when the data end: feed does not end it, finish does
    cut = table.select(table.frame["time"].to_numpy() < day["time"].iloc[-300])
    with open_telemetry([tmp_path / "d.parquet"], unit_rows=100, chunk_rows=100) as stream:
        n = 0
        for chunk in stream.chunks():
            if chunk.frame["time"].iloc[0] >= day["time"].iloc[-300]:
                break
            fleet.feed(chunk.select(chunk.frame["time"].to_numpy() < day["time"].iloc[-300]))
            n += 1
    assert n > 5
    assert [t.status for t in fleet.drain_trips()] == ["complete"]
    fleet.finish()
    assert [t.status for t in fleet.drain_trips()] == ["abandoned"]
    assert len(cut) < len(table)


def _predictions(n: int) -> list[Prediction]:
    rng = np.random.default_rng(5)
    rows = []
    for i in range(n):
        values = rng.random(len(PREDICTION_COLUMNS)).tolist()
        rows.append(
            Prediction(
                *[
                    f"v{i % 3}"
                    if c in ("vehicle_id", "route_id", "trip")
                    else (i if c == "checks" else v / 3.0)
                    for c, v in zip(PREDICTION_COLUMNS, values, strict=True)
                ]
            )  # fmt: skip
        )
    return rows


def test_writers_take_tuples_or_record_batches(tmp_path: Path) -> None:
    rows = _predictions(50)
    batch = predictions_batch(rows)
    assert batch.schema.names == list(PREDICTION_COLUMNS) and batch.num_rows == 50
    with PredictionCsvWriter(tmp_path / "a.csv") as w:
        w.write(rows[:20])
        w.write(rows[20:])
    with PredictionCsvWriter(tmp_path / "b.csv") as w:
        w.write(batch.slice(0, 7))
        w.write(batch.slice(7))
    assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()
    assert w.rows == 50
    with PredictionParquetWriter(tmp_path / "p.parquet") as pw:
        pw.write(batch)
        pw.write(rows[:3])
    back = pq.read_table(tmp_path / "p.parquet").to_pandas()
    assert len(back) == 53 and pq.ParquetFile(tmp_path / "p.parquet").num_row_groups == 2
    expected = pd.DataFrame(rows, columns=list(PREDICTION_COLUMNS))
    pd.testing.assert_frame_equal(back.iloc[:50].reset_index(drop=True), expected)


def test_trips_csv_written_as_trips_end_is_the_whole_frames_csv(tmp_path: Path) -> None:
    trips = [
        TripSummary("bus1", "T-A", f"t{i}", T0 + i, T0 + i + 0.5, 1000.0 + i, 1.5, 1.4, 1.6,
                    "base", "complete", flags="already_stored" if i % 2 else "", n_samples=i)
        for i in range(7)
    ]  # fmt: skip
    with TripsCsvWriter(tmp_path / "t.csv", keep_last=3, skipped_flag="already_stored") as w:
        w.write(trips[:2])
        w.write([])
        w.write(trips[2:])
    trips_frame(trips).to_csv(tmp_path / "whole.csv", index=False)
    assert (tmp_path / "t.csv").read_text() == (tmp_path / "whole.csv").read_text()
    assert w.count == 7 and [t.trip for t in w.last] == ["t4", "t5", "t6"]
    assert (w.skipped, w.skipped_first_s, w.skipped_last_s) == (3, T0 + 1, T0 + 5)
    with TripsCsvWriter(tmp_path / "none.csv"):
        pass
    assert (tmp_path / "none.csv").read_text() == trips_frame([]).to_csv(index=False)
