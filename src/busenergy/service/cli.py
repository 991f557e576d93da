"""``busenergy serve``: the fleet service's command (CONTRACT.md "Live service").

Every option can also come from an environment variable ``BUSENERGY_*`` (named in
``busenergy serve --help``); a flag wins over the environment. Heavy imports (FastAPI,
uvicorn, the engine) happen only when the command runs.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from busenergy.uplink.options import (
    BrokerCaOption,
    MqttPasswordOption,
    MqttUserOption,
    NatsCredsOption,
    NatsPasswordOption,
    NatsUserOption,
    SubjectPrefixOption,
)


def register(app: typer.Typer) -> None:
    """Add ``serve`` to the ``busenergy`` app."""
    app.command("serve")(serve_cmd)


def serve_cmd(
    routes: Annotated[
        Path, typer.Option("--routes", envvar="BUSENERGY_ROUTES", help="Routes file (TOML).")
    ],
    store: Annotated[
        str,
        typer.Option("--store", envvar="BUSENERGY_STORE", help="SQLite file or postgresql:// URL."),
    ] = "busenergy.sqlite",
    listen: Annotated[
        str,
        typer.Option(
            "--listen",
            envvar="BUSENERGY_LISTEN",
            help="HOST:PORT to serve HTTP on (port 0: a free one, logged).",
        ),
    ] = "127.0.0.1:8080",
    nats: Annotated[
        str | None,
        typer.Option(
            "--nats", envvar="BUSENERGY_NATS", help="Also take telemetry from this NATS URL."
        ),
    ] = None,
    group: Annotated[
        str | None,
        typer.Option(
            "--group",
            envvar="BUSENERGY_GROUP",
            help="Be one worker of this group: share the fleet over the JetStream stream of "
            "--nats (needs a postgresql:// store).",
        ),
    ] = None,
    partitions: Annotated[
        int,
        typer.Option(
            "--partitions",
            envvar="BUSENERGY_PARTITIONS",
            help="Partitions of the group (equal to the NATS server's mapping).",
        ),
    ] = 16,
    lease: Annotated[
        float,
        typer.Option(
            "--lease",
            envvar="BUSENERGY_LEASE",
            help="Seconds a partition lease lives unrenewed (takeover time of a dead worker).",
        ),
    ] = 6.0,
    checkpoint_every: Annotated[
        int,
        typer.Option(
            "--checkpoint-every",
            envvar="BUSENERGY_CHECKPOINT_EVERY",
            help="Checkpoint a vehicle after this many of its messages.",
        ),
    ] = 30,
    checkpoint_interval: Annotated[
        float,
        typer.Option(
            "--checkpoint-interval",
            envvar="BUSENERGY_CHECKPOINT_INTERVAL",
            help="... or when its oldest unacknowledged message is this many seconds old.",
        ),
    ] = 5.0,
    ack_wait: Annotated[
        float | None,
        typer.Option(
            "--ack-wait",
            envvar="BUSENERGY_ACK_WAIT",
            help="Seconds JetStream waits for an ack before redelivering (default: "
            "max(60, 4 x checkpoint interval)).",
        ),
    ] = None,
    worker_id: Annotated[
        str,
        typer.Option(
            "--worker-id",
            envvar="BUSENERGY_WORKER_ID",
            help="This worker's name in the group (default: host name and process id).",
        ),
    ] = "",
    mqtt: Annotated[
        str | None,
        typer.Option(
            "--mqtt", envvar="BUSENERGY_MQTT", help="Also take telemetry from this MQTT URL."
        ),
    ] = None,
    subject_prefix: SubjectPrefixOption = "busenergy",
    nats_creds: NatsCredsOption = None,
    nats_user: NatsUserOption = None,
    nats_password: NatsPasswordOption = None,
    mqtt_user: MqttUserOption = None,
    mqtt_password: MqttPasswordOption = None,
    broker_ca: BrokerCaOption = None,
    read_token: Annotated[
        str | None,
        typer.Option(
            "--read-token",
            envvar="BUSENERGY_READ_TOKEN",
            help="HTTP reads need 'Authorization: Bearer <token>' (or the write token).",
        ),
    ] = None,
    write_token: Annotated[
        str | None,
        typer.Option(
            "--write-token",
            envvar="BUSENERGY_WRITE_TOKEN",
            help="HTTP changes (telemetry ingest) need 'Authorization: Bearer <token>'.",
        ),
    ] = None,
    tls_cert: Annotated[
        Path | None,
        typer.Option("--tls-cert", envvar="BUSENERGY_TLS_CERT", help="Serve HTTPS: PEM chain."),
    ] = None,
    tls_key: Annotated[
        Path | None,
        typer.Option("--tls-key", envvar="BUSENERGY_TLS_KEY", help="Serve HTTPS: PEM key."),
    ] = None,
    max_message_bytes: Annotated[
        int,
        typer.Option(
            "--max-message-bytes",
            envvar="BUSENERGY_MAX_MESSAGE_BYTES",
            help="Largest telemetry message from a broker, in bytes (larger: dead letter).",
        ),
    ] = 65_536,
    rate_samples: Annotated[
        float,
        typer.Option(
            "--rate-samples",
            envvar="BUSENERGY_RATE_SAMPLES",
            help="Samples/s one vehicle may send on average (0: no limit).",
        ),
    ] = 0.0,
    rate_batches: Annotated[
        float,
        typer.Option(
            "--rate-batches",
            envvar="BUSENERGY_RATE_BATCHES",
            help="Batches/s one vehicle may send on average (0: no limit).",
        ),
    ] = 0.0,
    rate_burst: Annotated[
        float,
        typer.Option(
            "--rate-burst",
            envvar="BUSENERGY_RATE_BURST",
            help="Seconds of the rate a vehicle may send at once (a backlog after a dead zone).",
        ),
    ] = 30.0,
    stale_after: Annotated[
        float,
        typer.Option(
            "--stale-after",
            envvar="BUSENERGY_STALE_AFTER",
            help="A vehicle silent for this many seconds is shown stale.",
        ),
    ] = 5.0,
    reorder_window: Annotated[
        int,
        typer.Option(
            "--reorder-window",
            envvar="BUSENERGY_REORDER_WINDOW",
            help="Batches held per vehicle while waiting for a missing one.",
        ),
    ] = 30,
    reorder_wait: Annotated[
        float,
        typer.Option(
            "--reorder-wait",
            envvar="BUSENERGY_REORDER_WAIT",
            help="Seconds a batch waits for a missing predecessor before it is given up.",
        ),
    ] = 2.0,
    max_body_bytes: Annotated[
        int,
        typer.Option(
            "--max-body-bytes",
            envvar="BUSENERGY_MAX_BODY_BYTES",
            help="Largest telemetry message over HTTP or WebSocket, in bytes.",
        ),
    ] = 1 << 20,
    keepalive: Annotated[
        float,
        typer.Option(
            "--keepalive",
            envvar="BUSENERGY_KEEPALIVE",
            help="Seconds between keep-alive comments on an idle event stream.",
        ),
    ] = 15.0,
    estimator: Annotated[
        str, typer.Option(envvar="BUSENERGY_ESTIMATOR", help="kalman, rls, nlms or lms.")
    ] = "kalman",
    projection: Annotated[
        str, typer.Option(envvar="BUSENERGY_PROJECTION", help="remainder or source.")
    ] = "remainder",
    history: Annotated[
        int,
        typer.Option(
            "--update-history-trips",
            envvar="BUSENERGY_UPDATE_HISTORY_TRIPS",
            help="In a profile update the profile in use counts as at most this many trips.",
        ),
    ] = 14,  # EngineSettings.update_history_trips's default
    learning: Annotated[
        bool,
        typer.Option(envvar="BUSENERGY_LEARNING", help="Update profiles from new trips."),
    ] = True,
    interval: Annotated[
        Path | None,
        typer.Option(
            "--interval",
            envvar="BUSENERGY_INTERVAL",
            help="interval.json (from evaluate --compare): use its 90 % interval tables for "
            "every trip instead of the ones learned per route in the store.",
        ),
    ] = None,
    log_level: Annotated[
        str,
        typer.Option(
            "--log-level", envvar="BUSENERGY_LOG_LEVEL", help="debug, info, warning or error."
        ),
    ] = "info",
    access_log: Annotated[
        bool,
        typer.Option(
            "--access-log/--no-access-log",
            envvar="BUSENERGY_ACCESS_LOG",
            help="Log every HTTP request.",
        ),
    ] = False,
    schedule: Annotated[
        Path | None,
        typer.Option(
            "--schedule",
            envvar="BUSENERGY_SCHEDULE",
            help="Schedule CSV of the buses' blocks: forecast each bus's SoC at the end of "
            "its remaining trips and raise re-scheduling alerts (docs/formats.md).",
        ),
    ] = None,
    reserve_pct: Annotated[
        float,
        typer.Option(
            "--reserve-pct",
            envvar="BUSENERGY_RESERVE_PCT",
            help="SoC reserve [%]: an alert when a trip of a block would end below it.",
        ),
    ] = 20.0,
    capacity_kwh: Annotated[
        float | None,
        typer.Option(
            "--capacity-kwh",
            envvar="BUSENERGY_CAPACITY_KWH",
            help="Battery capacity [kWh]; default: battery_capacity_kwh or bus_type of the "
            "routes file.",
        ),
    ] = None,
) -> None:
    """Run the fleet service: live predictions of every bus over HTTP, SSE and brokers."""
    from busenergy.console import UsageFailure
    from busenergy.console import errors as _errors

    with _errors():
        import asyncio

        from busenergy.engine import EngineSettings
        from busenergy.engine.interval import load_interval_file
        from busenergy.service.api import ApiSettings
        from busenergy.service.core import ServiceSettings
        from busenergy.service.ingest import OrderSettings
        from busenergy.service.run import ServeConfig, configure_logging, parse_listen, run_service
        from busenergy.service.security import ApiTokens, IngestLimits
        from busenergy.uplink.auth import BrokerAuth

        host, port = parse_listen(listen)
        interval_fields = {} if interval is None else load_interval_file(interval)
        try:
            cluster = None
            if group is not None:
                from busenergy.service.cluster.settings import ClusterSettings

                cluster = ClusterSettings(
                    group=group,
                    prefix=subject_prefix,
                    partitions=partitions,
                    worker_id=worker_id,
                    lease_s=lease,
                    renew_s=lease / 4.0,
                    checkpoint_every=checkpoint_every,
                    checkpoint_s=checkpoint_interval,
                    ack_wait_s=(
                        ack_wait if ack_wait is not None else max(60.0, 4.0 * checkpoint_interval)
                    ),
                )
            config = ServeConfig(
                routes=routes,
                store=store,
                host=host,
                port=port,
                nats_url=nats,
                mqtt_url=mqtt,
                subject_prefix=subject_prefix,
                broker_auth=BrokerAuth(
                    nats_creds=nats_creds,
                    nats_user=nats_user,
                    nats_password=nats_password,
                    mqtt_user=mqtt_user,
                    mqtt_password=mqtt_password,
                    tls_ca=broker_ca,
                ),
                limits=IngestLimits(
                    max_message_bytes=max_message_bytes,
                    rate_samples_s=rate_samples,
                    rate_batches_s=rate_batches,
                    burst_s=rate_burst,
                ),
                tokens=ApiTokens(read=read_token or None, write=write_token or None),
                tls_cert=tls_cert,
                tls_key=tls_key,
                service=ServiceSettings(
                    order=OrderSettings(window=reorder_window, wait_s=reorder_wait),
                    stale_after_s=stale_after,
                ),
                engine=EngineSettings(
                    estimator=estimator,
                    projection=projection,
                    learning=learning,
                    update_history_trips=history,
                    **interval_fields,
                ),
                api=ApiSettings(max_body_bytes=max_body_bytes, keepalive_s=keepalive),
                log_level=log_level.lower(),
                access_log=access_log,
                schedule=schedule,
                reserve_pct=reserve_pct,
                capacity_kwh=capacity_kwh,
                cluster=cluster,
            )
        except ValueError as exc:  # a settings dataclass's range check
            raise UsageFailure(str(exc)) from None
        configure_logging(config.log_level)
        asyncio.run(run_service(config))
