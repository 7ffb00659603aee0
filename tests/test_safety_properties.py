"""Property-based tests (hypothesis) of switching safety: the controller with its supervisor, fed
arbitrary bounded forces (noise and spikes) and an arbitrary contact switching pattern.

The claims (teleop/safety.py):
- the reference positions and velocities stay finite, inside the workspaces and below the
  velocity limit, and a reference moves per cycle by no more than a bound derived from the limits
  and the reference models' parameters: no switch makes it jump (bumpless);
- with the force limit on, the force commanded into the tissue never exceeds it;
- a fault latches; the safe references then move smoothly and end clear of the tissue.
(The contact detector's debounce and hysteresis and the device lifecycle state machine have their
own hypothesis tests: tests/test_teleop_pid_contact.py, tests/test_drivers_lifecycle.py.)
"""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers import ForceSensor, Robot, RobotCommand, RobotState, Wrench
from teleop.config import SafetyConfig, load_config
from teleop.contact import ContactDetector
from teleop.controller import Controller
from teleop.safety import SafetyState, Supervisor

ROOT = Path(__file__).resolve().parents[1]
CONTROLLERS = {name: load_config(ROOT / "configs" / f"{name}.yaml").run.controller for name in ("sim_mva", "vcan_mva")}
MAX_FORCE_N = 60.0  # the operator and tissue forces fed in are within +-60 N (JR3 and ATI ranges: 111 and 32 N)
WORKSPACE_M = (-0.05, 0.05)


class StandInRobot(Robot):
    """A robot the supervisor watches but the tests never read: they hand the readings in."""

    def __init__(self, name: str, link: object = None) -> None:
        super().__init__(name)
        self.axis_names = ("x",)
        self.position_limits_m = (WORKSPACE_M,)
        self.link = link  # a CAN proxy's node link (drivers.can.link), which the supervisor watches

    def _read_state(self) -> RobotState:
        raise AssertionError("the tests hand the readings in")

    def _write_command(self, command: RobotCommand) -> None:
        raise AssertionError("the tests read the commands from the controller")


class StandInSensor(ForceSensor):
    def __init__(self, name: str, range_n: float) -> None:
        super().__init__(name)
        self.rated_range = (range_n,) * 6

    def _read_wrench(self) -> Wrench:
        raise AssertionError("the tests hand the readings in")

    def _tare(self, samples: int) -> Wrench:
        raise AssertionError("not tared here")


def _rig(name: str, force_limit_n: float | None = 5.5) -> tuple[Controller, Supervisor, SafetyConfig]:
    ctl = CONTROLLERS[name]
    controller = Controller(ctl, ("x",), ("x",), force_limit_n=force_limit_n)
    safety = SafetyConfig(force_limit_n=force_limit_n, slave_workspace_m=WORKSPACE_M, stuck_window_s=None,
                          max_force_step_n=None, tissue_force_limit_n=1e9, max_effort_saturated_s=1e9,
                          max_reference_acceleration_m_s2=1e12, staleness_limit_s=1e9)
    supervisor = Supervisor(safety, controller, ctl.period_s, StandInRobot("master"), StandInRobot("slave"),
                            StandInSensor("master_ft", 1e9), StandInSensor("slave_ft", 1e9), clock=lambda: 0.0)
    return controller, supervisor, safety


forces = st.floats(-MAX_FORCE_N, MAX_FORCE_N, allow_nan=False)
#: per cycle: hand force, tissue force, whether to toggle contact; spikes are just large draws
cycles = st.lists(st.tuples(forces, forces, st.booleans()), min_size=1, max_size=400)


def _per_step_bound(controller: Controller, v_max: float, dt: float) -> float:
    """The most a reference can move in one cycle: v_max dt plus what the largest acceleration any
    of its models can have inside the workspace adds within the step (exact ZOH, held force)."""
    switched = controller.switched
    worst = 0.0
    for z in (switched.z_m1, switched.z_m2, switched.z_s1, switched.z_s2):
        span = WORKSPACE_M[1] - WORKSPACE_M[0]
        force = MAX_FORCE_N * (1 + controller.config.force_scale) + z.stiffness_n_per_m * span
        acceleration = (force + z.damping_ns_per_m * v_max) / z.mass_kg
        worst = max(worst, v_max * dt + 0.5 * acceleration * dt * dt)
    return worst


@settings(max_examples=60, deadline=None)
@given(name=st.sampled_from(sorted(CONTROLLERS)), steps=cycles)
def test_references_stay_finite_bounded_and_continuous_under_any_forces_and_switching(name, steps):
    controller, supervisor, safety = _rig(name)
    dt = controller.config.period_s
    v_max = safety.max_reference_velocity_m_s
    bound = _per_step_bound(controller, v_max, dt)
    switched = controller.switched
    controller.detector = ContactDetector(math.inf, -math.inf, 0.0, 0.0)  # never switches: the pattern is the test's
    previous = (switched.master.position_m, switched.slave.position_m)
    for k, (hand_n, tissue_n, toggle) in enumerate(steps):
        if toggle:
            switched.set_contact(not switched.in_contact)
        # the robots track perfectly: their positions are the references
        master = RobotState(k * dt, (switched.master.position_m,), (switched.master.velocity_m_s,))
        slave = RobotState(k * dt, (switched.slave.position_m,), (switched.slave.velocity_m_s,))
        controller.update(k * dt, master, slave, Wrench(k * dt, hand_n, 0, 0, 0, 0, 0), Wrench(k * dt, -tissue_n, 0, 0, 0, 0, 0), None)
        supervisor.after_update(k * dt, k)
        for model, before in ((switched.master, previous[0]), (switched.slave, previous[1])):
            assert math.isfinite(model.position_m) and math.isfinite(model.velocity_m_s)
            assert WORKSPACE_M[0] <= model.position_m <= WORKSPACE_M[1]
            assert abs(model.velocity_m_s) <= v_max
            assert abs(model.position_m - before) <= bound * (1 + 1e-9)
        previous = (switched.master.position_m, switched.slave.position_m)


@settings(max_examples=60, deadline=None)
@given(hand=st.lists(st.floats(-1e3, 1e3, allow_nan=False), min_size=1, max_size=200),
       limit=st.floats(0.1, 20.0), in_contact=st.booleans())
def test_the_commanded_tissue_force_never_exceeds_the_limit(hand, limit, in_contact):
    controller, _, _ = _rig("sim_mva", force_limit_n=limit)
    switched = controller.switched
    switched.set_contact(in_contact)
    for hand_n in hand:
        switched.step(hand_n, 0.0)
        assert abs(switched.commanded_force_n) <= limit
        assert switched.commanded_force_n == max(-limit, min(limit, controller.config.force_scale * hand_n))


@settings(max_examples=40, deadline=None)
@given(name=st.sampled_from(sorted(CONTROLLERS)), steps=cycles, trip_at=st.integers(0, 399))
def test_a_fault_in_contact_latches_and_the_retreat_is_smooth_and_ends_clear(name, steps, trip_at):
    """After a fault in contact, the slave reference moves away from the heart monotonically, by
    exactly the retreat distance, on a path whose steps never exceed the minimum-jerk peak speed."""
    controller, supervisor, safety = _rig(name)
    dt = controller.config.period_s
    switched = controller.switched
    switched.set_contact(True)
    trip_at = min(trip_at, len(steps) - 1)
    for k, (hand_n, tissue_n, _) in enumerate(steps[:trip_at + 1]):
        controller.switched.step(hand_n, tissue_n)
    supervisor._fault("device_fault", "slave_ft", "injected by the test", trip_at * dt, trip_at)
    assert supervisor.state is SafetyState.RETREAT
    start = supervisor.references(trip_at * dt)[1][0]
    peak_step = 1.875 * safety.retreat_distance_m / safety.retreat_time_s * dt  # minimum jerk peak speed 15/8 d/T
    previous = start
    n = math.ceil(safety.retreat_time_s / dt) + 10
    for i in range(1, n):
        reference = supervisor.references((trip_at + i) * dt)[1][0]
        assert reference <= previous  # away from the heart, never back
        assert previous - reference <= peak_step * (1 + 1e-6)
        previous = reference
    assert start - previous == pytest.approx(safety.retreat_distance_m, abs=1e-12)  # ends the retreat distance away
    supervisor._fault("stale", "master", "a second fault", n * dt, n)
    assert supervisor.state is SafetyState.RETREAT and len(supervisor.faults) == 2  # latched: logged, no new reaction


# -- detections that the fault configs do not exercise, and the operator's reset ---------------------
NOW_S = [0.0]  # the devices' clock in these tests: the time of the latest readings


def _readings(t: float, x_slave: float = 0.0, f_e: float = 0.0, f_h: float = 0.0):
    NOW_S[0] = t
    return (RobotState(t, (0.0,), (0.0,)), RobotState(t, (x_slave,), (0.0,)), Wrench(t, f_h, 0, 0, 0, 0, 0),
            Wrench(t, -f_e, 0, 0, 0, 0, 0), None)


def _can_rig():
    controller, _, safety = _rig("vcan_mva")
    link = SimpleNamespace(heartbeat_rx_s=0.0, activated_s=0.0, node_id=2)
    slave = StandInRobot("slave", link)
    can_master = SimpleNamespace(errors={"can0": 0})
    supervisor = Supervisor(SafetyConfig(slave_workspace_m=WORKSPACE_M), controller, 1e-3, StandInRobot("master"), slave,
                            StandInSensor("master_ft", 30.0), StandInSensor("slave_ft", 30.0),
                            devices={"slave": slave}, can_master=can_master, clock=lambda: NOW_S[0])
    return controller, supervisor, slave, can_master


def test_bus_errors_and_corrupted_frames_are_detected_and_named():
    _, supervisor, slave, can_master = _can_rig()
    assert not supervisor.check(0.0, 0, *_readings(0.0))
    slave.count("tx_error")
    assert supervisor.check(0.001, 1, *_readings(0.001))
    assert [(f.kind, f.device) for f in supervisor.faults] == [("bus_error", "slave")]
    can_master.errors["can0"] = 2
    slave.count("rx_corrupted")
    supervisor.check(0.002, 2, *_readings(0.002))
    assert [(f.kind, f.device) for f in supervisor.faults][1:] == [("frames_rejected", "slave"), ("bus_error", "bus can0")]


@pytest.mark.parametrize("readings, kind", [
    (dict(x_slave=0.08), "workspace"),
    (dict(f_e=6.0), "tissue_force"),
    (dict(f_e=31.0), "sensor_saturated"),
])
def test_limits_on_the_measured_slave_are_faults(readings, kind):
    _, supervisor, _, _ = _can_rig()
    supervisor.check(0.0, 0, *_readings(0.0))
    supervisor.check(0.001, 1, *_readings(0.001, **readings))
    assert supervisor.faults and supervisor.faults[0].kind == kind
    assert supervisor.state is SafetyState.HOLD  # out of contact: hold


def test_a_node_without_heartbeat_is_silent():
    _, supervisor, slave, _ = _can_rig()
    supervisor.check(0.29, 290, *_readings(0.29))
    assert not supervisor.faults
    supervisor.check(0.31, 310, *_readings(0.31))
    assert [(f.kind, f.device) for f in supervisor.faults] == [("node_silent", "slave")]


def test_a_saturated_pid_is_a_fault_after_its_time():
    controller, supervisor, _, _ = _can_rig()
    controller.switched_pids[1].saturated = True
    for k in range(50):
        supervisor.after_update(k * 1e-3, k)
        assert supervisor.faults == [] if k < 49 else supervisor.faults[0].kind == "effort_saturated"


def test_the_fault_latches_until_the_operator_resets_and_then_teleoperation_resumes():
    controller, supervisor, _, _ = _can_rig()
    controller.switched.set_contact(True)
    supervisor.check(0.0, 0, *_readings(0.0, f_e=math.nan))
    assert supervisor.state is SafetyState.RETREAT and supervisor.faults[0].kind == "non_finite"
    for k in range(1, 100):  # the fault is gone (a live, changing force), the latch stays
        assert supervisor.check(k * 1e-3, k, *_readings(k * 1e-3, f_e=0.5 + 1e-3 * k))
    supervisor.reset()
    assert supervisor.state is SafetyState.OK and not controller.switched.in_contact
    assert len(supervisor.faults) == 1  # the log is kept
    assert not supervisor.check(0.1, 100, *_readings(0.1))


def test_a_reading_older_than_the_staleness_limit_on_the_devices_clock_is_a_fault():
    _, supervisor, _, _ = _can_rig()
    master, slave, master_wrench, slave_wrench, _ = _readings(0.0)
    NOW_S[0] = 0.004
    assert not supervisor.check(0.004, 4, master, slave, master_wrench, slave_wrench, None)
    NOW_S[0] = 0.0051
    assert supervisor.check(0.0051, 5, master, slave, master_wrench, slave_wrench, None)
    assert {(f.kind, f.device) for f in supervisor.faults} == {("stale", "master"), ("stale", "slave"),
                                                                ("stale", "master_ft"), ("stale", "slave_ft")}
    assert supervisor.zero_effort() == (True, True)  # no usable state: no effort
