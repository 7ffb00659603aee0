"""The contract a control scheme's channel meets: one controlled axis, master and slave references.

A scheme (``teleop.schemes``) turns the forces of one axis into the two reference positions the
robots' PIDs track, and builds one ``Channel`` per controlled axis. The controller
(``teleop.controller``) calls every channel the same way each cycle and never asks which scheme
it is:

- ``step(f_h, f_e)``: one period of the scheme's law; returns (master, slave) reference positions.
  ``commanded_force_n`` is then ``k_f f_h`` after the cap (``capped_force``);
- ``set_contact(in_contact)``: what the contact detector says (a scheme may switch its models);
- ``update_ramp(gap_m)``: the gap between the heart surface and the slave, every cycle; a scheme
  with an impedance ramp raises its impedances there (the default: no ramp, nothing to do);
- ``master`` and ``slave``: the two ``ReferenceModel`` whose states are the references. The
  controller limits their velocities and positions after each step and parks them while the
  supervisor has the robots track its own references (``park``), so a scheme's law only has to
  keep its state in those two models;
- ``in_contact``, ``blend_weight`` (0..1, the ramp's progress toward the contact impedance; 0
  without a ramp), ``commanded_force_n``: read for the telemetry and the supervisor.

A base class rather than a Protocol, as ``sim_backends.world.PhysicsStepListener``: compiled,
the controller's calls are then direct (vtable) calls; a scheme from another package may still
subclass it interpreted.
"""

from __future__ import annotations

import math

from mypy_extensions import mypyc_attr

from teleop.impedance import ReferenceModel


@mypyc_attr(allow_interpreted_subclasses=True)  # compiled; a scheme in another package may subclass it
class Channel:
    """One controlled axis of a control scheme (see the module docstring for the contract)."""

    def __init__(self, master: ReferenceModel, slave: ReferenceModel, force_scale: float,
                 force_limit_n: float | None = None) -> None:
        self.master = master
        self.slave = slave
        #: k_f: the slave presses with k_f times the operator's force
        self.force_scale = force_scale
        #: cap on the force commanded into the tissue, |k_f f_h| (the safety limit; inf: none)
        self.force_limit_n = math.inf if force_limit_n is None else force_limit_n
        #: the force last commanded into the tissue, k_f f_h after the cap (N)
        self.commanded_force_n = 0.0
        self.in_contact = False
        #: the ramp's blend toward the contact impedance, 0..1 (0: no ramp, or not near the heart)
        self.blend_weight = 0.0

    def step(self, hand_force_n: float, tissue_force_n: float) -> tuple[float, float]:
        """One control period: the (master, slave) reference positions, m."""
        raise NotImplementedError(f"{type(self).__name__} does not implement step")

    def set_contact(self, in_contact: bool) -> None:
        """The contact detector's verdict. Default: recorded only (a scheme that does not switch)."""
        self.in_contact = in_contact

    def update_ramp(self, gap_m: float) -> None:
        """The gap between the heart surface and the slave, m, every cycle. Default: no ramp."""

    def capped_force(self, hand_force_n: float) -> float:
        """``k_f f_h`` capped at ``force_limit_n`` (kept as ``commanded_force_n``): what the slave may push with."""
        force = self.force_scale * hand_force_n
        cap = self.force_limit_n
        if force > cap:
            force = cap
        elif force < -cap:
            force = -cap
        self.commanded_force_n = force
        return force

    def park(self, master_m: float, slave_m: float) -> None:
        """Both models at rest at the given positions (the references the robots track while tripped)."""
        master, slave = self.master, self.slave
        master.position_m = master_m
        master.velocity_m_s = 0.0
        slave.position_m = slave_m
        slave.velocity_m_s = 0.0

    def rest(self) -> None:
        """Both models at rest where they are (teleoperation resumes after a safety reset)."""
        self.master.velocity_m_s = 0.0
        self.slave.velocity_m_s = 0.0
