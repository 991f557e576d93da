"""The per-vehicle engine (state machine, predictions, checks, learning) and replay."""

from busenergy.engine.checks import CHECKS, failed_checks, passed_checks
from busenergy.engine.learning import ActiveProfile, Learner, RouteProfiles
from busenergy.engine.replay import (
    Fleet,
    ReplayResult,
    build_profile,
    cut_trips,
    replay,
    trips_frame,
)
from busenergy.engine.settings import EngineSettings
from busenergy.engine.vehicle import VehicleEngine, reliability_pct

__all__ = [
    "CHECKS",
    "ActiveProfile",
    "EngineSettings",
    "Fleet",
    "Learner",
    "ReplayResult",
    "RouteProfiles",
    "VehicleEngine",
    "build_profile",
    "cut_trips",
    "failed_checks",
    "passed_checks",
    "reliability_pct",
    "replay",
    "trips_frame",
]
