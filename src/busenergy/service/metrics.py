"""Prometheus metrics of the fleet service (``GET /metrics``).

One :class:`ServiceMetrics` per service, on its own registry (nothing global, so tests
and several services in one process never share counters). Names follow Prometheus
conventions: base units, ``_total`` for counters, ``_seconds`` for durations.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily
from prometheus_client.registry import Collector

#: Content type of the exposition format.
CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"


class _Freshness(Collector):
    """Per-vehicle seconds since last seen, computed at scrape time."""

    def __init__(self, ages: Callable[[], dict[str, float]]) -> None:
        self.ages = ages

    def collect(self) -> Iterator[GaugeMetricFamily]:
        family = GaugeMetricFamily(
            "busenergy_vehicle_last_seen_age_seconds",
            "Seconds since the vehicle's last telemetry batch arrived.",
            labels=["vehicle_id"],
        )
        for vid, age in sorted(self.ages().items()):
            family.add_metric([vid], age)
        yield family


class ServiceMetrics:
    """The service's counters, gauges and histograms.

    Parameters
    ----------
    ages : callable
        Returns seconds since last seen per vehicle (for the freshness gauge).
    """

    def __init__(self, ages: Callable[[], dict[str, float]]) -> None:
        reg = self.registry = CollectorRegistry()
        self.samples_received = Counter(
            "busenergy_samples_received", "Telemetry samples received.", registry=reg
        )
        self.samples_processed = Counter(
            "busenergy_samples_processed", "Samples fed through the engines.", registry=reg
        )
        self.batches = Counter(
            "busenergy_batches",
            "Telemetry batches by ingest outcome.",
            ["outcome"],
            registry=reg,
        )
        self.bad_messages = Counter(
            "busenergy_bad_messages",
            "Messages dropped as malformed, oversized or of an unknown version.",
            ["transport"],
            registry=reg,
        )
        self.skipped_batches = Counter(
            "busenergy_skipped_batches",
            "Batches given up as missing after the reorder wait.",
            registry=reg,
        )
        self.predictions = Counter("busenergy_predictions", "Predictions made.", registry=reg)
        self.trips = Counter("busenergy_trips", "Trips ended.", ["status"], registry=reg)
        self.ingest_lag = Histogram(
            "busenergy_ingest_lag_seconds",
            "Time from a batch's arrival to its processing (its reorder wait included).",
            buckets=(0.001, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0),
            registry=reg,
        )
        self.vehicles = Gauge(
            "busenergy_vehicles", "Vehicles known, by state.", ["state"], registry=reg
        )
        self.stream_clients = Gauge(
            "busenergy_stream_clients", "Open event-stream subscriptions.", registry=reg
        )
        reg.register(_Freshness(ages))

    def exposition(self) -> bytes:
        """The registry in Prometheus text format."""
        return generate_latest(self.registry)

    def value(self, name: str, **labels: Any) -> float:
        """One sample's current value (tests, health), 0 when absent."""
        got = self.registry.get_sample_value(name, labels or None)
        return 0.0 if got is None else float(got)


class _ClusterCollector(Collector):
    """A group worker's partitions, vehicles, lag, checkpoint age and counters at scrape time."""

    def __init__(self, worker: Any) -> None:
        self.worker = worker

    def collect(self) -> Iterator[GaugeMetricFamily | CounterMetricFamily]:
        h = self.worker.health()
        gauges = {
            "owned_partitions": (len(h["partitions"]), "Partitions this worker owns."),
            "share_partitions": (len(h["share"]), "Partitions of this worker's fair share."),
            "owned_vehicles": (h["vehicles"], "Vehicles of the owned partitions."),
            "workers": (len(h["workers"]), "Live workers of the group seen by this one."),
            "consumer_lag": (h["lag"], "Messages of owned partitions not yet pulled."),
            "unacked": (h["unacked"], "Messages taken in, not yet covered by a checkpoint."),
            "checkpoint_age_seconds": (
                h["checkpoint_age_s"],
                "Age of the oldest message not yet covered by a checkpoint.",
            ),
            "degraded": (1.0 if h["degraded"] else 0.0, "1 while the worker is degraded."),
        }
        for name, (value, doc) in gauges.items():
            yield GaugeMetricFamily(f"busenergy_cluster_{name}", doc, value=float(value))
        for name in (
            "messages",
            "redeliveries",
            "replay_skipped",
            "checkpoints",
            "checkpoint_failures",
            "restores",
            "bad_checkpoints",
            "claims",
            "releases",
            "lost",
            "restarts",
            "dead_letters_again",
            "remote_events",
            "bad_events",
            "profile_resets",
        ):
            yield CounterMetricFamily(
                f"busenergy_cluster_{name}",
                f"Group worker: {name.replace('_', ' ')}.",
                value=float(h[name]),
            )


def register_cluster(metrics: ServiceMetrics, worker: Any) -> None:
    """Export a group worker's state (``busenergy_cluster_*``) in the service's registry."""
    metrics.registry.register(_ClusterCollector(worker))
