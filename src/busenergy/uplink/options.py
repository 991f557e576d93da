"""Broker options shared by ``busenergy serve``, ``publish`` and ``onboard``.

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
SubjectPrefixOption = Annotated[
    str,
    typer.Option(
        "--subject-prefix",
        envvar="BUSENERGY_SUBJECT_PREFIX",
        help="First token of the NATS subjects / MQTT topics (busenergy.telemetry.<id>); "
        "the same in every part of a deployment.",
    ),
]
BrokerCaOption = Annotated[
    Path | None,
    typer.Option(
        "--broker-ca",
        envvar="BUSENERGY_BROKER_CA",
        help="CA bundle of the broker's TLS certificate (tls://, mqtts:// and https:// URLs).",
    ),
]

__all__ = [
    "BrokerCaOption",
    "MqttPasswordOption",
    "MqttUserOption",
    "NatsCredsOption",
    "NatsPasswordOption",
    "NatsUserOption",
    "SubjectPrefixOption",
]
