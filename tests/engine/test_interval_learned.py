"""The 90 % interval learned where the system runs (issue 12 point 6, engine/interval.py):
recording the projection at the table points, the trip's errors, the window's conformal
tables, the adaptive levels, the stored state (memory, SQLite) and its refusal when corrupt,
and ``--interval FILE``."""

from __future__ import annotations

import json
import math

import pytest

from busenergy.engine.interval import (
    IntervalBook,
    RouteInterval,
    interval_book,
    load_interval_file,
    record_points,
    trip_errors_pct,
    window_tables,
)
from busenergy.engine.settings import (
    DEFAULT_INTERVAL_HIGH_PCT,
    DEFAULT_INTERVAL_LOW_PCT,
    EngineSettings,
)
from busenergy.errors import InputError
from busenergy.store import open_store
from busenergy.store.memory import MemoryStore

N = 11
NAN = math.nan


def test_record_points_takes_the_first_projection_at_or_past_each_point():
    pts = [NAN] * N
    k = record_points(pts, 0, 0.0, 10.0)  # departure: point 0 only
    assert k == 1 and pts[0] == 10.0 and math.isnan(pts[1])
    k = record_points(pts, k, 0.09, 11.0)  # not yet at 0.1
    assert k == 1
    k = record_points(pts, k, 0.31, 12.0)  # jumps over 0.1, 0.2, 0.3 at once
    assert k == 4 and pts[1:4] == [12.0, 12.0, 12.0]
    k = record_points(pts, k, 0.35, 99.0)  # 0.3 is taken: the first one stays
    assert k == 4 and pts[3] == 12.0
    k = record_points(pts, k, NAN, 99.0)  # NaN progress records nothing
    assert k == 4
    k = record_points(pts, k, 1.2, 13.0)  # beyond the end: the rest, and no further
    assert k == N and pts[-1] == 13.0
    assert record_points(pts, k, 2.0, 14.0) == N


def test_trip_errors_in_percent_of_normative():
    e = trip_errors_pct(110.0, -100.0, [100.0, NAN, 120.0])
    assert e is not None
    assert e[0] == pytest.approx(10.0) and math.isnan(e[1]) and e[2] == pytest.approx(-10.0)
    assert trip_errors_pct(NAN, 100.0, [100.0]) is None
    assert trip_errors_pct(100.0, 0.0, [100.0]) is None
    assert trip_errors_pct(100.0, 100.0, [NAN, NAN]) is None


def test_window_tables_are_conformal_order_statistics():
    # 19 trips: rank ceil(0.95 * 20) = 19, the largest; 39 trips: rank 38 of 39
    window = [tuple([float(i)] * N) for i in range(1, 20)]
    lo, hi = window_tables(window, [0.9] * N)
    assert lo[0] == 1.0 and hi[0] == 19.0
    window = [tuple([float(i)] * N) for i in range(1, 40)]
    lo, hi = window_tables(window, [0.9] * N)
    assert lo[0] == 2.0 and hi[0] == 38.0
    lo, hi = window_tables(window, [0.5] * N)  # a lower level: a narrower band
    assert lo[0] == 10.0 and hi[0] == 30.0
    # a point no trip reached takes its neighbour's values
    holes = [tuple([1.0] * 5 + [NAN] * 6), tuple([3.0] * 5 + [NAN] * 6)]
    lo, hi = window_tables(holes, [0.9] * N)
    assert lo[10] == 1.0 and hi[10] == 3.0
    assert window_tables([tuple([NAN] * N)], [0.9] * N) is None


def _book(store=None, **kw) -> IntervalBook:
    return IntervalBook(store, DEFAULT_INTERVAL_LOW_PCT, DEFAULT_INTERVAL_HIGH_PCT, **kw)


def test_default_band_until_enough_trips_then_learned():
    book = _book(min_trips=3, window_trips=5, adapt_rate=0.0)
    for i in range(2):
        book.observe("R", [float(i)] * N)
        lo, hi, ok = book.tables("R")
        assert not ok and lo == DEFAULT_INTERVAL_LOW_PCT and hi == DEFAULT_INTERVAL_HIGH_PCT
    book.observe("R", [2.0] * N)
    lo, hi, ok = book.tables("R")
    assert ok and lo == (0.0,) * N and hi == (2.0,) * N
    assert book.tables("other")[2] is False  # per route
    # the window is bounded: after 5 more trips the first ones are gone
    for _ in range(5):
        book.observe("R", [5.0] * N)
    assert len(book.routes["R"].window) == 5
    assert book.tables("R")[0] == (5.0,) * N


def test_levels_adapt_to_misses():
    book = _book(min_trips=1, window_trips=50, adapt_rate=0.05)
    book.observe("R", [0.0] * N)  # not calibrated yet: no adaptation
    assert book.routes["R"].levels == [0.9] * N
    book.observe("R", [50.0] * N)  # outside [0, 0]: a miss at every point
    assert book.routes["R"].levels[0] == pytest.approx(0.9 + 0.05 * 0.9)
    lo, hi, _ = book.tables("R")
    book.observe("R", [(lo[0] + hi[0]) / 2] * N)  # inside: the level falls a little
    assert book.routes["R"].levels[0] == pytest.approx(0.9 + 0.05 * 0.9 - 0.05 * 0.1)
    # bounded: ever larger errors miss every time
    for i in range(100):
        book.observe("R", [1e3 * (i + 1)] * N)
    assert book.routes["R"].levels[0] == pytest.approx(0.995)


def test_not_learned_uses_the_given_tables_flagged_calibrated():
    book = _book(learned=False)
    book.observe("R", [1.0] * N)
    assert book.tables("R") == (DEFAULT_INTERVAL_LOW_PCT, DEFAULT_INTERVAL_HIGH_PCT, True)
    assert "R" not in book.routes


@pytest.mark.parametrize("kind", ["memory", "sqlite"])
def test_state_survives_the_store_and_a_corrupt_one_is_refused(tmp_path, kind):
    store = MemoryStore() if kind == "memory" else open_store(str(tmp_path / "s.sqlite"))
    book = _book(store, min_trips=2, window_trips=10)
    for e in ([1.0] * N, [NAN] + [2.0] * (N - 1), [3.0] * N):
        book.observe("R", e)
    again = _book(store, min_trips=2, window_trips=10)  # a new process on the same store
    assert again.tables("R") == book.tables("R")
    assert again.tables("R")[2]
    assert list(again.routes["R"].window) == list(book.routes["R"].window) or math.isnan(
        again.routes["R"].window[1][0]
    )
    assert again.routes["R"].levels == book.routes["R"].levels
    # corrupt it: the checksum no longer matches
    text = store.load_interval_state("R")
    outer = json.loads(text)
    outer["body"] = outer["body"].replace('"trips_seen":3', '"trips_seen":4')
    store.save_interval_state("R", json.dumps(outer))
    third = _book(store, min_trips=2, window_trips=10)
    lo, hi, ok = third.tables("R")
    assert not ok and lo == DEFAULT_INTERVAL_LOW_PCT
    assert len(third.problems) == 1 and "checksum" in third.problems[0]
    assert "default band" in third.problems[0]
    if kind == "sqlite":
        store.close()


def test_from_json_refuses_foreign_shapes():
    state = _book(min_trips=1).routes
    book = _book(min_trips=1)
    book.observe("R", [1.0] * N)
    text = book.routes["R"].to_json()
    assert not state
    with pytest.raises(ValueError, match="points"):
        RouteInterval.from_json(text, N + 1, 10)
    with pytest.raises(ValueError, match="malformed"):
        RouteInterval.from_json("{}", N, 10)
    with pytest.raises(ValueError, match="malformed"):
        RouteInterval.from_json("not json", N, 10)


def test_settings_make_the_book_and_check_their_ranges():
    book = interval_book(None, EngineSettings(interval_window_trips=7, interval_min_trips=2))
    assert book.window_trips == 7 and book.min_trips == 2 and book.learned
    with pytest.raises(InputError, match="interval_min_trips"):
        EngineSettings(interval_min_trips=0)
    with pytest.raises(InputError, match="interval_min_trips"):
        EngineSettings(interval_min_trips=20, interval_window_trips=10)
    with pytest.raises(InputError, match="interval_adapt_rate"):
        EngineSettings(interval_adapt_rate=math.nan)


def test_interval_file(tmp_path):
    good = tmp_path / "interval.json"
    good.write_text(
        json.dumps({"interval_low_pct": [-1.0] * N, "interval_high_pct": [2.0] * N, "x": 1})
    )
    fields = load_interval_file(good)
    s = EngineSettings(**fields)
    assert s.interval_low_pct == (-1.0,) * N and not s.interval_learned
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"interval_low_pct": [1.0] * N}))
    with pytest.raises(InputError, match="not an interval.json"):
        load_interval_file(bad)
    with pytest.raises(InputError, match="cannot read"):
        load_interval_file(tmp_path / "missing.json")


def test_a_state_another_process_changed_is_read_again_an_unchanged_one_is_not(
    tmp_path, monkeypatch
):
    """Two books on one store (two group workers): each trip observed starts from the
    stored state, so neither loses the other's trips; a state nobody else changed is not
    parsed again, and a change whose save failed is not kept in memory."""
    from busenergy.engine.interval import RouteInterval

    store = open_store(str(tmp_path / "s.sqlite"))
    a = _book(store, min_trips=2, window_trips=10)
    b = _book(store, min_trips=2, window_trips=10)
    a.observe("R", [1.0] * N)
    b.observe("R", [2.0] * N)  # b reads a's trip first
    a.observe("R", [3.0] * N)  # a reads b's
    assert [e[0] for e in a.routes["R"].window] == [1.0, 2.0, 3.0]
    assert a.routes["R"].trips_seen == 3
    parsed = []
    original = RouteInterval.from_json

    def counted(text, n, w):
        parsed.append(1)
        return original(text, n, w)

    monkeypatch.setattr(RouteInterval, "from_json", staticmethod(counted))
    a.observe("R", [4.0] * N)  # unchanged since a saved it: not parsed
    assert parsed == []
    b.observe("R", [5.0] * N)  # changed by a: parsed
    assert parsed == [1]
    assert [e[0] for e in b.routes["R"].window] == [1.0, 2.0, 3.0, 4.0, 5.0]

    def failing(route_id, text):
        raise RuntimeError("store down")

    monkeypatch.setattr(store, "save_interval_state", failing)
    with pytest.raises(RuntimeError):
        b.observe("R", [6.0] * N)
    monkeypatch.undo()
    b.observe("R", [7.0] * N)  # the unsaved trip 6 is gone, as in the store
    assert [e[0] for e in b.routes["R"].window] == [1.0, 2.0, 3.0, 4.0, 5.0, 7.0]
    store.close()
