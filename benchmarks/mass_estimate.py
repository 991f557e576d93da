"""How close is the engine's mass estimate to the real mass? (issue 12 point 1)

    python benchmarks/mass_estimate.py RUN TRUTH [RUN TRUTH ...] [--plot docs/mass-estimate.png]

RUN is the output folder of ``busenergy evaluate --compare --out RUN ...`` and TRUTH the
simulator's ``truth.csv`` of the same data. For each run it prints the ``ours`` row of
``comparison.csv`` (mean |forecast error| of the held-out trips, pre-trip and at 10 ... 90 %
of the distance [%]) and, for the complete trips of the training and held-out stores
(``compare-train-ours.sqlite``, ``compare-held-ours.sqlite``), the final ``mass_kg``
against the truth's ``mean_mass_kg`` (matched by vehicle, route and departure within
120 s): mean absolute error, mean error (bias) [kg] and the correlation [1]. The held-out
store holds the training trips too (it goes on from them): ``held_*`` are all its trips,
``new_*`` only the held-out ones (not in the training store). TRUTH must cover both parts
(concatenate the training and held-out ``truth.csv`` when they were simulated apart).
``--plot`` draws, for the first run, each trip's estimated mass against its true mean mass.
"""

from __future__ import annotations

import argparse
import sqlite3
from pathlib import Path

import numpy as np
import pandas as pd

_MATCH_S = 120.0


def _trips(store: Path) -> pd.DataFrame:
    with sqlite3.connect(store) as con:
        trips = pd.read_sql(
            "select trip, vehicle_id, route_id, start_time, mass_kg, status from trips", con
        )
    return trips[trips.status == "complete"]


def matched_masses(trips: pd.DataFrame, truth: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """(estimated, true) mass of each trip found in the truth [kg]."""
    est, true = [], []
    for r in trips.itertuples():
        cand = truth[(truth.vehicle_id == r.vehicle_id) & (truth.route_id == r.route_id)]
        if not len(cand):
            continue
        gap = (cand.start_time - r.start_time).abs()
        if gap.min() > _MATCH_S:
            continue
        est.append(float(r.mass_kg))
        true.append(float(cand.mean_mass_kg[gap.idxmin()]))
    return np.array(est), np.array(true)


def mass_errors(trips: pd.DataFrame, truth: pd.DataFrame) -> dict[str, float]:
    """Final mass estimate of the complete ``trips`` against the truth [kg, 1]."""
    e, t = matched_masses(trips, truth)
    if e.size < 2:
        return {"trips": float(e.size), "mae_kg": np.nan, "bias_kg": np.nan, "corr": np.nan}
    return {
        "trips": float(e.size),
        "mae_kg": float(np.mean(np.abs(e - t))),
        "bias_kg": float(np.mean(e - t)),
        "corr": float(np.corrcoef(e, t)[0, 1]),
    }


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("pairs", nargs="+", help="RUN TRUTH pairs")
    ap.add_argument("--plot", type=Path, default=None, help="PNG of the first run's trips")
    args = ap.parse_args(argv)
    if len(args.pairs) % 2:
        ap.error("give RUN TRUTH pairs: an evaluate --compare output folder and its truth.csv")
    rows = []
    for run, truth_path in zip(args.pairs[::2], args.pairs[1::2], strict=True):
        out = Path(run)
        truth = pd.read_csv(truth_path)
        ours = pd.read_csv(out / "comparison.csv").set_index("method").loc["ours"]
        row: dict[str, object] = {"run": out.name}
        for col, name in (("error_pre-trip", "pre"), ("error_10 %", "e10"),
                          ("error_25 %", "e25"), ("error_50 %", "e50"),
                          ("error_75 %", "e75"), ("error_90 %", "e90")):  # fmt: skip
            row[name] = float(ours[col])
        train = _trips(out / "compare-train-ours.sqlite")
        held = _trips(out / "compare-held-ours.sqlite")
        new = held[~held.trip.isin(train.trip)]
        for part, trips in (("train", train), ("held", held), ("new", new)):
            m = mass_errors(trips, truth)
            row.update({f"{part}_{k}": v for k, v in m.items()})
        rows.append(row)
        if args.plot and len(rows) == 1:
            _plot(matched_masses(train, truth), matched_masses(new, truth), args.plot, out.name)
    pd.set_option("display.width", 250)
    print(pd.DataFrame(rows).round(3).to_string(index=False))


def _plot(
    train: tuple[np.ndarray, np.ndarray],
    new: tuple[np.ndarray, np.ndarray],
    path: Path,
    name: str,
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.0, 5.0))
    both = np.concatenate([*train, *new]) / 1000.0
    lo, hi = float(both.min()) - 0.3, float(both.max()) + 0.3
    ax.plot([lo, hi], [lo, hi], "-", color="0.5", lw=1, label="estimate = true mass")
    for (e, t), style, label in (
        (train, dict(marker="o", mfc="none", color="tab:gray"), "training trips"),
        (new, dict(marker="o", color="tab:blue"), "held-out trips"),
    ):
        if not e.size:
            continue
        bias = float(np.mean(e - t))
        ax.plot(t / 1000.0, e / 1000.0, ls="none", ms=5, **style,
                label=f"{label} ({e.size}): mean error {bias / 1000:+.2f} t, "
                f"mean |error| {np.mean(np.abs(e - t)) / 1000:.2f} t")  # fmt: skip
        ax.axhline(float(np.mean(e)) / 1000.0, color=style["color"], lw=0.8, ls=":")
    ax.set_xlim(lo, hi)
    ax.set_ylim(lo, hi)
    ax.set_aspect("equal")
    ax.set_xlabel("true mean mass of the trip (simulator) [t]")
    ax.set_ylabel("engine's mass estimate at the trip's end [t]")
    ax.set_title(f"{name}: estimated against true bus mass per trip (dotted: means)", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    print(f"plot: {path}")


if __name__ == "__main__":
    main()
