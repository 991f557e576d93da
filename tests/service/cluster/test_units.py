"""The group's pieces without servers: settings, names, checkpoints, ingest order, states."""

from __future__ import annotations

import math

import pytest

from busenergy.errors import InputError
from busenergy.records import TelemetryBatch
from busenergy.service.cluster.checkpoint import (
    Checkpoint,
    CheckpointError,
    sequencer_from_state,
    sequencer_state,
)
from busenergy.service.cluster.service import status_from_json, status_to_json
from busenergy.service.cluster.settings import (
    ClusterSettings,
    server_mapping,
    server_partition,
    vehicle_key,
)
from busenergy.service.core import VehicleStatus
from busenergy.service.ingest import OrderSettings, Outcome, Sequencer
from tests.service.cluster.harness import NATS_SERVER, nats_server
from tests.service.conftest import batches_of


def test_settings_check_their_ranges() -> None:
    s = ClusterSettings(group="g1")
    assert s.partition_subject(3) == "busenergy.telemetry.*.3"
    assert s.lease_bucket == "busenergy-leases-g1"
    for bad in (
        {"group": "a.b"},
        {"group": "g", "partitions": 0},
        {"group": "g", "renew_s": 7.0},
        {"group": "g", "ack_wait_s": 5.0},
        {"group": "g", "checkpoint_every": 0},
    ):
        with pytest.raises(InputError):
            ClusterSettings(**bad)  # type: ignore[arg-type]


def test_server_mapping_names_the_partitions() -> None:
    text = server_mapping(8)
    assert '"busenergy.telemetry.*"' in text
    assert "{{partition(8,1)}}" in text and "{{wildcard(1)}}" in text


def test_vehicle_keys_are_one_token_and_distinct() -> None:
    assert vehicle_key("bus-7_a") == "bus-7_a"
    odd = ["bus:7", "bus 7", "x1", "bü"]
    keys = [vehicle_key(v) for v in odd]
    assert len(set(keys)) == len(keys)
    assert all(k.startswith("x") and k[1:].isalnum() for k in keys)


def _seq_after(batches: list[TelemetryBatch], order: list[int]) -> Sequencer:
    seq = Sequencer(OrderSettings(window=5, wait_s=1.0))
    for k in order:
        seq.offer(batches[k], 0.0)
    return seq


def test_sequencer_state_round_trip(live_day) -> None:  # type: ignore[no-untyped-def]
    bs = batches_of(live_day.iloc[:200])
    seq = _seq_after(bs, [0, 1, 2, 4, 3, 5])
    assert seq.held == 0
    copy = sequencer_from_state(sequencer_state(seq), seq.settings)
    for b in (bs[6], bs[5], bs[8], bs[7]):  # both go on alike
        assert copy.offer(b, 1.0)[0] == seq.offer(b, 1.0)[0]
    assert copy.offer(bs[2], 1.0)[0] is Outcome.DUPLICATE
    held = _seq_after(bs, [0, 2])
    with pytest.raises(ValueError, match="drains"):
        sequencer_state(held)


def test_checkpoint_round_trip_and_errors() -> None:
    ck = Checkpoint("bus:7", 123, False, math.nan, {"boot_id": "b", "next_seq": 4}, b"\x00snap")
    back = Checkpoint.decode(ck.encode())
    assert (back.vehicle_id, back.seq, back.has_drivetrain, back.snapshot) == (
        "bus:7",
        123,
        False,
        b"\x00snap",
    )
    assert math.isnan(back.last_seen)
    data = ck.encode()
    for bad in (b"", b"XXXX" + data[4:], data[:10]):
        with pytest.raises(CheckpointError):
            Checkpoint.decode(bad)
    other = data.replace(b'"v":1', b'"v":9')
    with pytest.raises(CheckpointError, match="format"):
        Checkpoint.decode(other)


def test_status_json_round_trip(live_day) -> None:  # type: ignore[no-untyped-def]
    sample = batches_of(live_day.iloc[:20])[0].samples[0]
    st = VehicleStatus("bus1", "T-A", "T-A-bus1-000001", "on_trip", 100.0, False, sample, None)
    back = status_from_json(status_to_json(st, "w0"), now=103.0, stale_after_s=5.0)
    assert back == st
    assert status_from_json(status_to_json(st, "w0"), now=106.0, stale_after_s=5.0).stale


def test_profile_tables_round_trip_exactly(memory_store) -> None:  # type: ignore[no-untyped-def]
    from busenergy.engine.snapshot import profile_digest
    from busenergy.service.cluster.checkpoint import decode_lookup, encode_lookup

    lookup = memory_store.load_profile("T-A", "base").lookup()
    back = decode_lookup(encode_lookup(lookup))
    assert back == lookup
    assert profile_digest(back) == profile_digest(lookup)
    with pytest.raises(CheckpointError):
        decode_lookup(encode_lookup(lookup)[:-8])


def test_prefix_names_the_stream_buckets_and_mapping() -> None:
    s = ClusterSettings(group="g1", prefix="depot2")
    assert ClusterSettings(group="g1").stream == "BUSENERGY_TELEMETRY"
    assert s.stream == "BUSENERGY_TELEMETRY_depot2"
    assert s.stream_subjects == "depot2.telemetry.>"
    assert s.partition_subject(1) == "depot2.telemetry.*.1"
    assert s.lease_bucket == "depot2-leases-g1"
    assert '"depot2.telemetry.*"' in server_mapping(4, "depot2")
    with pytest.raises(InputError, match="subject-prefix"):
        ClusterSettings(group="g1", prefix="a.b")


@pytest.mark.skipif(NATS_SERVER is None, reason="nats-server is not installed")
def test_server_partition_is_the_servers(tmp_path) -> None:
    """Where the server's mapping puts vehicles is where server_partition says (a bus's
    NATS permissions name its partition)."""
    import asyncio

    import nats
    from nats.js import api

    vids = [f"veh{k}" for k in range(40)] + ["bus-7", "x_y", "Ünï"]
    with nats_server(tmp_path, 5, "pt") as server:

        async def go() -> dict[str, int]:
            nc = await nats.connect(server.url)
            try:
                js = nc.jetstream()
                await js.add_stream(api.StreamConfig(name="PT", subjects=["pt.telemetry.>"]))
                for vid in vids:
                    await js.publish(f"pt.telemetry.{vid}", b"x")
                info = await js.stream_info("PT", subjects_filter=">")
                subjects = info.state.subjects or {}
                return {s.split(".")[2]: int(s.split(".")[3]) for s in subjects}
            finally:
                await nc.close()

        placed = asyncio.run(go())
    assert placed == {vid: server_partition(5, vid) for vid in vids}


def test_probe_ids_tell_every_other_partition_count() -> None:
    """The start-up probes of the server's mapping see any other count 1..1024: for each,
    some probe lands in another partition than ``--partitions`` expects."""
    from busenergy.service.cluster.settings import PROBE_IDS, PROBE_PREFIX, probe_ids

    for n in (1, 2, 4, 16, 1024):
        ids = probe_ids(n)
        assert all(int(i.removeprefix(PROBE_PREFIX)) < PROBE_IDS for i in ids)
        for m in range(1, 1025):
            if m != n:
                assert any(server_partition(m, i) != server_partition(n, i) for i in ids), (n, m)


def test_mapping_problem_names_what_to_do() -> None:
    """The probes' stored subjects: as expected (no problem), unmapped, another count."""
    from busenergy.service.cluster.settings import probe_ids
    from busenergy.service.cluster.worker import mapping_problem

    def stored(server_n: int | None, ids: list[str]) -> dict[str, str]:
        if server_n is None:
            return {i: f"p.telemetry.{i}" for i in ids}
        return {i: f"p.telemetry.{i}.{server_partition(server_n, i)}" for i in ids}

    ids = probe_ids(4)
    assert mapping_problem(4, "p", stored(4, ids)) == ""
    text = mapping_problem(4, "p", stored(None, ids))
    assert "does not map" in text and "nats-config --jetstream --partitions 4" in text
    text = mapping_problem(4, "p", stored(8, ids))
    assert "another number of partitions" in text or "8 partitions" in text
    assert "--partitions 4" in text and "restart nats-server" in text
    every = [f"_probe-{k}" for k in range(32)]
    text = mapping_problem(4, "p", stored(8, every))
    assert "maps p.telemetry.<vehicle_id> to 8 partitions" in text
    assert "with --partitions 8" in text


def test_shared_profiles_forget_and_age(memory_store) -> None:  # type: ignore[no-untyped-def]
    """The worker's profile cache reads a route again after forget_all, after
    remote_invalidate, and when cached longer than max_age_s; not otherwise."""
    from busenergy.service.cluster.service import SharedProfiles

    loads: list[str] = []

    class Counting:
        def load_profile(self, route_id: str, kind: str):  # type: ignore[no-untyped-def]
            loads.append(route_id)
            return memory_store.load_profile(route_id, kind)

    now = [0.0]
    cache = SharedProfiles(Counting(), max_age_s=10.0, clock=lambda: now[0])
    first = cache.active("T-A")
    assert first is not None
    n = len(loads)
    assert cache.active("T-A") is first and len(loads) == n  # cached
    cache.forget_all()
    assert cache.active("T-A") is not first and len(loads) > n
    n = len(loads)
    cache.remote_invalidate("T-A")
    cache.active("T-A")
    assert len(loads) > n
    n = len(loads)
    now[0] = 9.0
    cache.active("T-A")
    assert len(loads) == n
    now[0] = 20.0
    cache.active("T-A")
    assert len(loads) > n


def _covered(subject: str, patterns: list[str]) -> bool:
    """Whether a NATS subject matches one of ``patterns`` (``*`` a token, ``>`` the rest)."""
    tokens = subject.split(".")
    for pattern in patterns:
        ptoks = pattern.split(".")
        for k, p in enumerate(ptoks):
            if p == ">":
                if len(tokens) > k:
                    return True
                break
            if k >= len(tokens) or (p != "*" and p != tokens[k]):
                break
        else:
            if len(ptoks) == len(tokens):
                return True
    return False


def test_accounts_cover_the_alerts_and_the_groups_subjects() -> None:
    """The service (plain and as a group worker) may publish every alert, the display may
    read them; a worker may publish and read the group's events, probe the mapping,
    delete a probe and use the dead-letter bucket; nothing else is opened to a bus."""
    from busenergy.security.accounts import bus_permissions, worker_permissions
    from busenergy.service.cluster.settings import PROBE_IDS, PROBE_PREFIX

    s = ClusterSettings(group="g2", prefix="dp")
    pub, sub = worker_permissions("dp", "g2")
    for subject in (
        "dp.alerts.bus1",
        "dp.predictions.bus1",
        "dp.trips.bus1",
        "dp.deadletter.malformed",
        f"{s.events_subject}.w0.alert",
        f"{s.events_subject}.w0.prediction",
        s.profiles_subject,
        f"$JS.API.STREAM.MSG.DELETE.{s.stream}",
        f"$KV.{s.dead_bucket}.17",
        f"$JS.API.STREAM.INFO.KV_{s.dead_bucket}",
        f"dp.telemetry.{PROBE_PREFIX}0",
        f"dp.telemetry.{PROBE_PREFIX}{PROBE_IDS - 1}.3",
    ):
        assert _covered(subject, pub), subject
    for subject in (f"{s.events_subject}.w1.trip", s.profiles_subject):
        assert _covered(subject, sub), subject
    # a worker publishes no bus's telemetry, a probe id past the range is not open
    assert not _covered("dp.telemetry.bus1.0", pub)
    assert not _covered(f"dp.telemetry.{PROBE_PREFIX}{PROBE_IDS}.0", pub)
    bus = bus_permissions("bus1", "dp", 4)
    assert not _covered(f"{s.events_subject}.w0.prediction", bus["publish"])
    assert not _covered("dp.alerts.bus1", bus["publish"])


def test_nats_config_lets_the_display_read_alerts(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """In the written server configuration (plain and JetStream), the service's user may
    publish ``<prefix>.alerts.<id>`` and the display's user may read it."""
    import re

    from busenergy.security import nats_config

    for jetstream in (False, True):
        files = nats_config(["bus1"], tmp_path / str(jetstream), prefix="dp", jetstream=jetstream)
        text = files.config.read_text()
        users = re.findall(r"# (\S+)\n\s*\{nkey: \"[^\"]+\", permissions: \{(.*)\}\}", text)
        perms = dict(users)
        for user, action in (("busenergy-service", "publish"), ("busenergy-display", "subscribe")):
            allow = re.search(action + r": \{allow: \[([^\]]*)\]", perms[user])
            assert allow is not None, (user, perms[user])
            patterns = [p.strip().strip('"') for p in allow.group(1).split(",")]
            assert _covered("dp.alerts.bus1", patterns), (jetstream, user, patterns)


def test_alert_events_round_trip() -> None:
    """An alert as a worker publishes it on the events subject reads back equal (NaN as
    null and back)."""
    from busenergy.planning.alerts import Alert
    from busenergy.service.cluster.worker import _alert_from_json
    from busenergy.service.transports._common import encode_alert

    alert = Alert(
        vehicle_id="bus1",
        route_id="T-A",
        block_id="b1",
        state="raised",
        time=1.7e9,
        trip_id="t3",
        soc_now_pct=41.5,
        predicted_soc_pct=12.25,
        predicted_low_pct=math.nan,
        reserve_pct=15.0,
        arrival_s=1.7e9 + 3600.0,
        message="bus1 ends t3 below its reserve",
    )
    back = _alert_from_json(encode_alert(alert))
    assert math.isnan(back.predicted_low_pct)
    assert back == Alert(**{**alert.__dict__, "predicted_low_pct": back.predicted_low_pct})
    with pytest.raises(KeyError):
        _alert_from_json(b'{"vehicle_id": "bus1"}')
