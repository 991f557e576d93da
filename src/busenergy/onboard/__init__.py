"""The bus side (``busenergy onboard``): CAN and GPS in, samples, engine, queue, uplink.

- :mod:`~busenergy.onboard.canbus`     ``fms.dbc``, :class:`CanDecoder`, its inverse
- :mod:`~busenergy.onboard.gps`        NMEA 0183: :class:`NmeaParser`, :class:`GpsTracker`
- :mod:`~busenergy.onboard.assembler`  :class:`SampleAssembler`: one sample per tick (10 Hz)
- :mod:`~busenergy.onboard.sources`    CAN log, live CAN bus, telemetry CSV
- :mod:`~busenergy.onboard.queue`      :class:`DiskQueue`: durable store-and-forward (SQLite WAL)
- :mod:`~busenergy.onboard.uplink`     the :class:`Uplink` protocol, :class:`UplinkError`, a fake
- :mod:`~busenergy.onboard.codec`      records to bytes through :mod:`busenergy.wire`
- :mod:`~busenergy.onboard.agent`      :class:`OnboardAgent`: the loop, engine or forward mode
- :mod:`~busenergy.onboard.cli`        :func:`run_onboard`, the command's one function

Data flows one way: frames and NMEA lines -> decoder and tracker -> assembler -> samples
-> (engine) -> queue -> uplink. Nothing here imports the service.

The names below are imported on first use (PEP 562), so that ``busenergy``'s command line,
which registers ``onboard``, does not load python-can and cantools for every command.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from busenergy.onboard.agent import (
        MODES,
        AgentCounters,
        AgentSettings,
        OnboardAgent,
        PredictionThinner,
        new_boot_id,
        thin,
    )
    from busenergy.onboard.assembler import AssemblerSettings, SampleAssembler
    from busenergy.onboard.canbus import (
        CONTRACT_SIGNALS,
        DBC_PATH,
        CanDecoder,
        encode_samples_to_can,
        load_fms_database,
    )
    from busenergy.onboard.codec import Codec, WireCodec, wire_codec
    from busenergy.onboard.gps import GpsTracker, GpsUpdate, NmeaParser, format_gga, format_rmc
    from busenergy.onboard.queue import DiskQueue, QueuedMessage, QueueStats
    from busenergy.onboard.sources import CanBusSource, CanLogSource, CsvSource, SampleSource
    from busenergy.onboard.uplink import KINDS, MemoryUplink, OnboardError, Uplink, UplinkError

_WHERE: dict[str, str] = {
    "AgentCounters": "busenergy.onboard.agent",
    "AgentSettings": "busenergy.onboard.agent",
    "AssemblerSettings": "busenergy.onboard.assembler",
    "CONTRACT_SIGNALS": "busenergy.onboard.canbus",
    "CanBusSource": "busenergy.onboard.sources",
    "CanDecoder": "busenergy.onboard.canbus",
    "CanLogSource": "busenergy.onboard.sources",
    "Codec": "busenergy.onboard.codec",
    "CsvSource": "busenergy.onboard.sources",
    "DBC_PATH": "busenergy.onboard.canbus",
    "DiskQueue": "busenergy.onboard.queue",
    "GpsTracker": "busenergy.onboard.gps",
    "GpsUpdate": "busenergy.onboard.gps",
    "KINDS": "busenergy.onboard.uplink",
    "MODES": "busenergy.onboard.agent",
    "MemoryUplink": "busenergy.onboard.uplink",
    "NmeaParser": "busenergy.onboard.gps",
    "OnboardAgent": "busenergy.onboard.agent",
    "OnboardError": "busenergy.onboard.uplink",
    "PredictionThinner": "busenergy.onboard.agent",
    "QueueStats": "busenergy.onboard.queue",
    "QueuedMessage": "busenergy.onboard.queue",
    "SampleAssembler": "busenergy.onboard.assembler",
    "SampleSource": "busenergy.onboard.sources",
    "Uplink": "busenergy.onboard.uplink",
    "UplinkError": "busenergy.onboard.uplink",
    "WireCodec": "busenergy.onboard.codec",
    "encode_samples_to_can": "busenergy.onboard.canbus",
    "format_gga": "busenergy.onboard.gps",
    "format_rmc": "busenergy.onboard.gps",
    "load_fms_database": "busenergy.onboard.canbus",
    "new_boot_id": "busenergy.onboard.agent",
    "thin": "busenergy.onboard.agent",
    "wire_codec": "busenergy.onboard.codec",
}


def __getattr__(name: str) -> Any:
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module 'busenergy.onboard' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


__all__ = [
    "CONTRACT_SIGNALS",
    "DBC_PATH",
    "KINDS",
    "MODES",
    "AgentCounters",
    "AgentSettings",
    "AssemblerSettings",
    "CanBusSource",
    "CanDecoder",
    "CanLogSource",
    "Codec",
    "CsvSource",
    "DiskQueue",
    "GpsTracker",
    "GpsUpdate",
    "MemoryUplink",
    "NmeaParser",
    "OnboardAgent",
    "OnboardError",
    "PredictionThinner",
    "QueueStats",
    "QueuedMessage",
    "SampleAssembler",
    "SampleSource",
    "Uplink",
    "UplinkError",
    "WireCodec",
    "encode_samples_to_can",
    "format_gga",
    "format_rmc",
    "load_fms_database",
    "new_boot_id",
    "thin",
    "wire_codec",
]
