"""Samples -> one-second telemetry batches, as a bus sends them.

The one batching rule, used by the publisher (from files) and the on-board agent (live):

- a vehicle's samples, in time order, are cut into batches at every whole second of sample
  time counted from the vehicle's first sample: sample ``i`` is in second
  ``floor(time[i] - time[0])`` [s];
- a batch also ends when the route changes (every sample of a batch is on one route, the
  batch's ``route_id`` on the wire), when time goes backwards (a clock step: the encoder
  needs time order within a batch), and after :data:`~busenergy.wire.telemetry.MAX_SAMPLES`
  samples;
- batches are numbered ``seq = start_seq, start_seq + 1, ...`` within one ``boot_id``.

:class:`SecondBatcher` applies the rule one sample at a time (the agent's loop);
:func:`batches_from_samples` runs it over an iterable; :func:`batches_from_table` computes the
same cuts with array operations over a whole :class:`~busenergy.telemetry.TelemetryTable`
(the publisher), and builds the samples lazily, batch by batch. Both give identical batches.
Batches carry :func:`~busenergy.wire.telemetry.wire_columns` of the feed's columns, so they
round-trip exactly through :func:`~busenergy.wire.encode_batch` and ``decode_batch``.
"""

from __future__ import annotations

import math
import secrets
from collections.abc import Iterable, Iterator
from typing import TYPE_CHECKING, Any

import numpy as np

from busenergy.records import SAMPLE_FIELDS, Sample, TelemetryBatch
from busenergy.wire.errors import WireError
from busenergy.wire.telemetry import MAX_SAMPLES, wire_columns

if TYPE_CHECKING:
    from busenergy.telemetry.readers import TelemetryTable

_TEXT = ("vehicle_id", "route_id")

#: Rows of a vehicle's table converted to Python objects at a time by
#: :func:`batches_from_table` (bounds its memory, whatever the table's size) [1].
TABLE_CHUNK_ROWS = 8192


def new_boot_id() -> str:
    """A fresh boot id: 8 random hex digits (32 bits).

    Short on purpose: it travels in every batch (each character costs 1 byte per second per
    bus at one batch per second), and it only has to differ between boots of one vehicle.
    """
    return secrets.token_hex(4)


class SecondBatcher:
    """Cuts one vehicle's time-ordered samples into one-second batches, one sample at a time.

    Parameters
    ----------
    boot_id : str
        The sender's boot id, put on every batch.
    columns : iterable of str
        The feed's columns (the default: every contract column).
    start_seq : int
        ``seq`` of the first batch.
    max_samples : int
        Most samples per batch, 1..MAX_SAMPLES [1].

    Notes
    -----
    :meth:`push` returns the batch that a sample closes; :meth:`flush` returns the open one
    (the agent calls it when a second has passed without a new sample, and at the end).
    The first sample fixes the vehicle and the second grid.
    """

    def __init__(
        self,
        boot_id: str,
        columns: Iterable[str] = SAMPLE_FIELDS,
        start_seq: int = 0,
        max_samples: int = MAX_SAMPLES,
    ) -> None:
        if not 1 <= max_samples <= MAX_SAMPLES:
            raise WireError(f"max_samples must be in 1..{MAX_SAMPLES}, got {max_samples}")
        if start_seq < 0:
            raise WireError(f"start_seq must be >= 0, got {start_seq}")
        self._boot_id = boot_id
        self._columns = wire_columns(columns)
        self._seq = start_seq
        self._max = max_samples
        self._origin_s = math.nan
        self._vehicle_id = ""
        self._second = 0.0
        self._open: list[Sample] = []

    @property
    def next_seq(self) -> int:
        """``seq`` the next batch will get."""
        return self._seq

    def push(self, sample: Sample) -> TelemetryBatch | None:
        """Add a sample; the batch it closes, if any.

        Parameters
        ----------
        sample : Sample
            The vehicle's next sample; its time must be finite.

        Returns
        -------
        TelemetryBatch or None
            The finished batch when ``sample`` starts a new one, else None.

        Raises
        ------
        WireError
            For a NaN or infinite time, or a sample of another vehicle.
        """
        t = sample.time
        if not math.isfinite(t):
            raise WireError(
                f"sample of {sample.vehicle_id!r} has time {t!r}; drop samples without a "
                "finite time before batching"
            )
        if not self._vehicle_id:
            if not sample.vehicle_id:
                raise WireError("sample has an empty vehicle_id; every sample names its bus")
            self._vehicle_id = sample.vehicle_id
            self._origin_s = t
        elif sample.vehicle_id != self._vehicle_id:
            raise WireError(
                f"sample of vehicle {sample.vehicle_id!r} given to the batcher of "
                f"{self._vehicle_id!r}; use one batcher per vehicle"
            )
        second = math.floor(t - self._origin_s)
        done = None
        if self._open:
            last = self._open[-1]
            if (
                second != self._second
                or sample.route_id != last.route_id
                or t < last.time
                or len(self._open) >= self._max
            ):
                done = self.flush()
        if not self._open:
            self._second = second
        self._open.append(sample)
        return done

    def flush(self) -> TelemetryBatch | None:
        """Close the open batch.

        Returns
        -------
        TelemetryBatch or None
            The open batch, or None when there is none.
        """
        if not self._open:
            return None
        batch = TelemetryBatch(
            self._vehicle_id, self._boot_id, self._seq, tuple(self._open), self._columns
        )
        self._seq += 1
        self._open = []
        return batch


def batches_from_samples(
    samples: Iterable[Sample],
    boot_id: str,
    columns: Iterable[str] = SAMPLE_FIELDS,
    start_seq: int = 0,
    max_samples: int = MAX_SAMPLES,
) -> Iterator[TelemetryBatch]:
    """One vehicle's time-ordered samples as one-second batches (the module's rule).

    Parameters
    ----------
    samples : iterable of Sample
        One vehicle's samples in time order, finite times.
    boot_id : str
        The sender's boot id.
    columns : iterable of str
        The feed's columns (default: every contract column).
    start_seq : int
        ``seq`` of the first batch.
    max_samples : int
        Most samples per batch [1].

    Yields
    ------
    TelemetryBatch
        The batches, ``seq`` counting up from ``start_seq``.

    Raises
    ------
    WireError
        For a NaN or infinite time, or samples of more than one vehicle.
    """
    batcher = SecondBatcher(boot_id, columns, start_seq, max_samples)
    for sample in samples:
        done = batcher.push(sample)
        if done is not None:
            yield done
    last = batcher.flush()
    if last is not None:
        yield last


def batch_starts(
    time_s: np.ndarray[Any, Any], route_id: np.ndarray[Any, Any], max_samples: int = MAX_SAMPLES
) -> np.ndarray[Any, np.dtype[np.intp]]:
    """Where batches start in one vehicle's samples (the module's rule, as array operations).

    Parameters
    ----------
    time_s : numpy.ndarray
        Sample times, shape (n_samples,), indexed by sample, finite [s].
    route_id : numpy.ndarray
        Route ids, shape (n_samples,), indexed by sample.
    max_samples : int
        Most samples per batch [1].

    Returns
    -------
    numpy.ndarray
        Indices of the first sample of each batch, increasing, shape (n_batches,).
    """
    n = len(time_s)
    if n == 0:
        return np.zeros(0, dtype=np.intp)
    second = np.floor(time_s - time_s[0])
    new = np.empty(n, dtype=bool)
    new[0] = True
    new[1:] = (
        (second[1:] != second[:-1]) | (route_id[1:] != route_id[:-1]) | (time_s[1:] < time_s[:-1])
    )
    run_starts = np.flatnonzero(new)
    run_of = np.cumsum(new) - 1
    position = np.arange(n) - run_starts[run_of]
    return np.flatnonzero(position % max_samples == 0)


def batches_from_table(
    table: TelemetryTable,
    boot_id: str,
    start_seq: int = 0,
    max_samples: int = MAX_SAMPLES,
) -> dict[str, Iterator[TelemetryBatch]]:
    """Every vehicle's samples of a table as one-second batches, per vehicle, built lazily.

    Parameters
    ----------
    table : TelemetryTable
        Telemetry of any number of vehicles, sorted by time; ``table.present`` gives the
        feed's columns.
    boot_id : str
        The sender's boot id (one per publisher run; ``seq`` counts per vehicle).
    start_seq : int
        ``seq`` of each vehicle's first batch.
    max_samples : int
        Most samples per batch [1].

    Returns
    -------
    dict of str to iterator of TelemetryBatch
        Per vehicle id (sorted), its batches in order. The cuts are computed here, in O(n)
        array operations; the samples of a batch are made when the iterator reaches it, a
        chunk of :data:`TABLE_CHUNK_ROWS` rows at a time. (To send in time order across
        vehicles, ``heapq.merge`` the iterators on each batch's first sample time.)

    Raises
    ------
    WireError
        When a time is NaN or infinite.
    """
    if not 1 <= max_samples <= MAX_SAMPLES:
        raise WireError(f"max_samples must be in 1..{MAX_SAMPLES}, got {max_samples}")
    frame = table.frame
    columns = wire_columns(table.present)
    time_s = frame["time"].to_numpy(dtype=np.float64)
    if len(time_s) and not np.isfinite(time_s).all():
        bad = int(np.flatnonzero(~np.isfinite(time_s))[0])
        raise WireError(
            f"row {bad} of the table has time {float(time_s[bad])!r}; drop rows without a finite "
            "time before batching"
        )
    arrays = [
        frame[c].to_numpy(dtype=np.float64 if c not in _TEXT else object) for c in SAMPLE_FIELDS
    ]
    route = arrays[2]
    groups: dict[str, np.ndarray[Any, Any]] = {
        str(k): np.asarray(v) for k, v in frame.groupby("vehicle_id", sort=True).indices.items()
    }
    out: dict[str, Iterator[TelemetryBatch]] = {}
    for vid, rows in groups.items():
        if not vid:
            raise WireError(
                f"{len(rows)} row(s) of the table have an empty vehicle_id; every sample "
                "names its bus"
            )
        rows = np.sort(rows, kind="stable")
        starts = batch_starts(time_s[rows], route[rows], max_samples)
        out[vid] = _table_batches(arrays, rows, starts, vid, boot_id, columns, start_seq)
    return out


def _table_batches(
    arrays: list[np.ndarray[Any, Any]],
    rows: np.ndarray[Any, Any],
    starts: np.ndarray[Any, Any],
    vehicle_id: str,
    boot_id: str,
    columns: frozenset[str],
    seq: int,
) -> Iterator[TelemetryBatch]:
    """The batches of one vehicle, converting a chunk of rows to samples at a time."""
    n = len(rows)
    ends = np.append(starts[1:], n)
    b = 0
    n_batches = len(starts)
    while b < n_batches:
        first = int(starts[b])
        # the batches that start within the next chunk of rows
        last_b = int(np.searchsorted(starts, first + TABLE_CHUNK_ROWS, side="left"))
        last_b = max(last_b, b + 1)
        stop = int(ends[last_b - 1])
        chunk = rows[first:stop]
        lists = [a[chunk].tolist() for a in arrays]
        lists[1] = [vehicle_id] * len(chunk)  # every row of ``rows`` is the vehicle's
        samples = list(map(Sample._make, zip(*lists, strict=True)))
        for k in range(b, last_b):
            lo, hi = int(starts[k]) - first, int(ends[k]) - first
            yield TelemetryBatch(vehicle_id, boot_id, seq, tuple(samples[lo:hi]), columns)
            seq += 1
        b = last_b


__all__ = [
    "TABLE_CHUNK_ROWS",
    "SecondBatcher",
    "batch_starts",
    "batches_from_samples",
    "batches_from_table",
    "new_boot_id",
]
