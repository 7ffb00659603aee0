"""The device lifecycle, after ros2_control's hardware components.

    UNCONFIGURED --configure--> INACTIVE --activate--> ACTIVE
         ^                        ^  |                   |
         |                        |  +----deactivate-----+
       recover                    |
         |                      (any) --shutdown--> FINALIZED
       ERROR <--a hook raised or the backend reported a fault it cannot ride through

Subclasses implement the ``_on_*`` hooks; the public methods check the state, run the hook and
move to the next state, or to ERROR if the hook raised. A call in the wrong state raises
``DeviceStateError`` naming the device, the method, the state it needs and the state it is in.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, ClassVar

from mypy_extensions import mypyc_attr

from drivers.errors import DeviceStateError


class DeviceState(enum.Enum):
    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    ACTIVE = "active"
    FINALIZED = "finalized"
    ERROR = "error"


@dataclass(frozen=True)
class Fault:
    """Something a device saw go wrong: what kind, what it saw, and when (device time, s)."""

    kind: str
    message: str
    timestamp_s: float


@dataclass(frozen=True)
class Health:
    """A device's report on itself: lifecycle state, the faults it has seen, and its counters."""

    device: str
    state: DeviceState
    faults: tuple[Fault, ...] = ()
    counters: dict[str, int] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.state is not DeviceState.ERROR and not self.faults


@mypyc_attr(allow_interpreted_subclasses=True)  # backends in other packages subclass it
class Device:
    """Base of every device. ``name`` is the name the configuration gives it."""

    #: the methods a subclass must implement (each interface lists its own; drivers.interfaces)
    abstract_methods: ClassVar[tuple[str, ...]] = ()

    def __init__(self, name: str) -> None:
        self.name = name
        self._state = DeviceState.UNCONFIGURED
        self._faults: list[Fault] = []
        self._counters: dict[str, int] = {}
        self._counters_view = MappingProxyType(self._counters)

    # -- lifecycle -------------------------------------------------------------------------
    @property
    def state(self) -> DeviceState:
        return self._state

    def configure(self) -> None:
        self._transition("configure", (DeviceState.UNCONFIGURED,), self._on_configure, DeviceState.INACTIVE)

    def activate(self) -> None:
        self._transition("activate", (DeviceState.INACTIVE,), self._on_activate, DeviceState.ACTIVE)

    def deactivate(self) -> None:
        self._transition("deactivate", (DeviceState.ACTIVE,), self._on_deactivate, DeviceState.INACTIVE)

    def recover(self) -> None:
        """Leave ERROR for UNCONFIGURED, after the cause was dealt with; configure again next."""
        self._transition("recover", (DeviceState.ERROR,), self._on_recover, DeviceState.UNCONFIGURED)

    def shutdown(self) -> None:
        """Release the device from any state but FINALIZED. Safe to call twice: the second is a no-op."""
        if self._state is DeviceState.FINALIZED:
            return
        try:
            if self._state is DeviceState.ACTIVE:
                try:
                    self._on_deactivate()
                finally:
                    self._on_shutdown()
            else:
                self._on_shutdown()
        finally:
            self._state = DeviceState.FINALIZED

    def __enter__(self) -> Device:
        try:
            if self._state is DeviceState.UNCONFIGURED:
                self.configure()
            if self._state is DeviceState.INACTIVE:
                self.activate()
        except BaseException:
            self.shutdown()  # __exit__ is not called when __enter__ raises: release here
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.shutdown()

    # -- health ----------------------------------------------------------------------------
    def health(self) -> Health:
        return Health(self.name, self._state, tuple(self._faults), dict(self._counters))

    @property
    def counters(self) -> Mapping[str, int]:
        """The live counters, read-only: for a supervisor that looks every cycle (``health()`` copies)."""
        return self._counters_view

    @property
    def fault_count(self) -> int:
        """How many faults the device has reported so far (cheap to poll)."""
        return len(self._faults)

    def report_fault(self, kind: str, message: str, timestamp_s: float, *, fatal: bool = False) -> None:
        """Record a fault; a fatal one moves the device to ERROR."""
        self._faults.append(Fault(kind, message, timestamp_s))
        if fatal:
            self._state = DeviceState.ERROR

    def count(self, counter: str, increment: int = 1) -> None:
        self._counters[counter] = self._counters.get(counter, 0) + increment

    # -- hooks for subclasses --------------------------------------------------------------
    def _on_configure(self) -> None:
        """Open connections, allocate buffers. Raise to refuse."""

    def _on_activate(self) -> None:
        """Start streaming / enable actuators."""

    def _on_deactivate(self) -> None:
        """Stop actuators (zero effort) and streaming."""

    def _on_shutdown(self) -> None:
        """Release everything."""

    def _on_recover(self) -> None:
        """Clear what caused the error."""

    # -- helpers ---------------------------------------------------------------------------
    def _require(self, method: str, *allowed: DeviceState) -> None:
        """Raise DeviceStateError unless the device is in one of ``allowed``.

        The hot path inlines ``if self._state is not DeviceState.ACTIVE`` and calls this only
        to build the message.
        """
        if self._state not in allowed:
            wanted = " or ".join(s.name for s in allowed)
            raise DeviceStateError(
                f"{self.name}: {method}() needs state {wanted}, but the device is {self._state.name}"
            )

    def _transition(self, method: str, allowed: tuple[DeviceState, ...], hook: Any, target: DeviceState) -> None:
        self._require(method, *allowed)
        try:
            hook()
        except Exception as exc:
            self.report_fault("lifecycle", f"{method}() failed: {exc}", 0.0, fatal=True)
            raise
        self._state = target

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name!r} {self._state.name}>"
