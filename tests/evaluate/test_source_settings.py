"""The source's algorithm in ``evaluate --compare`` runs without any of our additions."""

from __future__ import annotations

import dataclasses

from busenergy.engine import EngineSettings
from busenergy.evaluate.compare import SOURCE_SETTINGS


def test_the_source_starts_every_trip_from_the_reference_without_context():
    ours = EngineSettings()
    source = dataclasses.replace(ours, **SOURCE_SETTINGS)
    # ours is on by default, the source has neither the departure prior nor the context
    assert ours.prior_recent_share > 0.0 and ours.context_profiles
    assert source.prior_recent_share == 0.0
    assert not source.context_profiles
    # nor the evidence bound, the ramps or the reliability floor (issue 8)
    assert source.projection == "source" and source.update_history_trips == 0
    for name in ("mass_half_share", "aux_half_share", "battery_only_half_share"):
        assert getattr(source, name) == 0.0, name
    assert source.reliability_floor_share == 0.0
