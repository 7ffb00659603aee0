"""Simulated devices behind CAN nodes on a python-can virtual bus, read through the CAN proxies.

The cycle is the one the controller service runs in lockstep: SYNC, nodes poll (publish), proxies
read, proxies write, nodes poll (apply), world step.
"""

from __future__ import annotations

import time
import uuid
from types import SimpleNamespace

import pytest

from drivers import DeviceError, DeviceState, RobotCommand, create_device, register_backend
from drivers.can import BusConfig, CanForceSensor, CanHeartTracker, CanMaster, CanPort, CanRobot
from drivers.registry import unregister_backend
from sim_backends.can_nodes import RobotNode, SimFirmware

PERIOD_S = 1e-3

#: half a count of each signal, per layout: the most a reading may differ from the device's
QUANTUM = {
    "classic": {"position": 0.5e-9, "velocity": 0.5e-6, "force": 0.002, "torque": 0.5e-4},
    "fd": {"position": 0.5e-9, "velocity": 0.5e-8, "force": 0.5e-4, "torque": 0.5e-6},
}


def _bus(layout: str) -> BusConfig:
    channel = f"e2e-{uuid.uuid4().hex}"
    if layout == "fd":
        return BusConfig(interface="virtual", channel=channel, fd=True, data_bitrate=5_000_000)
    return BusConfig(interface="virtual", channel=channel)


@pytest.fixture
def can_backends():
    """The CAN proxies as registry backends (pyproject's entry points may not be installed yet)."""
    names = {"can.robot": CanRobot, "can.force_sensor": CanForceSensor, "can.heart_tracker": CanHeartTracker}
    for name, cls in names.items():
        register_backend(name, cls)
    yield
    for name in names:
        unregister_backend(name)


def _sim(seed: int = 1):
    world = create_device("sim.world", "world", {}, {"seed": seed})
    sim = {
        "master": create_device("sim.phantom", "master", {"axes": ["x"]}, {"world": world}),
        "slave": create_device("sim.phantom", "slave", {"axes": ["x"]}, {"world": world}),
        "master_ft": create_device("sim.jr3", "master_ft", {"mounted_on": "master"}, {"world": world}),
        "slave_ft": create_device("sim.ati_gamma", "slave_ft", {"mounted_on": "slave"}, {"world": world}),
        "heart": create_device("sim.heart_tracker", "heart", {}, {"world": world}),
    }
    world.configure()
    world.activate()
    return world, sim


@pytest.fixture(params=["classic", "fd"])
def rig(request, can_backends):
    layout = request.param
    bus = _bus(layout)
    world, sim = _sim()
    firmware = SimFirmware()
    firmware.add_robot(sim["master"], bus, 1)
    firmware.add_robot(sim["slave"], bus, 2)
    firmware.add_force_sensor(sim["master_ft"], bus, 3)
    firmware.add_force_sensor(sim["slave_ft"], bus, 4)
    firmware.add_tracker(sim["heart"], bus, 5)
    firmware.start()
    ports = {"can0": CanPort.open(bus, "can0")}
    resources = {"world": world, "can_buses": ports, "can_pump": firmware.poll}
    robot = {"bus": "can0", "profile": "phantom", "axes": ["x"]}
    proxies = {
        "master": create_device("can.robot", "master", robot | {"node_id": 1}, resources),
        "slave": create_device("can.robot", "slave", robot | {"node_id": 2}, resources),
        "master_ft": create_device("can.force_sensor", "master_ft", {"bus": "can0", "node_id": 3, "model": "jr3"}, resources),
        "slave_ft": create_device("can.force_sensor", "slave_ft", {"bus": "can0", "node_id": 4, "model": "ati_gamma"}, resources),
        "heart": create_device("can.heart_tracker", "heart", {"bus": "can0", "node_id": 5}, resources),
    }
    for device in proxies.values():
        device.configure()
    for device in proxies.values():
        device.activate()
    master = CanMaster.for_devices(proxies, ports.values())
    yield SimpleNamespace(layout=layout, world=world, sim=sim, proxies=proxies, firmware=firmware, master=master, port=ports["can0"])
    for device in proxies.values():
        device.shutdown()
    firmware.close()
    ports["can0"].close()


def _pd(state, reference_m: float) -> RobotCommand:
    # a gentle PD on the PHANToM model (x'' ~ 6e4 u): about 77 rad/s, damping 0.7, stable at 1 kHz
    error = reference_m - state.positions_m[0]
    return RobotCommand(state.timestamp_s, (0.1 * error - 1.8e-3 * state.velocities_m_s[0],))


def test_proxies_read_what_the_devices_read_within_the_quantization(rig) -> None:
    q = QUANTUM[rig.layout]
    p, sim, world = rig.proxies, rig.sim, rig.world
    references = {"master": 0.004, "slave": -0.003}
    for _ in range(300):
        rig.master.sync()  # (a)
        rig.firmware.poll()  # (b)
        for name in ("master", "slave"):  # (c) and (d)
            state, truth = p[name].read_state(), sim[name].read_state()
            assert state.timestamp_s == truth.timestamp_s == world.time_s
            assert abs(state.positions_m[0] - truth.positions_m[0]) <= q["position"] * (1 + 1e-6)
            assert abs(state.velocities_m_s[0] - truth.velocities_m_s[0]) <= q["velocity"] * (1 + 1e-6)
            p[name].write_command(_pd(state, references[name]))
        for name in ("master_ft", "slave_ft"):
            wrench, truth = p[name].read_wrench(), sim[name].read_wrench()
            assert wrench.timestamp_s == world.time_s
            for i, (a, b) in enumerate(zip(wrench.axes(), truth.axes())):
                assert abs(a - b) <= (q["force"] if i < 3 else q["torque"]) * (1 + 1e-6) + 1e-12, (name, i)
        tracked, truth = p["heart"].read_position(), sim["heart"].read_position()
        assert abs(tracked.positions_m[0] - truth.positions_m[0]) <= q["position"]
        rig.firmware.poll()  # (e)
        for name in ("master", "slave"):  # the node latched the command the proxy sent, to 1e-9 units
            command = _pd(p[name].read_state(), references[name]).efforts[0]
            assert abs(world.bodies[name].efforts[0] - command) <= 0.5e-9 * (1 + 1e-6)
        world.step(PERIOD_S)  # (f)
    assert sim["master"].read_state().positions_m[0] == pytest.approx(0.004, abs=2e-4)
    for device in p.values():
        health = device.health()
        assert health.ok, health
        bad = {k: v for k, v in health.counters.items() if k.startswith("rx_") and k != "rx_ok"}
        assert not bad, (device.name, bad)
        assert health.counters["rx_ok"] >= 300
        assert device.link.node_state == 2  # heartbeats say ACTIVE
    for node in rig.firmware.nodes:
        assert set(node.counters) <= {"rx_ok", "tx", "tx_saturated"}, node.counters
        assert node.counters["tx_saturated"] == 0
    assert rig.port.unclaimed == 0


def test_tare_runs_on_the_node_and_returns_the_bias(rig) -> None:
    sensor = rig.proxies["slave_ft"]
    bias = sensor.tare(100)
    # out of contact, at rest: the 10 g tool's weight in z, averaged over 100 noisy samples
    assert bias.fz_n == pytest.approx(0.01 * -9.81, abs=0.03)
    assert [n.counters["tare"] for n in rig.firmware.nodes if n.device is rig.sim["slave_ft"]] == [1]
    rig.master.sync()
    rig.world.step(PERIOD_S)  # the sensor applies the new offset from its next sample on
    rig.master.sync()
    rig.firmware.poll()
    reading, truth = sensor.read_wrench(), rig.sim["slave_ft"].read_wrench()
    assert abs(reading.fz_n - truth.fz_n) <= QUANTUM[rig.layout]["force"] * (1 + 1e-6)
    assert abs(reading.fz_n) < 0.3


def test_deactivating_a_robot_proxy_zeroes_the_effort(rig) -> None:
    robot = rig.proxies["slave"]
    robot.write_command(RobotCommand(0.0, (5e-4,)))
    rig.firmware.poll()
    assert rig.world.bodies["slave"].efforts == [5e-4]
    robot.deactivate()
    rig.firmware.poll()
    assert rig.world.bodies["slave"].efforts == [0.0]


def test_closed_loop_over_can_tracks_the_pure_simulation() -> None:
    """The same PD loop, once on the devices directly and once through CAN FD: same trajectory to a few nm."""
    world_a, sim_a = _sim()
    robot_a, sensor_a = sim_a["slave"], sim_a["slave_ft"]
    for d in (robot_a, sensor_a):
        d.configure()
        d.activate()
    world_b, sim_b = _sim()
    bus = _bus("fd")
    firmware = SimFirmware()
    firmware.add_robot(sim_b["slave"], bus, 1)
    firmware.add_force_sensor(sim_b["slave_ft"], bus, 2)
    firmware.start()
    port = CanPort.open(bus, "host")
    resources = {"world": world_b, "can_buses": {"host": port}, "can_pump": firmware.poll}
    robot_b = CanRobot("slave", CanRobot.Config(bus="host", node_id=1, profile="phantom", axes=["x"]), resources)
    sensor_b = CanForceSensor("slave_ft", CanForceSensor.Config(bus="host", node_id=2, model="ati_gamma"), resources)
    for d in (robot_b, sensor_b):
        d.configure()
        d.activate()
    master = CanMaster([port])
    worst_m = worst_n = 0.0
    try:
        for _ in range(1000):
            wrench_a = sensor_a.read_wrench()
            robot_a.write_command(_pd(robot_a.read_state(), 0.005))
            world_a.step(PERIOD_S)
            master.sync()
            firmware.poll()
            wrench_b = sensor_b.read_wrench()
            robot_b.write_command(_pd(robot_b.read_state(), 0.005))
            firmware.poll()
            world_b.step(PERIOD_S)
            worst_m = max(worst_m, abs(robot_a.read_state().positions_m[0] - sim_b["slave"].read_state().positions_m[0]))
            worst_n = max(worst_n, abs(wrench_a.fx_n - wrench_b.fx_n))
    finally:
        for d in (robot_b, sensor_b):
            d.shutdown()
        firmware.close()
        port.close()
    # 1 nm position counts inside the loop: a quantization limit cycle of a few nm, no drift
    assert worst_m < 2e-8
    # the same noise draws (same seed and names); the FD force count is 0.1 mN
    assert worst_n < 1e-3


def test_tare_without_an_answer_times_out() -> None:
    bus = _bus("classic")
    port = CanPort.open(bus, "host")
    sensor = CanForceSensor(
        "ft", CanForceSensor.Config(bus="host", node_id=3, model="jr3", tare_timeout_s=0.05), {"can_buses": {"host": port}}
    )
    sensor.configure()
    try:
        start = time.monotonic()
        with pytest.raises(DeviceError, match="did not answer"):
            sensor.tare(10)
        assert 0.04 <= time.monotonic() - start < 1.0
    finally:
        sensor.shutdown()
        port.close()


def test_a_read_waits_up_to_the_receive_timeout_for_this_cycles_frames() -> None:
    bus = BusConfig(interface="virtual", channel=f"t-{uuid.uuid4().hex}", receive_timeout_s=0.03)
    robot = CanRobot("r", CanRobot.Config(bus=bus, node_id=1, profile="quanser", axes=["x", "y"]), {})
    robot.configure()
    robot.activate()
    try:
        master = CanMaster.for_devices([robot])
        assert master.ports == (robot.port,)
        master.sync()  # nobody answers
        start = time.monotonic()
        robot.read_state()
        assert time.monotonic() - start >= 0.025
        assert robot.health().counters["rx_timeout"] == 1
    finally:
        robot.shutdown()
    assert robot.port is None  # it owned its bus and closed it


def test_node_watchdog_stops_the_robot_when_commands_stop() -> None:
    """The quick stop's details are in tests/test_can_watchdog.py; here, with a watchdog set on the node."""
    world, sim = _sim()
    bus = _bus("classic")
    sim["slave"].configure()
    sim["slave"].activate()
    node = RobotNode(sim["slave"], bus, 2, command_timeout_s=0.0025)
    host = CanPort.open(bus, "host")
    robot = CanRobot("slave", CanRobot.Config(bus="host", node_id=2, profile="phantom", axes=["x"]), {"world": world, "can_buses": {"host": host}})
    robot.configure()
    robot.activate()
    master = CanMaster([host])
    try:
        robot.write_command(RobotCommand(0.0, (1e-5,)))
        node.poll()
        assert world.bodies["slave"].efforts == [pytest.approx(1e-5)]
        for _ in range(20):  # SYNCs keep coming, commands do not
            world.step(PERIOD_S)
            master.sync()
            node.poll()
        assert world.bodies["slave"].efforts == [0.0]
        assert node.counters["command_timeout"] == 1 and node.counters["brake_engaged"] == 1
        assert sim["slave"].braked and sim["slave"].read_state().velocities_m_s == (0.0,)
    finally:
        robot.shutdown()
        node.close()
        host.close()
    assert sim["slave"].state is DeviceState.FINALIZED


def test_two_devices_with_one_node_id_on_a_shared_bus_are_refused() -> None:
    port = CanPort.open(_bus("classic"), "host")
    resources = {"can_buses": {"host": port}}
    first = CanRobot("a", CanRobot.Config(bus="host", node_id=1, profile="phantom", axes=["x"]), resources)
    second = CanRobot("b", CanRobot.Config(bus="host", node_id=1, profile="phantom", axes=["x"]), resources)
    first.configure()
    try:
        with pytest.raises(ValueError, match="different node ids"):
            second.configure()
        assert second.state is DeviceState.ERROR
    finally:
        first.shutdown()
        second.shutdown()
        port.close()


def test_a_missing_shared_bus_is_named() -> None:
    robot = CanRobot("r", CanRobot.Config(bus="can9", node_id=1, profile="phantom", axes=["x"]), {"can_buses": {}})
    with pytest.raises(DeviceError, match="can9"):
        robot.configure()


def test_one_drain_per_cycle_serves_every_proxy_and_late_frames_wait_for_the_next(rig) -> None:
    """The first read after a SYNC dispatches every device's answer; reads of devices that have
    theirs do not drain again, and a frame arriving after that is taken at the next cycle."""
    p, port = rig.proxies, rig.port
    for _ in range(3):
        rig.master.sync()
        rig.firmware.poll()
        p["master"].read_state()
        received = port.received
        p["slave"].read_state(), p["master_ft"].read_wrench(), p["slave_ft"].read_wrench(), p["heart"].read_position()
        assert port.received == received  # nothing more was drained
        rig.firmware.poll()
        rig.world.step(PERIOD_S)
    ok = p["heart"].health().counters["rx_ok"]
    rig.firmware.nodes[4].on_sync()  # an extra position frame, after this cycle's answer was read
    p["heart"].read_position()
    assert p["heart"].health().counters["rx_ok"] == ok  # still queued
    rig.master.sync()
    rig.firmware.poll()
    p["master"].read_state()  # the next cycle's first read drains it, with the answers
    assert p["heart"].health().counters["rx_ok"] == ok + 2


def test_a_reply_missing_at_the_read_counts_as_no_reply_in_that_cycle() -> None:
    """Every node answers every SYNC: a part that has not when the proxy reads is a lost frame at
    once (``rx_no_reply``), before any later frame's counter could show the gap (``rx_missing``)."""
    from drivers.faults import FaultSpec

    world, sim = _sim()
    bus = _bus("classic")  # the ATI Gamma's wrench in two frames: two parts
    firmware = SimFirmware()
    drop = FaultSpec(kind="drop", device="slave_ft", at_s=0.0025, until_s=0.0035)  # the SYNC at 3 ms only
    firmware.add_force_sensor(sim["slave_ft"], bus, 4, faults=[drop])
    firmware.start()
    port = CanPort.open(bus, "host")
    sensor = CanForceSensor("slave_ft", CanForceSensor.Config(bus="host", node_id=4, model="ati_gamma"),
                            {"world": world, "can_buses": {"host": port}, "can_pump": firmware.poll})
    sensor.configure()
    sensor.activate()
    master = CanMaster([port])
    try:
        sensor.read_wrench()  # before the first SYNC: nothing to answer yet
        assert "rx_no_reply" not in sensor.health().counters
        seen = []
        for _ in range(6):
            master.sync()
            firmware.poll()
            sensor.read_wrench()
            sensor.read_wrench()  # a second read of the same cycle counts again: once per read
            counters = sensor.health().counters
            seen.append((counters.get("rx_no_reply", 0), counters.get("rx_missing", 0)))
            firmware.poll()
            world.step(PERIOD_S)
        # cycles at 0..5 ms; the answer to the SYNC at 3 ms (both frames) is dropped
        assert seen == [(0, 0), (0, 0), (0, 0), (4, 0), (4, 2), (4, 2)]
        assert firmware.nodes[0].counters["injected_drop"] == 2
    finally:
        sensor.shutdown()
        firmware.close()
        port.close()
