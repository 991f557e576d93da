"""The MQTT 5 uplink: telemetry at QoS 1 with request/response, the service's answer as ack.

- ``telemetry``: published at QoS 1 on ``busenergy/telemetry/<vehicle_id>`` with the MQTT 5
  properties ``response_topic`` = ``busenergy/ack/<client id>`` (this uplink's own topic,
  subscribed before the first send) and a fresh 16-byte ``correlation_data``; the service's
  MQTT transport answers there with the JSON ack of :mod:`busenergy.uplink.protocol` and the
  same correlation data. No answer within ``ack_timeout_s`` or a lost connection raise a
  transient :class:`UplinkError` (the sender sends again; the service answers
  ``duplicate`` if it had it).
- ``predictions`` and ``trips``: QoS 1 on ``busenergy/predictions/<vehicle_id>`` /
  ``busenergy/trips/<vehicle_id>``; "accepted" is the broker's PUBACK.

The connection is opened on the first send and again on the next send after it was lost.
"""

from __future__ import annotations

import asyncio
import logging
import uuid
from typing import TYPE_CHECKING
from urllib.parse import unquote, urlsplit

from busenergy.errors import InputError
from busenergy.uplink.auth import NO_AUTH, BrokerAuth, redact_url
from busenergy.uplink.protocol import (
    PREFIX,
    Ack,
    UplinkError,
    check_kind,
    check_prefix,
    mqtt_topic,
)

if TYPE_CHECKING:
    import aiomqtt

log = logging.getLogger("busenergy.uplink.mqtt")


def parse_mqtt_url(url: str) -> tuple[str, int, str | None, str | None]:
    """``mqtt://[user[:password]@]host[:port]`` -> (host, port, user, password).

    ``mqtts://`` is MQTT over TLS (default port 8883). Raises
    :class:`~busenergy.errors.InputError` for another scheme or no host.
    """
    parts = urlsplit(url)
    if parts.scheme not in ("mqtt", "mqtts") or not parts.hostname:
        raise InputError(
            f"{redact_url(url)!r} is not an MQTT URL; give e.g. mqtt://127.0.0.1:1883 "
            "(mqtts:// for TLS)"
        )
    try:
        port = parts.port or (8883 if parts.scheme == "mqtts" else 1883)
    except ValueError:
        raise InputError(
            f"{redact_url(url)!r} has a bad port; give e.g. mqtt://127.0.0.1:1883"
        ) from None
    user = unquote(parts.username) if parts.username else None
    password = unquote(parts.password) if parts.password else None
    return parts.hostname, port, user, password


def mqtt_client(
    url: str,
    identifier: str,
    timeout_s: float,
    keepalive_s: int = 30,
    max_inflight: int = 20,
    auth: BrokerAuth = NO_AUTH,
) -> aiomqtt.Client:
    """An unconnected MQTT 5 client for ``url`` (make it on the running event loop).

    ``auth`` gives the user and password (else the URL's) and the TLS settings
    (``mqtts://``, or a CA bundle / client certificate).
    """
    import socket

    import aiomqtt

    host, port, _, _ = parse_mqtt_url(url)
    user, password = auth.mqtt_credentials(url)
    tls = None
    if url.startswith("mqtts://") or auth.tls_ca is not None or auth.tls_cert is not None:
        tls = auth.ssl_context()
    client = aiomqtt.Client(
        host,
        port,
        username=user,
        password=password,
        identifier=identifier,
        protocol=aiomqtt.ProtocolVersion.V5,
        timeout=timeout_s,
        keepalive=keepalive_s,
        max_inflight_messages=max_inflight,
        logger=logging.getLogger("busenergy.mqtt.client"),
        # small request/answer messages: no Nagle delay (40 ms per answer otherwise)
        socket_options=((socket.IPPROTO_TCP, socket.TCP_NODELAY, 1),),
        tls_context=tls,
    )
    client.pending_calls_threshold = 10 * max_inflight  # aiomqtt warns above it
    return client


def ack_topic(client_id: str, prefix: str = PREFIX, user: str | None = None) -> str:
    """The response topic of an uplink's client, ``busenergy/ack/<client id>``.

    With a broker user it is ``busenergy/ack/<user>/<client id>``: the ACL of
    ``busenergy security mosquitto-config`` lets each user read only its own acks.
    """
    if user:
        return f"{prefix}/ack/{user}/{client_id}"
    return f"{prefix}/ack/{client_id}"


class MqttUplink:
    """Telemetry, predictions and trips to a ``busenergy serve --mqtt`` over MQTT 5.

    Parameters
    ----------
    url : str
        The broker, ``mqtt://[user[:password]@]host[:port]``.
    ack_timeout_s : float
        Time to wait for each ack (PUBACK and the service's answer) [s].
    connect_timeout_s : float
        Time for a connection attempt [s].
    client_id : str, optional
        MQTT client identifier (default ``busenergy-uplink-`` and a random suffix).
    max_inflight : int
        QoS 1 messages unacknowledged by the broker at most (Mosquitto's default
        ``max_inflight_messages`` is 20) [1].
    prefix : str
        First level of the topics (``--subject-prefix``; default ``busenergy``).
    auth : BrokerAuth
        User, password and TLS settings.
    """

    #: One connection: messages arrive in the order sent.
    ordered = True

    def __init__(
        self,
        url: str,
        ack_timeout_s: float = 5.0,
        connect_timeout_s: float = 5.0,
        client_id: str | None = None,
        max_inflight: int = 20,
        prefix: str = PREFIX,
        auth: BrokerAuth = NO_AUTH,
    ) -> None:
        parse_mqtt_url(url)
        if ack_timeout_s <= 0 or connect_timeout_s <= 0:
            raise ValueError("ack_timeout_s and connect_timeout_s must be > 0 s")
        self._url = url
        self.url = redact_url(url)  # in messages; the password stays out of logs
        self.ack_timeout_s = ack_timeout_s
        self.connect_timeout_s = connect_timeout_s
        self.client_id = client_id or f"busenergy-uplink-{uuid.uuid4().hex[:12]}"
        self.prefix = check_prefix(prefix)
        self.auth = auth
        self.response_topic = ack_topic(self.client_id, self.prefix, auth.mqtt_credentials(url)[0])
        self.max_inflight = max_inflight
        self._client: aiomqtt.Client | None = None
        self._reader: asyncio.Task[None] | None = None
        self._waiting: dict[bytes, asyncio.Future[bytes]] = {}
        self._lock: asyncio.Lock | None = None
        self._closed = False
        self.stray_acks = 0

    @staticmethod
    def _errors() -> tuple[type[BaseException], ...]:
        import aiomqtt

        return (aiomqtt.MqttError, OSError)

    async def _connection(self) -> aiomqtt.Client:
        if self._closed:
            raise UplinkError("the uplink is closed; open a new one", transient=False)
        if self._client is not None:
            return self._client
        if self._lock is None:
            self._lock = asyncio.Lock()
        async with self._lock:
            if self._client is not None:
                return self._client
            client = mqtt_client(
                self._url,
                self.client_id,
                self.connect_timeout_s,
                max_inflight=self.max_inflight,
                auth=self.auth,
            )
            try:
                await client.__aenter__()
            except self._errors() as exc:
                raise UplinkError(
                    f"cannot connect to the MQTT broker at {self.url} ({exc}); check that "
                    "mosquitto (or another MQTT 5 broker) runs there and the URL's host and port"
                ) from None
            try:
                await client.subscribe(self.response_topic, qos=1)
            except self._errors() as exc:
                await self._disconnect(client)
                raise UplinkError(
                    f"cannot subscribe to {self.response_topic} at {self.url}: {exc}"
                ) from None
            self._client = client
            self._reader = asyncio.get_running_loop().create_task(
                self._read(client), name="busenergy-uplink-mqtt-acks"
            )
            return client

    async def _read(self, client: aiomqtt.Client) -> None:
        """Hand every answer to the request waiting for its correlation data."""
        import aiomqtt

        try:
            async for message in client.messages:
                props = message.properties
                corr = getattr(props, "CorrelationData", None) if props is not None else None
                fut = self._waiting.pop(bytes(corr), None) if corr is not None else None
                if fut is None or fut.done():
                    self.stray_acks += 1  # an answer after its request timed out
                    continue
                payload = message.payload
                fut.set_result(payload if isinstance(payload, bytes) else str(payload).encode())
        except aiomqtt.MqttError as exc:
            log.debug("mqtt %s: connection lost: %s", self.url, exc)
        finally:
            if self._client is client:
                self._client = None
            lost = UplinkError(f"connection to the MQTT broker at {self.url} lost")
            waiting, self._waiting = self._waiting, {}
            for fut in waiting.values():
                if not fut.done():
                    fut.set_exception(lost)
            await self._disconnect(client)

    async def _disconnect(self, client: aiomqtt.Client) -> None:
        try:
            await client.__aexit__(None, None, None)
        except self._errors() as exc:
            log.debug("mqtt %s: disconnect: %s", self.url, exc)

    async def send(self, kind: str, vehicle_id: str, payload: bytes) -> None:
        """Send one message; return once it was taken (see :meth:`deliver`)."""
        (await self.deliver(kind, vehicle_id, payload)).raise_for_outcome(self.url)

    async def deliver(self, kind: str, vehicle_id: str, payload: bytes) -> Ack:
        """Send one message; the service's ack (``accepted`` for predictions and trips).

        Raises
        ------
        UplinkError
            Transient: no connection, no PUBACK or no answer in time, connection lost.
            Not transient: the uplink is closed, or the answer is not an ack.
        """
        from paho.mqtt.packettypes import PacketTypes
        from paho.mqtt.properties import Properties

        check_kind(kind)
        topic = mqtt_topic(kind, vehicle_id, self.prefix)
        client = await self._connection()
        if kind != "telemetry":
            try:
                await client.publish(topic, payload, qos=1, timeout=self.ack_timeout_s)
            except self._errors() as exc:
                raise UplinkError(
                    f"MQTT broker at {self.url} did not take {topic}: {exc}"
                ) from None
            return Ack("accepted", vehicle_id)
        corr = uuid.uuid4().bytes
        props = Properties(PacketTypes.PUBLISH)  # type: ignore[no-untyped-call]
        props.ResponseTopic = self.response_topic
        props.CorrelationData = corr
        fut: asyncio.Future[bytes] = asyncio.get_running_loop().create_future()
        self._waiting[corr] = fut
        try:
            try:
                await client.publish(
                    topic, payload, qos=1, properties=props, timeout=self.ack_timeout_s
                )
            except self._errors() as exc:
                raise UplinkError(
                    f"MQTT broker at {self.url} did not take {topic}: {exc}"
                ) from None
            try:
                answer = await asyncio.wait_for(fut, self.ack_timeout_s)
            except TimeoutError:
                raise UplinkError(
                    f"no acknowledgement for {topic} from the service at {self.url} within "
                    f"{self.ack_timeout_s:g} s; check that busenergy serve runs with "
                    f"--mqtt {self.url} and --subject-prefix {self.prefix}"
                ) from None
        finally:
            self._waiting.pop(corr, None)
        return Ack.from_json(answer)

    async def close(self) -> None:
        """Disconnect; later sends raise :class:`UplinkError`."""
        self._closed = True
        client, self._client = self._client, None
        reader, self._reader = self._reader, None
        if client is not None:
            await self._disconnect(client)
        if reader is not None:
            reader.cancel()
            await asyncio.wait((reader,))
