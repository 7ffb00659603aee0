"""Heart tissue in contact with the tool: eq. (7), Kelvin-Voigt with mass, realized with a penalty contact.

Eq. (7) of the paper is ``f_e = m_e x~'' + c_e x~' + k_e x~`` with ``x~ = x_s - x_e``, the
tool's penetration past the undeformed heart surface, while touching. Evaluated literally in a
sampled loop it is not usable: ``m_e x_s''`` feeds the slave's own commanded acceleration back
through the force sensor into a reference model 62 times lighter than ``m_e`` (0.004 kg against
0.25 kg), a loop gain of 62 that no realistic sensor filter both tames and keeps accurate.

So the tissue is what eq. (7) describes physically: a surface layer of mass ``m_e`` tied to the
heart by ``k_e`` and ``c_e``, whose deformation ``d`` (relative to the undeformed surface, as in
eq. 7) obeys

    m_e d'' + c_e d' + k_e d = f_c

and the tool meets that layer through a stiff, damped, unilateral contact (a penalty contact):

    f_c = max(0, k_c (x_s - x_e - d) + c_c (v_s - v_e - d'))   while x_s > x_e + d, else 0

As ``k_c`` grows this tends to eq. (7) exactly (the layer then moves with the tool). With the
default ``k_c = 10 k_e`` the static stiffness is ``k_e k_c / (k_e + k_c)``, 9% below ``k_e``;
the README shows the replication is insensitive to it. The contact only ever pushes: when the
tool withdraws faster than the layer can follow, contact is lost and the layer relaxes back.

The layer is integrated with semi-implicit (symplectic) Euler at the physics rate: stable while
``sqrt((k_e + k_c) / m_e) dt < 2`` (0.0094 at 10 kHz with the defaults); the config validator checks it.
"""

from __future__ import annotations

from sim_backends.config import TissueConfig  # noqa: F401 - re-exported: the backend's own configuration


class Tissue:
    """The deformable layer and its contact with the tool, advanced one physics step at a time."""

    __slots__ = ("_k", "_c", "_inv_m", "_kc", "_cc", "deformation_m", "deformation_rate_m_s", "contact_force_n", "touching")

    def __init__(self, config: TissueConfig) -> None:
        self._k = config.stiffness_n_per_m
        self._c = config.damping_ns_per_m
        self._inv_m = 1.0 / config.mass_kg
        self._kc = config.contact_stiffness_n_per_m
        self._cc = config.contact_damping_ns_per_m
        self.deformation_m = 0.0
        self.deformation_rate_m_s = 0.0
        self.contact_force_n = 0.0  # force the tool applies to the tissue (>= 0): the paper's f_e
        self.touching = False

    def step(self, tool_m: float, tool_m_s: float, surface_m: float, surface_m_s: float, dt_s: float) -> float:
        """Advance ``dt_s`` given the tool and undeformed-surface kinematics; return the contact force."""
        d = self.deformation_m
        dv = self.deformation_rate_m_s
        gap = tool_m - surface_m - d  # > 0: the tool is inside the layer's surface
        force = 0.0
        if gap > 0.0:
            force = self._kc * gap + self._cc * (tool_m_s - surface_m_s - dv)
            if force < 0.0:
                force = 0.0  # the tool withdraws faster than the layer follows: tissue never pulls
        dv += dt_s * (force - self._c * dv - self._k * d) * self._inv_m
        self.deformation_rate_m_s = dv
        self.deformation_m = d + dt_s * dv
        self.contact_force_n = force
        self.touching = force > 0.0
        return force
