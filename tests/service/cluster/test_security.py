"""A group worker on a nats-server of ``busenergy security nats-config --jetstream``.

The worker runs with the service's own NKey, whose permissions are narrowed to what a
worker uses (its stream's and buckets' JetStream API, ``$KV.<bucket>.>``, its consumers'
pulls and acks, its outputs, its own inbox): it claims its partitions, consumes,
checkpoints and stores the bus's trips without a permissions violation. A bus publishes
into the stream with its own NKey; a bus publishing as another bus is refused there.
"""

from __future__ import annotations

import asyncio
import time
from pathlib import Path

import httpx
import pytest

from busenergy.routes import write_routes
from busenergy.security import SERVICE_USER, nats_config
from busenergy.service.cluster.uplink import JetStreamUplink
from busenergy.store import open_store
from busenergy.uplink import UplinkError
from busenergy.uplink.auth import BrokerAuth
from busenergy.wire import encode_batch
from tests.service.cluster.harness import NATS_SERVER, NatsServer, Worker, pg_database, wait_for
from tests.service.conftest import LENGTH_M, T0_S, batches_of, build_profiles, free_port
from tests.synth import make_day

pytestmark = [
    pytest.mark.postgres,
    pytest.mark.slow,
    pytest.mark.skipif(NATS_SERVER is None, reason="nats-server is not installed"),
]

PARTITIONS = 2


def _bus(files, vid: str) -> BrokerAuth:
    return BrokerAuth(nats_creds=files.seeds[vid], nats_inbox=f"_INBOX.{vid}")


def test_worker_with_its_own_nkey_and_a_bus_posing_as_another(
    tmp_path: Path, pg_base_url, routes, history_day, caplog
):
    prefix = "t11sec"
    port = free_port()
    files = nats_config(
        ["bus1", "bus2"],
        tmp_path / "accounts",
        prefix=prefix,
        listen=f"127.0.0.1:{port}",
        jetstream=True,
        group="gs",
        partitions=PARTITIONS,
    )
    text = files.config.read_text()
    assert "$JS.API.>" not in text and "mappings" in text
    server = NatsServer(tmp_path, PARTITIONS, prefix)
    server.conf, server.port, server.url = files.config, port, f"nats://127.0.0.1:{port}"
    routes_file = tmp_path / "routes.toml"
    write_routes(routes, routes_file)
    frame = make_day(vehicle_id="bus1", n_trips=2, t0=T0_S, length_m=LENGTH_M, seed=20)
    batches = batches_of(frame, boot_id="boot-bus1")
    with pg_database(pg_base_url) as db_url:
        with open_store(db_url) as store:
            build_profiles(store, routes, history_day)
        server.start()
        worker = Worker(
            "w0",
            [
                "--routes",
                str(routes_file),
                "--store",
                db_url,
                "--nats",
                server.url,
                "--group",
                "gs",
                "--partitions",
                str(PARTITIONS),
                "--subject-prefix",
                prefix,
                "--nats-creds",
                str(files.seeds[SERVICE_USER]),
                "--checkpoint-interval",
                "0.5",
            ],
            tmp_path / "w0.log",
        )
        try:
            worker.wait_ready()
            wait_for(
                "the worker to own both partitions",
                lambda: worker.health()["cluster"]["partitions"] == list(range(PARTITIONS)),
                timeout_s=30,
            )

            async def send() -> str:
                url = server.url.replace("nats://", "jetstream://")
                bus1 = JetStreamUplink(
                    url, ack_timeout_s=2.0, prefix=prefix, auth=_bus(files, "bus1")
                )
                bus2 = JetStreamUplink(
                    url, ack_timeout_s=1.0, prefix=prefix, auth=_bus(files, "bus2")
                )
                try:
                    for b in batches:
                        await bus1.send("telemetry", "bus1", encode_batch(b))
                    # bus2 posing as bus1: a permissions violation, no ack
                    with pytest.raises(UplinkError) as refused:
                        await bus2.send("telemetry", "bus1", encode_batch(batches[0]))
                    return str(refused.value)
                finally:
                    await bus1.close()
                    await bus2.close()

            refusal = asyncio.run(send())

            def stored() -> bool:
                with open_store(db_url) as s:
                    return len(s.list_trips()) >= 2

            wait_for("bus1's trips stored", stored, timeout_s=90, period_s=0.5)
            time.sleep(1.0)
            health = worker.health()
            r = httpx.get(f"{worker.url}/api/vehicles/bus1", timeout=5)
        finally:
            worker.stop()
            server.stop()
        with open_store(db_url) as s:
            trips = s.list_trips()
    log = worker.text()
    assert "Permissions Violation" not in log, log[-3000:]
    assert "permissions violation" not in log.lower()
    # the start-up check of the mapping ran under the narrowed account
    assert f"the server maps {prefix}.telemetry.> to {PARTITIONS} partitions" in log
    assert len(trips) == 2 and all(t.vehicle_id == "bus1" for t in trips)
    assert all(t.status == "complete" for t in trips)
    assert health["status"] == "ok"
    assert health["cluster"]["checkpoints"] >= 1
    assert r.status_code == 200
    assert "no ack" in refusal or "bus1" in refusal
    # the server refused bus2's publish (nats-py reports it through its error callback)
    assert 'permissions violation for publish to "t11sec.telemetry.bus1' in caplog.text
