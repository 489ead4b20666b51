"""Hydra plumbing shared by the apps: where the YAML configuration lives, the typed
structured-config schemas generated from the library's dataclasses, and their registration
in Hydra's ConfigStore.

The library's settings are plain dataclasses (``ExplorationEnvConfig``, ``TrainConfig``, the
planners' option classes, …); :func:`make_schema` mirrors one as a mutable OmegaConf
structured config, so Hydra rejects a misspelt or mistyped key with its name and the YAML
defaults can never drift from the library's. Every app schema is made this way;
:func:`to_container` turns a composed config back into plain containers for the library.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Mapping
from dataclasses import field
from importlib import resources
from pathlib import Path
from typing import Any, Optional

from omegaconf import MISSING, DictConfig, OmegaConf

__all__ = ["CONF_DIR", "MISSING", "make_schema", "require_config", "to_container"]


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
    become types OmegaConf understands.

    Args:
        cls: the library dataclass.
        name: the schema's class name; the class is published in this module under it so
            that it pickles.
        exclude: fields to leave out; a dotted name (``"env.map_dir"``) reaches into a nested
            dataclass.
        defaults: default values to replace (nested mappings for nested fields).
    """
    defaults = dict(defaults or {})
    hints = typing.get_type_hints(cls)
    fields = []
    for f in dataclasses.fields(cls):
        if f.name in exclude:
            continue
        hint = hints[f.name]
        if dataclasses.is_dataclass(hint):
            prefix = f"{f.name}."
            nested_exclude = tuple(e[len(prefix):] for e in exclude if e.startswith(prefix))
            nested = make_schema(hint, f"{name}_{f.name}", exclude=nested_exclude, defaults=defaults.get(f.name))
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


def to_container(cfg: DictConfig | Mapping[str, Any]) -> dict[str, Any]:
    """A composed config (or a section of one) as plain, resolved containers."""
    if isinstance(cfg, DictConfig):
        return OmegaConf.to_container(cfg, resolve=True)
    return dict(cfg)


CONF_DIR: Path = Path(str(resources.files("grate") / "conf"))
"""The apps' YAML configuration folder, ``grate/conf`` (package data: it ships in the wheel, so
the apps run from a regular install and from any working directory)."""


def require_config(prog: str, config_name: str) -> None:
    """Exit with one line if ``config_name.yaml`` is missing from :data:`CONF_DIR` (a broken
    installation), instead of Hydra's "Cannot find primary config"."""
    if not (CONF_DIR / f"{config_name}.yaml").is_file():
        raise SystemExit(f"{prog}: {CONF_DIR / (config_name + '.yaml')} is missing: this installation of grate lacks "
                         "its package data; reinstall it (pip install grate, or pip install -e . in a checkout)")


def _first_not_none(value: Any, default: Any) -> Any:
    return default if value is None else value


# ``${grate_or:${out_dir},'outputs/...'}`` in the apps' Hydra run/sweep folders.
if not OmegaConf.has_resolver("grate_or"):
    OmegaConf.register_new_resolver("grate_or", _first_not_none)
