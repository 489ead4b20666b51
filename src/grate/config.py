"""Library settings from plain mappings: :func:`to_dataclass` builds a settings dataclass
(nested ones too) from a mapping such as a parsed YAML file or a composed Hydra config
turned into containers. Nothing here depends on Hydra or OmegaConf."""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Mapping
from typing import Any

__all__ = ["to_dataclass"]


def to_dataclass(cls: type, values: Mapping[str, Any]) -> Any:
    """Build dataclass ``cls`` (nested ones too) from a mapping; lists become tuples where
    the field is not annotated as a list. Keys absent from ``values`` keep their defaults."""
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name not in values:
            continue
        value = values[f.name]
        if dataclasses.is_dataclass(hints[f.name]) and isinstance(value, Mapping):
            value = to_dataclass(hints[f.name], value)
        elif isinstance(value, list) and (typing.get_origin(hints[f.name]) or hints[f.name]) is not list:
            value = tuple(value)
        kwargs[f.name] = value
    return cls(**kwargs)
