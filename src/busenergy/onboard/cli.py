"""``busenergy onboard``: the bus side, as one function and its typer command.

:func:`run_onboard` builds the source (CAN log, live CAN bus or telemetry CSV), the local
engine (engine mode), the queue and the uplink, runs the agent until the source ends or
SIGTERM/SIGINT, and returns the counters. :func:`onboard_cmd` is the typer command
(``busenergy.cli`` adds it with :func:`register`); it prints one summary line, and on bad
input one line ``busenergy: error: ...`` on stderr and exit status 2.
"""

from __future__ import annotations

import asyncio
import functools
import signal
from collections.abc import Callable
from contextlib import ExitStack
from pathlib import Path
from typing import Annotated, Any

import typer

from busenergy.console import errors as _errors
from busenergy.onboard.uplink import OnboardError, Uplink
from busenergy.uplink.auth import DEFAULT_INBOX, NO_AUTH, BrokerAuth
from busenergy.uplink.options import (
    BrokerCaOption,
    MqttPasswordOption,
    MqttUserOption,
    NatsCredsOption,
    NatsPasswordOption,
    NatsUserOption,
    SubjectPrefixOption,
)

#: ``--can-interface`` values: a recorded log, or a python-can interface.
CAN_INTERFACES: tuple[str, ...] = ("log", "socketcan", "virtual")

#: Default location of the queue file.
DEFAULT_QUEUE = "onboard-queue.sqlite"

#: Default local store of engine mode.
DEFAULT_STORE = "onboard.sqlite"


def open_uplink(
    url: str,
    prefix: str = "busenergy",
    auth: BrokerAuth = NO_AUTH,
    token: str | None = None,
) -> Uplink:
    """The uplink for ``--to``: ``http://``, ``nats://``, ``mqtt://`` or ``memory://``.

    ``memory://`` accepts every message in memory and sends nothing (a dry run on the bench).
    ``prefix`` is the first token of the broker subjects/topics (``--subject-prefix``),
    ``auth`` the bus's broker credentials, ``token`` the service's HTTP write token.
    """
    if url.startswith("memory://"):
        from busenergy.onboard.uplink import MemoryUplink

        return MemoryUplink()
    from busenergy.uplink import open_uplink as open_real

    return open_real(url, prefix=prefix, auth=auth, token=token)


def _source(
    vehicle_id: str | None,
    can_arg: str | None,
    can_interface: str | None,
    gps: str | None,
    csv: Path | None,
    speed: float,
    route_id: str,
    dbc: Path | None,
    drivetrain: bool,
    stack: ExitStack,
) -> Any:
    from busenergy.onboard.sources import CanBusSource, CanLogSource, CsvSource

    if csv is not None:
        if can_arg is not None or gps is not None:
            raise OnboardError("give either --csv, or --can (and --gps), not both")
        return CsvSource([csv], vehicle_id, speed=speed)
    if can_arg is None:
        raise OnboardError("no telemetry source: give --can CHANNEL_OR_LOGFILE or --csv FILE")
    if not vehicle_id:
        raise OnboardError("--vehicle-id is needed with --can")
    from busenergy.onboard.canbus import CanDecoder, load_fms_database

    decoder = CanDecoder(load_fms_database(dbc))
    interface = can_interface or ("log" if Path(can_arg).is_file() else "socketcan")
    if interface not in CAN_INTERFACES:
        raise OnboardError(
            f"unknown --can-interface {interface!r}; use one of: {', '.join(CAN_INTERFACES)}"
        )
    if interface == "log":
        return CanLogSource(
            Path(can_arg),
            vehicle_id,
            gps=Path(gps) if gps is not None else None,
            speed=speed,
            decoder=decoder,
            route_id=route_id,
            drivetrain=drivetrain,
        )
    import can

    try:
        bus = can.Bus(interface=interface, channel=can_arg)
    except (can.CanError, OSError, ValueError) as exc:
        raise OnboardError(f"cannot open CAN {interface} channel {can_arg!r}: {exc}") from exc
    stream = None
    if gps is not None:
        try:
            # a serial device must be set up first (e.g. ``stty -F /dev/ttyUSB0 9600 raw``)
            stream = stack.enter_context(open(gps, "rb", buffering=0))  # noqa: SIM115
        except OSError as exc:
            bus.shutdown()
            raise OnboardError(f"cannot open GPS {gps}: {exc.strerror or exc}") from exc
    return CanBusSource(
        bus,
        vehicle_id,
        gps=stream,
        decoder=decoder,
        route_id=route_id,
        own_bus=True,
        drivetrain=drivetrain,
    )


def run_onboard(
    to: str,
    vehicle_id: str | None = None,
    mode: str = "engine",
    routes: Path | None = None,
    store: str = DEFAULT_STORE,
    can_arg: str | None = None,
    can_interface: str | None = None,
    gps: str | None = None,
    csv: Path | None = None,
    queue: Path = Path(DEFAULT_QUEUE),
    speed: float = 1.0,
    route_id: str = "",
    queue_max_mb: float = 64.0,
    dbc: Path | None = None,
    drivetrain: bool = True,
    uplink_factory: Callable[[str], Uplink] | None = None,
    on_agent: Callable[[Any], None] | None = None,
    subject_prefix: str = "busenergy",
    auth: BrokerAuth = NO_AUTH,
    token: str | None = None,
) -> Any:
    """Run the on-board agent until its source ends (a log, a CSV) or SIGTERM/SIGINT.

    Parameters
    ----------
    to : str
        Uplink URL (``http://``, ``nats://``, ``mqtt://``; ``memory://`` for a dry run).
    vehicle_id : str, optional
        The bus (may be omitted with a one-vehicle ``csv``).
    mode : str
        ``engine`` (predictions from the engine on board) or ``forward`` (raw telemetry).
    routes : Path, optional
        Routes file (TOML); required in engine mode.
    store : str
        Local store of engine mode (SQLite path).
    can_arg : str, optional
        CAN log file, or channel of a live interface (``can0``).
    can_interface : str, optional
        ``log``, ``socketcan`` or ``virtual`` (default: ``log`` for an existing file).
    gps : str, optional
        NMEA file (with a log) or serial device (live).
    csv : Path, optional
        A contract telemetry file instead of CAN and GPS.
    queue : Path
        The store-and-forward queue file.
    speed : float
        Replay speed of a log or CSV: 1 real time, 0 as fast as possible [1].
    route_id : str
        Scheduled route (CAN sources; a CSV carries its own).
    queue_max_mb : float
        Disk budget of the queue, in MiB (2^20 bytes) [1].
    dbc : Path, optional
        Another DBC with the same signal names (default: the shipped ``fms.dbc``).
    drivetrain : bool
        Whether the bus sends traction-inverter voltage and current.
    uplink_factory : callable, optional
        URL -> Uplink (default :func:`open_uplink`; tests inject a fake).
    on_agent : callable, optional
        Called with the agent before it runs (tests, a local display).
    subject_prefix : str
        First token of the broker subjects/topics (as the service's ``--subject-prefix``).
    auth : BrokerAuth
        The bus's broker credentials; its NATS replies come on ``_INBOX.<vehicle_id>``
        (what the bus's account of ``busenergy security nats-config`` may read).
    token : str, optional
        The service's HTTP write token (``http(s)://`` uplinks).

    Returns
    -------
    AgentCounters
        What the agent did.
    """
    from busenergy.onboard.agent import MODES, OnboardAgent
    from busenergy.onboard.queue import DiskQueue

    if mode not in MODES:
        raise OnboardError(f"unknown --mode {mode!r}; use one of: {', '.join(MODES)}")
    if mode == "engine" and routes is None:
        raise OnboardError("engine mode needs --routes ROUTES.toml (or use --mode forward)")
    if mode == "engine" and to.startswith(("http://", "https://")):
        raise OnboardError(
            "engine mode sends predictions, which the service's HTTP API does not take; "
            "use a nats:// or mqtt:// --to, or --mode forward"
        )
    if not queue_max_mb > 0:
        raise OnboardError(f"--queue-max-mb must be > 0, got {queue_max_mb}")
    with ExitStack() as stack:
        source = _source(
            vehicle_id, can_arg, can_interface, gps, csv, speed, route_id, dbc, drivetrain, stack
        )
        engine = None
        if mode == "engine":
            from busenergy.engine import EngineSettings, Fleet
            from busenergy.routes import load_routes
            from busenergy.store import open_store

            if routes is None:  # checked above; keeps mypy's narrowing
                raise OnboardError("engine mode needs --routes")
            route_set = load_routes(routes)
            st = stack.enter_context(open_store(store))
            has_drive = "drive_voltage" in source.columns and "drive_current" in source.columns
            fleet = Fleet(route_set, st, EngineSettings(), has_drivetrain=has_drive)
            engine = fleet.engine(source.vehicle_id)
        # forward: the service's engine needs the raw samples in order, so the backlog goes
        # oldest first (newest first would leave it behind the service's reorder window,
        # set aside as late); predictions stand alone, so the newest goes first
        order = "fifo" if mode == "forward" else "newest_first"
        q = stack.enter_context(
            DiskQueue(queue, max_bytes=int(queue_max_mb * 1024 * 1024), order=order)
        )
        if uplink_factory is not None:
            factory = uplink_factory
        else:
            own = auth
            if own.nats_inbox == DEFAULT_INBOX:
                own = own.with_inbox(f"{DEFAULT_INBOX}.{source.vehicle_id}")
            factory = functools.partial(open_uplink, prefix=subject_prefix, auth=own, token=token)
        uplink = factory(to)
        agent = OnboardAgent(source, uplink, q, mode=mode, engine=engine)
        if on_agent is not None:
            on_agent(agent)
        return asyncio.run(_run(agent))


async def _run(agent: Any) -> Any:
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        try:
            loop.add_signal_handler(sig, agent.stop)
        except (NotImplementedError, RuntimeError):  # not the main thread, or no signals
            pass
    try:
        return await agent.run()
    finally:
        for sig in (signal.SIGTERM, signal.SIGINT):
            try:
                loop.remove_signal_handler(sig)
            except (NotImplementedError, RuntimeError):
                pass


def onboard_cmd(
    to: Annotated[
        str,
        typer.Option("--to", help="Uplink: http://, nats:// or mqtt:// URL; memory:// dry run."),
    ],
    vehicle_id: Annotated[str | None, typer.Option("--vehicle-id", help="The bus.")] = None,
    mode: Annotated[
        str, typer.Option("--mode", help="engine (predictions) or forward (raw telemetry).")
    ] = "engine",
    routes: Annotated[
        Path | None, typer.Option("--routes", help="Routes file (TOML), engine mode.")
    ] = None,
    store: Annotated[
        str, typer.Option("--store", help="Local store of engine mode (SQLite file).")
    ] = DEFAULT_STORE,
    can_arg: Annotated[
        str | None, typer.Option("--can", help="CAN log file, or live channel (can0).")
    ] = None,
    can_interface: Annotated[
        str | None,
        typer.Option("--can-interface", help="log, socketcan or virtual (default: by --can)."),
    ] = None,
    gps: Annotated[
        str | None, typer.Option("--gps", help="NMEA file (with a log) or serial device.")
    ] = None,
    csv: Annotated[
        Path | None, typer.Option("--csv", help="Contract telemetry file instead of CAN+GPS.")
    ] = None,
    queue: Annotated[
        Path, typer.Option("--queue", help="Store-and-forward queue file (SQLite).")
    ] = Path(DEFAULT_QUEUE),
    speed: Annotated[
        float, typer.Option("--speed", help="Log/CSV replay: 1 real time, N faster, 0 max.")
    ] = 1.0,
    route_id: Annotated[
        str, typer.Option("--route-id", help="Scheduled route (CAN sources).")
    ] = "",
    queue_max_mb: Annotated[
        float, typer.Option("--queue-max-mb", help="Disk budget of the queue (MiB).")
    ] = 64.0,
    dbc: Annotated[
        Path | None, typer.Option("--dbc", help="DBC file (default: the shipped fms.dbc).")
    ] = None,
    drivetrain: Annotated[
        bool, typer.Option(help="The bus sends traction-inverter voltage and current.")
    ] = True,
    subject_prefix: SubjectPrefixOption = "busenergy",
    nats_creds: NatsCredsOption = None,
    nats_user: NatsUserOption = None,
    nats_password: NatsPasswordOption = None,
    mqtt_user: MqttUserOption = None,
    mqtt_password: MqttPasswordOption = None,
    broker_ca: BrokerCaOption = None,
    token: Annotated[
        str | None,
        typer.Option(
            "--token",
            envvar="BUSENERGY_WRITE_TOKEN",
            help="The service's write token (http:// and https:// only).",
        ),
    ] = None,
) -> None:
    """Run the bus side: CAN/GPS (or a CSV) in, predictions or telemetry out via a disk queue."""
    with _errors():
        c = run_onboard(
            to,
            vehicle_id=vehicle_id,
            mode=mode,
            routes=routes,
            store=store,
            can_arg=can_arg,
            can_interface=can_interface,
            gps=gps,
            csv=csv,
            queue=queue,
            speed=speed,
            route_id=route_id,
            queue_max_mb=queue_max_mb,
            dbc=dbc,
            drivetrain=drivetrain,
            subject_prefix=subject_prefix,
            auth=BrokerAuth(
                nats_creds=nats_creds,
                nats_user=nats_user,
                nats_password=nats_password,
                mqtt_user=mqtt_user,
                mqtt_password=mqtt_password,
                tls_ca=broker_ca,
            ),
            token=token,
        )
    print(
        f"onboard: {c.samples:,} samples, {c.predictions:,} predictions, {c.trips} trips; "
        f"{c.queued:,} messages queued, {c.sent:,} sent ({c.bytes_sent:,} bytes), "
        f"{c.retried:,} retried, {c.dropped:,} dropped, {c.rejected:,} rejected"
    )


def register(app: typer.Typer) -> None:
    """Add ``onboard`` to the ``busenergy`` app."""
    app.command("onboard")(onboard_cmd)
