"""The encoder registry: model configs by the name in their ``encoder`` field.

An encoder is a module mapping packed node features ``(T, F)`` and a
:class:`~grate.modules.batching.GraphBatch` to ``(T, D)``; its config is a dataclass that
extends :class:`~grate.modules.pointer.DecoderConfig` with the encoder's fields and a
``make_encoder()`` method. Adding one takes a new module in :mod:`grate.modules` that
registers its config, and a ``conf/model/<name>.yaml`` that sets ``encoder: <name>``::

    @register_encoder("my_encoder")
    @dataclass
    class MyEncoderConfig(DecoderConfig):
        encoder: str = "my_encoder"
        embed_dim: int = 64
        num_heads: int = 4

        def make_encoder(self) -> nn.Module: ...

The modules of :mod:`grate.modules` are imported on the first lookup of a name not yet
registered, so the new module needs no import elsewhere.
"""

from __future__ import annotations

import importlib
import pkgutil
from collections.abc import Callable

__all__ = ["available_encoders", "encoder_config_class", "register_encoder"]

_REGISTRY: dict[str, type] = {}


def register_encoder(name: str) -> Callable[[type], type]:
    """Class decorator registering a model config class under the encoder ``name``."""

    def decorator(cls: type) -> type:
        existing = _REGISTRY.get(name)
        if existing is not None and existing.__qualname__ != cls.__qualname__:
            raise ValueError(f"an encoder named {name!r} is already registered ({existing!r})")
        _REGISTRY[name] = cls
        return cls

    return decorator


def _import_all_modules() -> None:
    package = importlib.import_module("grate.modules")
    for info in pkgutil.iter_modules(package.__path__):
        if not info.name.startswith("_"):
            importlib.import_module(f"grate.modules.{info.name}")


def available_encoders() -> list[str]:
    """Sorted names of the registered encoders."""
    _import_all_modules()
    return sorted(_REGISTRY)


def encoder_config_class(name: str) -> type:
    """The model config class of encoder ``name``.

    Raises:
        ValueError: no encoder of that name (the message lists the known ones).
    """
    if name not in _REGISTRY:
        _import_all_modules()
    if name not in _REGISTRY:
        raise ValueError(f"model.encoder must be one of {sorted(_REGISTRY)}, got {name!r}")
    return _REGISTRY[name]
