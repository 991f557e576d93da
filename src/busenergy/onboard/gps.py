"""GPS from NMEA 0183 (pynmea2): RMC for position, speed, course and time, GGA for fix quality.

:class:`NmeaParser` turns lines into :class:`GpsUpdate` records, counting what it could not
use (bad checksum, unparseable, other sentence types) instead of failing: bad telemetry
is data (STYLE.md). :class:`GpsTracker` holds the latest fix; its position is NaN while
there is no fix (RMC status ``V``, GGA quality 0) or the fix is too old.
:func:`read_nmea_lines` iterates the lines of a file or of a serial-like stream (anything
with ``readline``); :func:`format_rmc` and :func:`format_gga` write sentences (fixtures,
simulated buses).
"""

from __future__ import annotations

import datetime as dt
import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, fields
from pathlib import Path
from typing import IO, Any

import pynmea2

#: Knots to metres per second [1].
KNOT_M_S = 1852.0 / 3600.0

#: A fix older than this is stale (GPS receivers report at 1 Hz) [s].
GPS_MAX_AGE_S = 2.5


@dataclass(frozen=True)
class GpsUpdate:
    """What one NMEA sentence said.

    Attributes
    ----------
    sentence : str
        ``RMC`` or ``GGA``.
    time_s : float
        UTC fix time (UNIX epoch; a GGA's date is the last RMC's, NaN before one) [s].
    valid : bool
        RMC status ``A``, or GGA quality above 0.
    lat, lon : float
        WGS84 position, NaN when not valid [deg].
    speed_m_s : float
        Speed over ground (RMC only, else NaN) [m/s].
    course_deg : float
        Course over ground, clockwise from north (RMC only, else NaN) [deg].
    quality : int
        GGA fix quality (0 none, 1 GPS, 2 DGPS, ...); -1 for an RMC [1].
    """

    sentence: str
    time_s: float
    valid: bool
    lat: float = math.nan
    lon: float = math.nan
    speed_m_s: float = math.nan
    course_deg: float = math.nan
    quality: int = -1

    def __post_init__(self) -> None:
        if self.sentence not in ("RMC", "GGA"):
            raise ValueError(f"sentence must be RMC or GGA, got {self.sentence!r}")


@dataclass
class NmeaCounters:
    """Lines by outcome.

    Attributes
    ----------
    lines : int
        Lines read [1].
    rmc, gga : int
        Sentences used [1].
    no_fix : int
        RMC with status ``V`` or GGA with quality 0 [1].
    bad_checksum : int
        Lines whose checksum is wrong or missing [1].
    parse_errors : int
        Lines that are not NMEA or whose fields do not parse [1].
    ignored : int
        Well-formed sentences of other types (GSA, GSV, VTG, ...) [1].
    """

    lines: int = 0
    rmc: int = 0
    gga: int = 0
    no_fix: int = 0
    bad_checksum: int = 0
    parse_errors: int = 0
    ignored: int = 0

    def to_dict(self) -> dict[str, int]:
        """Counter name -> count."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


def _epoch(date: dt.date | None, time: dt.time | None) -> float:
    if date is None or time is None:
        return math.nan
    tz = time.tzinfo or dt.UTC
    return dt.datetime.combine(date, time.replace(tzinfo=tz)).timestamp()


def _float(x: Any) -> float:
    try:
        return float(x) if x not in (None, "") else math.nan
    except (TypeError, ValueError):
        return math.nan


class NmeaParser:
    """NMEA lines to :class:`GpsUpdate` records; remembers the date for GGA sentences.

    Attributes
    ----------
    counters : NmeaCounters
        Lines by outcome.
    """

    def __init__(self) -> None:
        self.counters = NmeaCounters()
        self._date: dt.date | None = None

    def parse(self, line: str | bytes) -> GpsUpdate | None:
        """The update one line carries, or None (counted) when it carries none."""
        c = self.counters
        c.lines += 1
        if isinstance(line, bytes):
            line = line.decode("ascii", errors="replace")
        line = line.strip()
        if not line:
            c.parse_errors += 1
            return None
        try:
            msg = pynmea2.parse(line, check=True)
        except pynmea2.ChecksumError:
            c.bad_checksum += 1
            return None
        except pynmea2.SentenceTypeError:
            c.ignored += 1
            return None
        except (pynmea2.ParseError, ValueError, AttributeError):
            c.parse_errors += 1
            return None
        try:
            if isinstance(msg, pynmea2.types.talker.RMC):
                return self._rmc(msg)
            if isinstance(msg, pynmea2.types.talker.GGA):
                return self._gga(msg)
        except (ValueError, TypeError, AttributeError):
            c.parse_errors += 1
            return None
        c.ignored += 1
        return None

    def _rmc(self, msg: Any) -> GpsUpdate:
        c = self.counters
        c.rmc += 1
        if msg.datestamp is not None:
            self._date = msg.datestamp
        t = _epoch(msg.datestamp, msg.timestamp)
        if msg.status != "A" or not msg.lat or not msg.lon:
            c.no_fix += 1
            return GpsUpdate("RMC", t, False)
        return GpsUpdate(
            "RMC",
            t,
            True,
            float(msg.latitude),
            float(msg.longitude),
            _float(msg.spd_over_grnd) * KNOT_M_S,
            _float(msg.true_course),
        )

    def _gga(self, msg: Any) -> GpsUpdate:
        c = self.counters
        c.gga += 1
        quality = int(msg.gps_qual or 0)
        t = _epoch(self._date, msg.timestamp)
        if quality <= 0 or not msg.lat or not msg.lon:
            c.no_fix += 1
            return GpsUpdate("GGA", t, False, quality=max(quality, 0))
        return GpsUpdate("GGA", t, True, float(msg.latitude), float(msg.longitude), quality=quality)


class GpsTracker:
    """The latest GPS fix, NaN while there is none.

    Parameters
    ----------
    max_age_s : float
        A fix received longer ago than this is stale [s].

    Attributes
    ----------
    received_s : float
        When the latest valid fix was received, on the caller's clock (NaN before one) [s].
    """

    def __init__(self, max_age_s: float = GPS_MAX_AGE_S) -> None:
        if not max_age_s > 0:
            raise ValueError(f"max_age_s must be > 0, got {max_age_s}")
        self.max_age_s = max_age_s
        self.received_s = math.nan
        self.lat = math.nan
        self.lon = math.nan
        self.speed_m_s = math.nan
        self.course_deg = math.nan
        self.quality = -1
        self.valid = False
        self.updates = 0

    def apply(self, update: GpsUpdate, received_s: float) -> None:
        """Take one update, received at ``received_s`` on the caller's clock [s]."""
        self.updates += 1
        if update.sentence == "GGA":
            self.quality = update.quality
        if not update.valid:
            self.valid = False
            return
        self.valid = True
        self.received_s = received_s
        self.lat = update.lat
        self.lon = update.lon
        if update.sentence == "RMC":
            self.speed_m_s = update.speed_m_s
            self.course_deg = update.course_deg

    def fresh(self, now_s: float) -> bool:
        """Whether a valid fix younger than ``max_age_s`` is held at ``now_s`` [s]."""
        return self.valid and now_s - self.received_s <= self.max_age_s

    def position(self, now_s: float) -> tuple[float, float, float]:
        """(lat [deg], lon [deg], course [deg]) of the fix at ``now_s``, NaN when none."""
        if not self.fresh(now_s):
            return math.nan, math.nan, math.nan
        return self.lat, self.lon, self.course_deg


def read_nmea_lines(source: str | Path | IO[str] | IO[bytes]) -> Iterator[str]:
    """Lines of an NMEA file (a path) or of a serial-like stream (anything with ``readline``).

    A stream is read until ``readline`` returns an empty value (end of file or a closed
    port); undecodable bytes become U+FFFD and then fail their checksum.
    """
    if isinstance(source, str | Path):
        with open(source, encoding="ascii", errors="replace", newline="") as fh:
            yield from (line.rstrip("\r\n") for line in fh)
        return
    while True:
        line = source.readline()
        if not line:
            return
        if isinstance(line, bytes):
            line = line.decode("ascii", errors="replace")
        yield line.rstrip("\r\n")


def parse_nmea(
    lines: Iterable[str | bytes], parser: NmeaParser | None = None
) -> Iterator[GpsUpdate]:
    """The updates of NMEA lines, in order (lines without one are counted in the parser)."""
    p = parser if parser is not None else NmeaParser()
    for line in lines:
        u = p.parse(line)
        if u is not None:
            yield u


# ---------------------------------------------------------------------------- writing
def _checksum(body: str) -> str:
    cs = 0
    for ch in body:
        cs ^= ord(ch)
    return f"{cs:02X}"


def _sentence(body: str) -> str:
    return f"${body}*{_checksum(body)}"


def _utc(time_s: float) -> dt.datetime:
    return dt.datetime.fromtimestamp(time_s, tz=dt.UTC)


def _lat_lon(lat: float, lon: float) -> tuple[str, str, str, str]:
    def dm(value: float, width: int) -> str:
        a = abs(value)
        deg = int(a)
        minutes = (a - deg) * 60.0
        if round(minutes, 5) >= 60.0:
            deg, minutes = deg + 1, 0.0
        return f"{deg:0{width}d}{minutes:08.5f}"

    return dm(lat, 2), "N" if lat >= 0 else "S", dm(lon, 3), "E" if lon >= 0 else "W"


def format_rmc(time_s: float, lat: float, lon: float, speed_m_s: float, course_deg: float) -> str:
    """An RMC sentence; a NaN position gives status ``V`` (no fix).

    Parameters
    ----------
    time_s : float
        UTC time (UNIX epoch), written to the centisecond [s].
    lat, lon : float
        WGS84 position, written to 1e-5 minutes (about 2 cm) [deg].
    speed_m_s : float
        Speed over ground, written in knots to 0.01 kn [m/s].
    course_deg : float
        Course over ground, written to 0.01 deg [deg].
    """
    u = _utc(time_s)
    hms = f"{u:%H%M%S}.{u.microsecond // 10000:02d}"
    date = f"{u:%d%m%y}"
    if not (math.isfinite(lat) and math.isfinite(lon)):
        return _sentence(f"GPRMC,{hms},V,,,,,,,{date},,,N")
    la, ns, lo, ew = _lat_lon(lat, lon)
    spd = f"{speed_m_s / KNOT_M_S:.2f}" if math.isfinite(speed_m_s) else ""
    crs = f"{course_deg % 360.0:.2f}" if math.isfinite(course_deg) else ""
    return _sentence(f"GPRMC,{hms},A,{la},{ns},{lo},{ew},{spd},{crs},{date},,,A")


def format_gga(time_s: float, lat: float, lon: float, quality: int = 1) -> str:
    """A GGA sentence; a NaN position or quality 0 gives an empty fix.

    Parameters
    ----------
    time_s : float
        UTC time (UNIX epoch) [s].
    lat, lon : float
        WGS84 position [deg].
    quality : int
        Fix quality (0 none, 1 GPS, 2 DGPS) [1].
    """
    u = _utc(time_s)
    hms = f"{u:%H%M%S}.{u.microsecond // 10000:02d}"
    if quality <= 0 or not (math.isfinite(lat) and math.isfinite(lon)):
        return _sentence(f"GPGGA,{hms},,,,,0,00,,,M,,M,,")
    la, ns, lo, ew = _lat_lon(lat, lon)
    return _sentence(f"GPGGA,{hms},{la},{ns},{lo},{ew},{quality},10,0.9,20.0,M,46.0,M,,")
