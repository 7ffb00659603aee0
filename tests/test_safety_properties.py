"""Property-based tests (hypothesis) of the safety claims (teleop/safety.py), with the real default
limits (``SafetyConfig()``): the controller with its supervisor, cycle by cycle as teleop.loop runs
them, fed arbitrary forces (noise, drifts and spikes) and an arbitrary contact switching pattern,
on one axis and on two (a switched axis and a follow axis), in either scheme.

The claims:
- on every controlled axis, follow axes included, the reference positions and velocities stay
  finite, inside the workspaces and below the velocity limit, and a reference moves per cycle by
  no more than a bound derived from the limits and the reference models' parameters: no switch
  makes it jump (bumpless), whether the supervisor has tripped or not;
- the force commanded into the tissue never exceeds the force limit, on any axis;
- a fault latches; in contact the slave backs away on the switched axis, monotonically and
  smoothly, and ends exactly the retreat distance away, while every other reference holds;
  out of contact every reference holds.
What each detection fires on is in tests/test_safety_detection.py; the ramp's claims in
tests/test_teleop_switching.py and tests/test_ramp_config.py.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from safety_rig import ATI_RANGE, JR3_RANGE, WORKSPACE_M, Rig, StandInRobot, StandInSensor, controller_config, rig

from drivers import RobotState
from teleop.config import SafetyConfig
from teleop.controller import Controller
from teleop.impedance import Impedance
from teleop.safety import SafetyState, Supervisor

MAX_FORCE_N = 60.0  # the forces fed in are within +-60 N (JR3 and ATI ranges: 111 and 32 N)
#: (config, scheme): one axis at 10 kHz and at 1 kHz, two axes (x switched, y following) in either scheme
RIGS = [("sim_mva", None), ("vcan_mva", None), ("study_line", None), ("study_line", "direct_force_reflection")]


def _rig(name: str, scheme: str | None) -> Rig:
    return rig(config=controller_config(name, **({"scheme": scheme} if scheme else {})))


def _impedances(rig_: Rig) -> list[Impedance]:
    c = rig_.controller.config
    specs = [c.master.no_contact, c.master.contact, c.slave.no_contact, c.slave.contact]
    if c.force_reflection.master is not None:
        specs.append(c.force_reflection.master)
    return [spec.impedance() for spec in specs]


def _per_step_bound(rig_: Rig) -> float:
    """The most a reference can move in one cycle: v_max dt plus what the largest acceleration any
    of its models can have inside the workspace adds within the step (exact ZOH, held force). The
    force into a model is at most f_h, k_f f_h + f_e (the switched slave) or f_h + f_e / k_f (force
    reflection's master); the force-reflection slave moves k_f times its master."""
    dt, kf = rig_.dt, rig_.controller.config.force_scale
    v_max = rig_.safety.max_reference_velocity_m_s
    span = WORKSPACE_M[1] - WORKSPACE_M[0]
    worst = 0.0
    for z in _impedances(rig_):
        force = MAX_FORCE_N * (1 + kf + 1 / kf) + z.stiffness_n_per_m * span
        acceleration = (force + z.damping_ns_per_m * v_max) / z.mass_kg
        worst = max(worst, v_max * dt + 0.5 * acceleration * dt * dt)
    return worst * max(1.0, kf)


#: per cycle and axis: a force as a drift from the last one (noise, a slow push) or a new value (a spike)
force_step = st.one_of(st.tuples(st.just(False), st.floats(-0.8, 0.8)),
                       st.tuples(st.just(True), st.floats(-MAX_FORCE_N, MAX_FORCE_N)))
#: per cycle: (hand, tissue) steps on two axes, whether to toggle contact
cycles = st.lists(st.tuples(force_step, force_step, force_step, force_step, st.booleans()), min_size=1, max_size=300)


def _next(value: float, step: tuple[bool, float]) -> float:
    absolute, amount = step
    return amount if absolute else max(-MAX_FORCE_N, min(MAX_FORCE_N, value + amount))


def _models(controller: Controller):
    for i, channel in enumerate(controller.channels):
        yield i, "master", channel.master
        yield i, "slave", channel.slave


@settings(max_examples=60, deadline=None)
@given(which=st.sampled_from(RIGS), steps=cycles)
def test_references_stay_finite_bounded_and_continuous_on_every_axis(which, steps):
    r = _rig(*which)
    controller = r.controller
    limits = controller.limits
    v_max = r.safety.max_reference_velocity_m_s
    bound = _per_step_bound(r)
    n = len(controller.axes)
    hand, tissue = [0.0, 0.0], [0.0, 0.0]
    previous = {(i, role): model.position_m for i, role, model in _models(controller)}
    for k, (h_x, h_y, e_x, e_y, toggle) in enumerate(steps):
        if toggle:  # a switching pattern of the test's own, besides the detector's
            controller.switched.set_contact(not controller.switched.in_contact)
        hand = [_next(hand[0], h_x), _next(hand[1], h_y)]
        tissue = [_next(tissue[0], e_x), _next(tissue[1], e_y)]
        r.cycle(k, *r.readings(k * r.dt, tuple(hand[:n]), tuple(tissue[:n])))
        for i, role, model in _models(controller):
            lo, hi = (limits.master_m if role == "master" else limits.slave_m)[i]
            assert math.isfinite(model.position_m) and math.isfinite(model.velocity_m_s)
            assert lo <= model.position_m <= hi
            assert abs(model.velocity_m_s) <= v_max
            assert abs(model.position_m - previous[i, role]) <= bound * (1 + 1e-9), (i, role)
            previous[i, role] = model.position_m
        # what the robots were told to track is what the models hold: the row's references
        row = controller.last_row
        for i in range(n):
            assert row[5 + 12 * i] == controller.channels[i].master.position_m
            assert row[10 + 12 * i] == controller.channels[i].slave.position_m


@settings(max_examples=12, deadline=None)
@given(which=st.sampled_from(RIGS[1:]), hand=st.tuples(st.floats(-40.0, 40.0), st.floats(-40.0, 40.0)),
       tissue=st.tuples(st.floats(-20.0, 20.0), st.floats(-20.0, 20.0)), in_contact=st.booleans())
def test_the_controller_stops_every_reference_at_its_limits_and_says_so(which, hand, tissue, in_contact):
    """Steady forces for 4 s drive references to the workspace edges and the speed limit: the
    controller alone (no supervisor to trip and hold) keeps every one of them, follow axes
    included, inside its workspace and below the velocity limit, and lists each limit that acted."""
    r = _rig(*which)
    controller = r.controller
    limits = controller.limits
    v_max = limits.max_velocity_m_s
    n = len(controller.axes)
    controller.switched.set_contact(in_contact)
    acted = set()
    for k in range(4000):
        before = {(i, role): (model.position_m, model.velocity_m_s) for i, role, model in _models(controller)}
        controller.update(k * r.dt, *r.readings(k * r.dt, hand[:n], tissue[:n]))
        for i, role, model in _models(controller):
            lo, hi = (limits.master_m if role == "master" else limits.slave_m)[i]
            assert lo <= model.position_m <= hi and abs(model.velocity_m_s) <= v_max, (i, role)
        for clamp in controller.clamps:
            i = controller.axes.index(clamp.axis)
            acted.add((i, clamp.role, clamp.kind))
            assert clamp.kind in ("velocity", "workspace")
        for i, role, model in _models(controller):  # a reference at a limit is in the list
            x, v = model.position_m, model.velocity_m_s
            if x in (limits.master_m if role == "master" else limits.slave_m)[i] and x != before[i, role][0]:
                assert (i, role, "workspace") in acted or (i, role, "velocity") in acted


@settings(max_examples=60, deadline=None)
@given(which=st.sampled_from(RIGS), hand=st.lists(st.tuples(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3)), min_size=1,
                                                     max_size=200),
       limit=st.floats(0.1, 20.0), in_contact=st.booleans())
def test_the_commanded_tissue_force_never_exceeds_the_limit_on_any_axis(which, hand, limit, in_contact):
    r = rig(config=_rig(*which).controller.config, force_limit_n=limit)
    kf = r.controller.config.force_scale
    r.controller.switched.set_contact(in_contact)
    for forces in hand:
        for channel, f_h in zip(r.controller.channels, forces):
            channel.step(f_h, 0.0)
            assert abs(channel.commanded_force_n) <= limit
            assert channel.commanded_force_n == max(-limit, min(limit, kf * f_h))


def test_the_default_limit_caps_the_commanded_force_at_5_5_n():
    r = rig("vcan_mva")
    assert r.safety.force_limit_n == 5.5
    r.cycle(0, *r.readings(0.0, (40.0,), (0.0,)))
    assert r.controller.switched.commanded_force_n == 5.5


def _drive_into_contact(r: Rig, steps) -> int:
    """Some cycles of arbitrary small forces in contact; returns the next cycle."""
    r.controller.switched.set_contact(True)
    n = len(r.controller.axes)
    hand, tissue = [0.5] * 2, [0.3] * 2
    for k, (h_x, h_y, e_x, e_y, _) in enumerate(steps):
        hand = [max(-2.0, min(2.0, hand[0] + 0.1 * h_x[1] / 60)), max(-2.0, min(2.0, hand[1] + 0.1 * h_y[1] / 60))]
        tissue = [max(0.0, min(2.0, tissue[0] + 0.1 * e_x[1] / 60)), max(-1.0, min(1.0, tissue[1] + 0.1 * e_y[1] / 60))]
        r.controller.update(k * r.dt, *r.readings(k * r.dt, tuple(hand[:n]), tuple(tissue[:n])))
    return len(steps)


@settings(max_examples=40, deadline=None)
@given(which=st.sampled_from(RIGS), steps=cycles)
def test_a_fault_in_contact_retreats_on_the_switched_axis_smoothly_and_holds_every_other_reference(which, steps):
    """After a fault in contact, the slave reference moves away from the heart monotonically, by
    exactly the retreat distance, on a path whose steps never exceed the minimum-jerk peak speed;
    the master's references and the slave's follow axes hold where they were."""
    r = _rig(*which)
    safety = r.safety
    trip_at = _drive_into_contact(r, steps)
    held_master, held_slave = r.controller.reference_positions()
    r.supervisor._fault("device_fault", "slave_ft", "injected by the test", trip_at * r.dt, trip_at)
    assert r.supervisor.state is SafetyState.RETREAT
    peak_step = 1.875 * safety.retreat_distance_m / safety.retreat_time_s * r.dt  # minimum jerk peak speed 15/8 d/T
    start = r.supervisor.references(trip_at * r.dt)[1][0]
    assert start == held_slave[0]  # no jump at the trip
    previous = start
    n = math.ceil(safety.retreat_time_s / r.dt) + 10
    for i in range(n):
        k = trip_at + i
        assert r.cycle(k, *r.readings(k * r.dt, (1.0,) * len(held_master)))  # tripped: the controller tracks
        master, slave = r.controller.reference_positions()
        assert master == held_master and slave[1:] == held_slave[1:]  # everything else holds
        assert slave[0] <= previous  # away from the heart, never back
        assert previous - slave[0] <= peak_step * (1 + 1e-6)
        previous = slave[0]
    assert start - previous == pytest.approx(safety.retreat_distance_m, abs=1e-12)  # ends the retreat distance away
    # (the tissue force the test feeds is constant: the frozen-sensor check may have logged it too)
    end = trip_at + n
    r.supervisor._fault("stale", "master", "a second fault", end * r.dt, end)
    assert r.supervisor.state is SafetyState.RETREAT and r.supervisor.faults[-1].kind == "stale"  # latched: logged
    assert r.supervisor.references(end * r.dt)[1][0] == previous  # no new reaction


@settings(max_examples=30, deadline=None)
@given(which=st.sampled_from(RIGS), steps=cycles)
def test_a_fault_out_of_contact_holds_every_reference(which, steps):
    r = _rig(*which)
    n = len(r.controller.axes)
    for k, (h_x, h_y, _, _, _) in enumerate(steps):
        r.controller.update(k * r.dt, *r.readings(k * r.dt, (h_x[1] / 30, h_y[1] / 30)[:n]))
    r.controller.switched.set_contact(False)
    held = r.controller.reference_positions()
    trip_at = len(steps)
    r.supervisor._fault("device_fault", "master_ft", "injected by the test", trip_at * r.dt, trip_at)
    assert r.supervisor.state is SafetyState.HOLD
    for i in range(50):
        r.cycle(trip_at + i, *r.readings((trip_at + i) * r.dt, (5.0,) * n))
        assert r.controller.reference_positions() == held


# -- device checks, the operator's reset -------------------------------------------------------------
def _can_rig():
    link = SimpleNamespace(heartbeat_rx_s=0.0, activated_s=0.0, node_id=2)
    slave = StandInRobot("slave", link=link)
    can_master = SimpleNamespace(errors={"can0": 0})
    r = rig("vcan_mva", devices={"slave": slave}, can_master=can_master, slave=slave)
    return r, slave, can_master


def test_bus_errors_and_corrupted_frames_are_detected_and_named():
    r, slave, can_master = _can_rig()
    assert not r.cycle(0, *r.readings(0.0))
    slave.count("tx_error")
    assert r.cycle(1, *r.readings(0.001))
    assert [(f.kind, f.device) for f in r.supervisor.faults] == [("bus_error", "slave")]
    can_master.errors["can0"] = 2
    slave.count("rx_corrupted")
    r.cycle(2, *r.readings(0.002))
    assert [(f.kind, f.device) for f in r.supervisor.faults][1:] == [("frames_rejected", "slave"), ("bus_error", "bus can0")]


def test_a_node_without_heartbeat_is_silent():
    r, _, _ = _can_rig()
    r.now_s[0] = 0.29
    r.supervisor.check(0.29, 290, *r.readings(0.29))
    assert not r.supervisor.faults
    r.now_s[0] = 0.31
    r.supervisor.check(0.31, 310, *r.readings(0.31))
    assert [(f.kind, f.device) for f in r.supervisor.faults] == [("node_silent", "slave")]


def test_the_fault_latches_until_the_operator_resets_and_then_teleoperation_resumes():
    r, _, _ = _can_rig()
    r.controller.switched.set_contact(True)
    r.cycle(0, *r.readings(0.0, (0.0,), (math.nan,)))
    assert r.supervisor.state is SafetyState.RETREAT and r.supervisor.faults[0].kind == "non_finite"
    for k in range(1, 100):  # the fault is gone (a live, changing force), the latch stays
        assert r.cycle(k, *r.readings(k * 1e-3, (0.0,), (0.5 + 1e-3 * k,)))
    r.supervisor.reset()
    assert r.supervisor.state is SafetyState.OK and not r.controller.switched.in_contact
    assert len(r.supervisor.faults) == 1  # the log is kept
    assert not r.cycle(100, *r.readings(0.1))


def test_a_robot_with_an_unusable_state_gets_zero_effort():
    r, _, _ = _can_rig()
    master, slave, hand, tissue, heart = r.readings(0.0)
    r.cycle(0, master, RobotState(0.0, (math.nan,), (0.0,)), hand, tissue, heart)
    assert r.supervisor.zero_effort() == (False, True)
    command_m, command_s = r.controller.track(0.001, master, RobotState(0.001, (0.01,), (0.0,)), hand, tissue, None,
                                              *r.supervisor.references(0.001), *r.supervisor.zero_effort())
    assert command_s.efforts == (0.0,)


def test_the_controller_is_supervised_with_the_limits_the_safety_config_gives():
    """A controller built without limits gets the supervisor's; the slave's switched axis uses
    slave_workspace_m, every other reference its robot's position limits."""
    ctl = controller_config("study_line")
    controller = Controller(ctl, ("x", "y"), ("x", "y"))
    assert controller.limits is None
    robots = StandInRobot("master", ("x", "y")), StandInRobot("slave", ("x", "y"))
    sensors = StandInSensor("master_ft", JR3_RANGE), StandInSensor("slave_ft", ATI_RANGE)
    Supervisor(SafetyConfig(slave_workspace_m=(-0.01, 0.02)), controller, ctl.period_s, *robots, *sensors)
    limits = controller.limits
    assert limits.slave_m == [(-0.01, 0.02), WORKSPACE_M] and limits.master_m == [WORKSPACE_M, WORKSPACE_M]
    assert limits.max_velocity_m_s == 0.5
