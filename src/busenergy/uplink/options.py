"""Broker credential options shared by ``busenergy serve``, ``publish`` and ``onboard``.

One definition of each option (flag, environment variable, help), used as the parameter's
type in every command that talks to a broker.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

NatsCredsOption = Annotated[
    Path | None,
    typer.Option(
        "--nats-creds",
        envvar="BUSENERGY_NATS_CREDS",
        help="NKey seed file (busenergy security nats-config) or JWT .creds file.",
    ),
]
NatsUserOption = Annotated[
    str | None, typer.Option("--nats-user", envvar="BUSENERGY_NATS_USER", help="NATS user.")
]
NatsPasswordOption = Annotated[
    str | None,
    typer.Option("--nats-password", envvar="BUSENERGY_NATS_PASSWORD", help="NATS password."),
]
MqttUserOption = Annotated[
    str | None, typer.Option("--mqtt-user", envvar="BUSENERGY_MQTT_USER", help="MQTT user.")
]
MqttPasswordOption = Annotated[
    str | None,
    typer.Option("--mqtt-password", envvar="BUSENERGY_MQTT_PASSWORD", help="MQTT password."),
]

__all__ = [
    "MqttPasswordOption",
    "MqttUserOption",
    "NatsCredsOption",
    "NatsPasswordOption",
    "NatsUserOption",
]
