"""A replay's pace (localmap.replay.Pace) on a clock the test drives: the recorded spacing at
``rate``, and a late message slips the clock instead of starting a burst that a mapper's
scan-rate ceiling would throttle (the last grid of a replay went missing that way)."""

from __future__ import annotations

from pytest import approx

from localmap.replay import Pace

MS = 1_000_000  # ns


def test_on_time_messages_keep_the_recorded_spacing_at_the_rate() -> None:
    pace = Pace(2.0)
    assert pace.wait_s(1000 * MS, now=50.0) == 0.0  # the first goes at once
    assert pace.wait_s(1100 * MS, now=50.0) == approx(0.05)  # 100 ms recorded, 2x as fast
    assert pace.wait_s(1300 * MS, now=50.05) == approx(0.1)
    assert pace.behind_s == 0.0


def test_a_late_message_slips_the_clock_so_the_next_keep_their_spacing() -> None:
    pace = Pace(1.0)
    pace.wait_s(0, now=10.0)
    # Scans 100 ms apart; the reader was held up 350 ms before the second one.
    assert pace.wait_s(100 * MS, now=10.45) == 0.0  # late: sent at once
    assert pace.behind_s == approx(0.35)
    # The next ones keep 100 ms from it, where the old schedule had them all due at once.
    assert pace.wait_s(200 * MS, now=10.45) == approx(0.1)
    assert pace.wait_s(300 * MS, now=10.55) == approx(0.1)
    assert pace.behind_s == approx(0.35)


def test_span_counts_from_the_passs_first_message() -> None:
    pace = Pace(1.0)
    assert pace.span_s(5 * MS) == 0.0
    pace.wait_s(5 * MS, now=0.0)
    assert pace.span_s(2005 * MS) == approx(2.0)
