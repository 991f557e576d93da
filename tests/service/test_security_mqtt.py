"""Mosquitto accounts of `busenergy security mosquitto-config` on a mosquitto of the test's own.

A bus (user = its vehicle id) may publish only its own topics (the ACL's patterns): a
publish as another bus is answered PUBACK 135 "not authorized" and never delivered; a
subscription to another bus's predictions gets SUBACK 135; a wrong password is refused at
connect; the service works with its own user and answers each bus on its own ack topic.
"""

from __future__ import annotations

import getpass
import subprocess
from pathlib import Path
from typing import Any

import pytest

from busenergy.security import DISPLAY_USER, SERVICE_USER, mosquitto_config, mosquitto_hash
from busenergy.uplink import UplinkError, open_uplink
from busenergy.uplink.auth import BrokerAuth
from busenergy.uplink.mqtt import mqtt_client
from busenergy.wire import encode_batch
from tests.uplink import cases
from tests.uplink.brokers import PrivateMosquitto, free_port, unique_vehicle


class ConfiguredMosquitto(PrivateMosquitto):
    """``mosquitto -c CONFIG`` (the generated one, listening on its own port)."""

    def __init__(self, folder: Path, config: Path, port: int) -> None:
        super().__init__(folder)
        self.port = port
        self.config = config

    def command(self) -> list[str]:
        return ["mosquitto", "-c", str(self.config)]


@pytest.fixture
def accounts(tmp_path):
    bus_a, bus_b = unique_vehicle("busa"), unique_vehicle("busb")
    port = free_port()
    files = mosquitto_config(
        [bus_a, bus_b], tmp_path / "accounts", listen=f"127.0.0.1:{port}", run_as=getpass.getuser()
    )
    broker = ConfiguredMosquitto(tmp_path, files.config, port)
    broker.start()
    try:
        yield broker, files, bus_a, bus_b
    finally:
        broker.stop()


def auth_of(files: Any, user: str, password: str | None = None) -> BrokerAuth:
    return BrokerAuth(
        mqtt_user=user, mqtt_password=password or files.passwords[user].read_text().strip()
    )


def test_password_hash_is_mosquittos():
    """The hash of mosquitto_passwd (PBKDF2-SHA512, 101 iterations, 12-byte salt)."""
    salt = bytes(range(12))
    assert mosquitto_hash("secret", salt) == (
        "$7$101$AAECAwQFBgcICQoL$"
        + __import__("base64")
        .b64encode(__import__("hashlib").pbkdf2_hmac("sha512", b"secret", salt, 101))
        .decode()
    )
    assert mosquitto_hash("a") != mosquitto_hash("a")  # a fresh salt each time


async def test_bus_speaks_only_for_itself(accounts, routes, history_day):
    broker, files, bus_a, bus_b = accounts
    service = cases.new_service(routes, history_day)
    transport = cases.transport_for(
        "mqtt", broker.url, prefix="busenergy", auth=auth_of(files, SERVICE_USER)
    )
    await transport.start(service)
    own = cases.batches_of(cases.day_of(bus_a, n_trips=1))[:2]
    other = cases.batches_of(cases.day_of(bus_b, n_trips=1))[:1]
    up = open_uplink(broker.url, ack_timeout_s=1.0, auth=auth_of(files, bus_a))
    try:
        ack = await up.deliver("telemetry", bus_a, encode_batch(own[0]))
        assert ack.outcome == "accepted", ack
        with pytest.raises(UplinkError):  # not authorized: no delivery, so no ack
            await up.deliver("telemetry", bus_b, encode_batch(other[0]))
        ack = await up.deliver("telemetry", bus_a, encode_batch(own[1]))
        assert ack.outcome == "accepted"
    finally:
        await up.close()
        await transport.stop()
    assert [v.vehicle_id for v in service.vehicles()] == [bus_a]
    assert transport.stats.messages == 2


async def test_publish_as_another_bus_is_not_authorized(accounts):
    """The broker's own answer: PUBACK reason code 135 for the other bus's topic."""
    broker, files, bus_a, bus_b = accounts
    user, password = auth_of(files, bus_a).mqtt_credentials(broker.url)
    done = subprocess.run(
        ["mosquitto_pub", "-h", "127.0.0.1", "-p", str(broker.port), "-u", user or "",
         "-P", password or "", "-V", "mqttv5", "-q", "1", "-d", "-t",
         f"busenergy/telemetry/{bus_b}", "-m", "x"],
        capture_output=True, text=True, timeout=20,
    )  # fmt: skip
    if done.returncode != 0 and "not found" in done.stderr:
        pytest.skip("mosquitto_pub is not installed")
    assert "RC:135" in done.stdout, done.stdout + done.stderr


async def test_bus_cannot_read_others(accounts):
    """Mosquitto 2.0 grants the subscription but delivers nothing the ACL does not let the
    user read: a display gets bus B's prediction, bus A does not."""
    import asyncio

    broker, files, bus_a, bus_b = accounts
    topic = f"busenergy/predictions/{bus_b}"
    got: dict[str, list[bytes]] = {bus_a: [], DISPLAY_USER: []}
    clients = []
    for user in (bus_a, DISPLAY_USER):
        c = mqtt_client(broker.url, f"{user}-sub", 5.0, auth=auth_of(files, user))
        await c.__aenter__()
        await c.subscribe(topic, qos=1)
        clients.append((user, c))
    service = mqtt_client(broker.url, "svc-pub", 5.0, auth=auth_of(files, SERVICE_USER))
    await service.__aenter__()

    async def read(user: str, c: Any) -> None:
        async for m in c.messages:
            got[user].append(bytes(m.payload))

    tasks = [asyncio.create_task(read(u, c)) for u, c in clients]
    try:
        await service.publish(topic, b"prediction", qos=1)
        for _ in range(50):
            if got[DISPLAY_USER]:
                break
            await asyncio.sleep(0.02)
        await asyncio.sleep(0.3)
    finally:
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        for _, c in clients:
            await c.__aexit__(None, None, None)
        await service.__aexit__(None, None, None)
    assert got[DISPLAY_USER] == [b"prediction"]
    assert got[bus_a] == []


async def test_wrong_password_is_refused(accounts):
    broker, files, bus_a, _ = accounts
    up = open_uplink(broker.url, ack_timeout_s=1.0, auth=auth_of(files, bus_a, "wrong-password"))
    with pytest.raises(UplinkError, match="cannot connect to the MQTT broker"):
        await up.deliver("telemetry", bus_a, b"")
    await up.close()


async def test_mqtts_with_the_brokers_ca(tmp_path, routes, history_day):
    """A Mosquitto TLS listener: service and bus connect on mqtts:// with --broker-ca."""
    from tests.service.test_security_api import self_signed

    cert, key = self_signed(tmp_path)
    port = free_port()
    conf = tmp_path / "tls.conf"
    conf.write_text(
        f"listener {port} 127.0.0.1\nallow_anonymous true\ncertfile {cert}\nkeyfile {key}\n"
        f"user {getpass.getuser()}\n"
    )
    broker = ConfiguredMosquitto(tmp_path, conf, port)
    broker.start()
    url = f"mqtts://127.0.0.1:{port}"
    try:
        service = cases.new_service(routes, history_day)
        tls = BrokerAuth(tls_ca=cert)
        transport = cases.transport_for("mqtt", url, prefix="busenergy", auth=tls)
        await transport.start(service)
        batch = cases.batches_of(cases.day_of("bus7", n_trips=1))[0]
        up = open_uplink(url, ack_timeout_s=2.0, auth=tls)
        try:
            assert (await up.deliver("telemetry", "bus7", encode_batch(batch))).delivered
        finally:
            await up.close()
            await transport.stop()
        from busenergy.uplink.mqtt import MqttUplink

        plain = MqttUplink(f"mqtt://127.0.0.1:{port}", ack_timeout_s=1.0, connect_timeout_s=1.0)
        with pytest.raises(UplinkError):
            await plain.deliver("telemetry", "bus7", b"")
        await plain.close()
    finally:
        broker.stop()
