"""Simulated 6-axis force/torque sensors: JR3 50M31 (``sim.jr3``) and ATI Gamma (``sim.ati_gamma``).

What the sensor reports, per axis, each sample (the order is the signal chain's):

1. the true wrench through the sensor: the external wrench on the tool beyond it plus the tool's
   weight and inertia, ``F_ext + m_tool (g - a)`` (so a tool on an accelerating robot registers
   ``-m_tool a`` out of contact, as the paper notes); torques are zero (point loads at the origin);
2. the on-board digital low-pass filter (Butterworth, ``filter_order``, ``filter_cutoff_hz``; both
   vendors offer selectable on-board filters; ``null`` disables it);
3. bias (the unloaded offset, removed by ``tare``) and zero-mean Gaussian noise, white at the
   sample rate, of the configured variance: the paper corrupts "the calculated force signals" with
   variance 0.005 N^2, so the variance configured is the variance delivered;
4. saturation at the rated range (``health().counters['saturated']`` counts samples clipped);
5. quantization at the output resolution (one count).

Samples are taken every ``1 / sample_rate_hz`` on the world's physics steps and held between.
Injected sensor faults (``drivers.faults``: freeze, saturate, nan, bias_jump; the run's ``faults:``
list, passed in ``resources["faults"]``) act on the readings, after the signal chain.

Defaults are the vendors' published figures for the named calibration, rounded: check your
unit's calibration sheet and override in YAML.

Speed: the force channels along the axes the robot moves on are computed sample by sample. The
others (the torques, and forces across the robot's axes) see a constant true value, so the
filter leaves them at that value exactly, and their noisy, clipped, quantized outputs are computed
ahead in vectorized blocks. The result is the same sample for sample. The per-sample path lives
in ``_SampleChain``, one small class with ``__slots__`` for both vendors' sensors, whose
``physics_step`` is generated per sensor as straight-line arithmetic with the filter
coefficients, limits and resolutions written in (``_compile_physics_step``).
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator
from scipy import signal

from drivers import DeviceState, ForceSensor, Wrench
from drivers.types import WRENCH_AXES
from sim_backends.plant import _literal
from sim_backends.world import WORLD_AXES, world_from

Six = tuple[float, float, float, float, float, float]
_BLOCK = 4096
_floor = math.floor
_new_wrench = tuple.__new__  # Wrench from a 7-item sequence without the NamedTuple's Python-level __new__
_ACTIVE = DeviceState.ACTIVE


class ForceSensorConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    mounted_on: str = Field(description="the robot whose tool this sensor carries")
    tool_mass_kg: float = Field(0.01, ge=0.0, description="mass beyond the sensor (tool, handle)")
    sample_rate_hz: float = Field(gt=0.0)
    filter_cutoff_hz: float | None = Field(500.0, gt=0.0)
    filter_order: int = Field(2, ge=1, le=8)
    noise_variance_n2: float | None = Field(None, ge=0.0, description="null: the world's noise.variance_n2")
    torque_noise_variance_nm2: float | None = Field(None, ge=0.0, description="null: the world's noise.torque_variance_nm2")
    bias: Six = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    rated_range: Six
    resolution: Six

    @field_validator("rated_range", "resolution")
    @classmethod
    def _positive(cls, value: Six) -> Six:
        if any(v <= 0.0 for v in value):
            raise ValueError("every axis must be > 0")
        return value

    @model_validator(mode="after")
    def _filter_below_nyquist(self) -> ForceSensorConfig:
        if self.filter_cutoff_hz is not None and self.filter_cutoff_hz >= self.sample_rate_hz / 2:
            raise ValueError(f"filter_cutoff_hz ({self.filter_cutoff_hz:g} Hz) must be below half of sample_rate_hz "
                             f"({self.sample_rate_hz / 2:g} Hz): a digital filter cannot cut off above Nyquist")
        return self


class JR3Config(ForceSensorConfig):
    """JR3 50M31 (the -I25 load rating): +-111 N in x and y, +-222 N in z, +-2.8 N·m; the DSP
    receiver samples at 8 kHz and reports full scale as 16384 counts; filter 1 of its cascade of
    on-board low-pass filters is at 500 Hz (the next ones at 125, 31.25, 7.8 Hz)."""

    sample_rate_hz: float = Field(8000.0, gt=0.0)
    rated_range: Six = (111.0, 111.0, 222.0, 2.8, 2.8, 2.8)
    resolution: Six = (111.0 / 16384, 111.0 / 16384, 222.0 / 16384, 2.8 / 16384, 2.8 / 16384, 2.8 / 16384)


class ATIGammaConfig(ForceSensorConfig):
    """ATI Gamma, SI-32-2.5 calibration: +-32 N in x and y, +-100 N in z, +-2.5 N·m; resolution
    1/160 N, 1/80 N, 1/2000 N·m (x, y torque) and 1/4000 N·m (z torque); the Net F/T box streams
    at up to 7 kHz and filters on board."""

    sample_rate_hz: float = Field(7000.0, gt=0.0)
    rated_range: Six = (32.0, 32.0, 100.0, 2.5, 2.5, 2.5)
    resolution: Six = (1 / 160, 1 / 160, 1 / 80, 1 / 2000, 1 / 2000, 1 / 4000)


class _DrivenChannel(NamedTuple):
    """What the per-sample path needs for one driven force channel, gathered once (the generated
    ``physics_step`` has the numbers written in and the objects in its closure)."""

    index: int  # fx, fy, fz: 0, 1, 2
    plant: Any  # the robot axis along it (its acceleration loads the tool's mass)
    weight_n: float
    mass_kg: float
    bias: float
    limit: float
    resolution: float
    #: the on-board filter, per second-order section (b0, b1, b2, a1, a2, [z0, z1]) with a0 = 1 and
    #: the section's state, updated in place
    stages: list[tuple[float, float, float, float, float, list[float]]]
    #: this channel's noise for each row of the current block (refilled in place)
    noise: list[float]


class _SampleChain:
    """The sample grid and the per-sample signal chain of one sensor; the world's physics listener.

    The blocks are filled by the sensor (``SimForceSensor._refill_blocks``): per undriven channel,
    its final output for each row (``undriven_blocks``, a list per channel rather than a list per
    row: a block of rows was 4096 more lists and a float per row for every slot the sample
    overwrites, whose allocation and freeing cost more than the sampling between refills); per
    row, how many undriven channels saturated; per driven channel, its noise.

    ``physics_step(t_s, on_grid=True)`` takes a sample into ``latest`` if one is due at ``t_s``;
    with ``on_grid=False`` it takes one now and leaves the sample grid alone (configure and tare do
    that). It is an instance attribute, generated for this sensor's channels (``_compile_physics_step``)
    and bound to the chain, as ``LinearAxis.step`` is.
    """

    __slots__ = ("channels", "undriven", "external", "offset", "block_row", "undriven_blocks", "saturated_ahead",
                 "refill", "count",
                 "t0_s", "period_s", "samples_taken", "next_sample_s", "tolerance_s", "next_due_s", "latest",
                 "physics_step")

    def __init__(self, channels: list[_DrivenChannel], undriven: list[int], external: list[float], refill: Any,
                 count: Any, t0_s: float, period_s: float, tolerance_s: float, every_physics_step: bool = False) -> None:
        self.channels = channels
        self.undriven = undriven  # fx..tz indices of the channels computed ahead
        self.external = external  # the world-frame force on the tool; the world updates it in place
        self.offset = [0.0] * 6  # subtracted after quantization: what tare() removed
        self.block_row = _BLOCK
        self.undriven_blocks: list[list[float]] = [[] for _ in undriven]  # refilled in place
        self.saturated_ahead: list[int] = []
        self.refill = refill
        self.count = count
        # Sample k is due at t0 + k * period, computed from k so that rounding never accumulates.
        # (t0, period and tolerance are written into physics_step as constants: set here only.)
        # every_physics_step: the grid is the world's physics grid from its start, so every on-grid
        # call is due; physics_step then skips the comparison and leaves this bookkeeping alone.
        self.t0_s = t0_s
        self.period_s = period_s
        self.samples_taken = 0
        self.next_sample_s = t0_s + period_s
        self.tolerance_s = tolerance_s
        self.next_due_s = self.next_sample_s - tolerance_s  # the comparison physics_step makes
        self.latest = Wrench(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self.physics_step: Callable[..., None] = _compile_physics_step(
            channels, dict(zip(undriven, self.undriven_blocks)), external, t0_s, period_s, tolerance_s,
            every_physics_step).__get__(self)


def _constant(value: float) -> str:
    """Source for exactly ``value``, in parentheses if negative so that ``x - (-c) * y`` reads as meant."""
    text = _literal(value)
    return f"({text})" if text.startswith("-") else text


def _compile_physics_step(channels: list[_DrivenChannel], undriven_blocks: dict[int, list[float]], external: list[float],
                          t0_s: float, period_s: float, tolerance_s: float, every_physics_step: bool) -> Callable[..., None]:
    """Generate ``physics_step(self, t_s, on_grid=True)`` for one sensor: its driven channels written out.

    The loops over channels and filter sections, and the tuple unpacking that feeds them, cost
    more than the arithmetic (as for the plants, ``sim_backends.plant._compile_step``). Written
    out with the constants in (``repr`` of every float, so the same values exactly) and the
    operations in the same order as the chain describes them, the samples are the same bit for
    bit. The objects a sample reads (plants, filter states, noise, the undriven outputs, the
    external force) are the generated function's closure: the same lists, updated in place by the
    world, ``tare`` and ``SimForceSensor._refill_blocks``.
    """
    c = _constant
    names: list[str] = ["external"]
    objects: list[Any] = [external]
    lines = [] if every_physics_step else [
        "    if on_grid:",
        "        if t_s < self.next_due_s:",
        "            return",
        "        taken = self.samples_taken = self.samples_taken + 1",
        f"        next_s = self.next_sample_s = {c(t0_s)} + (taken + 1) * {c(period_s)}",
        f"        self.next_due_s = next_s - {c(tolerance_s)}",
    ]
    lines += [
        "    row = self.block_row",
        f"    if row >= {_BLOCK}:",
        "        self.refill()",
        "        row = 0",
        "    self.block_row = row + 1",
        "    saturated = self.saturated_ahead[row]",
        "    if saturated:",
        '        self.count("saturated", saturated)',
        "    offset = self.offset",
    ]
    for n, ch in enumerate(channels):
        i = ch.index
        names += [f"plant{n}", f"noise{n}"]
        objects += [ch.plant, ch.noise]
        # Terms that add a zero are left out (no tool weight, a massless tool, no bias: the paper's
        # simulation): ``x + 0.0`` and ``x - 0.0 * a`` differ from ``x`` at most in the sign of a zero
        # (a finite ``a``: the plant's acceleration is, its effort being finite and bounded), and the
        # sign of a zero changes no comparison and no quantized output (``floor(+-0.0 / r + 0.5)``
        # is 0 either way), so the samples stay bit-identical; the filter state may hold -0.0 for 0.0.
        truth = f"external[{i}]"
        if ch.weight_n != 0.0:
            truth += f" + {c(ch.weight_n)}"
        if ch.mass_kg != 0.0:
            truth += f" - {c(ch.mass_kg)} * plant{n}.acceleration_m_s2"
        lines += [
            f"    # {WRENCH_AXES[i]}: true force through the sensor: external + tool weight - tool inertia",
            f"    value = {truth}",
        ]
        for s, (b0, b1, b2, a1, a2, z) in enumerate(ch.stages):
            state = f"z{n}_{s}"
            names.append(state)
            objects.append(z)
            lines += [
                "    # on-board filter, second-order section: transposed direct form II" if s == 0 else "    # next section",
                f"    out = {c(b0)} * value + {state}[0]",
                f"    {state}[0] = {c(b1)} * value - {c(a1)} * out + {state}[1]",
                f"    {state}[1] = {c(b2)} * value - {c(a2)} * out",
                "    value = out",
            ]
        lines += [
            f"    raw = value + {c(ch.bias)} + noise{n}[row]" if ch.bias != 0.0 else f"    raw = value + noise{n}[row]",
            f"    if raw > {c(ch.limit)} or raw < {c(-ch.limit)}:",
            '        self.count("saturated")',
            f"        raw = {c(ch.limit)} if raw > 0 else {c(-ch.limit)}",
            f"    {WRENCH_AXES[i]} = _floor(raw / {c(ch.resolution)} + 0.5) * {c(ch.resolution)} - offset[{i}]",
        ]
    fields = []
    for i, axis in enumerate(WRENCH_AXES):
        if i in undriven_blocks:
            names.append(f"{axis}_block")
            objects.append(undriven_blocks[i])
            fields.append(f"{axis}_block[row]")
        else:
            fields.append(axis)
    lines.append(f"    self.latest = _new_wrench(Wrench, (t_s, {', '.join(fields)}))")
    source = "\n".join([f"def make({', '.join(names)}):", "  def physics_step(self, t_s, on_grid=True):",
                        *("  " + line for line in lines), "  return physics_step"])
    namespace: dict[str, Any] = {"_floor": _floor, "_new_wrench": _new_wrench, "Wrench": Wrench}
    axes = "".join(WRENCH_AXES[ch.index] for ch in channels) or "none"
    exec(compile(source, f"<force sensor physics_step, driven {axes}>", "exec"), namespace)  # noqa: S102 - our own source
    return namespace["make"](*objects)  # type: ignore[no-any-return]


class SimForceSensor(ForceSensor):
    Config = ForceSensorConfig

    def __init__(self, name: str, config: ForceSensorConfig, resources: dict[str, Any]) -> None:
        super().__init__(name)
        self.config = config
        self.world = world_from(resources, f"force sensor {name!r}")
        body = self.world.body(config.mounted_on, needed_by=f"force sensor {name!r}")
        self.rated_range = config.rated_range
        self.resolution = config.resolution
        self.sample_rate_hz = config.sample_rate_hz
        period_s = 1.0 / config.sample_rate_hz
        if period_s < self.world.physics_dt_s * (1 - 1e-9):
            raise ValueError(
                f"force sensor {name!r}: sample_rate_hz {config.sample_rate_hz} exceeds the world's physics rate "
                f"{self.world.config.physics_rate_hz}"
            )
        noise = self.world.config.noise
        force_var = noise.variance_n2 if config.noise_variance_n2 is None else config.noise_variance_n2
        torque_var = noise.torque_variance_nm2 if config.torque_noise_variance_nm2 is None else config.torque_noise_variance_nm2
        self._sigma = np.sqrt([force_var] * 3 + [torque_var] * 3)
        self._rng = np.random.default_rng([self.world.seed, zlib.crc32(name.encode())])
        g = self.world.gravity_m_s2
        m = config.tool_mass_kg
        # Channels whose true value can change: forces along the axes the robot moves on.
        self._driven = tuple(i for i in range(3) if body.world_axis_index[i] is not None)
        self._constant_truth = [m * g[i] if i < 3 else 0.0 for i in range(6)]
        self._sos = (
            signal.butter(config.filter_order, config.filter_cutoff_hz, fs=config.sample_rate_hz, output="sos")
            if config.filter_cutoff_hz is not None
            else None
        )
        self._undriven = [i for i in range(6) if i not in self._driven]
        sections = [] if self._sos is None else self._sos.tolist()
        # Filter state per driven channel starts at steady state for the resting truth.
        channels = [
            _DrivenChannel(i, body.plants[body.world_axis_index[i]], m * g[i], m, config.bias[i],  # type: ignore[index]
                           config.rated_range[i], config.resolution[i],
                           [(b0, b1, b2, a1, a2, z) for (b0, b1, b2, _, a1, a2), z in zip(sections, self._steady_state(m * g[i]))],
                           [])
            for i in self._driven
        ]
        # Sampling at the physics rate from the world's start, sample k is due at physics step k
        # (t0 = 0, the same period, k * period - tolerance < k * period = the step's time): every
        # physics step takes one, and the per-sample comparison can go.
        every_physics_step = period_s == self.world.physics_dt_s and self.world.time_s == 0.0
        self._chain = _SampleChain(channels, self._undriven, body.external_force_n, self._refill_blocks, self.count,
                                   self.world.time_s, period_s, 1e-9 * self.world.physics_dt_s, every_physics_step)
        self.world.add_physics_listener(self._chain)
        # Injected faults (drivers.faults, sensor kinds) act on the readings, after the signal chain.
        self._injected_faults = [f for f in resources.get("faults", {}).get(name, ()) if f.scope == "sensor"]
        self._frozen: Wrench | None = None
        if self._injected_faults:
            self._read_wrench = self._read_faulty  # type: ignore[method-assign]

    # -- signal chain -------------------------------------------------------------------------
    def _steady_state(self, value: float) -> list[list[float]]:
        if self._sos is None:
            return []
        return (signal.sosfilt_zi(self._sos) * value).tolist()  # type: ignore[no-any-return]

    def _refill_blocks(self) -> None:
        chain = self._chain
        noise = self._rng.standard_normal((_BLOCK, 6)) * self._sigma
        # Only the undriven channels are final here (the driven ones are computed per sample).
        undriven = self._undriven
        raw = (np.asarray(self._constant_truth) + np.asarray(self.config.bias))[undriven] + noise[:, undriven]
        limit = np.asarray(self.rated_range)[undriven]
        chain.saturated_ahead = (np.abs(raw) >= limit).sum(axis=1).tolist()  # driven channels are counted per sample
        outputs = self._clip_and_quantize(raw, undriven) - np.asarray(chain.offset)[undriven]
        for block, column in zip(chain.undriven_blocks, outputs.T):
            block[:] = column.tolist()
        for ch in chain.channels:
            ch.noise[:] = noise[:, ch.index].tolist()
        chain.block_row = 0

    def _clip_and_quantize(self, raw: np.ndarray, channels: list[int]) -> np.ndarray:
        limit = np.asarray(self.rated_range)[channels]
        res = np.asarray(self.resolution)[channels]
        return np.floor(np.clip(raw, -limit, limit) / res + 0.5) * res  # type: ignore[no-any-return]

    # -- ForceSensor ----------------------------------------------------------------------------
    def _on_configure(self) -> None:
        self._chain.physics_step(self.world.time_s, on_grid=False)

    def read_wrench(self) -> Wrench:
        # ``ForceSensor.read_wrench`` with the state check and _read_wrench written in: one Python
        # call a read rather than two, twice a cycle. The check is the same (anything but ACTIVE
        # raises DeviceStateError); a sensor with injected faults reads through _read_faulty.
        if self._state is not _ACTIVE:
            self._require("read_wrench", _ACTIVE)
        if self._injected_faults:
            return self._read_faulty()
        return self._chain.latest

    def _read_wrench(self) -> Wrench:
        return self._chain.latest

    def _read_faulty(self) -> Wrench:
        """``_read_wrench`` with the injected faults that are active now applied (in the order listed)."""
        wrench = self._chain.latest
        t = self.world.time_s
        for fault in self._injected_faults:
            if not fault.active(t):
                if fault.kind == "freeze":
                    self._frozen = None
                continue
            if fault.kind == "freeze":  # a stuck converter: fresh samples, the same values
                if self._frozen is None:
                    self._frozen = wrench
                wrench = Wrench(wrench.timestamp_s, *self._frozen[1:])
            elif fault.kind == "nan":
                wrench = Wrench(wrench.timestamp_s, *([math.nan] * 6))
            elif fault.kind == "saturate":
                values = list(wrench[1:])
                for i in self._driven:
                    values[i] = math.copysign(self.rated_range[i], values[i] or 1.0)
                wrench = Wrench(wrench.timestamp_s, *values)
            elif fault.kind == "bias_jump":
                fx, fy, fz = (a + b for a, b in zip(wrench[1:4], fault.bias_n))
                wrench = Wrench(wrench.timestamp_s, fx, fy, fz, *wrench[4:])
        return wrench

    def _tare(self, samples: int) -> Wrench:
        """Average ``samples`` fresh samples at the present state and subtract that from now on."""
        chain = self._chain
        chain.offset = [0.0] * 6
        chain.block_row = _BLOCK  # precomputed outputs embed the old offset: draw afresh
        total = [0.0] * 6
        states = [stage[5] for ch in chain.channels for stage in ch.stages]
        saved = [z[:] for z in states]
        latest = chain.latest  # tare samples are not readings
        for _ in range(samples):
            for z, state in zip(states, saved):
                z[:] = state  # every tare sample sees the same filter state
            chain.physics_step(0.0, on_grid=False)
            total = [a + b for a, b in zip(total, chain.latest[1:])]
        for z, state in zip(states, saved):
            z[:] = state
        chain.latest = latest
        chain.offset = [v / samples for v in total]
        chain.block_row = _BLOCK
        return Wrench(self.world.time_s, *chain.offset)

    @property
    def channel_names(self) -> tuple[str, ...]:
        return WRENCH_AXES

    @property
    def driven_axes(self) -> tuple[str, ...]:
        return tuple(WORLD_AXES[i] for i in self._driven)


class SimJR3(SimForceSensor):
    Config = JR3Config


class SimATIGamma(SimForceSensor):
    Config = ATIGammaConfig
