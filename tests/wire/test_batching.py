"""One-second batches: the rule, the streaming and the table paths agree, nothing is lost."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from wire_helpers import batch_diffs, sample_diffs

from busenergy.records import SAMPLE_FIELDS, Sample
from busenergy.telemetry import TelemetryTable, table_from_frame
from busenergy.wire import (
    MAX_SAMPLES,
    SecondBatcher,
    WireError,
    batches_from_samples,
    batches_from_table,
    new_boot_id,
    wire_columns,
)
from busenergy.wire.batching import batch_starts


def table_samples(table: TelemetryTable, vehicle_id: str) -> list[Sample]:
    frame = table.frame[table.frame["vehicle_id"] == vehicle_id]
    return [Sample._make(row) for row in frame[list(SAMPLE_FIELDS)].itertuples(index=False)]


def test_table_path_equals_the_streaming_path(sim_table: TelemetryTable) -> None:
    per_vehicle = batches_from_table(sim_table, "boot-7", start_seq=4)
    assert list(per_vehicle) == sim_table.vehicles() == ["bus-000", "bus-001"]
    for vid, batches in per_vehicle.items():
        fast = list(batches)
        slow = list(
            batches_from_samples(
                table_samples(sim_table, vid), "boot-7", sim_table.present, start_seq=4
            )
        )
        assert len(fast) == len(slow) > 100
        for a, b in zip(fast, slow, strict=True):
            assert not batch_diffs(a, b), batch_diffs(a, b)


def test_batches_keep_every_sample_in_order_and_follow_the_rule(
    faulty_table: TelemetryTable,
) -> None:
    (vid,) = faulty_table.vehicles()
    samples = table_samples(faulty_table, vid)
    batches = list(batches_from_table(faulty_table, "b")[vid])
    assert [b.seq for b in batches] == list(range(len(batches)))
    assert not sample_diffs([s for b in batches for s in b.samples], samples)
    t0 = samples[0].time
    for b in batches:
        assert 1 <= len(b.samples) <= MAX_SAMPLES
        assert len({math.floor(s.time - t0) for s in b.samples}) == 1  # one second
        assert len({s.route_id for s in b.samples}) == 1  # one route
        assert b.columns == wire_columns(faulty_table.present)
        assert not b.has_drivetrain
    # consecutive batches differ in second or route: no needless cut
    for a, b in zip(batches, batches[1:], strict=False):
        same_second = math.floor(a.samples[0].time - t0) == math.floor(b.samples[0].time - t0)
        assert not same_second or a.samples[0].route_id != b.samples[0].route_id
    # 10 Hz: about 10 samples a batch, the 20 Hz stretches about 20
    sizes = np.array([len(b.samples) for b in batches])
    assert np.median(sizes) == 10 and sizes.max() >= 19


def test_route_change_and_clock_step_start_a_new_batch() -> None:
    samples = [
        Sample(0.0, "v", "A"),
        Sample(0.1, "v", "A"),
        Sample(0.2, "v", "B"),  # route change
        Sample(0.15, "v", "B"),  # clock step back
        Sample(0.9, "v", "B"),
        Sample(1.0, "v", "B"),  # next second
    ]
    got = [[s.time for s in b.samples] for b in batches_from_samples(samples, "x")]
    assert got == [[0.0, 0.1], [0.2], [0.15, 0.9], [1.0]]
    times = np.array([s.time for s in samples])
    routes = np.array([s.route_id for s in samples], dtype=object)
    assert batch_starts(times, routes).tolist() == [0, 2, 3, 5]


def test_seconds_count_from_the_first_sample_not_the_clock() -> None:
    samples = [Sample(t, "v") for t in (0.5, 0.9, 1.4, 1.5, 2.6)]
    got = [[s.time for s in b.samples] for b in batches_from_samples(samples, "x")]
    assert got == [[0.5, 0.9, 1.4], [1.5], [2.6]]


def test_more_than_max_samples_in_a_second_are_split() -> None:
    samples = [Sample(i / 1000, "v") for i in range(12)]
    sizes = [len(b.samples) for b in batches_from_samples(samples, "x", max_samples=5)]
    assert sizes == [5, 5, 2]
    times = np.array([s.time for s in samples])
    starts = batch_starts(times, np.array([""] * 12, dtype=object), max_samples=5)
    assert starts.tolist() == [0, 5, 10]


def test_batcher_flushes_the_open_batch_and_counts_seq() -> None:
    batcher = SecondBatcher("boot", start_seq=10)
    assert batcher.flush() is None
    assert batcher.push(Sample(0.0, "v")) is None
    assert batcher.push(Sample(0.5, "v")) is None
    done = batcher.push(Sample(1.2, "v"))
    assert done is not None and done.seq == 10 and len(done.samples) == 2
    last = batcher.flush()
    assert last is not None and last.seq == 11 and batcher.next_seq == 12


@pytest.mark.parametrize(
    ("samples", "match"),
    [
        ([Sample(math.nan, "v")], "has time nan; drop samples without a finite time"),
        ([Sample(0.0, "v"), Sample(0.1, "w")], "given to the batcher of 'v'"),
        ([Sample(0.0, "")], "empty vehicle_id"),
    ],
)
def test_batcher_rejects_what_it_cannot_batch(samples: list[Sample], match: str) -> None:
    with pytest.raises(WireError, match=match):
        list(batches_from_samples(samples, "x"))


def test_batcher_rejects_bad_options() -> None:
    with pytest.raises(WireError, match="max_samples must be in 1..200"):
        SecondBatcher("x", max_samples=201)
    with pytest.raises(WireError, match="start_seq must be >= 0"):
        SecondBatcher("x", start_seq=-1)


def test_table_with_bad_time_is_rejected(sim_table: TelemetryTable) -> None:
    frame = sim_table.frame.iloc[:50].copy()
    frame.loc[7, "time"] = math.inf
    table = TelemetryTable(frame, sim_table.present, sim_table.report)
    with pytest.raises(WireError, match="row 7 of the table has time inf"):
        batches_from_table(table, "x")


def test_table_chunks_do_not_change_the_batches(
    sim_table: TelemetryTable, monkeypatch: pytest.MonkeyPatch
) -> None:
    import busenergy.wire.batching as batching

    small = table_from_frame(sim_table.frame.iloc[:3000].reset_index(drop=True))
    whole = [b for it in batches_from_table(small, "x").values() for b in it]
    monkeypatch.setattr(batching, "TABLE_CHUNK_ROWS", 7)  # a chunk ends inside most batches
    chunked = [b for it in batches_from_table(small, "x").values() for b in it]
    assert len(whole) == len(chunked)
    for a, b in zip(whole, chunked, strict=True):
        assert not batch_diffs(a, b)


def test_new_boot_id_is_short_and_fresh() -> None:
    ids = {new_boot_id() for _ in range(50)}
    assert len(ids) == 50 and all(len(i) == 8 for i in ids)


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.integers(0, 1500), min_size=1, max_size=80),
    st.lists(st.sampled_from(["", "A", "B"]), min_size=80, max_size=80),
    st.integers(1, 12),
)
def test_batching_property(steps_ms: list[int], routes: list[str], max_samples: int) -> None:
    """Any time-ordered feed: nothing lost, one second and one route per batch, both paths
    agree."""
    times = np.cumsum(steps_ms) / 1000 + 1.7e9
    samples = [Sample(float(t), "v", routes[i]) for i, t in enumerate(times)]
    batches = list(batches_from_samples(samples, "b", max_samples=max_samples))
    assert [s for b in batches for s in b.samples] == samples  # no NaN: tuple == works
    for b in batches:
        assert len(b.samples) <= max_samples
        assert len({math.floor(s.time - times[0]) for s in b.samples}) == 1
        assert len({s.route_id for s in b.samples}) == 1
    starts = batch_starts(times, np.array(routes[: len(times)], dtype=object), max_samples)
    assert starts.tolist() == list(np.cumsum([0] + [len(b.samples) for b in batches[:-1]]))
