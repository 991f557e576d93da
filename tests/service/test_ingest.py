"""The per-vehicle Sequencer (busenergy.service.ingest): order, duplicates, late, reboots.

Reference behaviour: the module docstring of busenergy.service.ingest (issue 6, section 3:
"duplicates (same boot_id, seq) are ignored; batches that arrive out of order within a
reorder window are put in order; later ones are counted and set aside").
"""

from __future__ import annotations

import pytest

from busenergy.records import Sample, TelemetryBatch
from busenergy.service.ingest import OrderSettings, Outcome, Sequencer


def batch(seq: int, boot: str = "b1") -> TelemetryBatch:
    return TelemetryBatch("bus1", boot, seq, (Sample(float(seq), "bus1"),))


def seqs(batches: list[TelemetryBatch]) -> list[int]:
    return [b.seq for b in batches]


def offer(sq: Sequencer, seq: int, now: float = 0.0, boot: str = "b1") -> tuple[str, list[int]]:
    outcome, ready = sq.offer(batch(seq, boot), now)
    return outcome.value, seqs(ready)


def test_in_order_batches_are_processed_at_once():
    sq = Sequencer(OrderSettings())
    assert [offer(sq, s) for s in range(3)] == [("accepted", [s]) for s in range(3)]


def test_a_boot_joined_late_waits_for_its_predecessors_then_starts_without_skips():
    # the first batch to arrive of a boot has seq 40 (reordered, or the service joined a
    # running sender): it waits like any held batch, and the seqs before it that never
    # come are not counted as skipped
    sq = Sequencer(OrderSettings(window=30, wait_s=2.0))
    assert offer(sq, 40, now=0.0) == ("buffered", [])
    assert offer(sq, 41, now=0.5) == ("buffered", [])
    assert seqs(sq.expire(2.0)) == [40, 41]
    assert sq.skipped_total == 0
    assert offer(sq, 42, now=2.1) == ("accepted", [42])


def test_a_boot_whose_first_batches_arrive_reordered_is_put_in_order():
    sq = Sequencer(OrderSettings(window=30))
    assert offer(sq, 1) == ("buffered", [])
    assert offer(sq, 0) == ("accepted", [0, 1])
    assert sq.skipped_total == 0


def test_duplicates_are_ignored_processed_or_held():
    sq = Sequencer(OrderSettings())
    offer(sq, 0)
    assert offer(sq, 0) == ("duplicate", [])
    assert offer(sq, 2) == ("buffered", [])
    assert offer(sq, 2) == ("duplicate", [])  # held already
    assert offer(sq, 1) == ("accepted", [1, 2])
    assert offer(sq, 1) == ("duplicate", [])


def test_reorder_within_the_window_restores_order():
    sq = Sequencer(OrderSettings(window=5))
    offer(sq, 0)
    assert offer(sq, 3) == ("buffered", [])
    assert offer(sq, 2) == ("buffered", [])
    assert sq.held == 2
    assert offer(sq, 1) == ("accepted", [1, 2, 3])
    assert sq.held == 0 and sq.skipped_total == 0


def test_window_overflow_gives_up_the_hole_and_a_late_batch_is_set_aside():
    sq = Sequencer(OrderSettings(window=2))
    offer(sq, 0)
    assert offer(sq, 2) == ("buffered", [])
    assert offer(sq, 3) == ("buffered", [])
    # a third held batch exceeds the window: seq 1 is given up, 2..4 released in order
    assert offer(sq, 4) == ("buffered", [2, 3, 4])
    assert sq.skipped_total == 1
    # seq 1 arrives after its place was given up: late, not a duplicate, not processed
    assert offer(sq, 1) == ("late", [])
    assert offer(sq, 5) == ("accepted", [5])


def test_wait_expiry_releases_the_buffer():
    sq = Sequencer(OrderSettings(window=30, wait_s=2.0))
    offer(sq, 0, now=0.0)
    offer(sq, 2, now=10.0)
    assert seqs(sq.expire(11.9)) == []  # waited 1.9 s < 2 s
    assert seqs(sq.expire(12.0)) == [2]
    assert sq.skipped_total == 1
    assert offer(sq, 1, now=12.5) == ("late", [])


def test_new_boot_releases_the_old_boots_buffer_and_restarts_the_sequence():
    sq = Sequencer(OrderSettings())
    offer(sq, 0)
    offer(sq, 1)
    offer(sq, 3)  # held: seq 2 missing
    outcome, ready = sq.offer(batch(0, boot="b2"), 1.0)
    # the old boot's held batch first (its hole given up), then the new boot's first batch
    assert outcome is Outcome.ACCEPTED
    assert [(b.boot_id, b.seq) for b in ready] == [("b1", 3), ("b2", 0)]
    assert offer(sq, 1, boot="b2") == ("accepted", [1])


def test_batch_of_an_old_boot_is_late():
    sq = Sequencer(OrderSettings())
    offer(sq, 0, boot="b1")
    offer(sq, 0, boot="b2")
    assert offer(sq, 1, boot="b1") == ("late", [])
    assert offer(sq, 1, boot="b2") == ("accepted", [1])


def test_old_boots_are_forgotten_after_remembered_boots():
    sq = Sequencer(OrderSettings(remembered_boots=1))
    for boot in ("b1", "b2", "b3"):
        offer(sq, 0, boot=boot)
    # b2 is remembered (late); b1 fell out of memory and counts as a new boot
    assert offer(sq, 5, boot="b2") == ("late", [])
    assert offer(sq, 0, boot="b1") == ("accepted", [0])
    assert sq.boot_id == "b1"


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"window": 0}, "window"),
        ({"wait_s": -1.0}, "wait"),
        ({"remembered_boots": 0}, "remembered"),
    ],
)
def test_order_settings_are_validated(kwargs, match):
    with pytest.raises(ValueError, match=match):
        OrderSettings(**kwargs)
