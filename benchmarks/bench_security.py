"""What the ingest's guard costs per telemetry message, against decoding it.

Every broker message goes through ``ingest_message``: the guard's size check, the decode,
the subject/payload vehicle check, the plausibility check of the sample times and the
per-vehicle token buckets (busenergy.service.security). This measures, in one process on
one simulated bus's one-second batches at 10 Hz:

- ``decode``: ``decode_batch`` alone (the baseline every message pays anyway);
- ``guard``: ``check_size`` + ``check_batch`` + ``admit`` with both rate limits on;
- ``ingest``: the whole ``ingest_message`` with a service that takes the batch at once
  (no engine), rate limits on;
- ``refuse``: ``ingest_message`` on a malformed message (the dead-letter path, one sink).

It prints microseconds per message and the ratios to ``decode``.

    .venv/bin/python benchmarks/bench_security.py [--batches 3000] [--repeat 5]
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from busenergy.records import SAMPLE_FIELDS, Sample, TelemetryBatch  # noqa: E402
from busenergy.service import Outcome  # noqa: E402
from busenergy.service.security import DeadLetter, IngestGuard, IngestLimits  # noqa: E402
from busenergy.service.transports._common import TransportStats, ingest_message  # noqa: E402
from busenergy.wire import decode_batch, encode_batch  # noqa: E402


class TakeAll:
    """The two methods of FleetService the ingest calls; takes every batch at once."""

    def reject(self, transport: str, reason: str) -> None:
        pass

    def submit(self, batch: TelemetryBatch, transport: str) -> Any:
        return Outcome.ACCEPTED


def batches(n: int) -> list[bytes]:
    out = []
    for seq in range(n):
        rows = []
        for i in range(10):
            t = 1.7e9 + seq + 0.1 * i
            values = {name: 1.0 + (seq * 10 + i) % 97 for name in SAMPLE_FIELDS}
            values.update(vehicle_id="bus7", route_id="401-A", time=t, lat=51.44, lon=5.47)
            rows.append(Sample(**values))
        out.append(encode_batch(TelemetryBatch("bus7", "boot-1", seq, tuple(rows))))
    return out


def per_message_us(runs: dict[str, tuple[Any, list[Any]]], repeat: int) -> dict[str, float]:
    """Best time per item of each (fn, items), the runs interleaved ``repeat`` times [us]."""
    best = dict.fromkeys(runs, float("inf"))
    for _ in range(repeat):
        for name, (fn, items) in runs.items():
            t0 = time.perf_counter()
            for item in items:
                fn(item)
            best[name] = min(best[name], (time.perf_counter() - t0) / len(items) * 1e6)
    return best


def main() -> None:
    logging.disable(logging.WARNING)  # the dead-letter path logs; not what is measured
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--batches", type=int, default=3000)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    data = batches(args.batches)
    decoded = [decode_batch(d) for d in data]
    limits = IngestLimits(rate_samples_s=1e9, rate_batches_s=1e9)  # on, never refusing

    guard = IngestGuard(limits)

    def guard_only(batch: TelemetryBatch) -> None:
        guard.check_size(700)
        guard.check_batch(batch)
        guard.admit(batch.vehicle_id, len(batch.samples))

    service = TakeAll()
    stats = TransportStats()
    ingest_guard = IngestGuard(limits)
    refuse_guard = IngestGuard(limits)
    letters: list[DeadLetter] = []
    refuse_guard.sinks.append(lambda letter: letters.append(letter) if len(letters) < 1 else None)
    garbage = [b"\x08\x01\x12\x05bus7" + bytes([i % 256]) * 40 for i in range(args.batches)]

    results = per_message_us(
        {
            "decode": (decode_batch, data),
            "guard": (guard_only, decoded),
            "ingest": (
                lambda d: ingest_message(service, "nats", d, stats, "bus7", ingest_guard),  # type: ignore[arg-type]
                data,
            ),
            "refuse": (
                lambda d: ingest_message(service, "nats", d, stats, "bus7", refuse_guard),  # type: ignore[arg-type]
                garbage,
            ),
        },
        args.repeat,
    )
    base = results["decode"]
    print(f"{args.batches} one-second batches of 10 samples, best of {args.repeat}")
    for name, us in results.items():
        print(f"  {name:<7} {us:8.2f} us/message  ({us / base:5.2f} x decode)")
    print(
        f"  guard share of a taken message: {results['guard'] / results['ingest']:.0%} of "
        "ingest_message (without the engine)"
    )


if __name__ == "__main__":
    main()
