"""Text at the edges: one-line messages, JSON without NaN, figures for tables."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from typing import Any


def first_line(text: str, default: str = "") -> str:
    """The first line of `text` without surrounding blanks, or `default` if there is none."""
    lines = text.strip().splitlines()
    return lines[0] if lines else default


def exception_line(exc: BaseException) -> str:
    """An exception as the one line a user reads: its message's first line, else its type."""
    return first_line(str(exc), type(exc).__name__)


def json_ready(value: Any) -> Any:
    """A copy of `value` that JSON can carry: non-finite floats as null (NaN is not JSON),
    mappings with string keys, tuples as lists."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Mapping):
        return {str(k): json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_ready(v) for v in value]
    return value


def dump_json(obj: Any) -> str:
    """JSON with NaN/inf as null, so every consumer can parse it."""
    return json.dumps(json_ready(obj), indent=None, sort_keys=False)


def format_figure(value: Any, missing: str = "-") -> str:
    """A figure for a table cell: 4 significant digits, `missing` for None or a non-finite float."""
    if value is None:
        return missing
    if isinstance(value, float):
        return f"{value:.4g}" if math.isfinite(value) else missing
    return str(value)
