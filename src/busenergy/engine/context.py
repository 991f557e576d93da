"""A trip's context at departure: the route's context model turned into factors (issue 12).

Both engines (:class:`~busenergy.engine.vehicle.VehicleEngine` and
:class:`~busenergy.engine.batch.fleet.BatchFleet`) call :func:`start_prior` at each trip
start (in Python; the kernel takes the results from its state arrays) when
``EngineSettings.context_profiles`` is on and the route's base profile carries a context
model (:mod:`busenergy.profiles.context`, fitted at ``profile build``), and the bus has
reported an ambient temperature (else every factor is 1, as before). Pure function.

What the factors do:

- ``aux_factor`` [1] is the reference the aux gain starts from (point 4): the auxiliary
  power the model expects at the current ambient temperature over its training mean.
- ``mass_factor`` [1] is the reference the mass starts from, as a ratio to the route's
  reference mass: drive energy per kg at this temperature and in this cell over the
  mean (only on the base profile, see below).
- ``pace_factor`` [1] scales the expected remaining running time (point 5): the
  cell's running time over the route's mean. The engine's pace is
  ``pace_factor + (elapsed / reference time so far - pace_factor) * progress``: the
  remaining auxiliary energy follows the time profile times the context's pace at
  departure, and the delay so far as the trip goes on.

The departure prior (:mod:`busenergy.engine.prior`) carries the last trip's deviations
from these references, not from 1 (:func:`~busenergy.engine.prior.departure_prior`'s
``mass_ref`` and ``gain_ref``): a cold day the last trip already showed is not counted
twice.

An updated profile (learning) has already moved towards the recent trips' context: the
aux and pace factors are divided by its ratio to the base profile the model was fitted
with (mean aux power, reference duration). Its drive energy per kg is referred to the
estimated masses of the trips it learned from, not to the reference mass, so its ratio to
the base says nothing about the context: the mass factor is 1 on an updated profile.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from busenergy.profiles.context import ContextModel, cell_of
from busenergy.profiles.profile import ProfileLookup

#: Factors are bounded to this range [1].
FACTOR_BOUNDS = (0.5, 2.0)


@dataclass(frozen=True)
class StartContext:
    """What the context says about one trip at departure.

    Attributes
    ----------
    aux_factor, mass_factor, pace_factor : float
        See the module docstring [1].
    cell : str
        The departure's cell (``weekday/2``), ``""`` when unknown.
    ambient_c : float
        The ambient temperature used (NaN: none known) [degC].
    """

    aux_factor: float = 1.0
    mass_factor: float = 1.0
    pace_factor: float = 1.0
    cell: str = ""
    ambient_c: float = math.nan


#: No context: every factor 1.
NEUTRAL = StartContext()


def _bound(x: float) -> float:
    lo, hi = FACTOR_BOUNDS
    if not math.isfinite(x):
        return 1.0
    return lo if x < lo else hi if x > hi else x


def _ratio(base: float, active: float) -> float:
    if math.isfinite(base) and math.isfinite(active) and base > 0.0 and active > 0.0:
        return base / active
    return 1.0


def start_prior(
    model: ContextModel | None,
    lookup: ProfileLookup,
    profile_kind: str,
    ambient_c: float,
    departure_time_s: float,
) -> StartContext:
    """The context factors of a trip departing now.

    Parameters
    ----------
    model : ContextModel or None
        The route's context model (None: :data:`NEUTRAL`).
    lookup : ProfileLookup
        The profile the trip runs on.
    profile_kind : str
        Its kind (``base``, ``updated``, ``prior``).
    ambient_c : float
        Ambient temperature at departure, NaN when not known [degC].
    departure_time_s : float
        Departure (anchor) time, epoch [s].

    Returns
    -------
    StartContext
        Factors within :data:`FACTOR_BOUNDS`; 1 for a part the model lacks.
        :data:`NEUTRAL` when no ambient temperature is known: telemetry without the
        column starts trips exactly as before (the cells alone made the departure error
        worse on line 401 trained in January, held out in July: 6.61 -> 7.17 %,
        ``benchmarks/bench_context.py --no-ambient``; BT in January 3.80 -> 3.72 %).
    """
    if model is None or model.empty or not math.isfinite(ambient_c):
        return NEUTRAL
    cell = cell_of(departure_time_s, model.utc_offset_h)
    aux = 1.0 if model.aux is None else model.aux.factor(ambient_c)
    pace = model.pace.factor(cell) if cell else 1.0
    mass = 1.0
    if profile_kind == "base":
        if model.drive is not None:
            mass = model.drive.factor(ambient_c)
        if cell:
            mass *= model.load.factor(cell)
    else:
        aux *= _ratio(model.base_aux_power_w, lookup.aux_power_mean_w)
        pace *= _ratio(model.base_duration_s, lookup.duration_s)
    return StartContext(_bound(aux), _bound(mass), _bound(pace), cell, ambient_c)
