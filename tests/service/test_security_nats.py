"""NATS accounts of `busenergy security nats-config` on a nats-server of the test's own.

A bus (NKey user = its vehicle id) may publish only its own telemetry and read only its
own replies: publishing as another bus is a permissions violation (the server drops the
message: the service never sees it, the sender gets no ack); subscribing to another bus's
predictions, or to every reply subject, is refused; the service works with its own user.
"""

from __future__ import annotations

import asyncio
import subprocess
from pathlib import Path
from typing import Any

import pytest

from busenergy.security import DISPLAY_USER, SERVICE_USER, nats_config
from busenergy.uplink import UplinkError, open_uplink
from busenergy.uplink.auth import BrokerAuth
from busenergy.wire import encode_batch
from tests.service.conftest import BUSENERGY
from tests.uplink import cases
from tests.uplink.brokers import PrivateNats, unique_vehicle


class ConfiguredNats(PrivateNats):
    """``nats-server -c CONFIG`` on a free port (the config's authorization block)."""

    def __init__(self, folder: Path, config: Path) -> None:
        super().__init__(folder)
        self.config = config

    def command(self) -> list[str]:
        return ["nats-server", "-c", str(self.config), "-a", "127.0.0.1", "-p", str(self.port)]


@pytest.fixture
def accounts(tmp_path):
    """Two buses' accounts, the server running with them, and the seed files."""
    bus_a, bus_b = unique_vehicle("busa"), unique_vehicle("busb")
    files = nats_config([bus_a, bus_b], tmp_path / "accounts")
    server = ConfiguredNats(tmp_path, files.config)
    server.start()
    try:
        yield server, files, bus_a, bus_b
    finally:
        server.stop()


def bus_auth(files: Any, vid: str) -> BrokerAuth:
    return BrokerAuth(nats_creds=files.seeds[vid], nats_inbox=f"_INBOX.{vid}")


def test_config_is_valid_and_names_every_user(tmp_path):
    files = nats_config(["bus1", "bus2"], tmp_path, prefix="depot2")
    checked = subprocess.run(
        ["nats-server", "-c", str(files.config), "-t"], capture_output=True, text=True
    )
    assert checked.returncode == 0, checked.stdout + checked.stderr
    text = files.config.read_text()
    assert '"depot2.telemetry.bus1"' in text and '"_INBOX.bus1.>"' in text
    assert set(files.seeds) == {SERVICE_USER, DISPLAY_USER, "bus1", "bus2"}
    for path in files.seeds.values():
        assert path.stat().st_mode & 0o077 == 0  # the seeds are the owner's only
        assert path.read_text().startswith("SU")
    assert len(set(files.public_keys.values())) == 4
    js = nats_config(["bus1"], tmp_path / "js", jetstream=True)
    checked = subprocess.run(["nats-server", "-c", str(js.config), "-t"], capture_output=True)
    assert checked.returncode == 0, checked
    assert "jetstream {" in js.config.read_text()


async def test_bus_speaks_only_for_itself(accounts, routes, history_day):
    server, files, bus_a, bus_b = accounts
    service = cases.new_service(routes, history_day)
    transport = cases.transport_for(
        "nats",
        server.url,
        prefix="busenergy",
        auth=BrokerAuth(nats_creds=files.seeds[SERVICE_USER]),
    )
    await transport.start(service)  # the service works with its own user
    own = cases.batches_of(cases.day_of(bus_a, n_trips=1))[:2]
    other = cases.batches_of(cases.day_of(bus_b, n_trips=1))[:1]
    up = open_uplink(server.url, ack_timeout_s=1.0, auth=bus_auth(files, bus_a))
    try:
        ack = await up.deliver("telemetry", bus_a, encode_batch(own[0]))
        assert ack.outcome == "accepted", ack
        # bus A sends bus B's batch on bus B's subject: the server refuses it
        with pytest.raises(UplinkError, match="no acknowledgement"):
            await up.deliver("telemetry", bus_b, encode_batch(other[0]))
        assert any(
            "permissions violation for publish" in e.lower() and f"busenergy.telemetry.{bus_b}" in e
            for e in up.permission_errors
        ), up.permission_errors
        # and bus B's batch on its own subject is refused by the service (wrong vehicle)
        ack = await up.deliver("telemetry", bus_a, encode_batch(other[0]))
        assert ack.outcome == "rejected" and "sent on the topic of" in ack.error
        ack = await up.deliver("telemetry", bus_a, encode_batch(own[1]))
        assert ack.outcome == "accepted"
    finally:
        await up.close()
        await transport.stop()
    assert [v.vehicle_id for v in service.vehicles()] == [bus_a]
    assert transport.stats.messages == 3  # bus A's three; the one as bus B never arrived
    assert transport.guard.counts == {("nats", "wrong_vehicle"): 1}


async def test_bus_cannot_read_other_subjects(accounts):
    import nats

    server, files, bus_a, bus_b = accounts
    errors: list[str] = []

    async def on_error(exc: Exception) -> None:
        errors.append(str(exc))

    nc = await nats.connect(
        server.url,
        error_cb=on_error,
        inbox_prefix=f"_INBOX.{bus_a}",
        nkeys_seed_str=files.seeds[bus_a].read_text().strip(),
        max_reconnect_attempts=0,
    )
    try:
        for subject in (f"busenergy.predictions.{bus_b}", "_INBOX.>", "busenergy.telemetry.*"):
            await nc.subscribe(subject)
        await nc.flush()
        await asyncio.sleep(0.3)
    finally:
        await nc.close()
    for subject in (f"busenergy.predictions.{bus_b}", "_INBOX.>", "busenergy.telemetry.*"):
        assert any(
            "permissions violation for subscription" in e.lower() and subject.lower() in e.lower()
            for e in errors
        ), (subject, errors)


async def test_the_display_reads_predictions_and_publishes_nothing(accounts):
    import nats

    server, files, bus_a, _ = accounts
    errors: list[str] = []

    async def on_error(exc: Exception) -> None:
        errors.append(str(exc))

    nc = await nats.connect(
        server.url,
        error_cb=on_error,
        nkeys_seed_str=files.seeds[DISPLAY_USER].read_text().strip(),
        max_reconnect_attempts=0,
    )
    try:
        await nc.subscribe(f"busenergy.predictions.{bus_a}")
        await nc.publish(f"busenergy.telemetry.{bus_a}", b"x")
        await nc.flush()
        await asyncio.sleep(0.3)
    finally:
        await nc.close()
    assert not any("subscription" in e.lower() for e in errors), errors
    assert any("permissions violation for publish" in e.lower() for e in errors), errors


async def test_no_credentials_or_another_key_is_refused(accounts, tmp_path):
    server, files, bus_a, _ = accounts
    anonymous = open_uplink(server.url, ack_timeout_s=1.0)
    with pytest.raises(UplinkError, match="refused the credentials") as info:
        await anonymous.deliver("telemetry", bus_a, b"")
    assert not info.value.transient
    await anonymous.close()
    stranger = nats_config(["x"], tmp_path / "stranger")  # a key the server does not know
    up = open_uplink(server.url, ack_timeout_s=1.0, auth=bus_auth(stranger, "x"))
    with pytest.raises(UplinkError, match="refused the credentials"):
        await up.deliver("telemetry", "x", b"")
    await up.close()


def test_cli_writes_the_accounts(tmp_path):
    ids = tmp_path / "ids.txt"
    ids.write_text("# the depot's buses\nbus1\nbus2  # the second\n\n")
    done = subprocess.run(
        [
            str(BUSENERGY),
            "security",
            "nats-config",
            "--vehicles",
            str(ids),
            "--out",
            str(tmp_path / "out"),
            "--subject-prefix",
            "depot2",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "out" / "bus2.nk").is_file()
    assert '"depot2.telemetry.bus2"' in (tmp_path / "out" / "nats-server.conf").read_text()
    ids.write_text("bus1\nbus.1\n")
    bad = subprocess.run(
        [
            str(BUSENERGY),
            "security",
            "nats-config",
            "--vehicles",
            str(ids),
            "--out",
            str(tmp_path / "bad"),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert bad.returncode == 2 and "ids.txt:2" in bad.stderr, bad.stderr


@pytest.mark.slow
def test_serve_and_onboard_with_their_own_accounts(tmp_path, profiled_sqlite, routes_file):
    """The commands end to end: `busenergy serve --nats-creds` (the service's seed) and
    `busenergy onboard --nats-creds` (the bus's; its replies on _INBOX.<vehicle id>)."""
    import shutil

    import httpx

    from tests.service.conftest import serve_process
    from tests.uplink.brokers import RUN_PREFIX

    vid = unique_vehicle()
    files = nats_config([vid], tmp_path / "accounts", prefix=RUN_PREFIX)
    server = ConfiguredNats(tmp_path, files.config)
    server.start()
    day = cases.day_of(vid, n_trips=1)
    csv = tmp_path / "day.csv"
    day.to_csv(csv, index=False)
    store = tmp_path / "live.sqlite"
    shutil.copy(profiled_sqlite, store)
    try:
        args = ["--routes", str(routes_file), "--store", str(store), "--listen", "127.0.0.1:0"]
        args += ["--nats", server.url, "--nats-creds", str(files.seeds[SERVICE_USER])]
        with serve_process(args, tmp_path / "serve.log") as serve:
            url = serve.wait_ready()
            done = subprocess.run(
                [str(BUSENERGY), "onboard", "--to", server.url, "--mode", "forward",
                 "--csv", str(csv), "--speed", "0", "--queue", str(tmp_path / "q.sqlite"),
                 "--nats-creds", str(files.seeds[vid])],
                capture_output=True, text=True, timeout=120,
            )  # fmt: skip
            assert done.returncode == 0, done.stdout + done.stderr
            assert "0 dropped, 0 rejected" in done.stdout, done.stdout
            health = httpx.get(f"{url}/healthz", timeout=10).json()
            assert health["samples_processed"] == len(day), (health, serve.text())
            assert serve.terminate() == 0, serve.text()
    finally:
        server.stop()


def test_broker_auth_checks_and_redacts(tmp_path):
    from busenergy.errors import InputError
    from busenergy.uplink.auth import redact_url

    assert redact_url("nats://svc:s3cret@h:4222") == "nats://svc:***@h:4222"
    assert redact_url("mqtt://h:1883") == "mqtt://h:1883"
    for bad in (
        {"nats_user": "u"},
        {"mqtt_password": "p"},
        {"nats_creds": tmp_path / "missing.nk"},
        {"nats_inbox": "_INBOX.>"},
        {"tls_cert": tmp_path / "c.pem"},
    ):
        with pytest.raises(InputError):
            BrokerAuth(**bad)
    seedless = tmp_path / "not-a-seed.nk"
    seedless.write_text("hello\n")
    with pytest.raises(InputError, match="neither an NKey user seed"):
        BrokerAuth(nats_creds=seedless).nats_options("nats://h:1")
    assert BrokerAuth(mqtt_user="u", mqtt_password="p").mqtt_credentials("mqtt://a:b@h") == (
        "u",
        "p",
    )
    assert BrokerAuth().mqtt_credentials("mqtt://a:b%40c@h") == ("a", "b@c")


async def test_user_and_password_accounts(tmp_path, routes, history_day):
    """nats-server users with passwords: as options or as URL userinfo; the password stays
    out of the transport's URL (logs, /healthz)."""
    conf = tmp_path / "users.conf"
    conf.write_text(
        "authorization { users = [\n"
        '  {user: svc, password: "svc-pass-0123", permissions: {'
        'subscribe: ["busenergy.telemetry.*"], publish: ["busenergy.predictions.*", '
        '"busenergy.trips.*"], allow_responses: true}}\n'
        '  {user: bus7, password: "bus7-pass-0123", permissions: {'
        'publish: ["busenergy.telemetry.bus7"], subscribe: ["_INBOX.bus7.>"]}}\n'
        "] }\n"
    )
    server = ConfiguredNats(tmp_path, conf)
    server.start()
    try:
        service = cases.new_service(routes, history_day)
        url = server.url.replace("nats://", "nats://svc:svc-pass-0123@")
        transport = cases.transport_for("nats", url, prefix="busenergy")
        await transport.start(service)
        assert "svc-pass" not in str(transport.health()) and "svc:***@" in transport.url
        batch = cases.batches_of(cases.day_of("bus7", n_trips=1))[0]
        auth = BrokerAuth(
            nats_user="bus7", nats_password="bus7-pass-0123", nats_inbox="_INBOX.bus7"
        )
        up = open_uplink(server.url, ack_timeout_s=2.0, auth=auth)
        try:
            assert (
                await up.deliver("telemetry", "bus7", encode_batch(batch))
            ).outcome == "accepted"
        finally:
            await up.close()
            await transport.stop()
        wrong = BrokerAuth(nats_user="bus7", nats_password="nope-nope-nope")
        up = open_uplink(server.url, ack_timeout_s=1.0, auth=wrong)
        with pytest.raises(UplinkError, match="refused the credentials"):
            await up.deliver("telemetry", "bus7", b"")
        await up.close()
    finally:
        server.stop()


async def test_tls_url_with_the_brokers_ca(tmp_path, routes, history_day):
    """A nats-server with TLS: the service and a bus connect on tls:// with --broker-ca."""
    from tests.service.test_security_api import self_signed

    cert, key = self_signed(tmp_path)
    conf = tmp_path / "tls.conf"
    conf.write_text(f'tls {{cert_file: "{cert}", key_file: "{key}"}}\n')
    server = ConfiguredNats(tmp_path, conf)
    server.start()
    url = server.url.replace("nats://", "tls://")
    try:
        service = cases.new_service(routes, history_day)
        transport = cases.transport_for(
            "nats", url, prefix="busenergy", auth=BrokerAuth(tls_ca=cert)
        )
        await transport.start(service)
        batch = cases.batches_of(cases.day_of("bus7", n_trips=1))[0]
        up = open_uplink(url, ack_timeout_s=2.0, auth=BrokerAuth(tls_ca=cert))
        try:
            assert (await up.deliver("telemetry", "bus7", encode_batch(batch))).delivered
        finally:
            await up.close()
            await transport.stop()
        from busenergy.uplink.nats import NatsUplink

        # the system's CAs do not know the certificate: refused within the connect bound
        untrusted = NatsUplink(url, ack_timeout_s=1.0, connect_timeout_s=0.5)
        with pytest.raises(UplinkError, match="--broker-ca"):
            await untrusted.deliver("telemetry", "bus7", b"")
        await untrusted.close()
    finally:
        server.stop()
