"""Metrics, the source's test scenarios, plots and the report (``busenergy evaluate``).

- ``metrics``    pure per-trip error metrics and their summary
- ``scenarios``  the orchestrator: base profile, scenarios 1, 2, 3 through an injected engine
- ``plots``      matplotlib figures (no pyplot), saved as PNG
- ``report``     report.html, summary.csv, per_trip.csv and the console table
"""

from busenergy.evaluate.metrics import (
    FORECAST_FRACTIONS,
    TripMetrics,
    absolute_error_kwh,
    accumulated_tracking_error_pct,
    direction_summary,
    error_progression,
    evaluate_trips,
    forecast_errors_kwh,
    forecast_errors_pct,
    mean_reliability_pct,
    metrics_frame,
    offline_error_pct,
    reliable_fraction,
    share_of_total_pct,
    summarise,
    tracking_deviation_kwh,
    trip_metrics,
)
from busenergy.evaluate.report import direction_tables, summary_table, write_report
from busenergy.evaluate.scenarios import (
    SCENARIOS,
    EngineApi,
    EvaluationResult,
    ScenarioRun,
    default_api,
    match_truth,
    run_evaluation,
    split_days,
)

__all__ = [
    "FORECAST_FRACTIONS",
    "SCENARIOS",
    "EngineApi",
    "EvaluationResult",
    "ScenarioRun",
    "TripMetrics",
    "absolute_error_kwh",
    "accumulated_tracking_error_pct",
    "default_api",
    "direction_summary",
    "direction_tables",
    "error_progression",
    "evaluate_trips",
    "forecast_errors_kwh",
    "forecast_errors_pct",
    "match_truth",
    "mean_reliability_pct",
    "metrics_frame",
    "offline_error_pct",
    "reliable_fraction",
    "run_evaluation",
    "split_days",
    "share_of_total_pct",
    "summarise",
    "summary_table",
    "tracking_deviation_kwh",
    "trip_metrics",
    "write_report",
]
