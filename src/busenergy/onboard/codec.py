"""How the agent turns records into bytes: the project's wire format, looked up lazily.

The agent depends on :class:`Codec` only; :func:`wire_codec` binds it to
:mod:`busenergy.wire` (protobuf, ``proto/busenergy/v1``) when the agent starts, so that
importing :mod:`busenergy.onboard` needs no generated code. Telemetry travels as one
``TelemetryBatch`` per message; predictions and the trips that ended travel together as
one ``PredictionBatch`` per message (``kind`` ``predictions``).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Sequence
from typing import Any, Protocol

from busenergy.onboard.uplink import OnboardError
from busenergy.records import Prediction, TelemetryBatch, TripSummary


class Codec(Protocol):
    """Records to message payloads."""

    def encode_batch(self, batch: TelemetryBatch) -> bytes:
        """One telemetry batch (forward mode)."""
        ...

    def encode_predictions(self, predictions: Sequence[Prediction]) -> bytes:
        """Thinned predictions (engine mode)."""
        ...

    def encode_trips(self, trips: Sequence[TripSummary]) -> bytes:
        """Trips that ended (engine mode)."""
        ...


class WireCodec:
    """:class:`Codec` on :mod:`busenergy.wire` (resolved at construction).

    Telemetry: ``encode_batch``; predictions and trips: ``encode_prediction_batch``, taken
    from the package or, until it exports them, from its ``telemetry`` and ``predictions``
    modules. Raises :class:`OnboardError` when the wire module lacks an encoder.
    """

    def __init__(self) -> None:
        self._encode_batch: Callable[[TelemetryBatch], bytes] = _find(
            "encode_batch", "busenergy.wire", "busenergy.wire.telemetry"
        )
        self._encode_predictions: Callable[..., bytes] = _find(
            "encode_prediction_batch", "busenergy.wire", "busenergy.wire.predictions"
        )

    def encode_batch(self, batch: TelemetryBatch) -> bytes:
        """One telemetry batch as ``busenergy.v1.TelemetryBatch`` bytes."""
        return self._encode_batch(batch)

    def encode_predictions(self, predictions: Sequence[Prediction]) -> bytes:
        """Predictions as a ``busenergy.v1.PredictionBatch`` without trips."""
        return self._encode_predictions(predictions, ())

    def encode_trips(self, trips: Sequence[TripSummary]) -> bytes:
        """Trips as a ``busenergy.v1.PredictionBatch`` without predictions."""
        return self._encode_predictions((), trips)


def _find(name: str, *modules: str) -> Any:
    problems = []
    for module in modules:
        try:
            mod = importlib.import_module(module)
        except ImportError as exc:
            problems.append(f"{module}: {exc}")
            continue
        fn = getattr(mod, name, None)
        if fn is not None:
            return fn
        problems.append(f"{module} has no {name}")
    raise OnboardError(
        f"the wire format has no {name}() ({'; '.join(problems)}); the on-board agent needs "
        "it to send messages: reinstall busenergy"
    )


def wire_codec() -> Codec:
    """The project's wire format as a :class:`Codec`."""
    return WireCodec()
