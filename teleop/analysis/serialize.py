"""Metrics as strict JSON: :func:`metrics_to_json` replaces NaN/inf by ``None`` (JSON ``null``);
:func:`metrics_from_json` turns ``None`` back into NaN."""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from typing import Any

import numpy as np


def metrics_to_json(metrics: Mapping[str, Any]) -> dict[str, float | int | None]:
    """JSON-facing copy of a metrics dict: NaN and +-inf become ``None`` (JSON ``null``).

    ``json.dumps(metrics_to_json(m), allow_nan=False)`` always succeeds.
    """
    return {key: json_value(value) for key, value in metrics.items()}


def json_value(value: Any) -> Any:
    """Numbers as JSON numbers (non-finite as null); strings as they are; lists and mappings
    (the safety report's fault records) value by value."""
    if value is None or isinstance(value, str):
        return value
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, Mapping):
        return {k: json_value(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_value(v) for v in value]
    v = float(value)
    return v if math.isfinite(v) else None


def metrics_from_json(data: Mapping[str, Any]) -> dict[str, float | int]:
    """Inverse of :func:`metrics_to_json`: ``None`` becomes NaN."""
    return {k: (math.nan if v is None else v) for k, v in data.items()}


def write_metrics_json(metrics: Mapping[str, Any], path: str | os.PathLike[str]) -> None:
    """Write :func:`metrics_to_json` of ``metrics`` to ``path`` (strict JSON, indented)."""
    with open(path, "w", encoding="utf-8") as fh:
        json.dump(metrics_to_json(metrics), fh, indent=2, allow_nan=False)
        fh.write("\n")
