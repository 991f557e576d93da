"""Wire format: bytes per second per bus, and encode/decode speed, on simulated telemetry.

Run: ``python benchmarks/bench_wire.py [--route 401] [--buses 1] [--days 1] [--seed 3]``.

Simulates (``busenergy simulate`` into a temporary folder), reads the CSV back with
:func:`busenergy.telemetry.read_telemetry` (the CSV, rounded per the simulator's
``CSV_DECIMALS``), cuts it into one-second batches per vehicle
(:func:`busenergy.wire.batches_from_table`) and prints, per format:

- bytes per second per bus at the feed's rate (10 Hz): the serialized messages plus a
  varint length prefix each (the framing of a delimited stream or file), over the time the
  bus's feed spans; protobuf with :data:`~busenergy.wire.DEFAULT_DECIMALS` and with
  :data:`~busenergy.wire.EXACT_DECIMALS`, and the JSON mapping (compact ``json.dumps``) for
  comparison;
- how exactly the values come back (largest error per channel with the default decimals);
- encode and decode throughput in samples per second (one core, this process).

Transport overhead is not included: a NATS ``PUB busenergy.telemetry.<vehicle_id> <n>``
line adds about 40 bytes per message, MQTT about 30 (fixed header + topic).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from functools import partial
from pathlib import Path
from typing import TypeVar

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from busenergy.records import SAMPLE_FIELDS, TelemetryBatch  # noqa: E402
from busenergy.telemetry import read_telemetry  # noqa: E402
from busenergy.wire import (  # noqa: E402
    DEFAULT_DECIMALS,
    EXACT_DECIMALS,
    batch_from_json,
    batch_to_json,
    batches_from_table,
    decode_batch,
    encode_batch,
    new_boot_id,
)
from busenergy.wire.telemetry import CHANNELS  # noqa: E402

T = TypeVar("T")


def varint_len(n: int) -> int:
    """Bytes of a protobuf varint holding n."""
    size = 1
    while n >= 0x80:
        n >>= 7
        size += 1
    return size


def simulate(out: Path, args: argparse.Namespace) -> Path:
    cmd = [
        sys.executable,
        "-m",
        "busenergy.cli",
        "simulate",
        "--out",
        str(out),
        "--route",
        args.route,
        "--buses",
        str(args.buses),
        "--days",
        str(args.days),
        "--seed",
        str(args.seed),
        "--format",
        "csv",
    ]
    subprocess.run(cmd, check=True, capture_output=True)
    return out / "telemetry.csv"


def encode_all(batches: list[TelemetryBatch], decimals: Mapping[str, int]) -> list[bytes]:
    return [encode_batch(b, decimals=decimals) for b in batches]


def decode_all(msgs: list[bytes]) -> list[TelemetryBatch]:
    return [decode_batch(m) for m in msgs]


def timed(fn: Callable[[], list[T]]) -> tuple[list[T], float]:
    """fn's result and the seconds it took."""
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--route", default="401")
    parser.add_argument("--buses", type=int, default=1)
    parser.add_argument("--days", type=int, default=1)
    parser.add_argument("--seed", type=int, default=3)
    args = parser.parse_args(argv)

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        csv = simulate(Path(tmp), args)
        table = read_telemetry([csv])
        print(f"simulated and read {len(table)} samples in {time.perf_counter() - t0:.1f} s")

    boot_id = new_boot_id()
    t0 = time.perf_counter()
    per_vehicle = {vid: list(it) for vid, it in batches_from_table(table, boot_id).items()}
    n = len(table)
    print(f"batched: {n / (time.perf_counter() - t0):,.0f} samples/s (batches_from_table)")
    batches: list[TelemetryBatch] = [b for bs in per_vehicle.values() for b in bs]
    span_s = sum(bs[-1].samples[-1].time - bs[0].samples[0].time for bs in per_vehicle.values())
    hz = n / span_s
    print(
        f"{len(per_vehicle)} bus(es), {len(batches)} batches, {span_s:,.0f} bus-seconds, "
        f"{hz:.2f} Hz, {n / len(batches):.2f} samples per batch, boot_id {boot_id!r}\n"
    )

    print(
        f"{'format':<34}{'B/s per bus':>12}{'B/sample':>10}{'enc samples/s':>15}"
        f"{'dec samples/s':>15}"
    )
    rows = [
        ("protobuf, default decimals", DEFAULT_DECIMALS),
        ("protobuf, exact decimals", EXACT_DECIMALS),
    ]
    for label, decimals in rows:
        msgs, enc_s = timed(partial(encode_all, batches, decimals))
        _, dec_s = timed(partial(decode_all, msgs))
        size = sum(len(m) + varint_len(len(m)) for m in msgs)
        print(
            f"{label:<34}{size / span_s:>12.1f}{size / n:>10.2f}{n / enc_s:>15,.0f}"
            f"{n / dec_s:>15,.0f}"
        )
    texts, enc_s = timed(
        lambda: [json.dumps(batch_to_json(b), separators=(",", ":")).encode() for b in batches]
    )
    _, dec_s = timed(lambda: [batch_from_json(json.loads(t)) for t in texts])
    size = sum(len(t) for t in texts)
    label = "JSON (compact, no framing)"
    print(
        f"{label:<34}{size / span_s:>12.1f}{size / n:>10.2f}{n / enc_s:>15,.0f}{n / dec_s:>15,.0f}"
    )

    print("\nlargest error with the default decimals (exact decimals: 0 by construction)")
    sample = batches[:: max(1, len(batches) // 2000)]
    back = [decode_batch(encode_batch(b)) for b in sample]
    for name in CHANNELS:
        idx = SAMPLE_FIELDS.index(name)
        x = np.array([s[idx] for b in sample for s in b.samples], dtype=float)
        y = np.array([s[idx] for b in back for s in b.samples], dtype=float)
        err = float(np.nanmax(np.abs(x - y), initial=0.0))
        print(
            f"  {name:<20} decimals {DEFAULT_DECIMALS[name]} (exact {EXACT_DECIMALS[name]})"
            f"  max error {err:.3g}"
        )


if __name__ == "__main__":
    main()
