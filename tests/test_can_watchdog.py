"""The simulated drives' command watchdog (sim_backends/can_nodes.py, RobotNode): after
``command_timeout_s`` without a command, a quick stop down a ramp of ``quick_stop_deceleration_m_s2``
to standstill, then the holding brake; a silent node hears nothing, so its watchdog runs on its clock."""

from __future__ import annotations

import uuid
from pathlib import Path

import pytest

from drivers import RobotCommand, create_device
from drivers.can import BusConfig, CanMaster, CanPort, CanRobot
from drivers.faults import FaultSpec
from sim_backends.can_nodes import RobotNode
from sim_backends.world import PhysicsStepListener

ROOT = Path(__file__).resolve().parents[1]
PERIOD_S = 1e-3


class Rig:
    """One simulated robot behind its node, a CAN proxy, the SYNC master, stepped as the service does."""

    def __init__(self, backend: str = "sim.phantom", axes: tuple[str, ...] = ("x",), faults=(), **node_kwargs) -> None:
        self.world = create_device("sim.world", "world", {}, {"seed": 1})
        self.robot = create_device(backend, "arm", {"axes": list(axes)}, {"world": self.world})
        self.world.configure()
        self.world.activate()
        self.robot.configure()
        self.robot.activate()
        bus = BusConfig(interface="virtual", channel=f"wd-{uuid.uuid4().hex}")
        self.node = RobotNode(self.robot, bus, 2, faults=list(faults), **node_kwargs)
        self.port = CanPort.open(bus, "host")
        profile = "phantom" if backend == "sim.phantom" else "quanser"
        self.proxy = CanRobot("arm", CanRobot.Config(bus="host", node_id=2, profile=profile, axes=list(axes)),
                              {"world": self.world, "can_buses": {"host": self.port}})
        self.proxy.configure()
        self.proxy.activate()
        self.master = CanMaster([self.port])
        self.plants = self.world.bodies["arm"].plants

    def cycle(self, efforts: tuple[float, ...] | None) -> None:
        """SYNC, the node answers, the host reads and (unless None) commands, the node applies, the world steps."""
        self.master.sync()
        self.node.poll()
        self.proxy.read_state()
        if efforts is not None:
            self.proxy.write_command(RobotCommand(self.world.time_s, efforts))
        self.node.poll()
        self.world.step(PERIOD_S)

    def close(self) -> None:
        self.proxy.shutdown()
        self.node.close()
        self.port.close()


@pytest.fixture
def rig():
    made = []

    def make(*args, **kwargs) -> Rig:
        made.append(Rig(*args, **kwargs))
        return made[-1]

    yield make
    for r in made:
        r.close()


def _run_up(r: Rig, effort: float, cycles: int = 20) -> None:
    for _ in range(cycles):
        r.cycle((effort,) * len(r.plants))


def test_a_lost_command_stream_stops_the_arm_at_the_quick_stop_deceleration_and_brakes_it(rig):
    r = rig()  # the watchdog's settings from the simulated PHANToM's own: 10 ms, 20 m/s^2
    assert (r.node.command_timeout_s, r.node.quick_stop_deceleration_m_s2) == (0.01, 20.0)
    _run_up(r, 2e-5)  # about 1.2 m/s^2 for 20 ms
    plant = r.plants[0]
    v0 = plant.velocity_m_s
    assert v0 > 0.02
    last_command_s = r.world.time_s - PERIOD_S
    trace = []
    while r.node.drive_state != "braked" and r.world.time_s < 1.0:
        r.cycle(None)  # SYNCs come, commands do not
        trace.append((r.world.time_s, plant.position_m, plant.velocity_m_s, r.node.drive_state))
    assert r.node.counters["command_timeout"] == 1 and r.node.counters["brake_engaged"] == 1
    start = next(i for i, row in enumerate(trace) if row[3] != "enabled")
    started_s, x_start, v_start, _ = trace[start - 1]  # the state the quick stop found
    # the watchdog fired at the poll 10 ms after the last command
    assert started_s == pytest.approx(last_command_s + 0.010)
    # it stopped within the ramp's distance v^2 / (2 a), plus what the effort step's ringing of the
    # cable mode adds (a few tenths of a mm/s for a few ms: well under 0.1 mm), and braked once that
    # had settled, within 15 ms of the ramp's end v / a
    braked_s, x_braked = trace[-1][0], trace[-1][1]
    assert 0.0 < x_braked - x_start < v_start**2 / (2 * 20.0) + 1e-4
    assert braked_s - started_s < v_start / 20.0 + 0.015
    # then held, at rest, whatever else happens: the brake is a mechanical lock
    position = plant.position_m
    for _ in range(100):
        r.cycle(None)
    assert plant.held and plant.velocity_m_s == 0.0 and plant.position_m == position
    assert r.world.bodies["arm"].efforts == [0.0]
    assert r.node.counters["command_timeout"] == 1  # one quick stop, not one per cycle


def test_the_quick_stop_ramp_follows_its_deceleration(rig):
    """Slow enough a ramp to see: 2 m/s^2 from about 60 mm/s takes 30 ms; the velocity follows the ramp."""
    r = rig(quick_stop_deceleration_m_s2=2.0)
    _run_up(r, 5e-5)
    plant = r.plants[0]
    while r.node.drive_state == "enabled":
        r.cycle(None)
    v0, t0 = r.node._ramp_from_m_s[0], r.node._ramp_start_s
    assert v0 > 0.05
    errors = []
    while r.node.drive_state == "quick_stop":
        r.cycle(None)
        errors.append(plant.velocity_m_s - max(0.0, v0 - 2.0 * (r.world.time_s - t0)))
    # the effort steps at the ramp's start and end ring eq. (5)'s cable mode (679 rad/s) for a few ms,
    # by under 15 mm/s here; from 15 ms on, the arm is on the ramp within 2 mm/s until it ends
    ramp_cycles = int(v0 / 2.0 / PERIOD_S)
    assert max(abs(e) for e in errors) < 0.015
    assert max(abs(e) for e in errors[15:ramp_cycles - 1]) < 2e-3
    # and it is braked at standstill within 10 ms of the ramp's end
    assert ramp_cycles <= len(errors) <= ramp_cycles + 10
    assert r.node.drive_state == "braked" and plant.velocity_m_s == 0.0


def test_the_quanser_drive_stops_and_brakes_too(rig):
    r = rig("sim.quanser", ("x", "y"))
    _run_up(r, 2.0)  # 2 N on 0.3 kg for 20 ms
    assert min(p.velocity_m_s for p in r.plants) > 0.05
    for _ in range(100):
        r.cycle(None)
    assert r.node.drive_state == "braked"
    assert all(p.held and p.velocity_m_s == 0.0 for p in r.plants)


def test_a_silent_node_hears_no_command_and_stops_on_its_own_clock(rig):
    silence = FaultSpec(kind="silence", device="arm", at_s=0.02)
    r = rig(faults=[silence])
    for _ in range(60):
        r.cycle((2e-5,))  # the host keeps commanding: the silent node does not hear it
    counters = r.node.counters
    assert counters["injected_silence_rx"] > 0 and counters["command_timeout"] == 1
    assert counters["brake_engaged"] == 1 and r.plants[0].velocity_m_s == 0.0
    assert r.node.first_injected_s == pytest.approx(0.02) and counters["first_injected_at_us"] == 20_000
    assert r.proxy.health().counters["rx_no_reply"] > 30  # and the host sees no state from it


def test_commands_coming_back_release_the_brake(rig):
    r = rig()
    _run_up(r, 2e-5)
    for _ in range(60):
        r.cycle(None)
    assert r.node.drive_state == "braked"
    r.cycle((2e-5,))
    assert r.node.drive_state == "enabled" and not r.plants[0].held
    assert r.node.counters["command_resumed"] == 1
    for _ in range(5):
        r.cycle((2e-5,))
    assert r.plants[0].velocity_m_s > 0.0


def test_without_the_watchdog_a_frictionless_arm_coasts(rig):
    """Why the watchdog is there: eq. (5) has no friction, and zero effort does not stop the PHANToM."""
    r = rig(command_timeout_s=None)
    _run_up(r, 2e-5)
    r.cycle((0.0,))
    x = r.plants[0].position_m
    for _ in range(100):
        r.cycle(None)
    assert r.plants[0].velocity_m_s > 0.015 and r.plants[0].position_m - x > 0.0015  # 100 ms later, still going
    assert "command_timeout" not in r.node.counters


def test_the_slave_node_silenced_in_contact_ends_at_rest_with_the_tissue_safe():
    """configs/faults/silence.yaml, the world's own view: the slave stopped near where it was and stays."""
    from teleop.config import load_config
    from teleop.service import Service

    service = Service(load_config(ROOT / "configs" / "faults" / "silence.yaml", ["duration_s=12.3"]))
    service.build()
    service.start()
    plant = service.world.bodies["slave_robot"].plants[0]
    positions = []

    class Recorder(PhysicsStepListener):  # the world's own view of the slave, once a cycle from 12 s on
        def physics_step(self, t_s: float, on_grid: bool = True) -> None:
            if t_s >= 11.9995 and round(t_s * 1e4) % 10 == 0:
                positions.append(plant.position_m)

    service.world.add_physics_listener(Recorder())
    try:
        result = service.run()
    finally:
        service.shutdown()
    assert result.safety_state == "retreat" and result.faults[0].kind == "frames_lost"  # its reply missing at once
    assert plant.held and plant.velocity_m_s == 0.0
    # it coasts on its last command for the watchdog's 10 ms (about 0.35 mm at the 35 mm/s it follows
    # the heart with), stops in a further 0.04 mm and is braked within 40 ms of the silence, still
    # from then on to the end of the run
    assert len(set(positions[40:])) == 1
    assert abs(positions[-1] - positions[0]) < 1e-3
