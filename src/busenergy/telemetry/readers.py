"""Reading and writing telemetry files (CSV, gzipped CSV, Parquet) into one checked table.

:func:`read_telemetry` reads any number of files, each with any number of vehicles and days,
and returns a :class:`TelemetryTable`: one frame with *every* contract column
(:data:`busenergy.telemetry.columns.NAMES`, contract order), float64 numeric columns and
Python ``str`` text columns, rows sorted stably by ``time`` (the engine feeds samples in time
order across vehicles), exact duplicates dropped. What was done to the data is counted in a
:class:`ReadReport`; bad samples are data, not a crash. Only a file that cannot be read at
all (missing, empty, unknown format, missing required columns) raises
:class:`~busenergy.errors.TelemetryError`.

Conventions
-----------
- An empty cell (or a null token such as ``NaN``, ``NA``, ``null``) in a numeric column is a
  missing value: NaN, not counted. Any other text that is not a number (``abc``, ``1,5``,
  ``true``) is NaN too and counted in :attr:`ReadReport.unparseable`.
- Text cells are stripped of surrounding white space; a missing ``route_id`` is ``""``.
  Rows without a ``vehicle_id`` or with a non-finite ``time`` are dropped and counted.
- CSV is parsed by pyarrow; a file pyarrow cannot decode (e.g. invalid UTF-8) is re-read by
  the pandas C engine. Malformed lines (wrong number of fields) are skipped and counted in
  the notes.
"""

from __future__ import annotations

import csv
import datetime as dt
import gzip
import math
import os
import sys
import uuid
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pacsv
import pyarrow.parquet as pq

from busenergy.errors import TelemetryError
from busenergy.telemetry.columns import (
    DRIVETRAIN,
    NAMES,
    OPTIONAL,
    REQUIRED,
    TEXT_COLUMNS,
)

if TYPE_CHECKING:
    import pandas as pd

FloatArray = npt.NDArray[np.float64]
ObjectArray = npt.NDArray[np.object_]

#: File name endings :func:`read_telemetry` and :func:`write_telemetry` accept.
SUFFIXES: tuple[str, ...] = (".csv", ".csv.gz", ".parquet")

#: Cell texts that mean "missing" in a numeric column (pyarrow's default null tokens).
NULL_TOKENS: frozenset[str] = frozenset(
    {
        "", "#N/A", "#N/A N/A", "#NA", "-1.#IND", "-1.#QNAN", "-NaN", "-nan", "1.#IND",
        "1.#QNAN", "N/A", "NA", "NULL", "NaN", "n/a", "nan", "null", "None",
    }
)  # fmt: skip

_SECONDS_PER_DAY = 86400.0
_HEADER_BYTES = 1 << 20


# --------------------------------------------------------------------------- reports


@dataclass(frozen=True)
class FileReport:
    """What was read from one file.

    Attributes
    ----------
    path : str
        The file as given.
    rows : int
        Data rows read from the file (before any row was dropped) [1].
    columns_missing : tuple[str, ...]
        Optional contract columns the file's header lacks, in contract order.
    reordered : int
        Rows whose time is earlier than an earlier row's of the same vehicle [1].
    engine : str
        How the file was parsed: ``pyarrow``, ``c`` (pandas C engine) or ``parquet``.
    """

    path: str
    rows: int
    columns_missing: tuple[str, ...]
    reordered: int = 0
    engine: str = "pyarrow"

    def to_dict(self) -> dict[str, Any]:
        """The report as a plain dict."""
        return {
            "path": self.path,
            "rows": self.rows,
            "columns_missing": list(self.columns_missing),
            "reordered": self.reordered,
            "engine": self.engine,
        }


@dataclass(frozen=True)
class ReadReport:
    """What :func:`read_telemetry` did to the data, as counts.

    Attributes
    ----------
    files : tuple[FileReport, ...]
        One report per file, in the order given.
    rows_read : int
        Data rows in all files [1].
    rows_kept : int
        Rows in the resulting table [1].
    dropped_duplicates : int
        Rows dropped because an earlier row had the same vehicle, time and values [1].
    conflicting_duplicates : int
        Rows dropped because an earlier row had the same vehicle and time but other
        values (the first one is kept) [1].
    dropped_no_vehicle : int
        Rows dropped for an empty ``vehicle_id`` [1].
    dropped_bad_time : int
        Rows dropped for a missing or non-finite ``time`` [1].
    unparseable : dict[str, int]
        Per column, cells that held text that is not a number (set to NaN); columns
        without any are left out.
    reordered : int
        Rows that were out of time order per vehicle within their file [1].
    notes : tuple[str, ...]
        Human-readable remarks (missing optional columns, skipped lines, ...).
    """

    files: tuple[FileReport, ...] = ()
    rows_read: int = 0
    rows_kept: int = 0
    dropped_duplicates: int = 0
    conflicting_duplicates: int = 0
    dropped_no_vehicle: int = 0
    dropped_bad_time: int = 0
    unparseable: dict[str, int] = field(default_factory=dict)
    reordered: int = 0
    notes: tuple[str, ...] = ()

    def to_lines(self) -> list[str]:
        """The report as lines for printing, most important first."""
        lines = [
            f"read {self.rows_read} rows from {len(self.files)} file(s); kept {self.rows_kept}"
        ]
        counts = [
            ("exact duplicates dropped", self.dropped_duplicates),
            ("conflicting duplicates dropped (first kept)", self.conflicting_duplicates),
            ("rows without vehicle_id dropped", self.dropped_no_vehicle),
            ("rows with missing or non-finite time dropped", self.dropped_bad_time),
            ("rows out of time order per vehicle (sorted)", self.reordered),
        ]
        lines.extend(f"  {label}: {n}" for label, n in counts if n)
        if self.unparseable:
            cells = ", ".join(f"{c} {n}" for c, n in self.unparseable.items())
            lines.append(f"  unparseable values set to NaN: {cells}")
        lines.extend(f"  note: {note}" for note in self.notes)
        return lines

    def to_dict(self) -> dict[str, Any]:
        """The report as a plain dict (JSON-ready)."""
        return {
            "files": [f.to_dict() for f in self.files],
            "rows_read": self.rows_read,
            "rows_kept": self.rows_kept,
            "dropped_duplicates": self.dropped_duplicates,
            "conflicting_duplicates": self.conflicting_duplicates,
            "dropped_no_vehicle": self.dropped_no_vehicle,
            "dropped_bad_time": self.dropped_bad_time,
            "unparseable": dict(self.unparseable),
            "reordered": self.reordered,
            "notes": list(self.notes),
        }


# --------------------------------------------------------------------------- the table


@dataclass(frozen=True, eq=False)
class TelemetryTable:
    """Telemetry of any number of vehicles, sorted by time, with what was done to it.

    Attributes
    ----------
    frame : pandas.DataFrame
        Every contract column in contract order; float64 numeric columns, object columns
        of Python ``str`` for ``vehicle_id`` and ``route_id``. Rows are sorted stably by
        ``time`` (equal times keep the input order); index 0..n-1.
    present : frozenset[str]
        Contract columns that appeared in at least one input file. A column not in it is
        all NaN (or ``""``) because it was never measured, not because of dropouts.
    report : ReadReport
        Counts of the read that produced the rows (kept as is by :meth:`select` and
        :meth:`split_by_day`; summed by :meth:`concat`).
    """

    frame: pd.DataFrame
    present: frozenset[str]
    report: ReadReport

    def __post_init__(self) -> None:
        if tuple(self.frame.columns) != NAMES:
            raise ValueError(
                "TelemetryTable.frame must have exactly the contract columns in order: "
                + ", ".join(NAMES)
            )
        unknown = set(self.present) - set(NAMES)
        if unknown:
            raise ValueError(f"present holds non-contract columns: {', '.join(sorted(unknown))}")

    def __len__(self) -> int:
        return len(self.frame)

    @property
    def has_drivetrain(self) -> bool:
        """Whether the drive-train columns (``drive_voltage``, ``drive_current``) were read."""
        return all(c in self.present for c in DRIVETRAIN)

    def vehicles(self) -> list[str]:
        """The vehicle ids in the table, sorted."""
        import pandas as pd

        return sorted(pd.unique(self.frame["vehicle_id"]).tolist())

    def select(self, mask: Any = None, *, vehicles: Iterable[str] | None = None) -> TelemetryTable:
        """Rows where ``mask`` is true and (if given) the vehicle is one of ``vehicles``.

        Parameters
        ----------
        mask : array-like of bool, optional
            Shape (n_rows,), indexed by row of :attr:`frame`.
        vehicles : iterable of str, optional
            Vehicle ids to keep.

        Returns
        -------
        TelemetryTable
            The selected rows in their order, same ``present`` and ``report``.
        """
        keep = np.ones(len(self.frame), dtype=bool)
        if mask is not None:
            m = np.asarray(mask)
            if m.dtype != np.bool_ or m.shape != keep.shape:
                raise ValueError(
                    f"mask must be booleans of shape ({len(self.frame)},), got "
                    f"{m.dtype} of shape {m.shape}"
                )
            keep &= m
        if vehicles is not None:
            if isinstance(vehicles, str):
                vehicles = [vehicles]
            keep &= self.frame["vehicle_id"].isin(list(vehicles)).to_numpy()
        frame = self.frame.loc[keep].reset_index(drop=True)
        return TelemetryTable(frame, self.present, self.report)

    def split_by_day(self, utc_offset_h: float = 0.0) -> dict[str, TelemetryTable]:
        """Split into days of ``time`` taken as UNIX epoch seconds.

        Parameters
        ----------
        utc_offset_h : float
            Offset of the local day from UTC (e.g. 2 for CEST) [h].

        Returns
        -------
        dict[str, TelemetryTable]
            ISO date (``YYYY-MM-DD``) -> that day's rows, in date order.
        """
        if not np.isfinite(utc_offset_h) or abs(utc_offset_h) > 24:
            raise ValueError(f"utc_offset_h must be within -24..24 hours, got {utc_offset_h}")
        t = self.frame["time"].to_numpy() + float(utc_offset_h) * 3600.0
        day = np.floor(t / _SECONDS_PER_DAY).astype(np.int64)
        epoch = dt.date(1970, 1, 1)
        out: dict[str, TelemetryTable] = {}
        for d in np.unique(day):
            key = (epoch + dt.timedelta(days=int(d))).isoformat()
            out[key] = self.select(day == d)
        return out

    @classmethod
    def concat(cls, tables: Iterable[TelemetryTable]) -> TelemetryTable:
        """Join tables: rows sorted stably by time (earlier tables first), duplicates dropped.

        The report sums the tables' reports and adds the duplicates found across tables.
        """
        import pandas as pd

        tables = list(tables)
        if not tables:
            return cls(_empty_frame(), frozenset(), ReadReport())
        frame = pd.concat([t.frame for t in tables], ignore_index=True)
        frame, counts = _finalize(frame)
        reports = [t.report for t in tables]
        unparseable: dict[str, int] = {}
        for r in reports:
            for c, n in r.unparseable.items():
                unparseable[c] = unparseable.get(c, 0) + n
        report = ReadReport(
            files=tuple(f for r in reports for f in r.files),
            rows_read=sum(r.rows_read for r in reports),
            rows_kept=len(frame),
            dropped_duplicates=sum(r.dropped_duplicates for r in reports)
            + counts["dropped_duplicates"],
            conflicting_duplicates=sum(r.conflicting_duplicates for r in reports)
            + counts["conflicting_duplicates"],
            dropped_no_vehicle=sum(r.dropped_no_vehicle for r in reports)
            + counts["dropped_no_vehicle"],
            dropped_bad_time=sum(r.dropped_bad_time for r in reports) + counts["dropped_bad_time"],
            unparseable=unparseable,
            reordered=sum(r.reordered for r in reports),
            notes=tuple(n for r in reports for n in r.notes),
        )
        present = frozenset().union(*(t.present for t in tables))
        return cls(frame, present, report)


@dataclass(frozen=True, eq=False)
class ArrowTelemetry:
    """A time-ordered chunk of telemetry as a pyarrow Table, for columnar consumers.

    The rows and values of the :class:`TelemetryTable` the same read gives, without a
    pandas frame (the batch path reads the columns straight into numpy).

    Attributes
    ----------
    table : pyarrow.Table
        Every contract column in contract order (:data:`ARROW_SCHEMA`: float64 numeric
        columns, string text columns, stripped, missing ``""``); rows sorted stably by time.
    present : frozenset[str]
        Contract columns that appeared in at least one input file.
    report : ReadReport
        Counts of the read that produced the rows.
    """

    table: pa.Table
    present: frozenset[str]
    report: ReadReport

    def __len__(self) -> int:
        return int(self.table.num_rows)

    @property
    def has_drivetrain(self) -> bool:
        """Whether the drive-train columns (``drive_voltage``, ``drive_current``) were read."""
        return all(c in self.present for c in DRIVETRAIN)

    def to_table(self) -> TelemetryTable:
        """The same rows as a :class:`TelemetryTable` (pandas)."""
        return TelemetryTable(frame_from_arrow(self.table), self.present, self.report)


# --------------------------------------------------------------------------- reading


@dataclass
class _Part:
    """One file's rows, converted, with its counts."""

    frame: pd.DataFrame
    present: frozenset[str]
    report: FileReport
    unparseable: dict[str, int]
    notes: list[str]


def read_telemetry(paths: Sequence[str | Path], *, progress: bool = False) -> TelemetryTable:
    """Read telemetry files into one table sorted by time.

    Parameters
    ----------
    paths : sequence of str or Path
        Files ending ``.csv``, ``.csv.gz`` or ``.parquet``, each with a header naming the
        contract columns (CONTRACT.md); extra columns are ignored. Any number of vehicles
        and days per file.
    progress : bool
        Print one line per file to stderr.

    Returns
    -------
    TelemetryTable
        The rows of all files; see the module docstring for what is converted and dropped.

    Raises
    ------
    TelemetryError
        No files; a file that is missing, empty, unreadable, of unknown format, or lacks a
        required column.
    """
    import pandas as pd

    if isinstance(paths, str | Path):
        paths = [paths]
    paths = list(paths)
    if not paths:
        raise TelemetryError(
            "no telemetry files given; pass one or more .csv, .csv.gz or .parquet files"
        )
    parts: list[_Part] = []
    for i, p in enumerate(paths, start=1):
        if progress:
            print(f"reading telemetry {i}/{len(paths)}: {p}", file=sys.stderr, flush=True)
        parts.append(_read_file(Path(p), str(p)))
        if progress:
            print(f"  {parts[-1].report.rows} rows", file=sys.stderr, flush=True)

    frame = pd.concat([part.frame for part in parts], ignore_index=True)
    frame, counts = _finalize(frame)

    present = frozenset().union(*(part.present for part in parts))
    unparseable: dict[str, int] = {}
    for part in parts:
        for c, n in part.unparseable.items():
            unparseable[c] = unparseable.get(c, 0) + n
    unparseable = {c: unparseable[c] for c in NAMES if c in unparseable}
    notes = [n for part in parts for n in part.notes]
    if not any(c in present for c in DRIVETRAIN):
        notes.append(
            "no drive-train columns (drive_voltage, drive_current) in any file: "
            "no split into drive-train and auxiliary energy"
        )
    report = ReadReport(
        files=tuple(part.report for part in parts),
        rows_read=sum(part.report.rows for part in parts),
        rows_kept=len(frame),
        unparseable=unparseable,
        reordered=sum(part.report.reordered for part in parts),
        notes=tuple(notes),
        **counts,
    )
    return TelemetryTable(frame, present, report)


def _suffix(path: Path) -> str:
    name = path.name.lower()
    for suffix in (".csv.gz", ".csv", ".parquet"):
        if name.endswith(suffix):
            return suffix
    raise TelemetryError(
        f"telemetry file {path}: unknown format {''.join(path.suffixes) or '(no suffix)'!r}; "
        "use a .csv, .csv.gz or .parquet file"
    )


def _read_file(path: Path, label: str) -> _Part:
    suffix = _suffix(path)
    if not path.is_file():
        what = "is a directory" if path.is_dir() else "does not exist"
        raise TelemetryError(f"telemetry file {label} {what}; check the path")
    if path.stat().st_size == 0:
        raise TelemetryError(
            f"telemetry file {label} is empty; expected a header row naming at least "
            + ", ".join(REQUIRED)
        )
    if suffix == ".parquet":
        return _read_parquet(path, label)
    return _read_csv(path, label, gz=suffix == ".csv.gz")


def _check_header(label: str, names: list[str]) -> list[str]:
    """The contract columns in ``names``; raise when a required one is missing or doubled."""
    missing = [c for c in REQUIRED if c not in names]
    if missing:
        raise TelemetryError(
            f"telemetry file {label} lacks required columns: {', '.join(missing)}; "
            f"required: {', '.join(REQUIRED)}"
        )
    doubled = sorted({c for c in names if c in NAMES and names.count(c) > 1})
    if doubled:
        raise TelemetryError(
            f"telemetry file {label} names columns more than once: {', '.join(doubled)}; "
            "keep one column of each name"
        )
    return [c for c in NAMES if c in names]


#: Leading bytes of file formats a ``.csv`` name may hide -> (what it is, what to do).
_MAGIC: tuple[tuple[bytes, str, str], ...] = (
    (b"\x1f\x8b", "gzip-compressed", "name it .csv.gz"),
    (b"PAR1", "a Parquet file", "name it .parquet"),
    (b"PK\x03\x04", "a zip archive", "unpack it and pass the CSV files inside"),
    (b"SQLite format 3\x00", "a SQLite database", "export its telemetry to CSV first"),
)


def _read_header(path: Path, label: str, gz: bool) -> list[str]:
    try:
        opener = gzip.open if gz else open
        with opener(path, "rb") as fh:
            first = fh.readline(_HEADER_BYTES)
    except (OSError, EOFError) as exc:
        raise TelemetryError(
            f"telemetry file {label} cannot be read ({exc}); check that it is a "
            f"{'gzipped ' if gz else ''}CSV file"
        ) from exc
    for magic, what, todo in _MAGIC:
        if first.startswith(magic):
            # a CSV named file that is another format: pyarrow would parse its bytes as
            # text (a gzip stream once crashed the header parse with a traceback)
            raise TelemetryError(
                f"telemetry file {label} is {what}, not {'gzipped ' if gz else ''}CSV text; {todo}"
            )
    text = first.decode("utf-8-sig", errors="replace").strip("\r\n")
    if not text.strip():
        raise TelemetryError(
            f"telemetry file {label} has no header row; expected a first line naming at "
            "least " + ", ".join(REQUIRED)
        )
    try:
        names = next(csv.reader([text]))
    except csv.Error as exc:
        raise TelemetryError(
            f"telemetry file {label}: its first line is not a CSV header ({exc}); expected "
            "a line naming at least " + ", ".join(REQUIRED)
        ) from None
    return [n.strip() for n in names]


def _unique_names(names: list[str]) -> list[str]:
    """Header names made unique (extra columns only; contract doubles are rejected)."""
    seen: dict[str, int] = {}
    out = []
    for n in names:
        k = seen.get(n, 0)
        seen[n] = k + 1
        out.append(n if k == 0 else f"{n}\x00{k}")
    return out


def _read_csv(path: Path, label: str, gz: bool) -> _Part:
    from busenergy.telemetry.leafspy import is_leafspy, read_leafspy

    names = _read_header(path, label, gz)
    if is_leafspy(names):
        columns = read_leafspy(path)
        n_rows = len(columns["time"])
        note = f"{label}: a LeafSpy export, converted (busenergy.telemetry.leafspy)"
        return _to_part(label, columns, n_rows, list(columns), "leafspy", [note])
    wanted = _check_header(label, names)
    notes: list[str] = []
    bad_lines: list[int] = []

    def skip_bad_row(row: Any) -> str:
        bad_lines.append(1)
        return "skip"

    engine = "pyarrow"
    try:
        table = pacsv.read_csv(
            path,
            read_options=pacsv.ReadOptions(column_names=_unique_names(names), skip_rows=1),
            parse_options=pacsv.ParseOptions(invalid_row_handler=skip_bad_row),
            convert_options=pacsv.ConvertOptions(
                include_columns=wanted,
                column_types={c: pa.string() for c in wanted if c in TEXT_COLUMNS},
                strings_can_be_null=False,
                quoted_strings_can_be_null=False,
            ),
        )
        columns = {c: table.column(c) for c in wanted}
        n_rows = table.num_rows
    except (pa.ArrowInvalid, UnicodeDecodeError) as exc:
        engine = "c"
        bad_lines.clear()
        columns, n_rows = _read_csv_c(path, label, names, wanted, exc)
        notes.append(f"{label}: pyarrow could not parse it ({exc}); read with the C engine")
    except (OSError, EOFError) as exc:
        raise TelemetryError(
            f"telemetry file {label} cannot be read ({exc}); check that it is a "
            f"{'gzipped ' if gz else ''}CSV file"
        ) from exc
    if bad_lines:
        notes.append(f"{label}: skipped {len(bad_lines)} malformed line(s) (wrong field count)")
    return _to_part(label, columns, n_rows, wanted, engine, notes)


def c_engine_options(names: list[str], wanted: list[str]) -> dict[str, Any]:
    """``pandas.read_csv`` options of the C-engine fallback for files pyarrow cannot decode
    (the whole-file reader and the stream's block reader share them)."""
    return {
        "engine": "c",
        "header": 0,
        "names": _unique_names(names),
        "usecols": wanted,
        "dtype": {c: str for c in wanted if c in TEXT_COLUMNS},
        "keep_default_na": False,
        "na_values": {c: sorted(NULL_TOKENS) for c in wanted if c not in TEXT_COLUMNS},
        "encoding": "utf-8-sig",
        "encoding_errors": "replace",
        "on_bad_lines": "skip",
        "compression": "infer",
    }


def _read_csv_c(
    path: Path, label: str, names: list[str], wanted: list[str], cause: Exception
) -> tuple[dict[str, Any], int]:
    import pandas as pd

    try:
        df = pd.read_csv(path, **c_engine_options(names, wanted), low_memory=False)
    except (ValueError, OSError, EOFError, pd.errors.ParserError) as exc:
        raise TelemetryError(
            f"telemetry file {label} cannot be parsed as CSV ({exc}; pyarrow: {cause}); "
            "check that it is a comma-separated file with a header row"
        ) from exc
    columns: dict[str, Any] = {}
    for c in wanted:
        col = df[c]
        if c in TEXT_COLUMNS or not pd.api.types.is_numeric_dtype(col.dtype):
            columns[c] = col.astype(object).fillna("").to_numpy(dtype=object)
        else:
            columns[c] = col.to_numpy(dtype=np.float64, na_value=np.nan)
    return columns, len(df)


def _read_parquet(path: Path, label: str) -> _Part:
    try:
        names = [str(n).strip() for n in pq.ParquetFile(path).schema_arrow.names]
    except (pa.ArrowException, OSError) as exc:
        raise TelemetryError(
            f"telemetry file {label} cannot be read as Parquet ({exc}); check the file"
        ) from exc
    wanted = _check_header(label, names)
    try:
        table = pq.read_table(path, columns=wanted)
    except (pa.ArrowException, OSError) as exc:
        raise TelemetryError(
            f"telemetry file {label} cannot be read as Parquet ({exc}); check the file"
        ) from exc
    columns = {c: table.column(c) for c in wanted}
    notes: list[str] = []
    time_type = table.schema.field(wanted.index("time")).type
    if pa.types.is_float16(time_type) or pa.types.is_float32(time_type):
        t = _to_float(columns["time"])[0]
        t = t[np.isfinite(t)]
        note = narrow_time_note(label, time_type, float(np.abs(t).max()) if len(t) else 0.0)
        if note:
            notes.append(note)
    return _to_part(label, columns, table.num_rows, wanted, "parquet", notes)


def _to_part(
    label: str,
    columns: dict[str, Any],
    n_rows: int,
    wanted: list[str],
    engine: str,
    notes: list[str],
) -> _Part:
    """Convert one file's columns (arrow or numpy object arrays) to the contract frame."""
    frame, unparseable, examples = _convert(columns, n_rows)
    for name, n_bad in unparseable.items():
        notes.append(
            f"{label}: {n_bad} value(s) in {name} are not numbers "
            f"(e.g. {examples[name]!r}); set to NaN"
        )
    missing = tuple(c for c in OPTIONAL if c not in wanted)
    if missing:
        notes.append(f"{label} lacks optional columns: {', '.join(missing)}")
    if n_rows == 0:
        notes.append(f"{label} has a header but no rows")
    reordered = _count_reordered(frame)
    if reordered:
        notes.append(f"{label}: {reordered} row(s) out of time order per vehicle; sorted")
    t = frame["time"].to_numpy()
    usable = np.isfinite(t) & (frame["vehicle_id"] != "").to_numpy()
    note = time_unit_note(label, float(t[usable].max()) if usable.any() else -math.inf)
    if note:
        notes.append(note)
    report = FileReport(label, n_rows, missing, reordered, engine)
    return _Part(frame, frozenset(wanted), report, unparseable, notes)


def _convert(
    columns: dict[str, Any], n_rows: int
) -> tuple[pd.DataFrame, dict[str, int], dict[str, str]]:
    """Columns (arrow or numpy arrays) as the contract frame; unparseable counts, examples."""
    import pandas as pd

    data: dict[str, pd.Series] = {}
    unparseable: dict[str, int] = {}
    examples: dict[str, str] = {}
    for name in NAMES:
        if name not in columns:
            if name in TEXT_COLUMNS:
                data[name] = pd.Series(np.full(n_rows, "", dtype=object), dtype=object)
            else:
                data[name] = pd.Series(np.full(n_rows, np.nan), dtype=np.float64)
            continue
        values = columns[name]
        if name in TEXT_COLUMNS:
            data[name] = pd.Series(_to_text(values), dtype=object)
        else:
            floats, n_bad, example = (_time_to_float if name == "time" else _to_float)(values)
            data[name] = pd.Series(floats, dtype=np.float64)
            if n_bad:
                unparseable[name] = n_bad
                examples[name] = example
    return pd.DataFrame(data, columns=list(NAMES)), unparseable, examples


def arrow_numbers(values: Any, dtype: Any = np.float64) -> Any:
    """A numeric Arrow array (or chunked array) of ``dtype`` as a numpy array, nulls as NaN.

    Read from the Arrow buffers (zero-copy without nulls; read-only then): pyarrow's own
    ``to_numpy`` goes through its pandas conversion, which imports pandas
    (:mod:`busenergy.telemetry.arrow_only`).
    """
    arr = values.combine_chunks() if isinstance(values, pa.ChunkedArray) else values
    n = len(arr)
    width = np.dtype(dtype).itemsize
    if n == 0:
        return np.zeros(0, dtype=dtype)
    if arr.type.bit_width != 8 * width:
        raise TypeError(f"arrow_numbers: {arr.type} is not {np.dtype(dtype)}")
    validity, data = arr.buffers()[:2]
    if data is None:  # all null
        return np.full(n, np.nan)
    out = np.frombuffer(data, dtype=dtype, count=n, offset=arr.offset * width)
    if arr.null_count:
        bits = np.unpackbits(np.frombuffer(validity, dtype=np.uint8), bitorder="little")
        out = out.astype(np.float64)
        out[bits[arr.offset : arr.offset + n] == 0] = np.nan
    return out


def arrow_codes(values: Any) -> tuple[npt.NDArray[np.int64], list[str]]:
    """A string Arrow column as (codes, distinct values), in order of first appearance
    (as ``pandas.factorize`` numbers them); nulls must have been filled."""
    arr = values.combine_chunks() if isinstance(values, pa.ChunkedArray) else values
    if len(arr) and not arr.null_count and pa.types.is_string(arr.type):
        # one value in every row (a bus's own rows, one route): a comparison per row, not
        # a hash per row (a quarter of the time)
        first = arr[0]
        if first.equals(arr[-1]) and pc.all(pc.equal(arr, first)).as_py():
            return np.zeros(len(arr), dtype=np.int64), [str(first.as_py())]
    enc = pc.dictionary_encode(arr)
    codes = arrow_numbers(enc.indices, np.int32).astype(np.int64)
    return codes, [str(v) for v in enc.dictionary.to_pylist()]


def _is_empty(values: Any) -> npt.NDArray[np.bool_]:
    """Per row of a string Arrow column: whether it is ``""``."""
    arr = values.combine_chunks() if isinstance(values, pa.ChunkedArray) else values
    # a comparison per row, not a hash per row (as arrow_codes); a null is not ""
    hit = pc.equal(arr, pa.scalar("", arr.type)).fill_null(False).cast(pa.uint8())
    empty: npt.NDArray[np.bool_] = arrow_numbers(hit, np.uint8).astype(bool)
    return empty


def _convert_arrow(
    columns: dict[str, Any], n_rows: int
) -> tuple[pa.Table, dict[str, int], dict[str, str]]:
    """Columns (arrow or numpy arrays) as a contract table (no pandas on the Arrow path).

    The same values as :func:`_convert`: float64 numeric columns, stripped text columns
    (missing -> ``""``), every contract column in order; unparseable counts, examples.
    """
    arrays: list[pa.Array] = []
    unparseable: dict[str, int] = {}
    examples: dict[str, str] = {}
    for name in NAMES:
        if name not in columns:
            if name in TEXT_COLUMNS:
                arrays.append(pa.repeat(pa.scalar("", pa.string()), n_rows))
            else:
                arrays.append(pa.array(np.full(n_rows, np.nan)))
            continue
        values = columns[name]
        if name in TEXT_COLUMNS:
            arrays.append(_text_arrow(values))
        else:
            floats, n_bad, example = (_time_to_float if name == "time" else _to_float)(values)
            arrays.append(pa.array(floats))
            if n_bad:
                unparseable[name] = n_bad
                examples[name] = example
    return pa.Table.from_arrays(arrays, schema=ARROW_SCHEMA), unparseable, examples


def _text_arrow(values: Any) -> pa.Array:
    """Text cells as an Arrow string array, stripped, missing -> "" (as :func:`_to_text`)."""
    if isinstance(values, pa.ChunkedArray | pa.Array):
        if isinstance(values, pa.ChunkedArray):
            values = values.combine_chunks()
        if pa.types.is_dictionary(values.type):
            if pa.types.is_string(values.type.value_type):
                # strip the few distinct values, then spread them over the rows: the same
                # strings as casting first and stripping every row (a Parquet file's text
                # columns are dictionary encoded: a day of 10 Hz rows, a handful of ids)
                spread: pa.Array = pc.take(
                    pc.utf8_trim_whitespace(values.dictionary), values.indices
                ).fill_null("")
                return spread
            values = values.cast(values.type.value_type)
        if not pa.types.is_string(values.type):
            try:
                values = values.cast(pa.string())
            except pa.ArrowException:
                values = pa.array(
                    [None if v is None else str(v) for v in values.to_pylist()], pa.string()
                )
        out: pa.Array = pc.utf8_trim_whitespace(values).fill_null("")
        return out
    return pa.array(_to_text(values), pa.string())


#: Arrow schema of a contract table: float64 numeric columns, string text columns.
ARROW_SCHEMA = pa.schema([(c, pa.string() if c in TEXT_COLUMNS else pa.float64()) for c in NAMES])


def _float_keys(values: FloatArray) -> npt.NDArray[np.int64]:
    """Float64 values as int64 keys equal exactly when pandas' ``duplicated`` finds the
    values equal (-0.0 == 0.0, every NaN equal to every NaN)."""
    keys = (values + 0.0).view(np.int64).copy()
    keys[np.isnan(values)] = np.int64(0x7FF8000000000000)
    return keys


def _finalize_arrow(table: pa.Table) -> tuple[pa.Table, dict[str, int]]:
    """:func:`_finalize` on a contract Arrow table (no pandas): the same rows, same counts.

    Rows without vehicle or time are dropped, the rest sorted stably by time; of the rows
    with the same vehicle and time the first is kept, counted as exact duplicates (all
    values equal to an earlier row's) or conflicting ones.
    """
    vid = table.column("vehicle_id")
    t_all = arrow_numbers(table.column("time"))
    no_vehicle = _is_empty(vid)
    bad_time = ~np.isfinite(t_all) & ~no_vehicle
    keep = ~(no_vehicle | bad_time)
    idx = np.flatnonzero(keep)
    idx = idx[np.argsort(t_all[idx], kind="stable")]
    n_exact = n_conflict = 0
    n = len(idx)
    if n > 1:
        t = t_all[idx]
        codes = arrow_codes(vid)[0][idx]
        # rows by (vehicle, time, position): a row equal in both to the one before it is a
        # duplicate of an earlier row (the first of a run is kept)
        by_key = np.lexsort((np.arange(n), t, codes))
        same = (codes[by_key][1:] == codes[by_key][:-1]) & (t[by_key][1:] == t[by_key][:-1])
        if same.any():
            dup = np.zeros(n, dtype=bool)
            dup[by_key[1:][same]] = True
            involved = np.zeros(n, dtype=bool)
            involved[by_key[1:][same]] = True
            involved[by_key[:-1][same]] = True
            rows = idx[involved]
            keys = []
            for name in NAMES:
                col = table.column(name)
                if name in TEXT_COLUMNS:
                    keys.append(arrow_codes(col)[0][rows])
                else:
                    keys.append(_float_keys(arrow_numbers(col)[rows]))
            distinct = len(np.unique(np.column_stack(keys), axis=0))
            n_exact = int(involved.sum()) - distinct
            n_conflict = int(dup.sum()) - n_exact
            idx = idx[~dup]
    counts = {
        "dropped_duplicates": n_exact,
        "conflicting_duplicates": n_conflict,
        "dropped_no_vehicle": int(no_vehicle.sum()),
        "dropped_bad_time": int(bad_time.sum()),
    }
    if len(idx) == table.num_rows and np.array_equal(idx, np.arange(len(idx))):
        return table, counts
    return table.take(pa.array(idx)), counts


def frame_from_arrow(table: pa.Table) -> pd.DataFrame:
    """A contract Arrow table as the contract frame (float64, object columns of ``str``)."""
    import pandas as pd

    data: dict[str, pd.Series] = {}
    for name in NAMES:
        col = table.column(name)
        if name in TEXT_COLUMNS:
            text = col.to_numpy(zero_copy_only=False).astype(object)
            data[name] = pd.Series(text, dtype=object)
        else:
            data[name] = pd.Series(np.asarray(col.to_numpy(), dtype=np.float64), dtype=np.float64)
    return pd.DataFrame(data, columns=list(NAMES))


def _to_text(values: Any) -> ObjectArray:
    """Text cells as Python str, stripped, missing -> ""."""
    if isinstance(values, pa.ChunkedArray | pa.Array):
        if pa.types.is_dictionary(values.type):
            values = values.cast(values.type.value_type)
        if not (pa.types.is_string(values.type) or pa.types.is_large_string(values.type)):
            try:
                values = values.cast(pa.string())
            except pa.ArrowException:
                values = pa.array([None if v is None else str(v) for v in values.to_pylist()])
        values = pc.utf8_trim_whitespace(values).fill_null("")
        out: ObjectArray = values.to_numpy(zero_copy_only=False).astype(object)
        return out
    import pandas as pd

    s = pd.Series(values, dtype=object).fillna("").astype(str).str.strip()
    text: ObjectArray = s.to_numpy(dtype=object)
    return text


def _to_float(values: Any) -> tuple[FloatArray, int, str]:
    """Numeric cells as float64; returns (values, unparseable count, an unparseable cell)."""
    if isinstance(values, pa.ChunkedArray | pa.Array):
        typ = values.type
        if pa.types.is_dictionary(typ):
            values = values.cast(typ.value_type)
            typ = values.type
        if (
            pa.types.is_integer(typ)
            or pa.types.is_floating(typ)
            or pa.types.is_null(typ)
            or pa.types.is_decimal(typ)
        ):
            return arrow_numbers(values.cast(pa.float64())), 0, ""
        if pa.types.is_timestamp(typ) or pa.types.is_date(typ) or pa.types.is_duration(typ):
            return _time_seconds(values), 0, ""
        try:
            values = values.cast(pa.string())
        except pa.ArrowException:
            n = len(values) - values.null_count
            return np.full(len(values), np.nan), n, f"<{typ}>"
        import pandas as pd

        text = pd.Series(values.to_numpy(zero_copy_only=False), dtype=object).fillna("")
    elif isinstance(values, np.ndarray) and values.dtype.kind in "fiub":
        return values.astype(np.float64), 0, ""
    else:
        import pandas as pd

        text = pd.Series(values, dtype=object).fillna("")
    num = pd.to_numeric(text, errors="coerce").to_numpy(dtype=np.float64, na_value=np.nan)
    nan = np.isnan(num)
    if not nan.any():
        return num, 0, ""
    cells = text[nan].astype(str).str.strip()
    bad = ~cells.isin(NULL_TOKENS)
    n_bad = int(bad.sum())
    example = str(cells[bad].iloc[0]) if n_bad else ""
    return num, n_bad, example


def _time_to_float(values: Any) -> tuple[FloatArray, int, str]:
    """The ``time`` column as seconds: :func:`_to_float`, and ISO 8601 text read as UNIX epoch
    seconds (``2026-01-12T05:00:00.25``, with ``Z`` or ``+01:00``; a time without an offset
    is taken as UTC, as a Parquet timestamp without a time zone is). Telematics exports
    often write time so; every such row was dropped as "time not a number" (bad-input
    sweep). Returns (seconds, cells neither a number nor a time, one of them)."""
    seconds, n_bad, example = _to_float(values)
    if not n_bad:
        return seconds, 0, ""
    import pandas as pd

    if isinstance(values, pa.ChunkedArray | pa.Array):
        values = values.cast(pa.string()).to_numpy(zero_copy_only=False)
    text = pd.Series(values, dtype=object).fillna("").astype(str).str.strip()
    failed = np.isnan(seconds)
    when = pd.to_datetime(text[failed], format="ISO8601", utc=True, errors="coerce")
    parsed = when.notna().to_numpy()
    if not parsed.any():
        return seconds, n_bad, example
    instants = pa.array(when[parsed])  # timestamp[unit, tz=UTC]: seconds as the Parquet path
    seconds = seconds.copy()
    seconds[np.flatnonzero(failed)[parsed]] = _time_seconds(instants)
    left = text[np.isnan(seconds)]
    left = left[~left.isin(NULL_TOKENS)]
    return seconds, len(left), str(left.iloc[0]) if len(left) else ""


#: Largest ``time`` read as seconds without a note: 1e11 s after any origin is over 3000
#: years, while UNIX milliseconds now are about 1.7e12 [s].
MAX_PLAUSIBLE_TIME_S = 1e11


def time_unit_note(label: str, max_time_s: float) -> str | None:
    """A note when a file's largest ``time`` is too large to be seconds (milliseconds or
    microseconds since the epoch, most likely): the engine would see samples 100 s apart
    and abandon every trip, without a word on why (found by the bad-input sweep)."""
    if not max_time_s > MAX_PLAUSIBLE_TIME_S:
        return None
    return (
        f"{label}: time goes up to {max_time_s:.6g}, which is not seconds (over 3000 years); "
        "it looks like milliseconds or microseconds: write time in seconds (divide by 1000 "
        "or 1e6)"
    )


def narrow_time_note(label: str, time_type: Any, max_time_s: float) -> str | None:
    """A note when a Parquet file's ``time`` is a 16 or 32 bit float too coarse for its
    values: float32 epoch seconds are 128 s apart, so the samples of two minutes share
    one time and all but the first are dropped as conflicting duplicates (the reader
    counted them without saying why)."""
    if not (pa.types.is_float16(time_type) or pa.types.is_float32(time_type)):
        return None
    if not (math.isfinite(max_time_s) and abs(max_time_s) > 2.0**20):  # step > 0.06 s
        return None
    step_s = float(np.spacing(np.float32(abs(max_time_s))))
    return (
        f"{label}: time is stored as {time_type} (about 7 digits): near {max_time_s:.6g} s "
        f"its values are {step_s:g} s apart, so samples share a time and are dropped as "
        "duplicates; store time as float64 or int64"
    )


#: Seconds per tick of an Arrow time unit.
_TICK_S: dict[str, float] = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}


def _time_seconds(values: Any) -> FloatArray:
    """An Arrow timestamp, date or duration column as seconds: timestamps and dates since
    the UNIX epoch (a timestamp without a time zone read as UTC), durations as they are;
    nulls NaN. A Parquet file's ``time`` is often stored so (pandas' datetime64); read as
    text it would be NaN in every row and every row dropped [s]."""
    typ = values.type
    if pa.types.is_date(typ):
        days = arrow_numbers(values.cast(pa.date32()).cast(pa.int32()), np.int32)
        out: FloatArray = np.asarray(days, dtype=np.float64) * _SECONDS_PER_DAY
        return out
    if pa.types.is_timestamp(typ) and typ.tz is not None:
        values = values.cast(pa.timestamp(typ.unit))  # the stored UTC instants
    ticks = arrow_numbers(values.cast(pa.int64()), np.int64)
    ticks = np.asarray(ticks)
    scale = _TICK_S[typ.unit]
    if ticks.dtype == np.int64:
        # whole seconds and the rest apart: exact to the tick for any epoch time
        per_s = int(round(1.0 / scale))
        whole, rest = np.divmod(ticks, per_s)
        return whole.astype(np.float64) + rest.astype(np.float64) * scale
    out = ticks.astype(np.float64) * scale  # with nulls: floats, NaN where null
    return out


def _count_reordered(frame: pd.DataFrame) -> int:
    """Rows whose time is below the running maximum of earlier rows of the same vehicle."""
    import pandas as pd

    t = frame["time"]
    ok = np.isfinite(t.to_numpy()) & (frame["vehicle_id"] != "").to_numpy()
    if ok.sum() < 2:
        return 0
    t = t[ok]
    vid = frame["vehicle_id"][ok]
    if t.is_monotonic_increasing:
        return 0
    codes = pd.factorize(vid)[0]
    running = t.groupby(codes, sort=False).cummax()
    previous = running.groupby(codes, sort=False).shift(1)
    return int((t < previous).sum())


def _empty_frame() -> pd.DataFrame:
    import pandas as pd

    data = {c: pd.Series([], dtype=object if c in TEXT_COLUMNS else np.float64) for c in NAMES}
    return pd.DataFrame(data, columns=list(NAMES))


def _finalize(frame: pd.DataFrame) -> tuple[pd.DataFrame, dict[str, int]]:
    """Drop rows without vehicle or time, sort stably by time, drop duplicates; count."""
    no_vehicle = (frame["vehicle_id"] == "").to_numpy()
    bad_time = ~np.isfinite(frame["time"].to_numpy()) & ~no_vehicle
    keep = ~(no_vehicle | bad_time)
    if not keep.all():
        frame = frame.loc[keep]
    order = np.argsort(frame["time"].to_numpy(), kind="stable")
    frame = frame.iloc[order].reset_index(drop=True)
    n_exact = n_conflict = 0
    key = ["vehicle_id", "time"]
    key_dup = frame.duplicated(key, keep="first").to_numpy()
    if key_dup.any():
        involved = frame.duplicated(key, keep=False).to_numpy()
        exact = np.zeros(len(frame), dtype=bool)
        exact[involved] = frame.loc[involved].duplicated(keep="first").to_numpy()
        n_exact = int(exact.sum())
        n_conflict = int(key_dup.sum()) - n_exact
        frame = frame.loc[~key_dup].reset_index(drop=True)
    counts = {
        "dropped_duplicates": n_exact,
        "conflicting_duplicates": n_conflict,
        "dropped_no_vehicle": int(no_vehicle.sum()),
        "dropped_bad_time": int(bad_time.sum()),
    }
    return frame, counts


# --------------------------------------------------------------------------- writing


def write_telemetry(frame: pd.DataFrame | TelemetryTable, path: str | Path) -> Path:
    """Write telemetry to CSV (``.csv``, ``.csv.gz``) or Parquet (``.parquet``), atomically.

    The data go to a temporary file next to ``path`` that is then renamed, so ``path`` is
    either the old file or the complete new one.

    Parameters
    ----------
    frame : pandas.DataFrame or TelemetryTable
        Rows to write, all columns, no index. A table writes only its ``present`` columns,
        so that reading the file back gives the same ``present``.
    path : str or Path
        Target file; its ending chooses the format.

    Returns
    -------
    Path
        The written file.
    """
    path = Path(path)
    suffix = _suffix(path)
    if isinstance(frame, TelemetryTable):
        frame = frame.frame[[c for c in NAMES if c in frame.present]]
    table = pa.Table.from_pandas(frame, preserve_index=False)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    try:
        if suffix == ".parquet":
            pq.write_table(table, tmp)
        else:
            sink: Any = (
                pa.CompressedOutputStream(str(tmp), "gzip")
                if suffix == ".csv.gz"
                else pa.OSFile(str(tmp), "wb")
            )
            with sink:
                pacsv.write_csv(table, sink)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


__all__ = [
    "ARROW_SCHEMA",
    "NULL_TOKENS",
    "SUFFIXES",
    "ArrowTelemetry",
    "FileReport",
    "ReadReport",
    "TelemetryTable",
    "read_telemetry",
    "write_telemetry",
]


def table_from_frame(frame: pd.DataFrame, label: str = "frame") -> TelemetryTable:
    """A :class:`TelemetryTable` from an in-memory frame with the contract columns.

    Converted, sorted and de-duplicated exactly like a file (the live service and the
    tests use it); ``present`` is the contract columns the frame has.

    Raises
    ------
    TelemetryError
        When required columns are missing (the message names them).
    """
    names = [str(c) for c in frame.columns]
    wanted = _check_header(label, names)
    columns = {
        c: frame[c].to_numpy(dtype=object) if frame[c].dtype == object else frame[c].to_numpy()
        for c in wanted
    }
    part = _to_part(label, columns, len(frame), wanted, "frame", [])
    out, counts = _finalize(part.frame)
    report = ReadReport(
        files=(part.report,),
        rows_read=len(frame),
        rows_kept=len(out),
        unparseable=dict(part.unparseable),
        reordered=part.report.reordered,
        notes=tuple(part.notes),
        **counts,
    )
    return TelemetryTable(out, part.present, report)
