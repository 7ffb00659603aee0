"""The compiled build (teleop.native, setup.py): what is compiled, and stale extensions refused."""

from __future__ import annotations

import ast
import os
from pathlib import Path

import pytest

from drivers import MotionTracker
from drivers.registry import INTERFACES, register_backend, unimplemented_methods
from teleop.native import COMPILED_SOURCES, compiled_modules, is_stale, stale_extensions


def test_every_per_cycle_module_runs_compiled_unless_the_install_was_pure():
    compiled, interpreted = compiled_modules()
    assert sorted(compiled + interpreted) == sorted(s.removesuffix(".py").replace("/", ".") for s in COMPILED_SOURCES)
    if os.environ.get("TELEOP_PURE_PYTHON") == "1":
        assert compiled == []
    else:  # what CI and the README install: the tests check the compiled code
        assert interpreted == [], f"interpreted although the install compiles them: {interpreted}"


def test_every_compiled_source_exists():
    root = Path(__file__).resolve().parents[1]
    assert [s for s in COMPILED_SOURCES if not (root / s).is_file()] == []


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
    tree = ast.parse((Path(__file__).resolve().parents[1] / "drivers" / "interfaces.py").read_text())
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

