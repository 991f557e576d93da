"""Telemetry: the contract's columns and units, readers and writers (CSV, Parquet).

- :mod:`busenergy.telemetry.columns`  the contract columns as data (:data:`COLUMNS`)
- :mod:`busenergy.telemetry.readers`  :func:`read_telemetry` -> :class:`TelemetryTable`,
  :func:`write_telemetry`, :func:`table_from_frame`
- :mod:`busenergy.telemetry.cleaning` :class:`SampleCleaner`, the per-sample cleaner

The readers (pandas, pyarrow) are imported on first use.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from busenergy.telemetry.cleaning import CleaningCounters, SampleCleaner
from busenergy.telemetry.columns import (
    COLUMNS,
    DRIVETRAIN,
    FLOAT_COLUMNS,
    NAMES,
    OPTIONAL,
    REQUIRED,
    TEXT_COLUMNS,
    Column,
)

if TYPE_CHECKING:
    from busenergy.telemetry.readers import (
        FileReport,
        ReadReport,
        TelemetryTable,
        read_telemetry,
        table_from_frame,
        write_telemetry,
    )

# the readers need pandas and pyarrow: imported on first use, so the per-sample path
# (cleaning) stays light on an on-board unit
_LAZY = {
    name: "busenergy.telemetry.readers"
    for name in (
        "FileReport",
        "ReadReport",
        "TelemetryTable",
        "read_telemetry",
        "table_from_frame",
        "write_telemetry",
    )
}


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


__all__ = [
    "COLUMNS",
    "DRIVETRAIN",
    "FLOAT_COLUMNS",
    "NAMES",
    "OPTIONAL",
    "REQUIRED",
    "TEXT_COLUMNS",
    "Column",
    "FileReport",
    "ReadReport",
    "TelemetryTable",
    "CleaningCounters",
    "SampleCleaner",
    "read_telemetry",
    "table_from_frame",
    "write_telemetry",
]
