"""``busenergy publish``: send telemetry files to a running service (CONTRACT.md "Live service").

Heavy imports (the readers, the wire format, the broker clients) happen only when the
command runs.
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
    """Add ``publish`` to the ``busenergy`` app."""
    app.command("publish")(publish_cmd)


def publish_cmd(
    files: Annotated[list[Path], typer.Argument(help="Telemetry files (CSV or Parquet).")],
    to: Annotated[
        str,
        typer.Option(
            "--to",
            envvar="BUSENERGY_PUBLISH_TO",
            help="The service's http://HOST:PORT, or the broker's nats:// or mqtt:// URL.",
        ),
    ],
    speed: Annotated[
        float,
        typer.Option(help="1 real time, N N times faster, 0 as fast as the receiver accepts."),
    ] = 1.0,
    window: Annotated[
        int,
        typer.Option(help="Batches sent and not yet acknowledged at most (back-pressure)."),
    ] = 16,
    timeout: Annotated[
        float,
        typer.Option(help="Give up (exit 2) when nothing is acknowledged for this many seconds."),
    ] = 20.0,
    ack_timeout: Annotated[
        float, typer.Option(help="Seconds to wait for each acknowledgement before resending.")
    ] = 5.0,
    subject_prefix: SubjectPrefixOption = "busenergy",
    nats_creds: NatsCredsOption = None,
    nats_user: NatsUserOption = None,
    nats_password: NatsPasswordOption = None,
    mqtt_user: MqttUserOption = None,
    mqtt_password: MqttPasswordOption = None,
    broker_ca: BrokerCaOption = None,
    nats_inbox: Annotated[
        str,
        typer.Option(
            "--nats-inbox",
            envvar="BUSENERGY_NATS_INBOX",
            help="Prefix of the NATS reply subjects (the account's, e.g. _INBOX.bus7).",
        ),
    ] = "_INBOX",
    token: Annotated[
        str | None,
        typer.Option(
            "--token",
            envvar="BUSENERGY_WRITE_TOKEN",
            help="The service's write token (http:// and https:// only).",
        ),
    ] = None,
    decimals: Annotated[
        str,
        typer.Option(
            help="exact: values as in the file (the simulator's decimals); sensor: at the "
            "sensors' resolution, fewer bytes."
        ),
    ] = "exact",
) -> None:
    """Send telemetry as the buses would: one-second batches per vehicle, in time order."""
    from busenergy.console import UsageFailure, err, out
    from busenergy.console import errors as _errors
    from busenergy.console import read_files as _read

    with _errors():
        import asyncio

        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

        from busenergy.uplink import open_uplink
        from busenergy.uplink.publish import (
            PublishResult,
            PublishSettings,
            publish_items,
            table_items,
        )

        try:
            settings = PublishSettings(
                speed=speed,
                window=window,
                ack_timeout_s=ack_timeout,
                give_up_s=timeout,
                decimals=decimals,
            )
        except ValueError as exc:
            raise UsageFailure(str(exc)) from None
        from busenergy.uplink.auth import BrokerAuth

        auth = BrokerAuth(
            nats_creds=nats_creds,
            nats_user=nats_user,
            nats_password=nats_password,
            nats_inbox=nats_inbox,
            mqtt_user=mqtt_user,
            mqtt_password=mqtt_password,
            tls_ca=broker_ca,
        )
        uplink = open_uplink(
            to,
            ack_timeout_s=settings.ack_timeout_s,
            max_in_flight=window,
            prefix=subject_prefix,
            auth=auth,
            token=token,
        )
        table = _read(files)
        total = len(table)
        bar = Progress(
            TextColumn(f"publish -> {to}"),
            BarColumn(),
            TextColumn("{task.completed:,}/{task.total:,} samples"),
            TimeElapsedColumn(),
            console=err,
            transient=True,
            disable=not err.is_terminal,
        )
        task = bar.add_task("publish", total=total)

        def progress(done: int) -> None:
            bar.update(task, completed=done)

        async def run() -> PublishResult:
            try:
                return await publish_items(
                    uplink, table_items(table, settings.decimals), settings, progress=progress
                )
            finally:
                await uplink.close()

        with bar:
            result = asyncio.run(run())
        out.print(result.summary(), markup=False, highlight=False)
        late = result.outcomes.get("late", 0)
        if late:
            err.print(
                f"busenergy: warning: {late:,} batches ({result.late_samples:,} samples) "
                "arrived after the service gave up waiting for them and were set aside",
                markup=False,
                highlight=False,
            )
