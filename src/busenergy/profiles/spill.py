"""Trip records kept on disk between the two passes of a streaming profile build.

A base profile needs every trip's grid step and length before it can average any trip
(:func:`~busenergy.profiles.build.build_base_profile_streaming`). Rather than cut the
telemetry twice, the first pass writes each trip's five cumulative signals to one
temporary file (float64, exactly) and keeps its :class:`~busenergy.profiles.build.TripFacts`
and where it lies; the second pass reads the trips back one at a time. Memory: a few
numbers per trip; disk: 40 bytes per trip sample, removed on :meth:`TripSpill.close`.
"""

from __future__ import annotations

import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import numpy as np

from busenergy.errors import ProfileError
from busenergy.profiles.build import _TRIP_ARRAYS, TripFacts, TripRecord

_ITEM_BYTES = 8  # float64


@dataclass(frozen=True)
class _Entry:
    facts: TripFacts
    offset: int  # [bytes]
    has_drivetrain: bool


class TripSpill:
    """Trip records written to a temporary file, read back in the order they came.

    Use as a context manager (the file is removed on exit). :meth:`add` writes a record
    and returns its facts; :meth:`records` yields the records again (all, or those whose
    (vehicle, trip) is in ``keys``), each one built only when it is reached.

    Parameters
    ----------
    folder : str or Path, optional
        Where the temporary file goes (default: the system's temporary folder).
    """

    def __init__(self, folder: str | Path | None = None) -> None:
        self._fh: BinaryIO | None = tempfile.TemporaryFile(
            prefix="busenergy-trips-", dir=None if folder is None else str(folder)
        )
        self._entries: list[_Entry] = []
        self._end = 0
        #: Bytes written [bytes].
        self.bytes_written = 0

    def __enter__(self) -> TripSpill:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Remove the file."""
        if self._fh is not None:
            self._fh.close()
            self._fh = None

    def _file(self) -> BinaryIO:
        if self._fh is None:
            raise ProfileError("the trip spill is closed; open a new TripSpill")
        return self._fh

    @property
    def facts(self) -> list[TripFacts]:
        """The facts of every record added, in order."""
        return [e.facts for e in self._entries]

    def __len__(self) -> int:
        return len(self._entries)

    def add(self, record: TripRecord) -> TripFacts:
        """Write a record; returns its facts."""
        fh = self._file()
        block = np.stack([getattr(record, name) for name in _TRIP_ARRAYS])
        fh.seek(self._end)
        data = np.ascontiguousarray(block, dtype="<f8").tobytes()
        fh.write(data)
        facts = TripFacts.of(record)
        self._entries.append(_Entry(facts, self._end, record.has_drivetrain))
        self._end += len(data)
        self.bytes_written += len(data)
        return facts

    def records(self, keys: set[tuple[str, str]] | None = None) -> Iterator[TripRecord]:
        """The records added, in order; only those whose (vehicle_id, trip_id) is in
        ``keys`` when given."""
        fh = self._file()
        fh.flush()
        for e in self._entries:
            f = e.facts
            if keys is not None and f.key not in keys:
                continue
            n = f.n_samples
            fh.seek(e.offset)
            raw = fh.read(len(_TRIP_ARRAYS) * n * _ITEM_BYTES)
            arrays = np.frombuffer(raw, dtype="<f8").reshape(len(_TRIP_ARRAYS), n)
            yield TripRecord(
                **{name: arrays[i] for i, name in enumerate(_TRIP_ARRAYS)},
                route_id=f.route_id,
                vehicle_id=f.vehicle_id,
                trip_id=f.trip_id,
                mass_kg=f.mass_kg,
                has_drivetrain=e.has_drivetrain,
            )
