"""Running the fleet service: ``busenergy serve`` (CONTRACT.md "Live service").

:func:`run_service` takes one validated :class:`ServeConfig` and, on the running event
loop: loads the routes, opens the store, builds the :class:`FleetService` and its HTTP API
(:func:`busenergy.service.api.create_app`), listens with uvicorn, ticks the service once
a second (reorder buffers, gauges, stale vehicles), starts the broker transports named
(``--nats``, ``--mqtt``), and on SIGTERM or SIGINT shuts down in order:

1. :meth:`FleetService.stop`: held batches are processed, running trips are stored as
   ``abandoned`` with their data so far and published as trip events (also on the
   brokers), the streams end; ingest now answers ``unavailable`` (HTTP 503);
2. the brokers' transports stop;
3. uvicorn stops listening and closes the remaining connections;
4. the store is closed; the summary is logged and :func:`run_service` returns.

A second SIGINT forces the HTTP connections closed. Log lines are one per event
(``busenergy.serve`` and ``busenergy.service`` loggers): the listening URL and the store
at start, each new vehicle, each trip that ends, vehicles going silent and coming back,
bad messages, and the summary at shutdown.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import signal
import socket
import time
from collections.abc import Callable, Generator, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from busenergy.engine import EngineSettings
from busenergy.errors import InputError
from busenergy.service.api import ApiSettings
from busenergy.service.cluster.settings import ClusterSettings
from busenergy.service.core import FleetService, ServiceSettings
from busenergy.service.security import ApiTokens, IngestGuard, IngestLimits, attach_guard
from busenergy.uplink.auth import NO_AUTH, BrokerAuth, redact_url
from busenergy.uplink.protocol import PREFIX, check_prefix

log = logging.getLogger("busenergy.serve")

#: Log levels ``--log-level`` takes.
LOG_LEVELS: tuple[str, ...] = ("debug", "info", "warning", "error")


def parse_listen(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (``[::1]:8080`` for IPv6) as (host, port); port 0 picks a free one."""
    value = text.strip()
    host, sep, port_text = value.rpartition(":")
    if not sep or not host:
        raise InputError(f"--listen {text!r}: expected HOST:PORT, e.g. 127.0.0.1:8080")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    try:
        port = int(port_text)
    except ValueError:
        raise InputError(f"--listen {text!r}: port {port_text!r} is not a number") from None
    if not 0 <= port <= 65535:
        raise InputError(f"--listen {text!r}: port must be 0..65535, got {port}")
    return host, port


@dataclass(frozen=True)
class ServeConfig:
    """Everything ``busenergy serve`` needs, validated once (STYLE.md "Services").

    Attributes
    ----------
    routes : Path
        Routes file (TOML).
    store : str
        SQLite file or ``postgresql://`` URL.
    host : str
        Address to listen on.
    port : int
        Port to listen on (0: a free one, logged) [1].
    nats_url, mqtt_url : str or None
        Brokers to take telemetry from and publish predictions to (None: not used).
    subject_prefix : str
        First token of the broker subjects/topics (default ``busenergy``).
    broker_auth : BrokerAuth
        The service's broker credentials and TLS (:mod:`busenergy.uplink.auth`).
    limits : IngestLimits
        Message size, plausibility and per-vehicle rate limits (all transports).
    tokens : ApiTokens
        The HTTP API's read and write tokens (None each: open).
    tls_cert, tls_key : Path or None
        Certificate chain and key to serve HTTPS with (given together).
    service : ServiceSettings
        Reorder window, stale time, stream buffers.
    engine : EngineSettings
        The engines' settings (those of ``replay`` by default).
    api : ApiSettings
        Body limit and stream keep-alive.
    tick_s : float
        Period of the service's periodic work [s].
    shutdown_timeout_s : float
        Longest wait for HTTP connections to close at shutdown [s].
    log_level : str
        ``debug``, ``info``, ``warning`` or ``error``.
    access_log : bool
        Log every HTTP request (uvicorn's access log).
    schedule : Path or None
        Schedule CSV of the buses' blocks (busenergy.planning); None: no block forecasts.
    reserve_pct : float
        SoC every leg of a block must end above; below it an alert is raised [%].
    capacity_kwh : float or None
        Battery capacity of the block forecasts; None: from the routes file
        (``battery_capacity_kwh``, else ``bus_type``) [kWh].
    cluster : ClusterSettings or None
        ``--group``: this process is one worker of a group sharing the fleet over the
        JetStream stream of ``nats_url`` (:mod:`busenergy.service.cluster`); None: alone.
    """

    routes: Path
    store: str
    host: str = "127.0.0.1"
    port: int = 8080
    nats_url: str | None = None
    mqtt_url: str | None = None
    subject_prefix: str = PREFIX
    broker_auth: BrokerAuth = NO_AUTH
    limits: IngestLimits = field(default_factory=IngestLimits)
    tokens: ApiTokens = field(default_factory=ApiTokens)
    tls_cert: Path | None = None
    tls_key: Path | None = None
    service: ServiceSettings = field(default_factory=ServiceSettings)
    engine: EngineSettings = field(default_factory=EngineSettings)
    api: ApiSettings = field(default_factory=ApiSettings)
    tick_s: float = 1.0
    shutdown_timeout_s: float = 5.0
    log_level: str = "info"
    access_log: bool = False
    schedule: Path | None = None
    reserve_pct: float = 20.0
    capacity_kwh: float | None = None
    cluster: ClusterSettings | None = None

    def __post_init__(self) -> None:
        if self.cluster is not None:
            if self.nats_url is None:
                raise InputError("--group needs --nats URL (the group's JetStream server)")
            if not self.store.startswith("postgresql"):
                raise InputError(
                    f"--group needs a shared PostgreSQL store (--store postgresql://...), "
                    f"not {self.store!r}: every worker stores trips and profiles there"
                )
            if self.cluster.prefix != self.subject_prefix:
                raise InputError(
                    f"the group's subject prefix {self.cluster.prefix!r} differs from "
                    f"--subject-prefix {self.subject_prefix!r}; give one --subject-prefix"
                )
        if not self.store:
            raise InputError("--store is empty; give a SQLite file or a postgresql:// URL")
        if not 0 <= self.port <= 65535:
            raise InputError(f"port must be 0..65535, got {self.port}")
        for option, url in (("--nats", self.nats_url), ("--mqtt", self.mqtt_url)):
            if url is not None and "://" not in url:
                raise InputError(
                    f"{option} {url!r}: expected a URL such as {option[2:]}://HOST:PORT"
                )
        check_prefix(self.subject_prefix)
        if (self.tls_cert is None) != (self.tls_key is None):
            raise InputError("give --tls-cert and --tls-key together (PEM files)")
        for option, path in (("--tls-cert", self.tls_cert), ("--tls-key", self.tls_key)):
            if path is not None and not Path(path).is_file():
                raise InputError(f"{option} {str(path)!r} does not exist; give a PEM file")
        if not self.tick_s > 0.0 or not self.shutdown_timeout_s > 0.0:
            raise InputError("tick_s and shutdown_timeout_s must be > 0 s")
        if self.log_level not in LOG_LEVELS:
            raise InputError(
                f"unknown log level {self.log_level!r}; known: {', '.join(LOG_LEVELS)}"
            )

    @property
    def url(self) -> str:
        """The service's base URL as configured (the port may be 0)."""
        return _url(self.host, self.port, self.tls_cert is not None)


def _url(host: str, port: int, tls: bool = False) -> str:
    shown = f"[{host}]" if ":" in host else host
    return f"{'https' if tls else 'http'}://{shown}:{port}"


def is_loopback(host: str) -> bool:
    """Whether ``host`` is reachable from this machine only (127.0.0.0/8, ::1, localhost)."""
    import ipaddress

    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def security_warnings(config: ServeConfig) -> list[str]:
    """What is open that should not be, for the start-up log (one line each)."""
    out: list[str] = []
    if not is_loopback(config.host):
        if config.tokens.write is None:
            out.append(
                f"SECURITY: listening on {config.host} (beyond this machine) with no write "
                "token: anyone who reaches the port can send telemetry; set --write-token "
                "(BUSENERGY_WRITE_TOKEN)"
            )
        if config.tls_cert is None:
            out.append(
                f"SECURITY: listening on {config.host} without TLS: tokens and data travel "
                "in clear; set --tls-cert/--tls-key or put a TLS proxy in front"
            )
    return out


def configure_logging(level: str) -> None:
    """One line per event on stderr: time, level, logger, message."""
    logging.basicConfig(
        level=getattr(logging, level.upper()),
        format="%(asctime)s %(levelname)-7s %(name)s: %(message)s",
        force=True,
    )
    # uvicorn's own start/stop chatter repeats ours; keep its warnings and errors
    logging.getLogger("uvicorn.error").setLevel(max(logging.WARNING, logging.root.level))


class Transport(Protocol):
    """A broker transport: takes telemetry into the service, publishes its outputs."""

    async def start(self, service: FleetService) -> None: ...

    async def stop(self) -> None: ...


def _make_transports(config: ServeConfig, guard: IngestGuard) -> list[tuple[str, Transport]]:
    """The broker transports the config names, not started yet (each module is imported,
    with its client library, only when named; its constructor checks the URL)."""
    out: list[tuple[str, Transport]] = []
    if config.cluster is not None and config.nats_url is not None:
        from busenergy.service.cluster.worker import ClusterWorker

        label = f"JetStream {redact_url(config.nats_url)} (group {config.cluster.group})"
        worker = ClusterWorker(
            config.nats_url, config.cluster, auth=config.broker_auth, guard=guard
        )
        out.append((label, worker))
    elif config.nats_url is not None:
        from busenergy.service.transports import nats as nats_transport

        out.append(
            (
                f"NATS {redact_url(config.nats_url)}",
                nats_transport.TRANSPORT(
                    config.nats_url,
                    prefix=config.subject_prefix,
                    auth=config.broker_auth,
                    guard=guard,
                ),
            )
        )
    if config.mqtt_url is not None:
        from busenergy.service.transports import mqtt as mqtt_transport

        out.append(
            (
                f"MQTT {redact_url(config.mqtt_url)}",
                mqtt_transport.TRANSPORT(
                    config.mqtt_url,
                    prefix=config.subject_prefix,
                    auth=config.broker_auth,
                    guard=guard,
                ),
            )
        )
    return out


class _Server:
    """uvicorn's server without its signal handling (run_service handles the signals)."""

    def __init__(self, app: Any, config: ServeConfig) -> None:
        import uvicorn

        class Server(uvicorn.Server):
            @contextlib.contextmanager
            def capture_signals(self) -> Generator[None, None, None]:
                yield

        self.server = Server(
            uvicorn.Config(
                app,
                lifespan="off",
                log_config=None,
                access_log=config.access_log,
                ws_max_size=max(16 << 20, 2 * config.api.max_body_bytes),
                timeout_graceful_shutdown=max(1, round(config.shutdown_timeout_s)),
                timeout_keep_alive=30,
                ssl_certfile=str(config.tls_cert) if config.tls_cert is not None else None,
                ssl_keyfile=str(config.tls_key) if config.tls_key is not None else None,
            )
        )


def _bind(host: str, port: int) -> socket.socket:
    """A listening socket; a clear error when the address is taken or not ours."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    # proto IPPROTO_TCP, not 0: asyncio sets TCP_NODELAY only on sockets that say they are
    # TCP; without it every keep-alive response waits ~40 ms for a delayed ACK (Nagle)
    sock = socket.socket(family, socket.SOCK_STREAM, socket.IPPROTO_TCP)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((host, port))
        sock.listen(2048)
    except OSError as exc:
        sock.close()
        raise InputError(
            f"cannot listen on {_url(host, port)}: {exc.strerror or exc}; "
            "is another service running there? choose another --listen HOST:PORT"
        ) from None
    sock.setblocking(False)
    return sock


@dataclass
class ServeSummary:
    """What a service run did, for the shutdown line and for tests.

    Attributes
    ----------
    url : str
        The URL it listened on.
    reason : str
        Why it stopped (the signal's name, or why the server ended).
    health : dict
        The final ``/healthz`` document.
    ended_trips : int
        Trips that were running at shutdown, stored as abandoned [1].
    """

    url: str
    reason: str = ""
    health: dict[str, Any] = field(default_factory=dict)
    ended_trips: int = 0


class _Freshness:
    """Logs vehicles going silent and coming back (one line each)."""

    def __init__(self) -> None:
        self.stale: set[str] = set()

    def update(self, service: FleetService) -> None:
        now = service.clock()
        seen = set()
        for v in service.vehicles():
            if v.stale:
                seen.add(v.vehicle_id)
                if v.vehicle_id not in self.stale:
                    log.warning(
                        "vehicle %s silent for %.0f s: shown stale", v.vehicle_id, now - v.last_seen
                    )
        for vid in self.stale - seen:
            log.info("vehicle %s is back", vid)
        self.stale = seen


async def _ticker(service: FleetService, period_s: float) -> None:
    fresh = _Freshness()
    while True:
        await asyncio.sleep(period_s)
        try:
            service.tick()
            fresh.update(service)
        except Exception:  # one failed tick must not end the service; it is logged
            log.exception("periodic service work failed")


async def run_service(
    config: ServeConfig,
    *,
    stop: asyncio.Event | None = None,
    ready: Callable[[str], None] | None = None,
    signals: Iterable[signal.Signals] = (signal.SIGTERM, signal.SIGINT),
) -> ServeSummary:
    """Run the fleet service until a signal (or ``stop``) arrives; then shut down cleanly.

    Parameters
    ----------
    config : ServeConfig
        What to run.
    stop : asyncio.Event, optional
        Set it to stop the service (tests, an embedding program).
    ready : callable, optional
        Called with the service's URL once it listens.
    signals : signals
        Signals that stop the service (handled on the running loop; restored afterwards).

    Returns
    -------
    ServeSummary
        The URL, the reason for stopping and the final counters.

    Raises
    ------
    BusEnergyError
        Before anything runs, when the routes, the store or the address cannot be used.
    """
    from busenergy.routes import load_routes
    from busenergy.service.api import create_app
    from busenergy.store import open_store

    routes = load_routes(config.routes)
    guard = IngestGuard(config.limits)
    pending = _make_transports(config, guard)
    store = open_store(config.store)
    loop = asyncio.get_running_loop()
    stopping = stop or asyncio.Event()
    reason: list[str] = []
    installed: list[signal.Signals] = []
    started: list[tuple[str, Transport]] = []
    try:
        if config.cluster is not None:
            from busenergy.service.cluster.service import ClusterService

            service: FleetService = ClusterService(routes, store, config.engine, config.service)
        else:
            service = FleetService(routes, store, config.engine, config.service)
        if config.schedule is not None:
            from busenergy.service.planning import start_planning

            start_planning(service, config.schedule, config.reserve_pct, config.capacity_kwh)
        app = create_app(service, config.api, guard=guard, tokens=config.tokens)
        attach_guard(service, guard)
        sock = _bind(config.host, config.port)
        url = _url(config.host, sock.getsockname()[1], config.tls_cert is not None)
        for line in security_warnings(config):
            log.warning("%s", line)
        server = _Server(app, config).server

        def on_signal(sig: signal.Signals) -> None:
            if stopping.is_set():
                if sig == signal.SIGINT:
                    log.warning("second SIGINT: closing connections now")
                    server.force_exit = True
                return
            reason.append(sig.name)
            log.info("%s received: shutting down", sig.name)
            stopping.set()

        for sig in signals:
            loop.add_signal_handler(sig, on_signal, sig)
            installed.append(sig)
        try:
            for label, transport in pending:
                await transport.start(service)
                started.append((label, transport))
                log.info("taking telemetry from %s", label)
        except BaseException:
            sock.close()
            raise
        serving = asyncio.create_task(server.serve(sockets=[sock]), name="uvicorn")
        while not server.started and not serving.done():
            await asyncio.sleep(0.01)
        if serving.done():
            serving.result()  # raises what ended the server
            raise InputError(f"the HTTP server at {url} ended at start-up")
        log.info(
            "busenergy serve: listening on %s (API %s/api, stream %s/api/stream, metrics "
            "%s/metrics); store %s; %d routes from %s",
            url,
            url,
            url,
            url,
            getattr(store, "description", config.store),
            len(routes),
            config.routes,
        )
        if ready is not None:
            ready(url)
        ticker = asyncio.create_task(_ticker(service, config.tick_s), name="tick")
        waiter = asyncio.create_task(stopping.wait(), name="stop")
        done, _ = await asyncio.wait({waiter, serving}, return_when=asyncio.FIRST_COMPLETED)
        if serving in done and not reason:
            exc = serving.exception()
            reason.append(f"HTTP server ended: {exc}" if exc else "HTTP server ended")
        elif not reason:
            reason.append("stop requested")
        waiter.cancel()
        ticker.cancel()
        t0 = time.perf_counter()
        if config.cluster is not None:
            # a group worker drains first: checkpoints, acks, leases released; its running
            # trips go on at their next owner (service.stop ends none of them)
            await _stop_transports(started)
        # the service first: the trips it stores at shutdown still go out on the brokers;
        # telemetry arriving meanwhile is answered "unavailable" (the sender sends it again)
        ended = service.stop()
        await _stop_transports(started)
        for trip in ended:
            log.info(
                "running trip %s of vehicle %s stored as %s at shutdown (%.0f m, %.3f kWh)",
                trip.trip,
                trip.vehicle_id,
                trip.status,
                trip.distance_m,
                trip.measured_kwh,
            )
        server.should_exit = True
        if not serving.done():
            await serving
        summary = ServeSummary(url, reason[0], service.health(), len(ended))
        h = summary.health
        log.info(
            "stopped (%s) after %.0f s: %d vehicles, %d samples received, %d processed, "
            "batches %s, %d bad messages, %d store errors, %d running trips stored "
            "(shutdown took %.2f s)",
            summary.reason,
            h["uptime_s"],
            h["vehicles"],
            h["samples_received"],
            h["samples_processed"],
            ", ".join(f"{k}={v}" for k, v in h["batches"].items()),
            h["bad_messages"],
            h["store_errors"],
            len(ended),
            time.perf_counter() - t0,
        )
        return summary
    finally:
        await _stop_transports(started)
        for sig in installed:
            loop.remove_signal_handler(sig)
        close = getattr(store, "close", None)
        if close is not None:
            close()


async def _stop_transports(started: list[tuple[str, Transport]]) -> None:
    """Stop the started transports, newest first (each once; failures logged)."""
    while started:
        label, transport = started.pop()
        try:
            await transport.stop()
            log.info("stopped taking telemetry from %s", label)
        except Exception:  # a broker failing at shutdown must not lose the running trips
            log.exception("stopping %s failed", label)


__all__ = [
    "LOG_LEVELS",
    "ServeConfig",
    "ServeSummary",
    "configure_logging",
    "is_loopback",
    "parse_listen",
    "run_service",
    "security_warnings",
]
