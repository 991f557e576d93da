"""The fleet service: ordered ingest, one engine per vehicle, the API, stream and brokers."""

from busenergy.service.core import FleetService, ServiceSettings, VehicleStatus
from busenergy.service.hub import Event, EventHub, Subscription
from busenergy.service.ingest import OrderSettings, Outcome, Sequencer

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
