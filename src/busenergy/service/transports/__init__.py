"""Service-side broker transports (NATS, MQTT): thin adapters around FleetService.

- :mod:`~busenergy.service.transports.nats`: :class:`NatsTransport` (core NATS,
  request/reply acks on ``busenergy.telemetry.*``)
- :mod:`~busenergy.service.transports.mqtt`: :class:`MqttTransport` (MQTT 5, QoS 1,
  request/response acks on ``busenergy/telemetry/+``)

Both have ``async start(service)`` / ``async stop()``, register as the service's listener
and publish predictions on ``busenergy.predictions.<vehicle_id>`` /
``busenergy/predictions/<vehicle_id>`` and trips on ``busenergy.trips.<vehicle_id>`` /
``busenergy/trips/<vehicle_id>``. Names, payloads and the JSON ack:
:mod:`busenergy.uplink.protocol`. Each module is imported only when its broker is named
(``busenergy serve --nats/--mqtt``).
"""
