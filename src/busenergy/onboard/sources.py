"""Where the agent's samples come from: a CAN log, a live CAN bus, or a telemetry CSV.

Every source is an async iterator of contract samples (:class:`SampleSource`), so the
agent runs identically on a recorded log, python-can's ``virtual`` bus in a test, a
``socketcan`` interface on a bus, or a contract telemetry file (STYLE.md "inject the
world").

- :class:`CanLogSource`: a python-can log (``.asc``, ``.blf``, candump ``.log``, ... read
  with ``can.LogReader``) and optionally an NMEA file, merged on their own time base;
  samples at the assembler's rate on a grid of whole ticks (``k / rate_hz``). ``speed``
  1 replays in real time, N times faster, 0 as fast as the agent takes them. A silence
  longer than ``max_gap_s`` in the log (logger off, bus asleep) produces no samples.
- :class:`CanBusSource`: a live python-can bus (``socketcan``, ``virtual``, ...) and
  optionally an NMEA stream (a serial device), sampled on the wall clock.
- :class:`CsvSource`: one vehicle of contract telemetry files
  (:func:`busenergy.telemetry.read_telemetry`), paced like a log.
"""

from __future__ import annotations

import asyncio
import heapq
import math
import threading
import time
from collections.abc import AsyncIterator, Callable, Iterable, Iterator
from itertools import count
from pathlib import Path
from typing import IO, Any, Protocol

import can

from busenergy.onboard.assembler import AssemblerSettings, SampleAssembler
from busenergy.onboard.canbus import CanDecoder
from busenergy.onboard.gps import GpsTracker, GpsUpdate, NmeaParser, read_nmea_lines
from busenergy.onboard.uplink import OnboardError
from busenergy.records import SAMPLE_FIELDS, Sample

#: Columns a CAN feed without a traction-inverter message carries.
_NO_DRIVE = frozenset(SAMPLE_FIELDS) - {"drive_voltage", "drive_current"}

#: A silence longer than this in a CAN log produces no samples [s].
DEFAULT_MAX_GAP_S = 5.0


class SampleSource(Protocol):
    """What the agent needs of a source.

    Attributes
    ----------
    vehicle_id : str
        The bus.
    columns : frozenset of str
        Telemetry columns the feed carries (``TelemetryBatch.columns``).
    """

    vehicle_id: str
    columns: frozenset[str]

    def samples(self) -> AsyncIterator[Sample]:
        """The samples, in time order."""
        ...

    def stop(self) -> None:
        """End :meth:`samples` after the current sample (a live source runs until then)."""
        ...


def has_drivetrain(columns: frozenset[str]) -> bool:
    """Whether a feed with these columns has the traction inverter's voltage and current."""
    return "drive_voltage" in columns and "drive_current" in columns


class _Pacer:
    """Sleeps so that source time advances ``speed`` times as fast as the wall clock."""

    def __init__(self, speed: float) -> None:
        if not (speed >= 0 and math.isfinite(speed)):
            raise ValueError(f"speed must be >= 0 (0 = as fast as possible), got {speed}")
        self.speed = speed
        self._origin: tuple[float, float] | None = None

    async def wait(self, source_time_s: float) -> None:
        loop = asyncio.get_running_loop()
        if self.speed == 0:
            await asyncio.sleep(0)  # let the sender run
            return
        if self._origin is None:
            self._origin = (loop.time(), source_time_s)
        wall0, t0 = self._origin
        delay = wall0 + (source_time_s - t0) / self.speed - loop.time()
        await asyncio.sleep(max(delay, 0.0))


def open_can_log(path: str | Path) -> Iterator[can.Message]:
    """The frames of a python-can log file (any format ``can.LogReader`` reads).

    Timestamps are absolute (UNIX epoch) as recorded, also for ``.asc`` files.

    Raises :class:`OnboardError` for a missing file or an unknown format.
    """
    p = Path(path)
    if not p.is_file():
        raise OnboardError(f"CAN log {p} does not exist; give a .asc, .blf or candump .log file")
    # ASC files store times relative to their header's date unless asked for absolute ones
    kwargs: dict[str, Any] = {"relative_timestamp": False} if p.suffix.lower() == ".asc" else {}
    try:
        reader = can.LogReader(str(p), **kwargs)
    except ValueError as exc:
        raise OnboardError(
            f"CAN log {p}: {exc}; use a format python-can reads (.asc, .blf, .log, .trc, .csv)"
        ) from exc
    with reader:
        yield from reader


class CanLogSource:
    """Samples from a recorded CAN log (and NMEA file), on the log's own time base.

    Parameters
    ----------
    frames : path or iterable of can.Message
        A log file, or frames in time order.
    vehicle_id : str
        The bus.
    gps : path, iterable of str, or None
        NMEA lines (a file or lines); None takes position from the CAN bus.
    speed : float
        Replay speed: 1 real time, N times faster, 0 as fast as possible [1].
    settings : AssemblerSettings, optional
        Rate and staleness.
    decoder : CanDecoder, optional
        The decoder (default: the shipped DBC).
    route_id : str
        Scheduled route (``""`` unknown).
    max_gap_s : float
        A silence longer than this produces no samples [s].
    drivetrain : bool
        Whether the bus sends the traction inverter's voltage and current.
    """

    def __init__(
        self,
        frames: str | Path | Iterable[can.Message],
        vehicle_id: str,
        gps: str | Path | Iterable[str] | None = None,
        speed: float = 0.0,
        settings: AssemblerSettings | None = None,
        decoder: CanDecoder | None = None,
        route_id: str = "",
        max_gap_s: float = DEFAULT_MAX_GAP_S,
        drivetrain: bool = True,
    ) -> None:
        if not max_gap_s > 0:
            raise ValueError(f"max_gap_s must be > 0, got {max_gap_s}")
        for path in (frames, gps):
            if isinstance(path, str | Path) and not Path(path).is_file():
                raise OnboardError(
                    f"{'CAN log' if path is frames else 'NMEA file'} {path} does not exist; "
                    "give an existing file"
                )
        self.vehicle_id = vehicle_id
        self._frames = frames
        self._gps_lines = gps
        self.pacer = _Pacer(speed)
        self.decoder = decoder if decoder is not None else CanDecoder()
        self.gps = GpsTracker() if gps is not None else None
        self.nmea = NmeaParser()
        self.assembler = SampleAssembler(
            vehicle_id, self.decoder, self.gps, settings, route_id=route_id
        )
        self.max_gap_s = max_gap_s
        self.columns = frozenset(SAMPLE_FIELDS) if drivetrain else _NO_DRIVE
        self.gps_untimed = 0
        self._stopped = False

    def stop(self) -> None:
        """End :meth:`samples` after the current sample."""
        self._stopped = True

    def _events(self) -> Iterator[tuple[float, int, can.Message | GpsUpdate]]:
        frames: Iterable[can.Message] = (
            open_can_log(self._frames) if isinstance(self._frames, str | Path) else self._frames
        )
        can_events: Iterator[tuple[float, int, can.Message | GpsUpdate]] = (
            (float(m.timestamp), 0, m) for m in frames
        )
        if self._gps_lines is None:
            yield from can_events
            return
        lines: Iterable[str] = (
            read_nmea_lines(self._gps_lines)
            if isinstance(self._gps_lines, str | Path)
            else self._gps_lines
        )

        def gps_events() -> Iterator[tuple[float, int, can.Message | GpsUpdate]]:
            for line in lines:
                u = self.nmea.parse(line)
                if u is None:
                    continue
                if not math.isfinite(u.time_s):
                    self.gps_untimed += 1  # a GGA before any RMC: no date, no time base
                    continue
                yield u.time_s, 1, u

        yield from heapq.merge(can_events, gps_events(), key=lambda e: (e[0], e[1]))

    async def samples(self) -> AsyncIterator[Sample]:
        """The samples, one per tick from the first event to the last."""
        rate = self.assembler.settings.rate_hz
        asm = self.assembler
        decoder = self.decoder
        gps = self.gps
        k: int | None = None
        fed = False
        for t, _, item in self._events():
            if self._stopped:
                return
            if k is None:
                k = math.ceil(t * rate - 1e-6)
            if t - k / rate > self.max_gap_s:
                if fed:
                    await self.pacer.wait(k / rate)
                    yield asm.tick(k / rate)
                    fed = False
                k = math.ceil(t * rate - 1e-6)  # skip the silence
            while t > k / rate + 1e-9:
                tick = k / rate
                await self.pacer.wait(tick)
                yield asm.tick(tick)
                if self._stopped:
                    return
                fed = False
                k += 1
            if isinstance(item, can.Message):
                decoder.feed(item)
            elif gps is not None:
                gps.apply(item, item.time_s)
            fed = True
        if fed and k is not None and not self._stopped:
            await self.pacer.wait(k / rate)
            yield asm.tick(k / rate)


class CanBusSource:
    """Samples from a live python-can bus (and NMEA stream), on the wall clock.

    Parameters
    ----------
    bus : can.BusABC
        An open bus (``can.Bus(interface="socketcan", channel="can0")`` on a bus,
        ``interface="virtual"`` in tests). Closed by :meth:`samples` when ``own_bus``.
    vehicle_id : str
        The bus's vehicle id.
    gps : stream with readline, or None
        An NMEA stream (an opened serial device or file); read in a daemon thread.
    settings : AssemblerSettings, optional
        Rate and staleness.
    decoder : CanDecoder, optional
        The decoder (default: the shipped DBC).
    route_id : str
        Scheduled route (``""`` unknown).
    clock : callable
        Sample time (UNIX epoch, the clock python-can stamps frames with) [s].
    own_bus : bool
        Shut the bus down when the samples end.
    drivetrain : bool
        Whether the bus sends the traction inverter's voltage and current.
    """

    def __init__(
        self,
        bus: can.BusABC,
        vehicle_id: str,
        gps: IO[str] | IO[bytes] | None = None,
        settings: AssemblerSettings | None = None,
        decoder: CanDecoder | None = None,
        route_id: str = "",
        clock: Callable[[], float] = time.time,
        own_bus: bool = False,
        drivetrain: bool = True,
    ) -> None:
        self.bus = bus
        self.vehicle_id = vehicle_id
        self._gps_stream = gps
        self.decoder = decoder if decoder is not None else CanDecoder()
        self.gps = GpsTracker() if gps is not None else None
        self.nmea = NmeaParser()
        self.assembler = SampleAssembler(
            vehicle_id, self.decoder, self.gps, settings, route_id=route_id
        )
        self.clock = clock
        self.own_bus = own_bus
        self.columns = frozenset(SAMPLE_FIELDS) if drivetrain else _NO_DRIVE
        self._stopped = False

    def stop(self) -> None:
        """End :meth:`samples` at the next tick."""
        self._stopped = True

    def _on_frame(self, msg: can.Message) -> None:
        self.decoder.feed(msg)

    def _read_gps(self, loop: asyncio.AbstractEventLoop, stream: Any) -> None:
        for line in read_nmea_lines(stream):
            if self._stopped:
                return
            u = self.nmea.parse(line)
            if u is not None and self.gps is not None:
                loop.call_soon_threadsafe(self.gps.apply, u, self.clock())

    async def samples(self) -> AsyncIterator[Sample]:
        """One sample per tick until :meth:`stop`."""
        loop = asyncio.get_running_loop()
        notifier = can.Notifier(self.bus, [self._on_frame], timeout=0.1, loop=loop)
        if self._gps_stream is not None:
            threading.Thread(
                target=self._read_gps, args=(loop, self._gps_stream), daemon=True
            ).start()
        period = self.assembler.period_s
        try:
            next_tick = loop.time() + period
            for _ in count():
                if self._stopped:
                    return
                await asyncio.sleep(max(next_tick - loop.time(), 0.0))
                yield self.assembler.tick(self.clock())
                next_tick += period
                if next_tick < loop.time():  # overrun: skip the missed ticks
                    next_tick = loop.time() + period
        finally:
            notifier.stop()
            if self.own_bus:
                self.bus.shutdown()


class CsvSource:
    """One vehicle's samples of contract telemetry files, in time order.

    Parameters
    ----------
    paths : sequence of path
        Telemetry files (CSV or Parquet).
    vehicle_id : str, optional
        The vehicle to send; may be omitted when the files hold one vehicle.
    speed : float
        1 real time, N times faster, 0 as fast as possible [1].
    """

    def __init__(
        self,
        paths: Iterable[str | Path],
        vehicle_id: str | None = None,
        speed: float = 0.0,
    ) -> None:
        from busenergy.telemetry import read_telemetry

        table = read_telemetry(list(paths))
        vehicles = table.vehicles()
        if vehicle_id is None:
            if len(vehicles) != 1:
                raise OnboardError(
                    f"the telemetry holds {len(vehicles)} vehicles ({', '.join(vehicles[:10])}); "
                    "choose one with --vehicle-id"
                )
            vehicle_id = vehicles[0]
        elif vehicle_id not in vehicles:
            raise OnboardError(
                f"vehicle {vehicle_id!r} is not in the telemetry; vehicles there: "
                + ", ".join(vehicles[:10])
            )
        self.vehicle_id = vehicle_id
        self.table = table.select(vehicles=[vehicle_id])
        self.columns = frozenset(table.present) | {"time", "vehicle_id", "route_id"}
        self.pacer = _Pacer(speed)
        self._stopped = False

    def stop(self) -> None:
        """End :meth:`samples` after the current sample."""
        self._stopped = True

    async def samples(self) -> AsyncIterator[Sample]:
        """The vehicle's samples, paced by their times."""
        frame = self.table.frame
        cols = [
            frame[c].tolist()
            if c in ("vehicle_id", "route_id")
            else frame[c].astype(float).tolist()
            for c in SAMPLE_FIELDS
        ]
        for row in zip(*cols, strict=True):
            if self._stopped:
                return
            sample = Sample._make(row)
            await self.pacer.wait(sample.time)
            yield sample
