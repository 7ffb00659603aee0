"""Properties of the PID (eqs. 3-4) with real values: the output limit, the integral limit and the
anti-windup rule, on both sides; the default integral limit; reset.

Written against the mutation check (benchmarks/mutation.py): each property fails for a small bug
that the older tests let through (anti-windup broken on the negative side only, the integral limit
removed or one-sided, reset leaving state behind).
"""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from teleop.pid import PID

gains = st.fixed_dictionaries(
    {
        "kp": st.floats(0.0, 10.0),
        "ki": st.floats(0.01, 100.0),
        "kd": st.floats(0.0, 0.05),
        "dt_s": st.sampled_from([1e-4, 1e-3]),
        "output_limit": st.floats(0.1, 5.0),
        "integral_limit": st.one_of(st.none(), st.floats(1e-4, 0.5)),
    }
)
errors = st.lists(st.floats(-5.0, 5.0, allow_nan=False), min_size=1, max_size=80)


def _clamp(value: float, bound: float) -> float:
    return max(-bound, min(bound, value))


@settings(max_examples=300, deadline=None)
@given(g=gains, es=errors)
def test_every_step_keeps_the_limits_and_the_anti_windup_rule(g, es):
    pid = PID(**g)
    integral_bound = g["integral_limit"] if g["integral_limit"] is not None else g["output_limit"] / g["ki"]
    limit = g["output_limit"]
    last = 0.0
    for e in es:
        previous = pid.integral
        out = pid.step(e)
        candidate = _clamp(previous + e * g["dt_s"], integral_bound)  # integrated, then bounded
        raw = g["kp"] * e + g["ki"] * candidate + g["kd"] * (e - last) / g["dt_s"]
        last = e
        # the output limit, both sides, and the flag that says it was applied
        assert -limit <= out <= limit
        assert pid.saturated == (abs(raw) > limit)
        assert out == pytest.approx(_clamp(raw, limit), rel=1e-12, abs=1e-12)
        # the integral limit, both sides
        assert -integral_bound <= pid.integral <= integral_bound
        # conditional integration: saturated high with a positive error, or low with a negative
        # one, the integral keeps its previous value; otherwise it takes the bounded new one
        deepening = (raw > limit and e > 0.0) or (raw < -limit and e < 0.0)
        assert pid.integral == (previous if deepening else candidate)


@settings(max_examples=200, deadline=None)
@given(g=gains, es=errors)
def test_the_pid_is_odd_bit_for_bit(g, es):
    """Negated errors give negated outputs and integrals, exactly: nothing treats one side differently."""
    up, down = PID(**g), PID(**g)
    for e in es:
        assert down.step(-e) == -up.step(e)
        assert down.integral == -up.integral
        assert down.saturated == up.saturated


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_a_held_error_saturates_and_the_integral_stops_where_saturation_began(sign):
    pid = PID(kp=0.0, ki=10.0, kd=0.0, dt_s=1e-3, output_limit=1.0, integral_limit=1.0)
    history = []
    for _ in range(400):
        out = pid.step(sign * 0.5)
        history.append(pid.integral)
    assert out == sign * 1.0 and pid.saturated
    # 10 * I reaches 1.0 at I = 0.1 (200 steps of 0.5 ms); it must not creep past the step that saturated
    assert abs(pid.integral) <= 0.1 + 0.5e-3 + 1e-12
    assert history[-1] == history[-50]
    # the error reverses: the output leaves the limit at once (nothing to unwind)
    assert sign * pid.step(-sign * 0.5) < 1.0


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_the_integral_limit_bounds_an_unsaturated_integral_on_each_side(sign):
    # output limit far away: only the integral limit acts
    pid = PID(kp=0.0, ki=1.0, kd=0.0, dt_s=1e-3, output_limit=1e6, integral_limit=0.02)
    for _ in range(100):
        out = pid.step(sign * 1.0)
    assert pid.integral == sign * 0.02
    assert out == sign * 0.02 and not pid.saturated


@pytest.mark.parametrize("ki, output_limit, expected", [(0.5, 2.0, 4.0), (9.0, 4.5, 0.5), (250.0, 5.0, 0.02)])
def test_default_integral_limit_lets_the_integral_alone_reach_the_full_output(ki, output_limit, expected):
    pid = PID(kp=0.0, ki=ki, kd=0.0, dt_s=1e-3, output_limit=output_limit)
    assert pid.integral_limit == pytest.approx(expected)


def test_explicit_integral_limit_is_used_and_no_integral_gain_means_no_integral():
    assert PID(1.0, 9.0, 0.0, 1e-3, 4.5, integral_limit=0.2).integral_limit == 0.2
    pid = PID(kp=2.0, ki=0.0, kd=0.0, dt_s=1e-3, output_limit=1.0)
    assert pid.integral_limit == 0.0
    for _ in range(10):
        pid.step(0.3)
    assert pid.integral == 0.0


def test_a_new_pid_is_unsaturated_with_nothing_integrated_and_no_last_error():
    pid = PID(kp=0.0, ki=1.0, kd=1e-3, dt_s=1e-3, output_limit=10.0)
    assert pid.saturated is False and pid.integral == 0.0
    assert pid.step(0.5) == pytest.approx(0.5 + 0.5e-3)  # the derivative from a last error of 0


def test_reset_forgets_the_integral_the_last_error_and_the_saturation():
    pid = PID(kp=1.0, ki=50.0, kd=0.01, dt_s=1e-3, output_limit=1.0, integral_limit=0.1)
    for _ in range(300):
        pid.step(2.0)
    assert pid.saturated
    pid.reset()
    assert pid.integral == 0.0 and pid.saturated is False
    fresh = PID(kp=1.0, ki=50.0, kd=0.01, dt_s=1e-3, output_limit=1.0, integral_limit=0.1)
    for e in (0.001, -0.002, 0.0005):  # small errors: unsaturated, the derivative sees the last error
        assert pid.step(e) == fresh.step(e)
        assert pid.integral == fresh.integral and pid.saturated is fresh.saturated is False
    assert math.isfinite(pid.integral)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_an_output_exactly_at_the_limit_is_not_clipped(sign):
    # saturated means clipped: at the limit the output is what the PID computed, and the integral integrates
    pid = PID(kp=1.0, ki=0.0, kd=0.0, dt_s=1e-3, output_limit=0.5, integral_limit=1.0)
    assert pid.step(sign * 0.5) == sign * 0.5
    assert pid.saturated is False and pid.integral == sign * 0.5e-3
