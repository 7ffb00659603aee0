"""The baseline without motion compensation: direct force reflection (teleop.force_reflection)."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers import RobotState, Wrench
from teleop.config import ConfigError, ControllerConfig, load_config
from teleop.controller import Controller
from teleop.force_reflection import ForceReflectionAxis
from teleop.impedance import derive

DT = 1e-3
Z_M1 = derive(10.0, 1.0, 0.7)  # Table 3's Z_m1: 10 kg, 14 Ns/m, 10 N/m


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(st.floats(-5, 5), st.floats(-5, 5)), min_size=1, max_size=200), st.floats(0.2, 2.0))
def test_the_slave_reference_is_always_k_f_times_the_masters(forces: list[tuple[float, float]], kf: float) -> None:
    axis = ForceReflectionAxis(Z_M1, kf, DT)
    for f_h, f_e in forces:
        xr_m, xr_s = axis.step(f_h, f_e)
        assert xr_s == pytest.approx(kf * xr_m, rel=1e-12, abs=1e-15)
        assert axis.slave.velocity_m_s == pytest.approx(kf * axis.master.velocity_m_s, rel=1e-12, abs=1e-15)


def test_the_operator_feels_the_tissue_force_scaled_back() -> None:
    """With f_e = k_f f_h the master settles where only its weak spring is left; with the tissue
    pushing and no hand force, the master is pushed back: the operator feels f_e / k_f."""
    kf = 0.63
    balanced = ForceReflectionAxis(Z_M1, kf, DT)
    for _ in range(20000):
        balanced.step(2.0, kf * 2.0)
    assert abs(balanced.master.position_m) < 1e-9
    pushed = ForceReflectionAxis(Z_M1, kf, DT)
    for _ in range(20000):
        pushed.step(0.0, 1.0)
    # steady state: k x = -f_e / k_f
    assert pushed.master.position_m == pytest.approx(-1.0 / kf / Z_M1.stiffness_n_per_m, rel=1e-3)


def test_contact_is_recorded_but_switches_nothing() -> None:
    axis = ForceReflectionAxis(Z_M1, 1.0, DT)
    before = axis.master.impedance
    axis.set_contact(True)
    assert axis.in_contact and axis.master.impedance is before and axis.blend_weight == 0.0
    axis.update_ramp(0.0)
    assert axis.blend_weight == 0.0


def test_the_commanded_tissue_force_is_capped_as_in_the_switched_scheme() -> None:
    axis = ForceReflectionAxis(Z_M1, 1.0, DT, force_limit_n=5.5)
    axis.step(9.0, 0.0)
    assert axis.commanded_force_n == 5.5


def _controller_config(**changes: object) -> ControllerConfig:
    raw = load_config("configs/exp_mva.yaml").raw["controller"]
    return ControllerConfig.model_validate({**raw, **changes})


def test_the_controller_runs_either_scheme_in_the_same_cycle() -> None:
    state = RobotState(0.0, (0.0,), (0.0,))
    hand, tissue = Wrench(0.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0), Wrench(0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    for scheme in ("switched_impedance", "direct_force_reflection"):
        controller = Controller(_controller_config(scheme=scheme), ("x",), ("x",))
        for k in range(600):  # in contact (f_e 1 N > 0.3 N) after the debounce
            controller.update(k * DT, state, state, hand, tissue, None)
        assert controller.switched.in_contact
        master, slave = controller.reference_positions()
        if scheme == "direct_force_reflection":
            assert slave[0] == pytest.approx(0.63 * master[0])
        else:  # the switched slave model is anchored where contact began and driven by k_f f_h - f_e
            assert slave[0] != pytest.approx(0.63 * master[0])


def test_a_ramp_with_direct_force_reflection_is_refused_by_field() -> None:
    with pytest.raises(ConfigError, match=r"controller: .*ramp: the impedance ramp belongs to the switched-impedance scheme"):
        load_config("configs/exp_mva.yaml", ["controller.scheme=direct_force_reflection",
                                             "controller.ramp={distance_m: 0.003, time_s: 0.5}"])
    with pytest.raises(ConfigError, match=r"controller.scheme"):
        load_config("configs/exp_mva.yaml", ["controller.scheme=none"])
