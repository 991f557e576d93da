"""The per-vehicle engine (state machine, predictions, checks, learning), the fleet, replay.

Replay's names (:func:`replay`, :func:`build_profile`, ...) need pandas and are imported on
first use, so the live and on-board paths (:class:`Fleet`, :class:`VehicleEngine`) stay
light.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from busenergy.engine.checks import CHECKS, failed_checks, passed_checks
from busenergy.engine.fleet import Fleet
from busenergy.engine.learning import ActiveProfile, Learner, RouteProfiles
from busenergy.engine.settings import EngineSettings
from busenergy.engine.vehicle import VehicleEngine, reliability_pct

if TYPE_CHECKING:
    from busenergy.engine.replay import (
        ReplayResult,
        build_profile,
        cut_trips,
        replay,
        trips_frame,
    )

_LAZY = {
    name: "busenergy.engine.replay"
    for name in ("ReplayResult", "build_profile", "cut_trips", "replay", "trips_frame")
}


def __getattr__(name: str) -> Any:
    module_name = _LAZY.get(name)
    if module_name is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    module = importlib.import_module(module_name)
    # bind every lazy name at once: importing ``busenergy.engine.replay`` binds the module
    # to this package's ``replay`` attribute, which the function must shadow
    for lazy, source in _LAZY.items():
        if source == module_name:
            globals()[lazy] = getattr(module, lazy)
    return globals()[name]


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
