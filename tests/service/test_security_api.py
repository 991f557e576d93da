"""The HTTP API's tokens, the loud warning when it is open beyond this machine, and TLS.

Reads need the read (or write) token once one is configured; changes (the telemetry
ingest, its WebSocket) always need the write token once one is configured; 401 without a
token, 403 with another one. One HTTPS request to `run_service` with a self-signed
certificate made in the test.
"""

from __future__ import annotations

import asyncio
import datetime
import ipaddress
import logging
import ssl
from pathlib import Path

import httpx
import pytest

from busenergy.service import FleetService
from busenergy.service.api import create_app
from busenergy.service.run import ServeConfig, run_service, security_warnings
from busenergy.service.security import ApiTokens
from busenergy.uplink.http import HttpUplink
from busenergy.wire import encode_batch
from tests.service.conftest import batches_of, live_server
from tests.synth import make_day

READ = "read-token-0123456789abcdef"
WRITE = "write-token-0123456789abcdef"
PB = {"content-type": "application/x-protobuf"}


def bearer(token: str) -> dict[str, str]:
    return {"authorization": f"Bearer {token}"}


@pytest.fixture
def batch():
    return batches_of(make_day(vehicle_id="bus-tok", n_trips=1, t0=1.7e9, seed=3))[0]


@pytest.fixture
def app(routes, memory_store):
    service = FleetService(routes, memory_store)
    return create_app(service, tokens=ApiTokens(read=READ, write=WRITE))


async def test_reads_need_the_read_or_write_token(app):
    async with httpx.AsyncClient(transport=httpx.ASGITransport(app), base_url="http://t") as client:
        for path in ("/api/vehicles", "/healthz", "/metrics", "/openapi.json", "/api/routes"):
            r = await client.get(path)
            assert r.status_code == 401, (path, r.text)
            assert "read token" in r.json()["detail"]
            assert r.headers["www-authenticate"].startswith("Bearer")
            assert (await client.get(path, headers=bearer("x" * 20))).status_code == 403
            assert (await client.get(path, headers=bearer(READ))).status_code == 200, path
            assert (await client.get(path, headers=bearer(WRITE))).status_code == 200, path
        page = await client.get("/")  # the display's page holds no data
        assert page.status_code == 200


async def test_changes_need_the_write_token(app, batch):
    async with httpx.AsyncClient(transport=httpx.ASGITransport(app), base_url="http://t") as client:
        body = encode_batch(batch)
        r = await client.post("/api/telemetry", content=body, headers=PB)
        assert r.status_code == 401 and "write token" in r.json()["detail"]
        r = await client.post("/api/telemetry", content=body, headers={**PB, **bearer(READ)})
        assert r.status_code == 403
        r = await client.post("/api/telemetry", content=body, headers={**PB, **bearer(WRITE)})
        assert r.status_code == 202 and r.json()["outcome"] == "accepted"


async def test_write_token_alone_leaves_reads_open(routes, memory_store, batch):
    app = create_app(FleetService(routes, memory_store), tokens=ApiTokens(write=WRITE))
    async with httpx.AsyncClient(transport=httpx.ASGITransport(app), base_url="http://t") as client:
        assert (await client.get("/api/vehicles")).status_code == 200
        r = await client.post("/api/telemetry", content=encode_batch(batch), headers=PB)
        assert r.status_code == 401
    # the HTTP uplink sends the token: busenergy publish --token
    up = HttpUplink("http://t", token=WRITE, transport=httpx.ASGITransport(app))
    assert (await up.deliver("telemetry", batch.vehicle_id, encode_batch(batch))).delivered
    await up.close()
    up = HttpUplink("http://t", transport=httpx.ASGITransport(app))
    with pytest.raises(Exception, match="401"):
        await up.deliver("telemetry", batch.vehicle_id, encode_batch(batch))
    await up.close()


async def test_websocket_ingest_needs_the_write_token(app, batch):
    from websockets.asyncio.client import connect
    from websockets.exceptions import InvalidStatus

    async with live_server(app) as server:
        url = server.url.replace("http://", "ws://") + "/api/telemetry/ws"
        with pytest.raises(InvalidStatus) as info:
            async with connect(url, additional_headers=bearer(READ)):
                pass
        assert info.value.response.status_code == 403
        async with connect(url, additional_headers=bearer(WRITE)) as ws:
            await ws.send(encode_batch(batch))
            assert '"accepted"' in str(await ws.recv())


def test_tokens_are_checked():
    with pytest.raises(ValueError, match="at least 16"):
        ApiTokens(write="short")
    with pytest.raises(ValueError, match="must differ"):
        ApiTokens(read=WRITE, write=WRITE)


def test_serve_warns_when_open_beyond_this_machine(tmp_path):
    routes = tmp_path / "r.toml"
    wide = ServeConfig(routes, "s.db", host="0.0.0.0", port=0)
    lines = security_warnings(wide)
    assert any("no write token" in line for line in lines)
    assert any("without TLS" in line for line in lines)
    assert security_warnings(ServeConfig(routes, "s.db", host="127.0.0.1", port=0)) == []
    tokened = ServeConfig(routes, "s.db", host="::", port=0, tokens=ApiTokens(write=WRITE))
    assert not any("write token" in line for line in security_warnings(tokened))


def self_signed(folder: Path) -> tuple[Path, Path]:
    """A certificate for 127.0.0.1 signed by its own key (PEM files)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "busenergy test")])
    now = datetime.datetime.now(datetime.UTC)
    cert = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=1))
        .add_extension(
            x509.SubjectAlternativeName([x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]),
            critical=False,
        )
        .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
        .sign(key, hashes.SHA256())
    )
    cert_path, key_path = folder / "cert.pem", folder / "key.pem"
    cert_path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    key_path.write_bytes(
        key.private_bytes(
            serialization.Encoding.PEM,
            serialization.PrivateFormat.PKCS8,
            serialization.NoEncryption(),
        )
    )
    return cert_path, key_path


async def test_https_with_a_self_signed_certificate(tmp_path, routes_file, sqlite_store, caplog):
    cert, key = self_signed(tmp_path)
    config = ServeConfig(
        routes_file,
        str(sqlite_store),
        port=0,
        tls_cert=cert,
        tls_key=key,
        tokens=ApiTokens(read=READ),
    )
    stop = asyncio.Event()
    ready: asyncio.Future[str] = asyncio.get_running_loop().create_future()
    caplog.set_level(logging.INFO, "busenergy.serve")
    task = asyncio.create_task(run_service(config, stop=stop, ready=ready.set_result, signals=()))
    try:
        url = await asyncio.wait_for(ready, 20)
        assert url.startswith("https://127.0.0.1:")
        trusted = ssl.create_default_context(cafile=str(cert))
        async with httpx.AsyncClient(verify=trusted) as client:
            r = await client.get(f"{url}/healthz", headers=bearer(READ))
            assert r.status_code == 200 and "uptime_s" in r.json()
        async with httpx.AsyncClient() as client:  # the system's CAs do not know it
            with pytest.raises(httpx.ConnectError, match="CERTIFICATE_VERIFY_FAILED"):
                await client.get(f"{url}/healthz")
        async with httpx.AsyncClient() as client:
            with pytest.raises(httpx.HTTPError):  # plain HTTP on the TLS port
                await client.get(url.replace("https", "http") + "/healthz")
    finally:
        stop.set()
        await asyncio.wait_for(task, 20)
