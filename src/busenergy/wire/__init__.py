"""The wire format: records <-> bytes (protobuf) and <-> JSON-ready dicts, nothing else.

The schema is ``proto/busenergy/v1/*.proto`` (the one source of the format); its Python
bindings are generated into :mod:`busenergy.wire._pb` by ``scripts/gen_proto.sh``. No I/O,
no service logic here: transports and the service call these functions.

- :mod:`~busenergy.wire.telemetry`    :func:`encode_batch` / :func:`decode_batch`, the
  fixed-point channels and their :data:`DEFAULT_DECIMALS` / :data:`EXACT_DECIMALS`
- :mod:`~busenergy.wire.batching`     one-second batches: :class:`SecondBatcher`,
  :func:`batches_from_samples`, :func:`batches_from_table`, :func:`new_boot_id`
- :mod:`~busenergy.wire.predictions`  predictions, trips and prediction batches
- :mod:`~busenergy.wire.json_mapping` the HTTP API's JSON shapes
- :mod:`~busenergy.wire.gtfs_rt`      the GTFS-Realtime vehicle-positions feed and its
  extension
- :mod:`~busenergy.wire.errors`       :class:`WireError`, the one exception of all of them
"""

from busenergy.wire.batching import (
    SecondBatcher,
    batches_from_samples,
    batches_from_table,
    new_boot_id,
)
from busenergy.wire.errors import WireError
from busenergy.wire.gtfs_rt import (
    VehiclePositionInput,
    vehicle_positions_feed,
    vehicle_positions_from_feed,
)
from busenergy.wire.json_mapping import (
    batch_from_json,
    batch_to_json,
    prediction_to_json,
    trip_to_json,
)
from busenergy.wire.predictions import (
    decode_prediction,
    decode_prediction_batch,
    decode_trip,
    encode_prediction,
    encode_prediction_batch,
    encode_trip,
)
from busenergy.wire.telemetry import (
    DEFAULT_DECIMALS,
    EXACT_DECIMALS,
    MAX_BATCH_BYTES,
    MAX_SAMPLES,
    WIRE_VERSION,
    decode_batch,
    encode_batch,
    wire_columns,
)

__all__ = [
    "DEFAULT_DECIMALS",
    "EXACT_DECIMALS",
    "MAX_BATCH_BYTES",
    "MAX_SAMPLES",
    "WIRE_VERSION",
    "SecondBatcher",
    "VehiclePositionInput",
    "WireError",
    "batch_from_json",
    "batch_to_json",
    "batches_from_samples",
    "batches_from_table",
    "decode_batch",
    "decode_prediction",
    "decode_prediction_batch",
    "decode_trip",
    "encode_batch",
    "encode_prediction",
    "encode_prediction_batch",
    "encode_trip",
    "new_boot_id",
    "prediction_to_json",
    "trip_to_json",
    "vehicle_positions_feed",
    "vehicle_positions_from_feed",
    "wire_columns",
]
