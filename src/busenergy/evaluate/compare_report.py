"""The comparison's outputs: a rich table, ``comparison.csv``, ``comparison_trips.csv``,
``interval.json`` (the calibrated interval tables, loadable as engine settings),
two figures and ``comparison.html``."""

from __future__ import annotations

import html
import json
import math
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from rich.table import Table

from busenergy.evaluate.compare import (
    AIM_COVERAGE,
    AIMS_PCT,
    METHODS,
    ComparisonResult,
    point_label,
)
from busenergy.evaluate.interval import SCORED_POINTS, TABLE_POINTS
from busenergy.evaluate.plots import _save
from busenergy.evaluate.report import _html_table, _img

_COLOURS = {"source": "tab:gray", "fixed": "tab:orange", "ours": "tab:blue"}


def _fmt(v: float, pct: bool = False) -> str:
    if not math.isfinite(v):
        return "-"
    return f"{v * 100:.0f}" if pct else f"{v:.2f}"


def comparison_table(result: ComparisonResult) -> Table:
    """Methods as rows: forecast errors, tracking error, interval coverage."""
    t = Table(
        title="held-out trips: mean |forecast error| [%], 90 % interval coverage [%], "
        "block SoC error [% points]"
    )
    t.add_column("method")
    t.add_column("trips", justify="right")
    for p in SCORED_POINTS:
        t.add_column(f"err {point_label(p)}", justify="right")
    t.add_column("tracking", justify="right")
    for p in SCORED_POINTS:
        t.add_column(f"cov {point_label(p)}", justify="right")
    t.add_column("SoC trip end", justify="right")
    t.add_column("SoC block end", justify="right")
    for d in result.table.to_dict("records"):
        t.add_row(
            str(d["method"]),
            str(d["trips"]),
            *(_fmt(float(d[f"error_{point_label(p)}"])) for p in SCORED_POINTS),
            _fmt(float(d["tracking"])),
            *(_fmt(float(d[f"coverage_{point_label(p)}"]), pct=True) for p in SCORED_POINTS),
            _fmt(float(d.get("soc_trip_end", math.nan))),
            _fmt(float(d.get("soc_block_end", math.nan))),
        )
    aims = ", ".join(f"{point_label(p)} < {a:g} %" for p, a in AIMS_PCT.items())
    lo, hi = AIM_COVERAGE
    t.caption = f"aims for ours: {aims}; coverage {lo * 100:.0f}-{hi * 100:.0f} % at every point"
    return t


def plot_errors(result: ComparisonResult, path: Path) -> Path:
    """Mean absolute forecast error by progress point, one line per method."""
    fig = Figure(figsize=(7, 4))
    ax = fig.add_subplot()
    x = np.array(SCORED_POINTS) * 100
    table = result.table.set_index("method")
    for m in [m for m in METHODS if m in table.index]:
        y = [float(table.loc[m, f"error_{point_label(p)}"]) for p in SCORED_POINTS]
        ax.plot(x, y, marker="o", label=m, color=_COLOURS.get(m))
    aims = sorted(AIMS_PCT.items())
    ax.plot([p * 100 for p, _ in aims], [a for _, a in aims], "k_", markersize=18, label="aim")
    ax.set_xlabel("distance driven [%] (0 = before departure)")
    ax.set_ylabel("mean |end-of-trip forecast error| [%]")
    ax.set_title("Forecast error on held-out trips")
    ax.grid(True, alpha=0.3)
    ax.legend()
    return _save(fig, path)


def plot_interval(result: ComparisonResult, path: Path) -> Path:
    """Ours' interval around the projection, and where the held-out trips ended, by point,
    in % of the trip's normative energy (the interval tables' unit)."""
    fig = Figure(figsize=(7, 4))
    ax = fig.add_subplot()
    trips = result.held_out.get("ours", [])
    x = np.array(TABLE_POINTS) * 100
    ax.fill_between(
        x,
        result.interval_low_pct,
        result.interval_high_pct,
        alpha=0.25,
        color="tab:blue",
        label="90 % interval (calibrated on training trips)",
    )
    for p in SCORED_POINTS:
        errs = np.array([t.error_pct(p) for t in trips], dtype=np.float64)
        errs = errs[np.isfinite(errs)]
        ax.plot(np.full(errs.size, p * 100), errs, ".", color="k", alpha=0.4, markersize=4)
    ax.plot([], [], ".", color="k", label="held-out trips: actual - projected")
    ax.axhline(0.0, color="tab:blue", lw=1)
    ax.set_xlabel("distance driven [%] (0 = before departure)")
    ax.set_ylabel("(actual - projected) / normative energy [%]")
    ax.set_title("How far the trip's energy ended from the projection")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right")
    return _save(fig, path)


def write_comparison(result: ComparisonResult, out_dir: str | Path) -> Path:
    """Write the CSVs, ``interval.json``, the figures and ``comparison.html``; its path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    result.table.to_csv(out / "comparison.csv", index=False)
    result.per_trip.to_csv(out / "comparison_trips.csv", index=False)
    (out / "interval.json").write_text(
        json.dumps(
            {
                "interval_low_pct": list(result.interval_low_pct),
                "interval_high_pct": list(result.interval_high_pct),
            },
            indent=2,
        )
        + "\n",
        encoding="utf-8",
    )
    errors = plot_errors(result, out / "comparison_errors.png")
    interval = plot_interval(result, out / "comparison_interval.png")
    aims = "".join(f"<li>{html.escape(line)}</li>" for line in result.aims())
    notes = "".join(f"<li>{html.escape(n)}</li>" for n in result.notes)
    fixed = "".join(
        f"<li>{html.escape(r)}: {k:.2f} kWh (band {lo:.2f}-{hi:.2f})</li>"
        for r, (k, lo, hi) in result.fixed_kwh.items()
    )
    page = f"""<!doctype html><html><head><meta charset="utf-8">
<title>busenergy: source vs fixed vs ours</title>
<style>body{{font-family:sans-serif;max-width:70em;margin:2em auto}}
table.data td,table.data th{{padding:2px 8px;text-align:right}}</style></head><body>
<h1>Held-out comparison: the source's algorithm, a fixed kWh per trip, ours</h1>
<p>Errors are mean |forecast - final measured| / final measured [%] over the complete
held-out trips; coverage is the share of trips whose final energy fell inside the 90 %
interval given at that point (the source gives none).</p>
{_html_table(result.table)}
<h2>Aims (ours)</h2><ul>{aims}</ul>
<h2>Planner's fixed kWh per trip (training mean, 5-95 % band)</h2><ul>{fixed}</ul>
{_img(errors)}
{_img(interval)}
<h2>Notes</h2><ul>{notes}</ul>
</body></html>
"""
    path = out / "comparison.html"
    path.write_text(page, encoding="utf-8")
    return path


__all__ = ["comparison_table", "plot_errors", "plot_interval", "write_comparison"]
