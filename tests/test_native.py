"""The compiled build (teleop.native, setup.py): what is compiled, and stale extensions refused."""

from __future__ import annotations

import ast
import os
from pathlib import Path

import pytest

from drivers import ForceSensor, MotionTracker, Robot, RobotCommand, RobotState, Wrench
from drivers.registry import INTERFACES, register_backend, unimplemented_methods, unregister_backend
from sim_backends.quanser import SimQuanserPlanar
from teleop.config import SafetyConfig, load_config
from teleop.controller import Controller
from teleop.native import COMPILED_SOURCES, compiled_modules, is_stale, stale_extensions
from teleop.safety import Supervisor

ROOT = Path(__file__).resolve().parents[1]


def test_the_per_cycle_modules_are_all_compiled_or_all_interpreted_and_compiled_in_ci():
    compiled, interpreted = compiled_modules()
    assert sorted(compiled + interpreted) == sorted(s.removesuffix(".py").replace("/", ".") for s in COMPILED_SOURCES)
    assert not (compiled and interpreted), f"a partial build: interpreted {interpreted}"
    if os.environ.get("CI") == "true":  # .ci/run installs as the README does: the tests check the compiled code
        assert interpreted == [], f"interpreted although the install compiles them: {interpreted}"


def test_every_compiled_source_exists():
    assert [s for s in COMPILED_SOURCES if not (ROOT / s).is_file()] == []


def test_this_installation_has_no_stale_extension():
    assert stale_extensions() == []


def test_a_source_edited_after_its_build_is_stale(tmp_path):
    python, extension = tmp_path / "plant.py", tmp_path / "plant.cpython-311-x86_64-linux-gnu.so"
    python.write_text("x = 1\n")
    extension.write_bytes(b"")
    os.utime(extension, (1000.0, 1000.0))
    os.utime(python, (1001.0, 1001.0))  # within the margin: written by the same install
    assert not is_stale(python, extension)
    os.utime(python, (1010.0, 1010.0))  # edited later
    assert is_stale(python, extension)
    python.unlink()  # a wheel without sources: nothing to be stale
    assert not is_stale(python, extension)


class HalfTracker(MotionTracker):
    """Leaves out _read_position."""

    class Config:  # not reached: the missing method is refused first
        pass


def test_a_backend_that_leaves_out_an_abstract_method_is_refused_by_name():
    assert unimplemented_methods(HalfTracker) == ["_read_position"]
    with pytest.raises(TypeError, match=r"HalfTracker does not implement _read_position \(abstract in MotionTracker\)"):
        register_backend("test.half_tracker", HalfTracker)


def test_each_interface_lists_exactly_its_abstract_methods():
    """``abstract_methods`` (what the registry checks) against the @abstractmethod in the source."""
    tree = ast.parse((ROOT / "drivers" / "interfaces.py").read_text())
    declared = {
        node.name: [f.name for f in node.body if isinstance(f, ast.FunctionDef)
                    and any(ast.unparse(d) == "abstractmethod" for d in f.decorator_list)]
        for node in tree.body if isinstance(node, ast.ClassDef)
    }
    assert set(declared) == {i.__name__ for i in INTERFACES}
    for interface in INTERFACES:
        assert sorted(interface.abstract_methods) == sorted(declared[interface.__name__]), interface.__name__


def test_a_hand_built_device_without_the_method_fails_by_name_when_called():
    tracker = HalfTracker("cam")
    tracker.configure()
    tracker.activate()
    with pytest.raises(NotImplementedError, match="HalfTracker does not implement MotionTracker._read_position"):
        tracker.read_position()



class ClassLevelRobot(Robot):
    """A backend from another package that describes itself with class attributes and a property."""

    axis_names = ("x",)
    position_limits_m = ((-0.1, 0.1),)

    @property
    def effort_limits(self) -> tuple[float, ...]:
        return (1.0,)

    def _read_state(self) -> RobotState:
        return RobotState(0.0, (0.0,), (0.0,))

    def _write_command(self, command: RobotCommand) -> None:
        pass


class ClassLevelSensor(ForceSensor):
    rated_range = (30.0,) * 6
    resolution = (0.01,) * 6
    sample_rate_hz = 1000.0

    def _read_wrench(self) -> Wrench:
        return Wrench(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    def _tare(self, samples: int) -> Wrench:
        return self._read_wrench()


def test_the_supervisor_reads_a_backend_that_describes_itself_at_class_level():
    controller_config = load_config(ROOT / "configs" / "vcan_mva.yaml").run.controller
    controller = Controller(controller_config, ("x",), ("x",))
    master, slave = ClassLevelRobot("master"), ClassLevelRobot("slave")
    supervisor = Supervisor(SafetyConfig(), controller, controller_config.period_s, master, slave,
                            ClassLevelSensor("master_ft"), ClassLevelSensor("slave_ft"), clock=lambda: 0.0)
    assert master.dof == 1
    readings = (RobotState(0.0, (0.0,), (0.0,)), RobotState(0.0, (0.0,), (0.0,)),
                Wrench(0.0, 0.0, 0, 0, 0, 0, 0), Wrench(0.0, 0.0, 0, 0, 0, 0, 0), None)
    assert not supervisor.check(0.0, 0, *readings)


class SlowerQuanser(SimQuanserPlanar):
    """A compiled simulated backend, subclassed from Python."""

    def _write_command(self, command: RobotCommand) -> None:
        super()._write_command(RobotCommand(command.timestamp_s, tuple(0.5 * e for e in command.efforts)))


def test_a_compiled_simulated_backend_can_be_subclassed(sim_rig):
    register_backend("test.slower_quanser", SlowerQuanser)
    try:
        world, devices = sim_rig({}, [("test.slower_quanser", "slave", {"axes": ["x"]})])
        devices["slave"].write_command(RobotCommand(0.0, (2.0,)))
        assert world.bodies["slave"].efforts == [1.0]  # the effort the world applies: halved
    finally:
        unregister_backend("test.slower_quanser")
