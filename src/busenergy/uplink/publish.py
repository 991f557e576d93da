"""``busenergy publish``: telemetry files sent to a service as the buses would send them.

What is sent (CONTRACT.md "Live service"): per vehicle, one-second batches
(:func:`busenergy.wire.batches_from_table`) with a per-vehicle ``seq`` from 0 and one fresh
``boot_id`` for the run; all vehicles' batches interleaved in time order (of each batch's
first sample). A batch is due when its last sample was taken: at ``speed`` 1 at the
original pace relative to the first sample, at ``speed`` N N times faster, at ``speed`` 0
as fast as the receiver acknowledges.

How nothing is lost, and nothing overtakes:

- at most ``window`` batches are unacknowledged at a time (back-pressure: a slow service
  slows the publisher, and broker queues stay inside their limits). Over a broker (one
  connection, messages arrive in the order sent) a vehicle may have the whole window in
  flight; over HTTP (requests on several connections overtake each other, by seconds on a
  loaded machine, past the service's reorder wait) each vehicle has one batch in flight at
  a time and the window is shared by the vehicles;
- when a send fails (link down, no ack in time, service stopping), no new batch is sent
  until every batch in flight has settled; then the failed ones are sent again, oldest first,
  the first alone until one is acknowledged, after a pause that doubles from
  ``retry_wait_s`` to ``retry_max_s``. A batch that had arrived is answered ``duplicate``;
- when nothing at all is acknowledged for ``give_up_s``, or the service rejects a batch,
  :class:`PublishError` says what to check.

:func:`publish_items` is the loop, with the uplink, clock and sleep injected;
:func:`publish_files` reads files and runs it.
"""

from __future__ import annotations

import asyncio
import heapq
import math
import time
from collections import Counter, deque
from collections.abc import Awaitable, Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from busenergy.uplink.protocol import AckingUplink, UplinkError

if TYPE_CHECKING:
    from busenergy.telemetry import TelemetryTable

#: Values of ``--decimals``: ``exact`` sends the simulator's CSV bit for bit
#: (busenergy.wire.EXACT_DECIMALS), ``sensor`` at the sensors' resolution (DEFAULT_DECIMALS).
DECIMALS: tuple[str, ...] = ("exact", "sensor")


class PublishError(UplinkError):
    """Publishing cannot go on: the service is unreachable, silent or rejects a batch."""


@dataclass(frozen=True)
class PublishSettings:
    """How ``busenergy publish`` sends.

    Attributes
    ----------
    speed : float
        1 = real time, N = N times faster, 0 = as fast as the receiver acknowledges [1].
    window : int
        Batches sent and not yet acknowledged at most (per connection) [1].
    ack_timeout_s : float
        Time to wait for each acknowledgement [s].
    give_up_s : float
        With batches waiting, nothing acknowledged for this long = give up [s].
    retry_wait_s, retry_max_s : float
        First and longest pause before sending failed batches again [s].
    decimals : str
        ``exact`` or ``sensor`` (:data:`DECIMALS`).
    """

    speed: float = 1.0
    window: int = 16
    ack_timeout_s: float = 5.0
    give_up_s: float = 20.0
    retry_wait_s: float = 0.1
    retry_max_s: float = 2.0
    decimals: str = "exact"

    def __post_init__(self) -> None:
        if not (math.isfinite(self.speed) and self.speed >= 0.0):
            raise ValueError(
                f"speed must be >= 0 (1 real time, N faster, 0 as fast as possible), "
                f"got {self.speed}"
            )
        if not 1 <= self.window <= 1000:
            raise ValueError(f"window must be in 1..1000 batches, got {self.window}")
        if not (self.ack_timeout_s > 0 and self.give_up_s > 0):
            raise ValueError("ack_timeout_s and give_up_s must be > 0 s")
        if not 0 < self.retry_wait_s <= self.retry_max_s:
            raise ValueError("need 0 < retry_wait_s <= retry_max_s [s]")
        if self.decimals not in DECIMALS:
            raise ValueError(
                f"decimals must be one of {', '.join(DECIMALS)}, got {self.decimals!r}"
            )


@dataclass(frozen=True, slots=True)
class Item:
    """One encoded batch to send.

    Attributes
    ----------
    index : int
        Position in the send order (time order over all vehicles) [1].
    due_s : float
        Sample time of the batch's last sample: when the bus would send it [s].
    vehicle_id : str
        The bus.
    seq : int
        The batch's per-vehicle sequence number [1].
    payload : bytes
        ``busenergy.v1.TelemetryBatch`` bytes.
    n_samples : int
        Samples in the batch [1].
    """

    index: int
    due_s: float
    vehicle_id: str
    seq: int
    payload: bytes
    n_samples: int


@dataclass
class PublishResult:
    """What a publish run sent and what the service answered.

    Attributes
    ----------
    url : str
        Where it went.
    samples, batches : int
        Samples and batches acknowledged [1].
    vehicles : int
        Distinct vehicles sent [1].
    bytes_sent : int
        Payload bytes of the acknowledged batches (without retries) [bytes].
    outcomes : dict of str to int
        Acknowledged batches by the service's outcome (``accepted``, ``buffered``,
        ``duplicate``, ``late``) [1].
    late_samples : int
        Samples of batches answered ``late`` (set aside by the service) [1].
    retries : int
        Batches sent again after a failure [1].
    failures : int
        Failed sends (each then retried) [1].
    elapsed_s : float
        Wall time from the first send to the last ack [s].
    """

    url: str
    samples: int = 0
    batches: int = 0
    vehicles: int = 0
    bytes_sent: int = 0
    outcomes: dict[str, int] = field(default_factory=dict)
    late_samples: int = 0
    retries: int = 0
    failures: int = 0
    elapsed_s: float = 0.0

    @property
    def samples_per_s(self) -> float:
        """Acknowledged samples per wall-clock second [1/s]."""
        return self.samples / self.elapsed_s if self.elapsed_s > 0 else math.nan

    def summary(self) -> str:
        """One line for the terminal."""
        o = self.outcomes
        parts = [
            f"sent {self.samples:,} samples in {self.batches:,} batches of "
            f"{self.vehicles} vehicle{'s' if self.vehicles != 1 else ''} to {self.url} in "
            f"{self.elapsed_s:.1f} s ({self.samples_per_s:,.0f} samples/s, "
            f"{self.bytes_sent / max(self.batches, 1):.0f} B/batch)"
        ]
        parts.append(
            f"{o.get('duplicate', 0):,} duplicate, {o.get('late', 0):,} late, "
            f"{self.retries:,} resent"
        )
        return "; ".join(parts)


def table_items(table: TelemetryTable, decimals: str = "exact") -> Iterator[Item]:
    """A table's samples as encoded one-second batches, all vehicles in time order.

    Parameters
    ----------
    table : TelemetryTable
        Telemetry of any number of vehicles.
    decimals : str
        ``exact`` or ``sensor`` (:data:`DECIMALS`).

    Yields
    ------
    Item
        Batches merged over vehicles by their first sample's time (ties: by vehicle id),
        a fresh boot id for the whole run, encoded lazily.
    """
    from busenergy.wire import (
        DEFAULT_DECIMALS,
        EXACT_DECIMALS,
        batches_from_table,
        encode_batch,
        new_boot_id,
    )

    scales: Mapping[str, int] = EXACT_DECIMALS if decimals == "exact" else DEFAULT_DECIMALS
    per_vehicle = batches_from_table(table, new_boot_id())
    merged = heapq.merge(*per_vehicle.values(), key=lambda b: b.samples[0].time)
    for i, batch in enumerate(merged):
        yield Item(
            i,
            batch.samples[-1].time,
            batch.vehicle_id,
            batch.seq,
            encode_batch(batch, decimals=scales),
            len(batch.samples),
        )


async def publish_items(
    uplink: AckingUplink,
    items: Iterable[Item],
    settings: PublishSettings,
    progress: Callable[[int], None] | None = None,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], Awaitable[None]] = asyncio.sleep,
) -> PublishResult:
    """Send ``items`` in order through ``uplink`` with back-pressure and retries.

    Parameters
    ----------
    uplink : AckingUplink
        Where to send (its ``deliver`` gives the service's ack).
    items : iterable of Item
        The batches, in send order.
    settings : PublishSettings
        Pace, window, timeouts.
    progress : callable, optional
        Called with the number of samples acknowledged so far.
    clock, sleep : callable
        Monotonic clock [s] and sleep (injected in tests).

    Returns
    -------
    PublishResult
        Counts; every batch of ``items`` was acknowledged.

    Raises
    ------
    PublishError
        The service rejected a batch, or acknowledged nothing for ``settings.give_up_s``
        (the message names the URL, the last error and what to check).
    """
    result = PublishResult(url=uplink.url)
    outcomes: Counter[str] = Counter()
    vehicles: set[str] = set()
    fresh = iter(items)
    resend: deque[Item] = deque()
    failed: list[Item] = []
    inflight: dict[asyncio.Task[object], Item] = {}
    window = settings.window
    per_vehicle = window if getattr(uplink, "ordered", False) else 1
    busy: Counter[str] = Counter()  # batches in flight per vehicle
    speed = settings.speed
    probing = True  # one batch at a time until the first ack (at start, after a failure)
    retry_wait = settings.retry_wait_s
    last_error: UplinkError | None = None
    started = clock()
    last_ack = started
    first_due: float | None = None
    exhausted = False
    held: Item | None = None  # the next batch, waiting for its vehicle's batch in flight

    def harvest(done: Iterable[asyncio.Task[object]]) -> None:
        nonlocal probing, retry_wait, last_error, last_ack
        for task in done:
            item = inflight.pop(task)
            busy[item.vehicle_id] -= 1
            try:
                ack = task.result()
            except UplinkError as exc:
                if not exc.transient:
                    raise PublishError(
                        f"batch {item.seq} of {item.vehicle_id} not taken by {uplink.url}: {exc}",
                        transient=False,
                    ) from None
                result.failures += 1
                failed.append(item)
                last_error = exc
                continue
            outcome = getattr(ack, "outcome", "")
            if outcome == "rejected":
                raise PublishError(
                    f"{uplink.url} rejected batch {item.seq} of {item.vehicle_id}: "
                    f"{getattr(ack, 'error', '')}",
                    transient=False,
                )
            if not getattr(ack, "delivered", False):
                result.failures += 1
                failed.append(item)
                last_error = UplinkError(
                    f"{uplink.url} answered {outcome}: {getattr(ack, 'error', '')}"
                )
                continue
            outcomes[outcome] += 1
            result.batches += 1
            result.samples += item.n_samples
            result.bytes_sent += len(item.payload)
            if outcome == "late":
                result.late_samples += item.n_samples
            vehicles.add(item.vehicle_id)
            probing = False
            retry_wait = settings.retry_wait_s
            last_ack = clock()
        if progress is not None:
            progress(result.samples)

    def give_up() -> PublishError:
        text = f"nothing acknowledged by {uplink.url} for {settings.give_up_s:g} s"
        if last_error is not None:
            text += f": {last_error}"
        if last_error is None or "check" not in str(last_error):
            text += (
                "; check that busenergy serve is running and takes telemetry there (for a "
                "broker: started with --nats/--mqtt and that URL)"
            )
        return PublishError(text, transient=True)

    try:
        while True:
            if failed:
                if inflight:  # let every batch in flight settle before sending again
                    done, _ = await asyncio.wait(set(inflight))
                    harvest(done)
                    continue
                if clock() - last_ack > settings.give_up_s:
                    raise give_up()
                await sleep(retry_wait)
                retry_wait = min(2 * retry_wait, settings.retry_max_s)
                again = sorted(
                    [*failed, *resend, *([held] if held else [])], key=lambda it: it.index
                )
                held = None
                result.retries += len(failed)
                failed.clear()
                resend = deque(again)
                probing = True
                continue
            limit = 1 if probing else window
            if len(inflight) >= limit:
                done, _ = await asyncio.wait(set(inflight), return_when=asyncio.FIRST_COMPLETED)
                harvest(done)
                continue
            if held is not None:
                item, held = held, None
            elif resend:
                item = resend.popleft()
            elif not exhausted:
                nxt = next(fresh, None)
                if nxt is None:
                    exhausted = True
                    continue
                item = nxt
                if speed > 0:
                    if first_due is None:
                        first_due = item.due_s
                        started = clock()
                        last_ack = started
                    wait = started + (item.due_s - first_due) / speed - clock()
                    if wait > 0.001:
                        await sleep(wait)
            elif inflight:
                done, _ = await asyncio.wait(set(inflight), return_when=asyncio.FIRST_COMPLETED)
                harvest(done)
                continue
            else:
                break
            if busy[item.vehicle_id] >= per_vehicle:  # wait for the vehicle's batch in flight
                held = item
                done, _ = await asyncio.wait(set(inflight), return_when=asyncio.FIRST_COMPLETED)
                harvest(done)
                continue
            task: asyncio.Task[object] = asyncio.ensure_future(
                uplink.deliver("telemetry", item.vehicle_id, item.payload)
            )
            inflight[task] = item
            busy[item.vehicle_id] += 1
    finally:
        for task in inflight:
            task.cancel()
        if inflight:
            await asyncio.wait(set(inflight))
    result.elapsed_s = clock() - started
    result.outcomes = dict(outcomes)
    result.vehicles = len(vehicles)
    return result


async def publish_table(
    table: TelemetryTable,
    url: str,
    settings: PublishSettings,
    progress: Callable[[int], None] | None = None,
    uplink: AckingUplink | None = None,
) -> PublishResult:
    """Publish a table to ``url`` (or through ``uplink``), closing the uplink at the end."""
    from busenergy.uplink import open_uplink

    link = uplink or open_uplink(
        url, ack_timeout_s=settings.ack_timeout_s, max_in_flight=settings.window
    )
    try:
        return await publish_items(
            link, table_items(table, settings.decimals), settings, progress=progress
        )
    finally:
        await link.close()


def publish_files(
    paths: list[Path],
    url: str,
    settings: PublishSettings,
    progress: Callable[[int], None] | None = None,
) -> PublishResult:
    """Read telemetry files and publish them (a blocking call: runs its own event loop)."""
    from busenergy.telemetry import read_telemetry

    table = read_telemetry(paths)
    return asyncio.run(publish_table(table, url, settings, progress))
