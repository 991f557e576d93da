"""Passengers: time-of-day demand, boarding/alighting per stop, mass and bellow pressures."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from busenergy.sim.physics import G_M_S2
from busenergy.sim.vehicles import BusType, SuspensionParams

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

PASSENGER_MASS_KG = 75.0
"""Mass per passenger (EU Regulation 1230/2012 uses 68 kg + luggage; 75 kg is common) [kg]."""
DRIVER_MASS_KG = 75.0
"""Driver mass [kg]."""


def demand_factor(hour: npt.ArrayLike) -> FloatArray:
    """Relative passenger demand by hour of day: morning and evening peaks [1].

    About 0.1 at night, 1 off-peak, 2.3 at 08:00, 2.0 around 16:45.
    """
    h = np.asarray(hour, dtype=float)
    day = 1.0 / (1.0 + np.exp(-(h - 6.0) * 2.0)) * 1.0 / (1.0 + np.exp((h - 21.5) * 1.5))
    peaks = 1.3 * np.exp(-0.5 * ((h - 8.0) / 0.9) ** 2) + 1.0 * np.exp(
        -0.5 * ((h - 16.75) / 1.2) ** 2
    )
    return np.asarray(0.1 + 0.9 * day + peaks, dtype=float)


@dataclass(frozen=True)
class StopFlows:
    """Boarding and alighting at each stop of a trip, shape (n_stops,), indexed by stop.

    Attributes
    ----------
    boarding, alighting : Passengers per stop [1].
    onboard_after : Passengers on board when leaving each stop [1].
    """

    boarding: IntArray
    alighting: IntArray
    onboard_after: IntArray


def stop_flows(
    n_stops: int,
    hour: float,
    capacity: int,
    rng: np.random.Generator,
    base_boarding: float = 2.0,
    onboard_start: int = 0,
    demand_scale: float = 1.0,
) -> StopFlows:
    """Draw boarding/alighting for the stops of one trip.

    Boarding at stop i is Poisson(base * demand(hour)) (none at the last stop), limited by
    the free capacity; each passenger on board alights at stop i with probability
    1/(stops left) - 1/4 of a uniform trip length - and everybody alights at the last stop.
    ``demand_scale`` multiplies the demand (issue 12 point 2: the trip's load variation).
    """
    lam = base_boarding * float(demand_factor(hour)) * demand_scale
    board = np.zeros(n_stops, dtype=np.int64)
    alight = np.zeros(n_stops, dtype=np.int64)
    after = np.zeros(n_stops, dtype=np.int64)
    onboard = onboard_start
    for i in range(n_stops):
        left = n_stops - 1 - i
        if i == n_stops - 1:
            alight[i] = onboard
        elif i > 0:
            alight[i] = rng.binomial(onboard, min(1.0, 1.0 / left))
        onboard -= int(alight[i])
        if i < n_stops - 1:
            # more boarding near the start of the route
            w = 1.6 - 1.2 * i / max(1, n_stops - 2)
            board[i] = min(int(rng.poisson(lam * w)), capacity - onboard)
        onboard += int(board[i])
        after[i] = onboard
    return StopFlows(board, alight, after)


def dwell_time_s(
    boarding: npt.ArrayLike,
    alighting: npt.ArrayLike,
    rng: np.random.Generator,
    doors: int = 3,
) -> FloatArray:
    """Dwell time at stops [s]: door cycle + the slower of front boarding and alighting.

    Boarding 2.5 s per passenger through the front door (ticket check), alighting 1.2 s
    per passenger spread over the rear doors (TCQSM-style values), door open/close 6 s.
    """
    b = np.asarray(boarding, dtype=float)
    a = np.asarray(alighting, dtype=float)
    core = np.maximum(2.5 * b, 1.2 * a / max(1, doors - 1) * 2.0)
    return np.asarray(6.0 + core + rng.gamma(2.0, 1.5, size=b.shape), dtype=float)


def mass_kg(bus: BusType, passengers: npt.ArrayLike) -> FloatArray:
    """Vehicle mass with driver and passengers [kg]."""
    p = np.asarray(passengers, dtype=float)
    return np.asarray(
        bus.chassis.unladen_mass_kg + DRIVER_MASS_KG + PASSENGER_MASS_KG * p, dtype=float
    )


def bellow_pressures_kpa(
    bus: BusType,
    passengers: npt.ArrayLike,
    accel_m_s2: npt.ArrayLike,
    kneeling: npt.ArrayLike,
    rng: np.random.Generator,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Air-suspension bellow pressures per axle (front, rear, middle) [kPa].

    p = (axle load - unsprung) g / (bellows * area), with a pitch load transfer of
    m a h / wheelbase from the front to the rear while accelerating, a front drop while
    kneeling, and 2 kPa sensor noise. Middle is NaN for buses without a middle axle.
    """
    s: SuspensionParams = bus.suspension
    p = np.asarray(passengers, dtype=float)
    a = np.asarray(accel_m_s2, dtype=float)
    m_unl = bus.chassis.unladen_mass_kg + DRIVER_MASS_KG
    m_pax = PASSENGER_MASS_KG * p
    transfer = (m_unl + m_pax) * a * s.cg_height_m / s.wheelbase_m / G_M_S2  # [kg]
    out = []
    for axle in range(3):
        n_b = s.bellows_per_axle[axle]
        if n_b == 0:
            out.append(np.full(p.shape, np.nan))
            continue
        load = s.axle_share_unladen[axle] * m_unl + s.axle_share_passengers[axle] * m_pax
        if axle == 0:
            load = load - transfer
        elif axle == 2:
            load = load + transfer
        press = (load - s.unsprung_kg_per_axle) * G_M_S2 / (n_b * s.bellow_area_m2) / 1000.0
        if axle == 0:
            press = press * np.where(np.asarray(kneeling, dtype=bool), 0.55, 1.0)
        out.append(press + rng.normal(0.0, 2.0, size=p.shape))
    front, middle, rear = out
    return (
        np.asarray(front, dtype=float),
        np.asarray(rear, dtype=float),
        np.asarray(middle, dtype=float),
    )
