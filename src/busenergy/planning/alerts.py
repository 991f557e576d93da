"""Re-scheduling messages (SYSTEM.md GR-3/4): a bus's block would end a leg below reserve.

An :class:`Alert` is raised when a block forecast first has a leg ending below the reserve
(or the first such leg changes), and cleared when a later forecast has none; the live
service publishes each change once, not every forecast (docs/formats.md "Alerts").
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from busenergy.planning.forecast import BlockForecast

#: Alert states.
ALERT_STATES: tuple[str, ...] = ("raised", "cleared")


@dataclass(frozen=True)
class Alert:
    """A re-scheduling message for one bus.

    Attributes
    ----------
    vehicle_id, route_id, block_id : str
        The bus, the route of the leg that falls below reserve (of the running trip when
        cleared), its block.
    state : str
        ``raised`` or ``cleared``.
    time : float
        Time of the forecast that changed the state [s].
    trip_id : str
        The first leg ending below the reserve (``""`` when cleared).
    soc_now_pct : float
        SoC the forecast started from [%].
    predicted_soc_pct : float
        Predicted SoC at that leg's end (the block's lowest when cleared) [%].
    predicted_low_pct : float
        Low end of its band [%].
    reserve_pct : float
        The reserve [%].
    arrival_s : float
        Planned arrival of that leg [s].
    message : str
        One line for a dispatcher.
    """

    vehicle_id: str
    route_id: str
    block_id: str
    state: str
    time: float
    trip_id: str
    soc_now_pct: float
    predicted_soc_pct: float
    predicted_low_pct: float
    reserve_pct: float
    arrival_s: float
    message: str

    def __post_init__(self) -> None:
        if self.state not in ALERT_STATES:
            raise ValueError(f"alert state {self.state!r} is not one of {ALERT_STATES}")

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form (the API's, stream's and broker's JSON object)."""
        return {
            "kind": "soc_below_reserve",
            **{k: getattr(self, k) for k in self.__dataclass_fields__},
        }


def alert_change(forecast: BlockForecast, previous: Alert | None) -> Alert | None:
    """The alert to publish after ``forecast``, given the one last published (None: none
    active); None when nothing changed."""
    first = forecast.first_below
    if first is None:
        if previous is None or previous.state == "cleared":
            return None
        return Alert(
            vehicle_id=forecast.vehicle_id,
            route_id=forecast.legs[0].route_id if forecast.legs else previous.route_id,
            block_id=forecast.block_id,
            state="cleared",
            time=forecast.time_s,
            trip_id="",
            soc_now_pct=forecast.soc_now_pct,
            predicted_soc_pct=forecast.min_soc_pct,
            predicted_low_pct=min(
                (x.soc_end_low_pct for x in forecast.legs if math.isfinite(x.soc_end_low_pct)),
                default=math.nan,
            ),
            reserve_pct=forecast.reserve_pct,
            arrival_s=math.nan,
            message=(
                f"{forecast.vehicle_id}: block {forecast.block_id} now stays above the "
                f"{forecast.reserve_pct:g} % reserve (lowest {forecast.min_soc_pct:.1f} %)"
                if forecast.legs
                else f"{forecast.vehicle_id}: block {forecast.block_id} finished"
            ),
        )
    if (
        previous is not None
        and previous.state == "raised"
        and previous.trip_id == first.trip_id
        and previous.block_id == forecast.block_id
    ):
        return None
    return Alert(
        vehicle_id=forecast.vehicle_id,
        route_id=first.route_id,
        block_id=forecast.block_id,
        state="raised",
        time=forecast.time_s,
        trip_id=first.trip_id,
        soc_now_pct=forecast.soc_now_pct,
        predicted_soc_pct=first.soc_end_pct,
        predicted_low_pct=first.soc_end_low_pct,
        reserve_pct=forecast.reserve_pct,
        arrival_s=first.arrival_s,
        message=(
            f"{forecast.vehicle_id}: SoC {first.soc_end_pct:.1f} % predicted at the end of "
            f"{first.trip_id} ({first.route_id or 'deadhead'}), below the "
            f"{forecast.reserve_pct:g} % reserve; re-schedule or charge before it"
        ),
    )
