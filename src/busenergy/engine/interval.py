"""The 90 % interval of a projection (issue 12 point 6): a pure function.

Two sources of doubt about the trip's final energy, added up:

- **past trips**: at each progress point the 5 % and 95 % quantiles of past trips'
  error of the projection in % of the trip's expected (normative) energy,
  (final measured - projected) / |normative|, tabulated at progress 0, 0.1, ..., 1.0
  (``EngineSettings.interval_low_pct`` / ``interval_high_pct``,
  calibrated by :func:`busenergy.evaluate.interval.calibrate_interval`). They carry
  everything the model does not know: load, weather, traffic, driver, the trip-to-trip
  spread of the remainder. They scale with the normative energy, not with the
  projection: that is fixed for the trip and positive, where a projection can pass near
  zero (a regenerating downhill direction) and a share of it would collapse the band.
- **the filters**: the mass and aux-gain variances P of the two estimators times the
  remaining reference integrals, s^2 = (psi_rest)^2 P_mass + (aux_rest)^2 P_gain [kWh^2],
  widening each side by z s (``EngineSettings.interval_filter_z``; 0 leaves it out).

Both engines (``engine/vehicle.py`` and the numba kernel ``engine/batch/_kernel.py``)
compute this inline, operation for operation; :func:`projection_interval` is the
reference the tests hold them to.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

#: Spacing of the interval tables' progress points [1].
INTERVAL_STEP = 0.1


def table_share(table: Sequence[float], progress: float) -> float:
    """A progress table's value at ``progress``: linear between points 0, 0.1, ..., 1.0,
    the end values outside [0, 1] [%]."""
    last = len(table) - 1
    x = progress * last
    if not x > 0.0:  # also NaN
        return table[0]
    i = int(x)
    if i >= last:
        return table[last]
    v0 = table[i]
    return v0 + (x - i) * (table[i + 1] - v0)


def filter_sd_kwh(
    psi_rest_kwh_kg: float,
    mass_p_kg2: float,
    aux_rest_kwh: float,
    gain_p: float,
) -> float:
    """Standard deviation of the remainder from the filters' variances [kWh].

    Parameters
    ----------
    psi_rest_kwh_kg : float
        Reference drive integral still ahead, psi_tot - psi_so_far [kWh/kg].
    mass_p_kg2 : float
        The mass filter's P [kg^2].
    aux_rest_kwh : float
        Reference auxiliary energy still ahead (at the trip's pace) [kWh].
    gain_p : float
        The aux-gain filter's P [1]; 0 when the gain is not estimated (battery only).
    """
    v = psi_rest_kwh_kg * psi_rest_kwh_kg * mass_p_kg2 + aux_rest_kwh * aux_rest_kwh * gain_p
    return math.sqrt(v) if v > 0.0 else 0.0


def projection_interval(
    projected_kwh: float,
    normative_kwh: float,
    progress: float,
    low_pct: Sequence[float],
    high_pct: Sequence[float],
    filter_sd: float = 0.0,
    z: float = 0.0,
) -> tuple[float, float]:
    """The 90 % interval (low, high) of a projection [kWh].

    low = projected + |normative| low_pct(progress) / 100 - z s,
    high = projected + |normative| high_pct(progress) / 100 + z s.

    Parameters
    ----------
    projected_kwh : float
        The projection of the trip's energy [kWh].
    normative_kwh : float
        The trip's offline (normative) estimate [kWh].
    progress : float
        Distance over the reference length [1].
    low_pct, high_pct : sequence of float
        The 5 % and 95 % quantile tables at progress 0, 0.1, ..., 1.0 [%].
    filter_sd : float
        :func:`filter_sd_kwh` [kWh].
    z : float
        Filter standard deviations added on each side [1].
    """
    widen = z * filter_sd
    kwh_per_pct = 0.01 * abs(normative_kwh)
    lo = projected_kwh + kwh_per_pct * table_share(low_pct, progress) - widen
    hi = projected_kwh + kwh_per_pct * table_share(high_pct, progress) + widen
    return lo, hi


__all__ = ["INTERVAL_STEP", "filter_sd_kwh", "projection_interval", "table_share"]
