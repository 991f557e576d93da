"""Service-side broker transports (NATS, MQTT): thin adapters around FleetService."""
