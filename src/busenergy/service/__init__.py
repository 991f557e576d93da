"""The fleet service: ordered ingest, one engine per vehicle, the API, stream and brokers.

The names below are imported on first use (PEP 562), so that ``busenergy.service.cli``,
which every ``busenergy`` command imports to register ``serve``, does not load the engine
and pandas for commands that never serve.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from busenergy.service.core import FleetService, ServiceSettings, VehicleStatus
    from busenergy.service.hub import Event, EventHub, Subscription
    from busenergy.service.ingest import OrderSettings, Outcome, Sequencer

_WHERE = {
    "Event": "hub",
    "EventHub": "hub",
    "FleetService": "core",
    "OrderSettings": "ingest",
    "Outcome": "ingest",
    "Sequencer": "ingest",
    "ServiceSettings": "core",
    "Subscription": "hub",
    "VehicleStatus": "core",
}


def __getattr__(name: str) -> Any:
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module 'busenergy.service' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"busenergy.service.{module}"), name)
    globals()[name] = value
    return value


__all__ = [
    "Event",
    "EventHub",
    "FleetService",
    "OrderSettings",
    "Outcome",
    "Sequencer",
    "ServiceSettings",
    "Subscription",
    "VehicleStatus",
]
