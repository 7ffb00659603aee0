"""The abstract device interfaces a controller may use. Small on purpose, like python-can's BusABC.

Reads return typed values (``drivers.types``); writes take them. Every read and write requires
the ACTIVE state. Backends implement the ``_read_*`` / ``_write_*`` methods.
"""

from __future__ import annotations

from abc import abstractmethod
from typing import ClassVar, Final

from mypy_extensions import mypyc_attr

from drivers.device import Device, DeviceState
from drivers.types import RobotCommand, RobotState, TrackedPosition, Wrench

_ACTIVE: Final = DeviceState.ACTIVE


def _unimplemented(device: Device, method: str) -> NotImplementedError:
    # Device is not an ABC (compiled classes and ABCMeta's subclass caches do not mix; README,
    # Speed): a backend that leaves out an abstract method is refused by the registry, and, built
    # by hand, fails here, by name, the first time the method is called.
    return NotImplementedError(f"{type(device).__name__} does not implement {method}")


@mypyc_attr(allow_interpreted_subclasses=True)  # backends in other packages subclass it
class ForceSensor(Device):
    """A 6-axis force/torque sensor."""

    #: what a backend must implement (the @abstractmethod below; checked by drivers.registry)
    abstract_methods: ClassVar[tuple[str, ...]] = ("_read_wrench", "_tare")

    #: rated (calibrated) range per axis, fx..tz, in N and N·m; readings saturate there.
    rated_range: tuple[float, float, float, float, float, float]
    #: output resolution per axis (one count), N and N·m.
    resolution: tuple[float, float, float, float, float, float]
    #: rate at which the sensor produces new samples.
    sample_rate_hz: float

    def read_wrench(self) -> Wrench:
        if self._state is not _ACTIVE:
            self._require("read_wrench", _ACTIVE)
        return self._read_wrench()

    def tare(self, samples: int = 100) -> Wrench:
        """Average ``samples`` readings and subtract them from later ones (remove bias, tool weight).

        Allowed in INACTIVE and ACTIVE. Returns the bias that was removed.
        """
        self._require("tare", DeviceState.INACTIVE, _ACTIVE)
        if samples < 1:
            raise ValueError(f"{self.name}: tare() needs samples >= 1, got {samples}")
        return self._tare(samples)

    @abstractmethod
    def _read_wrench(self) -> Wrench:
        raise _unimplemented(self, "ForceSensor._read_wrench")

    @abstractmethod
    def _tare(self, samples: int) -> Wrench:
        raise _unimplemented(self, "ForceSensor._tare")


@mypyc_attr(allow_interpreted_subclasses=True)  # backends in other packages subclass it
class Robot(Device):
    """A robot commanded by actuator effort on Cartesian axes, reporting positions and velocities."""

    #: what a backend must implement (the @abstractmethod below; checked by drivers.registry)
    abstract_methods: ClassVar[tuple[str, ...]] = ("_read_state", "_write_command")

    #: names of the axes, in the order of every tuple in RobotState and RobotCommand.
    axis_names: tuple[str, ...]
    #: (min, max) position per axis, m.
    position_limits_m: tuple[tuple[float, float], ...]
    #: maximum absolute effort per axis, in ``effort_unit``.
    effort_limits: tuple[float, ...]
    #: what an effort is: "N" for a force-controlled axis, or the model's own unit.
    effort_unit: str

    @property
    def dof(self) -> int:
        return len(getattr(self, "axis_names"))  # noqa: B009 - a subclass may set it at class level (Supervisor)

    @classmethod
    def nominal_transfer_function(cls, config: object, axis: str) -> tuple[tuple[float, ...], tuple[float, ...]] | None:
        """Position/effort transfer function (num, den in descending powers of s) of ``axis``, if known.

        Used before anything runs to check that the controller's gains are stable at its rate.
        Backends that cannot say return None, and the check is skipped for them.
        """
        return None

    def read_state(self) -> RobotState:
        if self._state is not _ACTIVE:
            self._require("read_state", _ACTIVE)
        return self._read_state()

    def write_command(self, command: RobotCommand) -> None:
        if self._state is not _ACTIVE:
            self._require("write_command", _ACTIVE)
        self._write_command(command)

    @abstractmethod
    def _read_state(self) -> RobotState:
        raise _unimplemented(self, "Robot._read_state")

    @abstractmethod
    def _write_command(self, command: RobotCommand) -> None:
        raise _unimplemented(self, "Robot._write_command")


@mypyc_attr(allow_interpreted_subclasses=True)  # backends in other packages subclass it
class MotionTracker(Device):
    """Measures the position of a moving target: the heart simulator's cam, an optical tracker."""

    #: what a backend must implement (the @abstractmethod below; checked by drivers.registry)
    abstract_methods: ClassVar[tuple[str, ...]] = ("_read_position",)

    axis_names: tuple[str, ...]

    def read_position(self) -> TrackedPosition:
        if self._state is not _ACTIVE:
            self._require("read_position", _ACTIVE)
        return self._read_position()

    @abstractmethod
    def _read_position(self) -> TrackedPosition:
        raise _unimplemented(self, "MotionTracker._read_position")


@mypyc_attr(allow_interpreted_subclasses=True)  # backends in other packages subclass it
class Simulator(Device):
    """A simulated world that the loop advances in lockstep with the controller.

    Real hardware has no such device: time advances by itself. With a simulator present, the
    service calls ``step(period_s)`` once per control cycle, after writing commands.
    """

    #: what a backend must implement (the @abstractmethod below; checked by drivers.registry)
    abstract_methods: ClassVar[tuple[str, ...]] = ("time_s", "_step")

    @property
    @abstractmethod
    def time_s(self) -> float:
        raise _unimplemented(self, "Simulator.time_s")

    def step(self, dt_s: float) -> None:
        if self._state is not _ACTIVE:
            self._require("step", _ACTIVE)
        self._step(dt_s)

    @abstractmethod
    def _step(self, dt_s: float) -> None:
        raise _unimplemented(self, "Simulator._step")


@mypyc_attr(allow_interpreted_subclasses=True)  # backends in other packages subclass it
class Firmware(Device):
    """The nodes on the far side of CAN buses, run in this process (simulated firmware).

    Real nodes run by themselves; these run only when ``poll()`` is called. The service calls it
    where real firmware would act on its own: after the SYNC (the nodes publish) and after the
    commands (the nodes apply them), so that a lockstep run stays deterministic.
    """

    #: what a backend must implement (the @abstractmethod below; checked by drivers.registry)
    abstract_methods: ClassVar[tuple[str, ...]] = ("_poll",)

    def poll(self) -> None:
        if self._state is not _ACTIVE:
            self._require("poll", _ACTIVE)
        self._poll()

    @abstractmethod
    def _poll(self) -> None:
        raise _unimplemented(self, "Firmware._poll")
