"""A bus's planned day: blocks of trips read from a schedule CSV (docs/formats.md "Schedule").

One row per planned leg. A leg is a trip of a route (``route_id`` set) or a deadhead-only
leg (``route_id`` empty, e.g. the pull-in to the depot). Columns:

============== ====== ======== ==========================================================
column         unit   required meaning
============== ====== ======== ==========================================================
block_id       text   yes      the block (one bus's sequence of trips)
vehicle_id     text   no       the bus that drives the block (how the live service finds
                               the block of a bus); empty: not assigned
route_id       text   yes*     route of the trip; empty for a deadhead-only leg
departure      s      yes      planned departure: seconds (UNIX epoch or any fixed
                               origin), ``HH:MM[:SS]`` (seconds after midnight of the
                               service day, may pass 24:00 as in GTFS) or an ISO 8601 date
                               and time (without a zone: UTC)
arrival        s      yes      planned arrival, same forms
deadhead_km    km     no       empty driving before this leg (from the previous leg's
                               end or the depot); default 0
deadhead_min   min    no       its duration; default 0
layover_min    min    no       standing before this leg's departure; default: the gap
                               between the previous arrival and this departure less the
                               deadhead; 0 for a block's first leg
trip_id        text   no       the planner's name of the leg; default ``<block>-<n>``
============== ====== ======== ==========================================================
"""

from __future__ import annotations

import csv
import math
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from busenergy.errors import ScheduleError

#: Columns a schedule CSV must have.
REQUIRED_COLUMNS: tuple[str, ...] = ("block_id", "route_id", "departure", "arrival")
#: Optional columns.
OPTIONAL_COLUMNS: tuple[str, ...] = (
    "vehicle_id",
    "deadhead_km",
    "deadhead_min",
    "layover_min",
    "trip_id",
)

_CLOCK = re.compile(r"^(\d{1,3}):(\d{2})(?::(\d{2}(?:\.\d*)?))?$")


def parse_time_s(text: str, where: str = "time") -> float:
    """A schedule time as seconds (see the module docstring for the accepted forms) [s]."""
    t = text.strip()
    if not t:
        raise ScheduleError(f"{where}: empty time; give seconds, HH:MM[:SS] or an ISO time")
    try:
        value = float(t)
    except ValueError:
        pass
    else:
        if not math.isfinite(value):
            raise ScheduleError(f"{where}: time {t!r} is not a finite number of seconds")
        return value
    m = _CLOCK.match(t)
    if m:
        h, mi, sec = int(m.group(1)), int(m.group(2)), float(m.group(3) or 0.0)
        if mi >= 60 or sec >= 60:
            raise ScheduleError(f"{where}: clock time {t!r} has minutes or seconds >= 60")
        return h * 3600.0 + mi * 60.0 + sec
    try:
        dt = datetime.fromisoformat(t)
    except ValueError:
        raise ScheduleError(
            f"{where}: time {t!r} is not seconds, HH:MM[:SS] or an ISO 8601 date and time"
        ) from None
    if dt.tzinfo is None:
        dt = dt.replace(tzinfo=UTC)
    return dt.timestamp()


def _number(row: Mapping[str, str], key: str, where: str, unit: str) -> float:
    text = (row.get(key) or "").strip()
    if not text:
        return 0.0
    try:
        value = float(text)
    except ValueError:
        raise ScheduleError(f"{where}: {key} {text!r} is not a number of {unit}") from None
    if not (math.isfinite(value) and value >= 0.0):
        raise ScheduleError(f"{where}: {key} must be a number >= 0 {unit}, got {text!r}")
    return value


@dataclass(frozen=True)
class PlannedLeg:
    """One planned leg of a block: a trip of a route, or a deadhead-only leg.

    Attributes
    ----------
    trip_id : str
        The planner's name of the leg.
    route_id : str
        Route of the trip; ``""`` for a deadhead-only leg.
    departure_s, arrival_s : float
        Planned departure and arrival [s].
    deadhead_km : float
        Empty driving before the leg [km].
    deadhead_s : float
        Its duration [s].
    layover_s : float
        Standing before the departure [s].
    """

    trip_id: str
    route_id: str
    departure_s: float
    arrival_s: float
    deadhead_km: float = 0.0
    deadhead_s: float = 0.0
    layover_s: float = 0.0

    def __post_init__(self) -> None:
        if not self.arrival_s >= self.departure_s:
            raise ScheduleError(
                f"leg {self.trip_id!r}: arrival {self.arrival_s} s is before its departure "
                f"{self.departure_s} s; swap them or fix the times"
            )
        for name in ("deadhead_km", "deadhead_s", "layover_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ScheduleError(f"leg {self.trip_id!r}: {name} must be >= 0, got {v}")

    @property
    def duration_s(self) -> float:
        """Planned duration of the leg [s]."""
        return self.arrival_s - self.departure_s

    @property
    def is_trip(self) -> bool:
        """True for a trip of a route, False for a deadhead-only leg."""
        return bool(self.route_id)

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form."""
        return {
            "trip_id": self.trip_id,
            "route_id": self.route_id,
            "departure_s": self.departure_s,
            "arrival_s": self.arrival_s,
            "deadhead_km": self.deadhead_km,
            "deadhead_s": self.deadhead_s,
            "layover_s": self.layover_s,
        }


@dataclass(frozen=True)
class Block:
    """A block: one bus's planned legs, in time order.

    Attributes
    ----------
    block_id : str
        The block.
    vehicle_id : str
        The bus assigned to it (``""``: none).
    legs : tuple of PlannedLeg
        Legs in time order, none overlapping the next.
    """

    block_id: str
    vehicle_id: str
    legs: tuple[PlannedLeg, ...]

    def __post_init__(self) -> None:
        if not self.block_id:
            raise ScheduleError("a block needs a non-empty block_id")
        if not self.legs:
            raise ScheduleError(f"block {self.block_id!r} has no legs")
        for a, b in zip(self.legs, self.legs[1:], strict=False):
            if b.departure_s < a.arrival_s:
                raise ScheduleError(
                    f"block {self.block_id!r}: leg {b.trip_id!r} departs at {b.departure_s} s, "
                    f"before leg {a.trip_id!r} arrives at {a.arrival_s} s; fix the times"
                )

    def leg_index(self, trip_id: str) -> int:
        """Index of the leg named ``trip_id``; :class:`ScheduleError` names the known ones."""
        for i, leg in enumerate(self.legs):
            if leg.trip_id == trip_id:
                return i
        raise ScheduleError(
            f"block {self.block_id!r} has no leg {trip_id!r}; legs: "
            + ", ".join(leg.trip_id for leg in self.legs)
        )

    def locate(self, route_id: str, start_time_s: float, after: int = -1) -> int | None:
        """The leg a trip of ``route_id`` that started at ``start_time_s`` drives: the leg of
        that route after index ``after`` whose planned departure is nearest; None if none."""
        best: tuple[float, int] | None = None
        for i in range(after + 1, len(self.legs)):
            leg = self.legs[i]
            if leg.route_id != route_id:
                continue
            gap = abs(leg.departure_s - start_time_s)
            if best is None or gap < best[0]:
                best = (gap, i)
        return None if best is None else best[1]

    def next_index(self, now_s: float) -> int:
        """Index of the first leg that departs at or after ``now_s`` (len(legs) if none)."""
        for i, leg in enumerate(self.legs):
            if leg.departure_s >= now_s:
                return i
        return len(self.legs)


def _fill_layovers(block_id: str, rows: list[tuple[PlannedLeg, bool]]) -> tuple[PlannedLeg, ...]:
    """Layover of each leg whose ``layover_min`` was empty: the gap since the previous
    arrival less the deadhead (0 for the block's first leg)."""
    legs: list[PlannedLeg] = []
    for k, (leg, given) in enumerate(rows):
        if not given:
            gap = 0.0 if k == 0 else leg.departure_s - rows[k - 1][0].arrival_s - leg.deadhead_s
            leg = PlannedLeg(
                leg.trip_id,
                leg.route_id,
                leg.departure_s,
                leg.arrival_s,
                leg.deadhead_km,
                leg.deadhead_s,
                max(0.0, gap),
            )
        legs.append(leg)
    return tuple(legs)


def parse_schedule(rows: Iterable[Mapping[str, str]], source: str = "schedule") -> list[Block]:
    """Blocks from schedule rows (dicts of column -> text), in order of first appearance."""
    by_block: dict[str, list[tuple[PlannedLeg, bool]]] = {}
    vehicles: dict[str, str] = {}
    names: set[str] = set()
    for n, row in enumerate(rows, start=2):
        where = f"{source} line {n}"
        block_id = (row.get("block_id") or "").strip()
        if not block_id:
            raise ScheduleError(f"{where}: empty block_id; every row needs its block")
        vid = (row.get("vehicle_id") or "").strip()
        if vid and vehicles.setdefault(block_id, vid) != vid:
            raise ScheduleError(
                f"{where}: block {block_id!r} is given to vehicle {vid!r} here and to "
                f"{vehicles[block_id]!r} before; one block is one bus"
            )
        legs = by_block.setdefault(block_id, [])
        trip_id = (row.get("trip_id") or "").strip() or f"{block_id}-{len(legs) + 1}"
        if trip_id in names:
            raise ScheduleError(f"{where}: trip_id {trip_id!r} appears more than once")
        names.add(trip_id)
        layover_text = (row.get("layover_min") or "").strip()
        try:
            leg = PlannedLeg(
                trip_id=trip_id,
                route_id=(row.get("route_id") or "").strip(),
                departure_s=parse_time_s(row.get("departure") or "", f"{where} departure"),
                arrival_s=parse_time_s(row.get("arrival") or "", f"{where} arrival"),
                deadhead_km=_number(row, "deadhead_km", where, "km"),
                deadhead_s=60.0 * _number(row, "deadhead_min", where, "min"),
                layover_s=60.0 * _number(row, "layover_min", where, "min"),
            )
        except ScheduleError as exc:
            msg = str(exc)
            raise ScheduleError(msg if msg.startswith(source) else f"{where}: {msg}") from None
        legs.append((leg, bool(layover_text)))
    if not by_block:
        raise ScheduleError(f"{source}: no rows; give one row per planned trip")
    blocks = []
    for block_id, legs in by_block.items():
        legs.sort(key=lambda x: x[0].departure_s)
        blocks.append(Block(block_id, vehicles.get(block_id, ""), _fill_layovers(block_id, legs)))
    return blocks


def read_schedule(path: str | Path) -> list[Block]:
    """Read a schedule CSV; :class:`ScheduleError` says what is wrong and where."""
    p = Path(path)
    try:
        with p.open(newline="", encoding="utf-8-sig") as fh:
            reader = csv.DictReader(fh)
            header = [h.strip() for h in reader.fieldnames or []]
            missing = [c for c in REQUIRED_COLUMNS if c not in header]
            if missing:
                raise ScheduleError(
                    f"schedule {p}: missing column(s) {', '.join(missing)}; a schedule needs "
                    + ", ".join(REQUIRED_COLUMNS)
                    + " (optional: "
                    + ", ".join(OPTIONAL_COLUMNS)
                    + ")"
                )
            rows = [{(k or "").strip(): (v or "") for k, v in r.items()} for r in reader]
    except OSError as exc:
        raise ScheduleError(f"cannot read schedule {p}: {exc.strerror}") from None
    except UnicodeDecodeError as exc:  # a binary or Latin-1 file was a traceback
        raise ScheduleError(
            f"schedule {p} is not UTF-8 text (byte {exc.object[exc.start]:#04x} at offset "
            f"{exc.start}); give a UTF-8 CSV file"
        ) from None
    except csv.Error as exc:  # e.g. a NUL byte or a bare carriage return in a field
        raise ScheduleError(f"schedule {p} is not a CSV file ({exc}); give a CSV file") from None
    return parse_schedule(rows, str(p))


def write_schedule(blocks: Sequence[Block], path: str | Path) -> None:
    """Write blocks as a schedule CSV (times in seconds, durations in minutes)."""
    p = Path(path)
    with p.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(REQUIRED_COLUMNS + OPTIONAL_COLUMNS)
        for b in blocks:
            for leg in b.legs:
                w.writerow(
                    [
                        b.block_id,
                        leg.route_id,
                        repr(leg.departure_s),
                        repr(leg.arrival_s),
                        b.vehicle_id,
                        repr(leg.deadhead_km),
                        repr(leg.deadhead_s / 60.0),
                        repr(leg.layover_s / 60.0),
                        leg.trip_id,
                    ]
                )


def block_of_vehicle(
    blocks: Iterable[Block], vehicle_id: str, now_s: float | None = None
) -> Block | None:
    """The block ``vehicle_id`` drives at ``now_s``: of its blocks, the first whose last
    arrival is not yet past (the last one when all are); None when it has none."""
    mine = sorted(
        (b for b in blocks if b.vehicle_id == vehicle_id), key=lambda b: b.legs[0].departure_s
    )
    if not mine:
        return None
    if now_s is None:
        return mine[0]
    for b in mine:
        if b.legs[-1].arrival_s >= now_s:
            return b
    return mine[-1]
