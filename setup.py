"""Build: compile the modules every control cycle runs through with mypyc.

pyproject.toml holds the project's metadata; this file only adds the compiled modules, listed in
teleop/native.py. mypyc compiles ordinary type-annotated Python (those modules, as they are) to C
extensions, as black and mypy itself ship: the paper's 10 kHz simulation runs several times
faster (README, Speed).

``TELEOP_PURE_PYTHON=1`` builds nothing: the same sources run interpreted, with the same results.
An editable install keeps its extensions next to the sources, where Python would import them
before the sources; a pure build removes the ones a compiled build for this interpreter left there.

If the C compile fails (no compiler, a compiler error, a warning that mypyc's ``-Werror`` turns
into one), the build falls back to the interpreted one with a warning: the project works without
the compiled modules, only slower, so a missing compiler should not stop an install. mypyc's own
type check failing (in ``mypycify``, before any C is compiled) is a mistake in the code and still
fails the install. Either way the build records which build it made (teleop/native.py,
``write_build_record``), for ``teleop --version``.
"""

import importlib.machinery
import os
import runpy
import subprocess
import sys
from pathlib import Path

from setuptools import setup
from setuptools.command.build_ext import build_ext

HERE = Path(__file__).parent
NATIVE = runpy.run_path(str(HERE / "teleop" / "native.py"))
COMPILED_SOURCES = NATIVE["COMPILED_SOURCES"]
GROUP = "teleop_native"  # the shared library of the compiled group: teleop_native__mypyc.*.so


PACKAGES = ("drivers", "sim_backends", "teleop")


def _byte_compile_sources() -> None:
    """An editable install runs the sources where they are, and Python compiles each one it
    imports to bytecode and caches that beside it (``__pycache__``) on first use, unless the
    environment says not to write it (``PYTHONDONTWRITEBYTECODE``, common in containers): then
    every process compiles the sources it imports again, 0.2-0.3 s of a run's start. Compiled
    here once, as pip does for the files of a wheel it installs; a source edited later is
    compiled again at import (the cache records the source's time and size)."""
    import compileall

    for package in PACKAGES:
        compileall.compile_dir(str(HERE / package), quiet=1)


def _reason(error: Exception) -> str:
    """Why the compile failed, in a line."""
    wrapped = error.args[0] if error.args else None
    if isinstance(wrapped, subprocess.CalledProcessError):
        # newer setuptools' CompileError quotes the whole command line, some 800 characters of
        # flags: its program and status are the reason (as older setuptools words it)
        program = wrapped.cmd[0] if isinstance(wrapped.cmd, (list, tuple)) else wrapped.cmd
        return f"command {program!r} failed with exit code {wrapped.returncode}"
    lines = str(error).strip().splitlines()
    return lines[0] if lines else type(error).__name__


class BuildExtOrFallBack(build_ext):
    """build_ext, or, if it fails for any reason, no extensions and a warning.

    The types were checked and the C code generated before this runs (mypycify), so what fails
    here is the C toolchain, and the interpreted build works without it.
    """

    def run(self) -> None:
        inplace = self.inplace  # setuptools clears it while building, and restores it only on success
        try:
            super().run()
        except Exception as error:
            self.inplace = inplace
            reason = _reason(error)
            # An extension left from this build or an earlier one would be imported instead of its
            # source: an editable install's next to the sources, a wheel's in build_lib.
            for extension in self.extensions:
                Path(self.get_ext_fullpath(extension.name)).unlink(missing_ok=True)
            self.extensions = []  # nor is any listed among the build's outputs
            self._record("fallback", reason)
            print(f"WARNING (beating-heart-teleop): {NATIVE['fallback_message'](reason)}", file=sys.stderr)
        else:
            self._record("compiled")
        if inplace:  # an editable install
            _byte_compile_sources()

    def _record(self, build: str, error: str | None = None) -> None:
        # where this build puts the package teleop: the sources (editable) or build_lib (a wheel)
        NATIVE["write_build_record"](Path(self.get_ext_fullpath("teleop.native")).parent, build, error)


if os.environ.get("TELEOP_PURE_PYTHON") == "1":
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]  # this interpreter's builds only
    for extension in [HERE / source.replace(".py", suffix) for source in COMPILED_SOURCES] + [HERE / f"{GROUP}__mypyc{suffix}"]:
        extension.unlink(missing_ok=True)
    NATIVE["write_build_record"](HERE / "teleop", "pure")
    _byte_compile_sources()
    setup()
else:
    from mypyc.build import mypycify

    setup(ext_modules=mypycify(list(COMPILED_SOURCES), opt_level="3", group_name=GROUP),
          cmdclass={"build_ext": BuildExtOrFallBack})
