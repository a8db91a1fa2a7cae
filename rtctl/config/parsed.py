"""What a section's parser may read besides its own keys: the sections parsed before it."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from rtctl.core.schema import Reader

__all__ = ["Parsed", "bounded"]


class Parsed:
    """The file's whole mapping and the typed sections parsed so far (in the table's order)."""

    def __init__(self, data: Mapping[str, Any]) -> None:
        self.data = data
        self.sections: dict[str, Any] = {}

    def __getitem__(self, name: str) -> Any:
        return self.sections[name]

    def model_key(self, key: str) -> str:
        """Where the controllers' model takes `key` from: `model.<key>` when that section sets
        it, else `plant.<key>` (for an error that names the key a bound comes from)."""
        model = self.data.get("model")
        return f"model.{key}" if isinstance(model, Mapping) and key in model else f"plant.{key}"


def bounded(r: Reader, key: str, value: float, by: str, *, le: float | None = None,
            lt: float | None = None) -> float:
    """`value` (already read from `r`) within a bound that another section's key `by` sets;
    the error names both keys."""
    if le is not None and not value <= le:
        raise r.error(key, f"must be <= {le:g} ({by}), got {value:g}")
    if lt is not None and not value < lt:
        raise r.error(key, f"must be < {lt:g} ({by}), got {value:g}")
    return value
