"""``busenergy evaluate --utc-offset-h``: training and validation days are local service
days. A route far from UTC (CNS-130, Cairns, +10 h) has service days that span two UTC
dates: split by UTC date, the held-out day's morning went into the training days and the
held-out set kept 6 of its trips."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
from typer.testing import CliRunner

from busenergy.cli import app
from busenergy.routes import write_routes
from busenergy.telemetry import write_telemetry
from tests.synth import make_day, route_set

#: 2023-11-14 20:00 UTC: 06:00 local at +10 h, the next local date
T_EVENING_UTC = 1_699_992_000.0


def _files(tmp_path: Path) -> tuple[Path, Path]:
    # two buses' trips from 20:00 UTC to about 21:00 UTC on one UTC date, and one trip of
    # another bus on the UTC date before: one local day (+10 h) for the first two
    day = pd.concat(
        [
            make_day("bus0", n_trips=2, seed=3, t0=T_EVENING_UTC - 86_400.0),
            make_day("bus1", n_trips=2, seed=1, t0=T_EVENING_UTC),
            make_day("bus2", n_trips=2, seed=2, t0=T_EVENING_UTC + 1_800.0),
        ]
    ).sort_values("time", kind="stable")
    tel = write_telemetry(day, tmp_path / "tel.csv")
    routes = tmp_path / "routes.toml"
    write_routes(route_set().routes, routes)
    return tel, routes


def test_the_offset_reaches_the_day_split(tmp_path, monkeypatch):
    import busenergy.evaluate as ev

    tel, routes = _files(tmp_path)
    seen: dict[str, object] = {}
    real = ev.split_days

    def spy(table, *args, **kwargs):
        seen.update(kwargs)
        train, held = real(table, *args, **kwargs)
        seen["days"] = sorted(table.split_by_day(kwargs.get("utc_offset_h") or 0.0))
        raise SystemExit(0)  # stop before building profiles: only the split is tested

    monkeypatch.setattr(ev, "split_days", spy)
    runner = CliRunner()
    res = runner.invoke(
        app,
        ["evaluate", "--routes", str(routes), "--utc-offset-h", "10", "--out",
         str(tmp_path / "out"), str(tel)],
    )  # fmt: skip
    assert seen.get("utc_offset_h") == 10.0, (res.output, seen)
    # local days at +10 h: the evening UTC trips are on the next local date
    assert seen["days"] == ["2023-11-14", "2023-11-15"], seen["days"]
    # without the option the split is by UTC date, as before
    seen.clear()
    runner.invoke(
        app, ["evaluate", "--routes", str(routes), "--out", str(tmp_path / "o2"), str(tel)]
    )
    assert seen.get("utc_offset_h") == 0.0
    assert seen["days"] == ["2023-11-13", "2023-11-14"], seen["days"]


def _with_offset(routes: Path, offsets: dict[str, float]) -> Path:
    from dataclasses import replace

    from busenergy.routes import load_routes

    out = routes.with_name(f"routes_{len(set(offsets.values()))}.toml")
    rs = load_routes(routes)
    write_routes(
        [replace(r, extra={**r.extra, "utc_offset_h": offsets[r.id]}) if r.id in offsets else r
         for r in rs],
        out,
    )  # fmt: skip
    return out


def test_the_routes_file_offset_is_the_default(tmp_path, monkeypatch):
    """Without the option the routes file's ``utc_offset_h`` splits the days; routes that
    disagree are refused with a message that names the option; the option overrides."""
    import busenergy.evaluate as ev
    from busenergy.routes import load_routes

    tel, routes = _files(tmp_path)
    ids = list(load_routes(routes).ids)
    seen: dict[str, object] = {}

    def spy(table, *args, **kwargs):
        seen.update(kwargs)
        raise SystemExit(0)

    monkeypatch.setattr(ev, "split_days", spy)
    runner = CliRunner()
    local = _with_offset(routes, dict.fromkeys(ids, 10.0))
    runner.invoke(app, ["evaluate", "--routes", str(local), "--out", str(tmp_path / "o"), str(tel)])
    assert seen.get("utc_offset_h") == 10.0
    seen.clear()
    runner.invoke(
        app,
        ["evaluate", "--routes", str(local), "--utc-offset-h", "0", "--out",
         str(tmp_path / "o"), str(tel)],
    )  # fmt: skip
    assert seen.get("utc_offset_h") == 0.0
    seen.clear()
    mixed = _with_offset(routes, {ids[0]: 10.0, ids[1]: 1.0})
    res = runner.invoke(
        app, ["evaluate", "--routes", str(mixed), "--out", str(tmp_path / "o"), str(tel)]
    )
    assert res.exit_code == 2 and "--utc-offset-h" in res.output + res.stderr, res.output
    assert not seen
