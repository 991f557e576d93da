"""Senders of telemetry and predictions to a busenergy service (HTTP, NATS, MQTT).

- :mod:`busenergy.uplink.protocol`: the :class:`Uplink` protocol the on-board agent and
  ``busenergy publish`` send through, :class:`UplinkError`, the broker names and the
  service's JSON :class:`Ack` (stdlib only: safe to import anywhere).
- :func:`open_uplink`: the uplink for a URL, ``http://``, ``nats://`` or ``mqtt://``
  (:mod:`~busenergy.uplink.http`, :mod:`~busenergy.uplink.nats`,
  :mod:`~busenergy.uplink.mqtt`; each imports its client library only when used).
- :mod:`busenergy.uplink.publish`: ``busenergy publish``, telemetry files sent as the buses
  would, with back-pressure and retries.
"""

from __future__ import annotations

from urllib.parse import urlsplit

from busenergy.uplink.auth import NO_AUTH, BrokerAuth
from busenergy.uplink.protocol import (
    DELIVERED,
    KINDS,
    PREFIX,
    Ack,
    AckingUplink,
    Uplink,
    UplinkError,
    mqtt_topic,
    nats_subject,
)

#: URL schemes :func:`open_uplink` takes.
SCHEMES: tuple[str, ...] = ("http", "https", "nats", "tls", "mqtt", "mqtts", "jetstream")


def open_uplink(
    url: str,
    ack_timeout_s: float = 5.0,
    max_in_flight: int = 16,
    prefix: str = PREFIX,
    auth: BrokerAuth = NO_AUTH,
    token: str | None = None,
) -> AckingUplink:
    """The uplink for ``url``; it connects on the first send.

    Parameters
    ----------
    url : str
        ``http://HOST:PORT`` (the service's HTTP ingest), ``nats://HOST:PORT`` or
        ``mqtt://HOST:PORT`` (the broker the service takes telemetry from), or
        ``jetstream://HOST:PORT`` (the stream of a ``serve --group`` worker group).
    ack_timeout_s : float
        Time to wait for each acknowledgement [s].
    max_in_flight : int
        Concurrent sends the caller makes at most (HTTP connections, MQTT in-flight
        messages) [1].
    prefix : str
        First token of the broker subjects/topics (``--subject-prefix``; not used by HTTP).
    auth : BrokerAuth
        Broker credentials and TLS (:mod:`busenergy.uplink.auth`; HTTP uses its CA bundle).
    token : str, optional
        The service's write token for ``http(s)://`` (``Authorization: Bearer``).

    Returns
    -------
    AckingUplink
        ``send``/``close`` (the :class:`Uplink` protocol) and ``deliver`` (the ack).

    Raises
    ------
    UplinkError
        For a URL of another scheme or without a host (not transient).
    """
    parts = urlsplit(url)
    if parts.scheme not in SCHEMES or not parts.hostname:
        raise UplinkError(
            f"cannot send to {url!r}: give the service's http://HOST:PORT, or the broker's "
            "nats://HOST:PORT or mqtt://HOST:PORT",
            transient=False,
        )
    if parts.scheme in ("http", "https"):
        from busenergy.uplink.http import HttpUplink

        return HttpUplink(
            url,
            ack_timeout_s=ack_timeout_s,
            max_connections=max_in_flight,
            token=token,
            verify=auth.ssl_context() if auth.tls_ca is not None else None,
        )
    if parts.scheme == "jetstream":  # a worker group's stream (busenergy serve --group)
        from busenergy.service.cluster.uplink import JetStreamUplink

        return JetStreamUplink(url, ack_timeout_s=ack_timeout_s, prefix=prefix, auth=auth)
    if parts.scheme in ("nats", "tls"):
        from busenergy.uplink.nats import NatsUplink

        return NatsUplink(url, ack_timeout_s=ack_timeout_s, prefix=prefix, auth=auth)
    from busenergy.uplink.mqtt import MqttUplink

    return MqttUplink(
        url,
        ack_timeout_s=ack_timeout_s,
        max_inflight=max(20, max_in_flight),
        prefix=prefix,
        auth=auth,
    )


__all__ = [
    "DELIVERED",
    "KINDS",
    "PREFIX",
    "SCHEMES",
    "Ack",
    "AckingUplink",
    "BrokerAuth",
    "Uplink",
    "UplinkError",
    "mqtt_topic",
    "nats_subject",
    "open_uplink",
]
