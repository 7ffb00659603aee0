"""PID anti-windup, contact detection hysteresis and debounce, and the discrete stability check."""

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim_backends.phantom import EQ5_DENOMINATOR, EQ5_NUMERATOR
from teleop.contact import ContactDetector
from teleop.pid import PID
from teleop.stability import lowest_stable_rate_hz, pid_pole_radius


def test_pid_output_saturates_and_integral_does_not_wind_up():
    pid = PID(kp=1.0, ki=10.0, kd=0.0, dt_s=1e-3, output_limit=1.0, integral_limit=100.0)
    for _ in range(5000):  # a large error held for 5 s: a naive integral would reach 5000*... = 250
        assert abs(pid.step(50.0)) <= 1.0
    assert pid.saturated
    assert pid.integral < 0.01  # conditional integration froze it at its first saturated value
    # once the error reverses, the output leaves saturation at once instead of after unwinding
    out = pid.step(-0.5)
    assert out < 0.0


def test_pid_without_saturation_is_the_textbook_discrete_pid():
    pid = PID(kp=2.0, ki=3.0, kd=0.5, dt_s=0.01, output_limit=1e9)
    errors = [0.1, 0.3, -0.2, 0.0, 0.4]
    integral, last = 0.0, 0.0
    for e in errors:
        integral += e * 0.01
        expected = 2.0 * e + 3.0 * integral + 0.5 * (e - last) / 0.01
        last = e
        assert pid.step(e) == pytest.approx(expected)


def test_contact_detector_hysteresis():
    d = ContactDetector(enter_threshold=0.3, exit_threshold=0.1, enter_debounce_s=0.0, exit_debounce_s=0.0)
    assert not d.update(0.0, 0.2)  # between thresholds, not in contact: stays out
    assert d.update(0.001, 0.31) and d.in_contact
    assert not d.update(0.002, 0.2)  # between thresholds, in contact: stays in
    assert d.update(0.003, 0.05) and not d.in_contact


def test_contact_detector_debounce_needs_the_condition_to_persist():
    d = ContactDetector(0.3, 0.1, enter_debounce_s=0.02, exit_debounce_s=0.0)
    t = 0.0
    for _ in range(10):  # 9 ms above: not long enough
        assert not d.update(t, 0.5)
        t += 0.001
    d.update(t, 0.0)  # dips: the pending change is forgotten
    t += 0.001
    switched_at = None
    for _ in range(40):
        if d.update(t, 0.5):
            switched_at = t
            break
        t += 0.001
    assert switched_at is not None and d.in_contact


def test_contact_detector_refuses_inverted_thresholds():
    with pytest.raises(ValueError, match="exit_threshold"):
        ContactDetector(0.1, 0.3, 0.0, 0.0)


@settings(max_examples=200, deadline=None)
@given(
    values=st.lists(st.floats(min_value=-1.0, max_value=1.0, allow_nan=False), min_size=1, max_size=400),
    enter=st.floats(min_value=-0.5, max_value=0.5),
    width=st.floats(min_value=0.0, max_value=0.5),
    enter_steps=st.integers(min_value=0, max_value=20),
    exit_steps=st.integers(min_value=0, max_value=20),
)
def test_contact_detector_never_switches_faster_than_debounce_and_hysteresis_holds(values, enter, width, enter_steps, exit_steps):
    dt = 0.001
    d = ContactDetector(enter, enter - width, enter_steps * dt, exit_steps * dt)
    last_switch = None
    for k, v in enumerate(values):
        before = d.in_contact
        changed = d.update(k * dt, v)
        assert changed == (d.in_contact != before)
        if changed:
            # hysteresis: enter only above enter, leave only below exit
            assert (v > enter) if d.in_contact else (v < enter - width)
            if last_switch is not None:
                debounce = (enter_steps if d.in_contact else exit_steps) * dt
                assert k * dt - last_switch >= debounce - 1e-12
            last_switch = k * dt


@pytest.mark.parametrize("rate_hz, expected", [(1000, 15.15), (2000, 2.32), (5000, 1.226)])
def test_paper_gains_on_the_phantom_are_unstable_below_10_khz(rate_hz, expected):
    radius = pid_pole_radius(EQ5_NUMERATOR, EQ5_DENOMINATOR, 125, 9.21, 0.0103, rate_hz)
    assert radius == pytest.approx(expected, rel=0.01)


def test_paper_gains_are_stable_at_10_khz_and_lowest_stable_rate_is_found():
    assert pid_pole_radius(EQ5_NUMERATOR, EQ5_DENOMINATOR, 125, 9.21, 0.0103, 10000) < 1.0
    lowest = lowest_stable_rate_hz(EQ5_NUMERATOR, EQ5_DENOMINATOR, 125, 9.21, 0.0103, 1000)
    assert 5000 < lowest < 10000
    assert pid_pole_radius(EQ5_NUMERATOR, EQ5_DENOMINATOR, 125, 9.21, 0.0103, lowest * 0.99) >= 1.0
    assert math.isfinite(lowest)


def test_a_pd_loop_has_no_spurious_root_at_one_and_matches_a_simulation():
    """The experiments' slave PD (Kp 1000, Ki 0, Kd 20) on the Quanser model at 1 kHz: the rate check
    must see the PD's own poles (the general PID form has a (z - 1) factor that cancels when Ki = 0),
    and the radius it reports must be the decay rate a simulated step response shows."""
    import numpy as np
    from scipy import signal

    from sim_backends.quanser import QuanserConfig, SimQuanserPlanar

    num, den = SimQuanserPlanar.nominal_transfer_function(QuanserConfig(axes=["x"]), "x")
    radius = pid_pole_radius(num, den, 1000.0, 0.0, 20.0, 1000.0)
    assert 0.9 < radius < 0.999
    # closed loop by brute force: ZOH plant, backward-difference PD, unit reference step
    t = 1e-3
    ad, bd, cd, _, _ = signal.cont2discrete(signal.tf2ss(num, den), t, method="zoh")
    x = np.zeros((ad.shape[0], 1))
    previous_error, errors = 1.0, []
    for _ in range(400):
        error = 1.0 - (cd @ x).item()
        u = 1000.0 * error + 20.0 * (error - previous_error) / t
        previous_error = error
        x = ad @ x + bd * u
        errors.append(abs(error))
    # after the transient the error envelope decays like radius**k (the slowest pole dominates)
    # (windows early enough that the error stays far above the double-precision floor)
    decay = max(errors[300:400]) / max(errors[100:200])
    assert decay == pytest.approx(radius ** 200, rel=0.5)


# -- anti-windup and the integral limit on both sides -------------------------------------------------
errors = st.lists(st.floats(-100.0, 100.0, allow_nan=False), min_size=1, max_size=300)


@settings(max_examples=200, deadline=None)
@given(errors=errors, kp=st.floats(0.0, 10.0), ki=st.floats(0.0, 100.0), kd=st.floats(0.0, 1.0),
       limit=st.floats(0.01, 10.0), integral_limit=st.one_of(st.none(), st.floats(1e-3, 10.0)))
def test_the_pid_is_odd_an_error_mirrored_gives_the_output_mirrored(errors, kp, ki, kd, limit, integral_limit):
    """The discretized PID with its saturation, anti-windup and integral limit has no preferred
    sign: whatever one side does, the other does mirrored."""
    pid, mirrored = (PID(kp, ki, kd, 1e-3, limit, integral_limit) for _ in range(2))
    for e in errors:
        assert mirrored.step(-e) == -pid.step(e)
        assert mirrored.integral == -pid.integral and mirrored.saturated == pid.saturated


@settings(max_examples=200, deadline=None)
@given(errors=errors, ki=st.floats(0.1, 100.0), integral_limit=st.one_of(st.none(), st.floats(1e-3, 10.0)),
       limit=st.floats(0.01, 1e6))
def test_the_integral_never_leaves_its_limit(errors, ki, integral_limit, limit):
    pid = PID(1.0, ki, 0.0, 1e-3, limit, integral_limit)
    bound = integral_limit if integral_limit is not None else limit / ki  # default: the integral alone gives the full output
    for e in errors:
        pid.step(e)
        assert abs(pid.integral) <= bound


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_pid_output_saturates_and_integral_does_not_wind_up_on_either_side(sign):
    pid = PID(kp=1.0, ki=10.0, kd=0.0, dt_s=1e-3, output_limit=1.0, integral_limit=100.0)
    for _ in range(5000):
        assert abs(pid.step(sign * 50.0)) <= 1.0
    assert pid.saturated and abs(pid.integral) < 0.01  # frozen at its first saturated value
    assert sign * pid.step(-sign * 0.5) < 0.0  # the error reverses: the output leaves saturation at once


def test_the_integral_limit_holds_while_the_output_is_not_saturated():
    pid = PID(kp=0.0, ki=1.0, kd=0.0, dt_s=1e-3, output_limit=1e9, integral_limit=0.05)
    for e in (1.0, -1.0):
        for _ in range(1000):  # 1 s of unit error: a free integral would reach +-1
            pid.step(e)
        assert pid.integral == e * 0.05 and not pid.saturated


def test_a_delayed_measurement_is_what_separates_the_rig_gains_from_the_bus_gains():
    """configs/rig_mva.yaml's PID (kd on the measured velocity) stays stable with its measurements up
    to four periods late; the in-process bus's gains (vcan_mva) are not stable with even one
    (teleop.stability.pid_pole_radius)."""
    from sim_backends.phantom import EQ5_DENOMINATOR, EQ5_NUMERATOR
    from teleop.config import load_config
    from teleop.stability import pid_pole_radius

    configs = Path(__file__).resolve().parents[1] / "configs"

    def radius(config: str, delay: int) -> float:
        pid = load_config(configs / Path(config).name).run.controller.master.pid
        return pid_pole_radius(EQ5_NUMERATOR, EQ5_DENOMINATOR, pid.kp, pid.ki, pid.kd, 1000.0, delay, pid.derivative)

    assert radius("configs/vcan_mva.yaml", 0) < 1.0 < radius("configs/vcan_mva.yaml", 1)
    assert all(radius("configs/rig_mva.yaml", delay) < 1.0 for delay in (0, 1, 2, 3, 4))
    # the same gains with kd on the error's change lose stability at three periods
    assert pid_pole_radius(EQ5_NUMERATOR, EQ5_DENOMINATOR, 0.17, 3.0, 0.0015, 1000.0, 3) > 1.0
    assert pid_pole_radius(EQ5_NUMERATOR, EQ5_DENOMINATOR, 0.37, 9.0, 0.0046, 1000.0) == pid_pole_radius(
        EQ5_NUMERATOR, EQ5_DENOMINATOR, 0.37, 9.0, 0.0046, 1000.0, 0)
    with pytest.raises(ValueError, match="delay_cycles"):
        pid_pole_radius(EQ5_NUMERATOR, EQ5_DENOMINATOR, 0.37, 9.0, 0.0046, 1000.0, -1)


def _simulated_growth(num, den, kp, ki, kd, rate_hz, delay_cycles, cycles=1500):
    """The closed loop run in time, with ``teleop.pid.PID.step_rate`` on the sampled plant's position
    and velocity (delayed together): the per-cycle growth of its state, ``|x_N / x_n|^(1/(N-n))``."""
    from sim_backends import lti
    from teleop.pid import PID

    t = 1.0 / rate_hz
    a, b, c, _ = lti.tf2ss(np.asarray(num, float), np.asarray(den, float))
    ad, bd = lti.zoh(a, b, t)
    x = np.ones((a.shape[0], 1)) * 1e-3
    pid = PID(kp, ki, kd, t, output_limit=1e300, integral_limit=1e300)
    delayed = [(0.0, 0.0)] * delay_cycles
    norms = []
    for _ in range(cycles):
        delayed.append((float((c @ x)[0, 0]), float((c @ a @ x)[0, 0])))
        position, velocity = delayed.pop(0)
        u = pid.step_rate(-position, -velocity)
        x = ad @ x + bd * u
        norms.append(float(np.linalg.norm(x)) + abs(pid.integral))
    return (norms[-1] / norms[cycles // 2]) ** (1.0 / (cycles - 1 - cycles // 2))


@pytest.mark.parametrize(("gains", "delay"), [((0.17, 3.0, 0.0015), 0), ((0.17, 3.0, 0.0015), 2),
                                              ((0.37, 9.0, 0.0046), 1), ((0.37, 9.0, 0.0046), 0)])
def test_the_velocity_derivatives_pole_radius_is_how_the_pid_grows_in_time(gains, delay):
    """``derivative="velocity"``'s radius is the growth per cycle of the loop that ``PID.step_rate``
    closes in time on the sampled PHANToM: the analysis models the PID as it runs."""
    from sim_backends.phantom import EQ5_DENOMINATOR, EQ5_NUMERATOR

    radius = pid_pole_radius(EQ5_NUMERATOR, EQ5_DENOMINATOR, *gains, 1000.0, delay, "velocity")
    growth = _simulated_growth(EQ5_NUMERATOR, EQ5_DENOMINATOR, *gains, 1000.0, delay)
    assert growth == pytest.approx(radius, abs=2e-3)


def test_a_velocity_derivative_needs_a_plant_whose_velocity_the_effort_does_not_move_at_once():
    with pytest.raises(ValueError, match="relative degree 2"):
        pid_pole_radius((1.0,), (1.0, 1.0), 1.0, 0.0, 0.1, 1000.0, derivative="velocity")
    with pytest.raises(ValueError, match="derivative must be"):
        pid_pole_radius(EQ5_NUMERATOR, EQ5_DENOMINATOR, 1.0, 0.0, 0.1, 1000.0, derivative="vel")


def test_step_is_step_rate_with_the_errors_change_over_a_period():
    from teleop.pid import PID

    by_change, by_rate = PID(0.5, 2.0, 0.01, 1e-3, 1.0), PID(0.5, 2.0, 0.01, 1e-3, 1.0)
    last = 0.0
    for error in (0.1, 0.3, -0.2, 0.05, 2.0, -3.0):
        assert by_change.step(error) == by_rate.step_rate(error, (error - last) / 1e-3)
        assert by_change.integral == by_rate.integral and by_change.saturated == by_rate.saturated
        last = error
