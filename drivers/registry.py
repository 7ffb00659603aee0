"""Backend registry: a name -> device class table, filled from the ``teleop.backends`` entry-point group.

As in python-can (``can/interfaces/__init__.py``), choosing hardware is choosing a name. This
project declares its own backends in ``pyproject.toml`` under that group; a third-party package
adds one the same way, in its own ``pyproject.toml``::

    [project.entry-points."teleop.backends"]
    "acme.gripper_ft" = "acme_drivers.ft:AcmeFT"

A backend class subclasses one of the interfaces in ``drivers.interfaces``, has a pydantic model
``Config`` (the YAML keys it accepts, besides ``backend``), and is built as
``cls(name, config, resources)`` where ``resources`` holds shared objects such as the simulated
world (``"world"``) or CAN buses.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping
from dataclasses import dataclass
from importlib.metadata import entry_points
from typing import Any

from pydantic import BaseModel

from drivers.device import Device
from drivers.errors import BackendNotFoundError
from drivers.interfaces import Firmware, ForceSensor, MotionTracker, Robot, Simulator

ENTRY_POINT_GROUP = "teleop.backends"
INTERFACES: tuple[type[Device], ...] = (Simulator, Robot, ForceSensor, MotionTracker, Firmware)


@dataclass(frozen=True)
class BackendSpec:
    name: str
    target: str  # "module:Class", for listings, without importing
    origin: str  # the distribution that declared it, or "runtime"
    _cls: type[Device] | None = None

    def load(self) -> type[Device]:
        if self._cls is not None:
            return self._cls
        module_name, _, attr = self.target.partition(":")
        module = __import__(module_name, fromlist=[attr])
        cls = getattr(module, attr)
        _check_backend_class(self.name, cls)
        return cls

    @property
    def interface(self) -> str:
        return interface_of(self.load()).__name__

    @property
    def config_model(self) -> type[BaseModel]:
        return self.load().Config  # type: ignore[attr-defined,no-any-return]


_runtime: dict[str, BackendSpec] = {}


def register_backend(name: str, cls: type[Device]) -> None:
    """Register a backend at run time (tests, notebooks). Packages should use the entry point."""
    _check_backend_class(name, cls)
    _runtime[name] = BackendSpec(name, f"{cls.__module__}:{cls.__qualname__}", "runtime", cls)


def unregister_backend(name: str) -> None:
    _runtime.pop(name, None)


#: the entry points found, by the ``sys.path`` they were found on: a scan reads the metadata of
#: every installed distribution (60 ms here), and loading one configuration asks for a dozen
#: backends. As python-can reads its interfaces' entry points once per process; a changed
#: ``sys.path`` (a distribution added by path) scans again.
_scanned: tuple[tuple[str, ...], dict[str, BackendSpec]] | None = None


def _entry_point_backends() -> dict[str, BackendSpec]:
    global _scanned
    path = tuple(sys.path)
    if _scanned is None or _scanned[0] != path:
        found: dict[str, BackendSpec] = {}
        for ep in entry_points(group=ENTRY_POINT_GROUP):
            origin = ep.dist.name if ep.dist is not None else "unknown"
            found[ep.name] = BackendSpec(ep.name, ep.value, origin)
        _scanned = (path, found)
    return _scanned[1]


def available_backends() -> dict[str, BackendSpec]:
    """Every registered backend by name: entry points first, then run-time registrations."""
    found = dict(_entry_point_backends())
    found.update(_runtime)
    return dict(sorted(found.items()))


def get_backend(name: str) -> BackendSpec:
    backends = available_backends()
    try:
        return backends[name]
    except KeyError:
        known = ", ".join(backends) or "none"
        raise BackendNotFoundError(f"unknown backend {name!r}; registered backends: {known}") from None


def create_device(
    backend: str, name: str, config: BaseModel | Mapping[str, Any], resources: Mapping[str, Any] | None = None
) -> Device:
    """Build device ``name`` with ``backend``. ``config`` is the backend's Config or a mapping for it."""
    cls = get_backend(backend).load()
    model = cls.Config  # type: ignore[attr-defined]
    cfg = config if isinstance(config, model) else model.model_validate(dict(config))
    return cls(name, cfg, dict(resources or {}))  # type: ignore[call-arg]


def interface_of(cls: type[Device]) -> type[Device]:
    for interface in INTERFACES:
        if issubclass(cls, interface):
            return interface
    raise TypeError(f"{cls.__qualname__} implements none of {[i.__name__ for i in INTERFACES]}")


def unimplemented_methods(cls: type[Device]) -> list[str]:
    """The abstract methods (and properties) of its interface that ``cls`` leaves out. Device is
    not an ABC (drivers.interfaces), so this is checked here, when a backend is registered."""
    interface = interface_of(cls)
    return [name for name in interface.abstract_methods if getattr(cls, name) is getattr(interface, name)]


def _check_backend_class(name: str, cls: Any) -> None:
    if not (isinstance(cls, type) and issubclass(cls, Device)):
        raise TypeError(f"backend {name!r}: {cls!r} is not a Device subclass")
    interface = interface_of(cls)
    missing = unimplemented_methods(cls)
    if missing:
        raise TypeError(f"backend {name!r}: {cls.__qualname__} does not implement {', '.join(missing)} "
                        f"(abstract in {interface.__name__})")
    config = getattr(cls, "Config", None)
    if not (isinstance(config, type) and issubclass(config, BaseModel)):
        raise TypeError(f"backend {name!r}: {cls.__qualname__} needs a pydantic model class attribute 'Config'")
