"""Telemetry files as a stream of time-ordered chunks: memory bounded by the fleet, not the data.

:func:`open_telemetry` opens any number of telemetry files (CSV, gzipped CSV, Parquet) and
returns a :class:`TelemetryStream`, whose :meth:`~TelemetryStream.chunks` yields successive
:class:`~busenergy.telemetry.readers.TelemetryTable` chunks: each holds every row of one
time window over all vehicles and files, so feeding the chunks in turn gives the engine the
very rows, in the very order, that :func:`~busenergy.telemetry.readers.read_telemetry`'s
single table gives (rows sorted stably by time, earlier files first on equal times; rows
without vehicle or with a bad time dropped; duplicates dropped, first kept; all counted).

How the order is kept without loading everything
------------------------------------------------
Every file is cut into *units* of at most ``unit_rows`` rows (slices of a Parquet row group)
whose smallest and largest time are known before the unit's data are read:

- a Parquet file's ``time`` and ``vehicle_id`` columns are read once, unit by unit (two
  columns of the file's ~20), for the units' time range, the file's per-vehicle
  out-of-order count and the days it covers;
- a CSV file is parsed once, block by block, converted to the contract columns exactly as
  :func:`read_telemetry` converts it, and spilled to a temporary Parquet file (a row group
  per unit; disk, not memory), which is then read like any Parquet file;
- a Parquet file whose row groups are not in time order unit after unit (e.g. one vehicle
  after another) is copied to a temporary file with a row group per unit, so that any unit
  can be read alone (a row group can only be read from its start).

The merge (a k-way merge by time over all units of all files) loads the unit with the
smallest start time next; every loaded row earlier than the smallest start of the units not
yet loaded can no longer be preceded by an unread row, and is emitted. Rows of equal time
are therefore always in one chunk (so duplicates are found per chunk) and ordered by file,
then row, as in the whole-table sort.

Input that is not time-sorted within a file is merged exactly too: a unit's rows are sorted
on load, and units are loaded in the order of their start times. The memory it takes is the
units that overlap in time: about one unit per vehicle for a file that holds its vehicles
one after another; a file whose rows are shuffled over its whole span is loaded whole (its
out-of-order rows are counted in the report, as today).
"""

from __future__ import annotations

import heapq
import math
import tempfile
import threading
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pacsv
import pyarrow.parquet as pq

from busenergy.errors import TelemetryError
from busenergy.telemetry.columns import DRIVETRAIN, NAMES, OPTIONAL, REQUIRED, TEXT_COLUMNS
from busenergy.telemetry.readers import (
    ARROW_SCHEMA,
    ArrowTelemetry,
    FileReport,
    ReadReport,
    TelemetryTable,
    _check_header,
    _convert_arrow,
    _finalize_arrow,
    _is_empty,
    _read_header,
    _suffix,
    _time_to_float,
    _unique_names,
    arrow_codes,
    arrow_numbers,
    c_engine_options,
    narrow_time_note,
    time_unit_note,
)

#: Rows per unit of the merge (a slice of a row group) [1].
UNIT_ROWS = 16_384
#: Rows a chunk gathers before it is handed on (chunks end at a time boundary) [1].
CHUNK_ROWS = 20_000
#: Bytes per parsed CSV block [bytes].
CSV_BLOCK_BYTES = 4 << 20

_QUARTER_HOUR_S = 900.0
_SECONDS_PER_DAY = 86400.0

#: Arrow schema of a spilled (converted) CSV file: every contract column.
_SPILL_SCHEMA = ARROW_SCHEMA

ProgressFn = Callable[[int, int], None]


# --------------------------------------------------------------------------- per file


@dataclass
class _File:
    """One input file as the merge sees it: units with known time ranges, and its counts."""

    index: int
    label: str
    source: Path  # what the merge reads: the file itself, or its converted spill
    wanted: list[str]
    engine: str
    rows: int = 0
    converted: bool = False
    #: per unit: (row group, first row in the group, rows, min time, max time)
    units: list[tuple[int, int, int, float, float]] = field(default_factory=list)
    reordered: int = 0
    unparseable: dict[str, int] = field(default_factory=dict)
    examples: dict[str, str] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    quarters: set[int] = field(default_factory=set)
    _last: dict[str, float] = field(default_factory=dict)

    @property
    def missing(self) -> tuple[str, ...]:
        return tuple(c for c in OPTIONAL if c not in self.wanted)

    def add_unparseable(self, counts: dict[str, int], examples: dict[str, str]) -> None:
        for c, n in counts.items():
            self.unparseable[c] = self.unparseable.get(c, 0) + n
            self.examples.setdefault(c, examples.get(c, ""))

    def scan(
        self, rg: int, first: int, times: np.ndarray, codes: np.ndarray, ids: list[str]
    ) -> None:
        """Record one unit (time range, days) and count its rows out of order per vehicle.

        ``codes`` index ``ids`` (the unit's vehicle ids, stripped); ``-1`` or ``""`` is none.
        """
        n = len(times)
        ok = np.isfinite(times) & (codes >= 0)
        if ok.any():
            empty = np.array([v == "" for v in ids], dtype=bool)
            ok &= ~empty[np.maximum(codes, 0)]
        if ok.any():
            t = times[ok]
            self.units.append((rg, first, n, float(t.min()), float(t.max())))
            self.quarters.update(_distinct(np.floor(t / _QUARTER_HOUR_S)).astype(np.int64).tolist())
            self._count_reordered(t, codes[ok], ids)
        else:  # no usable row: still read (for the counts), at once
            self.units.append((rg, first, n, -math.inf, -math.inf))

    def _count_reordered(self, t: np.ndarray, codes: np.ndarray, ids: list[str]) -> None:
        """Rows below the running maximum of earlier rows of the same vehicle in the file."""
        if len(t) == 0:
            return
        if codes[0] == codes[-1] and (codes == codes[0]).all():
            # one vehicle in the unit (a bus's own file): no sort, no ranks needed
            self._count_reordered_one(t, ids[int(codes[0])])
            return
        uniq, local = np.unique(codes, return_inverse=True)
        names = [ids[int(c)] for c in uniq]  # distinct: ``ids`` holds each id once
        prior = np.array([self._last.get(v, -math.inf) for v in names])
        order = np.argsort(local, kind="stable")  # each vehicle's rows together, in order
        g = local[order]
        ts = t[order]
        # a row is out of order when below the vehicle's time before the unit (``prior``)
        # or below an earlier row's: the running maximum of the time ranks per vehicle,
        # one np.maximum.accumulate over keys that put each vehicle above the one before
        _, rank = np.unique(ts, return_inverse=True)
        span = np.int64(len(ts) + 1)
        key = g.astype(np.int64) * span + rank.astype(np.int64) + 1
        run = np.maximum.accumulate(key)
        first = np.ones(len(ts), dtype=bool)
        first[1:] = g[1:] != g[:-1]
        before = np.empty_like(run)
        before[0] = 0
        before[1:] = run[:-1]
        before_rank = np.where(first, -1, before - g.astype(np.int64) * span - 1)
        self.reordered += int(((ts < prior[g]) | (rank < before_rank)).sum())
        top = np.maximum(prior, np.maximum.reduceat(ts, np.flatnonzero(first)))
        for v, m in zip(names, top.tolist(), strict=True):
            self._last[v] = m

    def _count_reordered_one(self, t: np.ndarray, vehicle: str) -> None:
        """:meth:`_count_reordered` for rows of one vehicle: below the running maximum."""
        prior = self._last.get(vehicle, -math.inf)
        run = np.maximum.accumulate(t)
        below = t < prior
        below[1:] |= t[1:] < run[:-1]
        self.reordered += int(below.sum())
        self._last[vehicle] = max(prior, float(run[-1]))

    def file_report(self) -> FileReport:
        return FileReport(self.label, self.rows, self.missing, self.reordered, self.engine)

    def final_notes(
        self, unparseable: dict[str, int] | None = None, examples: dict[str, str] | None = None
    ) -> list[str]:
        unparseable = self.unparseable if unparseable is None else unparseable
        examples = self.examples if examples is None else examples
        notes = list(self.notes)
        for c in NAMES:
            if c in unparseable:
                notes.append(
                    f"{self.label}: {unparseable[c]} value(s) in {c} are not numbers "
                    f"(e.g. {examples.get(c, '')!r}); set to NaN"
                )
        if self.missing:
            notes.append(f"{self.label} lacks optional columns: {', '.join(self.missing)}")
        if self.rows == 0:
            notes.append(f"{self.label} has a header but no rows")
        if self.reordered:
            notes.append(
                f"{self.label}: {self.reordered} row(s) out of time order per vehicle; sorted"
            )
        note = time_unit_note(self.label, max((u[4] for u in self.units), default=-math.inf))
        if note:
            notes.append(note)
        return notes


def _distinct(values: np.ndarray) -> np.ndarray:
    """The distinct values of ``values`` (as ``np.unique``), without a sort when they are in
    order already (a unit's quarter hours, nearly always)."""
    if len(values) > 1 and (values[1:] >= values[:-1]).all():
        first = np.empty(len(values), dtype=bool)
        first[0] = True
        np.not_equal(values[1:], values[:-1], out=first[1:])
        return values[first]
    return np.unique(values)


def _read_ahead(batches: Iterator[Any], lock: Any, depth: int = 2) -> Iterator[Any]:
    """``batches``, decoded by a thread of their own up to ``depth`` ahead of the caller.

    Parquet decoding runs in pyarrow without Python's global lock, so it overlaps the
    caller's conversion of the previous batch (on a 10 Hz bus-day: 3.92 -> 3.67 s wall of
    ``busenergy replay --engine batch``, 8 interleaved rounds); the thread does nothing
    else. ``lock`` is held while a batch is decoded: the readers of one file's row groups
    share its handle, which is not to be used by two threads at once. An error of the
    reader is raised here, in order; closing this generator stops the thread.
    """
    import queue

    q: queue.Queue[tuple[int, Any]] = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def put(item: tuple[int, Any]) -> bool:
        while not stop.is_set():
            try:
                q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def run() -> None:
        try:
            while True:
                with lock:
                    b = next(batches, None)
                if b is None:
                    break
                if not put((0, b)):
                    return
            put((1, None))
        except BaseException as exc:  # noqa: BLE001 - re-raised in the caller's thread
            put((2, exc))

    thread = threading.Thread(target=run, name="busenergy-parquet-read-ahead", daemon=True)
    thread.start()
    try:
        while True:
            kind, item = q.get()
            if kind == 1:
                return
            if kind == 2:
                raise item
            yield item
    finally:
        stop.set()
        thread.join()


def _exact_slices(batches: Iterable[Any], n: int) -> Iterator[pa.Table]:
    """Re-cut record batches into tables of exactly ``n`` rows (the last may be shorter)."""
    carry: list[Any] = []
    held = 0
    for b in batches:
        if b.num_rows == 0:
            continue
        carry.append(b)
        held += b.num_rows
        while held >= n:
            table = pa.Table.from_batches(carry)
            yield table.slice(0, n)
            rest = table.slice(n)
            carry = rest.to_batches() if rest.num_rows else []
            held = rest.num_rows
    if held:
        yield pa.Table.from_batches(carry)


def _vehicle_codes(column: Any) -> tuple[np.ndarray, list[str]]:
    """A vehicle_id column as (codes, stripped ids); null -> ``""``."""
    col = column
    if isinstance(col, pa.ChunkedArray):
        col = col.combine_chunks()
    if pa.types.is_dictionary(col.type):
        if pa.types.is_string(col.type.value_type):
            # strip the dictionary's few values, not every row (the same strings)
            col = pc.take(pc.utf8_trim_whitespace(col.dictionary), col.indices)
            return arrow_codes(col.fill_null(""))
        col = col.cast(col.type.value_type)
    if not (pa.types.is_string(col.type) or pa.types.is_large_string(col.type)):
        try:
            col = col.cast(pa.string())
        except pa.ArrowException:
            col = pa.array([None if v is None else str(v) for v in col.to_pylist()], pa.string())
    return arrow_codes(pc.utf8_trim_whitespace(col).fill_null(""))


# --------------------------------------------------------------------------- opening


def _open_parquet(index: int, path: Path, label: str, unit_rows: int, spill_dir: Path) -> _File:
    try:
        pf = pq.ParquetFile(path, pre_buffer=False, buffer_size=1 << 20)
        names = [str(n).strip() for n in pf.schema_arrow.names]
    except (pa.ArrowException, OSError) as exc:
        raise TelemetryError(
            f"telemetry file {label} cannot be read as Parquet ({exc}); check the file"
        ) from exc
    wanted = _check_header(label, names)
    f = _File(index, label, path, wanted, "parquet")
    try:
        for rg in range(pf.num_row_groups):
            first = 0
            batches = pf.iter_batches(
                batch_size=unit_rows, row_groups=[rg], columns=["time", "vehicle_id"]
            )
            for part in _exact_slices(batches, unit_rows):
                times, _, _ = _time_to_float(part.column("time"))
                codes, ids = _vehicle_codes(part.column("vehicle_id"))
                f.scan(rg, first, times, codes, ids)
                first += part.num_rows
            f.rows += first
        time_type = pf.schema_arrow.field(names.index("time")).type
        largest = max((max(abs(u[3]), abs(u[4])) for u in f.units if u[4] > -math.inf), default=0.0)
        note = narrow_time_note(label, time_type, largest)
        if note:
            f.notes.append(note)
        if not _units_in_order(f.units):
            _respill(f, pf, spill_dir / f"{index:05d}.parquet", unit_rows)
    except (pa.ArrowException, OSError) as exc:
        raise TelemetryError(
            f"telemetry file {label} cannot be read as Parquet ({exc}); check the file"
        ) from exc
    return f


def _units_in_order(units: list[tuple[int, int, int, float, float]]) -> bool:
    """Whether each row group's units follow each other in time (so one sequential read
    of the group serves the merge)."""
    last: dict[int, float] = {}
    for rg, _, _, t_min, t_max in units:
        if t_min == -math.inf:
            continue
        if t_min < last.get(rg, -math.inf):
            return False
        last[rg] = t_max
    return True


def _respill(f: _File, pf: pq.ParquetFile, target: Path, unit_rows: int) -> None:
    """Copy a file whose row groups are not in time order (e.g. one vehicle after another)
    to a temporary file with one row group per unit, so the merge reads any unit alone."""
    schema = pa.schema([pf.schema_arrow.field(c) for c in f.wanted])
    with pq.ParquetWriter(str(target), schema) as writer:
        for rg in range(pf.num_row_groups):
            batches = pf.iter_batches(batch_size=unit_rows, row_groups=[rg], columns=f.wanted)
            for part in _exact_slices(batches, unit_rows):
                writer.write_table(part, row_group_size=part.num_rows + 1)
    f.units = [(k, 0, n, t_min, t_max) for k, (_, _, n, t_min, t_max) in enumerate(f.units)]
    f.source = target


class _Spill:
    """Converted CSV blocks written to a temporary Parquet file, one row group per block."""

    def __init__(self, f: _File, unit_rows: int) -> None:
        self.f = f
        self.unit_rows = unit_rows
        self.writer = pq.ParquetWriter(str(f.source), _SPILL_SCHEMA)
        self.rg = 0

    def add(self, columns: dict[str, Any], n_rows: int) -> None:
        if n_rows == 0:
            return
        table, bad, examples = _convert_arrow(columns, n_rows)
        self.f.add_unparseable(bad, examples)
        self.f.rows += n_rows
        times = arrow_numbers(table.column("time"))
        codes, ids_list = _vehicle_codes(table.column("vehicle_id"))
        for first in range(0, n_rows, self.unit_rows):  # one row group per unit
            stop = min(first + self.unit_rows, n_rows)
            self.f.scan(self.rg, 0, times[first:stop], codes[first:stop], ids_list)
            self.writer.write_table(
                table.slice(first, stop - first), row_group_size=stop - first + 1
            )
            self.rg += 1

    def close(self) -> None:
        self.writer.close()


def _open_csv(
    index: int,
    path: Path,
    label: str,
    gz: bool,
    spill_dir: Path,
    unit_rows: int,
    on_bytes: Callable[[int], None] | None,
) -> _File:
    from busenergy.telemetry.leafspy import is_leafspy, read_leafspy

    names = _read_header(path, label, gz)
    spill_path = spill_dir / f"{index:05d}.parquet"
    if is_leafspy(names):
        columns = read_leafspy(path)
        f = _File(index, label, spill_path, list(columns), "leafspy", converted=True)
        f.notes.append(f"{label}: a LeafSpy export, converted (busenergy.telemetry.leafspy)")
        spill = _Spill(f, unit_rows)
        spill.add(columns, len(columns["time"]))
        spill.close()
        return f
    wanted = _check_header(label, names)

    def attempt(engine: str, as_text: bool, cause: Exception | None) -> _File:
        f = _File(index, label, spill_path, wanted, engine, converted=True)
        spill = _Spill(f, unit_rows)
        try:
            if cause is None:
                skipped = _spill_arrow(path, names, wanted, spill, as_text, on_bytes)
                if skipped:
                    f.notes.append(
                        f"{label}: skipped {skipped} malformed line(s) (wrong field count)"
                    )
            else:
                _spill_c(path, label, names, wanted, spill, cause)
                f.notes.insert(
                    0, f"{label}: pyarrow could not parse it ({cause}); read with the C engine"
                )
        except (OSError, EOFError) as exc:
            raise TelemetryError(
                f"telemetry file {label} cannot be read ({exc}); check that it is a "
                f"{'gzipped ' if gz else ''}CSV file"
            ) from exc
        finally:
            spill.close()
        return f

    try:
        # numbers parsed as float64 (fast); a cell that is not a number fails the parse ...
        return attempt("pyarrow", False, None)
    except (pa.ArrowInvalid, UnicodeDecodeError):
        pass
    try:
        # ... and the file is parsed again with its numbers as text, counted per cell
        return attempt("pyarrow", True, None)
    except (pa.ArrowInvalid, UnicodeDecodeError) as exc:
        return attempt("c", True, exc)


def _spill_arrow(
    path: Path,
    names: list[str],
    wanted: list[str],
    spill: _Spill,
    as_text: bool,
    on_bytes: Callable[[int], None] | None,
) -> int:
    """Parse a CSV file block by block with pyarrow; returns the malformed lines skipped."""
    bad_lines: list[int] = []

    def skip_bad_row(row: Any) -> str:
        bad_lines.append(1)
        return "skip"

    types = {c: pa.string() if (c in TEXT_COLUMNS or as_text) else pa.float64() for c in wanted}
    reader = pacsv.open_csv(
        path,
        read_options=pacsv.ReadOptions(
            column_names=_unique_names(names), skip_rows=1, block_size=CSV_BLOCK_BYTES
        ),
        parse_options=pacsv.ParseOptions(invalid_row_handler=skip_bad_row),
        convert_options=pacsv.ConvertOptions(
            include_columns=wanted,
            column_types=types,
            strings_can_be_null=False,
            quoted_strings_can_be_null=False,
        ),
    )
    with reader:
        for batch in reader:
            spill.add({c: batch.column(c) for c in wanted}, batch.num_rows)
            if on_bytes is not None:
                on_bytes(batch.nbytes)
    return len(bad_lines)


def _spill_c(
    path: Path, label: str, names: list[str], wanted: list[str], spill: _Spill, cause: Exception
) -> None:
    """Parse a CSV file pyarrow cannot decode with the pandas C engine, block by block."""
    import pandas as pd

    try:
        reader = pd.read_csv(path, **c_engine_options(names, wanted), chunksize=UNIT_ROWS)
        with reader:
            for df in reader:
                columns: dict[str, Any] = {}
                for c in wanted:
                    col = df[c]
                    if c in TEXT_COLUMNS or not pd.api.types.is_numeric_dtype(col.dtype):
                        columns[c] = col.astype(object).fillna("").to_numpy(dtype=object)
                    else:
                        columns[c] = col.to_numpy(dtype=np.float64, na_value=np.nan)
                spill.add(columns, len(df))
    except (ValueError, OSError, EOFError, pd.errors.ParserError) as exc:
        raise TelemetryError(
            f"telemetry file {label} cannot be parsed as CSV ({exc}; pyarrow: {cause}); "
            "check that it is a comma-separated file with a header row"
        ) from exc


def _check_file(path: Path, label: str) -> str:
    suffix = _suffix(path)
    if not path.is_file():
        what = "is a directory" if path.is_dir() else "does not exist"
        raise TelemetryError(f"telemetry file {label} {what}; check the path")
    if path.stat().st_size == 0:
        raise TelemetryError(
            f"telemetry file {label} is empty; expected a header row naming at least "
            + ", ".join(REQUIRED)
        )
    return suffix


def open_telemetry(
    paths: Sequence[str | Path] | str | Path,
    *,
    unit_rows: int = UNIT_ROWS,
    chunk_rows: int = CHUNK_ROWS,
    progress: ProgressFn | None = None,
) -> TelemetryStream:
    """Open telemetry files as a stream of time-ordered chunks (see the module docstring).

    Every file's header is checked first (a missing required column fails before any
    work); CSV files are then parsed once and spilled, converted, to a temporary folder
    that :meth:`TelemetryStream.close` removes.

    Parameters
    ----------
    paths : sequence of str or Path
        Files ending ``.csv``, ``.csv.gz`` or ``.parquet`` (as :func:`read_telemetry`).
    unit_rows : int
        Rows per unit of the merge, >= 1 [1].
    chunk_rows : int
        Rows a chunk gathers before it is handed on, >= 1 [1].
    progress : callable, optional
        Called as progress(bytes_done, bytes_total) while CSV files are parsed.

    Returns
    -------
    TelemetryStream
        Use it as a context manager (or call ``close``).

    Raises
    ------
    TelemetryError
        As :func:`read_telemetry`: no files; a file that is missing, empty, unreadable, of
        unknown format, or lacks a required column.
    """
    if isinstance(paths, str | Path):
        paths = [paths]
    paths = list(paths)
    if not paths:
        raise TelemetryError(
            "no telemetry files given; pass one or more .csv, .csv.gz or .parquet files"
        )
    if unit_rows < 1 or chunk_rows < 1:
        raise ValueError(f"unit_rows and chunk_rows must be >= 1, got {unit_rows}, {chunk_rows}")
    suffixes = [_check_file(Path(p), str(p)) for p in paths]
    # headers first: a bad file fails before the (long) parse of the others
    from busenergy.telemetry.leafspy import is_leafspy

    for p, suffix in zip(paths, suffixes, strict=True):
        if suffix == ".parquet":
            continue
        names = _read_header(Path(p), str(p), gz=suffix == ".csv.gz")
        if not is_leafspy(names):
            _check_header(str(p), names)
    tmp = tempfile.TemporaryDirectory(prefix="busenergy-stream-")
    try:
        csv_bytes = sum(
            Path(p).stat().st_size for p, s in zip(paths, suffixes, strict=True) if s != ".parquet"
        )
        done = [0]

        def on_bytes(n: int) -> None:
            done[0] += n
            if progress is not None:
                progress(min(done[0], csv_bytes), csv_bytes)

        files: list[_File] = []
        for i, (p, suffix) in enumerate(zip(paths, suffixes, strict=True)):
            path, label = Path(p), str(p)
            if suffix == ".parquet":
                files.append(_open_parquet(i, path, label, unit_rows, Path(tmp.name)))
            else:
                files.append(
                    _open_csv(
                        i, path, label, suffix == ".csv.gz", Path(tmp.name), unit_rows, on_bytes
                    )
                )
        if progress is not None and csv_bytes:
            progress(csv_bytes, csv_bytes)
        pa.default_memory_pool().release_unused()
    except BaseException:
        tmp.cleanup()
        raise
    return TelemetryStream(files, unit_rows, chunk_rows, tmp)


# --------------------------------------------------------------------------- the stream


class TelemetryStream:
    """Telemetry files as successive time-ordered chunks (made by :func:`open_telemetry`).

    Attributes
    ----------
    present : frozenset[str]
        Contract columns that appeared in at least one file.
    report : ReadReport
        What the last complete pass of :meth:`chunks` did (counts as
        :func:`read_telemetry`'s report); before a pass, the files with their rows.
    """

    def __init__(
        self,
        files: list[_File],
        unit_rows: int,
        chunk_rows: int,
        tmp: tempfile.TemporaryDirectory[str] | None,
        window: tuple[float, float] = (-math.inf, math.inf),
        owner: TelemetryStream | None = None,
    ) -> None:
        self._files = files
        self.unit_rows = unit_rows
        self.chunk_rows = chunk_rows
        self._tmp = tmp
        self.window = window
        self._owner = owner
        self.present: frozenset[str] = frozenset().union(*(f.wanted for f in files))
        self.report = ReadReport(
            files=tuple(f.file_report() for f in files),
            rows_read=self.rows,
            notes=tuple(n for f in files for n in f.final_notes()),
        )

    # ---------------------------------------------------------------- context
    def __enter__(self) -> TelemetryStream:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Remove the spilled CSV files (views made by :meth:`between` share them)."""
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    # ---------------------------------------------------------------- facts
    @property
    def has_drivetrain(self) -> bool:
        """Whether the drive-train columns were in the files."""
        return all(c in self.present for c in DRIVETRAIN)

    def _in_window(self, unit: tuple[int, int, int, float, float]) -> bool:
        lo, hi = self.window
        t_min, t_max = unit[3], unit[4]
        if t_min == -math.inf:  # a unit without usable rows: read for its counts
            return math.isinf(lo)
        return t_max >= lo and t_min < hi

    @property
    def rows(self) -> int:
        """Rows of the units this stream reads (all rows of the files, or of its window) [1]."""
        return sum(u[2] for f in self._files for u in f.units if self._in_window(u))

    def __len__(self) -> int:
        return self.rows

    # ---------------------------------------------------------------- views
    def between(self, start_s: float, end_s: float) -> TelemetryStream:
        """A view of the rows with ``start_s <= time < end_s`` (same files, no re-read).

        Parameters
        ----------
        start_s, end_s : float
            The window [s].
        """
        return TelemetryStream(
            self._files,
            self.unit_rows,
            self.chunk_rows,
            None,
            (max(self.window[0], start_s), min(self.window[1], end_s)),
            self._owner or self,
        )

    def split_by_day(self, utc_offset_h: float = 0.0) -> dict[str, TelemetryStream]:
        """Views of each day of ``time`` (UNIX epoch seconds), as TelemetryTable.split_by_day.

        Parameters
        ----------
        utc_offset_h : float
            Offset of the local day from UTC; whole quarter hours [h].

        Returns
        -------
        dict[str, TelemetryStream]
            ISO date -> that day's rows, in date order.
        """
        import datetime as dt

        if not np.isfinite(utc_offset_h) or abs(utc_offset_h) > 24:
            raise ValueError(f"utc_offset_h must be within -24..24 hours, got {utc_offset_h}")
        offset_s = float(utc_offset_h) * 3600.0
        if offset_s % _QUARTER_HOUR_S:
            raise ValueError(
                f"utc_offset_h must be a whole number of quarter hours, got {utc_offset_h}"
            )
        lo, hi = self.window
        days: set[int] = set()
        for f in self._files:
            for q in f.quarters:
                start = q * _QUARTER_HOUR_S
                if start + _QUARTER_HOUR_S > lo and start < hi:
                    days.add(math.floor((start + offset_s) / _SECONDS_PER_DAY))
        epoch = dt.date(1970, 1, 1)
        out: dict[str, TelemetryStream] = {}
        for d in sorted(days):
            key = (epoch + dt.timedelta(days=d)).isoformat()
            out[key] = self.between(
                d * _SECONDS_PER_DAY - offset_s, (d + 1) * _SECONDS_PER_DAY - offset_s
            )
        return out

    @classmethod
    def concat(cls, streams: Iterable[TelemetryStream]) -> TelemetryStream:
        """Views of one stream's consecutive windows joined into one window."""
        streams = list(streams)
        if not streams:
            raise ValueError("concat needs at least one stream")
        base = streams[0]._owner or streams[0]
        if any((s._owner or s) is not base for s in streams):
            raise ValueError("concat joins views of one stream only")
        lo = min(s.window[0] for s in streams)
        hi = max(s.window[1] for s in streams)
        return base.between(lo, hi)

    # ---------------------------------------------------------------- reading
    def _load(
        self, f: _File, rg: int, pf: pq.ParquetFile, lock: Any
    ) -> Iterator[tuple[int, pa.Table]]:
        batches = _read_ahead(
            pf.iter_batches(batch_size=self.unit_rows, row_groups=[rg], columns=f.wanted), lock
        )
        first = 0
        for part in _exact_slices(batches, self.unit_rows):
            yield first, part
            first += part.num_rows

    def chunks(self, columnar: bool = False) -> Iterator[Any]:
        """The rows of all files (in the window), in time order, as successive chunks.

        Each chunk is every row of a time window [previous end, end); the report of the
        pass is in :attr:`report` when the iteration is complete. A chunk is a
        :class:`TelemetryTable`, or with ``columnar`` an
        :class:`~busenergy.telemetry.readers.ArrowTelemetry` of the same rows (read through
        Arrow into numpy, no pandas: the batch path).
        """
        files = self._files
        lo, hi = self.window
        windowed = not (math.isinf(lo) and math.isinf(hi))
        heap: list[tuple[float, int, int, int]] = []
        for f in files:
            for rg, first, _, t_min, _t_max in (u for u in f.units if self._in_window(u)):
                heap.append((t_min, f.index, rg, first))
        heapq.heapify(heap)
        group_rows: dict[tuple[int, int], int] = {}
        for f in files:
            for rg, _, n, _, _ in f.units:
                group_rows[(f.index, rg)] = group_rows.get((f.index, rg), 0) + n
        readers: dict[tuple[int, int], Iterator[tuple[int, pa.Table]]] = {}
        loaded: dict[tuple[int, int], int] = {}  # (file, rg) -> rows of the group loaded
        handles: dict[int, pq.ParquetFile] = {}
        locks: dict[int, threading.Lock] = {}  # a handle's groups are decoded one at a time
        pending: list[tuple[tuple[int, int, int], pa.Table, np.ndarray]] = []
        counts = {
            "rows_read": 0,
            "rows_kept": 0,
            "dropped_duplicates": 0,
            "conflicting_duplicates": 0,
            "dropped_no_vehicle": 0,
            "dropped_bad_time": 0,
        }
        bad: dict[int, tuple[dict[str, int], dict[str, str]]] = {}

        def load_through(fi: int, rg: int, first: int) -> None:
            f = files[fi]
            key = (fi, rg)
            if loaded.get(key, 0) > first:
                return
            if fi not in handles:
                handles[fi] = pq.ParquetFile(f.source, pre_buffer=False, buffer_size=1 << 20)
                locks[fi] = threading.Lock()
            if key not in readers:
                readers[key] = self._load(f, rg, handles[fi], locks[fi])
            for start, part in readers[key]:
                loaded[key] = start + part.num_rows
                columns = {c: part.column(c) for c in f.wanted}
                data, n_bad, examples = _convert_arrow(columns, part.num_rows)
                if n_bad and not f.converted:
                    counts_f, ex_f = bad.setdefault(fi, ({}, {}))
                    for c, n in n_bad.items():
                        counts_f[c] = counts_f.get(c, 0) + n
                        ex_f.setdefault(c, examples[c])
                t = arrow_numbers(data.column("time"))
                no_vehicle = _is_empty(data.column("vehicle_id"))
                bad_time = ~np.isfinite(t) & ~no_vehicle
                in_window = (t >= lo) & (t < hi)
                # a view counts the rows of its window (a row without a time: no window's)
                counted = in_window if windowed else np.ones(len(t), dtype=bool)
                counts["rows_read"] += int(counted.sum())
                counts["dropped_no_vehicle"] += int((no_vehicle & counted).sum())
                counts["dropped_bad_time"] += int((bad_time & counted).sum())
                keep = ~(no_vehicle | bad_time) & in_window
                idx = np.flatnonzero(keep)
                if len(idx):
                    idx = idx[np.argsort(t[idx], kind="stable")]
                    if len(idx) < len(t) or np.any(idx[1:] < idx[:-1]):
                        data = data.take(pa.array(idx))
                    pending.append(((fi, rg, start), data, t[idx]))
                done = start + part.num_rows >= group_rows[key]
                if done:
                    readers.pop(key, None)  # frees the group's read buffers
                if done or start + part.num_rows > first:
                    return
            readers.pop(key, None)

        def horizon() -> float:
            while heap:
                t_min, fi, rg, first = heap[0]
                if loaded.get((fi, rg), 0) > first:
                    heapq.heappop(heap)
                    continue
                return t_min
            return math.inf

        def ready(h: float) -> int:
            return sum(int(np.searchsorted(t, h, side="left")) for _, _, t in pending)

        def emit(h: float) -> Any:
            pending.sort(key=lambda p: p[0])
            heads: list[pa.Table] = []
            rest: list[tuple[tuple[int, int, int], pa.Table, np.ndarray]] = []
            for key, data, t in pending:
                k = int(np.searchsorted(t, h, side="left"))
                if k:
                    heads.append(data.slice(0, k))
                if k < len(t):
                    rest.append((key, data.slice(k), t[k:]))
            pending[:] = rest
            data = pa.concat_tables(heads) if len(heads) > 1 else heads[0]
            data, found = _finalize_arrow(data)
            counts["dropped_duplicates"] += found["dropped_duplicates"]
            counts["conflicting_duplicates"] += found["conflicting_duplicates"]
            counts["rows_kept"] += data.num_rows
            chunk = ArrowTelemetry(data, self.present, ReadReport(rows_kept=data.num_rows))
            out = chunk if columnar else chunk.to_table()
            del data, chunk, heads
            pa.default_memory_pool().release_unused()  # Arrow's pool keeps what it freed
            return out

        try:
            while True:
                h = horizon()
                if pending and (math.isinf(h) or ready(h) >= self.chunk_rows):
                    if ready(h):
                        yield emit(h)
                        continue
                if not heap:
                    break
                _, fi, rg, first = heapq.heappop(heap)
                load_through(fi, rg, first)
        finally:
            handles.clear()
            readers.clear()
        self.report = self._pass_report(counts, bad)
        if self._owner is not None:
            self._owner.report = self.report

    def _pass_report(
        self, counts: dict[str, int], bad: dict[int, tuple[dict[str, int], dict[str, str]]]
    ) -> ReadReport:
        unparseable: dict[str, int] = {}
        notes: list[str] = []
        for f in self._files:
            # CSV cells are counted once, when the file is parsed; Parquet cells per pass
            n_bad, examples = bad.get(f.index, (f.unparseable, f.examples))
            for c, n in n_bad.items():
                unparseable[c] = unparseable.get(c, 0) + n
            notes += f.final_notes(n_bad, examples)
        if not any(c in self.present for c in DRIVETRAIN):
            notes.append(
                "no drive-train columns (drive_voltage, drive_current) in any file: "
                "no split into drive-train and auxiliary energy"
            )
        return ReadReport(
            files=tuple(f.file_report() for f in self._files),
            unparseable={c: unparseable[c] for c in NAMES if c in unparseable},
            reordered=sum(f.reordered for f in self._files),
            notes=tuple(notes),
            **counts,
        )


class TableStream:
    """A :class:`TelemetryTable` as a stream of one chunk (the library's table callers)."""

    def __init__(self, table: TelemetryTable) -> None:
        self.table = table
        self.present = table.present
        self.report = table.report

    @property
    def has_drivetrain(self) -> bool:
        """Whether the drive-train columns were read."""
        return self.table.has_drivetrain

    @property
    def rows(self) -> int:
        """Rows of the table [1]."""
        return len(self.table)

    def chunks(self, columnar: bool = False) -> Iterator[TelemetryTable]:
        """The table itself (also for ``columnar``: the batch path reads a frame too)."""
        yield self.table


def as_stream(data: TelemetryTable | TelemetryStream | TableStream) -> Any:
    """A table wrapped as a one-chunk stream; a stream as it is."""
    if isinstance(data, TelemetryTable):
        return TableStream(data)
    return data


__all__ = [
    "CHUNK_ROWS",
    "CSV_BLOCK_BYTES",
    "UNIT_ROWS",
    "TableStream",
    "TelemetryStream",
    "as_stream",
    "open_telemetry",
]
