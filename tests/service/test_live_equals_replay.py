"""Live equals replay (issue 6, "Done when"): a bus day published through each transport into
a running ``busenergy serve`` gives the trips ``busenergy replay`` gives on the same file.

Both start from a copy of the same store (base profiles of T-A and T-B), run as the user
runs them (subprocesses of the installed ``busenergy`` command), and learn (four trips: the
post-processing updates the routes' profiles, flag ``profile_updated``), so the comparison
covers trip detection, the online correction, post-processing and profile updates.

Tolerance: the CSV is written with the simulator's decimals (``busenergy.wire.EXACT_DECIMALS``,
times to the millisecond), which the wire format (``publish --decimals exact``, the default)
carries bit for bit: the engine sees the very same doubles live and in replay, in the same
order, so the results are expected identical. The assertion allows a relative 1e-9 (far below
anything physical: 1e-9 of a 2 kWh trip is 7 mJ) and the test also checks they are in fact
bit-equal, so a drift would be seen.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pandas as pd
import pytest
from numpy.testing import assert_allclose

from busenergy.store import open_store
from busenergy.telemetry import write_telemetry
from busenergy.wire import EXACT_DECIMALS
from tests.service.conftest import BUSENERGY, serve_process
from tests.uplink.brokers import SHARED_MQTT, SHARED_NATS, port_open, unique_vehicle
from tests.uplink.cases import day_of

pytestmark = pytest.mark.slow


def exact_csv(frame: pd.DataFrame, path: Path) -> Path:
    """Write ``frame`` with the wire's exact decimals (as the simulator writes its CSV)."""
    out = frame.copy()
    out["time"] = [float(f"{t:.3f}") for t in out["time"]]
    for name, k in EXACT_DECIMALS.items():
        if name in out:
            out[name] = [float(f"{v:.{k}f}") for v in out[name]]
    return write_telemetry(out, path)


def run(args: list[str], timeout_s: float = 120.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(BUSENERGY), *args], capture_output=True, text=True, timeout=timeout_s, check=False
    )


@pytest.mark.parametrize("transport", ["http", "nats", "mqtt"])
def test_live_equals_replay(transport, tmp_path, profiled_sqlite, routes_file):
    broker = {"nats": (SHARED_NATS, 4222), "mqtt": (SHARED_MQTT, 1883)}.get(transport)
    if broker is not None and not port_open(broker[1]):
        pytest.skip(f"the machine's {transport} broker is not running")
    vid = unique_vehicle()
    day = day_of(vid, n_trips=4)
    csv = exact_csv(day, tmp_path / "day.csv")
    live_store = tmp_path / "live.sqlite"
    replay_store = tmp_path / "replay.sqlite"
    shutil.copy(profiled_sqlite, live_store)
    shutil.copy(profiled_sqlite, replay_store)

    args = ["--routes", str(routes_file), "--store", str(live_store), "--listen", "127.0.0.1:0"]
    if broker is not None:
        args += [f"--{transport}", broker[0]]
    with serve_process(args, tmp_path / "serve.log") as serve:
        url = serve.wait_ready()
        to = url if broker is None else broker[0]
        published = run(["publish", "--to", to, "--speed", "0", "--timeout", "30", str(csv)])
        assert published.returncode == 0, published.stderr + serve.text()
        assert f"sent {len(day):,} samples" in published.stdout
        assert "0 duplicate, 0 late" in published.stdout
        assert serve.terminate() == 0, serve.text()

    replayed = run(
        [
            "replay",
            "--routes",
            str(routes_file),
            "--store",
            str(replay_store),
            "--out",
            str(tmp_path / "predictions.csv"),
            str(csv),
        ]
    )
    assert replayed.returncode == 0, replayed.stderr

    with open_store(str(live_store)) as st:
        live = [t for t in st.list_trips() if t.vehicle_id == vid]
        live_updated = [st.load_profile(r, "updated") for r in ("T-A", "T-B")]
    with open_store(str(replay_store)) as st:
        want = [t for t in st.list_trips() if t.vehicle_id == vid]
        want_updated = [st.load_profile(r, "updated") for r in ("T-A", "T-B")]
    assert len(want) == 4, want
    assert [(t.trip, t.route_id, t.status, t.profile) for t in live] == [
        (t.trip, t.route_id, t.status, t.profile) for t in want
    ]
    assert [t.flags for t in live] == [t.flags for t in want]
    # the post-processing learnt the same updated profiles from the live trips
    for got_p, want_p in zip(live_updated, want_updated, strict=True):
        assert got_p is not None and want_p is not None, "learning was not exercised"
        assert got_p.trip_count == want_p.trip_count
        for name in ("distance_m", "rci_m_s2", "time_s", "aux_power_w"):
            assert_allclose(getattr(got_p, name), getattr(want_p, name), rtol=1e-9, err_msg=name)
        assert got_p.mass_kg == want_p.mass_kg
    for name in ("start_time", "end_time", "distance_m", "measured_kwh", "final_projected_kwh"):
        got = [getattr(t, name) for t in live]
        exp = [getattr(t, name) for t in want]
        assert_allclose(got, exp, rtol=1e-9, atol=0.0, err_msg=name)
        assert got == exp, f"{name}: within 1e-9 but not bit-equal: {got} vs {exp}"
    assert [t.n_samples for t in live] == [t.n_samples for t in want]
