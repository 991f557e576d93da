"""The disk queue: durable across SIGKILL, newest first then backlog, bounded, checked."""

from __future__ import annotations

import logging
import os
import signal
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

from busenergy.onboard import DiskQueue, OnboardError
from busenergy.onboard.queue import ROW_OVERHEAD_BYTES

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
sys.path.insert(0, str(HERE))
from _queue_writer import payload  # noqa: E402


def put(q: DiskQueue, seq: int, size: int = 10) -> int:
    return q.put("telemetry", "bus1", "boot", seq, bytes([seq % 256]) * size)


def drain(q: DiskQueue, n: int | None = None) -> list[int]:
    """Send (next + ack) up to n messages; their seqs in delivery order."""
    out = []
    while n is None or len(out) < n:
        m = q.next()
        if m is None:
            break
        out.append(m.seq)
        q.ack(m.id)
    return out


def test_put_next_ack_and_reopen(tmp_path):
    path = tmp_path / "q.sqlite"
    with DiskQueue(path) as q:
        for k in range(3):
            put(q, k)
        m = q.next()
        assert m is not None and m.seq == 2  # newest first
        assert m.payload == bytes([2]) * 10 and m.boot_id == "boot" and m.kind == "telemetry"
    with DiskQueue(path) as q:  # nothing was acknowledged: all three are still there
        assert len(q) == 3
        assert q.journal_mode() == "wal"
        assert q.synchronous() == 2  # FULL
        assert drain(q) == [0, 1, 2]  # after a restart everything is backlog: oldest first


def test_newest_first_then_backlog_in_order_nothing_lost_or_doubled(tmp_path):
    with DiskQueue(tmp_path / "q.sqlite") as q:
        for k in range(6):  # the link is down: six messages wait
            put(q, k)
        assert drain(q, 2) == [5, 0]  # link back: the present, then the oldest backlog
        put(q, 6)  # produced meanwhile: sent as soon as it arrives
        assert drain(q, 2) == [6, 1]
        put(q, 7)
        put(q, 8)
        assert drain(q) == [8, 2, 3, 4, 7]
        sent = [5, 0, 6, 1, 8, 2, 3, 4, 7]
        assert sorted(sent) == list(range(9))  # exactly once each


def test_a_failed_send_is_retried_before_the_backlog(tmp_path):
    with DiskQueue(tmp_path / "q.sqlite") as q:
        for k in range(4):
            put(q, k)
        first = q.next()
        again = q.next()  # no ack (the send failed): the same message is offered again
        assert first is not None and again is not None and first.id == again.id


def test_rejected_message_moves_aside(tmp_path):
    with DiskQueue(tmp_path / "q.sqlite") as q:
        for k in range(3):
            put(q, k)
        m = q.next()
        assert m is not None
        q.reject(m.id, "cannot decode")
        assert drain(q) == [0, 1]  # the rest go on, oldest first
        assert q.stats().rejected == 1
        assert q.stats().messages == 0


def test_fifo_order(tmp_path):
    with DiskQueue(tmp_path / "q.sqlite", order="fifo") as q:
        for k in range(5):
            put(q, k)
        assert drain(q) == [0, 1, 2, 3, 4]
    with pytest.raises(ValueError, match="newest_first, fifo"):
        DiskQueue(tmp_path / "r.sqlite", order="lifo")


def test_same_identity_is_stored_once(tmp_path):
    with DiskQueue(tmp_path / "q.sqlite") as q:
        a = put(q, 1)
        b = put(q, 1)
        assert a == b and len(q) == 1
        assert q.put("predictions", "bus1", "boot", 1, b"x") != a  # another kind


def test_budget_drops_the_oldest_counted_and_logged(tmp_path, caplog):
    size = 100
    per = size + ROW_OVERHEAD_BYTES
    path = tmp_path / "q.sqlite"
    with DiskQueue(path, max_bytes=10 * per) as q, caplog.at_level(logging.WARNING):
        for k in range(25):
            put(q, k, size)
        st = q.stats()
        assert st.messages == 10 and st.bytes == 10 * per
        assert st.dropped == 15
        assert [m.seq for m in q.all()] == list(range(15, 25))  # the newest are kept
    assert "dropped the 1 oldest" in caplog.text
    with DiskQueue(path, max_bytes=10 * per) as q:
        assert q.dropped == 15  # persisted in the file
    with DiskQueue(tmp_path / "small.sqlite", max_bytes=2048) as q:
        with pytest.raises(OnboardError, match="exceeds the queue budget"):
            put(q, 1, 5000)


def test_file_size_stays_bounded(tmp_path):
    path = tmp_path / "q.sqlite"
    budget = 64 * 1024
    with DiskQueue(path, max_bytes=budget) as q:
        for k in range(600):  # 600 kB through a 64 kB budget
            put(q, k, 1000)
            if k % 3 == 0:
                drain(q, 1)
        st = q.stats()
        assert st.bytes <= budget and st.dropped > 300
    size = path.stat().st_size + sum(p.stat().st_size for p in tmp_path.glob("q.sqlite-*"))
    assert size < 3 * budget + 4 * 1024 * 1024  # budget + page slack + capped WAL


def test_corrupt_payload_is_never_sent(tmp_path, caplog):
    path = tmp_path / "q.sqlite"
    with DiskQueue(path) as q:
        put(q, 0)
        put(q, 1)
    db = sqlite3.connect(path)
    db.execute("UPDATE messages SET payload = X'00' WHERE seq = 1")
    db.commit()
    db.close()
    with DiskQueue(path) as q, caplog.at_level(logging.ERROR):
        assert drain(q) == [0]
        assert q.stats().corrupt == 1
    assert "failed its CRC" in caplog.text


def test_missing_folder_is_a_clear_error(tmp_path):
    with pytest.raises(OnboardError, match="does not exist; create it first"):
        DiskQueue(tmp_path / "nope" / "q.sqlite")


def test_every_put_survives_sigkill(tmp_path):
    """Power-loss stand-in: SIGKILL the writer mid-stream; every put that returned is there."""
    path = tmp_path / "q.sqlite"
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"))
    child = subprocess.Popen(
        [sys.executable, str(HERE / "_queue_writer.py"), str(path)],
        stdout=subprocess.PIPE,
        text=True,
        env=env,
    )
    assert child.stdout is not None
    confirmed = []
    try:
        for line in child.stdout:
            confirmed.append(int(line))
            if len(confirmed) >= 300:
                break
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait()
        child.stdout.close()
    assert child.returncode == -signal.SIGKILL
    with DiskQueue(path) as q:
        stored = {m.seq: m.payload for m in q.all()}
    assert len(confirmed) == 300
    for seq in confirmed:
        assert stored.get(seq) == payload(seq), seq  # present and intact
    # at most the one put in flight at the kill is there unconfirmed, nothing else
    assert set(stored) - set(confirmed) <= {confirmed[-1] + 1, confirmed[-1] + 2}
