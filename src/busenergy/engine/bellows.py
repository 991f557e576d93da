"""A vehicle's bellow state in the engine (issue 12 point 2, MR-7): pure functions.

:class:`~busenergy.engine.vehicle.VehicleEngine` keeps the bellow pressures of its last
``bellow_window_s`` before departure; at departure :func:`departure_pressure` turns them
into the window's pressure (:func:`busenergy.estimators.bellows.trip_pressure` over all
samples of the window: the bus stands, boarding ends, so no speed filter) and the axles
present, :func:`departure_mass` into a mass measurement folded into the departure prior
(:func:`busenergy.estimators.kalman.measure`), and after a complete trip
:func:`after_trip` adds the pair (window pressure, the trip's final drive-train mass) to
the vehicle's calibration. State in, state out; the engine persists :class:`BellowState`
in the store (``load_bellow_state`` / ``save_bellow_state``, JSON text) and in its
snapshot.

Flags (trip output, docs/formats.md):

- ``bellows_unusable``: the vehicle has sent bellow pressures before, and this trip's
  window has a problem (no finite value on an axle it had, stuck, a jump, out of range):
  nothing measured, nothing learned.
- ``bellow_drift``: the trip's pair found the sensor drifted (the calibration dropped its
  history), or the trip departed while the calibration is learned again after a drift:
  the prior alone is used.

A vehicle that never sent a finite bellow value (telemetry without bellow columns) gets
no flag and no change: the engine runs exactly as with ``bellow_mass`` off.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from busenergy.estimators.base import ScalarState
from busenergy.estimators.bellows import (
    BellowCalibration,
    BellowParams,
    TripPressure,
    add_trip,
    bellow_mass,
    trip_pressure,
)
from busenergy.estimators.kalman import measure

#: Trip flags (docs/formats.md).
UNUSABLE = "bellows_unusable"
DRIFT = "bellow_drift"
#: Bellow masses outside this ratio to the prior are not believed (a calibration that
#: ran away, a sensor far off) [1].
MASS_RATIO_RANGE = (0.7, 1.5)
#: Share of the calibration's pressure range a departure pressure may lie beyond it before
#: it is read at the range's end [1].
EXTRAPOLATE_SHARE = 0.25


@dataclass(frozen=True)
class BellowState:
    """What the engine knows of a vehicle's bellows.

    Attributes
    ----------
    calibration : BellowCalibration
        The per-vehicle calibration and its history.
    axles : int
        Bit mask of the axles (1 front, 2 rear, 4 middle) the calibration's pressures sum
        over; 0 until the first usable window [1].
    relearning : bool
        A drift dropped the history and the calibration is not usable again yet.
    """

    calibration: BellowCalibration = BellowCalibration()
    axles: int = 0
    relearning: bool = False

    def to_json(self) -> str:
        """Plain JSON text (store, snapshot)."""
        return json.dumps(
            {
                "calibration": self.calibration.to_dict(),
                "axles": self.axles,
                "relearning": self.relearning,
            },
            sort_keys=True,
        )

    @classmethod
    def from_json(cls, text: str, params: BellowParams) -> BellowState:
        """Inverse of :meth:`to_json`; ValueError for malformed text."""
        try:
            body = json.loads(text)
            cal = BellowCalibration.from_dict(dict(body["calibration"]), params)
            return cls(cal, int(body["axles"]), bool(body["relearning"]))
        except (KeyError, TypeError, AttributeError, json.JSONDecodeError) as exc:
            raise ValueError(f"malformed bellow state ({type(exc).__name__}: {exc})") from exc


def params_for(min_trips: int, window_samples: int) -> BellowParams:
    """The calibration's parameters for a departure window: every sample counts (the bus
    stands), at least a third of the window's samples must be finite."""
    return BellowParams(
        move_speed_m_s=0.0,
        min_moving_samples=max(1, window_samples // 3),
        min_trips=min_trips,
        max_trips=max(60, min_trips),
    )


def departure_pressure(
    front_kpa: npt.ArrayLike,
    rear_kpa: npt.ArrayLike,
    middle_kpa: npt.ArrayLike,
    params: BellowParams,
) -> tuple[TripPressure, int]:
    """The departure window's pressure and the mask of the axles with a finite value
    (samples oldest first) [kPa, 1]."""
    axles = [np.asarray(a, dtype=np.float64) for a in (front_kpa, rear_kpa, middle_kpa)]
    mask = 0
    for bit, a in zip((1, 2, 4), axles, strict=True):
        if bool(np.any(np.isfinite(a))):
            mask |= bit
    speed = np.zeros(axles[0].shape)
    return trip_pressure(axles[0], axles[1], axles[2], speed, params), mask


def check_window(state: BellowState, tp: TripPressure, axles: int) -> tuple[bool, str]:
    """(usable, flag) of a departure window for this vehicle: a window without any finite
    value on a vehicle that never had one is no problem and no flag; an axle the
    calibration has and the window lacks is ``bellows_unusable``."""
    if axles == 0 and state.axles == 0:
        return False, ""
    if not tp.usable:
        return False, UNUSABLE
    if state.axles and axles != state.axles:
        return False, UNUSABLE
    return True, ""


def prior_sd_kg(cal: BellowCalibration, params: BellowParams) -> float:
    """The departure prior's spread: the robust spread (1.4826 MAD, floored) of the
    vehicle's past trip masses [kg]."""
    m = np.asarray(cal.masses_kg, dtype=np.float64)
    if m.size < 2:
        return math.nan
    sd = float(1.4826 * np.median(np.abs(m - np.median(m))))
    return max(sd, params.min_residual_sd_kg)


def departure_mass(
    state: BellowState,
    tp: TripPressure,
    axles: int,
    prior_mass_kg: float,
    params: BellowParams,
) -> tuple[float, float, str]:
    """(starting mass, bellow mass, flag) of a trip.

    The bellow mass (NaN when the window or the calibration is not usable; a pressure
    beyond the history's range by more than :data:`EXTRAPOLATE_SHARE` of it is read at
    that bound) is a second
    measurement of the mass at departure: ``kalman.measure`` of the prior (variance: the
    vehicle's trip-mass spread, :func:`prior_sd_kg`) with the calibration's residual
    variance. Without a usable bellow mass the starting mass is the prior, unchanged
    (bit for bit) [kg, kg, flag].
    """
    ok, flag = check_window(state, tp, axles)
    if not ok:
        return prior_mass_kg, math.nan, flag
    cal = state.calibration
    if not cal.usable:
        return prior_mass_kg, math.nan, DRIFT if state.relearning else ""
    # no extrapolation: a pressure beyond the history's range (widened by a quarter of it
    # on each side) is read at the range's end, where the fit is backed by trips
    lo, hi = min(cal.pressures_kpa), max(cal.pressures_kpa)
    margin = EXTRAPOLATE_SHARE * (hi - lo)
    p = min(max(tp.pressure_kpa, lo - margin), hi + margin)
    z, r = bellow_mass(cal, TripPressure(p))
    if not (math.isfinite(z) and math.isfinite(r) and prior_mass_kg > 0.0):
        return prior_mass_kg, math.nan, ""
    ratio = z / prior_mass_kg
    if not MASS_RATIO_RANGE[0] <= ratio <= MASS_RATIO_RANGE[1]:
        return prior_mass_kg, z, UNUSABLE
    sd0 = prior_sd_kg(cal, params)
    up = measure(ScalarState(prior_mass_kg, sd0 * sd0), z, r)
    return up.state.theta, z, ""


def after_trip(
    state: BellowState,
    tp: TripPressure,
    axles: int,
    mass_kg: float,
    params: BellowParams,
) -> tuple[BellowState, bool]:
    """The state after a complete trip whose window had pressure ``tp``, and whether its
    pair found a drift. Unusable windows and other axles change nothing."""
    if not tp.usable or axles == 0 or (state.axles and axles != state.axles):
        return state, False
    cal = add_trip(state.calibration, tp, mass_kg, params)
    if cal is state.calibration:
        return state, False
    drift = cal.resets > state.calibration.resets
    relearning = (state.relearning or drift) and not cal.usable
    return replace(state, calibration=cal, axles=axles, relearning=relearning), drift


__all__ = [
    "DRIFT",
    "UNUSABLE",
    "BellowState",
    "after_trip",
    "departure_mass",
    "departure_pressure",
    "params_for",
]
