"""Simulated heart tracker (backend ``sim.heart_tracker``): the heart simulator's cam follower.

The experiments' heart simulator is a cam driving the tissue; its follower position is what a
position-based contact detector needs. This device reports the undeformed heart surface along
the heart axis, quantized at ``resolution_m`` as an encoder would.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar, Final

from mypy_extensions import mypyc_attr

from drivers import MotionTracker, TrackedPosition
from sim_backends.config import HeartTrackerConfig  # noqa: F401 - re-exported: the backend's own configuration
from sim_backends.world import world_from

_new_tuple: Final = tuple.__new__


@mypyc_attr(allow_interpreted_subclasses=True)  # compiled; other packages may subclass it
class SimHeartTracker(MotionTracker):
    Config: ClassVar[type[HeartTrackerConfig]] = HeartTrackerConfig

    def __init__(self, name: str, config: HeartTrackerConfig, resources: dict[str, Any]) -> None:
        super().__init__(name)
        self.world = world_from(resources, f"heart tracker {name!r}")
        self.axis_names = (self.world.config.heart.axis,)
        self._resolution = config.resolution_m

    def _read_position(self) -> TrackedPosition:
        res = self._resolution
        world = self.world
        # tuple.__new__: the NamedTuple without its Python-level __new__, as this runs every cycle
        return _new_tuple(TrackedPosition, (world.now_s, (math.floor(world.heart_position_m / res + 0.5) * res,)))
