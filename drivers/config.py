"""What every configuration model of the project shares, and the value rules no model may skip.

A configuration drives a surgical robot, so a value that only looks like a number is refused at
its field rather than taken as one:

- ``STRICT_CONFIG``, the ``model_config`` of every model here and in the backends: unknown keys are
  errors, and an infinite or NaN float is refused (``.inf`` in YAML, ``inf`` on the command line)
  before any check computes with it;
- ``refused_values``, run by the loader on every validated section, whatever backend model parsed
  it (a third party's too): a YAML boolean where a number is meant (pydantic takes ``true`` as
  1.0), and any non-finite float a model without ``STRICT_CONFIG`` let through.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from typing import Any

from pydantic import BaseModel, ConfigDict

STRICT_CONFIG = ConfigDict(extra="forbid", allow_inf_nan=False)


def refused_values(raw: Any, parsed: Any, path: str) -> list[tuple[str, str]]:
    """``(dotted path, rule)`` for each value of ``parsed`` that came from a boolean but is a number,
    or is a non-finite float. ``raw`` is what the model was given (from YAML), ``parsed`` the result."""
    return list(_walk(raw, parsed, path))


def _walk(raw: Any, parsed: Any, path: str) -> Iterator[tuple[str, str]]:
    if isinstance(parsed, BaseModel):
        given = raw if isinstance(raw, Mapping) else {}
        for name in type(parsed).model_fields:
            if name in given:
                yield from _walk(given[name], getattr(parsed, name), f"{path}.{name}" if path else name)
    elif isinstance(parsed, Mapping):
        given = raw if isinstance(raw, Mapping) else {}
        for key, value in parsed.items():
            yield from _walk(given.get(key), value, f"{path}.{key}")
    elif isinstance(parsed, (list, tuple)):
        given_items = list(raw) if isinstance(raw, (list, tuple)) else []
        for i, value in enumerate(parsed):
            yield from _walk(given_items[i] if i < len(given_items) else None, value, f"{path}.{i}")
    elif isinstance(raw, bool) and not isinstance(parsed, bool) and isinstance(parsed, (int, float)):
        yield path, f"is {str(raw).lower()}, a boolean where a number is meant"
    elif isinstance(parsed, float) and not math.isfinite(parsed):
        yield path, f"is {parsed}: must be a finite number"
