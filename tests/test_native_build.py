"""The build's fallback (setup.py): a failed C compile installs the interpreted build, says what
that costs, and records it for ``teleop --version`` (teleop.native.build_description)."""

from __future__ import annotations

import importlib.machinery
import importlib.util
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from teleop import native
from teleop.native import (COMPILED_SOURCES, build_description, describe_build, fallback_warning, read_build_record,
                           write_build_record)

ROOT = Path(__file__).resolve().parents[1]
SUFFIX = importlib.machinery.EXTENSION_SUFFIXES[0]
ALL = [s.removesuffix(".py").replace("/", ".") for s in COMPILED_SOURCES]
COMPILED = f"compiled (mypyc, {len(ALL)} of {len(ALL)} per-cycle modules)"
FAILED = "command '/bin/false' failed with exit code 1"  # what setuptools says of a compiler that fails


def _need_mypyc() -> None:
    """The build tests run setup.py here, so they need the build's own requirement, mypy."""
    if importlib.util.find_spec("mypyc") is None:
        assert os.environ.get("CI") != "true", "mypy is missing from the test extra (pyproject.toml)"
        pytest.skip("mypy (mypyc) is not installed: pip install -e '.[test]'")


def _copy_project(tmp_path: Path, compiled_sources: tuple[str, ...]) -> Path:
    """What setup.py builds from, without this checkout's build products, set to compile only
    ``compiled_sources``: mypyc's type check then takes seconds, not the whole list's 15 s, and
    the fallback is the same for two modules as for all of them."""
    for name in ("setup.py", "pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, tmp_path / name)
    for package in ("drivers", "sim_backends", "teleop"):
        shutil.copytree(ROOT / package, tmp_path / package,
                        ignore=shutil.ignore_patterns("__pycache__", f"*{SUFFIX}", native.BUILD_RECORD))
    with (tmp_path / "teleop" / "native.py").open("a") as source:
        source.write(f"\nCOMPILED_SOURCES = {compiled_sources!r}\n")
    return tmp_path


def _setup_py(project: Path, *args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "CC": "/bin/false"}  # a compiler that fails whatever it is given
    env.pop("TELEOP_PURE_PYTHON", None)
    return subprocess.run([sys.executable, "setup.py", *args], cwd=project, env=env, capture_output=True,
                          text=True, timeout=300)


def test_a_failing_c_compiler_installs_the_interpreted_build_with_one_warning(tmp_path):
    """The real setup.py on the real sources (about 8 s: mypyc's type check and C generation)."""
    _need_mypyc()
    project = _copy_project(tmp_path, ("drivers/types.py", "teleop/pid.py"))
    # extensions an earlier compiled build left: they would shadow the sources if kept
    for extension in ("drivers/types", "teleop/pid", "teleop_native__mypyc"):
        (project / f"{extension}{SUFFIX}").write_bytes(b"")

    build = _setup_py(project, "build_ext", "--inplace")

    assert build.returncode == 0, build.stderr
    warnings = [line for line in build.stderr.splitlines() if line.startswith("WARNING (beating-heart-teleop)")]
    assert warnings == [f"WARNING (beating-heart-teleop): {native.fallback_message(FAILED)}"]
    assert "about 3x slower" in warnings[0] and "install a working C compiler" in warnings[0]
    assert sorted(project.rglob(f"*{SUFFIX}")) == []
    assert read_build_record(project / "teleop") == {"build": "fallback", "error": FAILED}
    # and what the copy says of itself at run time, its modules imported from its sources
    shown = subprocess.run([sys.executable, "-c", "from teleop.native import build_description, fallback_warning; "
                            "print(build_description()); print(fallback_warning())"],
                           cwd=project, env={**os.environ, "PYTHONPATH": str(project)}, capture_output=True,
                           text=True, timeout=120, check=True).stdout.splitlines()
    assert shown == [f"interpreted: {native.fallback_message(FAILED)}", f"warning: {native.fallback_message(FAILED)}"]


def test_a_type_error_in_a_compiled_module_still_fails_the_build(tmp_path):
    """mypyc's type check failing is a mistake in the code, not a missing compiler: no fallback."""
    _need_mypyc()
    project = _copy_project(tmp_path, ("broken.py",))  # a module of no package: the check has it alone
    (project / "broken.py").write_text('period_s: float = "1 ms"\n')

    build = _setup_py(project, "build_ext", "--inplace")

    assert build.returncode != 0
    assert "Incompatible types in assignment" in build.stdout + build.stderr
    assert "WARNING (beating-heart-teleop)" not in build.stderr
    assert read_build_record(project / "teleop") is None


def test_the_build_description_says_which_build_and_why():
    half = len(ALL) // 2
    assert describe_build(ALL, [], None) == COMPILED
    assert describe_build(ALL, [], {"build": "fallback", "error": FAILED}) == COMPILED  # what runs decides
    assert describe_build([], ALL, {"build": "pure", "error": None}) == "interpreted (TELEOP_PURE_PYTHON=1)"
    assert describe_build([], ALL, {"build": "fallback", "error": FAILED}) == (
        f"interpreted: the compiled build failed at install ({FAILED}), so the per-cycle modules run interpreted, "
        "about 3x slower (README, Speed); to compile them, install a working C compiler and run "
        "`pip install -v -e .` again (-v shows any compiler error)")
    assert describe_build([], ALL, {"build": "compiled", "error": None}).startswith(
        "interpreted (the compiled build's extensions are missing")
    assert describe_build([], ALL, None).startswith("interpreted (how it was built is not recorded")
    assert describe_build(ALL[:half], ALL[half:], {"build": "compiled", "error": None}).startswith(
        f"partly compiled (mypyc, {half} of {len(ALL)} per-cycle modules; interpreted: {ALL[half]}")


def test_the_record_written_is_the_record_read(tmp_path):
    write_build_record(tmp_path / "teleop", "fallback", FAILED)
    assert json.loads((tmp_path / "teleop" / native.BUILD_RECORD).read_text()) == {"build": "fallback", "error": FAILED}
    assert read_build_record(tmp_path / "teleop") == {"build": "fallback", "error": FAILED}
    assert read_build_record(tmp_path) is None


def test_the_run_warning_is_only_for_the_fallback_build(monkeypatch):
    monkeypatch.setattr(native, "read_build_record", lambda: {"build": "fallback", "error": FAILED})
    monkeypatch.setattr(native, "compiled_modules", lambda: ([], ALL))
    assert fallback_warning() == f"warning: {native.fallback_message(FAILED)}"
    monkeypatch.setattr(native, "compiled_modules", lambda: (ALL, []))
    assert fallback_warning() is None
    monkeypatch.setattr(native, "read_build_record", lambda: {"build": "pure", "error": None})
    monkeypatch.setattr(native, "compiled_modules", lambda: ([], ALL))
    assert fallback_warning() is None


def test_this_installation_describes_its_own_build():
    description = build_description()
    assert "\n" not in description
    if os.environ.get("CI") == "true":  # .ci/run installs as the README does, compiler and all
        assert description == COMPILED
        assert read_build_record() == {"build": "compiled", "error": None}
    else:
        assert description == COMPILED or description.startswith(("interpreted", "partly compiled"))
