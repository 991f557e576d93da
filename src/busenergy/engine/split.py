"""Auxiliary and drive energy without drive-train columns (issue 8, battery-only mode).

A feed with battery power only says nothing directly about how much of it drove the
wheels. (our call, issue 8) The split is read from the standstills: while the bus stands
(cleaned speed at most ``EngineSettings.stand_speed_m_s``) its traction motor does no work,
so the battery power there is auxiliary power (base load, doors, compressor, HVAC). Of
the options the issue names this is the one that needs no model of the bus:

- door and HVAC patterns would need the door signal or the cabin temperature, which the
  contract's telemetry does not carry;
- a regressor on motoring energy only (the mass filter's gate) keeps the mass filter from
  learning where it has no information, but leaves the auxiliary energy inside the
  "drive" reference: a warm day's HVAC is then read as a heavier bus and projected onto
  the rest of the route in proportion to its grade, not its duration;
- standstills are frequent on a bus route (stops, signals: a third of the time or more),
  short and spread over the trip, so their mean power follows the auxiliary load as it
  changes. It overstates the moving auxiliary power by the door-open load and the
  compressor refills after door events (a few %); the reference trips are split by the
  same rule, so the ratio the aux filter learns (trip against reference) carries no such
  bias, only the split of the reference does.

So, per trip: ``stand_e_j`` (battery energy over standstill intervals so far) and
``stand_s`` (their duration) give the auxiliary power estimate stand_e / stand_s, and the
auxiliary energy so far is the standstill energy itself plus that power over the moving
time, :func:`battery_only_aux_j`. That split goes into the trip's recorder (so profiles
built from battery-only trips carry a drive and an auxiliary part like drive-train ones)
and is the drive measurement the mass filter learns from (battery - auxiliary, on
motoring samples). The aux-gain filter learns only from standstills: regressor the
reference auxiliary energy over the same standstill intervals, measurement the battery
energy over them (:class:`busenergy.engine.vehicle.VehicleEngine`, and the batch kernel's
``_estimate`` the same way).

The function below is the trip-end part both engines share; the per-sample part is
inlined in ``VehicleEngine._estimate`` and the kernel.
"""

from __future__ import annotations

#: Flag of a trip during which the battery was charged while the bus stood (a layover
#: charger inside the detected trip, e.g. a bus that passed through the start zone on its
#: way to the charger): not learned from, and left out of issue 8's guarantee scoring.
CHARGING = "charging"


def battery_only_aux_j(
    elapsed_s: float, stand_e_j: float, stand_s: float, last_aux_j: float
) -> float:
    """Auxiliary energy since trip start from the standstills, battery power only [J].

    The standstill energy plus the mean standstill power over the time moving; before the
    first standstill none (0: all of the battery energy counts as drive). Never below
    ``last_aux_j``, the value already recorded, so a recorded auxiliary energy never falls.

    Parameters
    ----------
    elapsed_s : float
        Time since trip start [s].
    stand_e_j : float
        Battery energy over the standstill intervals so far [J].
    stand_s : float
        Duration of those intervals [s].
    last_aux_j : float
        The auxiliary energy last recorded for this trip [J].
    """
    aux = 0.0
    if stand_s > 0.0:
        moving = elapsed_s - stand_s
        if moving < 0.0:
            moving = 0.0
        aux = stand_e_j + stand_e_j / stand_s * moving
    return aux if aux > last_aux_j else last_aux_j
