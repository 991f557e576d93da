"""Planning beyond one trip: block state-of-charge forecasts and re-scheduling messages.

Depends on profiles and records only (docs/development.md "Layout"): the live service's
hook is :mod:`busenergy.service.planning`.
"""

from __future__ import annotations

from busenergy.planning.alerts import ALERT_STATES, Alert, alert_change
from busenergy.planning.forecast import (
    PLAN_COLUMNS,
    BlockForecast,
    LegForecast,
    PlanSettings,
    RouteBasis,
    RunningTrip,
    Spread,
    day_factor,
    forecast_block,
    route_bases,
    soc_capacity_kwh,
    trip_spread,
)
from busenergy.planning.gtfs import blocks_from_gtfs
from busenergy.planning.schedule import (
    Block,
    PlannedLeg,
    block_of_vehicle,
    parse_schedule,
    parse_time_s,
    read_schedule,
    write_schedule,
)

__all__ = [
    "ALERT_STATES",
    "PLAN_COLUMNS",
    "Alert",
    "Block",
    "BlockForecast",
    "LegForecast",
    "PlanSettings",
    "PlannedLeg",
    "RouteBasis",
    "RunningTrip",
    "Spread",
    "alert_change",
    "block_of_vehicle",
    "blocks_from_gtfs",
    "day_factor",
    "forecast_block",
    "parse_schedule",
    "parse_time_s",
    "read_schedule",
    "route_bases",
    "soc_capacity_kwh",
    "trip_spread",
    "write_schedule",
]
