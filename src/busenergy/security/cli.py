"""``busenergy security``: write broker accounts for a fleet (README "Security").

- ``busenergy security nats-config --vehicles ids.txt --out DIR``: ``DIR/nats-server.conf``
  and one NKey seed per user (``DIR/<vehicle_id>.nk``, ``DIR/busenergy-service.nk``,
  ``DIR/busenergy-display.nk``).
- ``busenergy security mosquitto-config --vehicles ids.txt --out DIR``:
  ``DIR/mosquitto.conf``, ``DIR/passwd``, ``DIR/acl`` and ``DIR/<user>.password``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

security_app = typer.Typer(
    help="Broker accounts: per-bus NATS NKeys and Mosquitto passwords with ACLs.",
    no_args_is_help=True,
)

_VEHICLES = typer.Option("--vehicles", help="Text file of vehicle ids, one a line ('#' comments).")
_OUT = typer.Option("--out", help="Folder to write the config and the credentials into.")
_PREFIX = typer.Option(
    "--subject-prefix",
    envvar="BUSENERGY_SUBJECT_PREFIX",
    help="The deployment's subject prefix (as serve's --subject-prefix).",
)


@security_app.command("nats-config")
def nats_config_cmd(
    vehicles: Annotated[Path, _VEHICLES],
    out: Annotated[Path, _OUT],
    subject_prefix: Annotated[str, _PREFIX] = "busenergy",
    listen: Annotated[
        str, typer.Option("--listen", help="HOST:PORT the server listens on.")
    ] = "127.0.0.1:4222",
    jetstream: Annotated[
        bool,
        typer.Option(
            "--jetstream/--no-jetstream",
            help="A server of a serve --group worker group: JetStream, the group's mapping, "
            "the service narrowed to what a worker uses.",
        ),
    ] = False,
    group: Annotated[
        str, typer.Option("--group", help="The worker group's name (with --jetstream).")
    ] = "g",
    partitions: Annotated[
        int, typer.Option("--partitions", help="The group's partitions (with --jetstream).")
    ] = 16,
) -> None:
    """Write a nats-server config with one NKey user per bus, the service's and a display's."""
    from busenergy.console import errors as _errors
    from busenergy.console import out as console

    with _errors():
        from busenergy.security import nats_config, read_vehicle_ids

        files = nats_config(
            read_vehicle_ids(vehicles),
            out,
            subject_prefix,
            listen,
            jetstream=jetstream,
            group=group,
            partitions=partitions,
        )
    console.print(
        f"wrote {files.config} and {len(files.seeds)} NKey seeds ({out}/<user>.nk); start "
        f"nats-server -c {files.config}; give each bus --nats-creds {out}/<vehicle_id>.nk and "
        f"the service --nats-creds {out}/busenergy-service.nk",
        markup=False,
        highlight=False,
    )


@security_app.command("mosquitto-config")
def mosquitto_config_cmd(
    vehicles: Annotated[Path, _VEHICLES],
    out: Annotated[Path, _OUT],
    subject_prefix: Annotated[str, _PREFIX] = "busenergy",
    listen: Annotated[
        str, typer.Option("--listen", help="HOST:PORT of the listener.")
    ] = "127.0.0.1:1883",
    run_as: Annotated[
        str | None,
        typer.Option("--run-as", help="Mosquitto's 'user' (default its own, mosquitto)."),
    ] = None,
) -> None:
    """Write a Mosquitto config, password file (PBKDF2-SHA512) and pattern ACL for a fleet."""
    from busenergy.console import errors as _errors
    from busenergy.console import out as console

    with _errors():
        from busenergy.security import mosquitto_config, read_vehicle_ids

        files = mosquitto_config(
            read_vehicle_ids(vehicles), out, subject_prefix, listen, run_as=run_as
        )
    console.print(
        f"wrote {files.config}, {files.password_file}, {files.acl_file} and "
        f"{len(files.passwords)} passwords ({out}/<user>.password); start mosquitto -c "
        f"{files.config}; each bus connects as its vehicle id (--mqtt-user, --mqtt-password)",
        markup=False,
        highlight=False,
    )


def register(app: typer.Typer) -> None:
    """Add ``security`` to the ``busenergy`` app."""
    app.add_typer(security_app, name="security")
