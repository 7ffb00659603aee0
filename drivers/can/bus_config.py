"""``BusConfig``: one CAN bus of a configuration, as python-can's ``can.Bus`` takes it
(``drivers.can.bus`` opens it). A module of its own, without python-can, so that reading a
configuration (whose schema names it) does not import python-can when no bus is used.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pydantic import BaseModel, Field, model_validator

from drivers.can.catalog import Layout
from drivers.can.remote import REMOTE_INTERFACE, TlsFiles, check_remote
from drivers.config import STRICT_CONFIG

RECORD_SUFFIXES = (".blf", ".asc", ".log")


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
