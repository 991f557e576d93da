"""The evaluation report: ``report.html`` (self-contained), ``summary.csv``, ``per_trip.csv``,
``per_direction.csv`` and the PNG figures, plus :class:`rich.table.Table` views of the
summary and of the per-direction errors for the CLI."""

from __future__ import annotations

import base64
import html
import math
from pathlib import Path
from typing import Any

import pandas as pd
from rich.table import Table

from busenergy import __version__
from busenergy.evaluate.metrics import (
    FORECAST_FRACTIONS,
    SOURCE_FIGURES,
    direction_summary,
)
from busenergy.evaluate.plots import write_plots
from busenergy.evaluate.scenarios import SCENARIOS, EvaluationResult

#: Summary rows the console table shows: (summary column, label).
CONSOLE_ROWS: tuple[tuple[str, str], ...] = (
    ("n_included", "trips scored"),
    ("n_abandoned", "trips abandoned"),
    ("n_excluded", "trips not scored"),
    ("offline_error_pct_mean", "offline error, mean %"),
    ("offline_error_pct_max", "offline error, max %"),
    ("tracking_error_pct_mean", "tracking error (6.4), mean %"),
    ("tracking_error_pct_max", "tracking error (6.4), max %"),
    ("tracking_error_kwh_mean", "tracking |est-meas|, mean kWh"),
    ("tracking_error_max_kwh_max", "tracking |est-meas|, max kWh"),
    ("tracking_error_total_pct_mean", "tracking, mean % of trip"),
    ("tracking_error_max_total_pct_max", "tracking, max % of trip"),
    ("offline_error_kwh_mean", "offline error, mean kWh"),
    *(
        (f"forecast_error_{round(f * 100)}_pct_mean", f"forecast at {round(f * 100)} %, mean %")
        for f in FORECAST_FRACTIONS
    ),
    ("forecast_error_50_pct_max", "forecast at 50 %, max %"),
    ("forecast_error_50_kwh_mean", "forecast at 50 %, mean kWh"),
    ("mean_reliability_pct_mean", "reliability, mean %"),
    ("reliable_fraction_mean", "samples > 80 % reliable"),
    ("measurement_error_pct_mean", "measured vs truth, mean %"),
)


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        if math.isnan(value):
            return "-"
        return f"{value:.2f}"
    return str(value)


def summary_table(result: EvaluationResult) -> Table:
    """The summary as a rich table: one column per scenario and projection form.

    Errors are over the scored trips (complete, and in the scenario); the fraction of
    samples above 80 % reliability is a fraction [1]. Rows whose metric the summary lacks
    (no ground truth) are left out. Transposed so that it fits an 80-column terminal.
    """
    summary = result.summary
    table = Table(title="busenergy evaluate: scenarios (errors over complete trips)")
    table.add_column("metric", no_wrap=True)
    for _, row in summary.iterrows():
        table.add_column(f"{row['scenario']}\n{row['form']}", justify="right", no_wrap=True)
    for column, label in CONSOLE_ROWS:
        if column in summary.columns:
            table.add_row(label, *(_fmt(v) for v in summary[column].tolist()))
    return table


#: Columns of the per-direction console table: (per-direction column stem, label).
DIRECTION_COLUMNS: tuple[tuple[str, str], ...] = (
    ("offline_error", "pre-trip"),
    *((f"forecast_error_{round(f * 100)}", f"{round(f * 100)} %") for f in FORECAST_FRACTIONS),
)


def direction_tables(result: EvaluationResult) -> list[Table]:
    """Per scenario and projection form, the per-direction errors as a rich table.

    Rows: per route id (direction), the mean and the worst (max) trip, each in % of the
    trip's measured energy and in kWh; columns: the pre-trip (offline) error and the
    end-of-trip forecast error made at 10/25/50/75/90 % of the distance.
    """
    table = direction_summary(result.metrics)
    out: list[Table] = []
    if table.empty:
        return out
    for (scenario, form), group in table.groupby(["scenario", "form"], sort=True):
        t = Table(
            title=f"scenario {scenario}, {form}: errors per direction "
            "(% of the trip's energy / kWh)"
        )
        t.add_column("route", no_wrap=True)
        t.add_column("n", justify="right")
        t.add_column("stat", no_wrap=True)
        for _, label in DIRECTION_COLUMNS:
            t.add_column(label, justify="right", no_wrap=True)
        for _, row in group.iterrows():
            for unit in ("pct", "kwh"):
                t.add_row(
                    str(row["route_id"]),
                    str(row["n"]),
                    f"{row['stat']} {'%' if unit == 'pct' else 'kWh'}",
                    *(_fmt(float(row[f"{stem}_{unit}"])) for stem, _ in DIRECTION_COLUMNS),
                )
        out.append(t)
    return out


def _html_table(frame: pd.DataFrame) -> str:
    return str(
        frame.to_html(
            index=False,
            na_rep="-",
            float_format=lambda v: f"{v:.3f}",
            border=0,
            classes="data",
        )
    )


def _img(path: Path) -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return f'<img alt="{html.escape(path.name)}" src="data:image/png;base64,{data}">'


def _settings_text(settings: Any) -> str:
    fields = getattr(settings, "__dataclass_fields__", None)
    if fields:
        return ", ".join(f"{name}={getattr(settings, name)!r}" for name in fields)
    return repr(settings)


def _runs_frame(result: EvaluationResult) -> pd.DataFrame:
    rows = []
    for run in result.runs:
        trips = run.trips
        status = trips["status"] if "status" in trips.columns else pd.Series(dtype=str)
        rows.append(
            {
                "scenario": run.scenario,
                "form": run.form,
                "learning": getattr(run.settings, "learning", ""),
                "prediction rows": run.n_predictions,
                "trips": len(trips),
                "complete": int((status == "complete").sum()),
                "abandoned": int((status == "abandoned").sum()),
                "store": run.store_path.name,
                "counters": "; ".join(f"{k}={v}" for k, v in run.counters.items()),
            }
        )
    return pd.DataFrame(rows)


_CSS = """
body { font-family: system-ui, sans-serif; margin: 2em; max-width: 90em; color: #222; }
table.data { border-collapse: collapse; font-size: 0.85em; margin: 0.5em 0 1.5em; }
table.data th, table.data td { border-bottom: 1px solid #ddd; padding: 0.2em 0.6em;
  text-align: right; }
table.data th { background: #f3f3f3; }
img { max-width: 100%; border: 1px solid #eee; margin: 0.5em 0 1.5em; }
code { background: #f3f3f3; padding: 0 0.2em; }
"""


def write_report(result: EvaluationResult, out_dir: str | Path) -> Path:
    """Write the report files into ``out_dir`` and return the path of ``report.html``.

    Files: ``report.html`` (self-contained, figures embedded as base64 PNG), ``summary.csv``
    (:attr:`EvaluationResult.summary`), ``per_trip.csv`` (one row per trip, scenario and
    form, abandoned and excluded trips included and marked), ``per_direction.csv``
    (:func:`busenergy.evaluate.metrics.direction_summary`: per scenario, form and route id
    the mean and worst pre-trip and forecast errors, in % and kWh), and the PNG figures.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    per_trip = result.per_trip
    per_direction = direction_summary(result.metrics)
    result.summary.to_csv(out / "summary.csv", index=False)
    per_trip.to_csv(out / "per_trip.csv", index=False)
    per_direction.to_csv(out / "per_direction.csv", index=False)
    plots = write_plots(result, out)

    scenario_items = "".join(
        f"<li><b>{html.escape(k)}</b>: {html.escape(v)}</li>" for k, v in SCENARIOS.items()
    )
    source_items = "".join(
        f"<li>{html.escape(k)}: {html.escape(v)}</li>" for k, v in SOURCE_FIGURES.items()
    )
    notes = "".join(f"<li>{html.escape(n)}</li>" for n in result.notes)
    figures = "".join(
        f"<h3>{html.escape(name)}</h3>\n{_img(path)}\n" for name, path in plots.items()
    )
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        "<title>busenergy evaluation</title>",
        f"<style>{_CSS}</style></head><body>",
        "<h1>busenergy evaluation</h1>",
        f"<p>busenergy {html.escape(__version__)}; routes "
        f"{html.escape(', '.join(result.route_ids))}; settings "
        f"<code>{html.escape(_settings_text(result.settings))}</code></p>",
        f"<h2>Scenarios</h2><ul>{scenario_items}</ul>",
        "<p>Errors are absolute, in % of the trip's measured energy (<code>_pct</code>) and "
        "in kWh (<code>_kwh</code>). <i>tracking</i> is the accumulated error of the energy "
        "so far (SYSTEM.md 7, eq. 6.4), which divides by energy so far; beside it the mean "
        "and worst |estimated - measured| energy so far in kWh and in % of the trip's "
        "energy (<code>tracking_error_total_pct</code>), which stay meaningful where energy "
        "so far passes near zero. <i>forecast at f</i> "
        "the error of the end-of-trip projection made at the first sample past f of the "
        "route. Only complete trips (and, in scenario 2, only trips that ran on an updated "
        "profile) enter the summary; the others are counted.</p>",
        f"<p>Source figures for comparison:</p><ul>{source_items}</ul>",
        f"<ul>{notes}</ul>" if notes else "",
        '<h2 id="summary">Summary</h2>',
        _html_table(result.summary),
        '<h2 id="per-direction">Per direction</h2>',
        "<p>Per route id: the pre-trip (offline) error and the end-of-trip forecast error "
        "made at 10/25/50/75/90 % of the distance, mean and worst trip, in % of the trip's "
        "energy and in kWh (<code>per_direction.csv</code>).</p>",
        _html_table(per_direction),
        "<h2>Runs</h2>",
        _html_table(_runs_frame(result)),
        "<h2>Figures</h2>",
        figures,
        "<h2>Per trip</h2><details><summary>show the per-trip table</summary>",
        _html_table(per_trip),
        "</details></body></html>",
    ]
    path = out / "report.html"
    path.write_text("\n".join(parts), encoding="utf-8")
    return path
