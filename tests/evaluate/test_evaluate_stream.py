"""``evaluate`` on streamed files scores each trip as it ends (no predictions kept) and
gives the very figures of scoring the kept predictions frames (today's path)."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from busenergy.engine import EngineSettings, build_profile, replay
from busenergy.evaluate import EngineApi, run_evaluation, split_days
from busenergy.store import open_store
from busenergy.telemetry import read_telemetry
from busenergy.telemetry.stream import open_telemetry
from tests.synth import make_day, route_set

DAY_S = 86_400.0


def test_streamed_evaluation_gives_the_kept_frames_figures(tmp_path: Path) -> None:
    files = []
    for day in range(3):
        for bus in (1, 2):
            frame = make_day(f"bus{bus}", n_trips=4, dt=0.5, seed=10 * day + bus,
                             t0=1_700_000_000.0 + DAY_S * day + 6 * 3600.0 + 90 * bus)  # fmt: skip
            frame["distance"] += 1.0e5 * day
            path = tmp_path / f"day{day}-bus{bus}.csv"
            frame.to_csv(path, index=False)
            files.append(path)
    routes = route_set()
    settings = EngineSettings()
    kept_api = EngineApi(build_profile=build_profile, replay=replay, open_store=open_store)
    train, validation = split_days(read_telemetry(files), validation_days=1)
    kept = run_evaluation(
        train, validation, routes, ["T-A", "T-B"], tmp_path / "kept", settings, api=kept_api
    )
    with open_telemetry(files, unit_rows=200, chunk_rows=500) as stream:
        s_train, s_validation = split_days(stream, validation_days=1)
        streamed = run_evaluation(
            s_train, s_validation, routes, ["T-A", "T-B"], tmp_path / "streamed", settings
        )
    assert all(r.predictions.empty for r in streamed.runs)
    assert [r.n_predictions for r in streamed.runs] == [r.n_predictions for r in kept.runs]
    assert kept.runs[0].n_predictions > 10_000
    pd.testing.assert_frame_equal(streamed.per_trip, kept.per_trip)
    pd.testing.assert_frame_equal(streamed.summary, kept.summary)
    assert streamed.notes == kept.notes
    assert len(kept.per_trip) == 2 * 8 + 2 * 8 + 2 * 8  # scenarios 1, 2 (16 each), 3 twice
