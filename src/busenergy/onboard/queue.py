"""Store-and-forward queue on disk: survives power loss and link loss.

Why SQLite: one file, atomic commits, no server, in the standard library, and its WAL
mode with ``synchronous=FULL`` fsyncs the write-ahead log on every commit, so a message
is on the flash when :meth:`DiskQueue.put` returns; a process or power failure loses no
committed message and never leaves a half-written one (a torn write is rolled back at the
next open). An append-only file of length-prefixed records would be smaller, but would
need its own torn-tail recovery, compaction and index for "newest first"; SQLite has them.
``synchronous=NORMAL`` would be faster but may lose the last commits on power loss.

One row per message: (kind, vehicle_id, boot_id, seq, payload, CRC-32 of the payload,
created_at). Identity: ``(kind, vehicle_id, boot_id, seq)`` is unique; the agent draws a
new ``boot_id`` at each start and counts ``seq`` per kind within the boot.

Delivery order (:meth:`DiskQueue.next`), policy ``newest_first`` (the default): when a
message newer than every message acknowledged so far is waiting, it goes first (so the
dispatcher sees the present as soon as the link returns); otherwise the oldest waiting
message goes (the backlog, oldest first, in order). So after an outage the newest message
is sent, then the backlog from its oldest, with every message produced meanwhile sent as
soon as it arrives. Policy ``fifo`` always sends the oldest.

At-least-once: a message is deleted only by :meth:`DiskQueue.ack`, after the uplink
acknowledged it; a crash between the acknowledgement and the delete sends it again after
the restart. Receivers deduplicate: telemetry batches by ``(vehicle_id, boot_id, seq)``
(carried in the batch itself), predictions by ``(vehicle_id, trip, time)``, trips by
``(vehicle_id, trip)``, all of which the payloads carry.

Rejected: a message the receiver refuses for good (it cannot decode it: a non-transient
``UplinkError``) would block the queue if retried forever; :meth:`DiskQueue.reject` moves
it to a ``rejected`` table (the newest :data:`MAX_REJECTED_KEPT` are kept for inspection),
counts it and the sender goes on.

Bounded size: the payload bytes plus :data:`ROW_OVERHEAD_BYTES` per row are kept under
``max_bytes``. A put that would exceed it first deletes the oldest messages (the oldest
data is the least useful to a dispatcher), counts them in :attr:`DiskQueue.dropped`
(persisted in the file) and logs a warning. The file holds about ``max_bytes`` plus SQLite
page slack and a write-ahead log capped at :data:`WAL_LIMIT_BYTES`; freed pages are reused.
"""

from __future__ import annotations

import logging
import sqlite3
import threading
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType

from busenergy.onboard.uplink import OnboardError

log = logging.getLogger("busenergy.onboard")

#: Delivery policies of :meth:`DiskQueue.next`.
ORDERS: tuple[str, ...] = ("newest_first", "fifo")

#: Bytes counted per row besides its payload (identity, index entries) [bytes].
ROW_OVERHEAD_BYTES = 64

#: Default disk budget of the queue: about a day of 1 kB/s telemetry [bytes].
DEFAULT_MAX_BYTES = 64 * 1024 * 1024

#: Write-ahead log size SQLite truncates back to after a checkpoint [bytes].
WAL_LIMIT_BYTES = 4 * 1024 * 1024

_SCHEMA = """
CREATE TABLE IF NOT EXISTS messages (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    kind TEXT NOT NULL,
    vehicle_id TEXT NOT NULL,
    boot_id TEXT NOT NULL,
    seq INTEGER NOT NULL,
    payload BLOB NOT NULL,
    crc INTEGER NOT NULL,
    created_at REAL NOT NULL,
    UNIQUE (kind, vehicle_id, boot_id, seq)
);
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value INTEGER NOT NULL);
CREATE TABLE IF NOT EXISTS rejected (
    id INTEGER PRIMARY KEY,
    kind TEXT NOT NULL,
    vehicle_id TEXT NOT NULL,
    boot_id TEXT NOT NULL,
    seq INTEGER NOT NULL,
    payload BLOB NOT NULL,
    created_at REAL NOT NULL,
    rejected_at REAL NOT NULL,
    reason TEXT NOT NULL
);
"""

#: Rejected messages kept for inspection (the oldest beyond this are deleted) [1].
MAX_REJECTED_KEPT = 100


@dataclass(frozen=True)
class QueuedMessage:
    """One message waiting in the queue.

    Attributes
    ----------
    id : int
        Row id in this queue (increases with every put, never reused).
    kind, vehicle_id : str
        What and whose (see :data:`busenergy.onboard.uplink.KINDS`).
    boot_id : str
        The producing agent's boot.
    seq : int
        Sequence number within the boot and kind [1].
    payload : bytes
        The encoded message.
    created_at : float
        When it was put, on the queue's clock (UNIX epoch) [s].
    """

    id: int
    kind: str
    vehicle_id: str
    boot_id: str
    seq: int
    payload: bytes
    created_at: float


@dataclass(frozen=True)
class QueueStats:
    """The queue at a glance.

    Attributes
    ----------
    messages : int
        Messages waiting [1].
    bytes : int
        Their payload bytes plus the per-row overhead [bytes].
    dropped : int
        Messages deleted unsent because the budget was exceeded, over the file's life [1].
    corrupt : int
        Messages whose payload failed its CRC at read time (deleted, never sent) [1].
    rejected : int
        Messages the receiver refused for good, moved aside (see :meth:`DiskQueue.reject`),
        over the file's life [1].
    """

    messages: int
    bytes: int
    dropped: int
    corrupt: int
    rejected: int


class DiskQueue:
    """Durable message queue in one SQLite file (see the module docstring for the policy).

    Parameters
    ----------
    path : str or Path
        The queue file (created when missing; its folder must exist).
    max_bytes : int
        Disk budget: payload bytes plus ``ROW_OVERHEAD_BYTES`` per message [bytes].
    order : str
        ``newest_first`` or ``fifo``.
    clock : callable
        Returns the current time for ``created_at`` (UNIX epoch) [s].

    Methods are thread-safe (one lock around one connection), so the agent can call them
    from worker threads and keep its event loop free while SQLite waits for the fsync.
    """

    def __init__(
        self,
        path: str | Path,
        max_bytes: int = DEFAULT_MAX_BYTES,
        order: str = "newest_first",
        clock: Callable[[], float] = time.time,
    ) -> None:
        if order not in ORDERS:
            raise ValueError(f"unknown queue order {order!r}; use one of: {', '.join(ORDERS)}")
        if max_bytes < 1024:
            raise ValueError(f"max_bytes must be at least 1024, got {max_bytes}")
        self.path = Path(path)
        if not self.path.parent.is_dir():
            raise OnboardError(
                f"queue {self.path}: directory {self.path.parent} does not exist; "
                "create it first or give another --queue path"
            )
        self.max_bytes = int(max_bytes)
        self.order = order
        self._clock = clock
        self._lock = threading.Lock()
        try:
            self._db = sqlite3.connect(
                str(self.path), isolation_level=None, check_same_thread=False, timeout=30.0
            )
            mode = self._db.execute("PRAGMA journal_mode=WAL").fetchone()[0]
            if str(mode).lower() != "wal":
                raise OnboardError(
                    f"queue {self.path}: the file system refused SQLite's WAL mode "
                    f"(got {mode}); put the queue on a local disk"
                )
            self._db.execute("PRAGMA synchronous=FULL")
            self._db.execute(f"PRAGMA journal_size_limit={WAL_LIMIT_BYTES}")
            self._db.executescript(_SCHEMA)
            row = self._db.execute(
                "SELECT COUNT(*), COALESCE(SUM(LENGTH(payload)), 0), COALESCE(MAX(id), 0) "
                "FROM messages"
            ).fetchone()
        except sqlite3.DatabaseError as exc:
            raise OnboardError(
                f"queue {self.path} cannot be opened ({exc}); move the file aside to start "
                "an empty queue"
            ) from exc
        self._count = int(row[0])
        self._bytes = int(row[1]) + ROW_OVERHEAD_BYTES * self._count
        # everything already waiting at open is backlog; what this run puts is the present
        self._mark = int(row[2])
        self._closed = False

    # ------------------------------------------------------------------ context
    def __enter__(self) -> DiskQueue:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def close(self) -> None:
        """Close the file (idempotent)."""
        with self._lock:
            if not self._closed:
                self._db.close()
                self._closed = True

    def __len__(self) -> int:
        return self._count

    # ------------------------------------------------------------------ writing
    def put(
        self,
        kind: str,
        vehicle_id: str,
        boot_id: str,
        seq: int,
        payload: bytes,
        created_at: float | None = None,
    ) -> int:
        """Append a message; it is on disk when this returns. Returns its row id.

        Putting the same ``(kind, vehicle_id, boot_id, seq)`` again stores nothing and
        returns the waiting message's id (or 0 when it was already sent).
        """
        size = len(payload) + ROW_OVERHEAD_BYTES
        if size > self.max_bytes:
            raise OnboardError(
                f"a {kind} message of {len(payload)} bytes exceeds the queue budget of "
                f"{self.max_bytes} bytes; raise the budget"
            )
        now = self._clock() if created_at is None else created_at
        crc = zlib.crc32(payload)
        with self._lock:
            self._check_open()
            db = self._db
            db.execute("BEGIN IMMEDIATE")
            try:
                try:
                    cur = db.execute(
                        "INSERT INTO messages (kind, vehicle_id, boot_id, seq, payload, crc, "
                        "created_at) VALUES (?, ?, ?, ?, ?, ?, ?)",
                        (kind, vehicle_id, boot_id, seq, payload, crc, now),
                    )
                except sqlite3.IntegrityError:
                    db.execute("ROLLBACK")
                    row = db.execute(
                        "SELECT id FROM messages WHERE kind=? AND vehicle_id=? AND boot_id=? "
                        "AND seq=?",
                        (kind, vehicle_id, boot_id, seq),
                    ).fetchone()
                    return int(row[0]) if row else 0
                new_id = int(cur.lastrowid or 0)
                dropped, freed = self._evict(size, new_id)
                db.execute("COMMIT")
            except BaseException:
                if db.in_transaction:
                    db.execute("ROLLBACK")
                raise
            self._count += 1 - dropped
            self._bytes += size - freed
        if dropped:
            log.warning(
                "queue %s over its budget of %d bytes: dropped the %d oldest messages "
                "(%d dropped in all)",
                self.path,
                self.max_bytes,
                dropped,
                self.dropped,
            )
        return new_id

    def _evict(self, size: int, keep_id: int) -> tuple[int, int]:
        """Delete oldest messages (inside the caller's transaction) until ``size`` more fits."""
        excess = self._bytes + size - self.max_bytes
        if excess <= 0:
            return 0, 0
        ids: list[int] = []
        freed = 0
        for row_id, length in self._db.execute(
            "SELECT id, LENGTH(payload) FROM messages WHERE id != ? ORDER BY id", (keep_id,)
        ):
            ids.append(int(row_id))
            freed += int(length) + ROW_OVERHEAD_BYTES
            if freed >= excess:
                break
        self._db.executemany("DELETE FROM messages WHERE id = ?", [(i,) for i in ids])
        self._add_meta("dropped", len(ids))
        return len(ids), freed

    def _add_meta(self, key: str, n: int) -> None:
        self._db.execute(
            "INSERT INTO meta (key, value) VALUES (?, ?) "
            "ON CONFLICT(key) DO UPDATE SET value = value + excluded.value",
            (key, n),
        )

    # ------------------------------------------------------------------ reading
    def next(self) -> QueuedMessage | None:
        """The message to send next under the queue's order, or None when empty.

        It stays in the queue until :meth:`ack`. A message whose payload fails its CRC is
        deleted, counted in :attr:`QueueStats.corrupt`, logged, and skipped.
        """
        while True:
            with self._lock:
                self._check_open()
                db = self._db
                row = None
                if self.order == "newest_first":
                    row = db.execute(
                        "SELECT id, kind, vehicle_id, boot_id, seq, payload, crc, created_at "
                        "FROM messages WHERE id > ? ORDER BY id DESC LIMIT 1",
                        (self._mark,),
                    ).fetchone()
                if row is None:
                    row = db.execute(
                        "SELECT id, kind, vehicle_id, boot_id, seq, payload, crc, created_at "
                        "FROM messages ORDER BY id LIMIT 1"
                    ).fetchone()
                if row is None:
                    return None
                payload = bytes(row[5])
                if zlib.crc32(payload) == int(row[6]):
                    return QueuedMessage(
                        int(row[0]), row[1], row[2], row[3], int(row[4]), payload, float(row[7])
                    )
                db.execute("BEGIN IMMEDIATE")
                db.execute("DELETE FROM messages WHERE id = ?", (row[0],))
                self._add_meta("corrupt", 1)
                db.execute("COMMIT")
                self._count -= 1
                self._bytes -= len(payload) + ROW_OVERHEAD_BYTES
            log.error("queue %s: message %s failed its CRC; deleted unsent", self.path, row[0])

    def ack(self, message_id: int) -> None:
        """The uplink acknowledged this message: delete it (durably)."""
        with self._lock:
            self._check_open()
            db = self._db
            db.execute("BEGIN IMMEDIATE")
            row = db.execute(
                "SELECT LENGTH(payload) FROM messages WHERE id = ?", (message_id,)
            ).fetchone()
            if row is None:
                db.execute("COMMIT")
                return
            db.execute("DELETE FROM messages WHERE id = ?", (message_id,))
            db.execute("COMMIT")
            self._count -= 1
            self._bytes -= int(row[0]) + ROW_OVERHEAD_BYTES
            if message_id > self._mark:
                self._mark = message_id

    def reject(self, message_id: int, reason: str) -> None:
        """The receiver refused this message for good: move it out of the queue (durably)."""
        with self._lock:
            self._check_open()
            db = self._db
            db.execute("BEGIN IMMEDIATE")
            row = db.execute(
                "SELECT LENGTH(payload) FROM messages WHERE id = ?", (message_id,)
            ).fetchone()
            if row is None:
                db.execute("COMMIT")
                return
            db.execute(
                "INSERT INTO rejected (id, kind, vehicle_id, boot_id, seq, payload, created_at, "
                "rejected_at, reason) SELECT id, kind, vehicle_id, boot_id, seq, payload, "
                "created_at, ?, ? FROM messages WHERE id = ?",
                (self._clock(), reason, message_id),
            )
            db.execute("DELETE FROM messages WHERE id = ?", (message_id,))
            db.execute(
                "DELETE FROM rejected WHERE id NOT IN "
                "(SELECT id FROM rejected ORDER BY id DESC LIMIT ?)",
                (MAX_REJECTED_KEPT,),
            )
            self._add_meta("rejected", 1)
            db.execute("COMMIT")
            self._count -= 1
            self._bytes -= int(row[0]) + ROW_OVERHEAD_BYTES
            if message_id > self._mark:
                self._mark = message_id
        log.error(
            "queue %s: message %d rejected by the receiver (%s)", self.path, message_id, reason
        )

    def all(self) -> list[QueuedMessage]:
        """Every waiting message, oldest first (inspection and tests)."""
        with self._lock:
            self._check_open()
            rows = self._db.execute(
                "SELECT id, kind, vehicle_id, boot_id, seq, payload, crc, created_at "
                "FROM messages ORDER BY id"
            ).fetchall()
        return [
            QueuedMessage(int(r[0]), r[1], r[2], r[3], int(r[4]), bytes(r[5]), float(r[7]))
            for r in rows
        ]

    @property
    def dropped(self) -> int:
        """Messages dropped over budget, over the file's life [1]."""
        with self._lock:
            self._check_open()
            return self._meta("dropped")

    def _meta(self, key: str) -> int:
        row = self._db.execute("SELECT value FROM meta WHERE key = ?", (key,)).fetchone()
        return int(row[0]) if row else 0

    def stats(self) -> QueueStats:
        """Waiting messages and bytes, and the life-time drop counts."""
        with self._lock:
            self._check_open()
            return QueueStats(
                self._count,
                self._bytes,
                self._meta("dropped"),
                self._meta("corrupt"),
                self._meta("rejected"),
            )

    def journal_mode(self) -> str:
        """SQLite's journal mode of the file (``wal``)."""
        with self._lock:
            self._check_open()
            return str(self._db.execute("PRAGMA journal_mode").fetchone()[0])

    def synchronous(self) -> int:
        """SQLite's synchronous level of the connection (2 = FULL)."""
        with self._lock:
            self._check_open()
            return int(self._db.execute("PRAGMA synchronous").fetchone()[0])

    def _check_open(self) -> None:
        if self._closed:
            raise OnboardError(f"queue {self.path} is closed")
