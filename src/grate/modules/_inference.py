"""When a network part may run its decision kernels (:mod:`grate.modules._inference_kernels`)
instead of its own ops, the packed parameters the kernels read, and the BLAS thread count
they run under."""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Callable, Iterator
from types import ModuleType

import numpy as np
import torch
from torch import Tensor, nn
from torch._C._functorch import is_functorch_wrapped_tensor

from grate.modules._lazy_kernels import LazyKernels

__all__ = ["FUSED_INFERENCE_MAX_NODES", "InferenceKernel", "linear_weight", "one_blas_thread", "vector"]

_KERNELS = LazyKernels("grate.modules._inference_kernels", "decisions run torch's ops")

FUSED_INFERENCE_MAX_NODES = 2048
"""Inputs of fewer packed nodes may run a kernel. The kernels are serial; on larger inputs
(batches of graphs, such as a SAC update's target pass) torch's threaded ops are faster."""


class InferenceKernel:
    """A module's parameters packed for its kernel, repacked only when one changes.

    A parameter counts as changed when it is replaced (``TensorDict.to_module``, loading
    another module's tensors) or modified in place (an optimiser step, ``load_state_dict``):
    both change its ``(version, data pointer)`` stamp.

    Args:
        pack: ``pack(module) -> packed parameters`` (numpy arrays, in whatever structure the
            module hands to its kernels), called without gradients; None when the module's
            layers are not the ones the kernels implement (a layer swapped for another
            class), and then the module runs its own ops.
    """

    def __init__(self, pack: Callable[[nn.Module], tuple | None]):
        self.pack = pack
        self._packed: tuple | None = None  # (parameters, their stamps, the packed arrays, dtype)

    def __getstate__(self) -> dict:
        return {"pack": self.pack, "_packed": None}  # the cache is rebuilt on use

    def prepare(self, module: nn.Module, x: Tensor, backend: str = "auto") -> tuple[ModuleType, tuple] | None:
        """``(kernel module, packed parameters)`` if this call may run the kernels, else None.

        It may for a CPU float input of fewer than :data:`FUSED_INFERENCE_MAX_NODES` rows with
        parameters of its dtype, when no gradient is wanted, outside vmap, with the backend
        ``"auto"`` or ``"numba"`` (``"torch"`` and ``"pyg"`` keep the libraries' ops) and numba
        importable.
        """
        if backend not in ("auto", "numba") or x.device.type != "cpu" or x.dtype not in (torch.float32, torch.float64):
            return None
        if x.shape[0] >= FUSED_INFERENCE_MAX_NODES or is_functorch_wrapped_tensor(x):
            return None
        params = tuple(_parameters(module, []))
        if torch.is_grad_enabled() and (x.requires_grad or any(p.requires_grad for p in params)):
            return None
        stamps = tuple((p._version, p.data_ptr()) for p in params)
        cached = self._packed
        if cached is None or cached[1] != stamps or not all(a is b for a, b in zip(cached[0], params)):
            if any(is_functorch_wrapped_tensor(p) for p in params) or len({p.dtype for p in params}) != 1:
                return None
            with torch.no_grad():
                cached = self._packed = (params, stamps, self.pack(module), params[0].dtype)
        kernels = _KERNELS.load()
        if cached[2] is None or cached[3] != x.dtype or kernels is None:
            return None
        return kernels, cached[2]


@functools.cache
def _blas_libraries() -> tuple:
    """The process's BLAS libraries (threadpoolctl controllers), found once."""
    import scipy.linalg.cython_blas  # noqa: F401  (the BLAS numba's np.dot calls: load it first)
    from threadpoolctl import ThreadpoolController

    return tuple(ThreadpoolController().select(user_api="blas").lib_controllers)


@contextlib.contextmanager
def one_blas_thread() -> Iterator[None]:
    """Run the block with every BLAS library of the process on one thread, then restore
    their thread counts.

    The decision kernels' products (numba's ``np.dot``, i.e. scipy's BLAS, and numpy's
    ``@``) are too small to gain from threads. OpenBLAS's own threads keep spinning after a
    product and take the cores from torch's OpenMP team, which the GRATE encoder uses between
    its kernels (global attention): on two cores a ``grate_cpu`` decision took 24 ms with
    OpenBLAS on two threads and 5.5-9 ms on one. The counts are process-wide, so decisions
    made from several Python threads at once may see each other's setting.
    """
    libraries = _blas_libraries()
    before = [lib.num_threads for lib in libraries]
    for lib, n in zip(libraries, before):
        if n != 1:
            lib.set_num_threads(1)
    try:
        yield
    finally:
        for lib, n in zip(libraries, before):
            if n != 1:
                lib.set_num_threads(n)


def _parameters(module: nn.Module, out: list[Tensor]) -> list[Tensor]:
    """``module``'s parameters in ``parameters()`` order (no duplicates in these modules),
    read from the module tree directly: a fraction of the cost of ``parameters()``."""
    out.extend(p for p in module._parameters.values() if p is not None)
    for child in module._modules.values():
        if child is not None:
            _parameters(child, out)
    return out


def linear_weight(linear: nn.Linear) -> np.ndarray:
    """An ``nn.Linear`` weight stored input-major, ``(in, out)``, so ``y = x @ w + b``."""
    return linear.weight.detach().t().contiguous().numpy()


def vector(tensor: Tensor) -> np.ndarray:
    """A 1-D parameter (bias, norm scale or shift) as an array."""
    return tensor.detach().numpy()
