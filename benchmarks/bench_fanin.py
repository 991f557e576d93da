"""What the group's event fan-in costs a worker per prediction batch, against encoding it.

A group worker publishes each of its buses' prediction batches on the public subject and
on the group's events subject (it encodes the batch once); every other worker decodes
it and puts it into its event hub (busenergy.service.cluster.worker, ``_share_events``).
This measures, in one process, on one-second batches of 10 predictions (one bus at 10 Hz):

- ``encode``: ``encode_predictions`` (the baseline: what every worker pays already for
  each of its own batches);
- ``fan-in``: ``decode_prediction_batch`` + ``EventHub.publish_many`` with one stream
  subscriber (what a worker pays for each batch of another worker's bus);

and prints microseconds per batch, the ratio to ``encode``, and what a worker of a group
pays a second for the whole fleet's batches (``--buses``, one batch a second each).

    .venv/bin/python benchmarks/bench_fanin.py [--batches 5000] [--repeat 5] [--buses 10000]
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from busenergy.records import Prediction  # noqa: E402
from busenergy.service.hub import EventHub  # noqa: E402
from busenergy.service.transports._common import encode_predictions  # noqa: E402
from busenergy.wire import decode_prediction_batch  # noqa: E402


def batch(k: int) -> list[Prediction]:
    t0 = 1.7e9 + k
    return [
        Prediction(
            t0 + 0.1 * j, "bus7", "T-A", "T-A-0001", 100.0 * k + j, 0.3, 12.0, 12.4, 3.1,
            9.3, 0.8, 21000.0, 1.0, 2.5, 3.3, 12.4, 12.6, 2.6, 0.5, 0, 0.0,
        )
        for j in range(10)
    ]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", type=int, default=5000)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--buses", type=int, default=10_000)
    args = ap.parse_args()
    batches = [batch(k) for k in range(args.batches)]
    payloads = [encode_predictions(b) for b in batches]

    async def fan_in() -> float:
        hub = EventHub(ring_size=20_000, queue_size=args.batches * 10 + 10)
        sub = hub.subscribe()
        t = time.perf_counter()
        for p in payloads:
            preds, trips = decode_prediction_batch(p)
            hub.publish_many("prediction", preds)
            hub.publish_many("trip", trips)
        dt = time.perf_counter() - t
        hub.unsubscribe(sub)
        return dt

    enc, fan = [], []
    for _ in range(args.repeat):
        t = time.perf_counter()
        for b in batches:
            encode_predictions(b)
        enc.append(time.perf_counter() - t)
        fan.append(asyncio.run(fan_in()))
    us_enc = min(enc) / args.batches * 1e6
    us_fan = min(fan) / args.batches * 1e6
    print(f"batches of 10 predictions: {args.batches}, best of {args.repeat}")
    print(f"encode  {us_enc:8.1f} us/batch   (baseline)")
    print(f"fan-in  {us_fan:8.1f} us/batch   ({us_fan / us_enc:.2f} x encode)")
    print(
        f"a worker's fan-in for {args.buses} buses at one batch/s: "
        f"{args.buses * us_fan / 1e6:.2f} core-seconds per second"
    )


if __name__ == "__main__":
    main()
