"""Child process of the power-loss test: puts messages forever, printing each seq once put.

Run as ``python _queue_writer.py QUEUE_PATH``; the parent kills it with SIGKILL.
"""

from __future__ import annotations

import hashlib
import sys

from busenergy.onboard.queue import DiskQueue


def payload(seq: int) -> bytes:
    """The payload of message ``seq`` (checkable after the crash)."""
    return hashlib.sha256(str(seq).encode()).digest() * (1 + seq % 7)


def main() -> None:
    queue = DiskQueue(sys.argv[1])
    seq = 0
    while True:
        queue.put("telemetry", "bus1", "boot-a", seq, payload(seq))
        sys.stdout.write(f"{seq}\n")
        sys.stdout.flush()
        seq += 1


if __name__ == "__main__":
    main()
