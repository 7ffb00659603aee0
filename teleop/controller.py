"""One control cycle: read -> update -> write, independent of any device implementation.

``Controller.update`` takes what the devices returned this cycle (robot states, wrenches, the
heart position) and returns the robots' commands. It also fills ``last_row``: every signal of
the cycle, in the order of ``columns``, for the telemetry record (a list, replaced each cycle).

The controller runs one ``teleop.channel.Channel`` per controlled axis, built by the configured
scheme (``teleop.schemes``), and holds every channel's references to the same limits
(``ReferenceLimits``, from the safety configuration): after each step, a reference stops at its
robot's workspace edge and its velocity is clamped. What it did is there to read, not to change:
``views`` (each reference's position and velocity and its PID's saturation) and ``clamps`` (the
limits that acted this cycle). The supervisor (``teleop.safety``) reads those, decides, and while
tripped hands the controller the references to track (``track``); it never writes into the
controller's models.

Sign conventions (``drivers.types.Wrench``): a sensor reports the force the surroundings apply to
the tool. At the master that is the hand pushing the handle forward: ``f_h = +F``. At the slave
it is the tissue pushing the tool back: the force the tool applies to the tissue, the paper's
``f_e``, is ``-F``. The heart lies on the positive side of the slave along the switched axis.

A robot's state that did not come this cycle (the same ``timestamp_s`` as last cycle's: a frame
late or lost across a bus) is not taken for a robot that stood still. Each PID tracks the position
moved on by the state's own velocity over the cycles it missed (``HeldState``), up to
``PREDICTION_LIMIT_S``; the telemetry records the position as measured. Without it one missing
sample is a step in the PID's error, back again on the next cycle, and its derivative a jolt: on the
rig (``teleop rig``) a single one rang the PHANToM and its operator's hand by 1.7 N. A state that
comes every cycle, as every one does on the lockstep clock, is used as it is, to the last bit.
"""

from __future__ import annotations

import math
from typing import Final, NamedTuple

from drivers import RobotCommand, RobotState, TrackedPosition, Wrench
from teleop.channel import Channel
from teleop.config import ControllerConfig
from teleop.contact import ContactDetector
from teleop.impedance import ReferenceModel
from teleop.pid import PID
from teleop.schemes import SCHEMES

WRENCH_FIELD: Final = {"x": 1, "y": 2, "z": 3}  # index of fx/fy/fz in a Wrench tuple (0 is the timestamp)
ROLES: Final = ("master", "slave")
# RobotCommand from a 2-tuple without the NamedTuple's Python-level __new__: two per cycle
_new_tuple: Final = tuple.__new__
_UNBOUNDED: Final = (-math.inf, math.inf)
#: how long a robot's position is moved on by its velocity while its states do not come; past it the
#: position is held (the staleness watchdog's default limit: by then the supervisor has reacted)
PREDICTION_LIMIT_S: Final = 0.005


def axis_columns(axis: str) -> list[str]:
    return [
        f"master_position_{axis}_m", f"master_reference_{axis}_m", f"master_error_{axis}_m",
        f"master_velocity_{axis}_m_s", f"master_effort_{axis}",
        f"slave_position_{axis}_m", f"slave_reference_{axis}_m", f"slave_error_{axis}_m",
        f"slave_velocity_{axis}_m_s", f"slave_effort_{axis}",
        f"hand_force_{axis}_n", f"tissue_force_{axis}_n",
    ]


class ReferenceLimits:
    """What every reference is held to: a speed limit, and per controlled axis (switched first)
    the master's and the slave's allowed positions (``teleop.safety.reference_limits`` makes them
    from the safety configuration and the robots)."""

    def __init__(self, max_velocity_m_s: float, master_m: list[tuple[float, float]],
                 slave_m: list[tuple[float, float]]) -> None:
        self.max_velocity_m_s = max_velocity_m_s
        self.master_m = list(master_m)
        self.slave_m = list(slave_m)


class Clamp(NamedTuple):
    """A limit that acted on a reference this cycle."""

    axis: str
    role: str  # "master" or "slave"
    kind: str  # "velocity" (clamped at the limit) or "workspace" (stopped at the edge)
    value: float  # what the reference had before: its velocity (m/s) or its position (m)


class ReferenceView:
    """One reference of one controlled axis and its PID, as the supervisor may see them: read-only."""

    def __init__(self, axis: str, role: str, model: ReferenceModel, pid: PID) -> None:
        self.axis = axis
        self.role = role
        self._model = model
        self._pid = pid

    @property
    def position_m(self) -> float:
        return self._model.position_m

    @property
    def velocity_m_s(self) -> float:
        return self._model.velocity_m_s

    @property
    def effort_saturated(self) -> bool:
        """The PID tracking this reference was at its output limit this cycle."""
        return self._pid.saturated


_NO_CLAMPS: Final[list[Clamp]] = []


def _effort(pid: PID, by_velocity: bool, error_m: float, reference_velocity_m_s: float,
            velocity_m_s: float, held_s: float) -> float:
    """One PID's effort this cycle: on the error, moved on by the robot's velocity if its state is
    held over (``held_s``, module docstring), and with ``kd`` on the velocity error if ``by_velocity``."""
    if held_s:
        error_m -= velocity_m_s * held_s
    if by_velocity:
        return pid.step_rate(error_m, reference_velocity_m_s - velocity_m_s)
    return pid.step(error_m)


class HeldState:
    """How long one robot's latest state has been held: the cycles since its ``timestamp_s`` changed."""

    __slots__ = ("held_s", "period_s", "timestamp_s")

    def __init__(self, period_s: float) -> None:
        self.timestamp_s = math.nan  # none yet: the first state is new
        self.held_s = 0.0
        self.period_s = period_s

    def update(self, state: RobotState) -> float:
        """This cycle's state: for how long it has been held (0.0 if it is new), at most ``PREDICTION_LIMIT_S``."""
        if state.timestamp_s == self.timestamp_s:
            held_s = min(self.held_s + self.period_s, PREDICTION_LIMIT_S)
        else:
            self.timestamp_s = state.timestamp_s
            held_s = 0.0
        self.held_s = held_s
        return held_s


class Controller:
    """The teleoperation controller for one robot pair: the configured scheme's channels
    (``teleop.schemes``: the switched-impedance scheme of Cheng & Tavakoli, or the baseline it is
    compared with), one per controlled axis, each with a PID per robot, in the same cycle."""

    def __init__(self, config: ControllerConfig, master_axes: tuple[str, ...], slave_axes: tuple[str, ...],
                 force_limit_n: float | None = None, limits: ReferenceLimits | None = None) -> None:
        self.config = config
        dt = config.period_s
        axes = [config.axis, *config.follow_axes]
        for axis in axes:
            for role, robot_axes in (("master", master_axes), ("slave", slave_axes)):
                if axis not in robot_axes:
                    raise ValueError(f"controller axis {axis!r} is not an axis of the {role} robot {robot_axes}")
        self.axes = tuple(axes)
        self._master_index = tuple(master_axes.index(a) for a in axes)
        self._slave_index = tuple(slave_axes.index(a) for a in axes)
        self._wrench_index = tuple(WRENCH_FIELD[a] for a in axes)
        self._master_efforts = [0.0] * len(master_axes)
        self._slave_efforts = [0.0] * len(slave_axes)
        #: one channel per controlled axis, the switched axis first (teleop.channel)
        self.channels: list[Channel] = SCHEMES[config.scheme].build(config, force_limit_n)
        if len(self.channels) != len(axes):
            raise ValueError(f"scheme {config.scheme!r} built {len(self.channels)} channels for {len(axes)} axes")
        #: the axis the heart moves along: switched impedance, or force reflection (the baseline)
        self.switched: Channel = self.channels[0]
        m, s = config.master, config.slave
        self._master_pids = [PID(m.pid.kp, m.pid.ki, m.pid.kd, dt, m.pid.output_limit, m.pid.integral_limit) for _ in axes]
        self._slave_pids = [PID(s.pid.kp, s.pid.ki, s.pid.kd, dt, s.pid.output_limit, s.pid.integral_limit) for _ in axes]
        cd = config.contact_detection
        self.detector = ContactDetector(cd.enter_threshold, cd.exit_threshold, cd.enter_debounce_s, cd.exit_debounce_s)
        self._detect_by_position = cd.method == "position"
        self.columns = ["time_s", "contact", "impedance_blend", "heart_position_m"]
        for axis in axes:
            self.columns += axis_columns(axis)
        #: the limits every reference is held to (None: unlimited, as without a supervisor)
        self.limits: ReferenceLimits | None = None
        self.set_limits(limits)
        #: read-only views of every reference and its PID, per controlled axis master then slave (the supervisor's)
        self.views: tuple[ReferenceView, ...] = tuple(
            ReferenceView(axis, role, model, pid)
            for axis, channel, pid_m, pid_s in zip(axes, self.channels, self._master_pids, self._slave_pids)
            for role, model, pid in (("master", channel.master, pid_m), ("slave", channel.slave, pid_s)))
        #: the limits that acted on a reference this cycle (empty nearly always)
        self.clamps: list[Clamp] = _NO_CLAMPS
        self._switched_slave_index = self._slave_index[0]
        self._switched_wrench_index = self._wrench_index[0]
        self._single_axis = len(axes) == len(master_axes) == len(slave_axes) == 1
        self._master_pid, self._slave_pid = self._master_pids[0], self._slave_pids[0]
        self._master_held, self._slave_held = HeldState(dt), HeldState(dt)
        self._master_rate, self._slave_rate = m.pid.derivative == "velocity", s.pid.derivative == "velocity"
        self.last_row: list[float] = []

    def set_limits(self, limits: ReferenceLimits | None) -> None:
        """The limits every reference is held to from now on (None: none). The service gives them at
        construction; a supervisor gives its own to a controller built without (a test's)."""
        n = len(self.axes)
        if limits is not None and not len(limits.master_m) == len(limits.slave_m) == n:
            raise ValueError(f"reference limits for {len(limits.master_m)} and {len(limits.slave_m)} axes, "
                             f"the controller has {n}")
        self.limits = limits
        self._max_velocity_m_s = limits.max_velocity_m_s if limits is not None else math.inf
        master_bounds = list(limits.master_m) if limits is not None else [_UNBOUNDED] * n
        slave_bounds = list(limits.slave_m) if limits is not None else [_UNBOUNDED] * n
        #: per controlled axis: (channel, master axis index, slave axis index, wrench field, master PID, slave PID,
        #: the master's and the slave's allowed positions)
        self._plan = list(zip(self.channels, self._master_index, self._slave_index, self._wrench_index,
                              self._master_pids, self._slave_pids, master_bounds, slave_bounds))
        (self._master_lo, self._master_hi), (self._slave_lo, self._slave_hi) = master_bounds[0], slave_bounds[0]

    def _detect_contact(self, t_s: float, x_slave: float, slave_wrench: Wrench, heart_m: float) -> None:
        """Contact detection on the switched axis: by penetration past the heart, or by tissue force."""
        signal = x_slave - heart_m if self._detect_by_position else -slave_wrench[self._switched_wrench_index]
        if self.detector.update(t_s, signal):
            self.switched.set_contact(self.detector.in_contact)

    def _limit(self, axis: int, role: str, model: ReferenceModel, lo: float, hi: float) -> float:
        """Hold one reference to its limits after a step; return its position. A reference at the
        workspace edge stops there (it keeps a velocity back inside); its velocity is clamped."""
        x = model.position_m
        if x > hi or x < lo:
            self._clamped(axis, role, "workspace", x)
            model.position_m = hi if x > hi else lo
            if (model.velocity_m_s > 0.0) == (x > hi):
                model.velocity_m_s = 0.0
        v = model.velocity_m_s
        v_max = self._max_velocity_m_s
        if not -v_max <= v <= v_max:
            self._clamped(axis, role, "velocity", v)
            model.velocity_m_s = v_max if v > 0 else -v_max
        return model.position_m

    def _clamped(self, axis: int, role: str, kind: str, value: float) -> None:
        if self.clamps is _NO_CLAMPS:
            self.clamps = []
        self.clamps.append(Clamp(self.axes[axis], role, kind, value))

    def update(self, t_s: float, master: RobotState, slave: RobotState, master_wrench: Wrench,
               slave_wrench: Wrench, heart: TrackedPosition | None) -> tuple[RobotCommand, RobotCommand]:
        positions_m, velocities_m = master.positions_m, master.velocities_m_s
        positions_s, velocities_s = slave.positions_m, slave.velocities_m_s
        heart_m = heart.positions_m[0] if heart is not None else math.nan
        switched = self.switched
        x_slave = positions_s[self._switched_slave_index]
        self._detect_contact(t_s, x_slave, slave_wrench, heart_m)
        switched.update_ramp(heart_m - x_slave)
        self.clamps = _NO_CLAMPS
        v_max = self._max_velocity_m_s

        contact = 1.0 if switched.in_contact else 0.0
        # The loop below for one axis on one-axis robots, without the effort lists and the plan's tuples:
        # compiled, the loop costs 2.8k more instructions a cycle (callgrind), about 6% of the cycle.
        if self._single_axis:
            i_w = self._switched_wrench_index
            f_h = master_wrench[i_w]
            f_e = -slave_wrench[i_w]
            xr_m, xr_s = switched.step(f_h, f_e)  # (does not change the contact state or the blend)
            model_m, model_s = switched.master, switched.slave
            if not (self._master_lo <= xr_m <= self._master_hi and -v_max <= model_m.velocity_m_s <= v_max):
                xr_m = self._limit(0, "master", model_m, self._master_lo, self._master_hi)
            if not (self._slave_lo <= xr_s <= self._slave_hi and -v_max <= model_s.velocity_m_s <= v_max):
                xr_s = self._limit(0, "slave", model_s, self._slave_lo, self._slave_hi)
            x_m = positions_m[0]
            e_m = xr_m - x_m
            e_s = xr_s - x_slave
            u_m = _effort(self._master_pid, self._master_rate, e_m, model_m.velocity_m_s, velocities_m[0],
                          self._master_held.update(master))
            u_s = _effort(self._slave_pid, self._slave_rate, e_s, model_s.velocity_m_s, velocities_s[0],
                          self._slave_held.update(slave))
            # the row in one list display: no tuple to build and extend the list with
            self.last_row = [t_s, contact, switched.blend_weight, heart_m, x_m, xr_m, e_m, velocities_m[0], u_m,
                             x_slave, xr_s, e_s, velocities_s[0], u_s, f_h, f_e]
            return _new_tuple(RobotCommand, (t_s, (u_m,))), _new_tuple(RobotCommand, (t_s, (u_s,)))
        row: list[float] = [t_s, contact, switched.blend_weight, heart_m]
        master_efforts, slave_efforts = self._master_efforts, self._slave_efforts
        held_m = self._master_held.update(master)
        held_s = self._slave_held.update(slave)
        axis = 0
        for channel, i_m, i_s, i_w, pid_m, pid_s, (lo_m, hi_m), (lo_s, hi_s) in self._plan:
            f_h = master_wrench[i_w]
            f_e = -slave_wrench[i_w]
            xr_m, xr_s = channel.step(f_h, f_e)
            model_m, model_s = channel.master, channel.slave
            if not (lo_m <= xr_m <= hi_m and -v_max <= model_m.velocity_m_s <= v_max):
                xr_m = self._limit(axis, "master", model_m, lo_m, hi_m)
            if not (lo_s <= xr_s <= hi_s and -v_max <= model_s.velocity_m_s <= v_max):
                xr_s = self._limit(axis, "slave", model_s, lo_s, hi_s)
            x_m = positions_m[i_m]
            x_s = positions_s[i_s]
            e_m = xr_m - x_m
            e_s = xr_s - x_s
            u_m = master_efforts[i_m] = _effort(pid_m, self._master_rate, e_m, model_m.velocity_m_s, velocities_m[i_m],
                                                held_m)
            u_s = slave_efforts[i_s] = _effort(pid_s, self._slave_rate, e_s, model_s.velocity_m_s, velocities_s[i_s],
                                               held_s)
            row += (x_m, xr_m, e_m, velocities_m[i_m], u_m, x_s, xr_s, e_s, velocities_s[i_s], u_s, f_h, f_e)
            axis += 1
        self.last_row = row
        return (_new_tuple(RobotCommand, (t_s, tuple(master_efforts))),
                _new_tuple(RobotCommand, (t_s, tuple(slave_efforts))))

    # -- the safe reaction (teleop.safety) ------------------------------------------------------
    def reference_positions(self) -> tuple[list[float], list[float]]:
        """The reference positions of every controlled axis now: (master, slave), switched axis first."""
        return ([channel.master.position_m for channel in self.channels],
                [channel.slave.position_m for channel in self.channels])

    def track(self, t_s: float, master: RobotState, slave: RobotState, master_wrench: Wrench, slave_wrench: Wrench,
              heart: TrackedPosition | None, master_references: list[float], slave_references: list[float],
              zero_master: bool = False, zero_slave: bool = False) -> tuple[RobotCommand, RobotCommand]:
        """One cycle that tracks given references (the supervisor's) instead of the channels' laws.

        The references stop at the workspace edges, as the channels' do; the channels' models are
        parked on them, at rest, so that the telemetry row shows what the robots track and the
        models resume from there. ``zero_*``: that robot gets zero effort (its state is unusable).
        """
        heart_m = heart.positions_m[0] if heart is not None else math.nan
        switched = self.switched
        # contact is still detected, for the record (the models are parked below whatever it says)
        self._detect_contact(t_s, slave.positions_m[self._switched_slave_index], slave_wrench, heart_m)
        self.clamps = _NO_CLAMPS
        row: list[float] = [t_s, 1.0 if switched.in_contact else 0.0, switched.blend_weight, heart_m]
        master_efforts, slave_efforts = self._master_efforts, self._slave_efforts
        held_m = self._master_held.update(master)
        held_s = self._slave_held.update(slave)
        for (channel, i_m, i_s, i_w, pid_m, pid_s, (lo_m, hi_m), (lo_s, hi_s)), xr_m, xr_s in zip(
                self._plan, master_references, slave_references):
            xr_m = min(max(xr_m, lo_m), hi_m)
            xr_s = min(max(xr_s, lo_s), hi_s)
            channel.park(xr_m, xr_s)
            x_m = master.positions_m[i_m]
            x_s = slave.positions_m[i_s]
            e_m = xr_m - x_m
            e_s = xr_s - x_s
            # the given references have no velocity: kd on the error's change, whatever derivative says
            u_m = master_efforts[i_m] = 0.0 if zero_master else _effort(
                pid_m, False, e_m, 0.0, master.velocities_m_s[i_m], held_m)
            u_s = slave_efforts[i_s] = 0.0 if zero_slave else _effort(
                pid_s, False, e_s, 0.0, slave.velocities_m_s[i_s], held_s)
            row += (x_m, xr_m, e_m, master.velocities_m_s[i_m], u_m, x_s, xr_s, e_s, slave.velocities_m_s[i_s], u_s,
                    master_wrench[i_w], -slave_wrench[i_w])
        self.last_row = row
        return RobotCommand(t_s, tuple(master_efforts)), RobotCommand(t_s, tuple(slave_efforts))

    def resume(self) -> None:
        """After a safety reset: out of contact, the models at rest where they are, the PIDs cleared."""
        self.switched.set_contact(False)
        self.detector.reset()
        for channel in self.channels:
            channel.rest()
        for pid in (*self._master_pids, *self._slave_pids):
            pid.reset()
