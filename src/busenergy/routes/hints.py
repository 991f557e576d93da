"""Why no trip was found, when the telemetry's positions and speeds say so (pure functions).

A replay or profile build that finds no trip said only "no trips detected". The sweep of bad
inputs found two common causes that the data shows at a glance: latitude and longitude
swapped (or a routes file for another city), and a speed whose sign is flipped. The command
measures the telemetry's :class:`Extent` in a second pass, only when no trip was found, and
:func:`no_trip_hint` says what it shows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from busenergy.routes.config import RouteSet, Zone

#: How far outside the telemetry's GPS box a zone's centre may lie and still count [deg]
#: (about 1 km).
MARGIN_DEG = 0.01


@dataclass(frozen=True)
class Extent:
    """The range of the telemetry's finite positions and speeds (NaN when there is none).

    Attributes
    ----------
    lat_min, lat_max, lon_min, lon_max : float
        The GPS box [deg].
    speed_min, speed_max : float
        The speed's range [m/s].
    """

    lat_min: float = math.nan
    lat_max: float = math.nan
    lon_min: float = math.nan
    lon_max: float = math.nan
    speed_min: float = math.nan
    speed_max: float = math.nan

    def merge(self, other: Extent) -> Extent:
        """The extent of both (NaN of one side ignored)."""

        def lo(a: float, b: float) -> float:
            return b if math.isnan(a) else a if math.isnan(b) else min(a, b)

        def hi(a: float, b: float) -> float:
            return b if math.isnan(a) else a if math.isnan(b) else max(a, b)

        return Extent(
            lo(self.lat_min, other.lat_min),
            hi(self.lat_max, other.lat_max),
            lo(self.lon_min, other.lon_min),
            hi(self.lon_max, other.lon_max),
            lo(self.speed_min, other.speed_min),
            hi(self.speed_max, other.speed_max),
        )

    @property
    def has_gps(self) -> bool:
        """True when some sample had a finite position."""
        return not (math.isnan(self.lat_min) or math.isnan(self.lon_min))

    def holds(self, lat: float, lon: float) -> bool:
        """True when (lat, lon) lies in the GPS box, :data:`MARGIN_DEG` around it included."""
        return (
            self.lat_min - MARGIN_DEG <= lat <= self.lat_max + MARGIN_DEG
            and self.lon_min - MARGIN_DEG <= lon <= self.lon_max + MARGIN_DEG
        )

    def describe(self) -> str:
        """The GPS box in words."""
        lat = f"{self.lat_min:.4f}..{self.lat_max:.4f}"
        return f"lat {lat}, lon {self.lon_min:.4f}..{self.lon_max:.4f}"


def no_trip_hint(routes: RouteSet, extent: Extent) -> str | None:
    """What the telemetry's extent says about a replay without trips, or None.

    - no finite position at all;
    - no route's zone inside the GPS box, but some inside it with lat and lon swapped;
    - no route's zone inside the GPS box at all (a routes file for other buses);
    - every finite speed <= 0 with some < 0 (a flipped sign: the bus never moves forward).
    """
    if not extent.has_gps:
        return "no sample has a GPS position (lat and lon are missing or not numbers)"
    zones: list[Zone] = [z for r in routes for z in (r.start, r.stop)]
    if not any(extent.holds(z.lat, z.lon) for z in zones):
        area = extent.describe()
        if any(extent.holds(z.lon, z.lat) for z in zones):
            return (
                f"the GPS positions ({area}) are near none of the routes' zones, but would "
                "be with lat and lon swapped: check the lat and lon columns"
            )
        return (
            f"none of the routes file's zones lies where the buses drove ({area}): check that "
            "the routes file is for these buses"
        )
    if extent.speed_max <= 0 and extent.speed_min < 0:
        return (
            f"speed is never positive (it goes down to {extent.speed_min:.1f} m/s): is its "
            "sign flipped? speed is the bus's forward speed, >= 0"
        )
    return None
