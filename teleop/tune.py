"""``teleop tune``: PID gains for a control rate, from each robot's nominal transfer function.

For each robot (master and slave) the gains are searched over a small family shaped for a plant
that acts as a mass near crossover: at a crossover frequency ``wc`` the PID's magnitude is set to
``1 / |P(j wc)|`` (the loop's gain is 1 there), its derivative zero at ``wc / rho`` (phase lead at
crossover) and, for a PID, its integral zero at ``q`` times that (``ki = kp wz q``). Every
candidate is judged on the *discrete* loop the controller runs (ZOH plant, ``teleop.pid``'s
rectangular integral and backward-difference derivative), and the one that tracks tightest (the
highest first gain crossover, the tracking bandwidth) among those meeting every margin wins:

* pole radius <= ``exp(-min_decay_per_s / rate)``: every closed-loop mode decays at least at
  ``min_decay_per_s`` (20 1/s: an error dies in 50 ms, a sixteenth of a heartbeat); a fixed radius
  would mean a faster decay at a higher rate;
* gain margin >= 6 dB at every phase crossover, both ways (the loop of a double integrator under
  PID is conditionally stable: less gain destabilizes it too): a factor 2 of plant gain error;
* phase margin >= 30 deg at every gain crossover (the PHANToM's resonance gives several): the
  textbook lower bound for an acceptable transient, and above what the hand-found 1 kHz gains of
  configs/vcan_mva.yaml have (26 deg, 3.8 dB).

The slave's contact loop (its contact model, its PID, its plant, the tissue, the force sensor's
filter) is checked in discrete time too (:func:`contact_loop`: its least damped mode must have a
damping ratio of at least ``contact_damping_ratio``, 0.05; configs/vcan_mva.yaml's, found by hand,
has 0.035. At 0.03 the Quanser's tuned contact loop at 2 kHz rang at 1000 rad/s, damping ratio
0.033, and its force MAE came to 0.200-0.214 N, at the paper's 0.20 N band; at 0.05 the tuned runs
of both models at 1, 2 and 5 kHz are 0.11-0.18 N: tests/test_tune.py), and
reported with :func:`teleop.stability.contact_loop_roots`'s continuous roots. Where no candidate
gains keep it so with the configured contact model, the lightest contact-model mass that some do
is searched (the stiffness and damping ratio kept: a lower natural frequency) and proposed.
"""

from __future__ import annotations

import functools
import math
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from scipy import signal
from scipy.linalg import expm

from drivers.registry import get_backend
from teleop.impedance import Impedance, derive
from teleop.stability import closed_loop_pole_radius, contact_loop_roots, zoh_state_space

TransferFunction = tuple[tuple[float, ...], tuple[float, ...]]


@dataclass(frozen=True)
class Margins:
    """What every tuned loop must have (the module docstring says why these values)."""

    min_decay_per_s: float = 20.0
    gain_margin_db: float = 6.0
    phase_margin_deg: float = 30.0
    contact_damping_ratio: float = 0.05

    def pole_radius_max(self, rate_hz: float) -> float:
        return math.exp(-self.min_decay_per_s / rate_hz)


MARGINS = Margins()

#: heaviest contact model proposed, as a multiple of the configured one's mass
_MASS_SEARCH_FACTOR = 1000.0


class TuneError(Exception):
    """A rate that no gains serve, or a configuration tune cannot work on; the message says why."""


@dataclass(frozen=True)
class LoopQuality:
    """A PID on a plant at a rate: its discrete closed loop's pole radius, margins and bandwidth."""

    kp: float
    ki: float
    kd: float
    pole_radius: float
    gain_margin_db: float
    phase_margin_deg: float
    bandwidth_rad_s: float  # the first gain crossover: the loop tracks below it

    def meets(self, margins: Margins, rate_hz: float) -> bool:
        return (self.pole_radius <= margins.pole_radius_max(rate_hz) and self.gain_margin_db >= margins.gain_margin_db
                and self.phase_margin_deg >= margins.phase_margin_deg and math.isfinite(self.bandwidth_rad_s))

    def describe(self) -> str:
        unstable = " (unstable: must be < 1)" if self.pole_radius >= 1.0 else ""
        return (f"kp={self.kp:g} ki={self.ki:g} kd={self.kd:g}: pole radius {self.pole_radius:.4f}{unstable}, gain margin "
                f"{self.gain_margin_db:.1f} dB, phase margin {self.phase_margin_deg:.1f} deg, bandwidth "
                f"{self.bandwidth_rad_s:.0f} rad/s")


class _DiscreteLoop:
    """A plant's ZOH frequency response at one rate, on a grid up to Nyquist, for many PIDs."""

    def __init__(self, plant: TransferFunction, rate_hz: float) -> None:
        self.plant, self.rate_hz = plant, rate_hz
        t = self.dt_s = 1.0 / rate_hz
        num_d, den_d, _ = signal.cont2discrete((np.asarray(plant[0], float), np.asarray(plant[1], float)), t, method="zoh")
        self.w_rad_s = np.logspace(-1.0, math.log10(0.999 * math.pi * rate_hz), 4000)
        z = np.exp(1j * self.w_rad_s * t)
        self._p = np.polyval(np.ravel(num_d), z) / np.polyval(den_d, z)
        self._ad, self._bd, self._cd = zoh_state_space(plant[0], plant[1], t)
        self._integral = t * z / (z - 1.0)  # rectangular integral, teleop.pid's
        self._derivative = (z - 1.0) / (t * z)  # backward difference

    def quality(self, kp: float, ki: float, kd: float, margins: Margins | None = None) -> LoopQuality:
        """The loop's quality; with ``margins``, the pole radius (the costly part) only if the
        margins are met (NaN otherwise: such gains are refused anyway)."""
        loop = self._p * (kp + ki * self._integral + kd * self._derivative)
        magnitude, phase_deg = np.abs(loop), np.degrees(np.angle(loop))
        gain_crossings = np.flatnonzero(np.diff(np.sign(magnitude - 1.0)) != 0)
        phase_crossings = np.flatnonzero((np.diff(np.sign(loop.imag)) != 0) & (loop.real[:-1] < 0))
        phase_margin = min((180.0 - abs(float(phase_deg[i])) for i in gain_crossings), default=math.inf)
        gain_margin = min((abs(20.0 * math.log10(float(magnitude[i]))) for i in phase_crossings), default=math.inf)
        bandwidth = float(self.w_rad_s[gain_crossings[0]]) if gain_crossings.size else math.nan
        met = margins is None or (gain_margin >= margins.gain_margin_db and phase_margin >= margins.phase_margin_deg)
        radius = self.pole_radius(kp, ki, kd) if met else math.nan
        return LoopQuality(kp, ki, kd, radius, gain_margin, phase_margin, bandwidth)

    def pole_radius(self, kp: float, ki: float, kd: float) -> float:
        """:func:`teleop.stability.pid_pole_radius`, the plant sampled once for every candidate."""
        return closed_loop_pole_radius(self._ad, self._bd, self._cd, self.dt_s, kp, ki, kd)


def _round(value: float, digits: int = 3) -> float:
    """``value`` to ``digits`` significant digits (gains a person can read and type)."""
    return 0.0 if value == 0.0 else float(f"{value:.{digits}g}")


def candidate_gains(plant: TransferFunction, rate_hz: float, integral: bool) -> list[tuple[float, float, float]]:
    """The searched family (module docstring), gains rounded to 3 significant digits."""
    candidates = []
    for wc in np.logspace(0.0, math.log10(0.5 * math.pi * rate_hz), 50):
        plant_gain = abs(np.polyval(plant[0], 1j * wc) / np.polyval(plant[1], 1j * wc))
        for rho in (1.5, 2.0, 3.0, 4.0, 6.0, 8.0):
            kd = 1.0 / (plant_gain * wc * math.sqrt(1.0 + 1.0 / rho**2))
            kp = kd * wc / rho
            for q in ((0.05, 0.1, 0.2, 0.3) if integral else (0.0,)):
                candidates.append((_round(kp), _round(kp * wc / rho * q), _round(kd)))
    return list(dict.fromkeys(candidates))


def feasible_gains(plant: TransferFunction, rate_hz: float, integral: bool, margins: Margins = MARGINS) -> list[LoopQuality]:
    """The candidates meeting every margin, tightest (highest bandwidth) first."""
    return list(_feasible_gains(tuple(map(float, plant[0])), tuple(map(float, plant[1])), rate_hz, integral, margins))


@functools.lru_cache(maxsize=16)  # a master and a slave on the same robot model: one search
def _feasible_gains(num: tuple[float, ...], den: tuple[float, ...], rate_hz: float, integral: bool,
                    margins: Margins) -> tuple[LoopQuality, ...]:
    plant = (num, den)
    loop = _DiscreteLoop(plant, rate_hz)
    good = []
    for kp, ki, kd in candidate_gains(plant, rate_hz, integral):
        quality = loop.quality(kp, ki, kd, margins)
        if quality.meets(margins, rate_hz):
            good.append(quality)
    return tuple(sorted(good, key=lambda q: (-q.bandwidth_rad_s, -q.phase_margin_deg)))


@dataclass(frozen=True)
class ContactLoop:
    """The slave's contact loop with one contact model and one PID."""

    model: Impedance
    pole_radius: float  # discrete
    least_damped_root: complex  # discrete, as s = ln(z) / T (1/s)
    damping_ratio: float  # of that root
    continuous_root: complex  # teleop.stability.contact_loop_roots's least damped (sampling left out)

    def describe(self) -> str:
        r, c = self.least_damped_root, self.continuous_root
        return (f"least damped root {r.real:.1f} {'+-' if r.imag else '+'} {abs(r.imag):.1f}j 1/s (damping ratio "
                f"{self.damping_ratio:.3f}, discrete pole radius {self.pole_radius:.4f}); continuous "
                f"(contact_loop_roots, no sampling): {c.real:.1f} +- {abs(c.imag):.1f}j 1/s")


class _ContactPlant:
    """Plant, tissue and sensor filter of the slave's contact loop, ZOH-sampled together: input the
    PID's effort, outputs the tool position and the measured force."""

    def __init__(self, plant: TransferFunction, tissue: TransferFunction, sensor: TransferFunction, rate_hz: float) -> None:
        num_p, den_p = (np.asarray(p, float) for p in plant)
        num_f, den_f = (np.asarray(p, float) for p in tissue)
        num_s, den_s = (np.asarray(p, float) for p in sensor)
        den = np.polymul(np.polymul(den_p, den_f), den_s)
        position = np.polymul(np.polymul(num_p, den_f), den_s)
        force = np.polymul(np.polymul(num_p, num_f), num_s)  # strictly proper: the plant's relative degree >= 2
        rows = np.vstack([np.pad(row, (den.size - row.size, 0)) for row in (position, force)])
        with warnings.catch_warnings():  # leading zeros of the padded rows
            warnings.simplefilter("ignore", signal.BadCoefficients)
            a, b, c, d = signal.tf2ss(rows, den)
        self.dt_s = 1.0 / rate_hz
        self.a, self.b, self.c, _, _ = signal.cont2discrete((a, b, c, d), self.dt_s, method="zoh")
        self.plant, self.tissue = plant, tissue

    def loop(self, kp: float, ki: float, kd: float, model: Impedance, with_continuous: bool = False) -> ContactLoop:
        """Per cycle, as teleop.controller: the model steps on ``-f`` (ZOH, exact), ``e = xr - x``,
        the PID's effort held until the next cycle. States: the sampled plant's, the model's
        position and velocity, the PID's integral (with ki > 0) and last error."""
        t = self.dt_s
        a_model, b_model = _model_zoh(model, t)
        n = self.a.shape[0]
        c_x, c_f = self.c[0], self.c[1]
        error_s = -b_model[0] * c_f - c_x  # e's dependence on the plant's state, through the model's step
        error_r = a_model[0]  # and on the model's
        gain = kp + ki * t + kd / t
        has_i = ki > 0.0
        size = n + 3 + (1 if has_i else 0)
        closed = np.zeros((size, size))
        closed[:n, :n] = self.a + gain * np.outer(self.b[:, 0], error_s)
        closed[:n, n:n + 2] = gain * np.outer(self.b[:, 0], error_r)
        closed[n:n + 2, :n] = -np.outer(b_model, c_f)
        closed[n:n + 2, n:n + 2] = a_model
        last = size - 1  # the last error
        closed[:n, last] = -(kd / t) * self.b[:, 0]
        closed[last, :n], closed[last, n:n + 2] = error_s, error_r
        if has_i:
            closed[:n, n + 2] = ki * self.b[:, 0]
            closed[n + 2, :n], closed[n + 2, n:n + 2], closed[n + 2, n + 2] = t * error_s, t * error_r, 1.0
        poles = np.linalg.eigvals(closed)
        poles = poles[np.abs(poles) > 1e-12]  # the exact zeros (a one-cycle delay) have no s-plane root
        roots = np.log(poles.astype(complex)) / t
        ratios = -roots.real / np.maximum(np.abs(roots), 1e-300)
        worst = int(np.argmin(ratios))
        continuous = complex("nan")
        if with_continuous:
            every = contact_loop_roots(self.plant, kp, ki, kd, (model.mass_kg, model.damping_ns_per_m,
                                                              model.stiffness_n_per_m), self.tissue)
            continuous = complex(every[int(np.argmax(every.real / np.maximum(np.abs(every), 1e-300)))])
        return ContactLoop(model, float(np.max(np.abs(poles))), complex(roots[worst]), float(ratios[worst]), continuous)


@functools.lru_cache(maxsize=64)
def _model_zoh(model: Impedance, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """A contact model's exact one-period step with its force held (as teleop.impedance steps it):
    the state matrix and the force's column."""
    m, c, k = model.mass_kg, model.damping_ns_per_m, model.stiffness_n_per_m
    e = expm(np.array([[0.0, dt_s, 0.0], [-k / m * dt_s, -c / m * dt_s, dt_s / m], [0.0, 0.0, 0.0]]))
    return e[:2, :2], e[:2, 2]


def _with_mass(spec: Any, mass_kg: float) -> Impedance:
    """A contact model (``ImpedanceSpec``) with another mass: its stiffness and damping ratio kept
    (a lower natural frequency)."""
    return derive(spec.stiffness_n_per_m, math.sqrt(spec.stiffness_n_per_m / mass_kg), spec.damping_ratio)


def _first_stable(contact: _ContactPlant, gains: list[LoopQuality], model: Impedance,
                  margins: Margins) -> tuple[LoopQuality, ContactLoop] | None:
    """The tightest gains whose contact loop with ``model`` is damped enough, and that loop."""
    for quality in gains:
        loop = contact.loop(quality.kp, quality.ki, quality.kd, model)
        if loop.damping_ratio >= margins.contact_damping_ratio:
            return quality, loop
    return None


@dataclass
class RoleTuning:
    role: str
    device: str
    backend: str
    configured: LoopQuality  # the configuration's own gains at the new rate
    chosen: LoopQuality
    candidates: int  # how many of the family met the margins
    contact: ContactLoop | None = None
    configured_contact: ContactLoop | None = None  # the chosen gains' loop with the configured model
    proposed_model: Impedance | None = None  # a heavier contact model, when the configured one is not served
    proposed_frequency_rad_s: float = math.nan  # its natural frequency, as written (stiffness, damping ratio kept)
    notes: list[str] = field(default_factory=list)


@dataclass
class Tuning:
    rate_hz: float
    margins: Margins
    roles: list[RoleTuning]

    def overlay(self) -> dict[str, Any]:
        """What a tuned configuration sets over its base."""
        controller: dict[str, Any] = {"rate_hz": _number(self.rate_hz)}
        for role in self.roles:
            q = role.chosen
            section: dict[str, Any] = {"pid": {"kp": q.kp, "ki": q.ki, "kd": q.kd}}
            if role.proposed_model is not None:
                section["contact"] = {"natural_frequency_rad_s": role.proposed_frequency_rad_s}
            controller[role.role] = section
        return {"controller": controller}

    def report(self) -> str:
        m = self.margins
        lines = [f"teleop tune at {self.rate_hz:g} Hz: margins pole radius <= {m.pole_radius_max(self.rate_hz):.4f} "
                 f"(every mode decays at >= {m.min_decay_per_s:g} 1/s), gain margin >= {m.gain_margin_db:g} dB, "
                 f"phase margin >= {m.phase_margin_deg:g} deg; contact loop damping ratio >= {m.contact_damping_ratio:g}"]
        for role in self.roles:
            lines.append(f"{role.role} ({role.device}, {role.backend}):")
            lines.append(f"  configured {role.configured.describe()}")
            lines.append(f"  chosen     {role.chosen.describe()}")
            lines.append(f"    the tightest tracking of the {role.candidates} candidate gains that meet the margins"
                         + (" and damp the contact loop" if role.contact is not None else ""))
            if role.configured_contact is not None and role.proposed_model is not None:
                model = role.configured_contact.model
                lines.append(f"  contact model {_describe_model(model)}: no candidate gains damp the contact loop "
                             f"(with the tightest gains: {role.configured_contact.describe()})")
                lines.append(f"  proposed contact model {_describe_model(role.proposed_model)}: the lightest that "
                             "some candidate gains damp (stiffness and damping ratio kept)")
            if role.contact is not None:
                lines.append(f"  contact loop with {_describe_model(role.contact.model)}: {role.contact.describe()}")
            lines += [f"  note: {note}" for note in role.notes]
        return "\n".join(lines)


def _describe_model(model: Impedance) -> str:
    return (f"{model.mass_kg:.4g} kg, {model.damping_ns_per_m:.3g} N s/m, {model.stiffness_n_per_m:g} N/m "
            f"(natural frequency {model.natural_frequency_rad_s:.4g} rad/s, damping ratio {model.damping_ratio:.3g})")


def _number(value: float) -> float | int:
    return int(value) if float(value).is_integer() else float(value)


def robot_model(loaded: Any, device: str, axis: str) -> tuple[TransferFunction, str] | None:
    """A robot's nominal transfer function and backend: its own, else its ``simulated:`` section's
    (as ``teleop.stability`` finds it)."""
    section = loaded.run.devices[device]
    model = get_backend(section.backend).load().nominal_transfer_function(loaded.devices[device], axis)
    if model is None and section.simulated is not None and device in loaded.simulated:
        section = section.simulated
        model = get_backend(section.backend).load().nominal_transfer_function(loaded.simulated[device], axis)
    return (model, section.backend) if model is not None else None


def _sensor_filter(loaded: Any, device: str) -> TransferFunction:
    """The force sensor's low-pass (an analog Butterworth of its order and cut-off), or none."""
    config = loaded.simulated.get(device) or loaded.devices.get(device)
    cutoff = getattr(config, "filter_cutoff_hz", None)
    if cutoff is None:
        return (1.0,), (1.0,)
    num, den = signal.butter(int(getattr(config, "filter_order", 2)), 2.0 * math.pi * cutoff, analog=True)
    return tuple(np.atleast_1d(num)), tuple(den)


def tune(loaded: Any, rate_hz: float, margins: Margins = MARGINS) -> Tuning:
    """Gains for ``rate_hz`` for the master and the slave of a validated configuration (module
    docstring); ``TuneError`` if no gains serve the rate."""
    ctl = loaded.run.controller
    roles = []
    for role in ("master", "slave"):
        device = getattr(ctl.roles, f"{role}_robot")
        spec = getattr(ctl, role)
        found = robot_model(loaded, device, ctl.axis)
        if found is None:
            raise TuneError(f"{role} robot {device!r}: its backend gives no nominal transfer function to tune on")
        plant, backend = found
        pid = spec.pid
        configured = _DiscreteLoop(plant, rate_hz).quality(pid.kp, pid.ki, pid.kd)
        gains = feasible_gains(plant, rate_hz, pid.ki > 0.0, margins)
        if not gains:
            raise TuneError(f"{rate_hz:g} Hz: no {'PID' if pid.ki > 0 else 'PD'} gains for the {role} robot {device!r} "
                            f"({backend}) meet the margins (pole radius <= {margins.pole_radius_max(rate_hz):.4f}, "
                            f"gain margin >= {margins.gain_margin_db:g} dB, phase margin >= {margins.phase_margin_deg:g} deg)")
        tuning = RoleTuning(role, device, backend, configured, gains[0], len(gains))
        tissue = getattr(loaded.world, "tissue", None) if loaded.world is not None else None
        if role == "slave" and tissue is not None and tissue.touched_by == device:
            _tune_contact(tuning, gains, _ContactPlant(plant, tissue.force_per_displacement(),
                                                       _sensor_filter(loaded, ctl.roles.slave_sensor), rate_hz),
                          spec.contact, margins, rate_hz)
        elif role == "slave":
            tuning.notes.append("no simulated tissue touched by this robot: the contact loop is not checked")
        roles.append(tuning)
    return Tuning(rate_hz, margins, roles)


def _tune_contact(tuning: RoleTuning, gains: list[LoopQuality], contact: _ContactPlant, spec: Any,
                  margins: Margins, rate_hz: float) -> None:
    """The tightest gains that damp the contact loop with the contact model ``spec``
    (``ImpedanceSpec``); a heavier contact model if none does."""
    model = spec.impedance()
    found = _first_stable(contact, gains, model, margins)
    if found is not None:
        tuning.chosen = found[0]
        tuning.contact = contact.loop(found[0].kp, found[0].ki, found[0].kd, model, with_continuous=True)
        return
    tuning.configured_contact = contact.loop(gains[0].kp, gains[0].ki, gains[0].kd, model, with_continuous=True)
    light, heavy = model.mass_kg, None
    while heavy is None:
        light_next = light * 1.25
        if light_next > _MASS_SEARCH_FACTOR * model.mass_kg:
            raise TuneError(f"{rate_hz:g} Hz: no gains meeting the margins damp the slave's contact loop (damping ratio "
                            f">= {margins.contact_damping_ratio:g}) with any contact-model mass up to "
                            f"{_MASS_SEARCH_FACTOR:g}x the configured {model.mass_kg:.4g} kg")
        if _first_stable(contact, gains, _with_mass(spec, light_next), margins) is not None:
            heavy = light_next
        else:
            light = light_next
    while heavy / light > 1.01:  # to 1%, geometrically
        middle = math.sqrt(light * heavy)
        if _first_stable(contact, gains, _with_mass(spec, middle), margins) is not None:
            heavy = middle
        else:
            light = middle
    # the natural frequency as written (4 digits), rounded down: a little heavier, never lighter
    wn = math.floor(math.sqrt(spec.stiffness_n_per_m / heavy) * 1e3) / 1e3
    proposed = derive(spec.stiffness_n_per_m, wn, spec.damping_ratio)
    found = _first_stable(contact, gains, proposed, margins)
    assert found is not None  # heavier than a served mass (the search's bracket)
    tuning.chosen = found[0]
    tuning.contact = contact.loop(found[0].kp, found[0].ki, found[0].kd, proposed, with_continuous=True)
    tuning.proposed_model, tuning.proposed_frequency_rad_s = proposed, wn
    tuning.notes.append(f"the configured contact model ({model.mass_kg:.4g} kg) is not served at {rate_hz:g} Hz: the "
                        f"tuned configuration uses the proposed {proposed.mass_kg:.4g} kg")


def tuned_yaml(tuning: Tuning, base: Path, target: Path, command: str) -> str:
    """A configuration that ``extends:`` ``base`` (its path relative to ``target``'s directory)
    with the tuned rate and gains."""
    relative = os.path.relpath(base.resolve(), target.resolve().parent)
    header = [f"# Written by `{command}`.", *(f"# {line}" for line in tuning.report().splitlines())]
    body = yaml.safe_dump({"extends": Path(relative).as_posix(), **tuning.overlay()}, sort_keys=False)
    return "\n".join(header) + "\n" + body


def overrides(overlay: dict[str, Any], prefix: str = "") -> list[str]:
    """``overlay`` as ``--set`` overrides (``PATH=VALUE``, the value as YAML)."""
    out = []
    for key, value in overlay.items():
        if isinstance(value, dict):
            out += overrides(value, f"{prefix}{key}.")
        else:
            out.append(f"{prefix}{key}={value!r}")
    return out
