"""Per-sample cleaning of one vehicle's telemetry stream (SYSTEM.md 2), O(1) per sample.

:class:`SampleCleaner` takes raw samples one at a time, in the vehicle's time order, and
keeps the cleaned state of the latest accepted sample in plain attributes (no object is
created per sample). What it does, and what it counts in :class:`CleaningCounters`:

- drops samples with a non-finite time (``bad_time``), a repeated time (``duplicate``)
  or a time before the previous one (``time_backwards``);
- holds the last valid latitude/longitude through NaN runs (``gps_held``) and the last
  valid heading (``heading_held``), the last valid speed (``speed_held``);
- distance from the odometer (relative to its first value, never decreasing:
  ``odometer_backwards``), or by integrating speed (trapezoid) when the odometer is
  absent or NaN (``distance_integrated``); an odometer that jumps back by more than
  ``odometer_reset_m`` was reset (``odometer_resets``) and distance continues from there;
- powers P_bat = V_bat I_bat, P_drive = V_drive I_drive, P_aux = P_bat - P_drive, and
  cumulative energies by the trapezoid rule between samples whose power is known;
  a sample with a NaN voltage or current adds no energy of its own (``power_missing``)
  and the interval is integrated when the next valid sample arrives;
- the feed's own rate: :attr:`SampleCleaner.typical_dt_s` is the median of the last
  :data:`RATE_WINDOW` sample intervals (refreshed after 4, 8, 16, 32 intervals, then every
  :data:`RATE_WINDOW`), so any rate from 0.2 Hz to 20 Hz, and irregular intervals, are
  judged against the feed itself, not against a fixed 10 Hz;
- every interval between valid power samples is integrated over its actual length,
  whatever the rate: with the trapezoid rule when samples are instantaneous values (the
  default), or, with ``interval_mean``, as the mean power over the interval since the
  previous sample (a feed that reports interval averages: the rectangle rule is then
  exact); an interval is a *gap* (``gaps``) only when it is
  long for this feed: longer than ``gap_factor`` times the typical interval and longer
  than ``gap_s``. A gap is integrated with the mean of the powers at both ends (an
  explicit estimate, never one sample's power for the whole gap) and reported through
  :attr:`SampleCleaner.gap_s`, so that the engine can replace it with its model's
  estimate and account for it;
- counts samples closer than ``fast_dt_s`` (``high_rate``: 20 Hz bursts).

Cumulative energies are over the whole stream; a trip's energy is a difference of two
cumulative values, so nothing needs resetting at trip boundaries.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

#: Result codes of :meth:`SampleCleaner.push`.
ACCEPTED = 0
DROPPED = 1

#: Sample intervals the feed's typical interval (their median) is taken over [1].
RATE_WINDOW = 64


@dataclass
class CleaningCounters:
    """How many samples were rejected or repaired, by reason."""

    accepted: int = 0
    bad_time: int = 0
    duplicate: int = 0
    time_backwards: int = 0
    gps_held: int = 0
    heading_held: int = 0
    speed_held: int = 0
    odometer_backwards: int = 0
    odometer_resets: int = 0
    distance_integrated: int = 0
    power_missing: int = 0
    drive_power_missing: int = 0
    gaps: int = 0
    high_rate: int = 0

    def to_dict(self) -> dict[str, int]:
        """Counter name -> count; ``samples`` is every sample pushed."""
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        out["samples"] = self.samples
        return out

    @property
    def samples(self) -> int:
        """Samples pushed: accepted plus dropped (not counted per sample: it is derived)."""
        return self.accepted + self.bad_time + self.duplicate + self.time_backwards

    def set_counts(self, counts: dict[str, Any]) -> None:
        """Set every counter from ``counts`` (as :meth:`to_dict` gives; ``samples`` is
        derived and ignored); a missing counter raises KeyError (engine snapshots)."""
        for f in fields(self):
            setattr(self, f.name, int(counts[f.name]))

    def add(self, other: CleaningCounters) -> None:
        """Add another vehicle's counters into these."""
        for f in fields(self):
            setattr(self, f.name, getattr(self, f.name) + getattr(other, f.name))


class SampleCleaner:
    """Streaming cleaner for one vehicle; see the module docstring.

    Parameters
    ----------
    has_drivetrain : bool
        False when the telemetry has no drive-train columns at all: drive and aux
        energies then stay NaN and the engine runs on battery power alone.
    gap_s : float
        Intervals between valid power samples up to this long are never gaps, whatever
        the feed's rate [s].
    gap_factor : float
        An interval longer than this many typical intervals of the feed (and than
        ``gap_s``) is a gap [1].
    fast_dt_s : float
        Intervals shorter than this count as a high-rate burst [s].
    interval_mean : bool
        Each sample's power is the mean over the interval since the previous valid power
        sample (not an instantaneous value).
    odometer_reset_m : float
        An odometer that goes back by more than this was reset (``odometer_resets``):
        distance continues from where it was; smaller steps back are held [m].

    Attributes (state of the latest accepted sample)
    ------------------------------------------------
    time_s, lat_deg, lon_deg, heading_deg, speed_m_s, distance_m : float
        Cleaned values; distance is cumulative over the stream [m].
    battery_energy_j, drive_energy_j, aux_energy_j : float
        Cumulative energies [J].
    battery_power_w, drive_power_w : float
        Last valid powers [W].
    dt_s : float
        Interval since the previous accepted sample [s].
    typical_dt_s : float
        The feed's typical sample interval: median of the last :data:`RATE_WINDOW`
        intervals; NaN until 4 intervals were seen [s].
    power_ok : bool
        The latest sample carried a valid battery power.
    gap_s : float
        Length of the gap bridged at this sample, 0 when none [s].
    gap_distance_m : float
        Distance covered during that gap [m].
    """

    __slots__ = (
        "odometer_reset_m",
        "has_drivetrain",
        "gap_limit_s",
        "gap_factor",
        "interval_mean",
        "fast_dt_s",
        "counters",
        "time_s",
        "lat_deg",
        "lon_deg",
        "heading_deg",
        "speed_m_s",
        "distance_m",
        "battery_energy_j",
        "drive_energy_j",
        "aux_energy_j",
        "battery_power_w",
        "drive_power_w",
        "dt_s",
        "gap_s",
        "gap_distance_m",
        "_odo_offset",
        "_t_power",
        "_d_power",
        "started",
        "_gap_bat_j",
        "_gap_drv_j",
        "repaired",
        "typical_dt_s",
        "power_ok",
        "_dts",
        "_n_dt",
    )

    def __init__(
        self,
        has_drivetrain: bool = True,
        gap_s: float = 1.0,
        fast_dt_s: float = 0.075,
        odometer_reset_m: float = 50.0,
        gap_factor: float = 5.0,
        interval_mean: bool = False,
    ) -> None:
        self.has_drivetrain = has_drivetrain
        self.interval_mean = interval_mean
        self.gap_limit_s = gap_s
        self.gap_factor = gap_factor
        self.fast_dt_s = fast_dt_s
        self.odometer_reset_m = odometer_reset_m
        self.counters = CleaningCounters()
        nan = math.nan
        self.time_s = nan
        self.lat_deg = nan
        self.lon_deg = nan
        self.heading_deg = nan
        self.speed_m_s = 0.0
        self.distance_m = 0.0
        self.battery_energy_j = 0.0
        self.drive_energy_j = 0.0 if has_drivetrain else nan
        self.aux_energy_j = 0.0 if has_drivetrain else nan
        self.battery_power_w = nan
        self.drive_power_w = nan
        self.dt_s = 0.0
        self.gap_s = 0.0
        self.gap_distance_m = 0.0
        self._odo_offset = nan
        self._t_power = nan
        self._d_power = 0.0
        self.started = False
        self._gap_bat_j = 0.0
        self._gap_drv_j = 0.0
        self.repaired = False
        self.typical_dt_s = nan
        self.power_ok = False
        self._dts = [0.0] * RATE_WINDOW
        self._n_dt = 0

    def push(
        self,
        time_s: float,
        lat_deg: float,
        lon_deg: float,
        heading_deg: float,
        speed_m_s: float,
        odometer_m: float,
        battery_voltage_v: float,
        battery_current_a: float,
        drive_voltage_v: float,
        drive_current_a: float,
    ) -> int:
        """Take one raw sample; return :data:`ACCEPTED` or :data:`DROPPED`.

        Parameters are the contract's columns (NaN for empty values): time [s], position
        [deg], heading [deg], speed [m/s], odometer [m], battery voltage [V] and current
        [A], drive-train voltage [V] and current [A].
        """
        c = self.counters
        last_t = self.time_s
        if time_s - time_s != 0.0:  # NaN or infinite
            c.bad_time += 1
            return DROPPED
        if self.started:
            if time_s == last_t:
                c.duplicate += 1
                return DROPPED
            if time_s < last_t:
                c.time_backwards += 1
                return DROPPED
            dt = time_s - last_t
        else:
            dt = 0.0
            self.started = True
        c.accepted += 1
        repaired = False
        if dt > 0.0:
            if dt < self.fast_dt_s:
                c.high_rate += 1
            # the feed's own rate: median of the last RATE_WINDOW intervals
            k = self._n_dt
            self._dts[k % RATE_WINDOW] = dt
            k += 1
            self._n_dt = k
            if k % RATE_WINDOW == 0 or (k < RATE_WINDOW and (k & (k - 1)) == 0 and k >= 4):
                self._refresh_rate(k)
        self.dt_s = dt
        self.time_s = time_s
        # position and heading: hold through NaN or infinite values (x - x is 0 only when finite)
        if lat_deg - lat_deg == 0.0 and lon_deg - lon_deg == 0.0:
            self.lat_deg = lat_deg
            self.lon_deg = lon_deg
        else:
            c.gps_held += 1
            repaired = True
        if heading_deg - heading_deg == 0.0:
            self.heading_deg = heading_deg % 360.0
        else:
            c.heading_held += 1
            repaired = True
        prev_speed = self.speed_m_s
        if speed_m_s - speed_m_s == 0.0 and speed_m_s > -1e3:
            speed = speed_m_s if speed_m_s > 0.0 else 0.0
            self.speed_m_s = speed
        else:
            c.speed_held += 1
            speed = prev_speed
            repaired = True
        # distance: odometer when valid, else integrate speed
        d = self.distance_m
        if odometer_m - odometer_m == 0.0:
            if self._odo_offset != self._odo_offset:  # first valid odometer reading
                self._odo_offset = odometer_m - d
            # after a NaN run the odometer is trusted again (it is better than integration)
            d_new = odometer_m - self._odo_offset
            if d_new < d - self.odometer_reset_m:
                # the odometer was reset (a new log, a replaced unit): continue from here
                c.odometer_resets += 1
                self._odo_offset = odometer_m - d
                d_new = d
            elif d_new < d:
                c.odometer_backwards += 1
                repaired = True
                d_new = d
        else:
            c.distance_integrated += 1
            d_new = d + 0.5 * (prev_speed + speed) * dt
        self.distance_m = d_new
        # powers and energies
        p_bat = battery_voltage_v * battery_current_a
        self.gap_s = 0.0
        if p_bat - p_bat == 0.0:
            if self.has_drivetrain:
                p_drv = drive_voltage_v * drive_current_a
                if p_drv - p_drv != 0.0:
                    c.drive_power_missing += 1
                    repaired = True
                    p_drv = self.drive_power_w if self.drive_power_w == self.drive_power_w else 0.0
            else:
                p_drv = math.nan
            t_prev = self._t_power
            self.power_ok = True
            if t_prev == t_prev:
                span = time_s - t_prev
                # a gap is an interval long for this feed (an unknown rate: none yet)
                if span > self.gap_limit_s and span > self.gap_factor * self.typical_dt_s:
                    c.gaps += 1
                    self.gap_s = span
                    self.gap_distance_m = d_new - self._d_power
                if self.interval_mean:
                    e_bat = span * p_bat
                else:
                    e_bat = 0.5 * span * (self.battery_power_w + p_bat)
                self.battery_energy_j += e_bat
                self._gap_bat_j = e_bat
                if self.has_drivetrain:
                    if self.interval_mean:
                        e_drv = span * p_drv
                    else:
                        e_drv = 0.5 * span * (self.drive_power_w + p_drv)
                    self.drive_energy_j += e_drv
                    self.aux_energy_j += e_bat - e_drv
                    self._gap_drv_j = e_drv
            self.battery_power_w = p_bat
            self.drive_power_w = p_drv
            self._t_power = time_s
            self._d_power = d_new
        else:
            c.power_missing += 1
            repaired = True
            self.power_ok = False
        self.repaired = repaired
        return ACCEPTED

    def _refresh_rate(self, n_intervals: int) -> None:
        """Typical interval = median of the intervals in the window [s]."""
        n = n_intervals if n_intervals < RATE_WINDOW else RATE_WINDOW
        window = sorted(self._dts[:n])
        half = n // 2
        self.typical_dt_s = window[half] if n % 2 else 0.5 * (window[half - 1] + window[half])

    @property
    def gap_energy_j(self) -> float:
        """Battery energy booked for the gap just reported (after any replacement) [J]."""
        return self._gap_bat_j

    def replace_gap_energy(self, drive_energy_j: float, aux_energy_j: float) -> None:
        """Replace the energy just bridged over a gap with a better estimate [J].

        Called by the engine right after :meth:`push` reported a gap (``gap_s > 0``),
        with the model's drive energy for the distance covered and its aux energy for the
        time. The battery energy of the gap becomes their sum.
        """
        if self.gap_s <= 0.0:
            return
        self.battery_energy_j += (drive_energy_j + aux_energy_j) - self._gap_bat_j
        if self.has_drivetrain:
            self.drive_energy_j += drive_energy_j - self._gap_drv_j
            self.aux_energy_j += aux_energy_j - (self._gap_bat_j - self._gap_drv_j)
        self._gap_bat_j = drive_energy_j + aux_energy_j
        self._gap_drv_j = drive_energy_j

    # ------------------------------------------------------------------ state (snapshots)
    def get_state(self) -> dict[str, Any]:
        """Every field of the cleaner as plain data, for :mod:`busenergy.engine.snapshot`.

        Floats are returned as they are (exact), the rate window ``dts`` as a list of
        floats, the counters as :meth:`CleaningCounters.to_dict` gives them.
        """
        return {
            "has_drivetrain": self.has_drivetrain,
            "interval_mean": self.interval_mean,
            "gap_limit_s": self.gap_limit_s,
            "gap_factor": self.gap_factor,
            "fast_dt_s": self.fast_dt_s,
            "odometer_reset_m": self.odometer_reset_m,
            "counters": self.counters.to_dict(),
            "time_s": self.time_s,
            "lat_deg": self.lat_deg,
            "lon_deg": self.lon_deg,
            "heading_deg": self.heading_deg,
            "speed_m_s": self.speed_m_s,
            "distance_m": self.distance_m,
            "battery_energy_j": self.battery_energy_j,
            "drive_energy_j": self.drive_energy_j,
            "aux_energy_j": self.aux_energy_j,
            "battery_power_w": self.battery_power_w,
            "drive_power_w": self.drive_power_w,
            "dt_s": self.dt_s,
            "gap_s": self.gap_s,
            "gap_distance_m": self.gap_distance_m,
            "odo_offset": self._odo_offset,
            "t_power": self._t_power,
            "d_power": self._d_power,
            "started": self.started,
            "gap_bat_j": self._gap_bat_j,
            "gap_drv_j": self._gap_drv_j,
            "repaired": self.repaired,
            "typical_dt_s": self.typical_dt_s,
            "power_ok": self.power_ok,
            "dts": list(self._dts),
            "n_dt": self._n_dt,
        }

    def set_state(self, state: dict[str, Any]) -> None:
        """Inverse of :meth:`get_state`: this cleaner continues exactly where that one was.

        Raises KeyError, TypeError or ValueError for a state that is incomplete or of the
        wrong shape (the snapshot module turns them into a SnapshotError).
        """
        dts = [float(x) for x in state["dts"]]
        if len(dts) != RATE_WINDOW:
            raise ValueError(f"rate window of {len(dts)} intervals, expected {RATE_WINDOW}")
        counters = CleaningCounters()
        counters.set_counts(state["counters"])
        self.has_drivetrain = bool(state["has_drivetrain"])
        self.interval_mean = bool(state["interval_mean"])
        self.gap_limit_s = float(state["gap_limit_s"])
        self.gap_factor = float(state["gap_factor"])
        self.fast_dt_s = float(state["fast_dt_s"])
        self.odometer_reset_m = float(state["odometer_reset_m"])
        self.counters = counters
        self.time_s = float(state["time_s"])
        self.lat_deg = float(state["lat_deg"])
        self.lon_deg = float(state["lon_deg"])
        self.heading_deg = float(state["heading_deg"])
        self.speed_m_s = float(state["speed_m_s"])
        self.distance_m = float(state["distance_m"])
        self.battery_energy_j = float(state["battery_energy_j"])
        self.drive_energy_j = float(state["drive_energy_j"])
        self.aux_energy_j = float(state["aux_energy_j"])
        self.battery_power_w = float(state["battery_power_w"])
        self.drive_power_w = float(state["drive_power_w"])
        self.dt_s = float(state["dt_s"])
        self.gap_s = float(state["gap_s"])
        self.gap_distance_m = float(state["gap_distance_m"])
        self._odo_offset = float(state["odo_offset"])
        self._t_power = float(state["t_power"])
        self._d_power = float(state["d_power"])
        self.started = bool(state["started"])
        self._gap_bat_j = float(state["gap_bat_j"])
        self._gap_drv_j = float(state["gap_drv_j"])
        self.repaired = bool(state["repaired"])
        self.typical_dt_s = float(state["typical_dt_s"])
        self.power_ok = bool(state["power_ok"])
        self._dts = dts
        self._n_dt = int(state["n_dt"])
