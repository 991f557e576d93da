"""Mass from the bellow pressures (MR-7, issue 12 point 2): pure functions, immutable state.

The air-suspension bellows carry the sprung mass, so on each axle the pressure grows
linearly with the load on it: ``p = (axle load - unsprung) g / (bellows * area)``. Neither
the bellow area nor the axle shares are known for a bus of any manufacturer (GR-2), so a
per-vehicle **calibration** ``mass = a + b * pressure`` is learned from past trips: the
pressure of a trip (:func:`trip_pressure`: the sum over the axles present of each axle's
median while moving, so kneeling at stops and the pitch while accelerating leave it
alone) against the drive-train filter's final mass estimate of the same trip.

Robustness (a drifting or dead sensor is normal input):

- :func:`trip_pressure` flags a trip's signal ``no_bellows`` (no finite value on any
  axle), ``stuck`` (an axle that moves less than ``stuck_range_kpa`` over a moving trip:
  the real signal has sensor noise and passengers), ``jump`` (a step larger than
  ``jump_kpa`` between two moving samples; kneeling at a stop is a real, large step) or
  ``out_of_range``; a flagged trip is not learned
  from and gives no measurement.
- :func:`calibrate` fits ``a`` and ``b`` robustly (Theil-Sen slope, median intercept:
  a few wrong mass estimates do not tilt it), and its residual spread from the median
  absolute deviation. It is usable only after ``min_trips`` trips whose pressures span
  ``min_spread_kpa`` (else the slope is not identified).
- :func:`add_trip` keeps the last ``max_trips`` pairs; when the last ``drift_trips``
  residuals all lie on one side beyond ``drift_z`` spreads (a sensor that drifts, a bellow
  replaced), the history before them is dropped, so the calibration starts again and
  needs ``min_trips`` trips before it is used.

:func:`bellow_mass` turns a pressure into a mass and its variance (the calibration's
residual variance), and :func:`busenergy.estimators.kalman.measure` folds it into the mass
filter as a second measurement (``z = mass``, ``H = 1``). Units: pressures in kPa (sum
over axles), masses in kg, the slope in kg/kPa.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from busenergy.errors import InputError

FloatArray = npt.NDArray[np.float64]

#: Problems :func:`trip_pressure` reports.
NO_BELLOWS = "no_bellows"
STUCK = "stuck"
JUMP = "jump"
OUT_OF_RANGE = "out_of_range"


@dataclass(frozen=True)
class BellowParams:
    """Tuning of the bellow calibration.

    Attributes
    ----------
    move_speed_m_s : float
        Samples at or above this speed are "moving" (no kneeling) [m/s].
    min_moving_samples : int
        Fewer moving samples with pressures than this: no trip pressure [1].
    stuck_range_kpa : float
        An axle whose pressure range (max - min) over the moving samples is below this is
        stuck [kPa].
    jump_kpa : float
        A step between two consecutive finite moving samples larger than this is a jump
        [kPa].
    pressure_range_kpa : tuple of float
        Plausible range of one axle's pressure [kPa].
    min_trips : int
        Trips before a calibration is used [1].
    max_trips : int
        Trips kept in a calibration's history [1].
    min_spread_kpa : float
        Range of the history's pressures below which the slope is not identified [kPa].
    drift_trips : int
        Consecutive one-sided residuals that mean the sensor drifted [1].
    drift_z : float
        Residual size, in residual spreads, that counts for a drift [1].
    min_residual_sd_kg : float
        Floor of the residual spread (a perfect fit of a few trips is not believed) [kg].
    """

    move_speed_m_s: float = 1.0
    min_moving_samples: int = 50
    stuck_range_kpa: float = 0.5
    jump_kpa: float = 80.0
    pressure_range_kpa: tuple[float, float] = (20.0, 1500.0)
    min_trips: int = 8
    max_trips: int = 60
    min_spread_kpa: float = 10.0
    drift_trips: int = 4
    drift_z: float = 2.5
    min_residual_sd_kg: float = 100.0

    def __post_init__(self) -> None:
        lo, hi = self.pressure_range_kpa
        checks = {
            "move_speed_m_s": self.move_speed_m_s >= 0.0,
            "min_moving_samples": self.min_moving_samples >= 1,
            "stuck_range_kpa": self.stuck_range_kpa >= 0.0,
            "jump_kpa": self.jump_kpa > 0.0,
            "pressure_range_kpa": 0.0 <= lo < hi,
            "min_trips": self.min_trips >= 3,
            "max_trips": self.max_trips >= self.min_trips,
            "min_spread_kpa": self.min_spread_kpa >= 0.0,
            "drift_trips": self.drift_trips >= 2,
            "drift_z": self.drift_z > 0.0,
            "min_residual_sd_kg": self.min_residual_sd_kg > 0.0,
        }
        bad = [name for name, ok in checks.items() if not ok]
        if bad:
            raise InputError(f"BellowParams: invalid {', '.join(bad)} ({self!r})")


@dataclass(frozen=True)
class TripPressure:
    """One trip's bellow pressure.

    Attributes
    ----------
    pressure_kpa : float
        Sum over the axles present of each axle's median pressure while moving; NaN when
        the trip has a problem [kPa].
    problems : tuple of str
        ``no_bellows``, ``stuck``, ``jump``, ``out_of_range``; empty when usable.
    """

    pressure_kpa: float
    problems: tuple[str, ...] = ()

    @property
    def usable(self) -> bool:
        """True when the pressure can be learned from and measured with."""
        return not self.problems and math.isfinite(self.pressure_kpa)


def trip_pressure(
    front_kpa: npt.ArrayLike,
    rear_kpa: npt.ArrayLike,
    middle_kpa: npt.ArrayLike,
    speed_m_s: npt.ArrayLike,
    params: BellowParams = BellowParams(),
) -> TripPressure:
    """A trip's (or a departure window's) bellow pressure and its problems.

    Parameters
    ----------
    front_kpa, rear_kpa, middle_kpa : array_like
        Bellow pressures per sample, shape (n_samples,); NaN where missing (a bus without
        a middle axle sends NaN or nothing there: an all-NaN axle is left out) [kPa].
    speed_m_s : array_like
        Speed per sample, shape (n_samples,) [m/s].
    params : BellowParams
        Thresholds.

    Returns
    -------
    TripPressure
        The pressure sum [kPa] or NaN with the problems found.
    """
    v = np.asarray(speed_m_s, dtype=np.float64)
    axles = [np.asarray(a, dtype=np.float64) for a in (front_kpa, rear_kpa, middle_kpa)]
    for a in axles:
        if a.shape != v.shape:
            raise InputError(
                f"trip_pressure: bellow arrays must have the speed's shape {v.shape}, "
                f"got {a.shape}"
            )
    present = [a for a in axles if np.any(np.isfinite(a))]
    if not present:
        return TripPressure(math.nan, (NO_BELLOWS,))
    moving = v >= params.move_speed_m_s
    problems: list[str] = []
    total = 0.0
    lo, hi = params.pressure_range_kpa
    for a in present:
        ok = np.isfinite(a)
        m = a[moving & ok]
        # steps while moving only: kneeling at a stop drops the front by almost half
        steps = np.abs(np.diff(m))
        if steps.size and float(steps.max()) > params.jump_kpa:
            problems.append(JUMP)
        if m.size < params.min_moving_samples:
            problems.append(NO_BELLOWS)
            continue
        if float(m.max() - m.min()) < params.stuck_range_kpa:
            problems.append(STUCK)
        med = float(np.median(m))
        if not lo <= med <= hi:
            problems.append(OUT_OF_RANGE)
        total += med
    found = tuple(sorted(set(problems)))
    return TripPressure(math.nan if found else total, found)


@dataclass(frozen=True)
class BellowCalibration:
    """A vehicle's calibration ``mass = intercept + slope * pressure`` and its history.

    Attributes
    ----------
    pressures_kpa, masses_kg : tuple of float
        The trips learned from, oldest first: trip pressure [kPa] and the drive-train
        filter's final mass estimate [kg].
    intercept_kg : float
        ``a``; NaN until usable [kg].
    slope_kg_per_kpa : float
        ``b``; NaN until usable [kg/kPa].
    residual_sd_kg : float
        Robust spread of the residuals (1.4826 MAD, floored); NaN until usable [kg].
    resets : int
        Times a drift dropped the history [1].
    """

    pressures_kpa: tuple[float, ...] = ()
    masses_kg: tuple[float, ...] = ()
    intercept_kg: float = math.nan
    slope_kg_per_kpa: float = math.nan
    residual_sd_kg: float = math.nan
    resets: int = 0

    def __post_init__(self) -> None:
        if len(self.pressures_kpa) != len(self.masses_kg):
            raise InputError(
                "BellowCalibration: pressures_kpa and masses_kg must have the same length, "
                f"got {len(self.pressures_kpa)} and {len(self.masses_kg)}"
            )

    @property
    def n_trips(self) -> int:
        """Trips in the history [1]."""
        return len(self.pressures_kpa)

    @property
    def usable(self) -> bool:
        """True when the fit may be used (enough trips with enough spread)."""
        return math.isfinite(self.slope_kg_per_kpa) and math.isfinite(self.residual_sd_kg)

    def to_dict(self) -> dict[str, object]:
        """Plain data (for a store)."""
        return {
            "pressures_kpa": list(self.pressures_kpa),
            "masses_kg": list(self.masses_kg),
            "resets": self.resets,
        }

    @classmethod
    def from_dict(
        cls, data: dict[str, object], params: BellowParams = BellowParams()
    ) -> BellowCalibration:
        """Inverse of :meth:`to_dict`; the fit is recomputed from the history."""
        p = tuple(float(x) for x in data["pressures_kpa"])  # type: ignore[attr-defined]
        m = tuple(float(x) for x in data["masses_kg"])  # type: ignore[attr-defined]
        resets = int(data.get("resets", 0))  # type: ignore[call-overload]
        return calibrate(p, m, params, resets)


def calibrate(
    pressures_kpa: tuple[float, ...],
    masses_kg: tuple[float, ...],
    params: BellowParams = BellowParams(),
    resets: int = 0,
) -> BellowCalibration:
    """Fit ``mass = a + b * pressure`` robustly to a history (see the module docstring).

    Returns an unusable calibration (NaN fit) with fewer than ``min_trips`` trips, a
    pressure range below ``min_spread_kpa`` or a non-positive slope [kg, kg/kPa].
    """
    p = np.asarray(pressures_kpa, dtype=np.float64)
    m = np.asarray(masses_kg, dtype=np.float64)
    base = BellowCalibration(tuple(p.tolist()), tuple(m.tolist()), resets=resets)
    if p.size < params.min_trips or float(p.max() - p.min()) < params.min_spread_kpa:
        return base
    from scipy import stats  # here: importing the engine loads no scipy (batch warm-up)

    slope = float(stats.theilslopes(m, p).slope)
    if not (math.isfinite(slope) and slope > 0.0):
        return base
    intercept = float(np.median(m - slope * p))
    resid = m - (intercept + slope * p)
    sd = max(
        float(1.4826 * np.median(np.abs(resid - np.median(resid)))), params.min_residual_sd_kg
    )
    return replace(base, intercept_kg=intercept, slope_kg_per_kpa=slope, residual_sd_kg=sd)


def add_trip(
    cal: BellowCalibration,
    pressure: TripPressure,
    mass_kg: float,
    params: BellowParams = BellowParams(),
) -> BellowCalibration:
    """The calibration after a trip: its (pressure, mass) pair added, drift checked.

    A trip whose pressure is not usable or whose mass is not finite and positive changes
    nothing. After the pair is added, when the calibration was usable and the last
    ``drift_trips`` residuals (against the fit before them) all exceed ``drift_z`` spreads
    on the same side, the history keeps only those trips (``resets`` + 1).
    """
    if not pressure.usable or not (math.isfinite(mass_kg) and mass_kg > 0.0):
        return cal
    p = (*cal.pressures_kpa, pressure.pressure_kpa)[-params.max_trips :]
    m = (*cal.masses_kg, float(mass_kg))[-params.max_trips :]
    k = params.drift_trips
    if len(p) > k:
        before = calibrate(p[:-k], m[:-k], params)
        if before.usable:
            fit = before.intercept_kg + before.slope_kg_per_kpa * np.asarray(p[-k:])
            r = (np.asarray(m[-k:]) - fit) / before.residual_sd_kg
            if bool(np.all(r > params.drift_z)) or bool(np.all(r < -params.drift_z)):
                return calibrate(p[-k:], m[-k:], params, cal.resets + 1)
    return calibrate(p, m, params, cal.resets)


def bellow_mass(cal: BellowCalibration, pressure: TripPressure) -> tuple[float, float]:
    """(mass, variance) the calibration gives for a pressure; (NaN, NaN) when either is not
    usable [kg, kg^2]."""
    if not (cal.usable and pressure.usable):
        return math.nan, math.nan
    mass = cal.intercept_kg + cal.slope_kg_per_kpa * pressure.pressure_kpa
    return mass, cal.residual_sd_kg * cal.residual_sd_kg
