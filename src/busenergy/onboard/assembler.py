"""One contract :class:`~busenergy.records.Sample` per tick from the latest CAN values and GPS fix.

CAN signals arrive at their own rates (HVESS data every 20 ms, distance every second) and
GPS at 1 Hz; the engine wants samples at a fixed rate (10 Hz, SYSTEM.md 2). The
:class:`SampleAssembler` is asked for a sample at each tick time and builds it from what
:class:`~busenergy.onboard.canbus.CanDecoder` and :class:`~busenergy.onboard.gps.GpsTracker`
hold, in the contract's units (speed m/s, distance m, pressures kPa, ...). A value older
than its maximum age is NaN, so the engine's cleaner flags and counts it, as for any
dropout. The assembler knows no clock: the caller (a source) says what time it is.

Position: a fresh NMEA fix when a GPS receiver is connected, else the J1939 Vehicle
Position / Vehicle Direction PGNs (telematics gateways put GPS on the CAN bus).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

from busenergy.onboard.canbus import CONTRACT_SIGNALS, CanDecoder
from busenergy.onboard.gps import GpsTracker
from busenergy.records import Sample

#: Columns a batch always has (the contract's required ones and the route id).
_REQUIRED = frozenset({"time", "vehicle_id", "route_id", "lat", "lon", "heading", "speed"})

#: Default sample rate of the engine (SYSTEM.md 2) [Hz].
DEFAULT_RATE_HZ = 10.0

#: Default maximum age of a CAN value [s].
DEFAULT_STALE_S = 1.0

#: A message's values live at most this many of its DBC cycle times (slow PGNs such as
#: VDHR at 1 s must not go stale between two frames) [1].
CYCLES_BEFORE_STALE = 2.5


@dataclass(frozen=True)
class AssemblerSettings:
    """How samples are assembled.

    Attributes
    ----------
    rate_hz : float
        Ticks per second [Hz].
    stale_s : float
        A CAN value older than this (or than ``CYCLES_BEFORE_STALE`` of its message's DBC
        cycle time, whichever is longer) is NaN [s].
    max_age_s : dict of str to float
        Per-signal overrides of the maximum age, by DBC signal name [s].
    """

    rate_hz: float = DEFAULT_RATE_HZ
    stale_s: float = DEFAULT_STALE_S
    max_age_s: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not (0.0 < self.rate_hz <= 1000.0):
            raise ValueError(f"rate_hz must be in (0, 1000], got {self.rate_hz}")
        if not self.stale_s > 0.0:
            raise ValueError(f"stale_s must be > 0, got {self.stale_s}")
        bad = {k: v for k, v in self.max_age_s.items() if not v > 0.0}
        if bad:
            raise ValueError(f"max_age_s values must be > 0, got {bad}")

    @property
    def period_s(self) -> float:
        """Time between ticks [s]."""
        return 1.0 / self.rate_hz


@dataclass
class AssemblerCounters:
    """Samples made and values that were missing or stale in them.

    Attributes
    ----------
    samples : int
        Samples assembled [1].
    missing : dict of str to int
        Telemetry column -> samples in which it was NaN (never received, not available or
        stale) [1].
    gps_fallback : int
        Samples whose position came from the CAN bus although a GPS receiver is connected
        (no fresh NMEA fix) [1].
    """

    samples: int = 0
    missing: dict[str, int] = field(default_factory=dict)
    gps_fallback: int = 0

    def to_dict(self) -> dict[str, int]:
        """Flat counter name -> count (``missing_<column>``)."""
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "missing"}
        out.update({f"missing_{k}": v for k, v in sorted(self.missing.items())})
        return out


class SampleAssembler:
    """Samples at a fixed rate from a CAN decoder and an optional GPS tracker.

    Parameters
    ----------
    vehicle_id : str
        The bus.
    decoder : CanDecoder
        Latest CAN values.
    gps : GpsTracker or None
        Latest NMEA fix; None when position comes from the CAN bus.
    settings : AssemblerSettings
        Rate and staleness.
    route_id : str
        Route the bus is scheduled on (``""`` unknown); may be changed at any time by
        setting :attr:`route_id` (the operator's route information, SYSTEM.md 2).
    """

    def __init__(
        self,
        vehicle_id: str,
        decoder: CanDecoder,
        gps: GpsTracker | None = None,
        settings: AssemblerSettings | None = None,
        route_id: str = "",
    ) -> None:
        if not vehicle_id:
            raise ValueError("the assembler needs a vehicle_id")
        self.vehicle_id = vehicle_id
        self.route_id = route_id
        self.decoder = decoder
        self.gps = gps
        self.settings = settings or AssemblerSettings()
        self.counters = AssemblerCounters()
        cycles = decoder.cycle_times_s()
        st = self.settings
        self._age: dict[str, float] = {
            name: st.max_age_s.get(name, max(st.stale_s, CYCLES_BEFORE_STALE * cycle))
            for name, cycle in cycles.items()
        }
        self._plan = tuple(
            (cs.column, cs.signals, cs.factor)
            for cs in CONTRACT_SIGNALS
            if all(s in self._age for s in cs.signals)
        )
        self.seen: set[str] = set()

    @property
    def period_s(self) -> float:
        """Time between ticks [s]."""
        return self.settings.period_s

    def columns(self) -> frozenset[str]:
        """Contract columns the feed has carried so far (for ``TelemetryBatch.columns``)."""
        return _REQUIRED | frozenset(self.seen)

    def _column(self, signals: tuple[str, ...], factor: float, now_s: float) -> float:
        dec = self.decoder
        age = self._age
        if len(signals) == 1:
            return dec.value(signals[0], now_s, age[signals[0]]) * factor
        total = 0.0
        n = 0
        for s in signals:  # mean of the available ones (left and right bellow)
            v = dec.value(s, now_s, age[s])
            if v == v:
                total += v
                n += 1
        return total / n * factor if n else math.nan

    def tick(self, now_s: float) -> Sample:
        """The sample for time ``now_s`` from the values held then [s]."""
        values = {
            column: self._column(signals, factor, now_s) for column, signals, factor in self._plan
        }
        gps = self.gps
        if gps is not None:
            if gps.fresh(now_s):
                lat, lon, course = gps.position(now_s)
                values["lat"], values["lon"] = lat, lon
                if course == course:
                    values["heading"] = course
            else:
                self.counters.gps_fallback += 1
        missing = self.counters.missing
        for column, v in values.items():
            if v != v:
                missing[column] = missing.get(column, 0) + 1
            else:
                self.seen.add(column)
        self.counters.samples += 1
        return Sample(now_s, self.vehicle_id, self.route_id, **values)
