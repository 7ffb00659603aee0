"""What the supervisor does with what devices report and after a fault, checked value by value on
stand-in devices (tests/safety_rig.py): CAN frames rejected, frames refused by the interface (a
node's and a SYNC's), a silent node, a device's own fault, each logged once with its numbers; the
latch (hold out of contact, retreat in contact, the retreat's path); zero effort for an unusable
robot; the operator's reset.

Written against the mutation check (benchmarks/mutation.py).
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest
from safety_rig import StandInRobot, rig

from teleop.config import SafetyConfig
from teleop.safety import SafetyState, minimum_jerk

WORKSPACE_M = (-0.05, 0.05)


def _can_rig(heartbeat_rx_s: float | None = 0.0, activated_s: float | None = 0.0, name: str = "vcan_mva", **safety):
    link = SimpleNamespace(heartbeat_rx_s=heartbeat_rx_s, activated_s=activated_s, node_id=2)
    slave = StandInRobot("slave", link=link)
    bus = SimpleNamespace(errors={"can0": 0})
    config = SafetyConfig(slave_workspace_m=WORKSPACE_M, **safety)
    r = rig(name, safety=config, devices={"slave": slave}, can_master=bus, slave=slave)
    return r, slave, link, bus


def _quiet(r, cycles: range) -> None:
    for k in cycles:
        assert not r.cycle(k, *r.readings(k * r.dt)), r.supervisor.faults


def _faults(r) -> list[tuple[str, str, int]]:
    return [(f.kind, f.device, f.cycle) for f in r.supervisor.faults]


def test_frames_that_failed_the_crc_or_did_not_decode_are_a_fault_with_their_count():
    r, slave, _, _ = _can_rig()
    _quiet(r, range(3))
    slave.count("rx_corrupted", 2)
    slave.count("rx_rejected")
    assert r.cycle(3, *r.readings(3e-3))
    (fault,) = r.supervisor.faults
    assert (fault.kind, fault.device, fault.cycle) == ("frames_rejected", "slave", 3)
    assert fault.message == "3 frame(s) failed the CRC or did not decode (3 so far)"
    assert r.supervisor.state is SafetyState.HOLD  # out of contact


def test_a_frame_the_interface_refused_is_a_bus_error_and_so_is_a_refused_sync():
    r, slave, _, bus = _can_rig()
    _quiet(r, range(2))
    slave.count("tx_error", 2)
    bus.errors["can0"] = 1
    assert r.cycle(2, *r.readings(2e-3))
    assert _faults(r) == [("bus_error", "slave", 2), ("bus_error", "bus can0", 2)]
    assert [f.time_s for f in r.supervisor.faults] == [pytest.approx(2e-3)] * 2
    assert [f.message for f in r.supervisor.faults] == [
        "the interface refused 2 frame(s)", "1 SYNC frame(s) refused by the interface"]


def test_a_node_is_silent_exactly_when_its_heartbeat_is_older_than_the_limit():
    limit = SafetyConfig().node_silent_s
    r, _, link, _ = _can_rig()
    cycles = round(limit / 1e-3)
    _quiet(r, range(cycles + 1))  # heard at 0: at exactly the limit, not yet silent
    assert r.cycle(cycles + 1, *r.readings((cycles + 1) * 1e-3))
    (fault,) = r.supervisor.faults
    assert (fault.kind, fault.device, fault.cycle) == ("node_silent", "slave", cycles + 1)
    assert fault.message == "no heartbeat from node 2 since 0.0000 s"
    # a heartbeat resets the clock; before the first one, the node's activation counts
    r2, _, link2, _ = _can_rig(heartbeat_rx_s=None, activated_s=0.2)
    link2.heartbeat_rx_s = None
    _quiet(r2, range(cycles + 150))  # 0.45 s: within 0.3 s of the activation at 0.2 s
    r3, _, _, _ = _can_rig(heartbeat_rx_s=None, activated_s=None)  # never activated: nothing to time
    _quiet(r3, range(cycles + 5))


def test_a_fault_a_device_reports_is_logged_with_its_kind_and_message():
    r, slave, _, _ = _can_rig()
    _quiet(r, range(2))
    slave.report_fault("overcurrent", "motor 1 above 3 A", 0.002)
    assert r.cycle(2, *r.readings(2e-3))
    (fault,) = r.supervisor.faults
    assert (fault.kind, fault.device, fault.message) == ("device_fault", "slave", "overcurrent: motor 1 above 3 A")


def test_each_kind_and_device_is_logged_once_and_reset_clears_the_latch_but_keeps_the_log():
    r, slave, _, _ = _can_rig()
    _quiet(r, range(2))
    slave.count("rx_corrupted")
    assert r.cycle(2, *r.readings(2e-3))
    slave.count("rx_corrupted")
    assert r.cycle(3, *r.readings(3e-3))
    assert _faults(r) == [("frames_rejected", "slave", 2)]  # the second is the same kind on the same device
    r.supervisor.reset()
    assert r.supervisor.state is SafetyState.OK and r.supervisor.state_code == 0
    _quiet(r, range(4, 8))  # what was seen before the reset is not a new fault
    slave.count("rx_corrupted")
    assert r.cycle(8, *r.readings(8e-3))
    assert _faults(r) == [("frames_rejected", "slave", 2), ("frames_rejected", "slave", 8)]
    assert r.supervisor.faults[-1].message == "1 frame(s) failed the CRC or did not decode (3 so far)"


def test_a_device_fault_before_a_reset_is_not_reported_again_after_it():
    r, slave, _, _ = _can_rig()
    _quiet(r, range(2))
    slave.report_fault("overcurrent", "motor 1", 0.002)
    assert r.cycle(2, *r.readings(2e-3))
    slave.report_fault("overcurrent", "motor 1 again", 0.003)  # while tripped
    r.supervisor.reset()
    _quiet(r, range(3, 6))


def test_hold_out_of_contact_and_the_references_it_holds():
    r, slave, _, _ = _can_rig()
    for k in range(200):
        r.cycle(k, *r.readings(k * 1e-3, hand_n=(2.0,)))
    held = r.controller.reference_positions()
    slave.count("rx_corrupted")
    assert r.cycle(200, *r.readings(0.2, hand_n=(2.0,)))
    assert r.supervisor.state is SafetyState.HOLD and r.supervisor.state_code == 1
    master_ref, slave_ref = r.supervisor.references(0.5)
    assert master_ref == pytest.approx(held[0], abs=1e-6) and slave_ref == pytest.approx(held[1], abs=1e-6)
    assert r.supervisor.zero_effort() == (False, False)


def test_retreat_in_contact_follows_the_minimum_jerk_path_away_from_the_heart():
    cfg = SafetyConfig(slave_workspace_m=WORKSPACE_M)
    r, slave, _, _ = _can_rig(name="exp_mva")  # contact by force
    k = 0
    while not r.controller.switched.in_contact and k < 2000:  # press into a tissue: contact by force
        r.cycle(k, *r.readings(k * r.dt, hand_n=(1.0,), tissue_n=(1.0,)))
        k += 1
    assert r.controller.switched.in_contact
    slave.count("rx_corrupted")
    t0 = k * r.dt
    assert r.cycle(k, *r.readings(t0, hand_n=(1.0,), tissue_n=(1.0,)))
    assert r.supervisor.state is SafetyState.RETREAT and r.supervisor.state_code == 2
    start = r.supervisor.references(t0)[1][0]
    for fraction in (0.0, 0.25, 0.5, 1.0, 2.0):
        slave_ref = r.supervisor.references(t0 + fraction * cfg.retreat_time_s)[1][0]
        expected = start - cfg.retreat_distance_m * minimum_jerk(fraction)
        assert slave_ref == pytest.approx(expected, abs=1e-12)
    assert math.isfinite(start)


def test_a_robot_with_a_stale_state_gets_zero_effort():
    r, _, _, _ = _can_rig()
    _quiet(r, range(3))
    readings = list(r.readings(3e-3))
    readings[1] = readings[1]._replace(timestamp_s=3e-3 - 0.05)  # the slave's state 50 ms old
    assert r.cycle(3, *readings)
    assert ("stale", "slave") in r.kinds()
    assert r.supervisor.zero_effort() == (False, True)
    r.supervisor.reset()
    assert r.supervisor.zero_effort() == (False, False)


# -- each detection's record, and its edge ------------------------------------------------------------
def _record(r, kind: str, device: str) -> tuple[str, float, int]:
    (fault,) = [f for f in r.supervisor.faults if (f.kind, f.device) == (kind, device)]
    return fault.message, fault.time_s, fault.cycle


def _one_cycle(k: int = 0, name: str = "vcan_mva", safety: SafetyConfig | None = None, **readings):
    """A rig that ran ``k`` quiet cycles and then one with ``readings`` (forces, positions)."""
    r = rig(name, safety=safety)
    _quiet(r, range(k))
    r.cycle(k, *r.readings(k * r.dt, **readings))
    return r


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_a_force_at_the_rated_range_is_saturated_and_just_inside_it_is_not(sign):
    master_range, slave_range = 0.999 * 111.0, 0.999 * 32.0  # the x ranges of the JR3 and the ATI Gamma
    r = _one_cycle(hand_n=(sign * master_range,), tissue_n=(-sign * 3.0,))
    # one fault: the master's sensor; the tissue force (3 N either way) is within its limit
    assert [(f.kind, f.device) for f in r.supervisor.faults] == [("sensor_saturated", "master_ft")]
    assert _record(r, "sensor_saturated", "master_ft") == (f"f_h = {sign * master_range:.3f} N along x is at the rated range", 0.0, 0)
    r = _one_cycle(tissue_n=(-sign * slave_range,))  # pulled: not a tissue force beyond the limit, but at the range
    assert _record(r, "sensor_saturated", "slave_ft")[0] == f"f_e = {-sign * slave_range:.3f} N along x is at the rated range"
    assert _one_cycle(hand_n=(sign * 110.8,)).supervisor.faults == []
    # just inside the slave's range: a tissue force beyond its limit, but not a saturated sensor
    assert _one_cycle(tissue_n=(-sign * 31.9,)).kinds() == {("tissue_force", "slave_ft")}


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_a_tissue_force_beyond_the_limit_either_way_is_a_fault_and_at_it_is_not(sign):
    limit = SafetyConfig().tissue_force_limit_n
    assert _one_cycle(tissue_n=(sign * limit,)).supervisor.faults == []
    r = _one_cycle(2, tissue_n=(sign * (limit + 0.01),))
    assert _record(r, "tissue_force", "slave_ft") == (
        f"tissue force {sign * 5.51:.3f} N along x beyond the limit 5.5 N", pytest.approx(2 * r.dt), 2)


@pytest.mark.parametrize("role", ["master", "slave"])
def test_a_robot_outside_its_workspace_is_a_fault_and_at_its_edge_is_not(role):
    assert _one_cycle(**{f"{role}_m": (0.05,)}).supervisor.faults == []
    assert _one_cycle(**{f"{role}_m": (-0.05,)}).supervisor.faults == []
    r = _one_cycle(3, **{f"{role}_m": (-0.0500001,)})
    assert _record(r, "workspace", role) == (f"{role} at -0.0500 m along x, outside [-0.05, 0.05] m", pytest.approx(3 * r.dt), 3)


def test_a_reading_exactly_as_old_as_the_limit_is_not_stale_and_older_is():
    r = rig("vcan_mva")
    _quiet(r, range(10))
    assert not r.cycle(10, *r.readings(0.010, stamp_s=0.005))  # 5 ms old: at the limit
    assert r.cycle(11, *r.readings(0.011, stamp_s=0.005))
    assert {device for kind, device in r.kinds() if kind == "stale"} == {"master", "slave", "master_ft", "slave_ft"}
    assert _record(r, "stale", "slave") == ("latest reading is from 0.0050 s, 6.0 ms old (limit 5 ms)", pytest.approx(0.011), 11)
    assert r.supervisor.zero_effort() == (True, True)


@pytest.mark.parametrize("which", [1, 2, 3])
def test_one_stale_reading_alone_is_found(which):
    # only one reading old (the slave, the master's sensor, the slave's sensor); the forces far from 0
    r = rig("vcan_mva")
    for k in range(10):
        assert not r.cycle(k, *r.readings(k * r.dt, hand_n=(2.0,), tissue_n=(-3.0,)))
    readings = list(r.readings(0.010, hand_n=(2.0,), tissue_n=(-3.0,)))
    readings[which] = readings[which]._replace(timestamp_s=0.004)
    assert r.cycle(10, *readings)
    assert r.kinds() == {("stale", ["master", "slave", "master_ft", "slave_ft"][which])}


def test_the_heart_position_is_watched_at_every_full_check():
    from drivers import TrackedPosition

    for value, stamp, kind in ((math.nan, 0.010, "non_finite"), (0.01, 0.0, "stale"), (math.inf, 0.010, "non_finite")):
        r = rig("vcan_mva")
        for k in range(11):
            readings = list(r.readings(k * r.dt))
            readings[4] = TrackedPosition(k * r.dt if k < 10 else stamp, (0.01 if k < 10 else value,))
            r.cycle(k, *readings)
        assert r.kinds() == {(kind, "heart_tracker")}, (value, stamp)
        assert r.first(kind) == 10


def test_a_non_finite_reading_is_named_and_its_robot_gets_zero_effort():
    r = rig("vcan_mva")
    _quiet(r, range(3))
    readings = list(r.readings(3 * r.dt))
    readings[0] = readings[0]._replace(positions_m=(math.nan,))
    assert r.cycle(3, *readings)
    message, time_s, cycle = _record(r, "non_finite", "master")
    assert message == f"reading {tuple(readings[0])} has a NaN or infinite value" and cycle == 3
    assert r.supervisor.zero_effort() == (True, False)


def test_between_full_checks_a_non_finite_value_on_any_axis_trips_in_its_cycle():
    """At 10 kHz the full checks run every 10th cycle; in between, every value the controller uses
    must still be finite, on the follow axes too."""
    from safety_rig import controller_config

    config = controller_config("sim_mva", follow_axes=["y"])
    for field in ("hand_n", "tissue_n", "master_m", "slave_m"):
        for axis in (0, 1):
            r = rig(config=config)
            _quiet(r, range(3))
            values = [0.0, 0.0]
            values[axis] = math.nan
            assert r.cycle(3, *r.readings(3 * r.dt, **{field: tuple(values)})), (field, axis)
            assert r.first("non_finite") == 3


@pytest.mark.parametrize("follow_axes", [[], ["y"]])
def test_between_full_checks_a_non_finite_heart_position_trips_in_its_cycle(follow_axes):
    from safety_rig import controller_config

    from drivers import TrackedPosition

    r = rig(config=controller_config("sim_mva", follow_axes=follow_axes))
    for k in range(3):
        readings = list(r.readings(k * r.dt))
        readings[4] = TrackedPosition(k * r.dt, (0.01 if k < 2 else math.nan,))
        r.cycle(k, *readings)
    # cycle 2 is not a full check (every 10th at 10 kHz): the fast path saw the NaN
    assert r.first("non_finite") == 2
    # no heart tracker was given: the reading is named by its role
    assert _record(r, "non_finite", "heart_tracker")[2] == 2


def test_between_full_checks_a_non_finite_value_on_the_one_axis_trips_in_its_cycle():
    from safety_rig import controller_config

    for field in ("hand_n", "tissue_n", "master_m", "slave_m"):
        r = rig(config=controller_config("sim_mva"))
        _quiet(r, range(3))
        assert r.cycle(3, *r.readings(3 * r.dt, **{field: (math.nan,)})), field
        assert r.first("non_finite") == 3


def test_at_10_khz_a_jump_is_measured_between_full_checks_not_between_cycles():
    """The full checks run at check_rate_hz (1 kHz): a force rising 0.2 N per 0.1 ms cycle rises
    2 N from one check to the next, beyond the 1 N step limit, though no cycle steps by 1 N."""
    from safety_rig import controller_config

    r = rig(config=controller_config("sim_mva"))
    for k in range(25):
        r.cycle(k, *r.readings(k * r.dt, hand_n=(0.2 * k,)))
    assert r.first("sensor_jump") == 10  # the second full check: 2 N above the first (cycle 0)
    (fault,) = [f for f in r.supervisor.faults if f.kind == "sensor_jump"]
    assert fault.message == "force along x went from 0.000 N to 2.000 N in one check (limit 1 N)"


def test_a_pid_at_its_output_limit_for_the_window_is_a_fault_in_the_cycle_it_is_reached():
    cfg = SafetyConfig(slave_workspace_m=WORKSPACE_M)
    r = rig("vcan_mva", safety=cfg)
    window = math.ceil(cfg.max_effort_saturated_s / r.dt)
    for k in range(window + 5):
        r.cycle(k, *r.readings(k * r.dt, slave_m=(0.01,)))  # 10 mm from its reference: the slave PID saturates
    message, time_s, cycle = _record(r, "effort_saturated", "slave")
    assert cycle == window - 1  # saturated from cycle 0: the window's last cycle
    assert message == f"the slave PID along x has been at its output limit for {1e3 * window * r.dt:.1f} ms"
    assert time_s == pytest.approx(cycle * r.dt)


def test_the_saturation_count_starts_again_from_zero_when_a_pid_leaves_its_limit():
    cfg = SafetyConfig(slave_workspace_m=WORKSPACE_M)
    r = rig("vcan_mva", safety=cfg)
    window = math.ceil(cfg.max_effort_saturated_s / r.dt)
    k = 0
    for _ in range(window - 10):  # saturated, but not long enough
        r.cycle(k, *r.readings(k * r.dt, slave_m=(0.01,)))
        k += 1
    released = k
    while r.controller.views and any(v.effort_saturated for v in r.controller.views) and k < released + 200:
        r.cycle(k, *r.readings(k * r.dt))  # at its reference: the PID leaves its limit
        k += 1
    assert r.supervisor.faults == []
    again = k
    for _ in range(window + 5):
        r.cycle(k, *r.readings(k * r.dt, slave_m=(0.01,)))
        k += 1
    assert _record(r, "effort_saturated", "slave")[2] == again + window - 1


def test_lost_frames_are_counted_within_the_window_and_beyond_the_limit():
    r, slave, _, _ = _can_rig(lost_frames_limit=2)
    slave.count("rx_no_reply", 2)
    _quiet(r, range(0, 100))  # two lost at 0 s: within the limit
    slave.count("rx_repeated")  # a third at 0.1 s, exactly a window after the first two: they still count
    assert r.cycle(100, *r.readings(0.1))
    assert _record(r, "frames_lost", "slave") == ("3 frames lost or repeated in the last 100 ms (limit 2)", pytest.approx(0.1), 100)
    r, slave, _, _ = _can_rig(lost_frames_limit=2)
    slave.count("rx_no_reply", 2)
    _quiet(r, range(0, 101))
    slave.count("rx_repeated")  # at 0.101 s the first two have left the window
    _quiet(r, range(101, 103))
    slave.count("rx_repeated", 2)  # two more: 3 in the window, counted from what was seen before
    assert r.cycle(103, *r.readings(0.103))
    assert _record(r, "frames_lost", "slave")[0] == "3 frames lost or repeated in the last 100 ms (limit 2)"


def test_frames_refused_after_a_reset_are_counted_from_what_was_seen():
    r, slave, _, _ = _can_rig()
    _quiet(r, range(2))
    slave.count("tx_error", 2)
    assert r.cycle(2, *r.readings(2e-3))
    r.supervisor.reset()
    _quiet(r, range(3, 5))
    slave.count("tx_error")
    assert r.cycle(5, *r.readings(5e-3))
    assert r.supervisor.faults[-1].message == "the interface refused 1 frame(s)"
    assert r.supervisor.faults[-1].time_s == pytest.approx(5e-3) and r.supervisor.faults[-1].cycle == 5


@pytest.mark.parametrize("heartbeat_rx_s, silent", [(None, True), (0.25, False)])
def test_without_a_heartbeat_the_activation_times_the_node_and_a_heartbeat_replaces_it(heartbeat_rx_s, silent):
    r, _, _, _ = _can_rig(heartbeat_rx_s=heartbeat_rx_s, activated_s=0.0)
    for k in range(450):
        r.cycle(k, *r.readings(k * r.dt))
    first = r.first("node_silent", "slave")
    assert (first == 301) if silent else (first is None)
    if silent:
        assert _record(r, "node_silent", "slave")[1] == pytest.approx(0.301)
