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

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("busenergy")
    """The installed version (package metadata, from ``pyproject.toml``)."""
except PackageNotFoundError:  # pragma: no cover - run from a source tree never installed
    __version__ = "0+unknown"
