"""Shared fixtures: small simulated fleets written to CSV (rounded per the simulator's
``CSV_DECIMALS``) and read back as contract telemetry. Helpers are in ``wire_helpers``
(not here: every test folder has a ``conftest`` module, so importing from it is ambiguous)."""

from __future__ import annotations

from pathlib import Path

import pytest

from busenergy.sim import FaultConfig, FleetConfig, simulate_fleet, synthetic_route_pair
from busenergy.sim.fleet import write_outputs
from busenergy.telemetry import TelemetryTable, read_telemetry


def _simulate(out: Path, faults: FaultConfig, n_buses: int, seed: int) -> TelemetryTable:
    config = FleetConfig(
        routes=synthetic_route_pair("W1", length_m=2500.0, seed=3),
        n_buses=n_buses,
        trips_per_bus_day=2,
        seed=seed,
        faults=faults,
    )
    paths = write_outputs(simulate_fleet(config), out, formats=("csv",))
    return read_telemetry([paths["telemetry.csv"]])


@pytest.fixture(scope="session")
def sim_table(tmp_path_factory: pytest.TempPathFactory) -> TelemetryTable:
    """Two buses, every column, from the simulator's CSV (not the parquet: CSV is rounded)."""
    return _simulate(tmp_path_factory.mktemp("sim_clean"), FaultConfig(), n_buses=2, seed=5)


@pytest.fixture(scope="session")
def faulty_table(tmp_path_factory: pytest.TempPathFactory) -> TelemetryTable:
    """One bus without drive-train columns, with NaN current runs, gaps, 20 Hz stretches and
    duplicate rows."""
    faults = FaultConfig(
        hz20_stretches=2,
        duplicate_fraction=0.01,
        time_gaps=2,
        nan_current_runs=3,
        drop_drive_columns=True,
    )
    return _simulate(tmp_path_factory.mktemp("sim_faulty"), faults, n_buses=1, seed=8)
