"""busenergy: real-time energy prediction for battery-electric city buses.

Layers, bottom to top (each depends only on the ones above it in this list):

- ``telemetry``  columns and units, readers (CSV, Parquet), per-sample cleaning
- ``routes``     routes file, geofence zones, the trip detector
- ``profiles``   distance grid, energy-conserving resampling, reference profiles
- ``estimators`` Kalman, RLS and gradient estimators: pure updates on immutable state
- ``engine``     the per-vehicle state machine, predictions, system checks, learning
- ``store``      SQLite and PostgreSQL persistence of profiles and trips
- ``evaluate``   metrics, the source's test scenarios, plots and the report
- ``sim``        the fleet simulator (routes from GTFS/OSM/polyline, physics, people)
- ``cli``        the ``busenergy`` command
"""

from typing import Any

__all__ = ["__version__"]


def __getattr__(name: str) -> Any:
    """``__version__``: the installed version (package metadata, from ``pyproject.toml``),
    read when first asked: reading package metadata costs ~0.1 s of CPU that a command
    which never prints the version need not spend (issue 7 point 6)."""
    if name != "__version__":
        raise AttributeError(f"module 'busenergy' has no attribute {name!r}")
    from importlib.metadata import PackageNotFoundError, version

    try:
        found = version("busenergy")
    except PackageNotFoundError:  # pragma: no cover - run from a source tree never installed
        found = "0+unknown"
    globals()["__version__"] = found
    return found
