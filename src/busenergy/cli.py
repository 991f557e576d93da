"""The ``busenergy`` command (CONTRACT.md "Commands"): thin, one function per command.

Every command exits 0 on success and, on bad input, prints one clear line on stderr and
exits 2, with nothing in the store half-written (every store write is one transaction).
"""

from __future__ import annotations

import contextlib
import csv
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import typer
import typer._click.exceptions
import typer.main
from rich.table import Table
from typer import _click as click  # typer (pinned, 0.26 and later) runs on its own click
from typer.core import TyperGroup

from busenergy.console import UsageFailure, err, errors, out
from busenergy.errors import BusEnergyError, ProfileError

#: The live system's commands, which live beside their layers: command -> module whose
#: ``register(app)`` adds it. They are registered when one of them is run or the command
#: list is shown, so ``busenergy replay`` imports none of them (asyncio, the broker clients,
#: the service: ~0.3 s of CPU; issue 7 point 6). Their order is the help's.
LAZY_COMMANDS: dict[str, str] = {
    "serve": "busenergy.service.cli",
    "publish": "busenergy.uplink.cli",
    "onboard": "busenergy.onboard.cli",
    "security": "busenergy.security.cli",
}


#: What Ctrl-C leaves behind, said by every command here.
INTERRUPTED = (
    "every store write is one transaction, so the store holds whole trips and profiles "
    "only: run the command again to go on (trips already stored are skipped)"
)


def _errors() -> Any:
    """:func:`busenergy.console.errors` with what an interrupted command leaves behind."""
    return errors(INTERRUPTED)


class _LazyGroup(TyperGroup):
    """The top-level group: the commands of :data:`LAZY_COMMANDS` are loaded when asked."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        names = super().list_commands(ctx)
        return names + [n for n in LAZY_COMMANDS if n not in names]

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        cmd = super().get_command(ctx, cmd_name)
        if cmd is None and cmd_name in LAZY_COMMANDS:
            cmd = _load_command(cmd_name)
            self.add_command(cmd, cmd_name)
        return cmd

    def resolve_command(
        self, ctx: click.Context, args: list[str]
    ) -> tuple[str | None, click.Command | None, list[str]]:
        try:
            return super().resolve_command(ctx, args)
        except click.exceptions.UsageError:
            # an unknown command: load the others, so that "did you mean" knows them all
            if not all(n in self.commands for n in LAZY_COMMANDS):
                for name in LAZY_COMMANDS:
                    self.get_command(ctx, name)
                return super().resolve_command(ctx, args)
            raise


def _load_command(name: str) -> click.Command:
    """The click command ``name`` that its layer's ``register(app)`` adds."""
    import importlib

    holder = typer.Typer()
    importlib.import_module(LAZY_COMMANDS[name]).register(holder)
    return typer.main.get_group(holder).commands[name]


app = typer.Typer(
    cls=_LazyGroup,
    add_completion=False,
    no_args_is_help=True,
    help="Energy prediction for battery-electric city buses.",
)
profile_app = typer.Typer(no_args_is_help=True, help="Build and inspect reference profiles.")
app.add_typer(profile_app, name="profile")


def _print_version(value: bool) -> None:
    if value:
        from busenergy import __version__

        typer.echo(f"busenergy {__version__}")
        raise typer.Exit()


@app.callback()
def _main_options(
    version: Annotated[
        bool,
        typer.Option(
            "--version",
            callback=_print_version,
            is_eager=True,
            help="Print the installed version and exit.",
        ),
    ] = False,
) -> None:
    """Energy prediction for battery-electric city buses."""


FilesArg = Annotated[list[Path], typer.Argument(help="Telemetry files (CSV or Parquet).")]
RoutesOpt = Annotated[Path, typer.Option("--routes", help="Routes file (TOML).")]
StoreOpt = Annotated[str, typer.Option("--store", help="SQLite file or postgresql:// URL.")]
PowerSamplingOpt = Annotated[
    str,
    typer.Option(
        "--power-sampling",
        help="What a sample's voltage and current are: instant (values at its time) or "
        "interval_mean (the feed's mean over the interval since its previous sample).",
    ),
]


EngineOpt = Annotated[
    str,
    typer.Option(
        "--engine",
        help="batch (default: the compiled kernel, for files) or sample (the per-sample "
        "engine the live service runs; same trips and predictions, slower).",
    ),
]


def _progress(label: str) -> tuple[Any, Callable[[int, int], None]]:
    """A progress bar on stderr (a context) and its ``update(done, total)``; nothing, and
    rich's progress module not imported, when stderr is not a terminal."""
    if not err.is_terminal:
        return contextlib.nullcontext(), lambda done, total: None
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    bar = Progress(
        TextColumn(label),
        BarColumn(),
        TextColumn("{task.completed:,}/{task.total:,}"),
        TimeRemainingColumn(),
        console=err,
        transient=True,
    )
    task = bar.add_task(label, total=1)

    def update(done: int, total: int) -> None:
        bar.update(task, completed=done, total=total)

    return bar, update


def _open(files: list[Path]) -> Any:
    """Open telemetry files as a stream (headers checked, CSV parsed once, with progress)."""
    from busenergy.telemetry.stream import open_telemetry

    if not files:
        raise UsageFailure("no telemetry files given")
    bar, update = _progress("reading CSV (bytes)")
    with bar:
        return open_telemetry(files, progress=update)


def _print_read_report(stream: Any) -> None:
    """The reader's report of the last pass over the files, on stderr."""
    for line in stream.report.to_lines():
        err.print(f"  {line}", markup=False, highlight=False)


def _refuse_no_rows(stream: Any, what: str) -> None:
    """UsageFailure when the read kept no sample: a replay of files whose every row was
    dropped (time as text, say) exited 0, and profile build blamed the geofences."""
    report = stream.report
    if report.rows_kept:
        return
    if not report.rows_read:
        raise UsageFailure(f"the telemetry files hold no data rows; {what}")
    raise UsageFailure(
        f"no usable sample in the telemetry: all {report.rows_read:,} rows were dropped (the "
        f"reader's report above says why); {what}"
    )


def _no_trip_hint(stream: Any, routes: Any) -> str | None:
    """What the telemetry's positions and speeds say about finding no trip (one more pass)."""
    from busenergy.engine.replay import telemetry_extent
    from busenergy.routes.hints import no_trip_hint

    return no_trip_hint(routes, telemetry_extent(stream))


def _print_table(table: Table) -> None:
    """Print a table whole: when stdout is not a terminal (a pipe, a log file) rich would
    squeeze it into 80 columns and cut every cell to "comp…"; print it at its natural width."""
    if out.is_terminal:
        out.print(table)
        return
    from rich.measure import Measurement

    width = out.width
    out.width = max(width, Measurement.get(out, out.options.update_width(10_000), table).maximum)
    try:
        out.print(table)
    finally:
        out.width = width


def _check_output(
    option: str, path: Path | None, inputs: tuple[Path | str | None, ...] = ()
) -> None:
    """Reject, before any work is done, an output file whose folder does not exist or
    that is one of the command's ``inputs`` (telemetry, routes, store, another output): it would
    replace the data being read (``replay --out day.csv day.csv`` once overwrote the
    telemetry with its predictions)."""
    if path is None:
        return
    if path.is_dir():
        raise UsageFailure(f"{option} {path} is a directory; give a file name")
    if not path.parent.is_dir():
        raise UsageFailure(
            f"{option} {path}: directory {path.parent} does not exist; "
            "create it first or give another path"
        )
    for given in inputs:
        if given is None or "://" in str(given):
            continue
        src = Path(given)
        same = path.samefile(src) if path.exists() and src.exists() else None
        if same or (same is None and path.resolve() == src.resolve()):
            raise UsageFailure(
                f"{option} {path} is also an input or output ({src}); writing it would "
                "replace those data: give another file name"
            )


@profile_app.command("build")
def profile_build(
    files: FilesArg,
    routes: RoutesOpt,
    route: Annotated[str, typer.Option("--route", help="Route id to build the profile of.")],
    store: StoreOpt = "busenergy.sqlite",
    grid_step_m: Annotated[
        float | None, typer.Option(help="Grid step [m]; default: mean sample spacing.")
    ] = None,
    report: Annotated[
        Path | None,
        typer.Option(
            help="Folder for the RMSE-vs-trips curve (CSV and PNG); default: beside a file"
            " store; with a database URL the curve is only printed unless this is given."
        ),
    ] = None,
    power_sampling: PowerSamplingOpt = "instant",
    seed_interval: Annotated[
        bool,
        typer.Option(
            "--seed-interval/--no-seed-interval",
            help="Then replay the files against the new profile and store the route's 90 % "
            "interval learned from those trips (replay and serve go on learning it).",
        ),
    ] = True,
) -> None:
    """Cut the route's trips by its geofences, build and store its base profile."""
    with _errors():
        from busenergy.engine import EngineSettings, build_profile
        from busenergy.routes import load_routes
        from busenergy.store import open_store

        route_set = load_routes(routes)
        route_set.get(route)
        # the store is opened before the (long) read, so that a bad store fails at once
        with open_store(store) as st, _open(files) as source:
            bar, update = _progress("cutting trips")
            try:
                try:
                    with bar:
                        result = build_profile(
                            source,
                            route_set,
                            route,
                            st,
                            grid_step_m=grid_step_m,
                            provenance={"files": [str(f) for f in files]},
                            settings=EngineSettings(power_sampling=power_sampling),
                            progress=update,
                        )
                finally:
                    _print_read_report(source)
            except ProfileError as exc:  # "no complete trip": say so when there was no sample
                _refuse_no_rows(source, "no profile was built")
                hint = _no_trip_hint(source, route_set) if "no complete trip" in str(exc) else None
                if hint:
                    raise UsageFailure(f"{exc}; {hint}") from None
                raise
        prof = result.profile
        out.print(
            f"built base profile of route {route} from {prof.trip_count} trips "
            f"({prof.length_m:.0f} m, grid {result.grid_step_m:.2f} m, "
            f"normative {prof.normative_kwh(prof.mass_kg):.2f} kWh)"
        )
        skipped = prof.provenance.get("skipped") or []
        if skipped:
            out.print(f"skipped {len(skipped)} unhealthy trips: {skipped}")
        if seed_interval:
            from busenergy.engine.replay import seed_interval as seed

            with open_store(store) as st, _open(files) as source:
                n = seed(
                    source, route_set, route, st, EngineSettings(power_sampling=power_sampling)
                )
            out.print(
                f"interval of route {route} seeded from {n} trips"
                if n
                else f"interval of route {route} not seeded: no complete trip was scored"
            )
        if report is None and "://" not in store:
            report = Path(store).parent
        _write_rmse(result, route, report)


def _write_rmse(result: Any, route: str, folder: Path | None) -> None:
    """Print the RMSE curve; save it as CSV and PNG in ``folder`` when one is given."""
    curve = result.rmse
    rows = list(zip(curve.trip_count.tolist(), curve.rmse_m_s2.tolist(), strict=True))
    table = Table(title=f"RMSE of the running-average RCI vs trip count, route {route}")
    table.add_column("trips", justify="right")
    table.add_column("RMSE [m/s^2]", justify="right")
    for k, r in rows:
        table.add_row(str(k), f"{r:.4f}")
    _print_table(table)
    if folder is None:
        out.print("RMSE curve not saved (database store): pass --report DIR to save it")
        return
    from busenergy.evaluate.plots import plot_rmse_curve

    folder.mkdir(parents=True, exist_ok=True)
    csv_path = folder / f"rmse_{route}.csv"
    with csv_path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["trip_count", "rmse_m_s2"])
        for k, r in rows:
            w.writerow([k, f"{r:.6g}"])
    png = plot_rmse_curve(curve, folder / f"rmse_{route}.png", title=f"route {route}")
    out.print(f"RMSE curve: {csv_path} and {png}")


@profile_app.command("prior")
def profile_prior(
    routes: RoutesOpt,
    route: Annotated[
        str,
        typer.Option(
            "--route",
            help="Route id with a built-in geometry: "
            "401-A, 401-B, BT-A, BT-B, CNS-130-A, CNS-130-B.",
        ),
    ],
    store: StoreOpt = "busenergy.sqlite",
    bus_type: Annotated[str, typer.Option(help="Bus type: 12m or 18m.")] = "18m",
    trips: Annotated[int, typer.Option(help="Simulated trips to average.")] = 16,
    seed: Annotated[int, typer.Option(help="Random seed.")] = 1,
) -> None:
    """Build a prior base profile for a route with no history, from its geometry alone."""
    with _errors():
        from busenergy.routes import load_routes
        from busenergy.sim.prior import build_prior_profile
        from busenergy.store import open_store

        route_set = load_routes(routes)
        r = route_set.get(route)
        prof = build_prior_profile(r, bus_type=bus_type, n_trips=trips, seed=seed)
        with open_store(store) as st:
            st.save_profile(prof)
        normative = prof.normative_kwh(prof.mass_kg)
        out.print(
            f"stored prior profile of route {route}: {prof.trip_count} simulated trips, "
            f"{prof.length_m:.0f} m, normative {normative:.2f} kWh"
        )


@profile_app.command("show")
def profile_show(
    store: StoreOpt = "busenergy.sqlite",
    route: Annotated[str | None, typer.Option(help="Only this route.")] = None,
) -> None:
    """List the profiles in a store."""
    with _errors():
        from busenergy.store import open_store

        corrupt: list[str] = []  # listed after the table: one damaged row hid every other
        with open_store(store, create=False) as st:
            infos = st.list_profiles(route, corrupt=corrupt)
        table = Table(title=f"profiles in {store}")
        for col in ("id", "route", "kind", "trips", "points", "created"):
            table.add_column(col)
        for p in infos:
            table.add_row(
                str(p.id), p.route_id, p.kind, str(p.trip_count), str(p.n_points), str(p.created_at)
            )
        _print_table(table)
        for problem in corrupt:
            err.print(f"warning: {problem}", markup=False, highlight=False)


@profile_app.command("map")
def profile_map(
    routes: RoutesOpt,
    route: Annotated[str, typer.Option("--route", help="Route id to map.")],
    out_path: Annotated[Path, typer.Option("--out", help="GeoJSON file to write.")],
    store: StoreOpt = "busenergy.sqlite",
    segment_m: Annotated[float, typer.Option("--segment-m", help="Segment length [m].")] = 200.0,
    mass_kg: Annotated[
        float | None,
        typer.Option("--mass-kg", help="Bus mass [kg]; default: the route's unladen mass."),
    ] = None,
) -> None:
    """Write the route's reference energy per segment (kWh/km) as GeoJSON."""
    with _errors():
        import json

        from busenergy.routes import load_routes
        from busenergy.service.planning import route_energy_map
        from busenergy.service.stream import json_safe
        from busenergy.store import open_store

        route_set = load_routes(routes)
        _check_output("--out", out_path, (routes, store))
        with open_store(store, create=False) as st:
            doc = route_energy_map(route_set, st, route, segment_m, mass_kg)
        tmp = out_path.with_name(out_path.name + ".tmp")
        tmp.write_text(json.dumps(json_safe(doc), allow_nan=False), encoding="utf-8")
        tmp.replace(out_path)
        p = doc["properties"]
        out.print(
            f"energy map of route {route}: {len(doc['features'])} segments of {segment_m:g} m, "
            f"{p['total_kwh']:.2f} kWh at {p['mass_kg']:.0f} kg (drive {p['drive_kwh']:.2f}, "
            f"aux {p['aux_kwh']:.2f}), mean {p['mean_kwh_per_km']:.2f} kWh/km, profile "
            f"{p['profile_kind']} #{p['profile_version']}, line: {p['geometry_source']} "
            f"-> {out_path}"
        )


@app.command("plan")
def plan_cmd(
    routes: RoutesOpt,
    schedule: Annotated[
        Path | None, typer.Option("--schedule", help="Schedule CSV of the blocks.")
    ] = None,
    gtfs: Annotated[
        Path | None,
        typer.Option("--gtfs", help="Or a GTFS feed (.zip) whose trips carry block_id."),
    ] = None,
    gtfs_service: Annotated[
        str | None, typer.Option("--gtfs-service", help="Only trips of this GTFS service_id.")
    ] = None,
    gtfs_route: Annotated[
        list[str] | None,
        typer.Option(
            "--gtfs-route",
            help="GTFS_ROUTE[:DIRECTION]=ROUTE_ID, the routes file's id of a GTFS route "
            "(repeat per route and direction).",
        ),
    ] = None,
    store: StoreOpt = "busenergy.sqlite",
    soc_pct: Annotated[
        float, typer.Option("--soc-pct", help="SoC at the start of the forecast [%].")
    ] = 100.0,
    reserve_pct: Annotated[
        float, typer.Option("--reserve-pct", help="SoC every trip must end above [%].")
    ] = 20.0,
    capacity_kwh: Annotated[
        float | None,
        typer.Option(
            "--capacity-kwh",
            help="Battery capacity [kWh]; default: battery_capacity_kwh or bus_type of the "
            "routes file.",
        ),
    ] = None,
    at: Annotated[
        str | None,
        typer.Option(
            "--at",
            help="Forecast from this time (seconds, HH:MM[:SS] or ISO): the legs departing "
            "at or after it; default: each block's first departure.",
        ),
    ] = None,
    block: Annotated[str | None, typer.Option("--block", help="Only this block.")] = None,
    out_path: Annotated[Path | None, typer.Option("--out", help="Plan CSV to write.")] = None,
) -> None:
    """Forecast the SoC at the end of each trip of each block (deadhead and layover included)."""
    with _errors():
        from busenergy.planning import PLAN_COLUMNS, PlanSettings, forecast_block, parse_time_s
        from busenergy.planning import read_schedule as _read_schedule
        from busenergy.planning.forecast import bases_from_store
        from busenergy.routes import load_routes
        from busenergy.service.planning import capacity_of
        from busenergy.store import open_store

        route_set = load_routes(routes)
        if schedule is not None and gtfs is None:
            blocks = _read_schedule(schedule)
        elif gtfs is not None and schedule is None:
            from busenergy.planning import blocks_from_gtfs

            mapping: dict[str, str] = {}
            for item in gtfs_route or []:
                key, sep, value = item.partition("=")
                if not sep or not key.strip() or not value.strip():
                    raise UsageFailure(
                        f"--gtfs-route {item!r}: expected GTFS_ROUTE[:DIRECTION]=ROUTE_ID"
                    )
                mapping[key.strip()] = value.strip()
            blocks = blocks_from_gtfs(gtfs, mapping, gtfs_service)
        else:
            raise UsageFailure("give the blocks as --schedule FILE.csv or --gtfs FEED.zip")
        if block is not None:
            blocks = [b for b in blocks if b.block_id == block]
            if not blocks:
                raise UsageFailure(f"--block {block}: not in {schedule or gtfs}")
        _check_output("--out", out_path, (routes, schedule, gtfs, store))
        used = sorted({leg.route_id for b in blocks for leg in b.legs if leg.is_trip})
        cap = capacity_kwh if capacity_kwh is not None else capacity_of(route_set, used)
        if cap is None:
            raise UsageFailure(
                "no battery capacity known: give --capacity-kwh or battery_capacity_kwh "
                "(or bus_type) in the routes file"
            )
        settings = PlanSettings(capacity_kwh=cap, reserve_pct=reserve_pct)
        with open_store(store, create=False) as st:
            bases, problems = bases_from_store(st, route_set, used, settings)
        for problem in problems:
            err.print(f"  warning: {problem}", markup=False, highlight=False)
        at_s = parse_time_s(at, "--at") if at is not None else None
        rows: list[dict[str, Any]] = []
        alerts = 0
        for b in blocks:
            now = b.legs[0].departure_s if at_s is None else at_s
            fc = forecast_block(b, soc_pct, now, bases, settings)
            rows.extend(fc.rows())
            table = Table(
                title=f"block {b.block_id}"
                + (f" (vehicle {b.vehicle_id})" if b.vehicle_id else "")
                + f": SoC {soc_pct:g} % now, reserve {reserve_pct:g} %, {cap:g} kWh"
            )
            for col in (
                "trip",
                "route",
                "dep",
                "arr",
                "trip kWh",
                "deadhead kWh",
                "layover kWh",
                "SoC end %",
                "90 % band",
                "flag",
            ):
                table.add_column(
                    col, justify="left" if col in ("trip", "route", "flag") else "right"
                )
            for leg in fc.legs:
                flag = "BELOW RESERVE" if leg.below_reserve else leg.flags
                table.add_row(
                    leg.trip_id,
                    leg.route_id or "(deadhead)",
                    _clock(leg.departure_s),
                    _clock(leg.arrival_s),
                    f"{leg.trip_kwh:.1f}",
                    f"{leg.deadhead_kwh:.1f}",
                    f"{leg.layover_kwh:.2f}",
                    f"{leg.soc_end_pct:.1f}",
                    f"{leg.soc_end_low_pct:.1f}..{leg.soc_end_high_pct:.1f}",
                    flag,
                    style="bold red" if leg.below_reserve else None,
                )
            _print_table(table)
            first = fc.first_below
            if first is not None:
                alerts += 1
                out.print(
                    f"re-schedule: block {b.block_id} ends {first.trip_id} at "
                    f"{first.soc_end_pct:.1f} %, below the {reserve_pct:g} % reserve",
                    markup=False,
                    highlight=False,
                )
        if out_path is not None:
            tmp = out_path.with_name(out_path.name + ".tmp")
            with tmp.open("w", newline="", encoding="utf-8") as fh:
                w = csv.DictWriter(fh, fieldnames=list(PLAN_COLUMNS))
                w.writeheader()
                w.writerows(rows)
            tmp.replace(out_path)
        out.print(
            f"{len(blocks)} blocks, {len(rows)} legs, {alerts} below the reserve"
            + (f" -> {out_path}" if out_path is not None else "")
        )


def _clock(time_s: float) -> str:
    """HH:MM of a time of day in seconds, or of a UNIX time (UTC)."""
    import math

    if not math.isfinite(time_s):
        return "-"
    if time_s >= 10 * 86400:
        from datetime import UTC, datetime

        return datetime.fromtimestamp(time_s, UTC).strftime("%H:%M")
    return f"{int(time_s // 3600):02d}:{int(time_s % 3600 // 60):02d}"


IntervalOpt = Annotated[
    Path | None,
    typer.Option(
        "--interval",
        help="interval.json (from evaluate --compare): use its 90 % interval tables for every "
        "trip instead of the ones learned per route in the store.",
    ),
]


def _interval_fields(path: Path | None) -> dict[str, Any]:
    """EngineSettings fields for ``--interval FILE`` (none without it)."""
    if path is None:
        return {}
    from busenergy.engine.interval import load_interval_file

    return load_interval_file(path)


#: (issue 12 point 2) ``--bellow-mass`` of replay and evaluate.
BellowOpt = Annotated[
    bool,
    typer.Option(
        "--bellow-mass/--no-bellow-mass",
        help="Load at departure from the bellow pressures: a per-vehicle calibration learned "
        "from past trips' mass estimates sets each trip's starting mass (per-sample engine).",
    ),
]


@app.command("replay")
def replay_cmd(
    files: FilesArg,
    routes: RoutesOpt,
    out_path: Annotated[Path, typer.Option("--out", help="Predictions CSV to write.")],
    store: StoreOpt = "busenergy.sqlite",
    trips: Annotated[Path | None, typer.Option("--trips", help="Trips CSV to write.")] = None,
    estimator: Annotated[str, typer.Option(help="kalman, rls, nlms or lms.")] = "kalman",
    history: Annotated[
        int,
        typer.Option(
            "--update-history-trips",
            help="In a profile update the profile in use counts as at most this many trips "
            "(0: the source's plain average of the two new trips).",
        ),
    ] = 14,  # EngineSettings.update_history_trips's default
    projection: Annotated[str, typer.Option(help="remainder or source.")] = "remainder",
    learning: Annotated[bool, typer.Option(help="Update profiles from new trips.")] = True,
    power_sampling: PowerSamplingOpt = "instant",
    engine: EngineOpt = "batch",
    interval: IntervalOpt = None,
    path_matching: Annotated[
        bool,
        typer.Option(
            help="Follow trips along the routes file's polylines: recognise the route when "
            "route_id is empty or wrong, flag diversions (per-sample engine).",
        ),
    ] = False,
    bellow_mass: BellowOpt = False,
) -> None:
    """Feed the samples, in time order, through the real-time engine."""
    with _errors():
        if engine == "batch":
            # Arrow in, Arrow out: pyarrow need not import pandas (0.4-0.9 s of CPU)
            from busenergy.telemetry.arrow_only import arrow_without_pandas

            arrow_without_pandas()
        from busenergy.engine import EngineSettings
        from busenergy.engine.learning import ALREADY_STORED
        from busenergy.engine.replay import run_replay
        from busenergy.output import TripsCsvWriter, prediction_writer
        from busenergy.routes import load_routes
        from busenergy.store import open_store

        settings = EngineSettings(
            estimator=estimator,
            projection=projection,
            learning=learning,
            update_history_trips=history,
            power_sampling=power_sampling,
            **_interval_fields(interval),
            path_matching=path_matching,
            bellow_mass=bellow_mass,
        )
        route_set = load_routes(routes)
        _check_output("--out", out_path, (*files, routes, store, interval))
        _check_output("--trips", trips, (*files, routes, store, interval, out_path))
        # the store is opened before the (long) read, so that a bad store fails at once
        with open_store(store) as st, _open(files) as source:
            with (
                prediction_writer(out_path, background=True) as writer,
                TripsCsvWriter(trips, skipped_flag=ALREADY_STORED) as trip_rows,
            ):
                bar, update = _progress("replay")
                with bar:
                    counters, problems = run_replay(
                        source,
                        route_set,
                        st,
                        settings,
                        progress=update,
                        on_rows=writer.write,
                        on_trips=trip_rows.write,
                        engine=engine,
                    )
            _print_read_report(source)
            _refuse_no_rows(source, "nothing was replayed")
            hint = _no_trip_hint(source, route_set) if not trip_rows.count else None
        n_rows = writer.rows
        for problem in problems:
            err.print(f"  warning: {problem}", markup=False, highlight=False)
        _print_trips(list(trip_rows.last), trip_rows.count)
        if hint:
            err.print(f"  hint: {hint}", markup=False, highlight=False)
        flagged = {k: v for k, v in counters.items() if v and k not in ("samples", "accepted")}
        out.print(
            f"{counters.get('samples', 0):,} samples, {n_rows:,} prediction rows, "
            f"{trip_rows.count} trips -> {out_path}"
        )
        if flagged:
            out.print("cleaning: " + ", ".join(f"{k}={v:,}" for k, v in flagged.items()))
        _print_skipped(trip_rows, store)


def _print_skipped(trips: Any, store: str) -> None:
    """Say which trips the store already held (issue 7 (8): running twice is safe)."""
    if not trips.skipped:
        return
    first, last = trips.skipped_first_s, trips.skipped_last_s
    out.print(
        f"skipped {trips.skipped} of {trips.count} trips already in {store} (same vehicle "
        f"and departure time, departures {first:.1f}..{last:.1f} s): not stored or learned "
        "from again"
    )


def _print_trips(trips: list[Any], total: int | None = None, limit: int = 20) -> None:
    """The last ``limit`` of ``trips`` (TripSummary); ``total`` trips in all (default: all)."""
    if not trips:
        out.print("no trips detected")
        return
    table = Table(title=f"trips ({len(trips) if total is None else total})")
    for col in (
        "vehicle",
        "route",
        "trip",
        "km",
        "measured kWh",
        "normative kWh",
        "projected kWh",
        "profile",
        "status",
        "flags",
    ):
        table.add_column(col)
    for row in trips[-limit:]:
        table.add_row(
            row.vehicle_id,
            row.route_id,
            str(row.trip),
            f"{row.distance_m / 1e3:.2f}",
            f"{row.measured_kwh:.2f}",
            f"{row.normative_kwh:.2f}",
            f"{row.final_projected_kwh:.2f}",
            row.profile,
            row.status,
            row.flags,
        )
    _print_table(table)


def _routes_utc_offset_h(routes: list[Any]) -> float:
    """The routes' common ``utc_offset_h`` (routes-file key, local time minus UTC [h]).

    0 when none carries one; a usage error when they disagree (name ``--utc-offset-h``).
    """
    offsets = {float(r.extra["utc_offset_h"]) for r in routes if "utc_offset_h" in r.extra}
    if len(offsets) > 1:
        listed = ", ".join(map(str, sorted(offsets)))
        raise UsageFailure(
            f"the routes evaluated have different utc_offset_h ({listed} h): evaluate them "
            "separately (--route) or give --utc-offset-h"
        )
    return offsets.pop() if offsets else 0.0


@app.command("evaluate")
def evaluate_cmd(
    files: FilesArg,
    routes: RoutesOpt,
    out_dir: Annotated[Path, typer.Option("--out", help="Folder for the report.")] = Path(
        "out/evaluation"
    ),
    route: Annotated[
        list[str] | None, typer.Option(help="Routes to evaluate (default: all).")
    ] = None,
    validation_days: Annotated[int, typer.Option(help="Last N days are validation.")] = 1,
    truth: Annotated[Path | None, typer.Option(help="Simulator ground truth CSV.")] = None,
    estimator: Annotated[str, typer.Option(help="kalman, rls, nlms or lms.")] = "kalman",
    history: Annotated[
        int,
        typer.Option(
            "--update-history-trips",
            help="In a profile update the profile in use counts as at most this many trips "
            "(0: the source's plain average of the two new trips).",
        ),
    ] = 14,  # EngineSettings.update_history_trips's default
    projection: Annotated[str, typer.Option(help="remainder or source.")] = "remainder",
    engine: EngineOpt = "batch",
    compare: Annotated[
        bool,
        typer.Option(
            "--compare",
            help="Instead of the scenarios: the source's algorithm, a planner's fixed kWh per "
            "trip and ours side by side on the validation (held-out) days, with the 90 % "
            "interval calibrated on the training days (comparison.csv, interval.json, "
            "comparison.html).",
        ),
    ] = False,
    interval: IntervalOpt = None,
    interval_learned: Annotated[
        bool,
        typer.Option(
            "--interval-learned/--no-interval-learned",
            help="Learn each route's 90 % interval from the trips the engine scored (in the "
            "store, recalibrated as trips end); --no-interval-learned: fixed tables (with "
            "--compare calibrated once on the training days).",
        ),
    ] = True,
    context: Annotated[
        bool,
        typer.Option(
            "--context/--no-context",
            help="Start each trip from its context (ambient temperature, time of day, day "
            "type: the route's context model from the training days; issue 12).",
        ),
    ] = True,  # EngineSettings.context_profiles's default
    utc_offset_h: Annotated[
        float | None,
        typer.Option(
            "--utc-offset-h",
            help="Offset of the routes' local time from UTC [h]: training and validation "
            "days are local service days (a route far from UTC, e.g. Cairns +10, has "
            "service days that span two UTC dates). Default: the routes file's "
            "utc_offset_h when the routes evaluated agree on one, else 0 (UTC days).",
        ),
    ] = None,
    bellow_mass: BellowOpt = False,
) -> None:
    """The source's test scenarios on training and validation days, with a report."""
    with _errors():
        from functools import partial

        from busenergy.engine import EngineSettings, build_profile, replay
        from busenergy.engine.replay import ENGINES
        from busenergy.evaluate import (
            direction_tables,
            run_evaluation,
            split_days,
            summary_table,
            write_report,
        )
        from busenergy.evaluate.scenarios import EngineApi
        from busenergy.routes import load_routes
        from busenergy.store import open_store

        if engine not in ENGINES:
            raise UsageFailure(f"unknown engine {engine!r}; choose one of {', '.join(ENGINES)}")

        route_set = load_routes(routes)
        ids = route or list(route_set.ids)
        for rid in ids:
            route_set.get(rid)
        if utc_offset_h is None:
            utc_offset_h = _routes_utc_offset_h([route_set.get(rid) for rid in ids])
        if out_dir.exists() and not out_dir.is_dir():
            raise UsageFailure(f"--out {out_dir} is a file, not a folder; give a folder")
        with _open(files) as source:
            try:
                train, validation = split_days(
                    source, validation_days=validation_days, utc_offset_h=utc_offset_h
                )
            except ValueError as exc:
                if isinstance(exc, BusEnergyError):  # e.g. fewer than 2 days of telemetry
                    raise
                raise UsageFailure(f"--utc-offset-h: {exc}") from exc
            truth_frame = _read_truth(truth) if truth is not None else None
            fields = _interval_fields(interval) or {"interval_learned": interval_learned}
            settings = EngineSettings(
                estimator=estimator,
                projection=projection,
                update_history_trips=history,
                context_profiles=context,
                bellow_mass=bellow_mass,
                **fields,
            )
            out_dir.mkdir(parents=True, exist_ok=True)
            api = EngineApi(
                build_profile, partial(replay, engine=engine), open_store, streaming=True
            )
            if compare:
                _compare(
                    train, validation, route_set, ids, out_dir, settings, api,
                    fixed_interval=interval is not None,
                )  # fmt: skip
                return
            try:
                result = run_evaluation(
                    train, validation, route_set, ids, out_dir, settings, truth=truth_frame, api=api
                )
            finally:
                for label, part in (("training days", train), ("validation days", validation)):
                    err.print(f"  {label}:", markup=False, highlight=False)
                    _print_read_report(part)
        path = write_report(result, out_dir)
        out.print(summary_table(result))
        for table in direction_tables(result):
            out.print(table)
        out.print(f"report: {path}")


def _read_truth(path: Path) -> Any:
    """The simulator's ground-truth CSV (``busenergy simulate``'s truth.csv) as a frame; a
    file pandas cannot parse (empty, binary, not CSV) is one line, not a traceback."""
    import pandas as pd

    try:
        return pd.read_csv(path)
    except (ValueError, UnicodeDecodeError, pd.errors.ParserError) as exc:
        # EmptyDataError and ParserError are ValueErrors; their text may hold raw bytes
        detail = str(exc).splitlines()[0][:120].encode("ascii", "replace").decode()
        raise UsageFailure(
            f"--truth {path} is not a CSV file ({detail}); give the truth.csv that "
            "busenergy simulate writes"
        ) from None


def _compare(
    train: Any,
    held_out: Any,
    routes: Any,
    ids: list[str],
    out_dir: Path,
    settings: Any,
    api: Any,
    *,
    fixed_interval: bool = False,
) -> None:
    """``evaluate --compare``: run, print the table and the aims, write the outputs."""
    from busenergy.evaluate.compare import run_comparison
    from busenergy.evaluate.compare_report import comparison_table, write_comparison

    try:
        result = run_comparison(
            train, held_out, routes, ids, out_dir, settings, api=api, fixed_interval=fixed_interval
        )
    finally:
        for label, part in (("training days", train), ("held-out days", held_out)):
            err.print(f"  {label}:", markup=False, highlight=False)
            _print_read_report(part)
    path = write_comparison(result, out_dir)
    out.print(comparison_table(result))
    for line in result.aims():
        out.print("  " + line, markup=False, highlight=False)
    for note in result.notes:
        out.print("  " + note, markup=False, highlight=False)
    out.print(f"report: {path}")


@app.command("simulate")
def simulate_cmd(
    out_dir: Annotated[
        Path, typer.Option("--out", help="Folder for telemetry, truth, routes.toml.")
    ] = Path("out/sim"),
    route: Annotated[
        list[str] | None, typer.Option(help="Built-in route pair(s), e.g. 401.")
    ] = None,
    buses: Annotated[int, typer.Option(help="Number of buses.")] = 2,
    days: Annotated[int, typer.Option(help="Service days.")] = 1,
    start_date: Annotated[str, typer.Option(help="First day (ISO date).")] = "2026-01-12",
    bus_type: Annotated[str, typer.Option(help="12m or 18m.")] = "18m",
    seed: Annotated[int, typer.Option(help="Random seed (same seed, same bytes).")] = 1,
    trips_per_day: Annotated[int, typer.Option(help="Trips per bus and day.")] = 8,
    faults: Annotated[
        str,
        typer.Option(
            help="Comma-separated faults: high_rate, duplicates, "
            "gaps, nan_current, no_drivetrain, diversion, detour, no_route_id, "
            "wrong_route_id, bellow_drift, bellow_stuck, bellow_dead (the rear bellow "
            "sensor from the second day on), all."
        ),
    ] = "",
    load_variation: Annotated[
        float,
        typer.Option(
            "--load-variation",
            help="Spread of a per-trip passenger demand factor exp(N(0, s) - s^2/2), e.g. "
            "0.5; 0 (default): none.",
        ),
    ] = 0.0,
    charger: Annotated[bool, typer.Option(help="Opportunity chargers at terminals.")] = True,
    fmt: Annotated[
        str, typer.Option("--format", help="csv, parquet or csv,parquet.")
    ] = "csv,parquet",
    public_data: Annotated[
        Path | None,
        typer.Option(
            "--public-data",
            envvar="BUSENERGY_PUBLIC_DATA",
            help="Build BT and CNS-130 from the raw OSM/SRTM/GTFS files in this folder "
            "(osm/, srtm/, gtfs/) instead of the packaged routes.",
        ),
    ] = None,
) -> None:
    """Simulate a fleet's service days: contract telemetry, ground truth, routes file."""
    with _errors():
        from busenergy.sim.cli import run_simulate

        run_simulate(
            out_dir=out_dir,
            routes=route or ["401"],
            buses=buses,
            days=days,
            start_date=start_date,
            bus_type=bus_type,
            seed=seed,
            trips_per_day=trips_per_day,
            faults=faults,
            charger=charger,
            formats=tuple(f.strip() for f in fmt.split(",") if f.strip()),
            console=out,
            data_dir=public_data,
            load_variation=load_variation,
        )


def main() -> None:
    """Console entry point."""
    try:
        app()
    except KeyboardInterrupt:
        err.print("busenergy: interrupted")
        sys.exit(130)


if __name__ == "__main__":
    main()
