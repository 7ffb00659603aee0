"""Fault injection: what a configuration's ``faults:`` list may ask of the simulated backends.

The simulated backends implement these (``sim_backends.force_sensor`` the sensor faults,
``sim_backends.can_nodes`` the frame and node faults); the configuration validates them against
this model, and the safety supervisor (``teleop.safety``) is what must catch them.

- frame faults, on the frames a device's simulated CAN node sends, each frame independently with
  ``probability`` while active: ``drop`` (never sent), ``delay`` (sent ``delay_s`` late),
  ``corrupt`` (a payload bit flipped after the CRC was computed), ``duplicate`` (sent twice);
- ``silence``: the node neither sends nor receives anything from ``at_s`` (heartbeat included;
  no SYNC, no command reaches it), as a node that lost power or its bus connection. A silenced
  robot node therefore sees its command stream stop: its command watchdog quick-stops the robot
  (``sim_backends.can_nodes.RobotNode``), as a real drive does;
- sensor faults, on a simulated force sensor's readings: ``freeze`` (the reading at ``at_s``,
  repeated), ``saturate`` (the driven force channels at the rated range), ``nan`` (every value
  NaN), ``bias_jump`` (``bias_n`` added to fx, fy, fz: a sensor that lost its tare).

Each is active from ``at_s`` until ``until_s`` (null: to the end of the run).
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import BaseModel, Field, model_validator

from drivers.config import STRICT_CONFIG

FRAME_FAULTS = ("drop", "delay", "corrupt", "duplicate")
NODE_FAULTS = ("silence",)
SENSOR_FAULTS = ("freeze", "saturate", "nan", "bias_jump")
FAULT_KINDS = FRAME_FAULTS + NODE_FAULTS + SENSOR_FAULTS

FaultKind = Literal["drop", "delay", "corrupt", "duplicate", "silence", "freeze", "saturate", "nan", "bias_jump"]


class FaultSpec(BaseModel):
    model_config = STRICT_CONFIG
    kind: FaultKind
    device: str = Field(description="the device whose node (frame and node faults) or whose readings (sensor faults) fail")
    at_s: float = Field(gt=0.0, description="simulated time the fault starts: after 0 s, when the devices are "
                                            "brought up and tared (a fault there tests the start, not the supervisor)")
    until_s: float | None = Field(None, description="when it ends; null: never")
    probability: float = Field(1.0, gt=0.0, le=1.0, description="frame faults: the chance each frame is hit")
    delay_s: float = Field(0.002, gt=0.0, description="delay: how late the frames are sent")
    bias_n: tuple[float, float, float] = Field((2.0, 0.0, 0.0), description="bias_jump: added to fx, fy, fz (N)")

    @model_validator(mode="after")
    def _consistent(self) -> FaultSpec:
        if self.until_s is not None and not self.until_s > self.at_s:
            raise ValueError(f"until_s ({self.until_s}) must be after at_s ({self.at_s})")
        if self.probability != 1.0 and self.kind not in FRAME_FAULTS:
            raise ValueError(f"probability applies to the frame faults {FRAME_FAULTS}, not {self.kind!r}")
        if not all(math.isfinite(v) for v in self.bias_n):
            raise ValueError("bias_n must be finite")
        return self

    @property
    def scope(self) -> str:
        """``frame``, ``node`` or ``sensor``: which backend implements it."""
        if self.kind in FRAME_FAULTS:
            return "frame"
        return "node" if self.kind in NODE_FAULTS else "sensor"

    def active(self, t_s: float) -> bool:
        return t_s >= self.at_s and (self.until_s is None or t_s < self.until_s)
