"""Text that safehull writes: strict JSON (no NaN or Infinity) and bounded messages."""

from __future__ import annotations

import json
import math

import numpy as np


def json_safe(value):
    """``value`` with every non-finite float replaced by None (strict JSON)."""
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    if isinstance(value, float | np.floating):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


def strict_json(value, **kwargs) -> str:
    """JSON text without NaN or Infinity (they are written as null)."""
    return json.dumps(json_safe(value), allow_nan=False, **kwargs)


def shorten(text, limit: int = 80) -> str:
    """``text`` cut to ``limit`` characters, with the count of what was cut."""
    text = str(text)
    if len(text) <= limit:
        return text
    return f"{text[:limit]}... ({len(text) - limit} more characters)"
