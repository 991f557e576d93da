"""Per-vehicle ordering of telemetry batches: duplicates, reordering, late batches, reboots.

A bus sends one batch per second with a per-vehicle ``seq`` that counts within one
``boot_id`` (CONTRACT.md "Live service"). Networks and brokers duplicate and reorder; a
:class:`Sequencer` per vehicle turns what arrives into the batches to process, in order,
each once:

- ``seq == next``: processed at once, then every buffered successor;
- ``seq > next``: held in a reorder buffer until the hole fills, or until the buffer holds
  ``window`` batches or its oldest batch waited ``wait_s``: then the missing seqs are given
  up (counted as ``skipped``) and the buffer is released in order;
- ``seq < next`` (or already buffered): a duplicate, ignored; unless it is one of the seqs
  given up, then it is *late*: counted and set aside, never fed into a running trip (the
  engine's state has moved past it);
- a new ``boot_id``: the sender restarted; what is buffered of the old boot is released,
  and the new boot's sequence starts at 0. When its first batch to arrive has a later seq
  (reordered, or the service joined a running sender), it waits, as any batch does, for
  up to ``window`` predecessors; seqs given up while joining are not counted as skipped.
  A batch of a boot already left behind is late.

This module is pure bookkeeping: no clock (times are passed in), no I/O, no engine.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from enum import StrEnum

from busenergy.records import TelemetryBatch


class Outcome(StrEnum):
    """What happened to an arriving batch."""

    ACCEPTED = "accepted"  # processed now (perhaps with buffered successors)
    BUFFERED = "buffered"  # held until its predecessors arrive
    DUPLICATE = "duplicate"  # seen before: ignored
    LATE = "late"  # its place in the sequence was given up: set aside


@dataclass(frozen=True)
class OrderSettings:
    """Reorder window of the ingest.

    Attributes
    ----------
    window : int
        Batches held at most while waiting for a missing one [1].
    wait_s : float
        Longest time a batch is held waiting for a missing predecessor [s].
    remembered_boots : int
        Old boot ids remembered per vehicle, to tell late batches from a new boot [1].
    remembered_skips : int
        Given-up seqs remembered per vehicle, to tell late batches from duplicates [1].
    """

    window: int = 30
    wait_s: float = 2.0
    remembered_boots: int = 8
    remembered_skips: int = 1024

    def __post_init__(self) -> None:
        if self.window < 1:
            raise ValueError(f"reorder window must be >= 1 batch, got {self.window}")
        if not self.wait_s >= 0.0:
            raise ValueError(f"reorder wait must be >= 0 s, got {self.wait_s}")
        if self.remembered_boots < 1 or self.remembered_skips < 1:
            raise ValueError("remembered_boots and remembered_skips must be >= 1")


class Sequencer:
    """The ordering state of one vehicle.

    Parameters
    ----------
    settings : OrderSettings
        Reorder window.
    """

    __slots__ = (
        "settings",
        "boot_id",
        "next_seq",
        "_held",
        "_old_boots",
        "_skipped",
        "_joining",
        "skipped_total",
    )

    def __init__(self, settings: OrderSettings) -> None:
        self.settings = settings
        self.boot_id: str | None = None
        self.next_seq = 0
        self._held: dict[int, tuple[TelemetryBatch, float]] = {}
        self._old_boots: OrderedDict[str, None] = OrderedDict()
        self._skipped: OrderedDict[int, None] = OrderedDict()
        self._joining = False
        self.skipped_total = 0

    @property
    def held(self) -> int:
        """Batches waiting in the reorder buffer [1]."""
        return len(self._held)

    def offer(self, batch: TelemetryBatch, now_s: float) -> tuple[Outcome, list[TelemetryBatch]]:
        """Take an arriving batch; return its outcome and the batches to process, in order."""
        out: list[TelemetryBatch] = []
        if batch.boot_id != self.boot_id:
            if batch.boot_id in self._old_boots:
                return Outcome.LATE, out
            if self.boot_id is not None:
                out.extend(self._release_all())
                self._old_boots[self.boot_id] = None
                while len(self._old_boots) > self.settings.remembered_boots:
                    self._old_boots.popitem(last=False)
            self.boot_id = batch.boot_id
            self.next_seq = max(0, batch.seq - self.settings.window)
            self._joining = self.next_seq < batch.seq
            self._skipped.clear()
        seq = batch.seq
        if seq < self.next_seq:
            if seq in self._skipped:
                return Outcome.LATE, out
            return Outcome.DUPLICATE, out
        if seq in self._held:
            return Outcome.DUPLICATE, out
        if seq == self.next_seq:
            self._joining = False
            out.append(batch)
            self.next_seq = seq + 1
            out.extend(self._drain())
            return Outcome.ACCEPTED, out
        self._held[seq] = (batch, now_s)
        if len(self._held) > self.settings.window:
            out.extend(self._release_all())
        return Outcome.BUFFERED, out

    def expire(self, now_s: float) -> list[TelemetryBatch]:
        """Give up waiting when the oldest held batch waited longer than ``wait_s``."""
        if not self._held:
            return []
        oldest = min(t for _, t in self._held.values())
        if now_s - oldest < self.settings.wait_s:
            return []
        return self._release_all()

    def _drain(self) -> list[TelemetryBatch]:
        out = []
        held = self._held
        while self.next_seq in held:
            out.append(held.pop(self.next_seq)[0])
            self.next_seq += 1
        return out

    def _release_all(self) -> list[TelemetryBatch]:
        """Skip the holes before every held batch and release them all, in order."""
        out: list[TelemetryBatch] = []
        while self._held:
            first = min(self._held)
            self._skip(self.next_seq, first)
            self.next_seq = first
            out.extend(self._drain())
        return out

    def _skip(self, start: int, stop: int) -> None:
        """Give up seqs ``start`` .. ``stop - 1`` (remembering the newest of them)."""
        if stop <= start:
            return
        if self._joining:  # the seqs before the first one seen of this boot
            self._joining = False
        else:
            self.skipped_total += stop - start
        keep = self.settings.remembered_skips
        for seq in range(max(start, stop - keep), stop):
            self._skipped[seq] = None
        while len(self._skipped) > keep:
            self._skipped.popitem(last=False)
