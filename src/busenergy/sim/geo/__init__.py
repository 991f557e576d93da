"""Routes from real geometry for the simulator: GTFS, OpenStreetMap, polylines, SRTM.

Layers, bottom up: :mod:`.geodesy` (distances, bearings, local projection) and
:mod:`.elevation` (SRTM tiles, profile smoothing) are pure functions; :mod:`.polyline`
turns a polyline into a :class:`~busenergy.sim.route_geometry.RouteGeometry`;
:mod:`.gtfs` and :mod:`.osm` feed it from real data; :mod:`.routes_file` writes the
contract routes file; :mod:`.builtin` holds the example routes, shipped processed through
:mod:`.archive`.
"""

from busenergy.sim.geo.builtin import (
    SYSTEM_MD_ZONES,
    bayreuth_routes,
    build_bayreuth_routes,
    build_cairns_routes,
    builtin_routes,
    cairns_routes,
    line_401,
    public_data_dir,
    write_builtin_routes_file,
)
from busenergy.sim.geo.elevation import SrtmTile, SrtmTiles, read_hgt, smooth_profile
from busenergy.sim.geo.geodesy import (
    EARTH_RADIUS_M,
    bearing_deg,
    circular_difference_deg,
    cumulative_distance_m,
    enu_from_latlon,
    haversine_m,
    latlon_from_enu,
)
from busenergy.sim.geo.gtfs import GtfsRouteInfo, geometry_from_gtfs, list_gtfs_routes
from busenergy.sim.geo.osm import (
    OSM_ATTRIBUTION,
    OsmRoadGraph,
    geometry_from_osm,
    load_osm_graph,
    parse_maxspeed_kmh,
    route_nodes,
)
from busenergy.sim.geo.polyline import geometry_from_polyline, heading_at_deg, reverse_geometry
from busenergy.sim.geo.routes_file import route_from_geometry, write_routes_file

__all__ = [
    "EARTH_RADIUS_M",
    "OSM_ATTRIBUTION",
    "SYSTEM_MD_ZONES",
    "GtfsRouteInfo",
    "OsmRoadGraph",
    "SrtmTile",
    "SrtmTiles",
    "bayreuth_routes",
    "bearing_deg",
    "build_bayreuth_routes",
    "build_cairns_routes",
    "builtin_routes",
    "cairns_routes",
    "circular_difference_deg",
    "cumulative_distance_m",
    "enu_from_latlon",
    "geometry_from_gtfs",
    "geometry_from_osm",
    "geometry_from_polyline",
    "haversine_m",
    "heading_at_deg",
    "latlon_from_enu",
    "line_401",
    "list_gtfs_routes",
    "load_osm_graph",
    "parse_maxspeed_kmh",
    "public_data_dir",
    "read_hgt",
    "reverse_geometry",
    "route_from_geometry",
    "route_nodes",
    "smooth_profile",
    "write_builtin_routes_file",
    "write_routes_file",
]
