"""The safety supervisor: what it watches each cycle, the faults it detects, and the safe reaction.

Each cycle the service hands the supervisor what the devices returned, before the controller uses
it (``check``), and lets it look at the controller's references after (``after_update``). A fault
is a ``SafetyFault``: its kind, the device, what was seen, and when (time and cycle). The first
one latches the supervisor until ``reset()``; later ones are logged too (once per kind and
device), so a run's record says everything that went wrong.

Detection (``FAULT_KINDS``):

- ``non_finite``: a NaN or infinite value in any reading;
- ``stale``: a reading older than ``staleness_limit_s`` (the watchdog: a lost node, a lost
  frame stream, a device that stopped sampling); ``node_silent``: a CAN node whose heartbeat
  has not come for ``node_silent_s``;
- ``sensor_saturated``: a force at the sensor's rated range; ``sensor_stuck``: a force reading
  bit-identical for ``stuck_window_s`` while it must change (the slave in contact with a beating
  heart; the master handle moving), which noise and quantization make impossible for a live sensor;
  ``sensor_jump``: a force reading that jumps by more than ``max_force_step_n`` in one cycle
  (a lost tare; neither tissue nor hand moves that fast);
- ``frames_rejected``: a CAN frame that failed its CRC or did not decode; ``frames_lost``: more
  lost or repeated frames (rolling counter) than ``lost_frames_limit`` within
  ``lost_frames_window_s``; ``bus_error``: a frame the interface refused to send;
  ``device_fault``: a fault a device reported itself (a node in ERROR, say);
- ``tissue_force``: a measured tissue force above ``tissue_force_limit_n``; ``workspace``: the
  slave outside its workspace; ``reference_velocity`` / ``reference_acceleration``: a reference
  faster than its limit (it is clamped as well); ``effort_saturated``: a PID at its output limit
  for ``max_effort_saturated_s``.

Reaction, by where the slave is when the fault latches (``SafetyState``):

- out of contact: ``HOLD``. Both robots hold their reference positions; nothing moves.
- in contact: ``RETREAT``. Holding is not safe there, since the heart keeps moving into the
  tool. The slave stops pushing (its reference no longer sees the operator's force) and backs
  away along the switched axis by ``retreat_distance_m`` on a minimum-jerk path in
  ``retreat_time_s``, then holds there; the master holds.
- a robot whose own state is unusable (non-finite or stale) gets zero effort: without a
  measurement there is nothing to close a loop on, and a robot without effort does not push.

Besides faults, the supervisor enforces limits all the time: the force commanded into the tissue,
``k_f f_h``, is capped at ``force_limit_n`` (``teleop.switching.SwitchedAxis``); the reference
velocities are clamped at ``max_reference_velocity_m_s``; a reference position stops at its
robot's workspace edge (the slave's ``slave_workspace_m``). So whatever the forces and however
often contact switches, the references stay finite, inside the workspaces and below the
velocity limit (tests/test_safety_properties.py).
"""

from __future__ import annotations

import enum
import math
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Final

from drivers import Device, ForceSensor, MotionTracker, Robot, RobotState, TrackedPosition, Wrench
from teleop.config import SafetyConfig
from teleop.controller import WRENCH_FIELD, Controller


FAULT_KINDS: Final = (
    "non_finite", "stale", "node_silent", "sensor_saturated", "sensor_stuck", "sensor_jump", "frames_rejected", "frames_lost",
    "bus_error", "device_fault", "tissue_force", "workspace", "reference_velocity", "reference_acceleration",
    "effort_saturated",
)


class SafetyState(enum.Enum):
    OK = 0
    HOLD = 1
    RETREAT = 2


_OK: Final = SafetyState.OK


@dataclass(frozen=True)
class SafetyFault:
    kind: str
    device: str
    message: str
    time_s: float
    cycle: int

    def __str__(self) -> str:
        return f"{self.kind} on {self.device} at {self.time_s:.4f} s (cycle {self.cycle}): {self.message}"


def minimum_jerk(progress: float) -> float:
    """0 -> 1 with zero velocity and acceleration at both ends (``10 s^3 - 15 s^4 + 6 s^5``)."""
    if progress >= 1.0:
        return 1.0
    if progress <= 0.0:
        return 0.0
    return progress**3 * (10.0 + progress * (-15.0 + 6.0 * progress))


class Supervisor:
    """Watches one master/slave pair and its controller (``teleop.controller.Controller``)."""

    def __init__(self, config: SafetyConfig, controller: Controller, period_s: float, master: Robot, slave: Robot,
                 master_sensor: ForceSensor, slave_sensor: ForceSensor, heart_tracker: MotionTracker | None = None,
                 devices: Mapping[str, Device] | None = None, can_master: Any = None,
                 clock: Callable[[], float] | None = None) -> None:
        self.config = config
        #: the devices' clock, which their readings' timestamps and heartbeat times are on: the
        #: simulated world's time in a simulation, the wall clock (time.time) on hardware
        self.clock: Callable[[], float] = clock or time.time
        self.controller = controller
        self.period_s = period_s
        self.master, self.slave = master, slave
        self.master_sensor, self.slave_sensor, self.heart_tracker = master_sensor, slave_sensor, heart_tracker
        axis = controller.config.axis
        self._axis = axis
        # The devices' descriptions through getattr, not attribute access: compiled, that reads the
        # interface's own slot, and a backend from another package may set them as class
        # attributes or properties instead.
        self._slave_axis = getattr(slave, "axis_names").index(axis)  # noqa: B009
        self._master_axis = getattr(master, "axis_names").index(axis)  # noqa: B009
        self._force_field = WRENCH_FIELD[axis]
        self._master_range_n = 0.999 * getattr(master_sensor, "rated_range")[self._force_field - 1]  # noqa: B009
        self._slave_range_n = 0.999 * getattr(slave_sensor, "rated_range")[self._force_field - 1]  # noqa: B009
        workspace = config.slave_workspace_m or tuple(getattr(slave, "position_limits_m")[self._slave_axis])  # noqa: B009
        self._workspace_lo, self._workspace_hi = float(workspace[0]), float(workspace[1])
        master_limits = getattr(master, "position_limits_m")[self._master_axis]  # noqa: B009
        self._master_lo, self._master_hi = float(master_limits[0]), float(master_limits[1])
        self._full_check_every = max(1, round(1.0 / (config.check_rate_hz * period_s)))
        self._next_full_check = 0
        check_period_s = period_s * self._full_check_every
        #: consecutive full checks with a bit-identical force that make a stuck sensor
        self._stuck_cycles = (None if config.stuck_window_s is None
                              else max(2, math.ceil(config.stuck_window_s / check_period_s - 1e-9)))
        self._effort_cycles = max(1, math.ceil(config.max_effort_saturated_s / period_s))
        # CAN devices: their link's counters and heartbeat times are watched too
        self._devices = dict(devices or {})
        # (name, device, its node link): the devices behind a CAN bus (drivers.can.proxies)
        self._can_devices: list[tuple[str, Device, Any]] = [
            (name, d, link) for name, d in self._devices.items() if (link := getattr(d, "link", None)) is not None]
        self._bad_frames_seen = {name: 0 for name, _, _ in self._can_devices}
        self._lost_frames_seen = {name: 0 for name, _, _ in self._can_devices}
        self._tx_errors_seen = {name: 0 for name, _, _ in self._can_devices}
        self._device_faults_seen = {name: d.fault_count for name, d in self._devices.items()}
        self._lost_frame_times: deque[float] = deque()
        self._can_master = can_master
        # thresholds as plain attributes: the per-cycle checks read them
        self._staleness_limit_s = config.staleness_limit_s
        self._max_force_step_n = math.inf if config.max_force_step_n is None else config.max_force_step_n
        self._tissue_force_limit_n = config.tissue_force_limit_n
        self._max_velocity = config.max_reference_velocity_m_s
        self._max_velocity_change = config.max_reference_acceleration_m_s2 * period_s
        self._pids = controller.switched_pids
        self.state = SafetyState.OK
        self.faults: list[SafetyFault] = []
        self._logged: set[tuple[str, str]] = set()
        self._reset_watch()

    def _reset_watch(self) -> None:
        self._last_slave_force = math.nan
        self._last_master_force = math.nan
        #: per force sensor: consecutive full checks with a bit-identical reading
        self._same_readings = {self.slave_sensor.name: 0, self.master_sensor.name: 0}
        self._master_saturated = 0
        self._slave_saturated = 0
        self._last_master_velocity = self._last_slave_velocity = 0.0
        self._unusable: set[str] = set()
        self._hold_master_m: list[float] = []
        self._hold_slave_m: list[float] = []
        self._retreat_from_m = 0.0
        self._retreat_start_s = 0.0

    @property
    def state(self) -> SafetyState:
        return self._state

    @state.setter
    def state(self, state: SafetyState) -> None:
        self._state = state
        #: ``state.value``, kept as a plain int for the telemetry row (an enum's ``value`` is a
        #: descriptor, which costs more than the rest of the row at 10 kHz)
        self.state_code = state.value

    # -- detection ----------------------------------------------------------------------------
    def check(self, t_s: float, cycle: int, master: RobotState, slave: RobotState, master_wrench: Wrench,
              slave_wrench: Wrench, heart: TrackedPosition | None) -> bool:
        """Look at this cycle's readings; latch on a fault. Returns whether the supervisor is tripped.

        Every cycle, the values the controller is about to use must be finite (so a NaN never
        enters a reference model); the full checks run at ``check_rate_hz`` at most (every cycle
        at 1 kHz, every 10th in the paper's 10 kHz simulation). Their common case is a handful of
        comparisons: one sum is finite exactly when every value is (the readings are far below
        overflow), the oldest timestamp says whether anything is stale, and only a failed test
        looks closer to say which reading it was.
        """
        if cycle < self._next_full_check and math.isfinite(
                master_wrench[self._force_field] + slave_wrench[self._force_field] + master[1][self._master_axis]
                + slave[1][self._slave_axis] + (heart[1][0] if heart is not None else 0.0)):
            return self._state is not _OK
        self._next_full_check = cycle + self._full_check_every
        stamp_m, positions_m, velocities_m = master
        stamp_s, positions_s, velocities_s = slave
        total = (sum(positions_m, 0.0) + sum(velocities_m, 0.0) + sum(positions_s, 0.0) + sum(velocities_s, 0.0)
                 + sum(master_wrench, 0.0) + sum(slave_wrench, 0.0))
        oldest = min(stamp_m, stamp_s, master_wrench[0], slave_wrench[0])
        if heart is not None:
            total += sum(heart[1], 0.0)
            oldest = min(oldest, heart[0])
        now = self.clock()
        if not math.isfinite(total) or now - oldest > self._staleness_limit_s:
            self._diagnose_readings(t_s, now, cycle, master, slave, master_wrench, slave_wrench, heart)
        i_f = self._force_field
        f_h = master_wrench[i_f]
        f_e = -slave_wrench[i_f]
        if f_e > self._tissue_force_limit_n or not -self._master_range_n < f_h < self._master_range_n or \
                not -self._slave_range_n < f_e < self._slave_range_n:
            self._diagnose_forces(t_s, cycle, f_h, f_e)
        x_s = positions_s[self._slave_axis]
        if not self._workspace_lo <= x_s <= self._workspace_hi and math.isfinite(x_s):
            self._fault("workspace", self.slave.name, f"slave at {x_s:.4f} m along {self._axis}, outside "
                                                      f"[{self._workspace_lo:g}, {self._workspace_hi:g}] m", t_s, cycle)
        step = self._max_force_step_n
        if not (-step <= f_e - self._last_slave_force <= step and -step <= f_h - self._last_master_force <= step):
            self._diagnose_steps(t_s, cycle, f_h, f_e)
        if self._stuck_cycles is not None:
            self._check_stuck(t_s, cycle, f_h, f_e, velocities_m[self._master_axis])
        self._last_slave_force, self._last_master_force = f_e, f_h
        self._check_devices(t_s, now, cycle)
        return self._state is not _OK

    def _diagnose_readings(self, t_s: float, now: float, cycle: int, *readings: Any) -> None:
        names = (self.master.name, self.slave.name, self.master_sensor.name, self.slave_sensor.name,
                 self.heart_tracker.name if self.heart_tracker is not None else "heart_tracker")
        for name, reading in zip(names, readings):
            if reading is None:
                continue
            values = [reading[0], *(v for part in reading[1:] for v in (part if isinstance(part, tuple) else (part,)))]
            if not all(math.isfinite(v) for v in values):
                self._fault("non_finite", name, f"reading {tuple(reading)} has a NaN or infinite value", t_s, cycle)
                self._unusable.add(name)
            elif now - reading[0] > self._staleness_limit_s:
                self._fault("stale", name, f"latest reading is from {reading[0]:.4f} s, {1e3 * (now - reading[0]):.1f} ms "
                                           f"old (limit {1e3 * self._staleness_limit_s:g} ms)", t_s, cycle)
                self._unusable.add(name)

    def _diagnose_forces(self, t_s: float, cycle: int, f_h: float, f_e: float) -> None:
        if not -self._master_range_n < f_h < self._master_range_n and math.isfinite(f_h):
            self._fault("sensor_saturated", self.master_sensor.name, f"f_h = {f_h:.3f} N is at the rated range", t_s, cycle)
        if not -self._slave_range_n < f_e < self._slave_range_n and math.isfinite(f_e):
            self._fault("sensor_saturated", self.slave_sensor.name, f"f_e = {f_e:.3f} N is at the rated range", t_s, cycle)
        if f_e > self._tissue_force_limit_n:
            self._fault("tissue_force", self.slave_sensor.name,
                        f"tissue force {f_e:.3f} N above the limit {self._tissue_force_limit_n:g} N", t_s, cycle)

    def _check_devices(self, t_s: float, now: float, cycle: int) -> None:
        """What devices report about themselves: faults, CAN counters, heartbeats."""
        for name, device in self._devices.items():
            count = device.fault_count
            if count != self._device_faults_seen[name]:
                fault = device.health().faults[-1]
                self._device_faults_seen[name] = count
                self._fault("device_fault", name, f"{fault.kind}: {fault.message}", t_s, cycle)
        if self._can_devices:
            self._check_can(t_s, now, cycle)

    def _check_stuck(self, t_s: float, cycle: int, f_h: float, f_e: float, master_speed: float) -> None:
        # The slave's force must change while it touches a beating heart; the master's while the handle moves.
        same = self._same_readings
        for sensor, symbol, value, last, must_change, when in (
            (self.slave_sensor, "f_e", f_e, self._last_slave_force, self.controller.switched.in_contact,
             "in contact with the moving heart"),
            (self.master_sensor, "f_h", f_h, self._last_master_force,
             abs(master_speed) > self.config.stuck_min_speed_m_s, "while the handle moves"),
        ):
            if not (must_change and value == last):
                same[sensor.name] = 0
                continue
            same[sensor.name] += 1
            if same[sensor.name] >= self._stuck_cycles:  # type: ignore[operator]
                self._fault("sensor_stuck", sensor.name, f"{symbol} has read exactly {value!r} N for "
                            f"{same[sensor.name]} checks {when}", t_s, cycle)

    def _diagnose_steps(self, t_s: float, cycle: int, f_h: float, f_e: float) -> None:
        # the first cycle, and a reading after a non-finite one, have nothing finite to compare with
        for sensor, value, last in ((self.slave_sensor, f_e, self._last_slave_force), (self.master_sensor, f_h, self._last_master_force)):
            if math.isfinite(value) and math.isfinite(last) and abs(value - last) > self._max_force_step_n:
                self._fault("sensor_jump", sensor.name, f"force went from {last:.3f} N to {value:.3f} N in one cycle "
                            f"(limit {self._max_force_step_n:g} N)", t_s, cycle)

    def _check_can(self, t_s: float, now: float, cycle: int) -> None:
        cfg = self.config
        for name, device, link in self._can_devices:
            counters = device.counters
            bad = counters.get("rx_corrupted", 0) + counters.get("rx_rejected", 0)
            if bad != self._bad_frames_seen[name]:
                self._fault("frames_rejected", name, f"{bad - self._bad_frames_seen[name]} frame(s) failed the CRC or "
                                                     f"did not decode ({bad} so far)", t_s, cycle)
                self._bad_frames_seen[name] = bad
            lost = counters.get("rx_missing", 0) + counters.get("rx_repeated", 0)
            if lost != self._lost_frames_seen[name]:
                times = self._lost_frame_times
                times.extend([t_s] * (lost - self._lost_frames_seen[name]))
                self._lost_frames_seen[name] = lost
                while times and times[0] < t_s - cfg.lost_frames_window_s:
                    times.popleft()
                if len(times) > cfg.lost_frames_limit:
                    self._fault("frames_lost", name, f"{len(times)} frames lost or repeated in the last "
                                f"{1e3 * cfg.lost_frames_window_s:g} ms (limit {cfg.lost_frames_limit})", t_s, cycle)
            tx_errors = counters.get("tx_error", 0)
            if tx_errors != self._tx_errors_seen[name]:
                self._fault("bus_error", name, f"the interface refused {tx_errors - self._tx_errors_seen[name]} frame(s)",
                            t_s, cycle)
                self._tx_errors_seen[name] = tx_errors
            heard_s = link.heartbeat_rx_s if link.heartbeat_rx_s is not None else link.activated_s
            if heard_s is not None and now - heard_s > cfg.node_silent_s:
                self._fault("node_silent", name, f"no heartbeat from node {link.node_id} since {heard_s:.4f} s", t_s, cycle)
        if self._can_master is not None:
            for bus, errors in self._can_master.errors.items():
                if errors:
                    self._fault("bus_error", f"bus {bus}", f"{errors} SYNC frame(s) refused by the interface", t_s, cycle)

    def after_update(self, t_s: float, cycle: int) -> None:
        """After the controller: the switched axis's reference velocities (clamped at their limit) and
        accelerations, and how long each PID has been at its output limit."""
        switched = self.controller.switched
        master_model, slave_model = switched.master, switched.slave
        if not (self._master_lo <= master_model.position_m <= self._master_hi
                and self._workspace_lo <= slave_model.position_m <= self._workspace_hi):
            self._hold_in_workspace(master_model, self._master_lo, self._master_hi)
            self._hold_in_workspace(slave_model, self._workspace_lo, self._workspace_hi)
        v_m, v_s = master_model.velocity_m_s, slave_model.velocity_m_s
        v_max = self._max_velocity
        if not (-v_max <= v_m <= v_max and -v_max <= v_s <= v_max):
            for role, model, robot in (("master", switched.master, self.master), ("slave", switched.slave, self.slave)):
                v = model.velocity_m_s
                if not -v_max <= v <= v_max:
                    self._fault("reference_velocity", robot.name, f"{role} reference velocity {v:.4f} m/s beyond "
                                f"{v_max:g} m/s (clamped)", t_s, cycle)
                    model.velocity_m_s = v_max if v > 0 else -v_max
            v_m, v_s = switched.master.velocity_m_s, switched.slave.velocity_m_s
        dv_max = self._max_velocity_change
        dv_m, dv_s = v_m - self._last_master_velocity, v_s - self._last_slave_velocity
        if not (-dv_max <= dv_m <= dv_max and -dv_max <= dv_s <= dv_max) and cycle > 0:
            for role, dv, robot in (("master", dv_m, self.master), ("slave", dv_s, self.slave)):
                if not -dv_max <= dv <= dv_max:
                    self._fault("reference_acceleration", robot.name, f"{role} reference acceleration {dv / self.period_s:.1f} "
                                f"m/s^2 beyond {self.config.max_reference_acceleration_m_s2:g} m/s^2", t_s, cycle)
        self._last_master_velocity, self._last_slave_velocity = v_m, v_s
        pid_m, pid_s = self._pids
        if pid_m.saturated or pid_s.saturated or self._master_saturated or self._slave_saturated:
            self._master_saturated = self._master_saturated + 1 if pid_m.saturated else 0
            self._slave_saturated = self._slave_saturated + 1 if pid_s.saturated else 0
            for role, count, robot in (("master", self._master_saturated, self.master),
                                       ("slave", self._slave_saturated, self.slave)):
                if count >= self._effort_cycles:
                    self._fault("effort_saturated", robot.name, f"the {role} PID has been at its output limit for "
                                f"{1e3 * count * self.period_s:.1f} ms", t_s, cycle)

    def _hold_in_workspace(self, model: Any, lo: float, hi: float) -> None:
        """A reference never leaves its robot's workspace: at the edge it stops (a limit, not a fault)."""
        x = model.position_m
        if x > hi or x < lo:
            model.position_m = hi if x > hi else lo
            if (model.velocity_m_s > 0.0) == (x > hi):
                model.velocity_m_s = 0.0

    # -- reaction -----------------------------------------------------------------------------
    def _fault(self, kind: str, device: str, message: str, t_s: float, cycle: int) -> None:
        key = (kind, device)
        if key in self._logged:
            return
        self._logged.add(key)
        self.faults.append(SafetyFault(kind, device, message, t_s, cycle))
        if self.state is SafetyState.OK:
            self._latch(t_s)

    def _latch(self, t_s: float) -> None:
        switched = self.controller.switched
        self._hold_master_m, self._hold_slave_m = self.controller.reference_positions()
        in_contact = switched.in_contact
        self.state = SafetyState.RETREAT if in_contact else SafetyState.HOLD
        self._retreat_from_m = self._hold_slave_m[0]
        self._retreat_start_s = t_s

    def references(self, t_s: float) -> tuple[list[float], list[float]]:
        """The references the robots track while tripped: (master per axis, slave per axis)."""
        slave = list(self._hold_slave_m)
        if self.state is SafetyState.RETREAT:
            progress = (t_s - self._retreat_start_s) / self.config.retreat_time_s
            # the heart lies on the positive side of the slave along the switched axis: away is negative
            slave[0] = self._retreat_from_m - self.config.retreat_distance_m * minimum_jerk(progress)
        return list(self._hold_master_m), slave

    def zero_effort(self) -> tuple[bool, bool]:
        """Whether the master, the slave, has an unusable state and gets zero effort."""
        return self.master.name in self._unusable, self.slave.name in self._unusable

    def reset(self) -> None:
        """The operator's reset: clear the latch (the fault log stays) and resume teleoperation from here."""
        self.state = SafetyState.OK
        self._logged.clear()
        self._reset_watch()
        self._device_faults_seen = {name: d.fault_count for name, d in self._devices.items()}
        self._lost_frame_times.clear()
        self.controller.resume()


def report(state: str, faults: list[SafetyFault], injected: list[Any], period_s: float,
           force_limit_n: float | None) -> dict[str, Any]:
    """What ``metrics.json`` gains from the supervisor: its final state, every fault it logged,
    the force limit, and for each injected fault (``drivers.faults.FaultSpec``) when and as what
    it was detected: the first fault logged at or after the injection, on whatever device (the
    supervisor reacts to the first sign, which may be a consequence seen elsewhere first)."""
    detections = []
    for spec in injected:
        match = next((f for f in faults if f.time_s >= spec.at_s - 1e-9), None)
        first_cycle = math.ceil(spec.at_s / period_s - 1e-9)
        detections.append({
            "kind": spec.kind, "device": spec.device, "injected_s": spec.at_s,
            "detected_as": match.kind if match else None,
            "detected_on": match.device if match else None,
            "detected_s": match.time_s if match else None,
            "latency_s": match.time_s - spec.at_s if match else None,
            "latency_cycles": match.cycle - first_cycle if match else None,
        })
    return {
        "safety_state": state,
        "force_limit_n": force_limit_n,
        "faults": [{"kind": f.kind, "device": f.device, "time_s": f.time_s, "cycle": f.cycle, "message": f.message}
                   for f in faults],
        "injected_faults": detections,
    }
