"""The routes file (TOML, CONTRACT.md "Routes file"): routes and their geofence zones."""

from __future__ import annotations

import math
import tomllib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tomli_w

from busenergy.errors import RoutesError, UnknownRouteError

#: Load assumed on board when the routes file gives none (optional key ``mean_load_kg``):
#: the driver (75 kg) and 20 passengers of 75 kg, about a fifth of an 18 m bus's capacity
#: averaged over a service day (issue 12 point 1). The base profile's RCI is expressed per
#: kg of this real mass, which anchors the scale of every mass estimate [kg].
DEFAULT_MEAN_LOAD_KG = 1575.0


def heading_difference_deg(a_deg: float, b_deg: float) -> float:
    """Circular difference of two headings, in 0..180 (359 vs 1 is 2) [deg]."""
    d = abs(a_deg - b_deg) % 360.0
    return 360.0 - d if d > 180.0 else d


@dataclass(frozen=True)
class Zone:
    """A geofence: a lat/lon box around a point and a heading window (SYSTEM.md 4).

    Attributes
    ----------
    lat, lon : float
        Centre [deg].
    heading : float
        Expected heading of a bus in the zone, clockwise from north [deg].
    lat_range, lon_range : float
        Half-widths of the box [deg].
    heading_range : float
        Largest circular heading difference still inside [deg].
    """

    lat: float
    lon: float
    heading: float
    lat_range: float = 0.0004
    lon_range: float = 0.0004
    heading_range: float = 50.0

    def __post_init__(self) -> None:
        if not (-90.0 <= self.lat <= 90.0 and -180.0 <= self.lon <= 180.0):
            raise RoutesError(f"zone centre ({self.lat}, {self.lon}) is not a WGS84 position")
        if not (self.lat_range > 0 and self.lon_range > 0):
            raise RoutesError("zone lat_range and lon_range must be > 0 degrees")
        if not (0 < self.heading_range <= 180):
            raise RoutesError("zone heading_range must be in (0, 180] degrees")

    def contains(self, lat: float, lon: float, heading: float) -> bool:
        """True when the sample is inside (CONTRACT.md: strict inequalities).

        A NaN heading never matches; NaN positions never match.
        """
        return (
            abs(lat - self.lat) < self.lat_range
            and abs(lon - self.lon) < self.lon_range
            and heading_difference_deg(heading, self.heading) < self.heading_range
        )

    def to_dict(self) -> dict[str, float]:
        """The TOML inline-table form."""
        return {
            "lat": self.lat,
            "lon": self.lon,
            "heading": self.heading,
            "lat_range": self.lat_range,
            "lon_range": self.lon_range,
            "heading_range": self.heading_range,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], where: str) -> Zone:
        """Parse a zone table; ``where`` names it in error messages."""
        try:
            values = {k: float(data[k]) for k in ("lat", "lon", "heading")}
        except KeyError as exc:
            raise RoutesError(
                f"{where}: missing key {exc.args[0]!r} (need lat, lon, heading)"
            ) from None
        except (TypeError, ValueError) as exc:
            raise RoutesError(f"{where}: lat, lon and heading must be numbers ({exc})") from None
        for key in ("lat_range", "lon_range", "heading_range"):
            if key in data:
                try:
                    values[key] = float(data[key])
                except (TypeError, ValueError):
                    raise RoutesError(f"{where}: {key} must be a number") from None
        if not all(math.isfinite(v) for v in values.values()):
            raise RoutesError(f"{where}: zone values must be finite numbers")
        try:
            return cls(**values)
        except RoutesError as exc:
            raise RoutesError(f"{where}: {exc}") from None


#: Optional numeric keys of a route: (key, lowest, highest, an example); the lowest is
#: excluded when it is 0. Out of range they were accepted without a word, then ignored (a
#: negative ``length_m``) or used.
_OPTIONAL_NUMBERS: tuple[tuple[str, float, float, str], ...] = (
    ("length_m", 0.0, math.inf, "length_m = 8600"),
    ("battery_capacity_kwh", 0.0, math.inf, "battery_capacity_kwh = 350"),
    ("utc_offset_h", -14.0, 14.0, "utc_offset_h = 1"),
)


def _check_optional_number(
    route_id: str, key: str, value: Any, low: float, high: float, example: str
) -> None:
    """RoutesError unless ``value`` is a finite number in range (see _OPTIONAL_NUMBERS)."""
    number = isinstance(value, int | float) and not isinstance(value, bool)
    above = number and (value > low if low == 0 else value >= low)
    if not (above and math.isfinite(value) and value <= high):
        span = f"> {low:g}" if math.isinf(high) else f"from {low:g} to {high:g}"
        raise RoutesError(
            f"route {route_id!r}: {key} must be a number {span} (e.g. {example}), got {value!r}"
        )


@dataclass(frozen=True)
class Route:
    """One route (one direction) of the routes file.

    Attributes
    ----------
    id : str
        Route id, e.g. ``401-A``.
    name : str
        Human-readable name.
    unladen_mass_kg : float
        Unladen mass of the buses on the route: m0 of the offline estimate [kg].
    start, stop : Zone
        Geofences of the first and the last stop.
    extra : dict
        Optional keys the project added (e.g. ``length_m``, ``bus_type``,
        ``mean_load_kg``), kept as read.
    """

    id: str
    name: str
    unladen_mass_kg: float
    start: Zone
    stop: Zone
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.id:
            raise RoutesError("a route needs a non-empty id")
        if not (self.unladen_mass_kg > 0 and math.isfinite(self.unladen_mass_kg)):
            raise RoutesError(f"route {self.id!r}: unladen_mass_kg must be > 0")
        load = self.extra.get("mean_load_kg", DEFAULT_MEAN_LOAD_KG)
        if (
            isinstance(load, bool)
            or not isinstance(load, int | float)
            or not (math.isfinite(load) and load >= 0)
        ):
            raise RoutesError(
                f"route {self.id!r}: mean_load_kg must be a number >= 0 (the mean load on "
                f"board, driver and passengers, in kg, e.g. mean_load_kg = 1575), got {load!r}"
            )

        for key, low, high, example in _OPTIONAL_NUMBERS:
            if key in self.extra:
                _check_optional_number(self.id, key, self.extra[key], low, high, example)

    @property
    def mean_load_kg(self) -> float:
        """Mean load on board (driver and passengers) assumed for the base profile [kg]."""
        return float(self.extra.get("mean_load_kg", DEFAULT_MEAN_LOAD_KG))

    @property
    def reference_mass_kg(self) -> float:
        """Unladen mass plus the mean load: the real mass a base profile is for (issue 12
        point 1: profiles are per kg of real mass, SYSTEM.md 8) [kg]."""
        return self.unladen_mass_kg + self.mean_load_kg

    def to_dict(self) -> dict[str, Any]:
        """The TOML table form."""
        out: dict[str, Any] = {
            "id": self.id,
            "name": self.name,
            "unladen_mass_kg": self.unladen_mass_kg,
            "start": self.start.to_dict(),
            "stop": self.stop.to_dict(),
        }
        out.update(self.extra)
        return out


_KNOWN_KEYS = {"id", "name", "unladen_mass_kg", "start", "stop"}


@dataclass(frozen=True)
class RouteSet:
    """All routes of a routes file, by id, in file order."""

    routes: tuple[Route, ...]

    def __post_init__(self) -> None:
        ids = [r.id for r in self.routes]
        dupes = sorted({i for i in ids if ids.count(i) > 1})
        if dupes:
            raise RoutesError(f"route ids appear more than once: {', '.join(dupes)}")

    @property
    def ids(self) -> tuple[str, ...]:
        """Route ids in file order."""
        return tuple(r.id for r in self.routes)

    def get(self, route_id: str) -> Route:
        """The route with this id; :class:`UnknownRouteError` names the known ones."""
        for r in self.routes:
            if r.id == route_id:
                return r
        raise UnknownRouteError(
            f"unknown route {route_id!r}; known routes: {', '.join(self.ids) or '(none)'}"
        )

    def matching(self, scheduled: str) -> tuple[Route, ...]:
        """Routes a bus scheduled on ``scheduled`` may drive.

        An exact id match, else every route whose id starts with ``scheduled`` followed by
        a separator (``401`` matches ``401-A`` and ``401-B``); empty when none.
        """
        exact = tuple(r for r in self.routes if r.id == scheduled)
        if exact:
            return exact
        return tuple(
            r
            for r in self.routes
            if r.id.startswith(scheduled)
            and r.id[len(scheduled) : len(scheduled) + 1] in "-_/ ."
            and len(r.id) > len(scheduled)
        )

    def __iter__(self):  # type: ignore[no-untyped-def]
        return iter(self.routes)

    def __len__(self) -> int:
        return len(self.routes)


def parse_routes(data: Mapping[str, Any], source: str = "routes file") -> RouteSet:
    """Build a :class:`RouteSet` from parsed TOML data."""
    tables = data.get("routes")
    if not isinstance(tables, list) or not tables:
        raise RoutesError(f"{source}: no [[routes]] tables found")
    routes = []
    for i, t in enumerate(tables):
        where = f"{source}: [[routes]] #{i + 1}"
        if not isinstance(t, Mapping):
            raise RoutesError(f"{where} is not a table")
        for key in ("id", "start", "stop"):
            if key not in t:
                raise RoutesError(f"{where}: missing key {key!r}")
        rid = str(t["id"])
        if "unladen_mass_kg" not in t:
            # no silent default: the offline estimate scales with it (19,000 kg suits an
            # 18 m bus and is 40 % off for a 12 m one)
            raise RoutesError(
                f"{where} ({rid}): missing key 'unladen_mass_kg' (the buses' unladen mass "
                "in kg, e.g. unladen_mass_kg = 19000)"
            )
        try:
            mass = float(t["unladen_mass_kg"])
        except (TypeError, ValueError):
            raise RoutesError(f"{where} ({rid}): unladen_mass_kg must be a number") from None
        routes.append(
            Route(
                id=rid,
                name=str(t.get("name", rid)),
                unladen_mass_kg=mass,
                start=Zone.from_dict(t["start"], f"{where} ({rid}) start"),
                stop=Zone.from_dict(t["stop"], f"{where} ({rid}) stop"),
                extra={k: v for k, v in t.items() if k not in _KNOWN_KEYS},
            )
        )
    return RouteSet(tuple(routes))


def load_routes(path: str | Path) -> RouteSet:
    """Read a routes file; :class:`RoutesError` says what is wrong and where."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8-sig")  # a byte-order mark (Notepad) is not TOML
    except OSError as exc:
        raise RoutesError(f"cannot read routes file {p}: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise RoutesError(
            f"routes file {p} is not UTF-8 text (byte {exc.object[exc.start]:#04x} at offset "
            f'{exc.start}); save it as UTF-8 TOML (CONTRACT.md "Routes file")'
        ) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise RoutesError(f"routes file {p} is not valid TOML: {exc}") from None
    return parse_routes(data, str(p))


def write_routes(routes: Iterable[Route], path: str | Path) -> None:
    """Write routes as a contract routes file (atomically: temp file, then rename)."""
    p = Path(path)
    text = tomli_w.dumps({"routes": [r.to_dict() for r in routes]})
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(p)
