"""The per-sample engine loop alone, for instruction counts with callgrind (exact, repeatable).

Wall-clock rates on a shared machine are noisy; callgrind counts instructions. Run the
loop and the set-up alone, and subtract::

    valgrind --tool=callgrind --callgrind-out-file=/dev/null python benchmarks/engine_loop.py setup
    valgrind --tool=callgrind --callgrind-out-file=/dev/null python benchmarks/engine_loop.py run

The difference of the two "I refs" totals is the engine's cost on the synthetic day's
samples (20,404 samples, 4 trips of 3 km, ``tests/synth.py``). To compare two versions,
run both in the same way (e.g. an older checkout with ``PYTHONPATH=<its src>``).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from busenergy.engine import EngineSettings, build_profile  # noqa: E402
from busenergy.engine.fleet import STEP_COLUMNS  # noqa: E402
from busenergy.engine.learning import RouteProfiles  # noqa: E402
from busenergy.engine.vehicle import VehicleEngine  # noqa: E402
from busenergy.store.memory import MemoryStore  # noqa: E402
from busenergy.telemetry.readers import table_from_frame  # noqa: E402
from tests.synth import make_day, route_set  # noqa: E402


def main() -> None:
    mode = sys.argv[1] if len(sys.argv) > 1 else "run"
    routes = route_set()
    frame = make_day(n_trips=4, seed=1)
    store = MemoryStore()
    build_profile(table_from_frame(frame), routes, "T-A", store)
    profiles = RouteProfiles(store)
    cols = [frame[c].to_numpy(dtype=np.float64).tolist() for c in STEP_COLUMNS]
    rows = list(zip(*cols, strict=True))
    if mode != "run":
        return
    eng = VehicleEngine("bus1", routes, profiles, None, EngineSettings(learning=False))
    step = eng.step
    n = sum(1 for r in rows if step(*r) is not None)
    print(f"{len(rows):,} samples, {n:,} predictions")


if __name__ == "__main__":
    main()
