"""The contact detector's hysteresis and debounce, stated as two-sided properties: a switch never
comes before its condition has held for the debounce of its direction (safety), and it comes as soon
as it has (liveness: a detector that confirms late, or never, lets the slave plough in).
Also the switch count, reset, and what the constructor accepts and refuses.

Written against the mutation check (benchmarks/mutation.py).
"""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from teleop.contact import ContactDetector

DT = 0.001


@settings(max_examples=300, deadline=None)
@given(
    values=st.lists(st.sampled_from([-0.2, 0.0, 0.1, 0.2, 0.3, 0.35, 0.6]), min_size=1, max_size=300),
    enter=st.sampled_from([0.1, 0.3]),
    width=st.sampled_from([0.0, 0.1, 0.2]),
    enter_steps=st.integers(min_value=0, max_value=12),
    exit_steps=st.integers(min_value=0, max_value=12),
)
def test_a_switch_comes_exactly_when_its_condition_has_held_for_its_debounce(values, enter, width, enter_steps, exit_steps):
    exit_ = enter - width
    d = ContactDetector(enter, exit_, enter_steps * DT, exit_steps * DT)
    state, run_start, switches = False, None, 0
    for k, v in enumerate(values):
        t = k * DT
        wants = (v < exit_) if state else (v > enter)  # beyond the threshold of the other state
        run_start = (run_start if run_start is not None else t) if wants else None
        debounce = (exit_steps if state else enter_steps) * DT
        due = wants and t - run_start >= debounce - 1e-9
        changed = d.update(t, v)
        assert changed == due, (k, v, state)
        if changed:
            state, run_start, switches = not state, None, switches + 1
        assert d.in_contact == state
        assert d.switches == switches


def test_the_debounce_of_each_direction_is_its_own():
    d = ContactDetector(0.3, 0.1, enter_debounce_s=0.002, exit_debounce_s=0.005)
    samples = [0.5] * 3 + [0.0] * 6
    changes = [k for k, v in enumerate(samples) if d.update(k * DT, v)]
    assert changes == [2, 8]  # in after 2 ms above 0.3, out after 5 ms below 0.1


def test_a_dip_between_the_thresholds_restarts_the_debounce():
    d = ContactDetector(0.3, 0.1, enter_debounce_s=0.003, exit_debounce_s=0.0)
    samples = [0.5, 0.5, 0.5, 0.2, 0.5, 0.5, 0.5, 0.5]
    changes = [k for k, v in enumerate(samples) if d.update(k * DT, v)]
    assert changes == [7]  # counted again from k = 4


def test_values_at_a_threshold_do_not_switch():
    d = ContactDetector(0.3, 0.1, 0.0, 0.0)
    assert not d.update(0.0, 0.3)  # enter needs strictly above
    assert d.update(0.001, 0.30001)
    assert not d.update(0.002, 0.1)  # exit needs strictly below
    assert d.update(0.003, 0.09999)


def test_reset_leaves_contact_and_forgets_a_pending_change_but_keeps_the_count():
    d = ContactDetector(0.3, 0.1, enter_debounce_s=0.0, exit_debounce_s=0.003)
    assert d.update(0.0, 0.5) and d.in_contact and d.switches == 1
    d.update(0.001, 0.0)  # an exit pending since 1 ms
    d.reset()
    assert d.in_contact is False and d.switches == 1
    # out of contact now: entering is immediate, and the old pending exit is gone
    assert d.update(0.010, 0.5) and d.in_contact and d.switches == 2
    assert not d.update(0.011, 0.0)  # a new exit pending: counted from 11 ms, not from 1 ms
    assert not d.update(0.013, 0.0)
    assert d.update(0.014, 0.0) and d.switches == 3


def test_a_new_detector_is_out_of_contact_with_nothing_pending():
    d = ContactDetector(0.3, 0.1, enter_debounce_s=0.002, exit_debounce_s=0.0)
    assert d.in_contact is False and d.switches == 0
    assert not d.update(5.0, 0.5)  # the first sample above starts the debounce: no switch at once
    assert d.update(5.002, 0.5)


def test_the_constructor_accepts_equal_thresholds_and_zero_debounce_and_refuses_negative_debounce():
    d = ContactDetector(0.3, 0.3, 0.0, 0.0)
    assert (d.enter_threshold, d.exit_threshold, d.enter_debounce_s, d.exit_debounce_s) == (0.3, 0.3, 0.0, 0.0)
    with pytest.raises(ValueError, match="exit_threshold 0.4 must not exceed enter_threshold 0.3"):
        ContactDetector(0.3, 0.4, 0.0, 0.0)
    with pytest.raises(ValueError, match="debounce times must be >= 0, got -0.001 and 0.0"):
        ContactDetector(0.3, 0.1, -0.001, 0.0)
    with pytest.raises(ValueError, match="debounce times must be >= 0, got 0.0 and -0.001"):
        ContactDetector(0.3, 0.1, 0.0, -0.001)
