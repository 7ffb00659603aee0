"""A robot state that did not come this cycle (teleop.controller.HeldState): each PID tracks the
position moved on by the state's own velocity, so that a late or lost frame is no jolt."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers import RobotState, Wrench
from teleop.config import ControllerConfig, load_config
from teleop.controller import PREDICTION_LIMIT_S, Controller, HeldState

HAND = Wrench(0.0, 0.05, 0.02, 0.0, 0.0, 0.0, 0.0)
TISSUE = Wrench(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def _controller(name: str, derivative: str) -> tuple[Controller, float, int]:
    raw = load_config(f"configs/{name}.yaml").run.controller.model_dump()
    for role in ("master", "slave"):
        raw[role]["pid"]["derivative"] = derivative
    config = ControllerConfig.model_validate(raw)
    axes = (config.axis, *config.follow_axes)
    return Controller(config, axes, axes), config.period_s, len(axes)


def _state(t_s: float, axes: int, x0_m: float, v_m_s: float) -> RobotState:
    return RobotState(t_s, tuple(x0_m + v_m_s * t_s + 1e-7 * i for i in range(axes)), (v_m_s,) * axes)


def _efforts(controller: Controller, period_s: float, axes: int, lost: list[bool]) -> list[tuple[float, ...]]:
    """Both robots moving at constant velocities; a lost cycle repeats the last state as it was."""
    out = []
    master = slave = None
    for k, is_lost in enumerate(lost):
        t = k * period_s
        if not is_lost or master is None:
            master, slave = _state(t, axes, 1e-7, 2e-5), _state(t, axes, -2e-7, -1e-5)
        command_m, command_s = controller.update(t, master, slave, HAND, TISSUE, None)
        assert not any(view.effort_saturated for view in controller.views)  # the PIDs' own outputs compared
        out.append(command_m.efforts + command_s.efforts)
    return out


@settings(max_examples=40, deadline=None)
@given(config=st.sampled_from(["sim_mva", "study_line"]), derivative=st.sampled_from(["error", "velocity"]),
       lost=st.lists(st.booleans(), min_size=5, max_size=40))
def test_a_lost_state_of_a_robot_at_constant_velocity_changes_no_effort(config, derivative, lost):
    """Held over up to PREDICTION_LIMIT_S, a state moved on by its velocity is where a robot at
    constant velocity is: the efforts are those of the run in which every state came."""
    controller, period_s, axes = _controller(config, derivative)
    limit = int(PREDICTION_LIMIT_S / period_s + 1e-9)
    run = 0
    for i, is_lost in enumerate(lost):  # never longer than the prediction's limit
        run = run + 1 if is_lost else 0
        if run > limit:
            lost[i], run = False, 0
    every = _efforts(_controller(config, derivative)[0], period_s, axes, [False] * len(lost))
    held = _efforts(controller, period_s, axes, [False, *lost[1:]])
    for fresh, predicted in zip(every, held):
        assert predicted == pytest.approx(fresh, rel=1e-9, abs=1e-15)
    assert any(lost[1:]) or held == every


def test_a_repeated_state_stamped_as_new_is_taken_as_it_is_and_jolts_the_pid():
    """The counterfactual: the same repeated position under a new timestamp (a frame that came, with
    old data) is a measurement, not a held state; the error's step then shows in the effort."""
    controller, period_s, axes = _controller("sim_mva", "error")
    every = _efforts(_controller("sim_mva", "error")[0], period_s, axes, [False] * 6)
    efforts = []
    for k in range(6):
        t = k * period_s
        measured = min(k, 3) * period_s  # from cycle 3 on, the position stops at cycle 3's
        master = RobotState(t, _state(measured, axes, 1e-7, 2e-5).positions_m, (2e-5,) * axes)
        slave = RobotState(t, _state(measured, axes, -2e-7, -1e-5).positions_m, (-1e-5,) * axes)
        command_m, command_s = controller.update(t, master, slave, HAND, TISSUE, None)
        efforts.append(command_m.efforts + command_s.efforts)
    for k in range(4):
        assert efforts[k] == pytest.approx(every[k], rel=1e-12)
    # the master's error is v T larger than it should be: kp v T, plus kd v (its change over a
    # period), plus ki v T^2
    pid = load_config("configs/sim_mva.yaml").run.controller.master.pid
    step_m = 2e-5 * period_s
    jolt = pid.kp * step_m + pid.kd * step_m / period_s + pid.ki * step_m * period_s
    assert efforts[4][0] - every[4][0] == pytest.approx(jolt, rel=1e-6)


def test_the_held_time_counts_periods_and_stops_at_the_limit():
    held = HeldState(0.001)
    state = RobotState(1.0, (0.0,), (0.0,))
    assert held.update(state) == 0.0  # the first state is new
    assert held.update(state) == pytest.approx(0.001)
    assert held.update(state) == pytest.approx(0.002)
    for _ in range(20):
        last = held.update(state)
    assert last == PREDICTION_LIMIT_S
    assert held.update(RobotState(1.001, (0.0,), (0.0,))) == 0.0
