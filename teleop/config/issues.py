"""Configuration problems: each one a dotted field path and the rule it broke."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from pydantic import ValidationError

if TYPE_CHECKING:  # python-can and cantools, which a configuration without a bus does not import
    from drivers.can.busload import BusLoad


@dataclass(frozen=True)
class ConfigIssue:
    path: str
    message: str

    def __str__(self) -> str:
        return f"{self.path}: {self.message}"


class ConfigError(ValueError):
    def __init__(self, issues: list[ConfigIssue], source: str = "configuration",
                 bus_loads: dict[str, BusLoad] | None = None) -> None:
        self.issues = issues
        self.source = source
        #: the bus loads, if they were computed (``teleop bus-load`` prints them for an invalid config too)
        self.bus_loads = bus_loads or {}
        super().__init__(f"{source} is invalid:\n" + "\n".join(f"  {issue}" for issue in issues))


def issues_from(exc: ValidationError, prefix: tuple[Any, ...] = ()) -> list[ConfigIssue]:
    issues = []
    for err in exc.errors():
        loc = ".".join(str(p) for p in (*prefix, *err["loc"]))
        msg = err["msg"]
        if err["type"] == "extra_forbidden":
            msg = "unknown key (not a field of this section)"
        elif err["type"] == "missing":
            msg = "required field is missing"
        issues.append(ConfigIssue(loc or "<root>", msg))
    return issues
