"""Small profiles with energies known by hand, for the planning tests."""

from __future__ import annotations

import numpy as np

from busenergy.profiles.profile import RouteProfile


def flat_profile(
    route_id: str = "R-A",
    length_m: float = 2000.0,
    step_m: float = 10.0,
    rci_m_s2: float = 0.1,
    speed_m_s: float = 10.0,
    aux_w: float = 10_000.0,
    stand_at_m: float | None = None,
    stand_s: float = 0.0,
) -> RouteProfile:
    """A profile with a constant RCI, a constant speed and constant aux power; optionally
    the bus stands ``stand_s`` at ``stand_at_m`` (time jumps there).

    Drive energy per kg: rci * length / 3.6e6 kWh/kg; aux energy: aux_w * duration / 3.6e6.
    """
    d = np.arange(0.0, length_m + step_m / 2, step_m)
    rci = np.full_like(d, rci_m_s2)
    rci[0] = 0.0
    t = d / speed_m_s
    if stand_at_m is not None:
        t = t + np.where(d >= stand_at_m, stand_s, 0.0)
    return RouteProfile(
        route_id=route_id,
        kind="base",
        distance_m=d,
        rci_m_s2=rci,
        time_s=t,
        aux_power_w=np.full_like(d, aux_w),
        trip_count=4,
        mass_kg=19_000.0,
        measured_kwh=10.0,
    )
