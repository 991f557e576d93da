"""Writing the engine's predictions (an edge layer: the engine itself writes no files).

:class:`PredictionCsvWriter` streams batches of predictions
(:class:`busenergy.records.Prediction`) into a predictions CSV through
pyarrow's CSV writer, to a temporary file that replaces the target only on success.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pacsv

from busenergy.records import PREDICTION_COLUMNS, Prediction

_TEXT = {"vehicle_id", "route_id", "trip"}
_INT = {"checks"}
#: Decimals written: time to the millisecond, everything else to 6 decimals.
_DECIMALS = {"time": 3}

#: Arrow schema of the predictions CSV, in column order.
PREDICTION_SCHEMA = pa.schema(
    [
        (name, pa.string() if name in _TEXT else pa.int64() if name in _INT else pa.float64())
        for name in PREDICTION_COLUMNS
    ]
)


class PredictionCsvWriter:
    """Context manager: ``write(rows)`` appends batches; the file appears on clean exit.

    Parameters
    ----------
    path : Path
        The predictions CSV to write (replaced atomically).
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.tmp = self.path.with_name(self.path.name + ".tmp")
        self.rows = 0
        self._writer: Any = None

    def __enter__(self) -> PredictionCsvWriter:
        self._writer = pacsv.CSVWriter(str(self.tmp), PREDICTION_SCHEMA)
        return self

    def write(self, rows: Sequence[Prediction] | pa.RecordBatch) -> None:
        """Append predictions (one row each, PREDICTION_COLUMNS order), or a RecordBatch
        with :data:`PREDICTION_SCHEMA` (the batch engine's columnar output)."""
        if isinstance(rows, pa.RecordBatch):
            self._write_batch(rows)
            return
        if not rows:
            return
        columns = list(zip(*rows, strict=True))
        arrays = []
        for col, field in zip(columns, PREDICTION_SCHEMA, strict=True):
            arr = pa.array(col, type=field.type)
            if field.type == pa.float64():
                arr = pc.round(arr, ndigits=_DECIMALS.get(field.name, 6))
            arrays.append(arr)
        self._writer.write_batch(pa.record_batch(arrays, schema=PREDICTION_SCHEMA))
        self.rows += len(rows)

    def _write_batch(self, batch: pa.RecordBatch) -> None:
        if batch.num_rows == 0:
            return
        arrays = []
        for field in PREDICTION_SCHEMA:
            arr = batch.column(field.name)
            if field.type == pa.float64():
                arr = pc.round(arr, ndigits=_DECIMALS.get(field.name, 6))
            arrays.append(arr)
        self._writer.write_batch(pa.record_batch(arrays, schema=PREDICTION_SCHEMA))
        self.rows += batch.num_rows

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if self._writer is not None:
            self._writer.close()
        if exc_type is None:
            self.tmp.replace(self.path)
        else:
            self.tmp.unlink(missing_ok=True)
