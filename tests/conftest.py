"""Shared fixtures: build a simulated world with devices, configured and activated, shut down after."""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from typing import Any, Callable

import pytest

from drivers import Device, create_device
from teleop.native import stale_extensions, stale_message


def pytest_sessionstart(session: pytest.Session) -> None:
    # the tests must run the code as written, not a compiled build of an older version of it
    stale = stale_extensions()
    if stale:
        pytest.exit(stale_message(stale), returncode=1)


@pytest.fixture
def sim_rig() -> Iterator[Callable[..., tuple[Any, dict[str, Any]]]]:
    """Factory ``sim_rig(world_config, [(backend, name, config), ...], seed=1) -> (world, devices)``.

    Builds the world with ``create_device("sim.world", "world", world_config, {"seed": seed})``,
    then each device with ``{"world": world}`` as resources, in the order given (a sensor after
    the robot it is mounted on); then configures and activates the world and every device.
    Everything built is shut down when the test ends.
    """
    built: list[Device] = []

    def build(
        world_config: Mapping[str, Any] | None = None,
        devices: Sequence[tuple[str, str, Mapping[str, Any]]] = (),
        seed: int = 1,
    ) -> tuple[Any, dict[str, Any]]:
        world = create_device("sim.world", "world", dict(world_config or {}), {"seed": seed})
        built.append(world)
        made: dict[str, Any] = {}
        for backend, name, config in devices:
            made[name] = create_device(backend, name, dict(config), {"world": world})
            built.append(made[name])
        for device in (world, *made.values()):
            device.configure()
            device.activate()
        return world, made

    yield build
    for device in reversed(built):
        device.shutdown()
