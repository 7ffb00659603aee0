"""Which modules are compiled, and whether this installation runs them compiled.

The modules every control cycle runs through are compiled with mypyc when the project is
installed (setup.py reads ``COMPILED_SOURCES`` from here; README, Speed). They are ordinary typed
Python: uncompiled (``TELEOP_PURE_PYTHON=1`` at install, or a checkout never built) they give the
same results, several times slower.

An editable install builds the extensions next to the sources, and Python imports an extension
before the ``.py`` beside it: a source edited after the build would not run. ``stale_extensions``
finds those, and the CLI and the tests refuse to run them.
"""

from __future__ import annotations

import importlib
import importlib.machinery
import importlib.util
from pathlib import Path

#: the per-cycle modules: the loop, the controller, the supervisor, the device interfaces and the
#: simulated devices. Their YAML schemas (pydantic models) stay interpreted (teleop/config.py,
#: sim_backends/config.py): a compiled module cannot hold a pydantic model.
COMPILED_SOURCES = (
    "drivers/types.py",
    "drivers/device.py",
    "drivers/interfaces.py",
    "teleop/loop.py",
    "teleop/controller.py",
    "teleop/impedance.py",
    "teleop/pid.py",
    "teleop/contact.py",
    "teleop/switching.py",
    "teleop/force_reflection.py",
    "teleop/safety.py",
    "sim_backends/plant.py",
    "sim_backends/robot.py",
    "sim_backends/phantom.py",
    "sim_backends/quanser.py",
    "sim_backends/force_sensor.py",
    "sim_backends/heart.py",
    "sim_backends/heart_tracker.py",
    "sim_backends/tissue.py",
    "sim_backends/world.py",
    "sim_backends/operator.py",
)

#: how much newer than its extension a source must be to count as edited since the build (a
#: wheel's files are written one after another, not all at the same instant)
_STALE_MARGIN_S = 2.0


def _module_name(source: str) -> str:
    return source.removesuffix(".py").replace("/", ".")


def _is_extension(path: str | None) -> bool:
    return path is not None and path.endswith(tuple(importlib.machinery.EXTENSION_SUFFIXES))


def compiled_modules() -> tuple[list[str], list[str]]:
    """(compiled, interpreted): the per-cycle modules by how this installation runs them."""
    compiled: list[str] = []
    interpreted: list[str] = []
    for source in COMPILED_SOURCES:
        name = _module_name(source)
        (compiled if _is_extension(importlib.import_module(name).__file__) else interpreted).append(name)
    return compiled, interpreted


def is_stale(python: Path, extension: Path) -> bool:
    """``python`` was changed after ``extension`` was built from it."""
    return python.exists() and python.stat().st_mtime > extension.stat().st_mtime + _STALE_MARGIN_S


def stale_extensions() -> list[str]:
    """The sources edited after their extension was built (they would not run): paths, or []."""
    stale = []
    for source in COMPILED_SOURCES:
        spec = importlib.util.find_spec(_module_name(source))
        if spec is None or spec.origin is None or not _is_extension(spec.origin):
            continue
        extension = Path(spec.origin)
        python = extension.parent / Path(source).name
        if is_stale(python, extension):
            stale.append(str(python))
    return stale


def stale_message(stale: list[str]) -> str:
    return (f"{len(stale)} source file(s) changed after they were compiled, so the compiled code would run "
            f"instead of them: {', '.join(stale)}. Rebuild with `pip install -e .` (about a minute), or "
            "reinstall with TELEOP_PURE_PYTHON=1 set to run them interpreted.")
