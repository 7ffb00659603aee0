"""Simulated Quanser 2-DOF planar robot (backend ``sim.quanser``), the slave of the experiments.

The paper gives no model. The Quanser 2 DOF Planar Robot is a five-bar linkage driven by two DC
motors through harmonic drives, with its end effector in the horizontal x-y plane. Near the
centre of its workspace, where the experiments drew their 3 cm line, the Jacobian is close to
constant, so each Cartesian axis is modelled as a rigid equivalent mass with viscous friction,
driven by the end-effector force the motors produce, behind a first-order current loop:

    x/F (s) = 1 / ( (tau s + 1) s (m s + b) )

Defaults, and the reasoning behind them. The arm is built from two Quanser SRV02 servos (high
gear, 70:1) driving a five-bar linkage with links of about 0.13 m:
- ``equivalent_mass_kg = 0.3``: the SRV02's equivalent load-side inertia, about 2e-3 kg m^2,
  reflected through the link (J / L^2, about 0.12 kg per motor), plus the links;
- ``viscous_friction_ns_per_m = 5``: the servo's back-EMF and viscous damping at the load,
  about 0.07 N m s/rad, reflected the same way;
- ``current_loop_time_constant_s = 0.5e-3``: a typical PWM amplifier current-loop bandwidth of
  about 300 Hz;
- ``force_limit_n = 20`` per axis at the end effector, and a 0.2 x 0.2 m workspace.
A check: with these, the experiments' slave PD (Kp 1000, Kd 20) is a well-tuned loop, natural
frequency 58 rad/s and damping ratio 0.72, which is how one would have chosen those gains.
All are YAML parameters; with the experiments' PID gains (Kp 1000, Ki 0, Kd 20) the closed loop
is stable at 1 kHz with these values (``teleop validate`` checks the pole radius).
"""

from __future__ import annotations

from typing import ClassVar

from mypy_extensions import mypyc_attr

from sim_backends.config import QuanserConfig  # noqa: F401 - re-exported: the backend's own configuration
from sim_backends.robot import SimRobot, SimRobotConfig  # noqa: F401 - re-exported, as before


@mypyc_attr(allow_interpreted_subclasses=True)  # compiled; other packages may subclass it
class SimQuanserPlanar(SimRobot):
    Config: ClassVar[type[QuanserConfig]] = QuanserConfig
    ALL_AXES: tuple[str, ...] = ("x", "y")
    effort_unit = "N"

    @classmethod
    def effort_limit(cls, config: QuanserConfig) -> float:  # type: ignore[override]
        return config.force_limit_n

    @classmethod
    def nominal_transfer_function(cls, config: object, axis: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """x/F as (numerator, denominator): (tau s + 1) s (m s + b) = tau m s^3 + (tau b + m) s^2 + b s."""
        cfg: QuanserConfig = config  # type: ignore[assignment]
        tau, m, b = cfg.current_loop_time_constant_s, cfg.equivalent_mass_kg, cfg.viscous_friction_ns_per_m
        return (1.0,), (tau * m, tau * b + m, b, 0.0)
