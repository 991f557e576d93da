"""The publisher's loop with a fake uplink, clock and sleep: window, order, retries, pace."""

from __future__ import annotations

import asyncio

import pandas as pd
import pytest

from busenergy.telemetry.readers import table_from_frame
from busenergy.uplink import Ack, UplinkError
from busenergy.uplink.publish import Item, PublishError, PublishSettings, publish_items, table_items
from busenergy.wire import decode_batch
from tests.synth import make_day


class Clock:
    def __init__(self) -> None:
        self.now = 0.0
        self.slept: list[float] = []

    def __call__(self) -> float:
        return self.now

    async def sleep(self, dt: float) -> None:
        self.slept.append(dt)
        self.now += dt
        await asyncio.sleep(0)


class FakeUplink:
    """A service behind a link: dedupes by (vehicle, seq), records arrivals, can fail."""

    url = "fake://service"

    def __init__(self, fail=None, latency_s: float = 0.0, ordered: bool = True) -> None:
        self.ordered = ordered
        self.fail = fail or (lambda index, attempt: None)
        self.latency_s = latency_s
        self.inflight = 0
        self.max_inflight = 0
        self.arrived: list[int] = []  # item index of each first arrival
        self.attempts: dict[int, int] = {}
        self.seen: set[int] = set()
        self.per_vehicle: dict[str, int] = {}
        self.max_per_vehicle = 0

    async def deliver(self, kind: str, vehicle_id: str, payload: bytes) -> Ack:
        index = int(payload)
        attempt = self.attempts[index] = self.attempts.get(index, 0) + 1
        self.inflight += 1
        self.max_inflight = max(self.max_inflight, self.inflight)
        self.per_vehicle[vehicle_id] = self.per_vehicle.get(vehicle_id, 0) + 1
        self.max_per_vehicle = max(self.max_per_vehicle, self.per_vehicle[vehicle_id])
        try:
            await asyncio.sleep(self.latency_s)
            error = self.fail(index, attempt)
            if isinstance(error, Exception):
                raise error
            if isinstance(error, Ack):
                return error
            if index in self.seen:
                return Ack("duplicate", vehicle_id, seq=index)
            self.seen.add(index)
            self.arrived.append(index)
            return Ack("accepted", vehicle_id, seq=index)
        finally:
            self.inflight -= 1
            self.per_vehicle[vehicle_id] -= 1

    async def send(self, kind: str, vehicle_id: str, payload: bytes) -> None:
        (await self.deliver(kind, vehicle_id, payload)).raise_for_outcome(self.url)

    async def close(self) -> None:
        pass


def items(n: int, step_s: float = 1.0) -> list[Item]:
    return [Item(i, i * step_s, "bus7", i, str(i).encode(), 10) for i in range(n)]


async def test_window_bounds_the_unacknowledged_batches():
    up = FakeUplink(latency_s=0.001)
    result = await publish_items(up, items(200), PublishSettings(speed=0, window=8))
    assert up.max_inflight == 8
    assert up.arrived == list(range(200))
    assert result.batches == 200 and result.samples == 2000
    assert result.outcomes == {"accepted": 200}
    assert result.retries == 0


async def test_unordered_link_one_batch_per_vehicle_in_flight():
    """Over HTTP (requests overtake each other) each vehicle has one batch in flight; the
    window is shared by the vehicles."""
    fleet = [Item(i, i / 4, f"bus{i % 4}", i // 4, str(i).encode(), 10) for i in range(200)]
    up = FakeUplink(latency_s=0.001, ordered=False)
    result = await publish_items(up, fleet, PublishSettings(speed=0, window=8))
    assert up.max_per_vehicle == 1
    assert up.max_inflight == 4
    assert result.batches == 200
    for v in range(4):
        mine = [i for i in up.arrived if i % 4 == v]
        assert mine == sorted(mine)


async def test_link_down_resends_in_order_nothing_overtakes():
    """Everything fails for a while (a broker restart): batches arrive in order, each once."""
    clock = Clock()
    failures = []

    def fail(index: int, attempt: int):
        if index >= 50 and clock.now < 5.0:  # down from batch 50 for 5 s
            failures.append(index)
            return UplinkError("link down")
        return None

    up = FakeUplink(fail, latency_s=0.001)
    result = await publish_items(
        up, items(300), PublishSettings(speed=0, window=16), clock=clock, sleep=clock.sleep
    )
    assert up.arrived == list(range(300))
    assert result.batches == 300
    assert result.failures == len(failures) == result.retries
    first_round = failures[: failures.index(50, 1)]  # those in flight failed together
    assert first_round == list(range(50, 50 + len(first_round)))
    assert 1 < len(first_round) <= 16
    assert set(failures[len(first_round) :]) == {50}  # then one probe at a time
    # backing off: 0.1, 0.2, 0.4 ... s between rounds, capped at 2 s
    assert clock.slept[:3] == [0.1, 0.2, 0.4]
    assert max(clock.slept) == 2.0


async def test_one_lost_ack_resent_within_the_window():
    """One batch's ack times out while its successors succeed: it is sent again before any
    new batch, so no batch ever gets further than the window ahead of a missing one."""

    def fail(index: int, attempt: int):
        return UplinkError("no ack in time") if index == 20 and attempt == 1 else None

    up = FakeUplink(fail, latency_s=0.001)
    result = await publish_items(up, items(100), PublishSettings(speed=0, window=16))
    assert sorted(up.arrived) == list(range(100))
    where = up.arrived.index(20)
    assert all(i < 20 + 16 for i in up.arrived[:where])
    assert result.retries == 1
    assert result.outcomes == {"accepted": 100}


async def test_lost_ack_of_a_batch_that_arrived_is_a_duplicate():
    def fail(index: int, attempt: int):
        return None

    up = FakeUplink(fail)
    up.seen.add(5)  # it got there before; the ack was lost
    result = await publish_items(up, items(10), PublishSettings(speed=0))
    assert result.outcomes == {"accepted": 9, "duplicate": 1}


async def test_unavailable_is_retried():
    def fail(index: int, attempt: int):
        return Ack("unavailable", error="the service is stopping") if attempt < 3 else None

    up = FakeUplink(fail)
    clock = Clock()
    result = await publish_items(
        up, items(3), PublishSettings(speed=0), clock=clock, sleep=clock.sleep
    )
    assert up.arrived == [0, 1, 2]
    assert result.retries == 6


async def test_gives_up_when_nothing_is_acknowledged():
    up = FakeUplink(lambda i, a: UplinkError("cannot reach fake://service (refused)"))
    clock = Clock()
    with pytest.raises(
        PublishError, match=r"nothing acknowledged by fake://service for 3 s"
    ) as info:
        await publish_items(
            up, items(5), PublishSettings(speed=0, give_up_s=3.0), clock=clock, sleep=clock.sleep
        )
    assert "for 3 s: cannot reach fake://service (refused); check" in str(info.value)
    assert "busenergy serve" in str(info.value)
    assert 3.0 < clock.now < 6.0


async def test_rejected_batch_stops_at_once():
    up = FakeUplink(lambda i, a: Ack("rejected", error="wire version 9") if i == 2 else None)
    with pytest.raises(PublishError, match="rejected batch 2 of bus7: wire version 9") as info:
        await publish_items(up, items(10), PublishSettings(speed=0, window=1))
    assert not info.value.transient


async def test_non_transient_uplink_error_stops_at_once():
    up = FakeUplink(lambda i, a: UplinkError("takes telemetry only", transient=False))
    with pytest.raises(PublishError, match="takes telemetry only"):
        await publish_items(up, items(3), PublishSettings(speed=0))


@pytest.mark.parametrize(("speed", "expected_s"), [(1.0, 9.0), (10.0, 0.9), (0.0, 0.0)])
async def test_pace(speed, expected_s):
    """Batches due 1 s apart: real time takes 9 s for 10 of them, 10x 0.9 s, speed 0 none."""
    up = FakeUplink()
    clock = Clock()
    result = await publish_items(
        up, items(10), PublishSettings(speed=speed), clock=clock, sleep=clock.sleep
    )
    assert sum(clock.slept) == pytest.approx(expected_s)
    assert result.elapsed_s == pytest.approx(expected_s)
    assert up.arrived == list(range(10))


def test_table_items_interleave_vehicles_in_time_order():
    a = make_day(vehicle_id="bus-a", n_trips=1, length_m=500.0, seed=1)
    b = make_day(vehicle_id="bus-b", n_trips=1, length_m=500.0, seed=2, t0=1_700_000_000.55)
    frame = pd.concat([a, b], ignore_index=True).sort_values("time", kind="stable")
    got = list(table_items(table_from_frame(frame)))
    batches = [decode_batch(it.payload) for it in got]
    firsts = [bt.samples[0].time for bt in batches]
    assert firsts == sorted(firsts)
    assert [it.index for it in got] == list(range(len(got)))
    for vid in ("bus-a", "bus-b"):
        seqs = [bt.seq for bt in batches if bt.vehicle_id == vid]
        assert seqs == list(range(len(seqs)))
    assert len({bt.boot_id for bt in batches}) == 1
    assert sum(it.n_samples for it in got) == len(frame)
    assert {it.vehicle_id for it in got} == {"bus-a", "bus-b"}
    # a second run is a new boot
    again = decode_batch(next(iter(table_items(table_from_frame(frame)))).payload)
    assert again.boot_id != batches[0].boot_id


def test_settings_are_checked():
    with pytest.raises(ValueError, match="speed must be >= 0"):
        PublishSettings(speed=-1)
    with pytest.raises(ValueError, match="window must be in 1..1000"):
        PublishSettings(window=0)
    with pytest.raises(ValueError, match="decimals must be one of exact, sensor"):
        PublishSettings(decimals="fine")
