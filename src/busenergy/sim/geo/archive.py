"""Processed route geometry on disk: what the built-in routes ship as package data.

A geometry archive is a zip of ``.npy`` arrays (readable with ``numpy.load``) plus one
``meta.json``: per route its id, name, attribution and stops, and what it was made from.
Every :class:`~busenergy.sim.route_geometry.RouteGeometry` array is stored as float64,
exactly, so a route read back is bit-for-bit the route that was written and a simulation
on it gives the same bytes as one on the freshly built route. The archive's own bytes are
deterministic too (fixed member order and timestamps), so regenerating unchanged data
leaves the file unchanged.

The built-in archives (``busenergy/data/routes_<pair>.npz``) are written by
``scripts/build_builtin_routes.py`` from the public OSM, SRTM and GTFS files; at run time
only the archive is read.
"""

from __future__ import annotations

import io
import json
import zipfile
from collections.abc import Iterable, Mapping
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from busenergy.errors import SimulationError
from busenergy.sim.route_geometry import RouteGeometry, Stop

FloatArray = npt.NDArray[np.float64]

ARCHIVE_FORMAT = "busenergy-route-geometry"
ARCHIVE_VERSION = 1

ARRAY_FIELDS: tuple[str, ...] = (
    "distance_m",
    "lat_deg",
    "lon_deg",
    "elevation_m",
    "grade",
    "heading_deg",
    "speed_limit_m_s",
    "signals_m",
)
"""The :class:`RouteGeometry` arrays an archive holds, one ``.npy`` member each."""

_ZIP_TIME = (1980, 1, 1, 0, 0, 0)


def _member(zf: zipfile.ZipFile, name: str, data: bytes) -> None:
    info = zipfile.ZipInfo(name, date_time=_ZIP_TIME)
    info.compress_type = zipfile.ZIP_DEFLATED
    info.external_attr = 0o644 << 16
    zf.writestr(info, data, compresslevel=9)


def write_geometry_archive(
    path: str | Path,
    geometries: Iterable[RouteGeometry],
    source: Mapping[str, Any] | None = None,
) -> Path:
    """Write routes to a geometry archive (deterministic bytes); returns the path.

    Parameters
    ----------
    path : path
        File to write (conventionally ``.npz``).
    geometries : iterable of RouteGeometry
        Routes in the order they are read back.
    source : mapping, optional
        What the routes were made from (files, tools), stored in ``meta.json``.
    """
    geoms = list(geometries)
    routes: list[dict[str, Any]] = []
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for i, g in enumerate(geoms):
            routes.append(
                {
                    "route_id": g.route_id,
                    "name": g.name,
                    "attribution": g.attribution,
                    "n_points": len(g.distance_m),
                    "stops": [
                        [s.distance_m, s.name, s.lat_deg, s.lon_deg, s.request] for s in g.stops
                    ],
                }
            )
            for field in ARRAY_FIELDS:
                arr = io.BytesIO()
                np.lib.format.write_array(
                    arr, np.ascontiguousarray(getattr(g, field), dtype="<f8"), allow_pickle=False
                )
                _member(zf, f"r{i}_{field}.npy", arr.getvalue())
        meta = {
            "format": ARCHIVE_FORMAT,
            "version": ARCHIVE_VERSION,
            "routes": routes,
            "source": dict(source or {}),
        }
        text = json.dumps(meta, indent=1, ensure_ascii=False, sort_keys=True) + "\n"
        _member(zf, "meta.json", text.encode("utf-8"))
    out = Path(path)
    out.write_bytes(buf.getvalue())
    return out


def read_geometry_archive(data: str | Path | bytes) -> dict[str, RouteGeometry]:
    """The routes of a geometry archive (a path or its bytes), by route id, in stored order.

    Raises
    ------
    SimulationError
        When the file is missing, not a geometry archive, or of an unknown version.
    """
    what = "geometry archive" if isinstance(data, bytes) else f"geometry archive {data}"
    try:
        zf = zipfile.ZipFile(io.BytesIO(data) if isinstance(data, bytes) else Path(data))
    except (OSError, zipfile.BadZipFile) as exc:
        raise SimulationError(f"cannot read {what}: {exc}") from None
    with zf:
        try:
            meta = json.loads(zf.read("meta.json").decode("utf-8"))
        except (KeyError, ValueError) as exc:
            raise SimulationError(f"{what}: no readable meta.json ({exc})") from None
        if meta.get("format") != ARCHIVE_FORMAT or meta.get("version") != ARCHIVE_VERSION:
            raise SimulationError(
                f"{what}: format {meta.get('format')!r} version {meta.get('version')!r}, "
                f"expected {ARCHIVE_FORMAT!r} version {ARCHIVE_VERSION}"
            )
        out: dict[str, RouteGeometry] = {}
        for i, r in enumerate(meta["routes"]):
            arrays: dict[str, FloatArray] = {}
            for field in ARRAY_FIELDS:
                try:
                    with zf.open(f"r{i}_{field}.npy") as fh:
                        arrays[field] = np.lib.format.read_array(fh, allow_pickle=False)
                except KeyError:
                    raise SimulationError(
                        f"{what}: route {r['route_id']!r} has no {field} array"
                    ) from None
            out[r["route_id"]] = RouteGeometry(
                route_id=r["route_id"],
                name=r["name"],
                stops=tuple(
                    Stop(float(d), str(nm), float(la), float(lo), bool(rq))
                    for d, nm, la, lo, rq in r["stops"]
                ),
                attribution=r["attribution"],
                **arrays,
            )
    return out


def packaged_geometry(pair: str) -> dict[str, RouteGeometry]:
    """The routes of a built-in pair from package data (``busenergy/data/routes_<pair>.npz``).

    Raises
    ------
    SimulationError
        When the package holds no archive for ``pair``.
    """
    res = resources.files("busenergy").joinpath(f"data/routes_{pair}.npz")
    try:
        data = res.read_bytes()
    except (FileNotFoundError, OSError):
        raise SimulationError(
            f"no packaged geometry for route pair {pair!r} (busenergy/data/routes_{pair}.npz); "
            "regenerate it with scripts/build_builtin_routes.py"
        ) from None
    return read_geometry_archive(data)


def geometries_equal(
    a: RouteGeometry, b: RouteGeometry, rtol: float = 0.0, atol: float = 0.0
) -> bool:
    """True when two routes are the same: same stops and text, and every array of the same
    shape with the same bits (default), or within ``atol + rtol * |b|`` element-wise.

    A tolerance is for routes built on different machines: the builders' trigonometry and
    exponentials come from the machine's maths library and numpy's CPU-specific kernels,
    which may differ in the last bit.
    """
    if (a.route_id, a.name, a.attribution, a.stops) != (b.route_id, b.name, b.attribution, b.stops):
        return False
    for f in ARRAY_FIELDS:
        x, y = getattr(a, f), getattr(b, f)
        if x.shape != y.shape:
            return False
        same = (
            np.array_equal(x, y)
            if rtol == 0.0 and atol == 0.0
            else np.allclose(x, y, rtol=rtol, atol=atol, equal_nan=True)
        )
        if not same:
            return False
    return True


__all__ = [
    "ARCHIVE_FORMAT",
    "ARCHIVE_VERSION",
    "ARRAY_FIELDS",
    "geometries_equal",
    "packaged_geometry",
    "read_geometry_archive",
    "write_geometry_archive",
]
