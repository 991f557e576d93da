"""The NATS transport against the machine's NATS server (and a private one for a crash).

Cases in tests/uplink/cases.py (shared with the other broker transport): ingest, ack and
outputs; duplicates and reordering; malformed messages; a stopping service; a broker that
crashes mid-publish and comes back.
"""

from __future__ import annotations

import pytest

from tests.uplink import cases
from tests.uplink.brokers import SHARED_NATS, private_broker, require_shared

KIND = "nats"


@pytest.fixture
def shared():
    require_shared(4222, "NATS server")
    return SHARED_NATS


async def test_nats_ingest_ack_and_outputs(shared, routes, history_day):
    await cases.case_ingest_ack_publish(KIND, shared, routes, history_day)


async def test_nats_duplicates_and_reordering_processed_once_in_order(shared, routes, history_day):
    await cases.case_duplicates_and_reordering(KIND, shared, routes, history_day)


async def test_nats_malformed_messages_counted_and_service_goes_on(shared, routes, history_day):
    await cases.case_malformed(KIND, shared, routes, history_day)


async def test_nats_stopping_service_answers_unavailable(shared, routes, history_day):
    await cases.case_stopping_service(KIND, shared, routes, history_day)


@pytest.mark.slow
async def test_nats_broker_restart_mid_publish_everything_arrives(tmp_path, routes, history_day):
    with private_broker(KIND, tmp_path / "broker") as broker:
        await cases.case_broker_restart(KIND, broker, routes, history_day)
