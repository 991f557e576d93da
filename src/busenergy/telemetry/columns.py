"""The telemetry columns of the outside contract (CONTRACT.md, "Telemetry CSV"), as data.

Every reader, cleaner and writer takes column names, units and kinds from :data:`COLUMNS`
so that the contract is written down once. The names are part of the outside contract:
add columns, never rename or drop them.

Units are the glossary's unit strings (``docs/glossary.md``) without brackets; ``text``
marks a text column.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass
from types import MappingProxyType
from typing import Any, Literal

ColumnKind = Literal["float", "text"]
COLUMN_KINDS: tuple[str, ...] = ("float", "text")


@dataclass(frozen=True)
class Column:
    """One column of the telemetry CSV.

    Attributes
    ----------
    name : str
        Column name exactly as in the file header.
    unit : str
        Unit as in the glossary (``s``, ``deg``, ``m/s``, ``V``, ``A``, ``kPa``, ``degC``,
        ``%``, ``m``), or ``text`` for a text column.
    required : bool
        Whether every telemetry file must have the column in its header.
    kind : {'float', 'text'}
        ``float`` columns are read as float64 (unparseable values become NaN); ``text``
        columns as Python ``str`` (missing values become ``""``).
    description : str
        What the column holds, from the contract.
    """

    name: str
    unit: str
    required: bool
    kind: ColumnKind
    description: str

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.isidentifier():
            raise ValueError(f"column name must be an identifier, got {self.name!r}")
        if self.kind not in COLUMN_KINDS:
            raise ValueError(
                f"column {self.name}: unknown kind {self.kind!r}; known kinds: "
                + ", ".join(COLUMN_KINDS)
            )
        if not isinstance(self.required, bool):
            raise ValueError(f"column {self.name}: required must be a bool")
        if (self.kind == "text") != (self.unit == "text"):
            raise ValueError(f"column {self.name}: unit 'text' goes with kind 'text' only")

    def to_dict(self) -> dict[str, Any]:
        """The column as a plain dict (JSON-ready)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Column:
        """Rebuild a column from :meth:`to_dict` output."""
        return cls(
            name=str(data["name"]),
            unit=str(data["unit"]),
            required=bool(data["required"]),
            kind=data["kind"],
            description=str(data["description"]),
        )


#: The contract's telemetry columns, in contract order.
COLUMNS: tuple[Column, ...] = (
    Column("time", "s", True, "float", "sample time, seconds (UNIX epoch or any fixed origin)"),
    Column("vehicle_id", "text", True, "text", "the bus"),
    Column("route_id", "text", False, "text", "route the bus is scheduled on; empty = unknown"),
    Column("lat", "deg", True, "float", "WGS84 latitude; may be empty or NaN in a dropout"),
    Column("lon", "deg", True, "float", "WGS84 longitude; may be empty or NaN in a dropout"),
    Column("heading", "deg", True, "float", "0..360, clockwise from north; may be empty"),
    Column("speed", "m/s", True, "float", "vehicle speed"),
    Column("distance", "m", False, "float", "odometer; when missing, integrate speed"),
    Column("battery_voltage", "V", True, "float", "battery terminal voltage"),
    Column("battery_current", "A", True, "float", "battery current; > 0 discharges"),
    Column("drive_voltage", "V", False, "float", "traction inverter voltage"),
    Column("drive_current", "A", False, "float", "traction inverter current; < 0 regenerates"),
    Column("bellow_front", "kPa", False, "float", "front-axle air-suspension pressure"),
    Column("bellow_rear", "kPa", False, "float", "rear-axle air-suspension pressure"),
    Column("bellow_middle", "kPa", False, "float", "middle-axle air-suspension pressure"),
    Column("ambient_temperature", "degC", False, "float", "ambient air temperature"),
    Column("soc", "%", False, "float", "battery state of charge"),
)

#: Column names, in contract order.
NAMES: tuple[str, ...] = tuple(c.name for c in COLUMNS)
#: Columns every file must have, in contract order.
REQUIRED: tuple[str, ...] = tuple(c.name for c in COLUMNS if c.required)
#: Columns a file may lack, in contract order.
OPTIONAL: tuple[str, ...] = tuple(c.name for c in COLUMNS if not c.required)
#: The traction-inverter columns; without them there is no drive/aux split.
DRIVETRAIN: tuple[str, ...] = ("drive_voltage", "drive_current")
#: Numeric columns (read as float64), in contract order.
FLOAT_COLUMNS: tuple[str, ...] = tuple(c.name for c in COLUMNS if c.kind == "float")
#: Text columns (read as Python str), in contract order.
TEXT_COLUMNS: tuple[str, ...] = tuple(c.name for c in COLUMNS if c.kind == "text")
#: Column by name.
BY_NAME: Mapping[str, Column] = MappingProxyType({c.name: c for c in COLUMNS})

#: Decimals busenergy writes each telemetry column with (``busenergy simulate``'s CSV):
#: time to the millisecond, positions to 1e-7 deg, power signals to 1e-4. The wire format's
#: exact mode (``busenergy.wire.EXACT_DECIMALS``) carries these values bit for bit.
CSV_DECIMALS: Mapping[str, int] = MappingProxyType(
    {
        "time": 3,
        "lat": 7,
        "lon": 7,
        "heading": 2,
        "speed": 4,
        "distance": 3,
        "battery_voltage": 4,
        "battery_current": 4,
        "drive_voltage": 4,
        "drive_current": 4,
        "bellow_front": 2,
        "bellow_rear": 2,
        "bellow_middle": 2,
        "ambient_temperature": 3,
        "soc": 4,
    }
)

__all__ = [
    "BY_NAME",
    "CSV_DECIMALS",
    "COLUMNS",
    "COLUMN_KINDS",
    "Column",
    "ColumnKind",
    "DRIVETRAIN",
    "FLOAT_COLUMNS",
    "NAMES",
    "OPTIONAL",
    "REQUIRED",
    "TEXT_COLUMNS",
]
