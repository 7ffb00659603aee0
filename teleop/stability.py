"""Checks, before anything runs, that the discrete closed loops are stable at the configured rates.

A PID (rectangular integral, backward-difference derivative, as ``teleop.pid`` implements it)
closing a loop around a ZOH-discretized plant ``num/den`` has the characteristic polynomial

    den_d(z) * T z (z - 1) + num_d(z) * [Kp T z (z - 1) + Ki T^2 z^2 + Kd (z - 1)^2]

whose largest root modulus is the pole radius; the loop is stable when it is below 1. The
paper's gains on the PHANToM model give 15.2 at 1 kHz, 2.3 at 2 kHz, 1.23 at 5 kHz, just under 1
at 10 kHz (the project notes). ``lowest_stable_rate_hz`` searches upward for the rate at which the
radius drops below 1.

A PID configured with ``derivative: velocity`` (``teleop.pid.PID.step_rate``) takes its
derivative from the robot's measured velocity instead, ``y' = C A x`` on the plant's continuous
state (a plant of relative degree 2 or more, so that the velocity does not depend on this cycle's
effort): the same analysis with that second output.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from pydantic import BaseModel

from drivers.registry import get_backend
from sim_backends import lti

if TYPE_CHECKING:
    from teleop.config import ConfigIssue, PIDSpec, RunConfig


def pid_pole_radius(num: tuple[float, ...], den: tuple[float, ...], kp: float, ki: float, kd: float, rate_hz: float,
                    delay_cycles: int = 0, derivative: str = "error") -> float:
    """Largest modulus of the sampled closed loop's poles: the PID of ``teleop.pid`` on the ZOH plant.

    Computed as the eigenvalues of the closed loop's state matrix rather than the roots of its
    characteristic polynomial (the module docstring): the poles crowd near z = 1 at high rates
    (the double integrator, the slow integral pole), where polynomial roots lose about half their
    digits and would put a stable loop at a radius above 1. The states are the plant's ``x``, the
    integral up to the last cycle ``I`` and the last error ``e_prev``; per cycle, with ``e = -C x``:

        u = (Kp + Ki T + Kd / T) e + Ki I - (Kd / T) e_prev,  x <- A x + B u,  I <- I + T e,  e_prev <- e

    ``delay_cycles``: the measurement reaches the PID that many periods late (a bus whose answers
    come after the cycle's wait: ``teleop rig``), modelled as a delay line on the plant's output.

    ``derivative="velocity"``: ``Kd`` on the measured velocity (module docstring), delayed with the
    position; per cycle ``u = (Kp + Ki T) e + Ki I - Kd v`` with ``v = C A x``, and no ``e_prev``.
    """
    t = 1.0 / rate_hz
    if derivative == "velocity":
        ad, bd, outputs = delayed_output(*zoh_state_space(num, den, t, with_velocity=True), delay_cycles)
        return velocity_loop_pole_radius(ad, bd, outputs[:1], outputs[1:], t, kp, ki, kd)
    if derivative != "error":
        raise ValueError(f"derivative must be 'error' or 'velocity', got {derivative!r}")
    ad, bd, cd = delayed_output(*zoh_state_space(num, den, t), delay_cycles)
    return closed_loop_pole_radius(ad, bd, cd, t, kp, ki, kd)


def delayed_output(ad: np.ndarray, bd: np.ndarray, cd: np.ndarray, cycles: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The sampled plant with its outputs (the rows of ``cd``) ``cycles`` periods late: ``y_k = C x_(k-cycles)``."""
    if cycles < 0:
        raise ValueError(f"delay_cycles must be >= 0, got {cycles}")
    if cycles == 0:
        return ad, bd, cd
    n, outputs = ad.shape[0], cd.shape[0]
    size = n + outputs * cycles
    a = np.zeros((size, size))
    a[:n, :n] = ad
    a[n:n + outputs, :n] = cd  # the first delay stage takes this cycle's outputs
    for stage in range(1, cycles):
        start = n + outputs * stage
        a[start:start + outputs, start - outputs:start] = np.eye(outputs)
    b = np.zeros((size, 1))
    b[:n] = bd
    c = np.zeros((outputs, size))
    c[:, size - outputs:] = np.eye(outputs)
    return a, b, c


def zoh_state_space(num: tuple[float, ...], den: tuple[float, ...], dt_s: float,
                    with_velocity: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The plant ``num/den`` sampled with a zero-order hold every ``dt_s``: ``(A, B, C)``;
    ``with_velocity``: ``C`` has a second row, the output's rate ``C A`` (module docstring)."""
    a, b, c, _ = lti.tf2ss(np.asarray(num, float), np.asarray(den, float))
    ad, bd = lti.zoh(a, b, dt_s)
    if with_velocity:
        if abs(float((c @ b)[0, 0])) > 1e-12 * max(1.0, float(np.abs(c).max() * np.abs(b).max())):
            raise ValueError("derivative: velocity needs a plant of relative degree 2 or more (its velocity "
                             "would depend on this cycle's effort)")
        c = np.vstack([c, c @ a])
    return ad, bd, c


def closed_loop_pole_radius(ad: np.ndarray, bd: np.ndarray, cd: np.ndarray, t: float,
                            kp: float, ki: float, kd: float) -> float:
    """:func:`pid_pole_radius` on a plant already sampled (:func:`zoh_state_space`): a search
    over many gains at one rate samples it once."""
    n = ad.shape[0]
    error_gain = -(kp + ki * t + kd / t) * (bd @ cd)  # u's dependence on x through e = -C x
    if ki == 0.0:
        closed = np.block([[ad + error_gain, -(kd / t) * bd], [-cd, np.zeros((1, 1))]])
    else:
        closed = np.block([
            [ad + error_gain, ki * bd, -(kd / t) * bd],
            [-t * cd, np.ones((1, 1)), np.zeros((1, 1))],
            [-cd, np.zeros((1, 1)), np.zeros((1, 1))],
        ])
    assert closed.shape == (n + (1 if ki == 0.0 else 2),) * 2
    return float(np.max(np.abs(np.linalg.eigvals(closed))))


def velocity_loop_pole_radius(ad: np.ndarray, bd: np.ndarray, cd: np.ndarray, cv: np.ndarray, t: float,
                              kp: float, ki: float, kd: float) -> float:
    """:func:`pid_pole_radius` with ``derivative="velocity"``, on a plant already sampled, whose
    position and velocity outputs are ``cd`` and ``cv``."""
    n = ad.shape[0]
    state_gain = -(kp + ki * t) * (bd @ cd) - kd * (bd @ cv)  # u's dependence on x: e = -C x, v = C_v x
    if ki == 0.0:
        closed = ad + state_gain
    else:
        closed = np.block([[ad + state_gain, ki * bd], [-t * cd, np.ones((1, 1))]])
    assert closed.shape == (n + (0 if ki == 0.0 else 1),) * 2
    return float(np.max(np.abs(np.linalg.eigvals(closed))))


def lowest_stable_rate_hz(num: tuple[float, ...], den: tuple[float, ...], kp: float, ki: float, kd: float,
                          start_hz: float, limit_hz: float = 1e5, derivative: str = "error") -> float | None:
    """Smallest rate >= start_hz with pole radius < 1 (to 0.1%), or None up to ``limit_hz``."""
    rate = start_hz
    while pid_pole_radius(num, den, kp, ki, kd, rate, derivative=derivative) >= 1.0:
        if rate >= limit_hz:
            return None
        rate = min(rate * 1.25, limit_hz)
    if rate == start_hz:
        return rate
    low, high = rate / 1.25, rate
    while high - low > 1e-3 * high:
        mid = 0.5 * (low + high)
        if pid_pole_radius(num, den, kp, ki, kd, mid, derivative=derivative) < 1.0:
            high = mid
        else:
            low = mid
    return high


def contact_loop_roots(plant: tuple[tuple[float, ...], tuple[float, ...]], kp: float, ki: float, kd: float,
                       model: tuple[float, float, float], tissue: tuple[tuple[float, ...], tuple[float, ...]]) -> np.ndarray:
    """Roots (1/s) of the slave's contact loop, in continuous time: the contact reference model
    ``m xr'' + c xr' + k xr = -f_e`` (``model = (m, c, k)``), the slave's PID tracking ``xr`` on its
    plant ``x/u = num/den``, and the tissue's force per tool displacement ``f_e/x = num/den``.

    With ``C = n_C / d_C = (Kd s^2 + Kp s + Ki) / s`` (``(Kd s + Kp) / 1`` for a PD, whose ``s``
    would otherwise cancel into a spurious root at 0) the loop closes as
    ``Z_r(s) (d_C den_P + n_C num_P) den_F + num_F n_C num_P = 0``. Sampling, the sensor filter and
    the operator are left out: a loop unstable here is unstable in the run; one stable here with a
    good damping ratio is what the discrete loop needs to have a chance. For the design of a
    configuration, not a check ``validate`` makes.
    """
    num_p, den_p = (np.asarray(p, float) for p in plant)
    num_f, den_f = (np.asarray(p, float) for p in tissue)
    pid_num, pid_den = (np.array([kd, kp]), np.array([1.0])) if ki == 0.0 else (np.array([kd, kp, ki]), np.array([1.0, 0.0]))
    tracking = np.polyadd(np.polymul(pid_den, den_p), np.polymul(pid_num, num_p))
    characteristic = np.polyadd(np.polymul(np.polymul(np.asarray(model, float), tracking), den_f),
                                np.polymul(num_f, np.polymul(pid_num, num_p)))
    return np.roots(np.trim_zeros(characteristic, "f"))


def check_rates(run: RunConfig, world: BaseModel | None, devices: dict[str, BaseModel],
                simulated: dict[str, BaseModel] | None = None) -> list[ConfigIssue]:
    """Issues for a physics rate that is not a multiple of the control rate and for unstable PID loops.

    A robot's plant model comes from its backend, or, for a device whose backend has none (a CAN
    proxy knows no dynamics), from its ``simulated:`` section when it has one.
    """
    from teleop.config import ConfigIssue

    ctl = run.controller
    issues: list[ConfigIssue] = []
    if world is not None:
        physics = getattr(world, "physics_rate_hz", None)
        if physics is not None:
            ratio = physics / ctl.rate_hz
            if ratio < 1.0 - 1e-9 or abs(ratio - round(ratio)) > 1e-6:
                issues.append(ConfigIssue("world.physics_rate_hz", f"{physics} Hz is not a whole multiple of controller.rate_hz {ctl.rate_hz} Hz"))
    for role, spec in (("master", ctl.master), ("slave", ctl.slave)):
        device = getattr(ctl.roles, f"{role}_robot")
        issues += _check_pid(run, devices, simulated or {}, device, role, spec.pid, ctl.axis)
    return issues


def _check_pid(run: RunConfig, devices: dict[str, BaseModel], simulated: dict[str, BaseModel], device: str, role: str,
               pid: PIDSpec, axis: str) -> list[ConfigIssue]:
    from teleop.config import ConfigIssue

    section = run.devices[device]
    cls = get_backend(section.backend).load()
    model = cls.nominal_transfer_function(devices[device], axis)  # type: ignore[attr-defined]
    if model is None and section.simulated is not None and device in simulated:
        section = section.simulated
        cls = get_backend(section.backend).load()
        model = cls.nominal_transfer_function(simulated[device], axis)  # type: ignore[attr-defined]
    if model is None:
        return []
    num, den = model
    rate = run.controller.rate_hz
    radius = pid_pole_radius(num, den, pid.kp, pid.ki, pid.kd, rate, derivative=pid.derivative)
    if radius < 1.0:
        return []
    from teleop.config.checks import CONTROL_RATE_RANGE_HZ

    highest = CONTROL_RATE_RANGE_HZ[1]
    lowest = lowest_stable_rate_hz(num, den, pid.kp, pid.ki, pid.kd, rate, highest, pid.derivative)
    where = (f"the lowest stable rate is {lowest:.0f} Hz" if lowest else
             f"no control rate up to {highest:g} Hz makes these gains stable: change the gains")
    return [ConfigIssue(
        "controller.rate_hz",
        f"{rate:g} Hz makes the {role} loop unstable: PID (kp={pid.kp}, ki={pid.ki}, kd={pid.kd}, derivative "
        f"{pid.derivative}) on {device!r} "
        f"({section.backend}, axis {axis}) has discrete closed-loop pole radius {radius:.3f} (must be < 1); {where}",
    )]
