"""Build: compile the modules every control cycle runs through with mypyc.

pyproject.toml holds the project's metadata; this file only adds the compiled modules, listed in
teleop/native.py. mypyc compiles ordinary type-annotated Python (those modules, as they are) to C
extensions, as black and mypy itself ship: the paper's 10 kHz simulation runs several times
faster (README, Speed).

``TELEOP_PURE_PYTHON=1`` builds nothing: the same sources run interpreted, with the same results.
An editable install keeps its extensions next to the sources, where Python would import them
before the sources; a pure build removes the ones a compiled build for this interpreter left there.
"""

import importlib.machinery
import os
import runpy
from pathlib import Path

from setuptools import setup

HERE = Path(__file__).parent
COMPILED_SOURCES = runpy.run_path(str(HERE / "teleop" / "native.py"))["COMPILED_SOURCES"]
GROUP = "teleop_native"  # the shared library of the compiled group: teleop_native__mypyc.*.so

if os.environ.get("TELEOP_PURE_PYTHON") == "1":
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]  # this interpreter's builds only
    for extension in [HERE / source.replace(".py", suffix) for source in COMPILED_SOURCES] + [HERE / f"{GROUP}__mypyc{suffix}"]:
        extension.unlink(missing_ok=True)
    setup()
else:
    from mypyc.build import mypycify

    setup(ext_modules=mypycify(list(COMPILED_SOURCES), opt_level="3", group_name=GROUP))
