"""What the page keeps of a tab's input: in range as sent, out of range clamped, no value
for the widget refused for the last good one."""

import math

from hmc_app.teleop.input_guard import checked_input


def test_a_slider_keeps_values_in_range_clamps_others_and_refuses_non_numbers():
    assert checked_input(3.0, 1.0, lo=0.0, hi=10.0) == (3.0, "ok")
    assert checked_input(1e12, 1.0, lo=0.0, hi=10.0) == (10.0, "clamped")
    assert checked_input(-1e12, 1.0, lo=0.0, hi=10.0) == (0.0, "clamped")
    for bad in (math.nan, math.inf, -math.inf, "3", None, [1, 2], True):
        assert checked_input(bad, 1.0, lo=0.0, hi=10.0) == (1.0, "refused"), bad


def test_a_dropdown_keeps_only_its_options_and_a_number_input_its_type():
    assert checked_input("seen", "unseen", options=("seen", "unseen")) == ("seen", "ok")
    assert checked_input("../../etc", "seen", options=("seen", "unseen")) == ("seen", "refused")
    kept, verdict = checked_input(1e12, 7, lo=0, hi=10**6)
    assert (kept, verdict) == (10**6, "clamped") and isinstance(kept, int)
    assert checked_input("a name", "episode") == ("a name", "ok")  # text: sanitised where it is used
