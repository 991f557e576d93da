"""(issue 12 point 6) The learned interval's per-route state in the store, SQLite and
PostgreSQL: replaced as trips end, read by a new process, refused when corrupt."""

from __future__ import annotations

import math

from busenergy.engine.interval import IntervalBook
from busenergy.engine.settings import DEFAULT_INTERVAL_HIGH_PCT, DEFAULT_INTERVAL_LOW_PCT
from busenergy.store import Store, open_store


def _book(store: Store) -> IntervalBook:
    return IntervalBook(
        store, DEFAULT_INTERVAL_LOW_PCT, DEFAULT_INTERVAL_HIGH_PCT, window_trips=4, min_trips=2
    )


def test_interval_state_round_trips_and_is_replaced(store: Store, store_url: str) -> None:
    assert store.load_interval_state("R") is None
    book = _book(store)
    for k in range(6):
        book.observe("R", [float(k)] * 10 + [math.nan])
    store.close()
    with open_store(store_url) as again:
        other = _book(again)
        lo, hi, ok = other.tables("R")
        assert ok and lo[0] == 2.0 and hi[0] == 5.0  # the last 4 trips only
        assert lo[10] == 2.0  # the point without errors takes its neighbour's
        assert other.routes["R"].trips_seen == 6
        assert other.tables("S")[2] is False
        again.save_interval_state("R", "{not json")
    with open_store(store_url) as third:
        book3 = _book(third)
        assert book3.tables("R") == (DEFAULT_INTERVAL_LOW_PCT, DEFAULT_INTERVAL_HIGH_PCT, False)
        assert "refused" in book3.problems[0] and "malformed" in book3.problems[0]
        book3.observe("R", [1.0] * 11)  # learning starts again, overwriting the bad row
        assert _book(third).routes == {} and _book(third).tables("R")[2] is False
        assert third.load_interval_state("R") is not None
