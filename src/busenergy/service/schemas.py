"""JSON shapes of the HTTP API, as pydantic models: they document ``/openapi.json``.

The handlers build their JSON from the records directly (fast, NaN as ``null``); these
models describe it, and the API tests validate every response against them, so the
documentation cannot drift from what is sent. Field names are the contract's
(CONTRACT.md "Predictions CSV", "Trips CSV", "Live service"); a value that is unknown or
NaN is ``null``.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class PredictionModel(BaseModel):
    """One prediction: a row of the predictions CSV, then the project's extras."""

    time: float = Field(description="The input sample's time [s].")
    vehicle_id: str
    route_id: str
    trip: str = Field(description="Trip identifier, unique within the store.")
    distance: float | None = Field(description="Distance since the trip started [m].")
    progress: float | None = Field(description="Distance / reference route length [0..1].")
    normative_kwh: float | None = Field(description="Offline estimate of the trip [kWh].")
    projected_kwh: float | None = Field(description="Online estimate of the trip [kWh].")
    measured_kwh: float | None = Field(description="Battery energy since the start [kWh].")
    estimated_kwh: float | None = Field(description="Model estimate since the start [kWh].")
    reliability: float | None = Field(description="Reliability, 0..100 [%].")
    mass_kg: float | None = Field(description="Current mass estimate [kg].")
    aux_gain: float | None = Field(description="Current auxiliary gain estimate [1].")
    error_pct: float | None = Field(None, description="(estimated - measured) / measured [%].")
    deviation_pct: float | None = Field(
        None, description="(projected - normative) / normative [%]."
    )
    remainder_kwh: float | None = Field(None, description="Measured + remainder form [kWh].")
    source_kwh: float | None = Field(None, description="The source's projection form [kWh].")
    drive_measured_kwh: float | None = Field(None, description="Drive-train energy [kWh].")
    aux_measured_kwh: float | None = Field(None, description="Auxiliary energy [kWh].")
    checks: int | None = Field(None, description="Bit mask of the system checks.")
    bridged_kwh: float | None = Field(
        None, description="Part of measured_kwh modelled over data gaps [kWh]."
    )
    projected_low_kwh: float | None = Field(
        None, description="90 % interval of projected_kwh, low end [kWh]."
    )
    projected_high_kwh: float | None = Field(
        None, description="90 % interval of projected_kwh, high end [kWh]."
    )

    model_config = ConfigDict(extra="allow")


class VehicleModel(BaseModel):
    """A vehicle: identity, state, latest position, then its latest prediction's fields.

    The prediction fields are ``null`` while the vehicle is idle (no trip running).
    """

    vehicle_id: str
    route_id: str = Field(description="Route of the running trip, else as scheduled.")
    trip: str = Field(description='The running trip ("" when idle).')
    state: Literal["idle", "on_trip"]
    last_seen: float = Field(description="Wall-clock time of its last batch, UNIX epoch [s].")
    stale: bool = Field(description="Silent for longer than the service's stale_after_s.")
    sample_time: float | None = Field(description="Time of its latest sample [s].")
    lat: float | None = Field(description="Latest latitude [deg].")
    lon: float | None = Field(description="Latest longitude [deg].")
    heading: float | None = Field(description="Latest heading [deg].")
    speed: float | None = Field(description="Latest speed [m/s].")
    soc: float | None = Field(description="Latest state of charge [%].")
    time: float | None = Field(description="Time of the latest prediction's sample [s].")
    distance: float | None = Field(description="Distance since the trip started [m].")
    progress: float | None = Field(description="Distance / reference route length [0..1].")
    normative_kwh: float | None = Field(description="Offline estimate of the trip [kWh].")
    projected_kwh: float | None = Field(description="Online estimate of the trip [kWh].")
    measured_kwh: float | None = Field(description="Battery energy since the start [kWh].")
    estimated_kwh: float | None = Field(description="Model estimate since the start [kWh].")
    reliability: float | None = Field(description="Reliability, 0..100 [%].")
    mass_kg: float | None = Field(description="Current mass estimate [kg].")
    aux_gain: float | None = Field(description="Current auxiliary gain estimate [1].")

    model_config = ConfigDict(extra="allow")


class TripModel(BaseModel):
    """One finished trip: the trips CSV's columns, then the project's extras."""

    vehicle_id: str
    route_id: str
    trip: str
    start_time: float = Field(description="Departure from the start zone [s].")
    end_time: float = Field(description="Arrival in the stop zone, or abandonment [s].")
    distance_m: float | None = Field(description="Distance travelled [m].")
    measured_kwh: float | None = Field(description="Battery energy over the trip [kWh].")
    normative_kwh: float | None = Field(description="Offline estimate [kWh].")
    final_projected_kwh: float | None = Field(description="Last online projection [kWh].")
    profile: str = Field(description="Reference profile used: base, updated or prior.")
    status: Literal["complete", "abandoned"]
    drive_kwh: float | None = Field(None, description="Drive-train energy [kWh].")
    aux_kwh: float | None = Field(None, description="Auxiliary energy [kWh].")
    mass_kg: float | None = Field(None, description="Final mass estimate [kg].")
    aux_gain: float | None = Field(None, description="Final auxiliary gain estimate [1].")
    flags: str = Field("", description="Semicolon-separated flags raised during the trip.")
    n_samples: int = Field(0, description="Samples used during the trip.")
    bridged_s: float | None = Field(None, description="Time in data gaps, bridged [s].")
    bridged_kwh: float | None = Field(
        None, description="Part of measured_kwh modelled over those gaps [kWh]."
    )

    model_config = ConfigDict(extra="allow")


class HealthModel(BaseModel):
    """The ``/healthz`` document."""

    status: Literal["ok", "stopping"]
    samples_received: int
    samples_processed: int
    vehicles: int
    vehicles_on_trip: int
    vehicles_stale: int
    batches: dict[str, int] = Field(description="Batches by ingest outcome.")
    bad_messages: int
    store_errors: int
    uptime_s: float = Field(description="Time since the service started [s].")
    last_event_id: int = Field(description="Id of the newest stream event.")

    model_config = ConfigDict(extra="allow")


class IngestAck(BaseModel):
    """What the ingest answers for one accepted telemetry batch (HTTP 202, WebSocket)."""

    outcome: Literal["accepted", "buffered", "duplicate", "late"] = Field(
        description="accepted: processed now; buffered: held until its predecessors "
        "arrive; duplicate: seen before, ignored; late: its place was given up, set aside."
    )
    vehicle_id: str
    boot_id: str
    seq: int
    samples: int = Field(description="Samples in the batch.")


class IngestRefusal(BaseModel):
    """A telemetry message the ingest did not take: the error and the ack's fields."""

    detail: str = Field(description="What was wrong and what is expected.")
    outcome: Literal["rejected", "unavailable"] = Field(
        description="rejected: not a valid batch (sending it again will not help); "
        "unavailable: the service is stopping (send it again later)."
    )
    error: str
    vehicle_id: str = Field(description='The batch\'s ("" when it could not be decoded).')
    boot_id: str
    seq: int = Field(description="The batch's (-1 when it could not be decoded).")
    status: int = Field(description="The HTTP status (also on the WebSocket).")


class ErrorModel(BaseModel):
    """An error: a one-line message saying what was wrong and what is expected."""

    detail: str


__all__ = [
    "ErrorModel",
    "HealthModel",
    "IngestAck",
    "IngestRefusal",
    "PredictionModel",
    "TripModel",
    "VehicleModel",
]
