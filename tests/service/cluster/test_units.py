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
