"""The experiments' virtual operator (sim_backends.operator: RegulatedForce, DrawTask, TaskOperator)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from sim_backends.operator import OperatorConfig, RegulatedForce, TaskOperator
from sim_backends.tissue import Tissue, TissueConfig
from teleop.config import ConfigError, load_config

PROFILE = {"profile": "regulated", "segments": [{"force_n": 2.0, "duration_s": 6.0}, {"force_n": 3.5, "duration_s": 6.0}],
           "transition_s": 1.0}


class Handle:
    """A handle on a spring: m x'' + c x' + k x = f (semi-implicit Euler), what the hand pushes on."""

    def __init__(self, mass_kg: float = 10.0, damping_ns_per_m: float = 30.0, stiffness_n_per_m: float = 300.0) -> None:
        self.m, self.c, self.k = mass_kg, damping_ns_per_m, stiffness_n_per_m
        self.position_m = self.velocity_m_s = self.acceleration_m_s2 = 0.0

    def step(self, force_n: float, dt_s: float) -> None:
        self.acceleration_m_s2 = (force_n - self.c * self.velocity_m_s - self.k * self.position_m) / self.m
        self.velocity_m_s += dt_s * self.acceleration_m_s2
        self.position_m += dt_s * self.velocity_m_s


def _tissue_pressed_with(force_n: float) -> Tissue:
    """A tissue the marker presses with ``force_n`` for as long as the test runs (never stepped)."""
    tissue = Tissue(TissueConfig(touched_by="s"))
    tissue.contact_force_n = force_n
    return tissue


def _press(config: OperatorConfig, seconds: float, dt_s: float = 1e-3) -> tuple[TaskOperator, Handle, list[tuple[float, float, float]]]:
    operator = TaskOperator(config, seed=1, dt_s=dt_s)
    handle = Handle()
    forces = [0.0, 0.0, 0.0]
    operator.attach(handle, None, None, None, forces, 0, 0)
    trace = []
    for k in range(1, int(round(seconds / dt_s)) + 1):
        t = k * dt_s
        operator.step(t)
        handle.step(forces[0], dt_s)
        trace.append((t, operator.hand_force_n, operator.target_n))
    return operator, handle, trace


def test_the_target_follows_the_segments_with_raised_cosine_transitions() -> None:
    profile = RegulatedForce.model_validate(PROFILE)
    assert profile.target_n(0.0) == 2.0
    assert profile.target_n(5.9) == 2.0
    assert profile.target_n(6.5) == pytest.approx(2.75)  # half way through the 1 s transition
    assert profile.target_n(7.5) == 3.5
    assert profile.target_n(12.0) is None  # the profile is over: she leaves
    assert profile.total_s == 12.0


def test_she_holds_each_target_force_and_then_lets_go_back_to_where_she_started() -> None:
    config = OperatorConfig(holds="m", force=PROFILE)
    operator, handle, trace = _press(config, 20.0)
    settled = {2.0: [f for t, f, _ in trace if 4.0 < t < 6.0], 3.5: [f for t, f, _ in trace if 10.0 < t < 12.0]}
    for target, forces in settled.items():
        assert sum(forces) / len(forces) == pytest.approx(target, abs=0.05)
    # after the profile she backs off at leave_speed and rests where her hand began
    assert operator.target_n == 0.0
    assert operator._intent_m <= 0.0 and operator._intent_m > -0.01 * 1e-3 - 1e-9
    assert abs(handle.position_m) < 1e-3
    assert abs(trace[-1][1]) < 0.05


def test_she_acts_on_the_force_she_felt_a_reaction_time_ago() -> None:
    """Until reaction_delay_s has passed she has felt nothing yet: her hand moves at the speed the
    whole target calls for; without a delay the handle's push slows her at once."""
    slow = OperatorConfig(holds="m", force={**PROFILE, "reaction_delay_s": 0.3})
    fast = OperatorConfig(holds="m", force={**PROFILE, "reaction_delay_s": 0.0})
    late, _, _ = _press(slow, 0.29)
    early, _, _ = _press(fast, 0.29)
    speed = min(slow.force.max_speed_m_s, slow.force.gain_m_per_n_s * 2.0)
    assert late._intent_m == pytest.approx(0.29 * speed, rel=1e-6)
    assert early._intent_m < late._intent_m


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), force=st.floats(0.0, 0.5), speed=st.floats(0.0, 0.5), gain=st.floats(0.0, 0.5),
       stiffness=st.floats(0.0, 0.5), low=st.floats(0.0, 0.3), width=st.floats(0.0, 0.3))
def test_a_participant_drawn_from_a_seed_stays_inside_the_variability_bounds(
        seed: int, force: float, speed: float, gain: float, stiffness: float, low: float, width: float) -> None:
    config = OperatorConfig(
        holds="m", force=PROFILE, draw={"axis": "y"},
        variability={"force_fraction": force, "speed_fraction": speed, "gain_fraction": gain,
                     "stiffness_fraction": stiffness, "reaction_delay_s": (low, low + width)})
    person = TaskOperator(config, seed, 1e-3).participant
    assert person == TaskOperator(config, seed, 1e-3).participant  # the same seed is the same participant
    assert 1 - force <= person["force_scale"] <= 1 + force
    assert 1 - speed <= person["speed_scale"] <= 1 + speed
    assert (1 - gain) * 0.005 <= person["gain_m_per_n_s"] <= (1 + gain) * 0.005
    assert (1 - stiffness) * 300 <= person["arm_stiffness_n_per_m"] <= (1 + stiffness) * 300
    assert low <= person["reaction_delay_s"] <= low + width


def test_seeds_draw_different_participants() -> None:
    config = OperatorConfig(holds="m", force=PROFILE, variability={"force_fraction": 0.2, "speed_fraction": 0.2})
    people = {TaskOperator(config, seed, 1e-3).participant["force_scale"] for seed in range(5)}
    assert len(people) == 5


def test_she_draws_only_while_she_perceives_contact_and_stops_when_the_line_is_long_enough() -> None:
    """Drawing along y on a stand-in world: the tissue touches while the test says so."""
    dt = 1e-3
    config = OperatorConfig(holds="m", force={**PROFILE, "segments": [{"force_n": 2.0, "duration_s": 60.0}]},
                            draw={"axis": "y", "length_m": 0.01, "hand_speed_m_s": 0.005, "start_after_s": 0.5,
                                  "resume_after_s": 0.2, "perception_time_constant_s": 0.0})
    operator = TaskOperator(config, seed=1, dt_s=dt)
    press, draw_handle, slave_y = Handle(), Handle(stiffness_n_per_m=10.0), SimpleNamespace(position_m=0.0)
    tissue = _tissue_pressed_with(1.0)
    forces = [0.0, 0.0, 0.0]
    operator.attach(press, draw_handle, slave_y, tissue, forces, 0, 1)
    drawing_at = {}
    for k in range(1, 20001):
        t = k * dt
        operator.step(t)
        press.step(forces[0], dt)
        draw_handle.step(forces[1], dt)
        slave_y.position_m = 0.63 * draw_handle.position_m  # the slave follows the master, scaled
        drawing_at[round(t, 3)] = operator.drawing
        if operator.line_done:
            break
    assert operator.line_done and operator.line_length_m >= 0.01
    assert not any(v for t, v in drawing_at.items() if t < 0.5)  # not before start_after_s of perceived contact
    assert operator.started
    # once done she stops drawing and lets go
    operator.step(t + dt)
    assert not operator.drawing and operator.target_n == 0.0


def test_a_lifted_marker_draws_nothing() -> None:
    dt = 1e-3
    config = OperatorConfig(holds="m", force={**PROFILE, "segments": [{"force_n": 2.0, "duration_s": 60.0}]},
                            draw={"axis": "y", "ink_force_n": 0.5})
    operator = TaskOperator(config, seed=1, dt_s=dt)
    press, draw_handle, slave_y = Handle(), Handle(stiffness_n_per_m=10.0), SimpleNamespace(position_m=0.0)
    tissue = _tissue_pressed_with(0.2)  # touching, but below the marker's ink force
    forces = [0.0, 0.0, 0.0]
    operator.attach(press, draw_handle, slave_y, tissue, forces, 0, 1)
    for k in range(1, 5001):
        operator.step(k * dt)
        press.step(forces[0], dt)
        draw_handle.step(forces[1], dt)
        slave_y.position_m = draw_handle.position_m
    assert operator.started and draw_handle.position_m > 1e-3  # she moved along the line...
    assert operator.line_length_m == 0.0  # ...but left no ink


def test_drawing_needs_a_force_holding_operator_and_another_axis() -> None:
    with pytest.raises(ValidationError, match="needs force.profile 'regulated'"):
        OperatorConfig(holds="m", draw={"axis": "y"})
    with pytest.raises(ValidationError, match="draw.axis must differ"):
        OperatorConfig(holds="m", force=PROFILE, draw={"axis": "x"})
    with pytest.raises(ValidationError, match="reaction_delay_s"):
        OperatorConfig(holds="m", force=PROFILE, variability={"reaction_delay_s": (0.3, 0.1)})


def test_a_drawing_axis_the_robots_do_not_have_is_refused_by_field() -> None:
    """The study config with one-axis robots: the world names the operator.draw.axis field."""
    from teleop.service import Service

    loaded = load_config("configs/study_line.yaml", [
        "devices.master_robot.axes=[x]", "devices.master_robot.simulated.axes=[x]",
        "devices.slave_robot.axes=[x]", "devices.slave_robot.simulated.axes=[x]", "controller.follow_axes=[]",
    ], simulate=True)
    with pytest.raises(ValueError, match=r"operator.draw.axis: robot 'master_robot' .* has no axis 'y'"):
        with Service(loaded):
            pass


def test_the_drawing_study_config_validates_and_splits_its_buses_below_the_warning_load() -> None:
    loaded = load_config("configs/study_line.yaml")
    assert not loaded.warnings
    assert set(loaded.bus_loads) == {"can0", "can1"}
    assert all(load.utilization < 0.7 for load in loaded.bus_loads.values())
    with pytest.raises(ConfigError, match="study.conditions"):
        load_config("configs/study_line.yaml", ["study.conditions={a: {}, b: {}}"])


def test_the_cosine_operator_of_the_paper_simulation_is_unchanged() -> None:
    """Eq. (6)-(8) still drive sim_mva: the default profile is the cosine."""
    config = OperatorConfig(holds="m")
    assert config.force.profile == "cosine"
    assert config.force.force_n(0.0) == 0.0
    assert config.force.force_n(20.0) == pytest.approx(10.0)
    assert not math.isnan(config.force.force_n(1.0))
