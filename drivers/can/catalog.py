"""Which DBC frame carries what: frame names by role, robot profile, axis and layout.

The DBC (``teleop.dbc``) defines every frame twice: a classic CAN layout (8 bytes at most) and a
CAN FD layout (name suffix ``_FD``, sent with bit-rate switching). A bus uses one layout, chosen
by its config (``BusConfig.layout``). Per layout:

================  ==============================  ==============================
role              classic                          FD
================  ==============================  ==============================
sync              Sync                             Sync_FD
robot command     <Profile>Command_<Axis>          <Profile>Command_<Axis>_FD
robot state       RobotState_<Axis> (29+23 bit)    RobotState_<Axis>_FD (32+32 bit)
wrench            WrenchForces + WrenchTorques     Wrench_FD
tare request      SensorTare                       SensorTare_FD
tare reply        BiasForces + BiasTorques         Bias_FD
tracker position  TrackerPosition_<Axis>           TrackerPosition_<Axis>_FD
heartbeat         Heartbeat                        Heartbeat_FD
================  ==============================  ==============================

Robots and trackers send one frame per axis (the axis name selects the id block), so a 1-axis
PHANToM, as in the paper's simulation, costs one state and one command frame per cycle.
"""

from __future__ import annotations

from typing import Literal

Layout = Literal["classic", "fd"]

#: the node ids a node-addressed frame can carry: the low 5 bits of its id, 0 excluded
NODE_ID_MIN, NODE_ID_MAX = 1, 31
LAYOUTS: tuple[Layout, ...] = ("classic", "fd")

#: robot profile -> (command frame stem, axes it has frames for, effort unit of its command frames)
ROBOT_PROFILES: dict[str, tuple[str, tuple[str, ...], str]] = {
    "phantom": ("PhantomCommand", ("x", "y", "z"), "mu"),
    "quanser": ("QuanserCommand", ("x", "y"), "N"),
}
TRACKER_AXES = ("x", "y", "z")
STATE_AXES = ("x", "y", "z")

WRENCH_SIGNALS = ("Fx", "Fy", "Fz", "Tx", "Ty", "Tz")


def _is_fd(layout: Layout) -> bool:
    if layout not in LAYOUTS:
        raise ValueError(f"unknown frame layout {layout!r}; expected one of {LAYOUTS}")
    return layout == "fd"


def _name(stem: str, layout: Layout) -> str:
    return f"{stem}_FD" if _is_fd(layout) else stem


def _axis(axis: str, allowed: tuple[str, ...], what: str) -> str:
    if axis not in allowed:
        raise ValueError(f"{what} has frames for axes {allowed}, not {axis!r}")
    return axis.upper()


def sync_frame(layout: Layout) -> str:
    return _name("Sync", layout)


def command_frame(profile: str, axis: str, layout: Layout) -> str:
    try:
        stem, axes, _ = ROBOT_PROFILES[profile]
    except KeyError:
        raise ValueError(f"unknown robot profile {profile!r}; known: {', '.join(ROBOT_PROFILES)}") from None
    return _name(f"{stem}_{_axis(axis, axes, f'robot profile {profile!r}')}", layout)


def state_frame(axis: str, layout: Layout) -> str:
    return _name(f"RobotState_{_axis(axis, STATE_AXES, 'robot state')}", layout)


def wrench_frames(layout: Layout) -> tuple[str, ...]:
    return ("Wrench_FD",) if _is_fd(layout) else ("WrenchForces", "WrenchTorques")


def bias_frames(layout: Layout) -> tuple[str, ...]:
    return ("Bias_FD",) if _is_fd(layout) else ("BiasForces", "BiasTorques")


def tare_frame(layout: Layout) -> str:
    return _name("SensorTare", layout)


def tracker_frame(axis: str, layout: Layout) -> str:
    return _name(f"TrackerPosition_{_axis(axis, TRACKER_AXES, 'tracker')}", layout)


def heartbeat_frame(layout: Layout) -> str:
    return _name("Heartbeat", layout)
