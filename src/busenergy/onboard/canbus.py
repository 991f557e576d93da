"""CAN decoding of the FMS / J1939 signals the engine needs (``fms.dbc``), and the inverse.

The signals, their PGNs, scales and where a PGN is an assumption are in the DBC file
shipped beside this module (:data:`DBC_PATH`, read with ``cantools.database.load_file``).
Messages are matched on their J1939 parameter group number only: priority and source
address are ignored, so the same DBC serves buses whose controllers use other addresses.

:class:`CanDecoder` takes ``can.Message`` objects (python-can) one at a time and keeps the
latest value of every signal with its timestamp; raw values outside J1939's valid range
(``0xFE..`` error, ``0xFF..`` not available) are NaN. :data:`CONTRACT_SIGNALS` says which
DBC signals make which telemetry column and how (``speed`` = km/h x 5/18, a bellow
pressure = mean of the axle's left and right). :func:`encode_samples_to_can` turns
contract samples back into CAN frames with the same DBC (test fixtures, simulated buses).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field, fields
from importlib import resources
from pathlib import Path
from typing import Any

import can
import cantools
from cantools.database.can import Database, Message

from busenergy.onboard.uplink import OnboardError
from busenergy.records import Sample

#: The DBC file shipped with the package (package data).
DBC_PATH = Path(str(resources.files("busenergy.onboard").joinpath("fms.dbc")))

#: km/h to m/s [1].
KMH_TO_M_S = 5.0 / 18.0


@dataclass(frozen=True)
class ContractSignal:
    """How one telemetry column is made from DBC signals.

    Attributes
    ----------
    column : str
        The contract column (``busenergy.records.Sample`` field).
    signals : tuple of str
        DBC signal names; several are averaged (left and right bellow of an axle).
    factor : float
        Multiplies the DBC value into the column's unit (5/18 for km/h to m/s) [1].
    """

    column: str
    signals: tuple[str, ...]
    factor: float = 1.0

    def __post_init__(self) -> None:
        if self.column not in Sample._fields:
            raise ValueError(f"{self.column!r} is not a telemetry column")
        if not self.signals:
            raise ValueError(f"column {self.column!r} needs at least one signal")


#: Telemetry column -> DBC signals (see fms.dbc for the PGNs and SPNs).
CONTRACT_SIGNALS: tuple[ContractSignal, ...] = (
    ContractSignal("lat", ("Latitude",)),
    ContractSignal("lon", ("Longitude",)),
    ContractSignal("heading", ("CompassBearing",)),
    ContractSignal("speed", ("WheelBasedVehicleSpeed",), KMH_TO_M_S),
    ContractSignal("distance", ("HighResolutionTotalVehicleDistance",)),
    ContractSignal("battery_voltage", ("HVESSVoltageLevel",)),
    ContractSignal("battery_current", ("HVESSCurrent",)),
    ContractSignal("drive_voltage", ("TractionInverterDcVoltage",)),
    ContractSignal("drive_current", ("TractionInverterDcCurrent",)),
    ContractSignal("bellow_front", ("BellowPressFrontAxleLeft", "BellowPressFrontAxleRight")),
    ContractSignal("bellow_rear", ("BellowPressRearAxleLeft", "BellowPressRearAxleRight")),
    ContractSignal("bellow_middle", ("BellowPressMiddleAxleLeft", "BellowPressMiddleAxleRight")),
    ContractSignal("ambient_temperature", ("AmbientAirTemperature",)),
    ContractSignal("soc", ("HVESSFastUpdateStateOfCharge",)),
)


def load_fms_database(path: str | Path | None = None) -> Database:
    """The DBC as a cantools database (the shipped ``fms.dbc`` by default).

    Raises :class:`OnboardError` naming the file when it cannot be read or parsed.
    """
    dbc = Path(path) if path is not None else DBC_PATH
    try:
        db = cantools.database.load_file(str(dbc))
    except (OSError, cantools.database.errors.Error, ValueError) as exc:
        raise OnboardError(f"cannot load DBC file {dbc}: {exc}") from exc
    if not isinstance(db, Database):
        raise OnboardError(f"{dbc} is not a CAN database (DBC); give a .dbc file")
    return db


def j1939_pgn(arbitration_id: int) -> int:
    """The J1939 parameter group number of a 29-bit identifier.

    PDU1 (PF < 240) messages carry a destination address in the PS byte, which is not part
    of the PGN; priority and source address never are.
    """
    dp = (arbitration_id >> 24) & 0x3  # extended data page and data page
    pf = (arbitration_id >> 16) & 0xFF
    ps = (arbitration_id >> 8) & 0xFF
    if pf < 240:
        return (dp << 16) | (pf << 8)
    return (dp << 16) | (pf << 8) | ps


def max_valid_raw(length_bits: int) -> int:
    """The largest raw value J1939 counts as valid data for a signal of that length.

    J1939-71: of the top byte, 0xFB..0xFD are reserved, 0xFE..  is an error indicator and
    0xFF.. is "not available"; 1-bit to 7-bit fields use all their values.
    """
    if length_bits < 8:
        return (1 << length_bits) - 1
    return ((0xFA + 1) << (length_bits - 8)) - 1


@dataclass
class DecoderCounters:
    """What the decoder saw, by outcome.

    Attributes
    ----------
    frames : int
        Frames fed [1].
    decoded : int
        Frames of a known PGN decoded [1].
    unknown : int
        Frames of a PGN the DBC does not describe (ignored) [1].
    standard_id : int
        11-bit frames (J1939 uses 29-bit identifiers; ignored) [1].
    bad_length : int
        Frames of a known PGN too short to decode [1].
    not_available : int
        Signal values in J1939's error or not-available range (stored as NaN) [1].
    """

    frames: int = 0
    decoded: int = 0
    unknown: int = 0
    standard_id: int = 0
    bad_length: int = 0
    not_available: int = 0

    def to_dict(self) -> dict[str, int]:
        """Counter name -> count."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True)
class _SignalSpec:
    name: str
    scale: float
    offset: float
    max_raw: int
    minimum: float
    maximum: float


@dataclass(frozen=True)
class _MessageSpec:
    message: Message
    signals: tuple[_SignalSpec, ...]
    cycle_time_s: float


def _specs(db: Database) -> dict[int, _MessageSpec]:
    out: dict[int, _MessageSpec] = {}
    for msg in db.messages:
        if not msg.is_extended_frame:
            continue
        sigs = tuple(
            _SignalSpec(
                s.name,
                float(s.scale),
                float(s.offset),
                max_valid_raw(s.length),
                float(s.minimum) if s.minimum is not None else -math.inf,
                float(s.maximum) if s.maximum is not None else math.inf,
            )
            for s in msg.signals
        )
        cycle = (msg.cycle_time or 0) / 1000.0
        out[j1939_pgn(msg.frame_id)] = _MessageSpec(msg, sigs, cycle)
    return out


class CanDecoder:
    """Latest value and timestamp of every DBC signal, from python-can messages.

    Parameters
    ----------
    database : cantools Database, optional
        The DBC (default: the shipped ``fms.dbc``).
    battery_current_sign : float
        +1 when the bus sends discharge current as positive (the DBC's assumption), -1
        when it sends the opposite sign [1].

    Attributes
    ----------
    values : dict of str to (float, float)
        Signal name -> (value in the DBC unit, timestamp [s] of the frame it came in).
    counters : DecoderCounters
        Frames by outcome.
    """

    def __init__(self, database: Database | None = None, battery_current_sign: float = 1.0):
        if battery_current_sign not in (1.0, -1.0):
            raise ValueError(f"battery_current_sign must be 1 or -1, got {battery_current_sign}")
        self.database = database if database is not None else load_fms_database()
        self._by_pgn = _specs(self.database)
        self._current_sign = battery_current_sign
        self.values: dict[str, tuple[float, float]] = {}
        self.counters = DecoderCounters()

    def cycle_times_s(self) -> dict[str, float]:
        """Signal name -> its message's nominal cycle time from the DBC (0 when unknown) [s]."""
        return {s.name: spec.cycle_time_s for spec in self._by_pgn.values() for s in spec.signals}

    def feed(self, msg: can.Message) -> bool:
        """Decode one frame into :attr:`values`; True when it was a known PGN."""
        c = self.counters
        c.frames += 1
        if not msg.is_extended_id:
            c.standard_id += 1
            return False
        spec = self._by_pgn.get(j1939_pgn(msg.arbitration_id))
        if spec is None:
            c.unknown += 1
            return False
        data = bytes(msg.data)
        if len(data) < spec.message.length:
            c.bad_length += 1
            return False
        raw: Any = spec.message.decode(data, decode_choices=False, scaling=False)
        t = float(msg.timestamp)
        values = self.values
        for s in spec.signals:
            r = raw[s.name]
            if not isinstance(r, int) or r > s.max_raw:
                c.not_available += 1
                v = math.nan
            else:
                v = r * s.scale + s.offset
                if s.name == "HVESSCurrent":
                    v *= self._current_sign
            values[s.name] = (v, t)
        c.decoded += 1
        return True

    def value(self, name: str, now_s: float, max_age_s: float) -> float:
        """The latest value of a signal, NaN when never seen or older than ``max_age_s``.

        Parameters
        ----------
        name : str
            DBC signal name.
        now_s : float
            The time the value is wanted for [s].
        max_age_s : float
            Values received longer ago than this are stale [s].
        """
        got = self.values.get(name)
        if got is None or now_s - got[1] > max_age_s:
            return math.nan
        return got[0]


# ---------------------------------------------------------------------------- encoding
#: Order in which :func:`encode_samples_to_can` writes a sample's frames.
ENCODE_ORDER: tuple[str, ...] = (
    "HVESSD1",
    "PROPB_TRACTION_INVERTER",
    "CCVS1",
    "VDHR",
    "VP",
    "VDS",
    "ASC4",
    "PROPB_ASC_MIDDLE",
    "HVESSD2",
    "AMB",
)

#: Spacing of the frames that carry one sample: frame k of n is sent (n - k) times this
#: before the sample's time, so a sample's frames all precede its tick [s].
FRAME_SPACING_S = 0.001


@dataclass(frozen=True)
class _Encoder:
    message: Message
    signals: tuple[_SignalSpec, ...]
    columns: dict[str, str] = field(default_factory=dict)  # signal -> column


def _encoders(db: Database) -> list[_Encoder]:
    by_signal = {sig: cs for cs in CONTRACT_SIGNALS for sig in cs.signals}
    specs = {spec.message.name: spec for spec in _specs(db).values()}
    out = []
    for name in ENCODE_ORDER:
        spec = specs.get(name)
        if spec is None:
            raise OnboardError(f"the DBC has no message {name}; use busenergy's fms.dbc")
        cols = {s.name: by_signal[s.name].column for s in spec.signals if s.name in by_signal}
        out.append(_Encoder(spec.message, spec.signals, cols))
    return out


def _raw(value: float, s: _SignalSpec) -> int:
    """Raw value of a physical one: rounded to the resolution, clipped, NaN -> not available."""
    if not math.isfinite(value):
        return (1 << s.max_raw.bit_length()) - 1  # all ones: "not available"
    r = round((value - s.offset) / s.scale)
    return int(min(max(r, 0), s.max_raw))


def encode_samples_to_can(
    samples: Iterable[Sample],
    database: Database | None = None,
    frame_spacing_s: float = FRAME_SPACING_S,
    battery_current_sign: float = 1.0,
) -> list[can.Message]:
    """CAN frames that carry ``samples``, every DBC message once per sample.

    Each sample's frames are time-stamped just before the sample's time (frame k of n at
    ``time - (n - k) * frame_spacing_s``), so a :class:`SampleAssembler` ticking at the
    sample times sees exactly that sample. Values are rounded to the DBC resolution and
    clipped to its range; NaN becomes J1939 "not available". A bellow pressure is sent as
    the same value on the axle's left and right. (A real bus sends slow PGNs less often;
    this sends all at the sample rate, which keeps round-trip tests exact.)

    Parameters
    ----------
    samples : iterable of Sample
        Contract samples in time order.
    database : cantools Database, optional
        The DBC (default: the shipped ``fms.dbc``).
    frame_spacing_s : float
        Spacing of one sample's frames [s].
    battery_current_sign : float
        -1 sends discharge current as negative (a bus of the opposite convention) [1].
    """
    db = database if database is not None else load_fms_database()
    encs = _encoders(db)
    by_column_factor = {cs.column: cs.factor for cs in CONTRACT_SIGNALS}
    n = len(encs)
    out: list[can.Message] = []
    for sample in samples:
        for k, enc in enumerate(encs):
            raw: dict[str, Any] = {}
            for s in enc.signals:
                col = enc.columns.get(s.name)
                if col is None:
                    value = math.nan
                else:
                    value = float(getattr(sample, col)) / by_column_factor[col]
                    if s.name == "HVESSCurrent":
                        value *= battery_current_sign
                raw[s.name] = _raw(value, s)
            data = enc.message.encode(raw, scaling=False, strict=False)
            out.append(
                can.Message(
                    timestamp=sample.time - (n - k) * frame_spacing_s,
                    arbitration_id=enc.message.frame_id,
                    is_extended_id=True,
                    data=data,
                    dlc=len(data),
                )
            )
    return out


def resolution(column: str, database: Database | None = None) -> float:
    """The resolution of a telemetry column as sent over CAN, in the column's unit.

    Half of it is the largest round-trip error of :func:`encode_samples_to_can` followed
    by :class:`CanDecoder` [any].
    """
    db = database if database is not None else load_fms_database()
    for cs in CONTRACT_SIGNALS:
        if cs.column == column:
            scales = [
                float(s.scale) * cs.factor
                for m in db.messages
                for s in m.signals
                if s.name in cs.signals
            ]
            return max(scales)
    raise KeyError(f"no CAN signal for column {column!r}")
