"""Numba kernel modules imported on first use, with a torch fallback when they cannot be."""

from __future__ import annotations

import importlib
import logging
from types import ModuleType

log = logging.getLogger(__name__)


class LazyKernels:
    """Imports ``module`` (compiling or loading numba's cache) the first time it is asked for.

    Args:
        module: dotted name of the kernel module.
        fallback: what runs instead, for the one-line warning when the import fails.
    """

    def __init__(self, module: str, fallback: str):
        self.module = module
        self.fallback = fallback
        self._kernels: ModuleType | None = None
        self.error: Exception | None = None

    def load(self) -> ModuleType | None:
        """The kernel module, or None if it failed to import (the error is in :attr:`error`)."""
        if self._kernels is None and self.error is None:
            try:
                self._kernels = importlib.import_module(self.module)
            except Exception as err:  # pragma: no cover - depends on the install
                self.error = err
                log.warning("numba kernels unavailable (%s); %s", err, self.fallback)
        return self._kernels
