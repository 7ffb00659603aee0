"""The configuration of the CAN drivers: what a ``buses:`` entry and a CAN device's section may say.

Pydantic models only: ``BusConfig`` (a bus, as ``can.Bus`` takes it), ``CanDeviceConfig`` (the keys
every CAN proxy takes) and one model per proxy backend. The bus path itself (``drivers.can.bus``,
``.protocol``, ``.link``, ``.proxies``, ``.master``) is compiled (README, Speed), and a compiled
module cannot hold a pydantic model (its class body is plain Python that pydantic rewrites), so
the models live here and those modules re-export the ones they take.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, Field, model_validator

from drivers.can import catalog
from drivers.can.catalog import NODE_ID_MAX, NODE_ID_MIN, Layout
from drivers.can.remote import REMOTE_INTERFACE, TlsFiles, check_remote
from drivers.config import STRICT_CONFIG
from drivers.presets import SENSOR_PRESETS

RECORD_SUFFIXES = (".blf", ".asc", ".log")

Six = tuple[float, float, float, float, float, float]


class BusConfig(BaseModel):
    """One CAN bus. The first five keys are ``can.Bus``'s own."""

    model_config = STRICT_CONFIG
    interface: str = Field(description="python-can interface: virtual, socketcan, pcan, kvaser, vector, ...")
    channel: str | int = Field(description="python-can channel: a virtual bus name, can0, PCAN_USBBUS1, ...")
    bitrate: int = Field(1_000_000, gt=0, description="nominal (arbitration-phase) bit rate, bit/s")
    fd: bool = Field(False, description="open the bus in CAN FD mode")
    data_bitrate: int | None = Field(None, gt=0, description="CAN FD data-phase bit rate, bit/s; required when fd")
    receive_timeout_s: float = Field(
        0.0,
        ge=0.0,
        description="how long a read waits for frames answering the last SYNC; 0 never waits (lockstep, or when late "
        "frames may wait for the next cycle)",
    )
    layout: Layout | None = Field(None, description="frame layout: classic or fd; default fd on an FD bus, else classic")
    record: str | None = Field(None, description="record raw traffic to this .blf, .asc or .log file")
    options: dict[str, Any] = Field(default_factory=dict, description="further keyword arguments for can.Bus")
    tls: TlsFiles | None = Field(None, description="interface remote over wss://: mutual TLS (drivers.can.remote)")

    @model_validator(mode="after")
    def _consistent(self) -> BusConfig:
        if self.fd and self.data_bitrate is None:
            raise ValueError("an FD bus (fd: true) needs data_bitrate")
        if not self.fd and self.data_bitrate is not None:
            raise ValueError("data_bitrate is for FD buses; set fd: true or remove it")
        if self.layout == "fd" and not self.fd:
            raise ValueError("layout fd needs an FD bus (fd: true)")
        if self.record is not None and Path(self.record).suffix.lower() not in RECORD_SUFFIXES:
            raise ValueError(f"record: {self.record!r} must end in one of {RECORD_SUFFIXES}")
        reserved = {"interface", "channel", "bitrate", "fd", "data_bitrate", "ssl_context"} & set(self.options)
        if reserved:
            raise ValueError(f"options must not repeat the bus keys {sorted(reserved)}")
        if self.interface == REMOTE_INTERFACE:
            rule = check_remote(self.channel, self.tls)
            if rule is not None:
                raise ValueError(f"channel: {rule}")
        elif self.tls is not None:
            raise ValueError(f"tls: is for interface: {REMOTE_INTERFACE} (a bus across processes), not {self.interface}")
        return self

    @property
    def frame_layout(self) -> Layout:
        return self.layout or ("fd" if self.fd else "classic")

    @property
    def key(self) -> tuple[str, str]:
        """Identifies the physical bus: two configs with the same key are the same wire."""
        return (self.interface, str(self.channel))

    def bus_kwargs(self) -> dict[str, Any]:
        """The keyword arguments for ``can.Bus``."""
        kwargs: dict[str, Any] = {
            "interface": self.interface,
            "channel": self.channel,
            "bitrate": self.bitrate,
            "fd": self.fd,
        }
        if self.data_bitrate is not None:
            kwargs["data_bitrate"] = self.data_bitrate
        kwargs.update(self.options)
        return kwargs


class CanDeviceConfig(BaseModel):
    """Keys every CAN proxy accepts."""

    model_config = STRICT_CONFIG
    bus: BusConfig | str = Field(description="a bus of its own, or the name of a shared one in resources['can_buses']")
    node_id: int = Field(ge=NODE_ID_MIN, le=NODE_ID_MAX, description="added to each frame's base id")
    staleness_limit_s: float = Field(0.01, gt=0.0, description="data older than this are stale: counted, and a fault")


class CanRobotConfig(CanDeviceConfig):
    profile: Literal["phantom", "quanser"] = Field(description="which command frames the node takes (their effort unit)")
    axes: list[str] = Field(description="the robot's axes, as its node publishes them")
    effort_limit: float | None = Field(None, gt=0.0, description="per axis, in the profile's effort unit; null: the profile's")
    position_limits_m: list[tuple[float, float]] | None = Field(None, description="per axis; null: the profile's workspace")

    @model_validator(mode="after")
    def _axes(self) -> CanRobotConfig:
        allowed = catalog.ROBOT_PROFILES[self.profile][1]
        if not self.axes or len(set(self.axes)) != len(self.axes) or any(a not in allowed for a in self.axes):
            raise ValueError(f"axes must be distinct axes among {allowed} for profile {self.profile!r}, got {self.axes}")
        if self.position_limits_m is not None and len(self.position_limits_m) != len(self.axes):
            raise ValueError(f"position_limits_m needs one (min, max) per axis ({len(self.axes)})")
        return self


class CanForceSensorConfig(CanDeviceConfig):
    model: Literal["jr3", "ati_gamma"] | None = Field(None, description="fill rated_range, resolution and sample_rate_hz")
    rated_range: Six | None = None
    resolution: Six | None = None
    sample_rate_hz: float | None = Field(None, gt=0.0)
    tare_timeout_s: float = Field(1.0, gt=0.0, description="how long tare() waits for the node's Bias reply")

    @model_validator(mode="after")
    def _preset(self) -> CanForceSensorConfig:
        if self.model is not None:
            preset = SENSOR_PRESETS[self.model]
            rated, resolution, rate = preset.rated_range, preset.resolution, preset.sample_rate_hz
            self.rated_range = self.rated_range or rated
            self.resolution = self.resolution or resolution
            self.sample_rate_hz = self.sample_rate_hz or rate
        missing = [k for k in ("rated_range", "resolution", "sample_rate_hz") if getattr(self, k) is None]
        if missing:
            raise ValueError(f"give model (jr3, ati_gamma) or {', '.join(missing)}")
        return self


class CanHeartTrackerConfig(CanDeviceConfig):
    axes: list[str] = Field(default_factory=lambda: ["x"], description="axes the tracker node publishes")

    @model_validator(mode="after")
    def _axes(self) -> CanHeartTrackerConfig:
        if not self.axes or len(set(self.axes)) != len(self.axes) or any(a not in catalog.TRACKER_AXES for a in self.axes):
            raise ValueError(f"axes must be distinct axes among {catalog.TRACKER_AXES}, got {self.axes}")
        return self
