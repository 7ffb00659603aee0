"""Which modules are compiled, and whether this installation runs them compiled.

The modules every control cycle runs through are compiled with mypyc when the project is
installed (setup.py reads ``COMPILED_SOURCES`` from here; README, Speed). They are ordinary typed
Python: uncompiled (``TELEOP_PURE_PYTHON=1`` at install, or a checkout never built) they give the
same results, several times slower.

An editable install builds the extensions next to the sources, and Python imports an extension
before the ``.py`` beside it: a source edited after the build would not run. ``stale_extensions``
finds those, and the CLI and the tests refuse to run them.

If the C compile fails at install, setup.py builds the interpreted package instead, and records
that (``write_build_record``) beside this file: ``build_description`` (for ``teleop --version``)
and ``fallback_warning`` say so at run time, since pip shows nothing of a build that succeeds.
"""

from __future__ import annotations

import importlib
import importlib.machinery
import importlib.util
import json
import sys
from pathlib import Path

#: the per-cycle modules: the loop, the controller, the supervisor, the device interfaces, the
#: simulated devices, and the CAN bus path (every frame on a bus goes through it: the port, the
#: frame codec and E2E checks, the proxies, the SYNC master, the simulated firmware nodes). Their
#: YAML schemas (pydantic models) stay interpreted (teleop/config.py, sim_backends/config.py,
#: drivers/can/config.py): a compiled module cannot hold a pydantic model.
COMPILED_SOURCES = (
    "drivers/types.py",
    "drivers/device.py",
    "drivers/interfaces.py",
    "drivers/can/codec.py",
    "drivers/can/e2e.py",
    "drivers/can/bus.py",
    "drivers/can/protocol.py",
    "drivers/can/link.py",
    "drivers/can/master.py",
    "drivers/can/proxies.py",
    "teleop/loop.py",
    "teleop/controller.py",
    "teleop/impedance.py",
    "teleop/pid.py",
    "teleop/contact.py",
    "teleop/channel.py",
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
    "sim_backends/can_nodes.py",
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


def _package_dirs(package: str) -> list[Path]:
    """Where a top-level package's modules are, found without importing it (an import could run
    the very extensions being checked, and fail on them)."""
    for finder in sys.meta_path:
        find_spec = getattr(finder, "find_spec", None)
        spec = find_spec(package, None) if find_spec is not None else None
        if spec is not None and spec.submodule_search_locations:
            return [Path(location) for location in spec.submodule_search_locations]
    return []


def stale_extensions() -> list[str]:
    """The sources edited after their extension was built (they would not run): paths, or [].

    Every extension beside a source counts, listed in ``COMPILED_SOURCES`` or not (one dropped
    from the list still shadows its source). A checkout that rewrites a source counts as an edit.
    """
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]  # this interpreter's, e.g. .cpython-311-x86_64-linux-gnu.so
    stale = []
    for package in sorted({source.split("/")[0] for source in COMPILED_SOURCES}):
        for directory in _package_dirs(package):
            for extension in sorted(directory.rglob(f"*{suffix}")):
                python = extension.with_name(extension.name.removesuffix(suffix) + ".py")
                if is_stale(python, extension):
                    stale.append(str(python))
    return stale


def stale_message(stale: list[str]) -> str:
    return (f"{len(stale)} source file(s) changed after they were compiled, so the compiled code would run "
            f"instead of them: {', '.join(stale)}. Rebuild with `pip install -e .` (about a minute; a git "
            "checkout that rewrote them counts as a change), or reinstall with TELEOP_PURE_PYTHON=1 set to run "
            "them interpreted.")


#: the record setup.py writes of the build it made, beside this file (git-ignored)
BUILD_RECORD = "native_build.json"


def write_build_record(directory: Path, build: str, error: str | None = None) -> None:
    """Record the build made: "compiled", "pure" (TELEOP_PURE_PYTHON=1) or "fallback" (the C
    compile failed with ``error``). Called by setup.py; ``directory`` is where the package goes."""
    directory.mkdir(parents=True, exist_ok=True)
    (directory / BUILD_RECORD).write_text(json.dumps({"build": build, "error": error}) + "\n")


def read_build_record(directory: Path = Path(__file__).parent) -> dict[str, str | None] | None:
    """The record of the build installed, or None where there is none (a checkout never built)."""
    try:
        record: dict[str, str | None] = json.loads((directory / BUILD_RECORD).read_text())
    except (OSError, ValueError):
        return None
    return record


def fallback_message(error: str | None) -> str:
    """What the fallback costs and how to get the compiled build: one line."""
    return (f"the compiled build failed at install ({error}), so the per-cycle modules run interpreted, "
            "about 3x slower (README, Speed); to compile them, install a working C compiler and run "
            "`pip install -v -e .` again (-v shows any compiler error)")


def describe_build(compiled: list[str], interpreted: list[str], record: dict[str, str | None] | None) -> str:
    """``build_description`` from what is importable and the build's record."""
    if not interpreted:
        return f"compiled (mypyc, {len(compiled)} of {len(compiled)} per-cycle modules)"
    if compiled:  # not a build this project makes: extensions removed or added by hand
        return (f"partly compiled (mypyc, {len(compiled)} of {len(compiled) + len(interpreted)} per-cycle "
                f"modules; interpreted: {', '.join(interpreted)})")
    build, error = (record.get("build"), record.get("error")) if record is not None else (None, None)
    if build == "fallback":
        return f"interpreted: {fallback_message(error)}"
    if build == "pure":
        return "interpreted (TELEOP_PURE_PYTHON=1)"
    if build == "compiled":
        return "interpreted (the compiled build's extensions are missing: run `pip install -e .` again)"
    return "interpreted (how it was built is not recorded: a checkout never built, or a TELEOP_PURE_PYTHON=1 wheel)"


def build_description() -> str:
    """One line for ``teleop --version``: which build is installed, and why when interpreted."""
    return describe_build(*compiled_modules(), read_build_record())


def fallback_warning() -> str | None:
    """A warning line for ``teleop run`` when the compiled build failed at install, else None."""
    record = read_build_record()
    if record is None or record.get("build") != "fallback":
        return None
    # only now: compiled_modules imports every per-cycle module, python-can's and cantools' among
    # them, 60 ms that a run of the simulation alone would spend for nothing
    compiled, _ = compiled_modules()
    if compiled:
        return None
    return f"warning: {fallback_message(record.get('error'))}"
