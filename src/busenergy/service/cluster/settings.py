"""Settings of a worker group and the names it uses on NATS (stream, consumers, buckets).

Names (``P`` the subject prefix, ``busenergy`` by default; ``G`` the group):

=======================  ==================================================================
stream                   ``BUSENERGY_TELEMETRY`` (prefix ``busenergy``; else
                         ``BUSENERGY_TELEMETRY_P``) over ``P.telemetry.>``, file storage,
                         deduplicated by ``Nats-Msg-Id`` (``vehicle/boot/seq``) within
                         ``duplicate_window_s``, messages kept ``max_age_s``
partition subject        ``P.telemetry.<vehicle_id>.<n>``: the NATS server maps every
                         publish on ``P.telemetry.<vehicle_id>`` to it,
                         ``n = partition(N, vehicle_id)`` (:func:`server_mapping`)
consumer of partition n  ``G-p<n>-<r>``: durable, explicit acks, filter
                         ``P.telemetry.*.<n>``; ``r`` is new for every owner (and restart)
bucket ``P-leases-G``    ``p.<n>``: the worker owning partition n; ``w.<worker>``: its
                         heartbeat. Entries expire after ``lease_s`` (TTL), renewed
bucket ``P-ckpt-G``      ``<vehicle key>``: the vehicle's checkpoint (file storage)
bucket ``P-profiles-G``  ``<digest>``: lookup tables of a profile a checkpointed trip uses
bucket ``P-vehicles``    ``<vehicle key>``: the vehicle's latest state (memory storage)
bucket ``P-dead-G``      ``<stream seq>``: a message of the stream sent to the dead letters
                         already (entries expire after ``max_age_s``)
events subject           ``P.cluster.G.events.<worker>.<kind>``: the worker's predictions,
                         trip events (``PredictionBatch``) and alerts (JSON), fanned in by
                         every worker of the group into its ``/api/stream``
profiles subject         ``P.cluster.G.profiles``: ``<worker> <route_id>``, a profile update
probe subjects           ``P.telemetry._probe-<k>``: the start-up check of the server's
                         mapping (:func:`probe_ids`); published, read back and deleted
=======================  ==================================================================
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from busenergy.errors import InputError

#: Name of the JetStream stream of telemetry (of the default subject prefix).
STREAM = "BUSENERGY_TELEMETRY"

#: The default first token of the subjects (``--subject-prefix``).
DEFAULT_PREFIX = "busenergy"

_NAME = re.compile(r"^[A-Za-z0-9_-]{1,32}$")


def vehicle_key(vehicle_id: str) -> str:
    """A KV key for a vehicle id: kept as is when it is made of ``[A-Za-z0-9_-]``, else
    ``x`` and its UTF-8 bytes in hex (a key of one token, never two vehicles alike)."""
    if re.fullmatch(r"[A-Za-z0-9_-]+", vehicle_id) and not vehicle_id.startswith("x"):
        return vehicle_id
    return "x" + vehicle_id.encode().hex()


@dataclass(frozen=True)
class ClusterSettings:
    """How a group of ``busenergy serve --group`` workers shares the fleet.

    Attributes
    ----------
    group : str
        The group's name (``[A-Za-z0-9_-]``, at most 32 characters); workers with the same
        name share partitions, leases and checkpoints.
    partitions : int
        Partitions of the telemetry subject space; must equal the ``N`` of the NATS server's
        mapping (:func:`server_mapping`) [1].
    worker_id : str
        This worker's name in leases and metrics (``""``: host name and process id).
    lease_s : float
        Time to live of a lease and of a worker's heartbeat; a killed worker's partitions
        are taken over after at most this long [s].
    renew_s : float
        Period of lease renewal and rebalancing [s].
    checkpoint_every : int
        A vehicle is checkpointed after this many of its messages [1].
    checkpoint_s : float
        ... or when its oldest unacknowledged message is this old [s].
    ack_wait_s : float
        Time JetStream waits for an ack before it redelivers (longer than
        ``checkpoint_s``) [s].
    duplicate_window_s : float
        Window of the stream's deduplication by message id [s].
    max_age_s : float
        Messages are kept this long in the stream [s].
    fetch_batch : int
        Messages pulled at a time per partition [1].
    state_period_s : float
        Period of publishing the owned vehicles' states to the vehicles bucket [s].
    prefix : str
        First token of the subjects and of the bucket names (``--subject-prefix``): groups
        under different prefixes share a NATS server without seeing each other's streams,
        buckets or subjects.
    profile_max_age_s : float
        A route's profile is read from the store again when cached longer than this, even
        without an update message (bounds the staleness when the updating worker died
        between storing the update and telling the group) [s].
    """

    group: str
    partitions: int = 16
    worker_id: str = ""
    lease_s: float = 6.0
    renew_s: float = 1.5
    checkpoint_every: int = 30
    checkpoint_s: float = 5.0
    ack_wait_s: float = 60.0
    duplicate_window_s: float = 120.0
    max_age_s: float = 2 * 86400.0
    fetch_batch: int = 256
    state_period_s: float = 1.0
    prefix: str = "busenergy"
    profile_max_age_s: float = 300.0

    def __post_init__(self) -> None:
        if not _NAME.match(self.group):
            raise InputError(
                f"--group {self.group!r}: use 1-32 letters, digits, '-' or '_', e.g. --group g1"
            )
        if self.worker_id and not _NAME.match(self.worker_id):
            raise InputError(f"worker id {self.worker_id!r}: use 1-32 letters, digits, '-' or '_'")
        if not 1 <= self.partitions <= 1024:
            raise InputError(f"--partitions must be 1..1024, got {self.partitions}")
        if not 0.0 < self.renew_s < self.lease_s:
            raise InputError(
                f"lease renewal every {self.renew_s} s must be > 0 and shorter than the lease "
                f"({self.lease_s} s); e.g. a third of it"
            )
        if self.checkpoint_every < 1 or not self.checkpoint_s > 0.0:
            raise InputError("--checkpoint-every must be >= 1 and --checkpoint-interval > 0 s")
        if not self.ack_wait_s > 2.0 * self.checkpoint_s:
            raise InputError(
                f"ack_wait_s ({self.ack_wait_s} s) must exceed twice the checkpoint interval "
                f"({self.checkpoint_s} s), or JetStream redelivers what waits for its checkpoint"
            )
        if not self.duplicate_window_s > 0.0 or not self.max_age_s >= self.duplicate_window_s:
            raise InputError("duplicate_window_s must be > 0 s and max_age_s >= it")
        if self.fetch_batch < 1 or not self.state_period_s > 0.0:
            raise InputError("fetch_batch must be >= 1 and state_period_s > 0 s")
        if not self.profile_max_age_s > 0.0:
            raise InputError(f"profile_max_age_s must be > 0 s, got {self.profile_max_age_s}")
        if not re.fullmatch(r"[A-Za-z0-9_-]{1,32}", self.prefix):
            raise InputError(
                f"--subject-prefix {self.prefix!r}: use 1-32 letters, digits, '-' or '_' "
                "(it is a subject token and part of stream and bucket names)"
            )

    @property
    def stream(self) -> str:
        """The JetStream stream of the prefix's telemetry."""
        if self.prefix == DEFAULT_PREFIX:
            return STREAM
        return f"{STREAM}_{self.prefix}"

    @property
    def stream_subjects(self) -> str:
        """The stream's subjects."""
        return f"{self.prefix}.telemetry.>"

    def partition_subject(self, n: int) -> str:
        """Filter subject of partition ``n``'s consumer."""
        return f"{self.prefix}.telemetry.*.{n}"

    def consumer_prefix(self, n: int) -> str:
        """Names of partition ``n``'s consumers start with this."""
        return f"{self.group}-p{n}-"

    @property
    def lease_bucket(self) -> str:
        """KV bucket of leases and heartbeats."""
        return f"{self.prefix}-leases-{self.group}"

    @property
    def checkpoint_bucket(self) -> str:
        """KV bucket of vehicle checkpoints."""
        return f"{self.prefix}-ckpt-{self.group}"

    @property
    def profile_bucket(self) -> str:
        """KV bucket of running trips' profile tables, by digest."""
        return f"{self.prefix}-profiles-{self.group}"

    @property
    def vehicles_bucket(self) -> str:
        """KV bucket of the vehicles' latest states (shared by every group)."""
        return f"{self.prefix}-vehicles"

    @property
    def dead_bucket(self) -> str:
        """KV bucket of the stream sequences sent to the dead letters already."""
        return f"{self.prefix}-dead-{self.group}"

    @property
    def buckets(self) -> list[str]:
        """Every KV bucket a worker of the group uses."""
        return [
            self.lease_bucket,
            self.checkpoint_bucket,
            self.profile_bucket,
            self.vehicles_bucket,
            self.dead_bucket,
        ]

    @property
    def events_subject(self) -> str:
        """First tokens of the subjects the workers fan their stream events in on
        (``<events_subject>.<worker>.<kind>``)."""
        return f"{self.prefix}.cluster.{self.group}.events"

    @property
    def profiles_subject(self) -> str:
        """Subject of the group's profile-update messages."""
        return f"{self.prefix}.cluster.{self.group}.profiles"

    def probe_subject(self, probe_id: str) -> str:
        """Subject a start-up probe of the server's mapping is published on."""
        return f"{self.prefix}.telemetry.{probe_id}"


def server_partition(partitions: int, vehicle_id: str) -> int:
    """The partition the NATS server's mapping gives ``vehicle_id``: 32-bit FNV-1a of the
    id's bytes modulo ``partitions`` (the server's ``partition(N, 1)``) [1]."""
    h = 0x811C9DC5
    for byte in vehicle_id.encode():
        h = ((h ^ byte) * 0x01000193) & 0xFFFFFFFF
    return h % partitions


def server_mapping(partitions: int, prefix: str = "busenergy") -> str:
    """The ``mappings`` block a NATS server of the group needs (its configuration file).

    Every publish on ``<prefix>.telemetry.<vehicle_id>`` is stored as
    ``<prefix>.telemetry.<vehicle_id>.<n>`` with ``n`` the server's stable hash partition
    of the vehicle id (``partition(N, 1)``, NATS 2.8 and later).
    """
    return (
        "mappings = {\n"
        f'  "{prefix}.telemetry.*": '
        f'"{prefix}.telemetry.{{{{wildcard(1)}}}}.{{{{partition({partitions},1)}}}}"\n'
        "}\n"
    )


#: First characters of the vehicle ids of the mapping probes (never a bus: a vehicle id
#: starting with ``_probe-`` is skipped by the workers).
PROBE_PREFIX = "_probe-"

#: Probe ids are ``_probe-0`` .. ``_probe-31`` (enough for every count 1..1024; the
#: workers' NATS accounts allow these).
PROBE_IDS = 32


def probe_ids(partitions: int, most: int = 1024) -> list[str]:
    """Vehicle ids whose server partitions tell ``partitions`` from every other count
    ``1..most``: for each other count ``m``, some id has ``partition(m) != partition(N)``
    (a server mapping with another count is seen on at least one of them)."""
    ids: list[str] = []
    left = set(range(1, most + 1)) - {partitions}
    k = 0
    while left:
        vid = f"{PROBE_PREFIX}{k}"
        h = server_partition(1 << 32, vid)  # the full 32-bit hash
        k += 1
        told = {m for m in left if h % m != h % partitions}
        if not told:
            continue
        if k > PROBE_IDS:
            raise ValueError(f"no {PROBE_IDS} probe ids tell {partitions} partitions apart")
        ids.append(vid)
        left -= told
    return ids
