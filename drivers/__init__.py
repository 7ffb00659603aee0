"""Hardware abstraction for the teleoperator: device lifecycle, interfaces, typed values, registry.

This package knows nothing of hearts, operators or impedance. Backends (simulated devices in
``sim_backends``, CAN proxies in ``drivers.can``, or a third party's package) implement the
interfaces here and are found by name through the ``teleop.backends`` entry-point group.
"""

from drivers.device import Device, DeviceState, Fault, Health
from drivers.errors import (
    BackendNotFoundError,
    CommandError,
    DeviceError,
    DeviceStateError,
    MissingResourceError,
)
from drivers.interfaces import Firmware, ForceSensor, MotionTracker, Robot, Simulator
from drivers.registry import BackendSpec, available_backends, create_device, register_backend
from drivers.types import RobotCommand, RobotState, TrackedPosition, Wrench

__all__ = [
    "BackendNotFoundError",
    "BackendSpec",
    "CommandError",
    "Device",
    "DeviceError",
    "DeviceState",
    "DeviceStateError",
    "Fault",
    "Firmware",
    "ForceSensor",
    "Health",
    "MissingResourceError",
    "MotionTracker",
    "Robot",
    "RobotCommand",
    "RobotState",
    "Simulator",
    "TrackedPosition",
    "Wrench",
    "available_backends",
    "create_device",
    "register_backend",
]
