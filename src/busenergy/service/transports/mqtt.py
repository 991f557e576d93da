"""The MQTT 5 transport: telemetry in on ``busenergy/telemetry/+``, predictions and trips out.

A thin adapter between an MQTT 5 broker (aiomqtt over paho-mqtt) and
:class:`~busenergy.service.FleetService`:

- **telemetry in**: one subscription to ``busenergy/telemetry/+`` at QoS 1 (optionally a
  shared subscription ``$share/<group>/...``); messages handled one at a time, in arrival
  order: decoded, ``service.submit(batch, "mqtt")``; a message that is not a valid batch
  goes to ``service.reject("mqtt", reason)`` and the transport goes on.
- **the ack**, MQTT 5 request/response: a message with a ``response_topic`` property is
  answered on that topic with the JSON ack of :mod:`busenergy.uplink.protocol` (e.g.
  ``{"vehicle_id":"bus7","boot_id":"...","seq":12,"outcome":"accepted"}``) and the
  request's ``correlation_data`` copied into the answer (QoS ``ack_qos``, 1 by default).
- **outputs**: as one of the service's listeners, per processed batch with predictions one
  ``PredictionBatch`` on ``busenergy/predictions/<vehicle_id>`` (QoS ``predictions_qos``,
  0 by default: a display wants the newest, not a backlog), per trip that ended one
  ``PredictionBatch`` with the trip on ``busenergy/trips/<vehicle_id>`` (QoS 1).
- **broker restarts**: a reconnect loop (``reconnect_wait_s`` doubling up to
  ``reconnect_max_s``) connects again and subscribes again; outputs and acks that cannot be
  published meanwhile are counted in :attr:`MqttTransport.stats` (a sender whose ack was lost
  times out and sends again: the service answers ``duplicate``).

Mosquitto's defaults (``max_inflight_messages`` 20, ``max_queued_messages`` 1000 per
client) bound what the broker holds for a slow client; ``busenergy publish`` keeps at most
its window of unacknowledged batches in flight, well inside them.
"""

from __future__ import annotations

import asyncio
import logging
import uuid
from typing import TYPE_CHECKING, Any

from busenergy.errors import InputError
from busenergy.service.security import IngestGuard, attach_guard
from busenergy.service.transports._common import (
    Outbox,
    StatsCollector,
    TransportStats,
    dead_letter_sink,
    encode_alert,
    encode_predictions,
    encode_trip,
    ingest_message,
    register_stats,
    unregister_stats,
)
from busenergy.uplink.auth import NO_AUTH, BrokerAuth, redact_url
from busenergy.uplink.mqtt import mqtt_client, parse_mqtt_url
from busenergy.uplink.protocol import PREFIX, Ack, UplinkError, check_prefix, mqtt_topic

if TYPE_CHECKING:
    import aiomqtt

    from busenergy.planning.alerts import Alert
    from busenergy.records import Prediction, TripSummary
    from busenergy.service.core import FleetService

log = logging.getLogger("busenergy.service.mqtt")

#: What the transport subscribes to (default prefix, without a shared-subscription group).
TELEMETRY_TOPIC = f"{PREFIX}/telemetry/+"


class MqttTransport:
    """Telemetry from an MQTT 5 broker into a :class:`~busenergy.service.FleetService`.

    Parameters
    ----------
    url : str
        The broker, ``mqtt://[user[:password]@]host[:port]``.
    group : str
        Shared-subscription group (``$share/<group>/busenergy/telemetry/+``; ``""``: none).
    client_id : str, optional
        MQTT client identifier (default: ``busenergy-serve-`` and a random suffix).
    connect_timeout_s : float
        Time for each connection attempt and broker operation [s].
    connect_attempts : int
        Attempts at :meth:`start` before it gives up (later losses are retried forever) [1].
    reconnect_wait_s, reconnect_max_s : float
        First and longest pause between reconnection attempts [s].
    predictions_qos, ack_qos : int
        QoS of prediction messages and of acks (trips always go at QoS 1).
    outbox : int
        Prediction/trip messages waiting to be published at most [1].
    max_inflight : int
        QoS 1 messages this client has unacknowledged by the broker at most [1].
    prefix : str
        First level of the topics (``--subject-prefix``; default ``busenergy``).
    auth : BrokerAuth
        The service's MQTT user, password and TLS (:mod:`busenergy.uplink.auth`).
    guard : IngestGuard, optional
        Limits and dead letters shared with the service's other transports (default: one
        of this transport's own, :class:`~busenergy.service.security.IngestLimits`).
    """

    transport = "mqtt"

    def __init__(
        self,
        url: str = "mqtt://127.0.0.1:1883",
        *,
        group: str = "",
        client_id: str | None = None,
        connect_timeout_s: float = 5.0,
        connect_attempts: int = 3,
        reconnect_wait_s: float = 0.25,
        reconnect_max_s: float = 5.0,
        predictions_qos: int = 0,
        ack_qos: int = 1,
        outbox: int = 20_000,
        max_inflight: int = 20,
        prefix: str = PREFIX,
        auth: BrokerAuth = NO_AUTH,
        guard: IngestGuard | None = None,
    ) -> None:
        parse_mqtt_url(url)
        self._url = url
        self.url = redact_url(url)  # in logs and /healthz
        self.auth = auth
        self.guard = guard if guard is not None else IngestGuard()
        self.prefix = check_prefix(prefix)
        telemetry = mqtt_topic("telemetry", "+", self.prefix)
        if predictions_qos not in (0, 1, 2) or ack_qos not in (0, 1, 2):
            raise InputError("predictions_qos and ack_qos must be 0, 1 or 2")
        if not 0 < reconnect_wait_s <= reconnect_max_s or connect_timeout_s <= 0:
            raise InputError(
                "need 0 < reconnect_wait_s <= reconnect_max_s and connect_timeout_s > 0 [s]"
            )
        if connect_attempts < 1:
            raise InputError(f"connect_attempts must be >= 1, got {connect_attempts}")
        self.group = group
        self.topic = f"$share/{group}/{telemetry}" if group else telemetry
        self.client_id = client_id or f"busenergy-serve-{uuid.uuid4().hex[:10]}"
        self.connect_timeout_s = connect_timeout_s
        self.connect_attempts = connect_attempts
        self.reconnect_wait_s = reconnect_wait_s
        self.reconnect_max_s = reconnect_max_s
        self.predictions_qos = predictions_qos
        self.ack_qos = ack_qos
        self.max_inflight = max_inflight
        self.stats = TransportStats()
        self.service: FleetService | None = None
        self._client: aiomqtt.Client | None = None
        self._task: asyncio.Task[None] | None = None
        self._acks: set[asyncio.Task[None]] = set()
        self._stopping = False
        self._outbox = Outbox("mqtt", self.stats, outbox, errors=self._errors())
        self._collector = StatsCollector("mqtt", self.stats, lambda: self.connected)
        self._sink = dead_letter_sink(
            "mqtt", self._outbox, lambda reason: f"{self.prefix}/deadletter/{reason}", 1
        )

    @staticmethod
    def _errors() -> tuple[type[BaseException], ...]:
        import aiomqtt

        return (aiomqtt.MqttError, OSError)

    @property
    def connected(self) -> bool:
        """Whether the client is connected (and subscribed) now."""
        return self._client is not None

    async def start(self, service: FleetService) -> None:
        """Connect, subscribe, register as the service's listener, run the reconnect loop.

        Raises
        ------
        UplinkError
            When the broker at ``url`` does not accept a connection after
            ``connect_attempts`` attempts (says what to check).
        """
        if self._task is not None:
            raise RuntimeError("MqttTransport.start called twice; stop it first")
        self.service = service
        self._stopping = False
        last: BaseException | None = None
        client = None
        for attempt in range(self.connect_attempts):
            if attempt:
                await asyncio.sleep(self.reconnect_wait_s * 2 ** (attempt - 1))
            try:
                client = await self._connect()
                break
            except self._errors() as exc:
                last = exc
        if client is None:
            raise UplinkError(
                f"cannot connect to the MQTT broker at {self.url} ({last}); check that "
                "mosquitto (or another MQTT 5 broker) is running there and the URL's host "
                "and port"
            )
        self._outbox.start(self._publish)
        service.listeners.append(self)
        register_stats(service, self._collector)
        attach_guard(service, self.guard)
        self.guard.sinks.append(self._sink)
        self._task = asyncio.get_running_loop().create_task(
            self._run(client), name="busenergy-mqtt-ingest"
        )
        log.info("mqtt: taking telemetry on %s at %s", self.topic, self.url)

    async def _connect(self) -> aiomqtt.Client:
        """One connection attempt: connected and subscribed, or an MqttError/OSError."""
        client = mqtt_client(
            self._url,
            self.client_id,
            self.connect_timeout_s,
            max_inflight=self.max_inflight,
            auth=self.auth,
        )
        await client.__aenter__()
        try:
            await client.subscribe(self.topic, qos=1)
        except BaseException:
            await self._close_client(client)
            raise
        return client

    async def _close_client(self, client: aiomqtt.Client) -> None:
        try:
            await client.__aexit__(None, None, None)
        except self._errors() as exc:
            log.debug("mqtt: disconnect: %s", exc)

    async def _run(self, client: aiomqtt.Client) -> None:
        """Serve messages; when the broker goes away, connect again until stopped."""
        import aiomqtt

        current: aiomqtt.Client | None = client
        wait_s = self.reconnect_wait_s
        while not self._stopping:
            if current is None:
                try:
                    current = await self._connect()
                except self._errors() as exc:
                    log.debug("mqtt: reconnect to %s failed: %s", self.url, exc)
                    await asyncio.sleep(wait_s)
                    wait_s = min(2 * wait_s, self.reconnect_max_s)
                    continue
                self.stats.reconnects += 1
                wait_s = self.reconnect_wait_s
                log.info("mqtt: reconnected to %s", self.url)
            self._client = current
            try:
                async for message in current.messages:
                    self._on_message(current, message)
            except aiomqtt.MqttError as exc:
                if not self._stopping:
                    self.stats.disconnects += 1
                    log.warning("mqtt: lost %s (%s); reconnecting", self.url, exc)
            finally:
                self._client = None
            await self._close_client(current)
            current = None

    async def stop(self) -> None:
        """Stop taking telemetry, publish what is queued, disconnect.

        Call ``service.stop()`` first to have the trips it ends published too (telemetry
        arriving in between is answered ``unavailable``, so senders retry later).
        """
        task, self._task = self._task, None
        if task is None:
            return
        service = self.service
        if service is not None and self in service.listeners:
            service.listeners.remove(self)
        if self._sink in self.guard.sinks:
            self.guard.sinks.remove(self._sink)
        client = self._client
        if client is not None:
            try:
                await client.unsubscribe(self.topic)
            except self._errors() as exc:
                log.warning("mqtt: unsubscribe failed: %s", exc)
        await self._outbox.stop()
        if self._acks:
            await asyncio.wait(set(self._acks), timeout=2.0)
        self._stopping = True
        task.cancel()
        await asyncio.wait([task])
        if client is not None:
            await self._close_client(client)
        if service is not None:
            unregister_stats(service, self._collector)
        log.info(
            "mqtt: stopped (%s)", ", ".join(f"{k}={v}" for k, v in self.stats.to_dict().items())
        )

    # ------------------------------------------------------------------ telemetry in
    def _on_message(self, client: aiomqtt.Client, message: aiomqtt.Message) -> None:
        service = self.service
        if service is None:
            return
        topic = message.topic.value
        vehicle_id = topic.rsplit("/", 1)[-1]
        payload = message.payload
        data = payload if isinstance(payload, bytes | bytearray) else str(payload).encode()
        ack = ingest_message(service, "mqtt", bytes(data), self.stats, vehicle_id, self.guard)
        props = message.properties
        response_topic = getattr(props, "ResponseTopic", None) if props is not None else None
        if response_topic:
            correlation = getattr(props, "CorrelationData", None)
            task = asyncio.get_running_loop().create_task(
                self._send_ack(client, response_topic, correlation, ack)
            )
            self._acks.add(task)
            task.add_done_callback(self._acks.discard)

    async def _send_ack(
        self, client: aiomqtt.Client, topic: str, correlation: bytes | None, ack: Ack
    ) -> None:
        from paho.mqtt.packettypes import PacketTypes
        from paho.mqtt.properties import Properties

        props = Properties(PacketTypes.PUBLISH)  # type: ignore[no-untyped-call]
        if correlation is not None:
            props.CorrelationData = correlation
        try:
            await client.publish(topic, ack.to_json(), qos=self.ack_qos, properties=props)
        except self._errors() as exc:
            self.stats.acks_failed += 1
            log.debug("mqtt: ack on %s not sent: %s", topic, exc)
        else:
            self.stats.acks += 1

    # ------------------------------------------------------------------ outputs
    def on_predictions(self, vehicle_id: str, predictions: list[Prediction]) -> None:
        """Queue one PredictionBatch on ``busenergy/predictions/<vehicle_id>``."""
        self._outbox.put(
            mqtt_topic("predictions", vehicle_id, self.prefix),
            encode_predictions(predictions),
            self.predictions_qos,
        )

    def on_trip(self, summary: TripSummary) -> None:
        """Queue the trip event on ``busenergy/trips/<vehicle_id>`` (QoS 1)."""
        self._outbox.put(
            mqtt_topic("trips", summary.vehicle_id, self.prefix), encode_trip(summary), 1
        )

    def on_alert(self, alert: Alert) -> None:
        """Queue a re-scheduling alert (JSON) on ``busenergy/alerts/<vehicle_id>`` (QoS 1)."""
        self._outbox.put(
            mqtt_topic("alerts", alert.vehicle_id, self.prefix), encode_alert(alert), 1
        )

    async def _publish(self, topic: str, payload: bytes, qos: int) -> None:
        client = self._client
        if client is None:
            raise ConnectionError(f"not connected to the MQTT broker at {self.url}")
        await client.publish(topic, payload, qos=qos)

    def health(self) -> dict[str, Any]:
        """The transport's state and counters (for ``/healthz``)."""
        return {"url": self.url, "connected": self.connected, **self.stats.to_dict()}


#: The transport class of this module (``busenergy serve`` builds it with the URL).
TRANSPORT = MqttTransport
