"""Shared fixtures of the on-board tests: small synthetic trips (tests/synth.py) as samples."""

from __future__ import annotations

import math

import pandas as pd
import pytest

from busenergy.records import SAMPLE_FIELDS, Sample
from tests.synth import make_day


def frame_samples(frame: pd.DataFrame) -> list[Sample]:
    """Contract samples of a synth frame (missing columns NaN)."""
    cols = []
    for name in SAMPLE_FIELDS:
        if name in frame.columns:
            cols.append(frame[name].tolist())
        else:
            cols.append([math.nan] * len(frame))
    return [Sample._make(row) for row in zip(*cols, strict=True)]


def with_bellows(samples: list[Sample]) -> list[Sample]:
    """Samples with bellow pressures filled in (the synth has none)."""
    return [
        s._replace(bellow_front=300.0 + i % 50, bellow_rear=420.5, bellow_middle=380.25)
        for i, s in enumerate(samples)
    ]


@pytest.fixture(scope="session")
def short_day() -> pd.DataFrame:
    """Two 1.5 km trips (T-A then T-B), 10 Hz, with known truth."""
    return make_day(n_trips=2, length_m=1500.0, seed=5, layover_s=30.0)


@pytest.fixture(scope="session")
def short_samples(short_day: pd.DataFrame) -> list[Sample]:
    return with_bellows(frame_samples(short_day))
