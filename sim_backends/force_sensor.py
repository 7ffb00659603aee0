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
in ``_SampleChain``, one small class for both vendors' sensors, compiled with the rest of the
cycle (README, Speed).
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Callable
from typing import Any, ClassVar, Final

import numpy as np

from mypy_extensions import mypyc_attr

from drivers import ForceSensor, Wrench
from drivers.types import WRENCH_AXES
from sim_backends import lti
from sim_backends.config import (  # noqa: F401 - re-exported: the backend's own configuration
    ATIGammaConfig,
    ForceSensorConfig,
    JR3Config,
    Six,
)
from sim_backends.plant import LinearAxis
from sim_backends.world import WORLD_AXES, PhysicsStepListener, world_from

#: the noise is drawn from the generator in blocks of this many samples (the realization: a tare
#: discards the rest of the block it falls in) ...
_BLOCK: Final = 4096
#: ... and computed ahead in chunks of this many, a block's 64th at a time: a whole block's
#: refill cost milliseconds at once inside one control cycle (a missed deadline on the wall clock),
#: and an eighth of one still took a whole 1 kHz cycle's budget every 51 cycles (the p99 of the
#: lateness); the numbers drawn are the same whatever the chunk
_CHUNK: Final = 64
_new_wrench: Final = tuple.__new__  # Wrench from a 7-item sequence without the NamedTuple's Python-level __new__


class _FilterSection:
    """One second-order section of the on-board filter (``a0 = 1``), with its state: transposed
    direct form II."""

    def __init__(self, b0: float, b1: float, b2: float, a1: float, a2: float, z0: float, z1: float) -> None:
        self.b0, self.b1, self.b2, self.a1, self.a2 = b0, b1, b2, a1, a2
        self.z0, self.z1 = z0, z1


class _DrivenChannel:
    """What the per-sample path needs for one driven force channel, gathered once."""

    def __init__(self, index: int, plant: LinearAxis, weight_n: float, mass_kg: float, bias: float, limit: float,
                 resolution: float, stages: list[_FilterSection]) -> None:
        self.index = index  # fx, fy, fz: 0, 1, 2
        self.plant = plant  # the robot axis along it (its acceleration loads the tool's mass)
        self.weight_n = weight_n
        self.mass_kg = mass_kg
        self.bias = bias
        self.limit = limit
        self.resolution = resolution
        self.stages = stages
        #: this channel's noise for each row of the current block (refilled in place)
        self.noise: list[float] = []


class _SampleChain(PhysicsStepListener):
    """The sample grid and the per-sample signal chain of one sensor; the world's physics listener.

    The blocks are filled by the sensor (``SimForceSensor._refill_blocks``): per undriven channel,
    its final output for each row (``undriven_blocks``, a list per channel rather than a list per
    row: a block of rows was 4096 more lists and a float per row for every slot the sample
    overwrites, whose allocation and freeing cost more than the sampling between refills); per
    row, how many undriven channels saturated; per driven channel, its noise.
    """

    def __init__(self, channels: list[_DrivenChannel], undriven: list[int], external: list[float],
                 refill: Callable[[], None], count: Callable[..., None], t0_s: float, period_s: float,
                 tolerance_s: float, every_physics_step: bool = False) -> None:
        self.channels = channels
        self.undriven = undriven  # fx..tz indices of the channels computed ahead
        self.external = external  # the world-frame force on the tool; the world updates it in place
        self.offset = [0.0] * 6  # subtracted after quantization: what tare() removed
        self.block_row = _CHUNK
        self.undriven_blocks: list[list[float]] = [[] for _ in undriven]  # refilled in place
        self.saturated_ahead: list[int] = []
        self.refill = refill
        self.count = count
        # Sample k is due at t0 + k * period, computed from k so that rounding never accumulates.
        # every_physics_step: the grid is the world's physics grid from its start, so every on-grid
        # call is due; physics_step then skips the comparison and leaves this bookkeeping alone.
        self.every_physics_step = every_physics_step
        self.t0_s = t0_s
        self.period_s = period_s
        self.samples_taken = 0
        self.next_sample_s = t0_s + period_s
        self.tolerance_s = tolerance_s
        self.next_due_s = self.next_sample_s - tolerance_s
        self.latest = Wrench(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    def physics_step(self, t_s: float, on_grid: bool = True) -> None:
        """Take a sample into ``latest`` if one is due at ``t_s``; with ``on_grid=False``, take one
        now and leave the sample grid alone (configure and tare do that)."""
        if on_grid and not self.every_physics_step:
            if t_s < self.next_due_s:
                return
            taken = self.samples_taken = self.samples_taken + 1
            next_s = self.next_sample_s = self.t0_s + (taken + 1) * self.period_s
            self.next_due_s = next_s - self.tolerance_s
        row = self.block_row
        if row >= _CHUNK:
            self.refill()
            row = 0
        self.block_row = row + 1
        saturated = self.saturated_ahead[row]
        if saturated:
            self.count("saturated", saturated)
        fields = [t_s, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        undriven, blocks = self.undriven, self.undriven_blocks
        for k in range(len(undriven)):
            fields[undriven[k] + 1] = blocks[k][row]
        external, offset = self.external, self.offset
        for ch in self.channels:
            i = ch.index
            # the true force through the sensor: external + tool weight - tool inertia
            value = external[i] + ch.weight_n - ch.mass_kg * ch.plant.acceleration_m_s2
            for section in ch.stages:  # the on-board filter
                out = section.b0 * value + section.z0
                section.z0 = section.b1 * value - section.a1 * out + section.z1
                section.z1 = section.b2 * value - section.a2 * out
                value = out
            raw = value + ch.bias + ch.noise[row]
            limit = ch.limit
            if raw > limit or raw < -limit:
                self.count("saturated")
                raw = limit if raw > 0 else -limit
            resolution = ch.resolution
            fields[i + 1] = math.floor(raw / resolution + 0.5) * resolution - offset[i]
        self.latest = _new_wrench(Wrench, fields)


@mypyc_attr(allow_interpreted_subclasses=True)  # compiled; other packages may subclass it
class SimForceSensor(ForceSensor):
    Config: ClassVar[type[ForceSensorConfig]] = ForceSensorConfig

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
        self._sigma: list[float] = np.sqrt([force_var] * 3 + [torque_var] * 3).tolist()
        self._rng = np.random.default_rng([self.world.seed, zlib.crc32(name.encode())])
        self._drawn_in_block = 0  # samples of the current block drawn so far (a multiple of _CHUNK)
        g = self.world.gravity_m_s2
        m = config.tool_mass_kg
        # Channels whose true value can change: forces along the axes the robot moves on.
        self._driven = tuple(i for i in range(3) if body.world_axis_index[i] is not None)
        self._constant_truth = [m * g[i] if i < 3 else 0.0 for i in range(6)]
        self._sos = (
            lti.butter_lowpass_sos(config.filter_order, config.filter_cutoff_hz, config.sample_rate_hz)
            if config.filter_cutoff_hz is not None
            else None
        )
        self._undriven = [i for i in range(6) if i not in self._driven]
        sections = [] if self._sos is None else self._sos.tolist()
        # Filter state per driven channel starts at steady state for the resting truth.
        channels = [
            _DrivenChannel(i, body.plants[body.world_axis_index[i]], m * g[i], m, config.bias[i],  # type: ignore[index]
                           config.rated_range[i], config.resolution[i],
                           [_FilterSection(b0, b1, b2, a1, a2, z0, z1)
                            for (b0, b1, b2, _, a1, a2), (z0, z1) in zip(sections, self._steady_state(m * g[i]))])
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

    # -- signal chain -------------------------------------------------------------------------
    def _steady_state(self, value: float) -> list[list[float]]:
        if self._sos is None:
            return []
        return (lti.sosfilt_zi(self._sos) * value).tolist()  # type: ignore[no-any-return]

    def _refill_blocks(self) -> None:
        """The next chunk of samples computed ahead (the generator fills arrays in order, so a block
        drawn a chunk at a time is the block drawn at once).

        Only the draw is numpy's; the rest is a loop over Python floats (compiled), the same IEEE
        operations in the same order as the array expressions it replaced: those were a dozen
        numpy calls on a few hundred numbers, whose call overheads made a refill cost half a
        millisecond inside a wall-clock cycle."""
        chain = self._chain
        # typed locals: the compiled loop then works on unboxed doubles
        drawn: list[float] = self._rng.standard_normal(_CHUNK * 6).tolist()  # row-major: (_CHUNK, 6)
        self._drawn_in_block = (self._drawn_in_block + _CHUNK) % _BLOCK
        sigma = self._sigma
        # Only the undriven channels are final here (the driven ones are computed per sample).
        saturated = [0] * _CHUNK
        for block, c in zip(chain.undriven_blocks, self._undriven):
            truth: float = self._constant_truth[c] + self.config.bias[c]
            limit: float = self.rated_range[c]
            resolution: float = self.resolution[c]
            offset: float = chain.offset[c]
            sigma_c: float = sigma[c]
            outputs = [0.0] * _CHUNK
            for row in range(_CHUNK):
                raw: float = truth + drawn[6 * row + c] * sigma_c
                if abs(raw) >= limit:  # driven channels are counted per sample
                    saturated[row] += 1
                    raw = limit if raw > 0.0 else -limit
                outputs[row] = math.floor(raw / resolution + 0.5) * resolution - offset
            block[:] = outputs
        chain.saturated_ahead = saturated
        for ch in chain.channels:
            i = ch.index
            sigma_i: float = sigma[i]
            ch.noise[:] = [drawn[6 * row + i] * sigma_i for row in range(_CHUNK)]
        chain.block_row = 0

    def _discard_rest_of_block(self) -> None:
        """Drop what is left of the current block, drawn or not: the next sample starts a new one."""
        left = (_BLOCK - self._drawn_in_block) % _BLOCK
        if left:
            self._rng.standard_normal((left, 6))
        self._drawn_in_block = 0
        self._chain.block_row = _CHUNK

    def _clip_and_quantize(self, raw: np.ndarray, channels: list[int]) -> np.ndarray:
        limit = np.asarray(self.rated_range)[channels]
        res = np.asarray(self.resolution)[channels]
        return np.floor(np.clip(raw, -limit, limit) / res + 0.5) * res  # type: ignore[no-any-return]

    # -- ForceSensor ----------------------------------------------------------------------------
    def _on_configure(self) -> None:
        self._chain.physics_step(self.world.time_s, on_grid=False)

    def _read_wrench(self) -> Wrench:
        return self._read_faulty() if self._injected_faults else self._chain.latest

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
        self._discard_rest_of_block()  # precomputed outputs embed the old offset: draw afresh
        total = [0.0] * 6
        sections = [section for ch in chain.channels for section in ch.stages]
        saved = [(section.z0, section.z1) for section in sections]
        latest = chain.latest  # tare samples are not readings
        for _ in range(samples):
            for section, (z0, z1) in zip(sections, saved):
                section.z0, section.z1 = z0, z1  # every tare sample sees the same filter state
            chain.physics_step(0.0, on_grid=False)
            total = [a + b for a, b in zip(total, chain.latest[1:])]
        for section, (z0, z1) in zip(sections, saved):
            section.z0, section.z1 = z0, z1
        chain.latest = latest
        chain.offset = [v / samples for v in total]
        self._discard_rest_of_block()
        return Wrench(self.world.time_s, *chain.offset)

    @property
    def channel_names(self) -> tuple[str, ...]:
        return WRENCH_AXES

    @property
    def driven_axes(self) -> tuple[str, ...]:
        return tuple(WORLD_AXES[i] for i in self._driven)


@mypyc_attr(allow_interpreted_subclasses=True)  # compiled; other packages may subclass it
class SimJR3(SimForceSensor):
    Config: ClassVar[type[JR3Config]] = JR3Config


@mypyc_attr(allow_interpreted_subclasses=True)  # compiled; other packages may subclass it
class SimATIGamma(SimForceSensor):
    Config: ClassVar[type[ATIGammaConfig]] = ATIGammaConfig
