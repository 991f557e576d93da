"""What every ``busenergy`` command shares on the terminal: its consoles and its errors.

Every command prints a bad input as one line ``busenergy: error: ...`` on stderr and exits 2
(CONTRACT.md "Commands"). The top-level parser (``busenergy.cli``) and the commands that live
beside their layers (``service``, ``uplink``, ``onboard``) all use :func:`errors`, so the
layers' commands need nothing of the parser.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import typer
from rich.console import Console

from busenergy.errors import BusEnergyError

# soft_wrap: messages are never broken into several lines at the terminal width (80 columns
# when not a terminal), so an error is one line on stderr (CONTRACT.md "Commands").
# emoji=False: text is printed as it is; rich replaced ":thumbs_up:" in a file name, vehicle
# id or route id with an emoji, even with markup off.
out = Console(soft_wrap=True, emoji=False)
err = Console(stderr=True, soft_wrap=True, emoji=False)


class UsageFailure(Exception):
    """Raised inside commands for a one-line error and exit status 2."""


@contextmanager
def errors(interrupted: str = "") -> Iterator[None]:
    """Turn a BusEnergyError, UsageFailure or OSError into one line on stderr and exit 2;
    Ctrl-C into one line, ``busenergy: interrupted`` and the command's ``interrupted``
    words on how things stand, and exit 130."""
    try:
        yield
    except (BusEnergyError, UsageFailure) as exc:
        err.print(f"busenergy: error: {exc}", markup=False, highlight=False)
        raise typer.Exit(2) from None
    except OSError as exc:
        err.print(
            f"busenergy: error: {exc.strerror or exc}: {exc.filename or ''}",
            markup=False,
            highlight=False,
        )
        raise typer.Exit(2) from None
    except KeyboardInterrupt:
        # typer turns Ctrl-C into a silent exit 130 (cli.main's handler never sees it)
        line = "busenergy: interrupted" + (f"; {interrupted}" if interrupted else "")
        err.print(line, markup=False, highlight=False)
        raise typer.Exit(130) from None


def read_files(files: list[Path]) -> Any:
    """Read telemetry files, print the reader's report on stderr; UsageFailure if none."""
    from busenergy.telemetry import read_telemetry

    if not files:
        raise UsageFailure("no telemetry files given")
    table = read_telemetry(files)
    for line in table.report.to_lines():
        err.print(f"  {line}", markup=False, highlight=False)
    return table
