"""Per-bus broker accounts: NATS NKey users and a Mosquitto password file with an ACL.

The rule both brokers enforce: a bus (its user name is its vehicle id) may publish only
on its own telemetry, predictions and trips subjects and read only its own acks; the
service reads every bus's telemetry and publishes predictions, trips, acks and dead
letters; a display reads predictions and trips. A bus publishing as another bus is
refused by the broker (NATS: a permissions violation, the message is dropped; Mosquitto:
the message is not delivered, MQTT 5 reason code 135 "not authorized" on QoS 1).
"""

from __future__ import annotations

import base64
import hashlib
import json
import os
import secrets
from dataclasses import dataclass, field
from pathlib import Path

from busenergy.errors import InputError
from busenergy.uplink.auth import DEFAULT_INBOX
from busenergy.uplink.protocol import PREFIX, UplinkError, check_prefix, check_vehicle_id

#: The service's user on both brokers.
SERVICE_USER = "busenergy-service"

#: The displays' (read-only) user on both brokers.
DISPLAY_USER = "busenergy-display"

#: Iterations of Mosquitto 2.0's PBKDF2-SHA512 password hash (mosquitto_passwd's default).
MOSQUITTO_ITERATIONS = 101


def read_vehicle_ids(path: Path) -> list[str]:
    """Vehicle ids of a text file: one a line, ``#`` starts a comment, blank lines skipped.

    Raises
    ------
    InputError
        For an id that cannot be a subject token / topic level, one given twice, a
        reserved name (the service's or the displays' user), or no ids at all.
    """
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise InputError(f"cannot read vehicle ids from {str(path)!r}: {exc.strerror}") from None
    ids: list[str] = []
    seen: set[str] = set()
    for number, line in enumerate(text.splitlines(), 1):
        vid = line.split("#", 1)[0].strip()
        if not vid:
            continue
        try:
            check_vehicle_id(vid)
        except UplinkError as exc:
            raise InputError(f"{path}:{number}: {exc}") from None
        if vid in (SERVICE_USER, DISPLAY_USER):
            raise InputError(f"{path}:{number}: {vid!r} is reserved for the service's accounts")
        if vid in seen:
            raise InputError(f"{path}:{number}: vehicle id {vid!r} is given twice")
        seen.add(vid)
        ids.append(vid)
    if not ids:
        raise InputError(f"{path} holds no vehicle ids; write one id a line")
    return ids


def new_user_seed() -> tuple[str, str]:
    """A fresh NKey user: (seed ``SU...``, public key ``U...``)."""
    import nkeys

    seed = nkeys.encode_seed(secrets.token_bytes(32), nkeys.PREFIX_BYTE_USER)
    pair = nkeys.from_seed(bytearray(seed))
    public = pair.public_key.decode()
    pair.wipe()
    return bytes(seed).decode(), public


def _write_secret(path: Path, text: str) -> None:
    """Write ``text`` readable by its owner only (0600)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(text)
    os.chmod(path, 0o600)


def _conf_list(items: list[str]) -> str:
    return "[" + ", ".join(json.dumps(i) for i in items) + "]"


def bus_permissions(
    vehicle_id: str, prefix: str = PREFIX, partitions: int | None = None
) -> dict[str, list[str]]:
    """What a bus may do on NATS: publish its own subjects, read its own replies.

    With ``partitions`` (a worker group's server, whose mapping rewrites a publish on
    ``<prefix>.telemetry.<id>`` to ``<prefix>.telemetry.<id>.<n>`` before permissions are
    checked), the telemetry subject is the mapped one: only the bus's own partition ``n``.
    """
    telemetry = f"{prefix}.telemetry.{vehicle_id}"
    if partitions is not None:
        from busenergy.service.cluster.settings import server_partition

        telemetry += f".{server_partition(partitions, vehicle_id)}"
    return {
        "publish": [
            telemetry,
            *(f"{prefix}.{kind}.{vehicle_id}" for kind in ("predictions", "trips")),
        ],
        "subscribe": [f"{DEFAULT_INBOX}.{vehicle_id}.>"],
    }


def service_inbox() -> str:
    """The service's NATS reply-subject prefix under a JetStream config (its own, so that
    it reads no bus's replies)."""
    return f"{DEFAULT_INBOX}.{SERVICE_USER}"


def worker_permissions(prefix: str = PREFIX, group: str = "g") -> tuple[list[str], list[str]]:
    """(publish, subscribe) subjects a ``busenergy serve --group`` worker uses, no more.

    The JetStream API of the group's stream and of its five key-value buckets (info,
    create, consumers, direct and last-message gets), pulls and acks on the stream,
    ``$KV.<bucket>.>`` of the buckets, its outputs (predictions, trips, alerts, dead
    letters, the group's profile-update and events subjects, both also read), the
    start-up probes of the mapping (``<prefix>.telemetry._probe-<k>``, published, read
    back and deleted) and its own inbox.
    """
    from busenergy.service.cluster.settings import PROBE_IDS, PROBE_PREFIX, ClusterSettings

    s = ClusterSettings(group=group, prefix=prefix)
    buckets = s.buckets
    api = "$JS.API"
    pub = [
        f"{prefix}.predictions.*",
        f"{prefix}.trips.*",
        f"{prefix}.alerts.*",
        f"{prefix}.deadletter.>",
        s.profiles_subject,
        f"{s.events_subject}.>",
        f"{api}.INFO",
    ]
    for stream in [s.stream, *(f"KV_{b}" for b in buckets)]:
        pub += [
            f"{api}.STREAM.INFO.{stream}",
            f"{api}.STREAM.CREATE.{stream}",
            f"{api}.STREAM.MSG.GET.{stream}",
            f"{api}.DIRECT.GET.{stream}",
            f"{api}.DIRECT.GET.{stream}.>",
            f"{api}.CONSUMER.CREATE.{stream}",
            f"{api}.CONSUMER.CREATE.{stream}.>",
            f"{api}.CONSUMER.INFO.{stream}.*",
            f"{api}.CONSUMER.DELETE.{stream}.*",
        ]
    pub += [
        f"{api}.CONSUMER.LIST.{s.stream}",
        f"{api}.CONSUMER.DURABLE.CREATE.{s.stream}.*",
        f"{api}.CONSUMER.MSG.NEXT.{s.stream}.*",
        f"{api}.STREAM.MSG.DELETE.{s.stream}",
        f"$JS.ACK.{s.stream}.>",
        *(f"$KV.{b}.>" for b in buckets),
    ]
    # the start-up check of the server's mapping: probes into the stream (mapped or not)
    for k in range(PROBE_IDS):
        probe = s.probe_subject(f"{PROBE_PREFIX}{k}")
        pub += [probe, f"{probe}.*"]
    sub = [s.profiles_subject, f"{s.events_subject}.*.*", f"{service_inbox()}.>"]
    return pub, sub


@dataclass(frozen=True)
class NatsFiles:
    """What :func:`nats_config` wrote.

    Attributes
    ----------
    config : Path
        The ``nats-server`` configuration (``nats-server -c``).
    seeds : dict
        User name -> its NKey seed file (vehicle ids, the service, the display).
    public_keys : dict
        User name -> its public NKey.
    """

    config: Path
    seeds: dict[str, Path] = field(default_factory=dict)
    public_keys: dict[str, str] = field(default_factory=dict)


def nats_config(
    vehicle_ids: list[str],
    out: Path,
    prefix: str = PREFIX,
    listen: str = "127.0.0.1:4222",
    jetstream: bool = False,
    group: str = "g",
    partitions: int = 16,
) -> NatsFiles:
    """Write ``out/nats-server.conf`` and one NKey seed file per user, ``out/<user>.nk``.

    Parameters
    ----------
    vehicle_ids : list of str
        The fleet (each becomes a user allowed only its own subjects).
    out : Path
        Folder to write into (created; seed files 0600).
    prefix : str
        The deployment's subject prefix (``--subject-prefix``).
    listen : str
        ``HOST:PORT`` the server listens on (``nats-server -a/-p`` override it).
    jetstream : bool
        A server of a ``busenergy serve --group`` worker group: JetStream on, the
        group's subject mapping (``partitions``), and the service's user narrowed to what
        a worker of ``group`` uses (:func:`worker_permissions`; its inbox
        ``_INBOX.busenergy-service``). A bus still publishes only its own subjects (into
        the stream, which maps them) and reads only its own replies (the stream's acks).
    group : str
        The worker group's name (``--group``; with ``jetstream``).
    partitions : int
        The group's partitions (``--partitions``; with ``jetstream``) [1].

    Returns
    -------
    NatsFiles
        The paths and public keys.
    """
    check_prefix(prefix)
    for vid in vehicle_ids:
        check_vehicle_id(vid)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    host, _, port = listen.rpartition(":")
    if not host or not port.isdigit():
        raise InputError(f"--listen {listen!r}: expected HOST:PORT, e.g. 127.0.0.1:4222")
    seeds: dict[str, Path] = {}
    keys: dict[str, str] = {}
    entries: list[str] = []

    def user(name: str, perms: str) -> None:
        seed, public = new_user_seed()
        path = out / f"{name}.nk"
        _write_secret(path, seed + "\n")
        seeds[name] = path
        keys[name] = public
        entries.append(
            f"    # {name}\n    {{nkey: {json.dumps(public)}, permissions: {{{perms}}}}}"
        )

    service_pub = [
        f"{prefix}.predictions.*",
        f"{prefix}.trips.*",
        f"{prefix}.alerts.*",
        f"{prefix}.deadletter.>",
    ]
    service_sub = [f"{prefix}.telemetry.*"]
    if jetstream:
        from busenergy.service.cluster.settings import ClusterSettings, server_mapping

        ClusterSettings(group=group, partitions=partitions, prefix=prefix)  # checks them
        service_pub, service_sub = worker_permissions(prefix, group)
    user(
        SERVICE_USER,
        f"publish: {{allow: {_conf_list(service_pub)}}}, "
        f"subscribe: {{allow: {_conf_list(service_sub)}}}, allow_responses: true",
    )
    display_sub = [f"{prefix}.predictions.*", f"{prefix}.trips.*", f"{prefix}.alerts.*"]
    user(
        DISPLAY_USER,
        f'publish: {{deny: [">"]}}, subscribe: {{allow: {_conf_list(display_sub)}}}',
    )
    for vid in vehicle_ids:
        perms = bus_permissions(vid, prefix, partitions if jetstream else None)
        user(
            vid,
            f"publish: {{allow: {_conf_list(perms['publish'])}}}, "
            f"subscribe: {{allow: {_conf_list(perms['subscribe'])}}}",
        )
    lines = [
        f"# written by busenergy security nats-config: prefix {prefix}, "
        f"{len(vehicle_ids)} vehicles",
        "# a bus publishes only <prefix>.{telemetry,predictions,trips}.<its id> and reads only",
        "# its own replies (_INBOX.<its id>.>); seeds beside this file (<user>.nk, keep secret)",
        f"host: {json.dumps(host)}",
        f"port: {int(port)}",
        # a group's checkpoints carry their running trip's recorder (README "Scale-out")
        f"max_payload: {8 * 1048576 if jetstream else 1048576}",
    ]
    if jetstream:
        lines.append(f"jetstream {{store_dir: {json.dumps(str(out / 'jetstream'))}}}")
        lines.append(f"# worker group {group}: {partitions} partitions (serve --partitions)")
        lines.append(server_mapping(partitions, prefix).rstrip("\n"))
    lines += ["authorization {", "  users = [", *entries, "  ]", "}", ""]
    config = out / "nats-server.conf"
    config.write_text("\n".join(lines), encoding="utf-8")
    return NatsFiles(config, seeds, keys)


def mosquitto_hash(password: str, salt: bytes | None = None) -> str:
    """Mosquitto 2.0's password-file hash: ``$7$<iterations>$<salt b64>$<hash b64>``.

    PBKDF2-HMAC-SHA512 over the password with a 12-byte salt, as ``mosquitto_passwd``
    writes it (so the file can be made where that tool is not installed).
    """
    salt = secrets.token_bytes(12) if salt is None else salt
    digest = hashlib.pbkdf2_hmac("sha512", password.encode(), salt, MOSQUITTO_ITERATIONS)
    b64 = base64.b64encode
    return f"$7${MOSQUITTO_ITERATIONS}${b64(salt).decode()}${b64(digest).decode()}"


@dataclass(frozen=True)
class MosquittoFiles:
    """What :func:`mosquitto_config` wrote.

    Attributes
    ----------
    config : Path
        The Mosquitto configuration (``mosquitto -c``).
    password_file, acl_file : Path
        The hashed passwords and the ACL it names.
    passwords : dict
        User name -> the file holding its password (0600).
    """

    config: Path
    password_file: Path
    acl_file: Path
    passwords: dict[str, Path] = field(default_factory=dict)


def mosquitto_acl(prefix: str = PREFIX) -> str:
    """The ACL: patterns for the buses (user = vehicle id), the service's and displays'."""
    p = prefix
    return "\n".join(
        [
            "# written by busenergy security mosquitto-config",
            "# every bus (user name = its vehicle id): its own subjects, its own acks only",
            f"pattern write {p}/telemetry/%u",
            f"pattern write {p}/predictions/%u",
            f"pattern write {p}/trips/%u",
            f"pattern read {p}/ack/%u/#",
            "",
            f"user {SERVICE_USER}",
            f"topic read {p}/telemetry/+",
            f"topic write {p}/predictions/+",
            f"topic write {p}/trips/+",
            f"topic write {p}/alerts/+",
            f"topic write {p}/ack/#",
            f"topic write {p}/deadletter/#",
            "",
            f"user {DISPLAY_USER}",
            f"topic read {p}/predictions/+",
            f"topic read {p}/trips/+",
            f"topic read {p}/alerts/+",
            "",
        ]
    )


def mosquitto_config(
    vehicle_ids: list[str],
    out: Path,
    prefix: str = PREFIX,
    listen: str = "127.0.0.1:1883",
    run_as: str | None = None,
) -> MosquittoFiles:
    """Write ``out/mosquitto.conf``, ``out/passwd``, ``out/acl`` and ``out/<user>.password``.

    Parameters
    ----------
    vehicle_ids : list of str
        The fleet (each a user; the ACL's patterns give it only its own topics).
    out : Path
        Folder to write into (created; password files 0600).
    prefix : str
        The deployment's topic prefix (``--subject-prefix``).
    listen : str
        ``HOST:PORT`` of the listener.
    run_as : str, optional
        Mosquitto's ``user`` (the account it runs as when started as root; default its
        own, ``mosquitto``, which must be able to read ``passwd``: ``chown mosquitto``).

    Returns
    -------
    MosquittoFiles
        The paths.
    """
    check_prefix(prefix)
    for vid in vehicle_ids:
        check_vehicle_id(vid)
    out = Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    host, _, port = listen.rpartition(":")
    if not host or not port.isdigit():
        raise InputError(f"--listen {listen!r}: expected HOST:PORT, e.g. 127.0.0.1:1883")
    passwords: dict[str, Path] = {}
    lines = []
    for name in (SERVICE_USER, DISPLAY_USER, *vehicle_ids):
        password = secrets.token_urlsafe(24)
        path = out / f"{name}.password"
        _write_secret(path, password + "\n")
        passwords[name] = path
        lines.append(f"{name}:{mosquitto_hash(password)}")
    password_file = out / "passwd"
    _write_secret(password_file, "\n".join(lines) + "\n")
    acl_file = out / "acl"
    acl_file.write_text(mosquitto_acl(prefix), encoding="utf-8")
    config = out / "mosquitto.conf"
    config.write_text(
        "\n".join(
            [
                f"# written by busenergy security mosquitto-config: prefix {prefix}, "
                f"{len(vehicle_ids)} vehicles",
                f"listener {int(port)} {host}",
                "allow_anonymous false",
                f"password_file {password_file}",
                f"acl_file {acl_file}",
                "max_packet_size 1100000",
                *([f"user {run_as}"] if run_as else []),
                "",
            ]
        ),
        encoding="utf-8",
    )
    return MosquittoFiles(config, password_file, acl_file, passwords)


__all__ = [
    "DISPLAY_USER",
    "MOSQUITTO_ITERATIONS",
    "SERVICE_USER",
    "MosquittoFiles",
    "NatsFiles",
    "bus_permissions",
    "mosquitto_acl",
    "mosquitto_config",
    "mosquitto_hash",
    "nats_config",
    "new_user_seed",
    "read_vehicle_ids",
    "service_inbox",
    "worker_permissions",
]
