"""One control cycle: read -> update -> write, independent of any device implementation.

``Controller.update`` takes what the devices returned this cycle (robot states, wrenches, the
heart position) and returns the robots' commands. It also fills ``last_row``: every signal of
the cycle, in the order of ``columns``, for the telemetry record (a list, replaced each cycle).

Sign conventions (``drivers.types.Wrench``): a sensor reports the force the surroundings apply to
the tool. At the master that is the hand pushing the handle forward: ``f_h = +F``. At the slave
it is the tissue pushing the tool back: the force the tool applies to the tissue, the paper's
``f_e``, is ``-F``. The heart lies on the positive side of the slave along the switched axis.
"""

from __future__ import annotations

import math
from typing import Final

from drivers import RobotCommand, RobotState, TrackedPosition, Wrench
from teleop.config import ControllerConfig
from teleop.contact import ContactDetector
from teleop.force_reflection import ForceReflectionAxis
from teleop.impedance import ReferenceModel
from teleop.pid import PID
from teleop.switching import SwitchedAxis

WRENCH_FIELD: Final = {"x": 1, "y": 2, "z": 3}  # index of fx/fy/fz in a Wrench tuple (0 is the timestamp)
# RobotCommand from a 2-tuple without the NamedTuple's Python-level __new__: two per cycle
_new_tuple: Final = tuple.__new__


def axis_columns(axis: str) -> list[str]:
    return [
        f"master_position_{axis}_m", f"master_reference_{axis}_m", f"master_error_{axis}_m",
        f"master_velocity_{axis}_m_s", f"master_effort_{axis}",
        f"slave_position_{axis}_m", f"slave_reference_{axis}_m", f"slave_error_{axis}_m",
        f"slave_velocity_{axis}_m_s", f"slave_effort_{axis}",
        f"hand_force_{axis}_n", f"tissue_force_{axis}_n",
    ]


class _FollowAxis:
    """An axis without switching: the slave follows the master through the no-contact models."""

    __slots__ = ("master", "slave", "force_scale")

    def __init__(self, master: ReferenceModel, slave: ReferenceModel, force_scale: float) -> None:
        self.master, self.slave, self.force_scale = master, slave, force_scale

    def step(self, hand_force_n: float, tissue_force_n: float) -> tuple[float, float]:
        return self.master.step(hand_force_n), self.slave.step(self.force_scale * hand_force_n)


class Controller:
    """The switched-impedance teleoperation controller (Cheng & Tavakoli), for one robot pair; or,
    with ``scheme: direct_force_reflection``, the baseline it is compared with
    (``teleop.force_reflection``), in the same cycle."""

    def __init__(self, config: ControllerConfig, master_axes: tuple[str, ...], slave_axes: tuple[str, ...],
                 force_limit_n: float | None = None) -> None:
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
        kf = config.force_scale
        m, s = config.master, config.slave
        #: the axis the heart moves along: switched impedance, or force reflection (the baseline)
        self.switched: SwitchedAxis | ForceReflectionAxis
        self._channels: list[SwitchedAxis | ForceReflectionAxis | _FollowAxis]
        if config.scheme == "direct_force_reflection":
            admittance = (config.force_reflection.master or m.no_contact).impedance()
            self.switched = ForceReflectionAxis(admittance, kf, dt, force_limit_n)
            self._channels = [self.switched, *(ForceReflectionAxis(admittance, kf, dt, force_limit_n) for _ in config.follow_axes)]
        else:
            self.switched = SwitchedAxis(
                m.no_contact.impedance(), m.contact.impedance(), s.no_contact.impedance(), s.contact.impedance(), kf, dt,
                config.ramp.distance_m if config.ramp else None, config.ramp.time_s if config.ramp else None,
                force_limit_n,
            )
            self._channels = [self.switched]
            for _ in config.follow_axes:
                self._channels.append(_FollowAxis(ReferenceModel(m.no_contact.impedance(), dt),
                                                  ReferenceModel(s.no_contact.impedance(), dt), kf))
        self._master_pids = [PID(m.pid.kp, m.pid.ki, m.pid.kd, dt, m.pid.output_limit, m.pid.integral_limit) for _ in axes]
        self._slave_pids = [PID(s.pid.kp, s.pid.ki, s.pid.kd, dt, s.pid.output_limit, s.pid.integral_limit) for _ in axes]
        cd = config.contact_detection
        self.detector = ContactDetector(cd.enter_threshold, cd.exit_threshold, cd.enter_debounce_s, cd.exit_debounce_s)
        self._detect_by_position = cd.method == "position"
        self.columns = ["time_s", "contact", "impedance_blend", "heart_position_m"]
        for axis in axes:
            self.columns += axis_columns(axis)
        #: per controlled axis: (channel, master axis index, slave axis index, wrench field, master PID, slave PID)
        self._plan = list(zip(self._channels, self._master_index, self._slave_index, self._wrench_index,
                              self._master_pids, self._slave_pids))
        self._switched_slave_index = self._slave_index[0]
        self._switched_wrench_index = self._wrench_index[0]
        self._single_axis = len(axes) == len(master_axes) == len(slave_axes) == 1
        self._master_pid, self._slave_pid = self._master_pids[0], self._slave_pids[0]
        self.last_row: list[float] = []

    @property
    def switched_pids(self) -> tuple[PID, PID]:
        """The master's and the slave's PID on the switched axis."""
        return self._master_pid, self._slave_pid

    def _detect_contact(self, t_s: float, x_slave: float, slave_wrench: Wrench, heart_m: float) -> None:
        """Contact detection on the switched axis: by penetration past the heart, or by tissue force."""
        signal = x_slave - heart_m if self._detect_by_position else -slave_wrench[self._switched_wrench_index]
        if self.detector.update(t_s, signal):
            self.switched.set_contact(self.detector.in_contact)

    def update(self, t_s: float, master: RobotState, slave: RobotState, master_wrench: Wrench,
               slave_wrench: Wrench, heart: TrackedPosition | None) -> tuple[RobotCommand, RobotCommand]:
        positions_m, velocities_m = master.positions_m, master.velocities_m_s
        positions_s, velocities_s = slave.positions_m, slave.velocities_m_s
        heart_m = heart.positions_m[0] if heart is not None else math.nan
        switched = self.switched
        x_slave = positions_s[self._switched_slave_index]
        self._detect_contact(t_s, x_slave, slave_wrench, heart_m)
        if switched.ramp_distance_m is not None:
            switched.update_ramp(heart_m - x_slave)

        contact = 1.0 if switched.in_contact else 0.0
        # The loop below for one axis on one-axis robots, without the effort lists and the plan's tuples:
        # compiled, the loop costs 2.8k more instructions a cycle (callgrind), about 6% of the cycle.
        if self._single_axis:
            i_w = self._switched_wrench_index
            f_h = master_wrench[i_w]
            f_e = -slave_wrench[i_w]
            xr_m, xr_s = switched.step(f_h, f_e)  # (does not change the contact state or the blend)
            x_m = positions_m[0]
            e_m = xr_m - x_m
            e_s = xr_s - x_slave
            u_m = self._master_pid.step(e_m)
            u_s = self._slave_pid.step(e_s)
            # the row in one list display: no tuple to build and extend the list with
            self.last_row = [t_s, contact, switched.blend_weight, heart_m, x_m, xr_m, e_m, velocities_m[0], u_m,
                             x_slave, xr_s, e_s, velocities_s[0], u_s, f_h, f_e]
            return _new_tuple(RobotCommand, (t_s, (u_m,))), _new_tuple(RobotCommand, (t_s, (u_s,)))
        row: list[float] = [t_s, contact, switched.blend_weight, heart_m]
        master_efforts, slave_efforts = self._master_efforts, self._slave_efforts
        for channel, i_m, i_s, i_w, pid_m, pid_s in self._plan:
            f_h = master_wrench[i_w]
            f_e = -slave_wrench[i_w]
            xr_m, xr_s = channel.step(f_h, f_e)
            x_m = positions_m[i_m]
            x_s = positions_s[i_s]
            e_m = xr_m - x_m
            e_s = xr_s - x_s
            u_m = master_efforts[i_m] = pid_m.step(e_m)
            u_s = slave_efforts[i_s] = pid_s.step(e_s)
            row += (x_m, xr_m, e_m, velocities_m[i_m], u_m, x_s, xr_s, e_s, velocities_s[i_s], u_s, f_h, f_e)
        self.last_row = row
        return (_new_tuple(RobotCommand, (t_s, tuple(master_efforts))),
                _new_tuple(RobotCommand, (t_s, tuple(slave_efforts))))

    # -- the safe reaction (teleop.safety) ------------------------------------------------------
    def reference_positions(self) -> tuple[list[float], list[float]]:
        """The reference positions of every controlled axis now: (master, slave), switched axis first."""
        return ([channel.master.position_m for channel in self._channels],
                [channel.slave.position_m for channel in self._channels])

    def track(self, t_s: float, master: RobotState, slave: RobotState, master_wrench: Wrench, slave_wrench: Wrench,
              heart: TrackedPosition | None, master_references: list[float], slave_references: list[float],
              zero_master: bool = False, zero_slave: bool = False) -> tuple[RobotCommand, RobotCommand]:
        """One cycle that tracks given references (the supervisor's) instead of the impedance models.

        The models are parked on those references, at rest, so that the telemetry row shows what
        the robots track. ``zero_*``: that robot gets zero effort (its state is unusable).
        """
        heart_m = heart.positions_m[0] if heart is not None else math.nan
        switched = self.switched
        # contact is still detected, for the record (the models are parked below whatever it says)
        self._detect_contact(t_s, slave.positions_m[self._switched_slave_index], slave_wrench, heart_m)
        row: list[float] = [t_s, 1.0 if switched.in_contact else 0.0, switched.blend_weight, heart_m]
        master_efforts, slave_efforts = self._master_efforts, self._slave_efforts
        for (channel, i_m, i_s, i_w, pid_m, pid_s), xr_m, xr_s in zip(self._plan, master_references, slave_references):
            for model, reference in ((channel.master, xr_m), (channel.slave, xr_s)):
                model.position_m = reference
                model.velocity_m_s = 0.0
            x_m = master.positions_m[i_m]
            x_s = slave.positions_m[i_s]
            e_m = xr_m - x_m
            e_s = xr_s - x_s
            u_m = master_efforts[i_m] = 0.0 if zero_master else pid_m.step(e_m)
            u_s = slave_efforts[i_s] = 0.0 if zero_slave else pid_s.step(e_s)
            row += (x_m, xr_m, e_m, master.velocities_m_s[i_m], u_m, x_s, xr_s, e_s, slave.velocities_m_s[i_s], u_s,
                    master_wrench[i_w], -slave_wrench[i_w])
        self.last_row = row
        return RobotCommand(t_s, tuple(master_efforts)), RobotCommand(t_s, tuple(slave_efforts))

    def resume(self) -> None:
        """After a safety reset: out of contact, the models at rest where they are, the PIDs cleared."""
        self.switched.set_contact(False)
        self.detector.reset()
        for channel in self._channels:
            channel.master.velocity_m_s = channel.slave.velocity_m_s = 0.0
        for pid in (*self._master_pids, *self._slave_pids):
            pid.reset()
