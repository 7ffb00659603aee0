"""Switching and the impedance ramp, checked where a small bug would hide: the ramp's springs are
the documented blend and it starts bumplessly; the slave ramps toward Z_m2 only out of contact; a
contact that starts during a ramp keeps the master's blended model; a repeated verdict changes
nothing; the force cap on both sides; what the master and the slave models are fed.

Written against the mutation check (benchmarks/mutation.py). Only SwitchedAxis's public attributes
are used (those of teleop.channel.Channel where that exists).
"""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from teleop.impedance import blend, derive
from teleop.switching import SwitchedAxis

Z_M1, Z_M2 = derive(10, 1, 0.7), derive(200, 1, 0.7)
Z_S1, Z_S2 = derive(10, 1, 0.7), derive(10, 50, 0.7)
DT = 1e-3
K_F = 0.63


def _axis(**kw):
    return SwitchedAxis(Z_M1, Z_M2, Z_S1, Z_S2, K_F, DT, **kw)


def _moved_axis(**kw):
    """An axis whose models have left 0 (so anchors at 0 and at the position differ)."""
    axis = _axis(**kw)
    for _ in range(500):
        axis.step(3.0, 0.0)
    assert axis.master.position_m > 1e-3 and axis.slave.position_m > 1e-3
    return axis


def _spring_force(model, x: float) -> float:
    return model.impedance.stiffness_n_per_m * (x - model.anchor_m)


@settings(max_examples=40, deadline=None)
@given(steps=st.integers(1, 60), x=st.floats(-0.05, 0.05))
def test_the_ramps_springs_are_the_blend_of_the_free_spring_at_0_and_z_m2_at_the_start(steps, x):
    axis = _moved_axis(ramp_distance_m=0.002, ramp_time_s=0.05)
    x_m0, x_s0 = axis.master.position_m, axis.slave.position_m
    for _ in range(steps):
        axis.update_ramp(0.001)
        for model, free, anchor in ((axis.master, Z_M1, x_m0), (axis.slave, Z_S1, x_s0)):
            w = axis.blend_weight
            # (1 - w) k1 (x - 0) + w k2 (x - anchor), for any x: the same spring force
            expected = (1 - w) * free.stiffness_n_per_m * x + w * Z_M2.stiffness_n_per_m * (x - anchor)
            assert _spring_force(model, x) == pytest.approx(expected, rel=1e-9, abs=1e-12)
            assert model.impedance == blend(free, Z_M2, w)


def test_the_ramp_starts_bumplessly_and_its_weight_is_the_progress_in_thousandths():
    axis = _moved_axis(ramp_distance_m=0.002, ramp_time_s=0.0125)
    assert axis.ramp_rate == pytest.approx(DT / 0.0125)
    x_m, x_s = axis.master.position_m, axis.slave.position_m
    before = (_spring_force(axis.master, x_m), _spring_force(axis.slave, x_s))
    axis.update_ramp(0.0019)  # within 2 mm
    assert axis.blend_weight == 0.08
    # at the positions where the rise began, the springs pull as before (the anchor term is zero there)
    assert _spring_force(axis.master, x_m) == pytest.approx(0.92 * before[0], rel=1e-12)
    assert _spring_force(axis.slave, x_s) == pytest.approx(0.92 * before[1], rel=1e-12)
    weights = [axis.blend_weight]
    for _ in range(14):
        axis.update_ramp(0.0)
        weights.append(axis.blend_weight)
    assert weights == pytest.approx([min(1.0, 0.08 * k) for k in range(1, 16)], abs=1e-12)
    assert axis.master.impedance == blend(Z_M1, Z_M2, 1.0)
    assert axis.slave.impedance == blend(Z_S1, Z_M2, 1.0)


def test_the_ramp_needs_the_gap_below_its_distance_and_falls_back_away():
    axis = _moved_axis(ramp_distance_m=0.002, ramp_time_s=0.01)
    axis.update_ramp(0.002)  # at the distance: not near
    assert axis.blend_weight == 0.0 and axis.master.impedance == Z_M1
    for _ in range(3):
        axis.update_ramp(0.0015)
    assert axis.blend_weight == pytest.approx(0.3)
    axis.update_ramp(0.5)
    assert axis.blend_weight == pytest.approx(0.2)
    for _ in range(5):
        axis.update_ramp(0.5)
    assert axis.blend_weight == 0.0 and axis.master.impedance == blend(Z_M1, Z_M2, 0.0)


def test_without_a_ramp_distance_nothing_ramps():
    axis = _moved_axis(ramp_time_s=0.01)
    for _ in range(20):
        axis.update_ramp(0.0)
    assert axis.blend_weight == 0.0 and axis.master.impedance == Z_M1 and axis.slave.impedance == Z_S1
    assert _axis().ramp_rate == 0.0  # no ramp time: no ramp rate


def test_in_contact_the_ramp_goes_on_for_the_master_only_whatever_the_gap():
    axis = _moved_axis(ramp_distance_m=0.002, ramp_time_s=0.01)
    for _ in range(4):
        axis.update_ramp(0.001)
    master_blend = axis.master.impedance
    assert master_blend == blend(Z_M1, Z_M2, axis.blend_weight)
    x_s = axis.slave.position_m
    axis.set_contact(True)
    # a ramp under way: the master keeps its blended model; the slave switches to Z_s2 at its position
    assert axis.master.impedance == master_blend
    assert axis.slave.impedance == Z_S2 and axis.slave.anchor_m == x_s
    for _ in range(3):
        axis.update_ramp(0.5)  # far, but in contact: still near
    assert axis.blend_weight == pytest.approx(0.7)
    assert axis.master.impedance == blend(Z_M1, Z_M2, axis.blend_weight)
    assert axis.slave.impedance == Z_S2
    axis.set_contact(False)
    assert axis.blend_weight == 0.0
    assert axis.master.impedance == Z_M1 and axis.master.anchor_m == 0.0
    # the ramp starts again from 0, anchored afresh where the models are now
    axis.update_ramp(0.001)
    assert axis.blend_weight == pytest.approx(0.1)


def test_a_repeated_verdict_changes_nothing():
    axis = _moved_axis()
    state = (axis.master.position_m, axis.master.velocity_m_s, axis.slave.position_m, axis.slave.velocity_m_s)
    axis.set_contact(False)  # already out of contact: the slave's velocity is not reset to k_f v_m
    assert (axis.master.position_m, axis.master.velocity_m_s, axis.slave.position_m, axis.slave.velocity_m_s) == state
    axis.set_contact(True)
    anchors = (axis.master.anchor_m, axis.slave.anchor_m)
    for _ in range(100):
        axis.step(3.0, 0.5)
    axis.set_contact(True)  # again: the anchors stay where contact began
    assert (axis.master.anchor_m, axis.slave.anchor_m) == anchors
    assert axis.in_contact


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_the_commanded_force_is_capped_on_each_side_and_the_master_sees_the_hand_only(sign):
    capped, free = _axis(force_limit_n=1.0), _axis()
    for axis in (capped, free):
        axis.set_contact(True)
    for _ in range(50):
        xm_c, xs_c = capped.step(sign * 4.0, 0.3)
        xm_f, xs_f = free.step(sign * 4.0, 0.0)
        assert capped.commanded_force_n == sign * 1.0  # k_f f_h = 2.52 N, capped at 1 N
        assert free.commanded_force_n == pytest.approx(sign * K_F * 4.0)
        assert xm_c == xm_f  # the tissue force and the cap never reach the master's model
    reference = _axis()
    reference.set_contact(True)
    for _ in range(50):
        reference.slave.step(sign * 1.0 - 0.3)  # what the capped slave must have been fed
    assert capped.slave.position_m == pytest.approx(reference.slave.position_m, rel=1e-12)
    assert capped.force_limit_n == 1.0 and free.force_limit_n == float("inf")


def test_out_of_contact_the_slave_ignores_the_tissue_force():
    a, b = _axis(), _axis()
    for _ in range(100):
        assert a.step(2.0, 1.5) == b.step(2.0, 0.0)


def test_a_new_axis_commands_no_force_and_is_out_of_contact():
    axis = _axis(force_limit_n=2.0)
    assert axis.commanded_force_n == 0.0 and axis.in_contact is False and axis.blend_weight == 0.0


@pytest.mark.parametrize("limit", [None, 1.0])
def test_a_follow_axis_is_the_two_free_models_fed_the_hand_force_and_the_capped_scaled_one(limit):
    from teleop.impedance import ReferenceModel
    from teleop.switching import FollowAxis

    axis = FollowAxis(Z_M1, Z_S1, K_F, DT, force_limit_n=limit)
    master, slave = ReferenceModel(Z_M1, DT), ReferenceModel(Z_S1, DT)
    cap = float("inf") if limit is None else limit
    for k in range(200):
        f_h = 3.0 if k < 100 else -3.0
        commanded = max(-cap, min(cap, K_F * f_h))
        assert axis.step(f_h, 0.7) == (master.step(f_h), slave.step(commanded))  # the tissue force is not used
        assert axis.commanded_force_n == commanded
    assert axis.master.impedance == Z_M1 and axis.slave.impedance == Z_S1
