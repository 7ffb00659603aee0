"""Switching between the no-contact and contact impedances: x_ini reset and bumplessness."""

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from teleop.impedance import blend, derive
from teleop.switching import SwitchedAxis

Z_M1, Z_M2 = derive(10, 1, 0.7), derive(200, 1, 0.7)
Z_S1, Z_S2 = derive(10, 1, 0.7), derive(10, 50, 0.7)
DT = 1e-4


def _axis(**kw):
    return SwitchedAxis(Z_M1, Z_M2, Z_S1, Z_S2, 0.63, DT, **kw)


def _drive(axis, steps, f_h, f_e=0.0):
    out = []
    for _ in range(steps):
        out.append(axis.step(f_h, f_e))
    return out


def test_x_ini_is_the_position_where_contact_began():
    axis = _axis()
    _drive(axis, 20000, 3.0)  # 2 s pushing: the models move away from 0
    x_m0, x_s0 = axis.master.position_m, axis.slave.position_m
    assert x_m0 > 0.005
    axis.set_contact(True)
    assert axis.master.anchor_m == x_m0 and axis.master.impedance == Z_M2
    assert axis.slave.anchor_m == x_s0 and axis.slave.impedance == Z_S2
    axis.set_contact(False)
    assert axis.master.anchor_m == 0.0 and axis.slave.anchor_m == 0.0
    assert axis.master.impedance == Z_M1 and axis.slave.impedance == Z_S1


def test_switch_into_contact_is_bumpless():
    axis = _axis()
    before = _drive(axis, 20000, 3.0)[-1]
    v_m, v_s = axis.master.velocity_m_s, axis.slave.velocity_m_s
    axis.set_contact(True)
    after = axis.step(3.0, 0.0)
    # position continuous: one step moves at most v dt + a dt^2 / 2, a bounded by the new model's force / mass
    a_m = 3.0 / Z_M2.mass_kg
    a_s = 0.63 * 3.0 / Z_S2.mass_kg
    assert abs(after[0] - before[0]) <= abs(v_m) * DT + 0.5 * a_m * DT**2 + 1e-12
    assert abs(after[1] - before[1]) <= abs(v_s) * DT + 0.5 * a_s * DT**2 + 1e-12
    # the anchored spring exerts no force at the switch: the master keeps its velocity
    assert axis.master.velocity_m_s == pytest.approx(v_m, rel=0.01, abs=1e-6)


def test_leaving_contact_keeps_position_and_bounds_slave_velocity_by_the_masters():
    axis = _axis()
    _drive(axis, 10000, 3.0)
    axis.set_contact(True)
    _drive(axis, 2000, 3.0, f_e=-5.0)  # the heart yanks the light slave model about
    x_s = axis.slave.position_m
    axis.set_contact(False)
    assert axis.slave.position_m == x_s
    assert axis.slave.velocity_m_s == pytest.approx(0.63 * axis.master.velocity_m_s)


def test_in_contact_the_slave_model_gets_scaled_hand_force_minus_tissue_force():
    axis = _axis()
    axis.set_contact(True)
    for _ in range(200000):  # 20 s: settle
        axis.step(2.0, 1.0)
    # static balance of eq. (2): k_s2 (x_s - x_s0) = k_f f_h - f_e
    assert axis.slave.position_m == pytest.approx((0.63 * 2.0 - 1.0) / Z_S2.stiffness_n_per_m, rel=1e-4)


@pytest.mark.parametrize("ramp_time_s", [0.1, 0.5, 2.0])  # per-step increments below and above the blend step
def test_ramp_raises_impedances_near_the_heart_and_releases_them_away(ramp_time_s):
    axis = _axis(ramp_distance_m=0.002, ramp_time_s=ramp_time_s)
    axis.update_ramp(0.01)
    assert axis.blend_weight == 0.0
    steps = round(ramp_time_s / DT)
    for _ in range(steps // 2):
        axis.update_ramp(0.001)
    assert axis.blend_weight == pytest.approx(0.5, abs=2e-3)  # halfway in half the time
    for _ in range(steps):
        axis.update_ramp(0.001)
    assert axis.blend_weight == 1.0
    assert axis.master.impedance.stiffness_n_per_m == pytest.approx(Z_M2.stiffness_n_per_m)
    for _ in range(2 * steps):
        axis.update_ramp(0.01)
    assert axis.blend_weight == 0.0


# -- the ramp's claims: bumpless at its start, the documented blend, reaching Z_m2 ---------------------
def _spring_force(model, x: float) -> float:
    """The force the model's spring exerts at position x (eq. 1: k (x - x_ini))."""
    return model.impedance.stiffness_n_per_m * (x - model.anchor_m)


@settings(max_examples=100, deadline=None)
@given(weight=st.floats(0.0, 1.0), k1=st.floats(1.0, 500.0), k2=st.floats(1.0, 500.0),
       wn1=st.floats(0.5, 60.0), wn2=st.floats(0.5, 60.0), zeta1=st.floats(0.1, 2.0), zeta2=st.floats(0.1, 2.0))
def test_the_blend_moves_stiffness_and_damping_ratio_linearly_and_natural_frequency_geometrically(
        weight, k1, k2, wn1, wn2, zeta1, zeta2):
    free, contact = derive(k1, wn1, zeta1), derive(k2, wn2, zeta2)
    mixed = blend(free, contact, weight)
    assert mixed.stiffness_n_per_m == pytest.approx((1 - weight) * k1 + weight * k2, rel=1e-12)
    assert mixed.damping_ratio == pytest.approx((1 - weight) * zeta1 + weight * zeta2, rel=1e-9)
    assert mixed.natural_frequency_rad_s == pytest.approx(wn1 ** (1 - weight) * wn2**weight, rel=1e-9)
    for end, expected in ((0.0, free), (1.0, contact)):
        at_end = blend(free, contact, end)
        assert (at_end.mass_kg, at_end.damping_ns_per_m, at_end.stiffness_n_per_m) == pytest.approx(
            (expected.mass_kg, expected.damping_ns_per_m, expected.stiffness_n_per_m), rel=1e-9)


@settings(max_examples=60, deadline=None)
@given(push=st.lists(st.floats(-3.0, 3.0), min_size=1, max_size=300), ramp_steps=st.integers(1, 400),
       gaps=st.lists(st.booleans(), min_size=1, max_size=600))
def test_the_ramp_is_bumpless_and_its_springs_are_the_documented_blend(push, ramp_steps, gaps):
    """Whatever the models' state when the ramp starts and however the slave nears and leaves the
    heart: the blend moves by at most one ramp increment per cycle from 0; each model's spring is
    (1 - w) k1 (x - 0) + w k_m2 (x - anchor), the anchor being where the model was when the rise
    began (so at its start the spring force changes by w k1 x only: no step); positions and
    velocities carry over."""
    axis = _axis(ramp_distance_m=0.002, ramp_time_s=ramp_steps * DT)
    for f in push:  # the models anywhere, moving: the ramp may start in any state
        axis.step(f, 0.0)
    step = 1.0 / ramp_steps
    anchors = None
    for near in gaps:
        w0 = axis.blend_weight
        states = [(m.position_m, m.velocity_m_s) for m in (axis.master, axis.slave)]
        forces = [_spring_force(m, m.position_m) for m in (axis.master, axis.slave)]
        axis.update_ramp(0.001 if near else 0.01)
        w = axis.blend_weight
        assert abs(w - w0) <= step + 1e-3 + 1e-12  # the ramp's increment, rounded to the blend's 1/1000 steps
        assert [(m.position_m, m.velocity_m_s) for m in (axis.master, axis.slave)] == states  # state carries over
        if w0 == 0.0 and w > 0.0:
            anchors = states[0][0], states[1][0]
        if w > 0.0:
            for model, z_free, anchor, force_before in zip((axis.master, axis.slave), (Z_M1, Z_S1), anchors, forces):
                x = model.position_m
                expected = (1 - w) * z_free.stiffness_n_per_m * x + w * Z_M2.stiffness_n_per_m * (x - anchor)
                assert _spring_force(model, x) == pytest.approx(expected, rel=1e-9, abs=1e-12)
                if w0 == 0.0:  # at the start: only the free spring's share w k1 x is gone
                    assert abs(_spring_force(model, x) - force_before) <= w * z_free.stiffness_n_per_m * abs(x) \
                        + w * Z_M2.stiffness_n_per_m * abs(x - anchor) + 1e-12
                    assert x == anchor
        axis.step(0.5, 0.0)


def test_the_ramp_reaches_the_masters_contact_impedance_on_both_models_and_holds_it_into_contact():
    axis = _axis(ramp_distance_m=0.002, ramp_time_s=0.05)
    for _ in range(1000):
        axis.step(1.0, 0.0)
    start = axis.master.position_m, axis.slave.position_m
    for _ in range(round(0.05 / DT) + 1):
        axis.update_ramp(0.001)
        axis.step(1.0, 0.0)
    assert axis.blend_weight == 1.0
    for model, anchor in zip((axis.master, axis.slave), start):
        z = model.impedance
        assert (z.mass_kg, z.damping_ns_per_m, z.stiffness_n_per_m) == pytest.approx(
            (Z_M2.mass_kg, Z_M2.damping_ns_per_m, Z_M2.stiffness_n_per_m), rel=1e-9)
        assert model.anchor_m == pytest.approx(anchor, rel=1e-12)  # anchored where the rise began
    master_impedance = axis.master.impedance
    axis.set_contact(True)  # the master keeps the ramped Z_m2 and its anchor; the slave switches to Z_s2
    assert axis.master.impedance is master_impedance and axis.slave.impedance == Z_S2
