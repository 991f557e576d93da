"""Built-in example routes.

=================  ==============================================================  =========
id                 what                                                            made from
=================  ==============================================================  =========
``401-A``          the source's line 401, Eindhoven Station -> Airport (8.6 km)    hand-drawn
``401-B``          line 401 back, Flight Forum -> Eindhoven Station                hand-drawn
``BT-A``/``BT-B``  Neudrossenfeld - Altenplos (Heinersreuth) - Unterkonnersreuth,  OSM+SRTM
                   north of Bayreuth: real roads, bus stops, signals and hills
``CNS-130-A/B``    Sunbus Cairns 130, City - Raintrees via Edge Hill               GTFS
=================  ==============================================================  =========

Every built-in route comes from package data only. Line 401 is a hand-drawn illustrative
path (``busenergy/data/route_401.json``) through the SYSTEM.md 4 geofences, with a synthetic
gentle height profile (Eindhoven is flat, about 17-22 m, and there is no SRTM tile for it
here); its routes-file zones are exactly SYSTEM.md's (:data:`SYSTEM_MD_ZONES`). BT and
CNS-130 were built from the public OSM extract, SRTM tiles and GTFS feed by
:func:`build_bayreuth_routes` and :func:`build_cairns_routes`, and are shipped processed
(``busenergy/data/routes_BT.npz``, ``routes_CNS-130.npz``, written by
``scripts/build_builtin_routes.py``; licences in ``busenergy/data/LICENSES.md``).

:func:`bayreuth_routes` and :func:`cairns_routes` read the packaged routes; given a
``data_dir`` (a folder laid out like the public data: ``osm/``, ``srtm/``, ``gtfs/``) they
build the routes from the raw files there instead, as the build script does.
"""

from __future__ import annotations

import json
import math
import os
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from busenergy.errors import SimulationError
from busenergy.routes.config import Route, Zone
from busenergy.sim.geo.archive import packaged_geometry
from busenergy.sim.geo.elevation import SrtmTiles
from busenergy.sim.geo.geodesy import cumulative_distance_m, enu_from_latlon
from busenergy.sim.geo.gtfs import geometry_from_gtfs
from busenergy.sim.geo.osm import geometry_from_osm, load_osm_graph
from busenergy.sim.geo.polyline import geometry_from_polyline
from busenergy.sim.geo.routes_file import write_routes_file
from busenergy.sim.route_geometry import RouteGeometry

FloatArray = npt.NDArray[np.float64]

PUBLIC_DATA_ENV = "BUSENERGY_PUBLIC_DATA"
"""Environment variable naming the public data folder (the one holding ``SOURCES.md``)."""

SYSTEM_MD_ZONES: dict[str, tuple[Zone, Zone]] = {
    "401-A": (
        Zone(lat=51.4442, lon=5.4788, heading=278.0),
        Zone(lat=51.4567, lon=5.3933, heading=309.0),
    ),
    "401-B": (
        Zone(lat=51.4501, lon=5.4027, heading=154.0, lat_range=0.0003, lon_range=0.0003),
        Zone(lat=51.4442, lon=5.4788, heading=72.0, heading_range=5.0),
    ),
}
"""Start and stop zones of line 401 exactly as SYSTEM.md 4 gives them."""

CAIRNS_ATTRIBUTION = (
    "Route and stops: Sunbus Cairns GTFS feed, published by the Queensland Department of "
    "Transport and Main Roads (TransLink); copy from the gtfs_kit test data (MIT). "
    "Elevation: none (flat)."
)

BAYREUTH_WAYPOINTS: tuple[tuple[str, float, float], ...] = (
    ("Neudrossenfeld-Rotmainauen", 50.01437, 11.49965),
    ("Neudrossenfeld-Altdrossenfeld", 50.01119, 11.49544),
    ("Dürrwiesen", 49.98987, 11.50392),
    ("Altenplos", 49.98729, 11.51022),
    ("Unterwaiz", 49.98012, 11.52003),
    ("Unterkonnersreuth", 49.97809, 11.53075),
)
"""The bus stops (OSM ``highway=bus_stop`` nodes) the BT route is routed through, in order."""


def public_data_dir(data_dir: str | Path | None = None) -> Path:
    """The public data folder: ``data_dir``, else ``$BUSENERGY_PUBLIC_DATA``, else a
    ``shared/data/public`` folder beside the repository (the developers' layout);
    SimulationError lists where it looked.

    Only building routes from raw files needs it (the build script, ``data_dir``
    arguments); the built-in routes are package data.
    """
    tried: list[Path] = []
    if data_dir is not None:
        tried.append(Path(data_dir))
    else:
        env = os.environ.get(PUBLIC_DATA_ENV)
        if env:
            tried.append(Path(env))
        repo = Path(__file__).resolve().parents[4]  # src/busenergy/sim/geo -> repo root
        tried.append(repo.parent / "shared" / "data" / "public")
        tried.append(Path.cwd().parent / "shared" / "data" / "public")
    for p in tried:
        if (p / "osm").is_dir() or (p / "gtfs").is_dir() or (p / "SOURCES.md").is_file():
            return p
    raise SimulationError(
        "public data folder not found; looked in "
        + ", ".join(str(p) for p in dict.fromkeys(tried))
        + f". Pass data_dir or set {PUBLIC_DATA_ENV}."
    )


class _SyntheticTerrain:
    """A gentle height field: base plus sine waves over east/north offsets [m]."""

    def __init__(self, spec: dict[str, Any], lat0: float, lon0: float) -> None:
        self.base_m = float(spec["base_m"])
        self.waves = [(float(a), float(w), float(p), str(ax)) for a, w, p, ax, *_ in spec["waves"]]
        self.lat0, self.lon0 = lat0, lon0

    def elevation_m(self, lat_deg: npt.ArrayLike, lon_deg: npt.ArrayLike) -> FloatArray:
        e, n = enu_from_latlon(lat_deg, lon_deg, self.lat0, self.lon0)
        z = np.full(np.shape(e), self.base_m)
        for amp, wavelength, phase, axis in self.waves:
            x = e if axis == "east" else n
            z = z + amp * np.sin(2 * math.pi * x / wavelength + phase)
        return np.asarray(z)


def _load_401() -> dict[str, Any]:
    text = resources.files("busenergy").joinpath("data/route_401.json").read_text("utf-8")
    data: dict[str, Any] = json.loads(text)
    return data


def line_401() -> dict[str, RouteGeometry]:
    """Line 401 both ways, ``{"401-A": ..., "401-B": ...}``, from package data only."""
    data = _load_401()
    station = data["directions"]["401-A"]["lat_lon"][0]
    terrain = _SyntheticTerrain(data["elevation"], station[0], station[1])
    sig = np.asarray(data["signals_lat_lon"], dtype=np.float64)
    out: dict[str, RouteGeometry] = {}
    for rid, spec in data["directions"].items():
        pts = np.asarray(spec["lat_lon"], dtype=np.float64)
        base = geometry_from_polyline(rid, spec["name"], pts[:, 0], pts[:, 1], stops=[0.0, 1.0])
        d_vertex = cumulative_distance_m(pts[:, 0], pts[:, 1])
        stops = [(name, float(d_vertex[k])) for k, name in spec["stops_at_vertex"]]
        out[rid] = geometry_from_polyline(
            rid,
            spec["name"],
            pts[:, 0],
            pts[:, 1],
            stops=stops,
            elevation=terrain,
            speed_limit_m_s=np.asarray(spec["speed_limit_kmh"], dtype=np.float64) / 3.6,
            signals_m=_signals_on_path(base, sig),
            attribution=data["attribution"],
        )
    return out


def _signals_on_path(geom: RouteGeometry, sig: FloatArray, within_m: float = 20.0) -> FloatArray:
    """Distances along the path of the signal positions that lie within ``within_m`` [m]."""
    e, n = enu_from_latlon(geom.lat_deg, geom.lon_deg, geom.lat_deg[0], geom.lon_deg[0])
    se, sn = enu_from_latlon(sig[:, 0], sig[:, 1], geom.lat_deg[0], geom.lon_deg[0])
    dist = np.hypot(se[:, None] - e[None, :], sn[:, None] - n[None, :])
    j = np.argmin(dist, axis=1)
    ok = dist[np.arange(len(sig)), j] <= within_m
    return np.sort(geom.distance_m[j[ok]])


def bayreuth_routes(data_dir: str | Path | None = None) -> dict[str, RouteGeometry]:
    """The BT route both ways: packaged, or built from the raw files in ``data_dir``."""
    if data_dir is None:
        return packaged_geometry("BT")
    return build_bayreuth_routes(data_dir)


def cairns_routes(data_dir: str | Path | None = None) -> dict[str, RouteGeometry]:
    """CNS-130 both ways: packaged, or built from the raw GTFS feed in ``data_dir``."""
    if data_dir is None:
        return packaged_geometry("CNS-130")
    return build_cairns_routes(data_dir)


def build_bayreuth_routes(data_dir: str | Path | None = None) -> dict[str, RouteGeometry]:
    """The BT route both ways from the OSM extract north of Bayreuth and SRTM tiles.

    Reads ``osm/north-bayreuth.osm.gz`` and ``srtm/`` of :func:`public_data_dir`.
    """
    root = public_data_dir(data_dir)
    road = load_osm_graph(root / "osm" / "north-bayreuth.osm.gz")
    srtm = SrtmTiles(root / "srtm")
    wps = [(la, lo) for _, la, lo in BAYREUTH_WAYPOINTS]
    names = [n for n, _, _ in BAYREUTH_WAYPOINTS]
    a = geometry_from_osm(
        road, wps, "BT-A", "Neudrossenfeld - Unterkonnersreuth", srtm, waypoint_names=names
    )
    b = geometry_from_osm(
        road,
        wps[::-1],
        "BT-B",
        "Unterkonnersreuth - Neudrossenfeld",
        srtm,
        waypoint_names=names[::-1],
    )
    return {"BT-A": a, "BT-B": b}


def build_cairns_routes(data_dir: str | Path | None = None) -> dict[str, RouteGeometry]:
    """Sunbus Cairns route 130 both ways from the GTFS feed (flat: no SRTM tile).

    Reads ``gtfs/cairns_gtfs.zip`` of :func:`public_data_dir`.
    """
    feed = public_data_dir(data_dir) / "gtfs" / "cairns_gtfs.zip"
    return {
        rid: geometry_from_gtfs(
            feed, "130", direction, route_id=rid, attribution=CAIRNS_ATTRIBUTION
        )
        for rid, direction in (("CNS-130-A", 0), ("CNS-130-B", 1))
    }


def builtin_routes(data_dir: str | Path | None = None) -> dict[str, RouteGeometry]:
    """Every built-in route by id (see the module table): package data, or BT and CNS-130
    built from the raw files in ``data_dir``."""
    out = line_401()
    out.update(bayreuth_routes(data_dir))
    out.update(cairns_routes(data_dir))
    return out


def write_builtin_routes_file(
    path: str | Path,
    unladen_mass_kg: float = 19000.0,
    data_dir: str | Path | None = None,
    include_public: bool = True,
) -> list[Route]:
    """Write the built-in routes as a routes file (line 401 with SYSTEM.md's zones).

    ``include_public=False`` writes line 401 only.
    """
    geoms = builtin_routes(data_dir) if include_public else line_401()
    return write_routes_file(geoms.values(), path, unladen_mass_kg, zones=SYSTEM_MD_ZONES)


__all__ = [
    "CAIRNS_ATTRIBUTION",
    "PUBLIC_DATA_ENV",
    "SYSTEM_MD_ZONES",
    "bayreuth_routes",
    "build_bayreuth_routes",
    "build_cairns_routes",
    "builtin_routes",
    "cairns_routes",
    "line_401",
    "public_data_dir",
    "write_builtin_routes_file",
]
