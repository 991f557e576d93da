"""Broker accounts of a fleet: who may publish and read which subject or topic.

- :func:`nats_config`: a ``nats-server`` authorization block with one NKey user per bus
  (publish only ``<prefix>.{telemetry,predictions,trips}.<its id>``, read only its own
  reply subjects ``_INBOX.<its id>.>``), one for the service (read
  ``<prefix>.telemetry.*``, publish predictions, trips and dead letters, answer requests)
  and one for displays (read predictions and trips), and the users' seed files.
- :func:`mosquitto_config`: a Mosquitto 2.0 password file (PBKDF2-SHA512, ``$7$``) and
  a pattern ACL to the same effect (``pattern write <prefix>/telemetry/%u``, ...).
- ``busenergy security nats-config`` / ``mosquitto-config`` write them
  (:mod:`busenergy.security.cli`).

README "Security" shows the commands.
"""

from busenergy.security.accounts import (
    DISPLAY_USER,
    SERVICE_USER,
    MosquittoFiles,
    NatsFiles,
    mosquitto_config,
    mosquitto_hash,
    nats_config,
    new_user_seed,
    read_vehicle_ids,
)

__all__ = [
    "DISPLAY_USER",
    "SERVICE_USER",
    "MosquittoFiles",
    "NatsFiles",
    "mosquitto_config",
    "mosquitto_hash",
    "nats_config",
    "new_user_seed",
    "read_vehicle_ids",
]
