"""Direct force reflection: the baseline without motion compensation (the paper's Sec. 5.2).

The user study compares the switched-impedance scheme with "simple direct-force-reflection
haptic teleoperation": the slave follows the master's position and the operator feels the
tissue's force. Per axis, with the same scaling as the switched scheme (positions by ``k_f``,
forces by ``1 / k_f``, so that in equilibrium the slave presses with ``k_f f_h``, as it does there):

    master:  m xr_m'' + c xr_m' + k xr_m = f_h - f_e / k_f     (the admittance the master renders)
    slave:   xr_s = k_f xr_m

The slave follows the master's reference, which the master tracks to within its PID's error;
the operator's hand therefore moves with everything the tissue does, the heartbeat included, and
must compensate it by hand. Contact is still detected, for the record and the supervisor, but
nothing switches.

``ForceReflectionAxis`` is a ``teleop.channel.Channel``, so either scheme runs in the same cycle:
it keeps the Channel's defaults for contact (recorded only: nothing switches) and the ramp (none).
"""

from __future__ import annotations

from teleop.channel import Channel
from teleop.impedance import Impedance, ReferenceModel


class ForceReflectionAxis(Channel):
    """Master admittance driven by ``f_h - f_e / k_f``; slave reference ``k_f`` times the master's."""

    def __init__(self, master_admittance: Impedance, force_scale: float, dt_s: float,
                 force_limit_n: float | None = None) -> None:
        # The slave's "model" is the scaled master reference; a ReferenceModel holds it so that the
        # controller can limit and park it as it does any channel's.
        super().__init__(ReferenceModel(master_admittance, dt_s), ReferenceModel(master_admittance, dt_s),
                         force_scale, force_limit_n)

    def step(self, hand_force_n: float, tissue_force_n: float) -> tuple[float, float]:
        kf = self.force_scale
        # k_f f_h, capped as in the switched scheme (for the record: here the slave presses through
        # the position loop, and the supervisor's tissue-force limit is what bounds it)
        self.capped_force(hand_force_n)
        xr_m = self.master.step(hand_force_n - tissue_force_n / kf)
        slave = self.slave
        xr_s = slave.position_m = kf * xr_m
        slave.velocity_m_s = kf * self.master.velocity_m_s
        return xr_m, xr_s
