"""Configuration plumbing shared by the Hydra apps (``grate-eval``, ``grate-explore``,
``grate-train``): typed structured-config schemas generated from the library's dataclasses,
the conversion back, and where the YAML configuration lives.

The library's settings are frozen dataclasses (``ExplorationEnvConfig``, ``TrainConfig``, …);
:func:`make_schema` mirrors one as a mutable OmegaConf structured config, so Hydra rejects a
misspelt or mistyped key with its name and the YAML defaults can never drift from the
library's; :func:`to_dataclass` turns a composed config back into the library dataclass.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Mapping
from dataclasses import field
from pathlib import Path
from typing import Any, Optional

from omegaconf import MISSING, DictConfig, OmegaConf

__all__ = ["CONF_DIR", "make_schema", "to_dataclass"]


def _schema_type(hint: Any) -> Any:
    """An OmegaConf-compatible annotation for ``hint`` (Literal → its value type, X | None → Optional[X])."""
    origin = typing.get_origin(hint)
    if origin is typing.Literal:
        values = typing.get_args(hint)
        return type(values[0]) if values and all(type(v) is type(values[0]) for v in values) else Any
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        inner = _schema_type(args[0]) if len(args) == 1 else Any
        return Optional[inner] if len(args) < len(typing.get_args(hint)) else inner
    return hint


def make_schema(
    cls: type, name: str, *, exclude: tuple[str, ...] = (), defaults: Mapping[str, Any] | None = None
) -> type:
    """A mutable OmegaConf structured-config dataclass mirroring dataclass ``cls``.

    Nested dataclass fields become nested schemas; ``Literal`` and ``X | None`` annotations
    become types OmegaConf understands; ``defaults`` overrides default values (nested
    mappings for nested fields). The class is published in this module under ``name`` so
    that it pickles.
    """
    defaults = dict(defaults or {})
    hints = typing.get_type_hints(cls)
    fields = []
    for f in dataclasses.fields(cls):
        if f.name in exclude:
            continue
        hint = hints[f.name]
        if dataclasses.is_dataclass(hint):
            nested = make_schema(hint, f"{name}_{f.name}", defaults=defaults.get(f.name))
            fields.append((f.name, nested, field(default_factory=nested)))
            continue
        if f.name in defaults:
            value = defaults[f.name]
        elif f.default is not dataclasses.MISSING:
            value = f.default
        elif f.default_factory is not dataclasses.MISSING:
            value = f.default_factory()
        else:
            value = MISSING
        annotation = _schema_type(hint)
        if isinstance(value, (list, dict, tuple)):
            fields.append((f.name, annotation, field(default_factory=lambda v=value: type(v)(v))))
        else:
            fields.append((f.name, annotation, field(default=value)))
    schema = dataclasses.make_dataclass(name, fields)
    schema.__module__ = __name__
    schema.__doc__ = f"Structured-config mirror of :class:`{cls.__module__}.{cls.__qualname__}`."
    globals()[name] = schema
    return schema


def to_dataclass(cls: type, values: Mapping[str, Any] | DictConfig) -> Any:
    """Build dataclass ``cls`` (nested ones too) from a mapping or config node."""
    if isinstance(values, DictConfig):
        values = OmegaConf.to_container(values, resolve=True)
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name not in values:
            continue
        value = values[f.name]
        if dataclasses.is_dataclass(hints[f.name]) and isinstance(value, Mapping):
            value = to_dataclass(hints[f.name], value)
        elif isinstance(value, list) and hints[f.name] is not list:
            value = tuple(value)
        kwargs[f.name] = value
    return cls(**kwargs)


def _find_conf_dir() -> Path | None:
    """The repository's ``conf/`` folder next to ``src/`` (editable installs), or None."""
    candidate = Path(__file__).resolve().parents[2] / "conf"
    return candidate if (candidate / "evaluate.yaml").is_file() else None


CONF_DIR: Path | None = _find_conf_dir()
"""The YAML configuration folder in use (None: the apps use their ConfigStore copies)."""


def _first_not_none(value: Any, default: Any) -> Any:
    return default if value is None else value


# ``${grate_or:${out_dir},'outputs/...'}`` in the apps' Hydra run/sweep folders.
if not OmegaConf.has_resolver("grate_or"):
    OmegaConf.register_new_resolver("grate_or", _first_not_none)
