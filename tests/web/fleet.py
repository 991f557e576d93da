"""A small simulated fleet for the display's tests: routes, a profiled store, telemetry.

Built from ``tests/synth.py`` (a bus shuttling on the straight routes T-A west and T-B
east, 10 Hz, known energies): base profiles of both routes from a history day of ``bus0``
(``busenergy.engine.build_profile``), and three buses' live days:

- ``bus1``: normal load, on ``fleet.csv``;
- ``bus2``: heavily loaded (it deviates from the normative energy) and, in its second
  trip, a stretch where only every fifth sample arrives (2 Hz): the CAN check fails there;
  on ``fleet.csv``;
- ``bus3``: normal, on its own file ``bus3.csv`` so that the tests can pause its publisher
  (SIGSTOP) and watch it go stale.

Each bus starts its day a little later than the one before, so the buses are at
different points of their trips.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from busenergy.engine import build_profile
from busenergy.routes import RouteSet, write_routes
from busenergy.store import open_store
from busenergy.telemetry.readers import table_from_frame
from tests.synth import make_day, route_set

LENGTH_M = 2000.0
T0_S = 1_700_000_000.0
#: Sample time over which bus2 sends only every fifth sample [s after its first sample].
CAN_GAP_S = (300.0, 420.0)


@dataclass(frozen=True)
class FleetFiles:
    """Where :func:`make_fleet` wrote things."""

    routes: Path
    store: Path
    fleet_csv: Path
    bus3_csv: Path
    vehicles: tuple[str, ...]
    routes_set: RouteSet


def _thin(frame: pd.DataFrame, start_s: float, end_s: float, keep_every: int) -> pd.DataFrame:
    """Drop samples in [start_s, end_s) after the frame's first sample but every n-th."""
    rel = frame["time"].to_numpy() - float(frame["time"].iloc[0])
    inside = (rel >= start_s) & (rel < end_s)
    idx = np.arange(len(frame))
    keep = ~inside | (idx % keep_every == 0)
    return frame.loc[keep].reset_index(drop=True)


def _discharge(frame: pd.DataFrame, start_pct: float = 92.0, capacity_kwh: float = 300.0) -> None:
    """A state of charge that falls with the battery energy used (synth keeps it at 80 %)."""
    t = frame["time"].to_numpy()
    p_w = frame["battery_voltage"].to_numpy() * frame["battery_current"].to_numpy()
    e_kwh = np.concatenate(([0.0], np.cumsum(p_w[1:] * np.diff(t)))) / 3.6e6
    frame["soc"] = start_pct - 100.0 * e_kwh / capacity_kwh


def make_fleet(folder: Path, n_trips: int = 5) -> FleetFiles:
    """Write ``routes.toml``, ``store.sqlite`` (base profiles) and the telemetry files."""
    folder.mkdir(parents=True, exist_ok=True)
    routes = route_set(length_m=LENGTH_M)
    routes_path = folder / "routes.toml"
    write_routes(routes, routes_path)
    history = make_day(vehicle_id="bus0", n_trips=4, length_m=LENGTH_M, seed=11, layover_s=20.0)
    store_path = folder / "store.sqlite"
    with open_store(str(store_path)) as store:
        table = table_from_frame(history)
        for rid in ("T-A", "T-B"):
            build_profile(table, routes, rid, store)
    common = {"n_trips": n_trips, "length_m": LENGTH_M, "layover_s": 15.0}
    bus1 = make_day(vehicle_id="bus1", t0=T0_S, seed=5, mass_kg=(20_500.0,), **common)
    bus2 = make_day(vehicle_id="bus2", t0=T0_S + 35.0, seed=6, mass_kg=(27_000.0,), **common)
    bus2 = _thin(bus2, CAN_GAP_S[0], CAN_GAP_S[1], 5)
    for bus in (bus1, bus2):
        _discharge(bus)
    bus3 = make_day(vehicle_id="bus3", t0=T0_S + 70.0, seed=7, mass_kg=(21_000.0,), **common)
    _discharge(bus3)
    fleet = pd.concat([bus1, bus2], ignore_index=True).sort_values("time", kind="stable")
    fleet_csv = folder / "fleet.csv"
    fleet.to_csv(fleet_csv, index=False)
    bus3_csv = folder / "bus3.csv"
    bus3.to_csv(bus3_csv, index=False)
    return FleetFiles(
        routes_path, store_path, fleet_csv, bus3_csv, ("bus1", "bus2", "bus3"), routes
    )


if __name__ == "__main__":  # python -m tests.web.fleet FOLDER: write the files, for a demo
    import sys

    made = make_fleet(Path(sys.argv[1] if len(sys.argv) > 1 else "out/web-fleet"))
    print(made)
