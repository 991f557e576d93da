"""How close is the engine's mass estimate to the real mass? (issue 12 point 1)

    python benchmarks/mass_estimate.py RUN TRUTH [RUN TRUTH ...]

RUN is the output folder of ``busenergy evaluate --compare --out RUN ...`` and TRUTH the
simulator's ``truth.csv`` of the same data. For each run it prints the ``ours`` row of
``comparison.csv`` (mean |forecast error| of the held-out trips, pre-trip and at 10 ... 90 %
of the distance [%]) and, for the complete trips of the training and held-out stores
(``compare-train-ours.sqlite``, ``compare-held-ours.sqlite``), the final ``mass_kg``
against the truth's ``mean_mass_kg`` (matched by vehicle, route and departure within
120 s): mean absolute error, mean error (bias) [kg] and the correlation [1].
"""

from __future__ import annotations

import argparse
import sqlite3
from pathlib import Path

import numpy as np
import pandas as pd

_MATCH_S = 120.0


def mass_errors(store: Path, truth: pd.DataFrame) -> dict[str, float]:
    """Final mass estimate of the store's complete trips against the truth [kg, 1]."""
    with sqlite3.connect(store) as con:
        trips = pd.read_sql(
            "select vehicle_id, route_id, start_time, mass_kg, status from trips", con
        )
    trips = trips[trips.status == "complete"]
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
    e, t = np.array(est), np.array(true)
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
        for part in ("train", "held"):
            m = mass_errors(out / f"compare-{part}-ours.sqlite", truth)
            row.update({f"{part}_{k}": v for k, v in m.items()})
        rows.append(row)
    print(pd.DataFrame(rows).round(3).to_string(index=False))


if __name__ == "__main__":
    main()
