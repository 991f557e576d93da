"""One worker of a group: leases partitions, consumes them, checkpoints, acks after.

How the group shares the fleet (names in :mod:`busenergy.service.cluster.settings`):

- **partitions.** The NATS server maps each publish on ``busenergy.telemetry.<vehicle>``
  to ``busenergy.telemetry.<vehicle>.<n>`` (``n``: its stable hash partition of the
  vehicle id), so one vehicle's messages are in one partition, in stream order.
- **leases.** Every ``renew_s`` a worker puts its heartbeat ``w.<id>`` in the lease bucket
  (entries expire after ``lease_s``), reads the live workers, and computes the fair share:
  partition ``n`` belongs to the ``n mod k``-th of the ``k`` workers by name. It renews its
  leases ``p.<n>`` with compare-and-set on their revision (a lost lease is dropped at
  once), releases the partitions that are no longer its share and claims its share's free
  ones with create-if-absent. So no partition is owned twice: a claim succeeds only on an
  absent (released or expired) lease.
- **consuming.** The owner of partition ``n`` reads the ack floor of the partition's
  previous consumers, deletes them (fencing off a former owner still alive), creates a
  new durable consumer starting after that floor and pulls from it.
- **checkpoints and acks.** A vehicle's first message restores its checkpoint (engine
  snapshot, ingest order, stream sequence covered); messages up to that sequence are
  acked and skipped. A message is acked only once a checkpoint covers it: after
  ``checkpoint_every`` of the vehicle's messages, or when its oldest unacked message is
  ``checkpoint_s`` old, the vehicle is checkpointed (only while its reorder buffer is
  empty) and then its messages are acked.
- **store failures.** A trip that cannot be stored leaves its engine untrustworthy: the
  worker drops the partition's vehicles, waits until the store answers, and starts the
  partition again from the checkpoints (the trips are then stored; the store's unique
  (vehicle, departure) key stores none twice, and a trip seen again updates no profile).
- **drain.** On SIGTERM the worker stops pulling, checkpoints every vehicle, acks, and
  deletes its leases and heartbeat: the others take over at their next renewal.
- **the fleet's events.** Each worker publishes its predictions, trip events and alerts
  also on ``<prefix>.cluster.<group>.events.<worker>.<kind>`` and, while its event hub
  has subscribers (``/api/stream`` clients), puts the other workers' ones into it: every
  worker's ``/api/stream`` shows the whole fleet.
- **profile updates.** An update made by one worker is told to the others on
  ``<prefix>.cluster.<group>.profiles`` (core NATS). A worker that may have missed such a
  message (its connection broke, or the subscription was dropped as slow) forgets every
  cached profile before it takes in its next message, and a cached profile older than
  ``profile_max_age_s`` is read again: a trip starting after an update uses it.
- **mapping check.** At start the worker publishes probes (:func:`probe_ids`) into the
  stream, reads back the partition the server gave each, and deletes them: a server
  mapping to another number of partitions than ``--partitions`` (or none) stops the start.
- **dead letters once.** A message the ingest guard refuses is put in the dead-letter
  bucket by its stream sequence before its dead letter is sent: when it is delivered
  again (to a new owner after a takeover, say), it is terminated without a second letter.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import os
import socket
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from busenergy.errors import BusEnergyError
from busenergy.service.cluster.checkpoint import (
    Checkpoint,
    CheckpointError,
    decode_lookup,
    encode_lookup,
    sequencer_from_state,
    sequencer_state,
)
from busenergy.service.cluster.service import ClusterService, status_to_json
from busenergy.service.cluster.settings import (
    PROBE_IDS,
    PROBE_PREFIX,
    ClusterSettings,
    probe_ids,
    server_partition,
    vehicle_key,
)
from busenergy.service.security import IngestGuard, attach_guard
from busenergy.service.transports._common import (
    Outbox,
    TransportStats,
    dead_letter_sink,
    encode_predictions,
    encode_trip,
    ingest_message,
)
from busenergy.service.transports.nats import check_nats_url
from busenergy.uplink.auth import NO_AUTH, BrokerAuth, redact_url
from busenergy.uplink.protocol import REJECTED

if TYPE_CHECKING:
    from nats.aio.client import Client
    from nats.aio.msg import Msg
    from nats.js.client import JetStreamContext
    from nats.js.kv import KeyValue

    from busenergy.planning.alerts import Alert
    from busenergy.records import Prediction, TripSummary
    from busenergy.service.core import FleetService
    from busenergy.service.security import DeadLetter

log = logging.getLogger("busenergy.service.cluster")


class _StoreDown(Exception):
    """A vehicle of the partition met a store failure."""


class _Reopen(Exception):
    """Deliveries were lost in flight (a gap in the consumer sequence): start the partition
    again from its checkpoints."""


class _Fenced(Exception):
    """The partition's consumer was deleted: another worker owns it now."""


@dataclass
class WorkerStats:
    """Counters of one worker since it started (``/metrics``, ``/healthz``).

    Attributes
    ----------
    messages : int
        Messages pulled [1].
    redeliveries : int
        Of those, delivered more than once by JetStream [1].
    replay_skipped : int
        Messages skipped as covered by a checkpoint already [1].
    checkpoints : int
        Checkpoints written [1].
    checkpoint_bytes : int
        Bytes of the last checkpoint written [bytes].
    checkpoint_failures : int
        Checkpoints that could not be written [1].
    restores : int
        Vehicles restored from a checkpoint [1].
    bad_checkpoints : int
        Checkpoints that could not be restored (the vehicle started anew) [1].
    claims, releases, lost : int
        Partitions claimed, released and lost (lease taken over) [1].
    restarts : int
        Partitions restarted from their checkpoints after a store failure [1].
    dead_letters : int
        Messages of the stream refused by the ingest guard (malformed, too large, a batch
        of another vehicle than its subject's, implausible): sent to the dead letters and
        terminated (``AckTerm``, never redelivered) [1].
    dead_letters_again : int
        Refused messages delivered again (e.g. to this worker after a takeover) whose dead
        letter was sent already: terminated without a second letter [1].
    remote_events : int
        Stream events (predictions, trip events, alerts) of the other workers put into
        this worker's event hub [1].
    bad_events : int
        Messages on the group's events subject that could not be read [1].
    profile_resets : int
        Times the whole profile cache was forgotten (a reconnect, a dropped message) [1].
    """

    messages: int = 0
    redeliveries: int = 0
    replay_skipped: int = 0
    checkpoints: int = 0
    checkpoint_bytes: int = 0
    checkpoint_failures: int = 0
    restores: int = 0
    bad_checkpoints: int = 0
    claims: int = 0
    releases: int = 0
    lost: int = 0
    restarts: int = 0
    dead_letters: int = 0
    dead_letters_again: int = 0
    remote_events: int = 0
    bad_events: int = 0
    profile_resets: int = 0


class _Owned:
    """Bookkeeping of one vehicle of an owned partition."""

    __slots__ = ("vehicle_id", "key", "covered", "last_seq", "pending", "oldest", "ckpt_at")

    def __init__(self, vehicle_id: str, now: float) -> None:
        self.vehicle_id = vehicle_id
        self.key = vehicle_key(vehicle_id)
        self.covered = 0  # stream seq the checkpoint covers
        self.last_seq = 0  # highest stream seq of the vehicle taken in
        self.pending: list[Msg] = []  # taken in, not yet covered by a checkpoint
        self.oldest = math.nan  # arrival of the oldest pending message [s]
        self.ckpt_at = now


@dataclass
class _Partition:
    n: int
    rev: int
    vehicles: dict[str, _Owned] = field(default_factory=dict)
    task: asyncio.Task[None] | None = None
    stopping: asyncio.Event = field(default_factory=asyncio.Event)
    consumer: str = ""
    generation: int = 0
    lag: int = 0
    waiting_store: bool = False
    renewed_at: float = 0.0
    delivered: int = 0


class ClusterWorker:
    """The group side of one ``busenergy serve --nats URL --group NAME`` process.

    Parameters
    ----------
    url : str
        The NATS server (``nats://HOST:PORT``).
    settings : ClusterSettings
        Group name, partitions, leases, checkpoints, subject prefix.
    clock : callable, optional
        Wall clock [s].
    auth : BrokerAuth
        The worker's NATS credentials and TLS (``--nats-creds``, ``--nats-user`` /
        ``--nats-password``, ``tls://`` and ``--broker-ca``; :mod:`busenergy.uplink.auth`).
    guard : IngestGuard, optional
        Size and plausibility limits and dead letters, shared with the service's other
        transports. Its rate limits do not apply here: a message in the stream is stored
        already, and a takeover replays a partition in a burst (limit the rate of a bus
        with its NATS account instead).
    """

    transport = "jetstream"

    def __init__(
        self,
        url: str,
        settings: ClusterSettings,
        clock: Callable[[], float] = time.time,
        *,
        auth: BrokerAuth = NO_AUTH,
        guard: IngestGuard | None = None,
    ) -> None:
        from dataclasses import replace

        from busenergy.security.accounts import service_inbox
        from busenergy.uplink.auth import DEFAULT_INBOX

        self._url = check_nats_url(url)
        self.url = redact_url(url)  # in logs and /healthz
        # its own inbox, the one busenergy security nats-config --jetstream lets it read
        self.auth = auth if auth.nats_inbox != DEFAULT_INBOX else auth.with_inbox(service_inbox())
        self.guard = guard if guard is not None else IngestGuard()
        # the shared guard's counters and sinks, without its rate limits (see above)
        self._screen = IngestGuard(
            replace(self.guard.limits, rate_samples_s=0.0, rate_batches_s=0.0)
        )
        self._screen.counts = self.guard.counts
        # the letters of the message being handled: sent once the dead-letter bucket says
        # they were not sent before (_handle)
        self._letters: list[DeadLetter] = []
        self._screen.sinks = [self._letters.append]
        self.settings = settings
        self.worker_id = settings.worker_id or f"{socket.gethostname()[:20]}-{os.getpid()}"
        self.worker_id = "".join(c if c.isalnum() or c in "-_" else "-" for c in self.worker_id)
        self.clock = clock
        self.stats = WorkerStats()
        self.tstats = TransportStats()
        self.service: ClusterService | None = None
        self.parts: dict[int, _Partition] = {}
        self.members: list[str] = []
        self.target: set[int] = set()
        self.unmapped = 0
        self._short_since = math.nan
        self._nc: Client | None = None
        self._js: JetStreamContext | None = None
        self._leases: KeyValue | None = None
        self._ckpts: KeyValue | None = None
        self._profiles: KeyValue | None = None
        self._lookups: dict[str, Any] = {}  # digest -> ProfileLookup, uploaded or fetched
        self._states: KeyValue | None = None
        self._dead: KeyValue | None = None
        self._events_sub: Any = None  # the group's events, while the hub has subscribers
        self._on_event: Callable[[Msg], Any] | None = None
        self._reset_at = 0  # connection breaks seen when the profile cache was last reset
        self._breaks = 0  # connection breaks and dropped subscriptions so far
        self._tasks: list[asyncio.Task[None]] = []
        self._published: dict[str, float] = {}
        self._rewatch = asyncio.Event()
        self._outbox = Outbox("jetstream", self.tstats, 20_000, errors=(OSError, ConnectionError))
        self._sink = dead_letter_sink(
            "jetstream", self._outbox, lambda reason: f"{settings.prefix}.deadletter.{reason}", 0
        )
        self._stopping = False
        # (wall time, seconds from the stream's timestamp to processing) of recent messages
        self._latency: deque[tuple[float, float]] = deque(maxlen=100_000)

    # ------------------------------------------------------------------ start / stop
    @property
    def connected(self) -> bool:
        """Whether the NATS connection is up."""
        return self._nc is not None and self._nc.is_connected

    async def start(self, service: FleetService) -> None:
        """Connect, create the stream and buckets when missing, start leasing.

        Raises
        ------
        UplinkError
            When no NATS server answers at ``url``.
        """
        import nats

        from busenergy.uplink.protocol import UplinkError

        if not isinstance(service, ClusterService):
            raise TypeError("a ClusterWorker needs a ClusterService")
        self.service = service
        service.cluster_health = self.health

        async def on_disconnect() -> None:
            self._breaks += 1  # profile messages may be lost from now on
            if not self._stopping:
                self.tstats.disconnects += 1
                log.warning("cluster: disconnected from %s; reconnecting", self.url)

        async def on_reconnect() -> None:
            self._breaks += 1
            self.tstats.reconnects += 1
            self._rewatch.set()
            log.info("cluster: reconnected to %s", self.url)

        async def on_error(exc: Exception) -> None:
            text = str(exc or type(exc).__name__)
            if isinstance(exc, nats.errors.SlowConsumerError):
                self._breaks += 1  # a dropped message may have been a profile update
                log.warning("cluster: nats %s: %s", self.url, text)
            elif "permissions violation" in text.lower():  # the account lacks a permission
                log.error(
                    "cluster: nats %s: %s (the worker's NATS user needs it; see busenergy "
                    "security nats-config --jetstream)",
                    self.url,
                    text,
                )
            else:
                log.debug("cluster: nats %s: %s", self.url, text)

        try:
            # bounded: nats-py retries a failed TLS handshake or authorisation without end
            self._nc = await asyncio.wait_for(
                nats.connect(
                    self._url,
                    name=f"busenergy-{self.settings.group}-{self.worker_id}",
                    connect_timeout=2.0,
                    reconnect_time_wait=0.5,
                    max_reconnect_attempts=3,
                    disconnected_cb=on_disconnect,
                    reconnected_cb=on_reconnect,
                    error_cb=on_error,
                    **self.auth.nats_options(self._url),
                ),
                12.0,
            )
        except (TimeoutError, OSError, nats.errors.Error) as exc:
            raise UplinkError(
                f"cannot connect to NATS at {self.url} ({exc or type(exc).__name__}); "
                "check that nats-server runs there with JetStream (-js), and the credentials "
                "(--nats-creds / --nats-user / --nats-password)"
            ) from None
        self._nc.options["max_reconnect_attempts"] = -1
        self._js = self._nc.jetstream(timeout=5.0)
        await self._ensure()
        try:
            await self._check_partitions()
        except BaseException:
            self._stopping = True
            await self._nc.close()
            self._nc = None
            raise
        await self._share_profile_updates(service)
        await self._share_events(service)
        self._outbox.start(self._publish_output)
        attach_guard(service, self.guard)
        self.guard.sinks.append(self._sink)
        service.listeners.append(self)
        from busenergy.service.metrics import register_cluster

        register_cluster(service.metrics, self)
        self._tasks = [
            asyncio.create_task(self._lease_loop(), name="leases"),
            asyncio.create_task(self._state_loop(), name="states"),
            asyncio.create_task(self._watch_loop(), name="watch"),
            asyncio.create_task(self._fan_in_loop(), name="fan-in"),
        ]
        log.info(
            "cluster: worker %s of group %s on %s: %d partitions, lease %.1f s, checkpoint "
            "every %d messages or %.1f s",
            self.worker_id,
            self.settings.group,
            self.url,
            self.settings.partitions,
            self.settings.lease_s,
            self.settings.checkpoint_every,
            self.settings.checkpoint_s,
        )

    async def _share_profile_updates(self, service: ClusterService) -> None:
        """Profile updates made here invalidate the other workers' caches, and theirs ours
        (core NATS on ``<prefix>.cluster.<group>.profiles``)."""
        nc = self._nc
        assert nc is not None
        subject = self.settings.profiles_subject
        me = self.worker_id.encode()
        service.profiles.max_age_s = self.settings.profile_max_age_s

        async def on_msg(msg: Msg) -> None:
            worker, _, route = msg.data.partition(b" ")
            if worker != me:
                service.profiles.remote_invalidate(route.decode())

        await nc.subscribe(subject, cb=on_msg)
        loop = asyncio.get_running_loop()
        pending: set[asyncio.Task[None]] = set()

        def tell(route_id: str) -> None:
            if self._nc is not None:
                task = loop.create_task(self._nc.publish(subject, me + b" " + route_id.encode()))
                pending.add(task)
                task.add_done_callback(pending.discard)

        service.profiles.on_update = tell

    async def _share_events(self, service: ClusterService) -> None:
        """The other workers' stream events into this worker's hub (``/api/stream`` of
        any worker shows the whole fleet), while the hub has subscribers: taking in the
        whole fleet's events costs about 1.5 times encoding them (benchmarks/bench_fanin.py),
        paid only by the workers that serve a stream."""
        from busenergy.wire import WireError, decode_prediction_batch

        nc = self._nc
        assert nc is not None
        hub = service.hub
        me = self.worker_id

        async def on_msg(msg: Msg) -> None:
            tokens = msg.subject.split(".")
            if len(tokens) < 2 or tokens[-2] == me:
                return
            kind = tokens[-1]
            try:
                if kind == "alert":
                    hub.publish("alert", _alert_from_json(msg.data))
                    self.stats.remote_events += 1
                    return
                preds, trips = decode_prediction_batch(msg.data)
            except (WireError, ValueError, KeyError, TypeError) as exc:
                self.stats.bad_events += 1
                log.warning("cluster: unreadable event on %s: %s", msg.subject, exc)
                return
            hub.publish_many("prediction", preds)
            hub.publish_many("trip", trips)
            self.stats.remote_events += len(preds) + len(trips)

        self._on_event = on_msg
        await self._tune_fan_in()

    async def _tune_fan_in(self) -> None:
        """Subscribe to the group's events while the hub has subscribers, else not."""
        service, nc = self.service, self._nc
        if service is None or nc is None or self._on_event is None:
            return
        want = bool(service.hub.subscriptions)
        if want and self._events_sub is None:
            self._events_sub = await nc.subscribe(
                f"{self.settings.events_subject}.*.*", cb=self._on_event
            )
        elif not want and self._events_sub is not None:
            sub, self._events_sub = self._events_sub, None
            with contextlib.suppress(Exception):
                await sub.unsubscribe()

    async def _fan_in_loop(self) -> None:
        while True:
            await asyncio.sleep(0.25)
            try:
                await self._tune_fan_in()
            except asyncio.CancelledError:
                raise
            except Exception as exc:  # NATS away: the next round
                log.debug("cluster: events subscription: %s", exc)

    async def _check_partitions(self) -> None:
        """Refuse to start when the NATS server maps the telemetry to another number of
        partitions than ``--partitions``, or does not map it.

        Publishes :func:`probe_ids` into the stream, reads each one's stored subject back
        (its partition token) and deletes it. When the probes cannot be published (an
        account of an older ``busenergy security nats-config``), says so and goes on.

        Raises
        ------
        InputError
            On a mismatch, saying what to change.
        """
        from busenergy.errors import InputError

        s = self.settings
        seen = await self._probe(probe_ids(s.partitions))
        if seen is None:
            return
        problem = mapping_problem(s.partitions, s.prefix, seen)
        if problem and "does not map" not in problem:  # every probe, to name the count
            seen = await self._probe([f"{PROBE_PREFIX}{k}" for k in range(PROBE_IDS)]) or seen
            problem = mapping_problem(s.partitions, s.prefix, seen)
        if problem:
            raise InputError(problem)
        log.info("cluster: the server maps %s to %d partitions", s.stream_subjects, s.partitions)

    async def _probe(self, ids: list[str]) -> dict[str, str] | None:
        """Probe id -> the subject the stream stored its probe under (None: not possible)."""
        js = self._js
        assert js is not None
        s = self.settings
        seen: dict[str, str] = {}
        stamp = f"{self.worker_id}/{time.time_ns()}"
        for vid in ids:
            try:
                ack = await js.publish(
                    s.probe_subject(vid),
                    b"",
                    timeout=2.0,
                    headers={"Nats-Msg-Id": f"{vid}/{stamp}"},
                )
            except Exception as exc:  # a permission missing, most likely
                self._unchecked(exc)
                return None
            try:
                stored = await js.get_msg(s.stream, ack.seq)
            except Exception as exc:
                self._unchecked(exc)
                return None
            finally:
                with contextlib.suppress(Exception):
                    await js.delete_msg(s.stream, ack.seq)
            seen[vid] = str(stored.subject or "")
        return seen

    def _unchecked(self, exc: BaseException) -> None:
        s = self.settings
        log.warning(
            "cluster: the server's partition mapping could not be checked (%s); make sure "
            "it has %d partitions (the account busenergy security nats-config --jetstream "
            "--partitions %d writes allows the check)",
            exc or type(exc).__name__,
            s.partitions,
            s.partitions,
        )

    async def _ensure(self) -> None:
        from nats.js import api
        from nats.js.errors import BadRequestError, BucketNotFoundError, NotFoundError

        js = self._js
        assert js is not None
        s = self.settings
        try:
            await js.stream_info(s.stream)
        except NotFoundError:
            try:
                await js.add_stream(
                    api.StreamConfig(
                        name=s.stream,
                        subjects=[s.stream_subjects],
                        storage=api.StorageType.FILE,
                        retention=api.RetentionPolicy.LIMITS,
                        max_age=s.max_age_s,
                        duplicate_window=s.duplicate_window_s,
                    )
                )
                log.info("cluster: created stream %s over %s", s.stream, s.stream_subjects)
            except BadRequestError:  # another worker created it meanwhile
                await js.stream_info(s.stream)

        async def bucket(name: str, ttl: float | None) -> KeyValue:
            try:
                return await js.key_value(name)
            except (BucketNotFoundError, NotFoundError):
                try:
                    return await js.create_key_value(
                        bucket=name, history=1, ttl=ttl, storage=api.StorageType.FILE
                    )
                except BadRequestError:
                    return await js.key_value(name)

        self._leases = await bucket(s.lease_bucket, s.lease_s)
        self._ckpts = await bucket(s.checkpoint_bucket, None)
        self._profiles = await bucket(s.profile_bucket, None)
        self._states = await bucket(s.vehicles_bucket, 86400.0)
        try:
            self._dead = await bucket(s.dead_bucket, s.max_age_s)
        except Exception as exc:  # an account of an older nats-config: letters may repeat
            log.error(
                "cluster: no dead-letter bucket %s (%s): a refused message delivered again "
                "gets a second dead letter; write the accounts again (busenergy security "
                "nats-config --jetstream)",
                s.dead_bucket,
                exc or type(exc).__name__,
            )
            self._dead = None

    async def stop(self) -> None:
        """Drain: stop pulling, checkpoint and ack every vehicle, release leases, close."""
        if self._nc is None:
            return
        self._stopping = True
        lease_task = self._tasks[0] if self._tasks else None
        if lease_task is not None:
            lease_task.cancel()
            await asyncio.gather(lease_task, return_exceptions=True)
        for n in sorted(self.parts):
            try:
                await self._release(n)
            except Exception as exc:  # the lease expires on its own
                log.warning("cluster: partition %d not released cleanly: %s", n, exc)
        try:
            await self._publish_states()
            assert self._leases is not None
            await self._leases.delete(f"w.{self.worker_id}")
        except Exception as exc:  # best effort: the heartbeat expires on its own
            log.debug("cluster: heartbeat not deleted: %s", exc)
        for task in self._tasks[1:]:
            task.cancel()
        await asyncio.gather(*self._tasks[1:], return_exceptions=True)
        service = self.service
        if service is not None and self in service.listeners:
            service.listeners.remove(self)
        if self._sink in self.guard.sinks:
            self.guard.sinks.remove(self._sink)
        await self._outbox.stop()
        nc, self._nc = self._nc, None
        try:
            await asyncio.wait_for(nc.flush(), 2.0)
        except Exception as exc:  # the close goes on
            log.debug("cluster: final flush failed: %s", exc)
        await nc.close()
        log.info(
            "cluster: worker %s stopped (%s)",
            self.worker_id,
            ", ".join(f"{k}={v}" for k, v in self.stats.__dict__.items()),
        )

    # ------------------------------------------------------------------ outputs
    def on_predictions(self, vehicle_id: str, predictions: list[Prediction]) -> None:
        """Queue a PredictionBatch on ``<prefix>.predictions.<vehicle_id>`` (as the NATS
        transport does; a replay after a takeover publishes its predictions again)."""
        subject = f"{self.settings.prefix}.predictions.{vehicle_id}"
        payload = encode_predictions(predictions)
        self._outbox.put(subject, payload)
        self._outbox.put(f"{self.settings.events_subject}.{self.worker_id}.prediction", payload)

    def on_trip(self, summary: TripSummary) -> None:
        """Queue the trip event on ``<prefix>.trips.<vehicle_id>``."""
        subject = f"{self.settings.prefix}.trips.{summary.vehicle_id}"
        payload = encode_trip(summary)
        self._outbox.put(subject, payload)
        self._outbox.put(f"{self.settings.events_subject}.{self.worker_id}.trip", payload)

    def on_alert(self, alert: Alert) -> None:
        """Queue a re-scheduling alert (JSON) on ``<prefix>.alerts.<vehicle_id>``."""
        from busenergy.service.transports._common import encode_alert

        payload = encode_alert(alert)
        self._outbox.put(f"{self.settings.prefix}.alerts.{alert.vehicle_id}", payload)
        self._outbox.put(f"{self.settings.events_subject}.{self.worker_id}.alert", payload)

    async def _publish_output(self, subject: str, payload: bytes, qos: int) -> None:
        import nats

        nc = self._nc
        if nc is None:
            raise ConnectionError("the group worker is stopped")
        try:
            await nc.publish(subject, payload)
        except nats.errors.Error as exc:
            raise ConnectionError(str(exc)) from None

    # ------------------------------------------------------------------ leases
    def _lease_value(self) -> bytes:
        return json.dumps({"worker": self.worker_id, "at": self.clock()}).encode()

    async def _lease_loop(self) -> None:
        rounds = 0
        while True:
            try:
                await self._rebalance()
                if rounds % 10 == 0:
                    await self._check_mapping()
                await self._measure_lag()
            except asyncio.CancelledError:
                raise
            except Exception as exc:  # NATS away: keep what we have until leases tell
                log.warning("cluster: lease round failed: %s", exc or type(exc).__name__)
            rounds += 1
            await asyncio.sleep(self.settings.renew_s)

    async def _rebalance(self) -> None:
        from nats.js.errors import KeyWrongLastSequenceError, NoKeysError

        kv = self._leases
        assert kv is not None
        await kv.put(f"w.{self.worker_id}", self._lease_value())
        try:
            keys = await kv.keys()
        except NoKeysError:
            keys = []
        members = sorted({k[2:] for k in keys if k.startswith("w.")} | {self.worker_id})
        if members != self.members:
            log.info("cluster: workers of group %s: %s", self.settings.group, ", ".join(members))
        self.members = members
        me = members.index(self.worker_id)
        self.target = {n for n in range(self.settings.partitions) if n % len(members) == me}
        for n, part in list(self.parts.items()):
            try:
                part.rev = await kv.update(f"p.{n}", self._lease_value(), last=part.rev)
                part.renewed_at = self.clock()
            except KeyWrongLastSequenceError:
                log.warning("cluster: lease of partition %d lost; dropping it", n)
                self.stats.lost += 1
                await self._drop(n)
        for n in sorted(set(self.parts) - self.target):
            await self._release(n)
        for n in sorted(self.target - set(self.parts)):
            try:
                rev = await kv.create(f"p.{n}", self._lease_value())
            except KeyWrongLastSequenceError:
                continue  # held by another worker until it releases or its lease expires
            self.stats.claims += 1
            part = _Partition(n, rev, renewed_at=self.clock())
            self.parts[n] = part
            part.task = asyncio.create_task(self._run(part), name=f"partition-{n}")
            log.info("cluster: claimed partition %d", n)
        short = len(self.target - set(self.parts)) > 0
        if short and math.isnan(self._short_since):
            self._short_since = self.clock()
        elif not short:
            self._short_since = math.nan

    async def _drop(self, n: int) -> None:
        """Forget a partition at once (its lease is someone else's): no acks, no checkpoints."""
        part = self.parts.pop(n, None)
        if part is None:
            return
        if part.task is not None:
            part.task.cancel()
            await asyncio.gather(part.task, return_exceptions=True)
        self._forget(part)

    def _forget(self, part: _Partition) -> None:
        service = self.service
        assert service is not None
        for vid in part.vehicles:
            service.drop(vid)
        part.vehicles.clear()

    async def _release(self, n: int) -> None:
        """Hand a partition over: stop pulling, checkpoint and ack all, delete the lease."""
        part = self.parts.get(n)
        if part is None:
            return
        part.stopping.set()
        if part.task is not None:
            await asyncio.gather(part.task, return_exceptions=True)
        if not part.waiting_store:
            for own in list(part.vehicles.values()):
                await self._checkpoint(own)
        with contextlib.suppress(Exception):  # the fleet view keeps them until the next owner
            await self._publish_states(set(part.vehicles))
        nc = self._nc
        if nc is not None and nc.is_connected:
            await nc.flush(timeout=2)
        self.parts.pop(n, None)
        self._forget(part)
        assert self._leases is not None
        try:
            await self._leases.delete(f"p.{n}", last=part.rev)
        except Exception as exc:  # taken over meanwhile, or NATS away: it expires
            log.debug("cluster: lease %d not deleted: %s", n, exc)
        self.stats.releases += 1
        log.info("cluster: released partition %d", n)

    async def _check_mapping(self) -> None:
        js = self._js
        assert js is not None
        info = await js.stream_info(
            self.settings.stream, subjects_filter=f"{self.settings.prefix}.telemetry.*"
        )
        self.unmapped = sum((info.state.subjects or {}).values())
        if self.unmapped:
            log.error(
                "cluster: %d messages in stream %s have no partition token: the NATS server "
                "lacks the mapping of busenergy serve --group (see the README, scale-out)",
                self.unmapped,
                self.settings.stream,
            )

    async def _measure_lag(self) -> None:
        js = self._js
        assert js is not None
        for part in list(self.parts.values()):
            if part.consumer:
                try:
                    info = await js.consumer_info(self.settings.stream, part.consumer)
                except Exception:  # recreated meanwhile
                    continue
                part.lag = int(info.num_pending or 0)

    # ------------------------------------------------------------------ a partition
    async def _run(self, part: _Partition) -> None:
        import nats

        while not part.stopping.is_set():
            try:
                psub = await self._open(part)
                await self._consume(part, psub)
            except asyncio.CancelledError:
                raise
            except _StoreDown:
                self.stats.restarts += 1
                self._forget(part)
                part.waiting_store = True
                await self._wait_store(part)
                part.waiting_store = False
            except _Fenced:
                log.warning("cluster: partition %d was taken over (consumer deleted)", part.n)
                self._forget(part)
                return
            except (_Reopen, nats.errors.Error, OSError, TimeoutError) as exc:
                log.warning(
                    "cluster: partition %d: %s %s; starting it again from its checkpoints",
                    part.n,
                    type(exc).__name__,
                    exc,
                    exc_info=log.isEnabledFor(logging.DEBUG),
                )
                self._forget(part)
                await asyncio.sleep(0.5)

    async def _open(self, part: _Partition) -> Any:
        from nats.js import api

        js = self._js
        assert js is not None
        prefix = self.settings.consumer_prefix(part.n)
        old: list[Any] = []
        offset = 0
        while True:
            page = await js.consumers_info(self.settings.stream, offset=offset)
            old.extend(c for c in page if c.name.startswith(prefix))
            if len(page) < 256:
                break
            offset += len(page)
        floor = max((int(c.ack_floor.stream_seq or 0) for c in old if c.ack_floor), default=0)
        for c in old:
            await js.delete_consumer(self.settings.stream, c.name)
        part.generation += 1
        name = f"{prefix}{part.rev}-{part.generation}"
        config = api.ConsumerConfig(
            durable_name=name,
            deliver_policy=(
                api.DeliverPolicy.BY_START_SEQUENCE if floor else api.DeliverPolicy.ALL
            ),
            opt_start_seq=floor + 1 if floor else None,
            ack_policy=api.AckPolicy.EXPLICIT,
            ack_wait=self.settings.ack_wait_s,
            max_deliver=-1,
            max_ack_pending=-1,
            filter_subject=self.settings.partition_subject(part.n),
        )
        await js.add_consumer(self.settings.stream, config)
        part.consumer = name
        part.delivered = 0
        log.info("cluster: partition %d: consumer %s from stream seq %d", part.n, name, floor + 1)
        return await js.pull_subscribe_bind(durable=name, stream=self.settings.stream)

    async def _consume(self, part: _Partition, psub: Any) -> None:
        import nats
        from nats.js.errors import NotFoundError

        service = self.service
        assert service is not None
        while not part.stopping.is_set():
            if not self._valid(part):  # e.g. after a stall: wait for the lease round
                await asyncio.sleep(self.settings.renew_s / 2)
                continue
            try:
                # one message with a long poll (returns on its arrival), then what else is
                # there without waiting: a fetch of N waits for N or its timeout
                msgs = await psub.fetch(1, timeout=1.0)
                with contextlib.suppress(nats.errors.TimeoutError, TimeoutError):
                    msgs += await psub.fetch(self.settings.fetch_batch, timeout=0.05)
            except (nats.errors.TimeoutError, TimeoutError):  # nothing new within 1 s
                msgs = []
            except NotFoundError:
                raise _Fenced() from None
            except nats.js.errors.APIError as exc:
                if exc.code == 404 or "consumer" in str(exc.description or "").lower():
                    raise _Fenced() from None
                raise
            for msg in msgs:
                dseq = int(msg.metadata.sequence.consumer)
                if part.delivered and dseq > part.delivered + 1:
                    raise _Reopen(f"deliveries {part.delivered + 1}..{dseq - 1} lost in flight")
                part.delivered = dseq
                while not self._valid(part):  # wait for the lease round (a lost lease
                    await asyncio.sleep(0.05)  # cancels this task), keeping the order
                await self._handle(part, msg)
                await asyncio.sleep(0)  # let the lease round and the API run
                if service.broken and not service.broken.isdisjoint(part.vehicles):
                    raise _StoreDown()
            if service.broken and not service.broken.isdisjoint(part.vehicles):
                raise _StoreDown()
            await self._checkpoint_due(part)

    async def _handle(self, part: _Partition, msg: Msg) -> None:
        service = self.service
        assert service is not None
        md = msg.metadata
        seq = int(md.sequence.stream)
        self.stats.messages += 1
        if md.num_delivered and md.num_delivered > 1:
            self.stats.redeliveries += 1
        tokens = msg.subject.split(".")
        vid = tokens[-2] if len(tokens) >= 4 else ""
        if vid.startswith(PROBE_PREFIX) and not msg.data:  # a start-up check (deleted)
            with contextlib.suppress(Exception):
                await msg.ack()
            return
        if self._breaks != self._reset_at:  # profile updates may have been missed
            self._reset_at = self._breaks
            service.profiles.forget_all()
            self.stats.profile_resets += 1
        if not self.connected:  # one taken in while (re)connecting: forget again after it
            self._breaks += 1
        own = part.vehicles.get(vid)
        if own is None:
            own = await self._adopt(part, vid)
        if seq <= own.covered:
            self.stats.replay_skipped += 1
            await msg.ack()
            return
        if seq <= own.last_seq:  # redelivered, taken in already: acked with the checkpoint
            own.pending.append(msg)
            return
        own.last_seq = seq
        self._letters.clear()
        ack = ingest_message(service, "jetstream", msg.data, self.tstats, vid or None, self._screen)
        if ack.outcome == REJECTED:  # a dead letter now: never to be redelivered
            letters = list(self._letters)
            self._letters.clear()
            if await self._first_refusal(seq):
                self.stats.dead_letters += 1
                self._send_letters(letters)
            else:
                self.stats.dead_letters_again += 1
            try:
                await msg.term()
            except Exception as exc:  # redelivered later: refused again
                log.debug("cluster: term failed: %s", exc)
            return
        now = self.clock()
        self._latency.append((now, now - md.timestamp.timestamp()))
        if not own.pending:
            own.oldest = self.clock()
        own.pending.append(msg)
        if len(own.pending) >= self.settings.checkpoint_every:
            await self._checkpoint(own)

    async def _first_refusal(self, seq: int) -> bool:
        """Whether stream message ``seq`` is refused for the first time (its sequence put
        in the dead-letter bucket now; True also when the bucket does not answer)."""
        from nats.js.errors import KeyWrongLastSequenceError

        kv = self._dead
        if kv is None:
            return True
        try:
            await kv.create(str(seq), self.worker_id.encode())
        except KeyWrongLastSequenceError:
            return False
        except Exception as exc:  # NATS away: rather twice than never
            log.warning("cluster: dead-letter bucket: %s; sending the letter", exc)
        return True

    def _send_letters(self, letters: list[DeadLetter]) -> None:
        for letter in letters:
            for sink in list(self.guard.sinks):
                try:
                    sink(letter)
                except Exception:  # a sink failing must not stop the ingest
                    log.exception("dead-letter sink failed")

    async def _adopt(self, part: _Partition, vid: str) -> _Owned:
        from nats.js.errors import KeyDeletedError, KeyNotFoundError

        from busenergy.engine.snapshot import restore_engine

        service = self.service
        kv = self._ckpts
        assert service is not None and kv is not None
        own = _Owned(vid, self.clock())
        part.vehicles[vid] = own
        service.drop(vid)
        if not vid:
            return own
        try:
            entry = await kv.get(own.key)
        except (KeyNotFoundError, KeyDeletedError):
            return own
        if not entry.value:
            return own
        try:
            ck = Checkpoint.decode(entry.value)
            fleet = service.fleet
            if ck.profile and ck.profile not in self._lookups:
                assert self._profiles is not None
                got = await self._profiles.get(ck.profile)
                if got.value:
                    self._lookups[ck.profile] = decode_lookup(got.value)
            lookups = self._lookups

            def source(route_id: str, kind: str, digest: str) -> Any:
                return lookups.get(digest)

            engine = restore_engine(
                ck.snapshot,
                fleet.routes,
                fleet.profiles,
                fleet.learner,
                fleet.settings,
                ck.has_drivetrain,
                fleet.on_record,
                profile_source=source,
            )
            seqr = sequencer_from_state(ck.sequencer, service.settings.order)
        except (BusEnergyError, CheckpointError, KeyError, ValueError, KeyNotFoundError) as exc:
            self.stats.bad_checkpoints += 1
            own.covered = own.last_seq = 0
            log.error("cluster: vehicle %s: checkpoint not restored (%s); starting anew", vid, exc)
            return own
        service.adopt(engine, seqr, ck.last_seen)
        own.covered = own.last_seq = ck.seq
        self.stats.restores += 1
        log.info("cluster: vehicle %s restored at stream seq %d", vid, ck.seq)
        return own

    async def _checkpoint(self, own: _Owned) -> bool:
        """Checkpoint one vehicle and ack what it covers (False: not now)."""
        from busenergy.engine.snapshot import snapshot_engine

        service = self.service
        kv = self._ckpts
        assert service is not None and kv is not None
        if not own.pending:
            return True
        veh = service.owned(own.vehicle_id)
        if veh is not None and veh.sequencer.held:
            return False
        if own.vehicle_id in service.broken:
            return False
        covered = own.last_seq
        msgs = own.pending
        if veh is not None:
            eng = veh.engine
            digest = await self._share_profile(eng)
            if digest is None:
                return False
            data = Checkpoint(
                vehicle_id=own.vehicle_id,
                seq=covered,
                has_drivetrain=eng.has_drivetrain,
                last_seen=veh.last_seen,
                sequencer=sequencer_state(veh.sequencer),
                snapshot=snapshot_engine(eng),
                profile=digest,
            ).encode()
            try:
                await kv.put(own.key, data)
            except Exception as exc:  # NATS away or value too large: acked later
                self.stats.checkpoint_failures += 1
                log.warning("cluster: vehicle %s: checkpoint not written: %s", own.vehicle_id, exc)
                return False
            self.stats.checkpoints += 1
            self.stats.checkpoint_bytes = len(data)
        own.pending = []
        own.covered = covered
        own.oldest = math.nan
        own.ckpt_at = self.clock()
        for m in msgs:
            try:
                await m.ack()
            except Exception as exc:  # redelivered later and skipped
                log.debug("cluster: ack failed: %s", exc)
        return True

    async def _share_profile(self, eng: Any) -> str | None:
        """Digest of the running trip's profile, its tables put in the profile bucket once
        (``""``: no profile; None: it could not be put, no checkpoint now)."""
        from busenergy.engine.snapshot import profile_digest

        trip = eng.trip
        lookup = trip.lookup if trip is not None else None
        if lookup is None:
            return ""
        digest = profile_digest(lookup)
        if digest not in self._lookups:
            assert self._profiles is not None
            try:
                await self._profiles.put(digest, encode_lookup(lookup))
            except Exception as exc:  # NATS away: no checkpoint now
                log.warning("cluster: profile tables not stored: %s", exc)
                return None
            self._lookups[digest] = lookup
        return digest

    async def _checkpoint_due(self, part: _Partition) -> None:
        now = self.clock()
        for own in list(part.vehicles.values()):
            if own.pending and now - own.oldest >= self.settings.checkpoint_s:
                await self._checkpoint(own)

    async def _wait_store(self, part: _Partition) -> None:
        service = self.service
        assert service is not None
        delay = 0.5
        log.warning("cluster: partition %d waits for the store to answer", part.n)
        while not part.stopping.is_set():
            if await asyncio.to_thread(_store_answers, service.store):
                log.info("cluster: store answers again; partition %d goes on", part.n)
                return
            await asyncio.sleep(delay)
            delay = min(5.0, delay * 1.5)

    # ------------------------------------------------------------------ vehicle states
    async def _publish_states(self, only: set[str] | None = None) -> None:
        service = self.service
        kv = self._states
        if service is None or kv is None:
            return
        for status in service.local_statuses():
            if only is not None and status.vehicle_id not in only:
                continue
            if self._published.get(status.vehicle_id) == status.last_seen:
                continue
            obj = status_to_json(status, self.worker_id)
            await kv.put(vehicle_key(status.vehicle_id), json.dumps(obj).encode())
            self._published[status.vehicle_id] = status.last_seen

    async def _state_loop(self) -> None:
        while True:
            await asyncio.sleep(self.settings.state_period_s)
            try:
                await self._publish_states()
            except asyncio.CancelledError:
                raise
            except Exception as exc:  # NATS away: the next round publishes
                log.debug("cluster: states not published: %s", exc)

    async def _watch_loop(self) -> None:
        import nats

        service = self.service
        assert service is not None
        while True:
            try:
                kv = self._states
                assert kv is not None
                watcher = await kv.watchall()
                self._rewatch.clear()
                while not self._rewatch.is_set():
                    try:
                        entry = await watcher.updates(timeout=2.0)  # type: ignore[no-untyped-call]
                    except nats.errors.TimeoutError:
                        continue
                    if entry is None:
                        continue
                    if entry.operation in ("DEL", "PURGE") or not entry.value:
                        continue
                    try:
                        obj = json.loads(entry.value)
                        service.remote_update(str(obj["vehicle_id"]), obj)
                    except (ValueError, KeyError, TypeError) as exc:
                        log.warning("cluster: bad vehicle state %s: %s", entry.key, exc)
                try:
                    await watcher.stop()  # type: ignore[no-untyped-call]
                except Exception as exc:  # the old subscription is gone with the server
                    log.debug("cluster: watcher stop: %s", exc)
            except asyncio.CancelledError:
                raise
            except Exception as exc:  # NATS away: watch again
                log.debug("cluster: vehicle watch: %s", exc)
                await asyncio.sleep(1.0)

    def _valid(self, part: _Partition) -> bool:
        """Whether the partition's lease was renewed within its time to live."""
        return self.clock() - part.renewed_at < self.settings.lease_s

    # ------------------------------------------------------------------ health
    def health(self) -> dict[str, Any]:
        """The worker's part of ``/healthz``; ``degraded`` with its reasons."""
        now = self.clock()
        reasons = []
        if not self.connected:
            reasons.append("not connected to NATS")
        missing = sorted(self.target - {n for n, p in self.parts.items() if self._valid(p)})
        if (
            missing
            and not math.isnan(self._short_since)
            and now - self._short_since > 2 * self.settings.lease_s
        ):
            reasons.append(f"does not own partitions {missing} of its share")
        waiting = sorted(p.n for p in self.parts.values() if p.waiting_store)
        if waiting:
            reasons.append(f"partitions {waiting} wait for the store")
        if self.unmapped:
            reasons.append("stream has messages without a partition token (server mapping)")
        return {
            "group": self.settings.group,
            "worker": self.worker_id,
            "workers": list(self.members),
            "partitions": sorted(n for n, p in self.parts.items() if self._valid(p)),
            "share": sorted(self.target),
            "vehicles": sum(len(p.vehicles) for p in self.parts.values()),
            "lag": sum(p.lag for p in self.parts.values()),
            "unacked": self.unacked(),
            "fan_in": self._events_sub is not None,
            "checkpoint_age_s": self.checkpoint_age_s(),
            "latency_ms": self.latency_ms(),
            "degraded": bool(reasons),
            "reasons": reasons,
            **self.stats.__dict__,
        }

    def latency_ms(self, window_s: float = 10.0) -> dict[str, float]:
        """Stream-to-processing latency of the messages of the last ``window_s``: p50,
        p99 [ms] and their number ``n``."""
        import numpy as np

        since = self.clock() - window_s
        values = [lat for t, lat in self._latency if t >= since]
        if not values:
            return {"p50": math.nan, "p99": math.nan, "n": 0}
        p50, p99 = np.percentile(np.asarray(values) * 1000.0, [50.0, 99.0])
        return {"p50": float(p50), "p99": float(p99), "n": len(values)}

    def unacked(self) -> int:
        """Messages taken in and not yet covered by a checkpoint [1]."""
        return sum(len(o.pending) for p in self.parts.values() for o in p.vehicles.values())

    def checkpoint_age_s(self) -> float:
        """Age of the oldest message not yet covered by a checkpoint (0: none) [s]."""
        now = self.clock()
        ages = [
            now - o.oldest
            for p in self.parts.values()
            for o in p.vehicles.values()
            if o.pending and not math.isnan(o.oldest)
        ]
        return max(ages, default=0.0)


def _store_answers(store: Any) -> bool:
    """Whether the store answers a trivial query now."""
    import sqlalchemy as sa

    engine = getattr(store, "engine", None)
    if engine is None:
        return True
    try:
        with engine.connect() as conn:
            conn.execute(sa.text("SELECT 1"))
    except Exception:  # any failure: not yet
        return False
    return True


async def prepare_group(url: str, settings: ClusterSettings, auth: BrokerAuth = NO_AUTH) -> None:
    """Create the group's stream and buckets when missing (what a worker's start does),
    e.g. to take telemetry into the stream before any worker runs."""
    worker = ClusterWorker(url, settings, auth=auth)
    import nats

    worker._nc = await nats.connect(
        worker._url, connect_timeout=2.0, **worker.auth.nats_options(worker._url)
    )
    try:
        worker._js = worker._nc.jetstream(timeout=5.0)
        await worker._ensure()
    finally:
        await worker._nc.close()
        worker._nc = None


def mapping_problem(partitions: int, prefix: str, seen: dict[str, str]) -> str:
    """What is wrong with the server's mapping, from the stored subjects of the probes
    (``seen``: probe id -> subject; ``""``: nothing wrong).

    A probe stored without a partition token: no mapping. One in another partition than
    ``server_partition(partitions, id)``: another count, named when the probes tell it.
    """
    base = f"{prefix}.telemetry."
    wrong: dict[str, int] = {}
    for vid, subject in seen.items():
        rest = subject[len(base) + len(vid) :] if subject.startswith(base + vid) else ""
        if not rest.startswith(".") or not rest[1:].isdigit():
            return (
                f"the NATS server does not map {base}<vehicle_id> to partitions (probe "
                f"{base}{vid} was stored as {subject!r}): add the mapping of "
                f"busenergy serve --group to its configuration (the README, Scale-out; "
                f"busenergy security nats-config --jetstream --partitions {partitions} "
                "writes it) and restart nats-server"
            )
        n = int(rest[1:])
        if n != server_partition(partitions, vid):
            wrong[vid] = n
    if not wrong:
        return ""
    counts = [
        m
        for m in range(1, 1025)
        if all(server_partition(m, vid) == int(seen[vid].rsplit(".", 1)[1]) for vid in seen)
    ]
    told = f"{counts[0]} partitions" if len(counts) == 1 else "another number of partitions"
    return (
        f"the NATS server maps {base}<vehicle_id> to {told}, but this worker has "
        f"--partitions {partitions}: start every worker of the group with --partitions "
        f"{counts[0] if len(counts) == 1 else 'N'} (N of the server's mappings block), or "
        f"change the server's mapping to partition({partitions},1) and restart nats-server "
        "(the README, Scale-out)"
    )


def _alert_from_json(data: bytes) -> Alert:
    """An alert from its JSON on the alerts subjects (null as NaN)."""
    from busenergy.planning.alerts import Alert

    obj = json.loads(data)
    fields = Alert.__dataclass_fields__
    kw = {k: obj[k] for k in fields}
    for k, f in fields.items():
        if f.type in ("float", float) and kw[k] is None:
            kw[k] = math.nan
    return Alert(**kw)
