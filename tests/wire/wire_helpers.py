"""Test helpers of tests/wire: NaN-aware comparison of samples and batches."""

from __future__ import annotations

import math
from collections.abc import Sequence

from busenergy.records import Sample, TelemetryBatch


def same_value(a: object, b: object) -> bool:
    """Equal, or both NaN (NaN != NaN, so tuples of NaN never compare equal)."""
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b and type(a) is type(b)


def sample_diffs(a: Sequence[Sample], b: Sequence[Sample], limit: int = 5) -> list[str]:
    """Up to ``limit`` descriptions of fields that differ between two sample sequences."""
    out = []
    if len(a) != len(b):
        out.append(f"{len(a)} samples vs {len(b)}")
    for i, (sa, sb) in enumerate(zip(a, b, strict=False)):
        for name, x, y in zip(Sample._fields, sa, sb, strict=True):
            if not same_value(x, y):
                out.append(f"sample {i}: {name} {x!r} != {y!r}")
                if len(out) >= limit:
                    return out
    return out


def batch_diffs(a: TelemetryBatch, b: TelemetryBatch) -> list[str]:
    """What differs between two batches (empty when they are the same, NaN-aware)."""
    out = []
    for name in ("vehicle_id", "boot_id", "seq", "columns"):
        if getattr(a, name) != getattr(b, name):
            out.append(f"{name}: {getattr(a, name)!r} != {getattr(b, name)!r}")
    return out + sample_diffs(a.samples, b.samples)
