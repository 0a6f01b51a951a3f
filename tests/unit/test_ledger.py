"""The loss ledger (common/ledger.py): gaps, restarts and repeats from seq numbers alone."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from common.ledger import MAX_CAUSES, OTHER, SeqLedger, StreamLedger


@given(st.lists(st.booleans(), min_size=1, max_size=300), st.integers(0, 10_000))
def test_one_run_received_and_gaps_add_up_to_what_was_sent_since_the_first(
    kept: list[bool], start: int
) -> None:
    """A publisher sends start, start+1, ...; whatever subset arrives, every number from the
    first received to the last is either received or a gap."""
    ledger = SeqLedger()
    got = [start + i for i, keep in enumerate(kept) if keep]
    for seq in got:
        ledger.received("scan", seq)
    s = ledger.get("scan")
    if not got:
        assert s == StreamLedger()
        return
    assert s.received == len(got)
    assert s.received + s.gaps == got[-1] - got[0] + 1
    assert (s.restarts, s.repeats, s.last_seq) == (0, 0, got[-1])


def test_a_gap_is_returned_where_it_is_found() -> None:
    ledger = SeqLedger()
    assert [ledger.received("grid", q) for q in (5, 6, 9, 10, 14)] == [0, 0, 2, 0, 3]
    assert ledger.get("grid").gaps == 5


def test_a_restarted_publisher_numbers_from_zero_so_its_first_missing_ones_are_gaps() -> None:
    ledger = SeqLedger()
    for seq in (100, 101, 102, 3, 4):  # the scanner restarted; its 0, 1, 2 never came
        ledger.received("scan", seq)
    s = ledger.get("scan")
    assert (s.received, s.restarts, s.gaps, s.last_seq) == (5, 1, 3, 4)


def test_a_repeat_is_counted_apart_and_is_no_gap() -> None:
    ledger = SeqLedger()
    for seq in (7, 7, 8):  # a late joiner's cached copy, then the live one
        ledger.received("grid", seq)
    s = ledger.get("grid")
    assert (s.received, s.repeats, s.gaps, s.restarts) == (3, 1, 0, 0)


def test_streams_are_kept_apart_and_bounded() -> None:
    ledger = SeqLedger(max_streams=2)
    ledger.received("scan/front", 0)
    ledger.received("scan/rear", 0)
    ledger.received("scan/front", 2)
    ledger.received("scan/invented", 0)  # past the bound: counted, never kept
    snap = ledger.snapshot()
    assert set(snap) == {"scan/front", "scan/rear"}
    assert (snap["scan/front"].gaps, snap["scan/rear"].gaps) == (1, 0)
    assert ledger.untracked == 1


def test_causes_are_counted_and_bounded() -> None:
    ledger = SeqLedger()
    ledger.lost("scan", "replaced")
    ledger.lost("scan", "replaced", 2)
    ledger.lost("scan", "throttled")
    ledger.lost("scan", "nothing", 0)
    for i in range(MAX_CAUSES + 3):
        ledger.lost("odom", f"cause{i}")
    assert ledger.get("scan").lost == {"replaced": 3, "throttled": 1}
    assert ledger.get("scan").lost_total == 4
    odom = ledger.get("odom").lost
    assert len(odom) == MAX_CAUSES + 1 and odom[OTHER] == 3


def test_a_producer_counts_what_went_out_and_what_could_not() -> None:
    ledger = SeqLedger()
    for seq in range(5):
        ledger.published("grid", seq)
    ledger.lost("grid", "put_failed")
    s = ledger.get("grid")
    assert (s.published, s.last_seq, s.lost) == (5, 4, {"put_failed": 1})
    assert s.describe() == "published 5 put_failed 1"
    assert StreamLedger().describe() == "nothing yet"


def test_snapshots_are_copies() -> None:
    ledger = SeqLedger()
    ledger.lost("scan", "malformed")
    snap = ledger.snapshot()
    snap["scan"].lost["malformed"] = 99
    ledger.get("scan").lost["malformed"] = 98
    assert ledger.get("scan").lost == {"malformed": 1}


def test_an_arrival_whose_seq_was_not_read_fills_the_next_gap_instead_of_counting_as_one() -> None:
    """A rate ceiling refuses payloads before decoding them: they arrived, so the jump over
    them in the seq is no loss on the way."""
    ledger = SeqLedger()
    ledger.received("scan", 10)
    for _ in range(3):  # 11, 12, 13 arrived and were throttled unread
        ledger.received("scan", None)
        ledger.lost("scan", "throttled")
    ledger.received("scan", 15)  # 14 never came
    s = ledger.get("scan")
    assert (s.received, s.gaps, s.lost) == (5, 1, {"throttled": 3})
    assert s.received + s.gaps == 15 - 10 + 1
    ledger.received("scan", None)  # a stranger's junk: it cannot make a gap negative
    ledger.received("scan", 16)
    assert ledger.get("scan").gaps == 1
