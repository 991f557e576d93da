"""The package's exceptions, one tree.

::

    BusEnergyError (Exception)
     ├── InputError (ValueError)          bad user input: files, columns, options
     │    ├── TelemetryError              a telemetry file that cannot be read at all
     │    └── RoutesError                 a routes file that is malformed
     ├── UnknownRouteError (KeyError)     a route id that the routes file does not hold
     ├── ProfileError (ValueError)        a profile that is missing, unhealthy or corrupt
     ├── StoreError (RuntimeError)        the store cannot be opened, migrated or written
     ├── SnapshotError (ValueError)       an engine snapshot that cannot be restored
     └── SimulationError (ValueError)     a simulator configuration that cannot be run

Bad telemetry *samples* are not exceptions: the engine flags and counts them and goes on.
Messages say what to do, e.g. "unknown route '40'; known routes: 401-A, 401-B".
"""

from __future__ import annotations


class BusEnergyError(Exception):
    """Base of every error raised on purpose by busenergy."""


class InputError(BusEnergyError, ValueError):
    """Bad user input: a file, a column, an option."""


class TelemetryError(InputError):
    """A telemetry file that cannot be read (missing required columns, wrong format)."""


class RoutesError(InputError):
    """A routes file that is malformed (missing keys, values out of range)."""


class UnknownRouteError(BusEnergyError, KeyError):
    """A route id that is not in the routes file."""

    def __str__(self) -> str:  # KeyError quotes its message; show it plainly
        return str(self.args[0]) if self.args else ""


class ProfileError(BusEnergyError, ValueError):
    """A reference profile that is missing, unhealthy (NaN, empty, zero energy) or corrupt."""


class StoreError(BusEnergyError, RuntimeError):
    """The store cannot be opened, migrated or written."""


class SnapshotError(BusEnergyError, ValueError):
    """An engine snapshot that cannot be restored: corrupt, truncated, of an unknown format
    version, or taken with other settings, routes or profiles than the restoring engine's."""


class SimulationError(BusEnergyError, ValueError):
    """A simulator configuration that cannot be run."""
