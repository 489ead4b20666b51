"""The planner interface and the planner registry.

A planner is a TensorDict module: it reads the observation keys of
:class:`~grate.envs.ExplorationEnv` (see :mod:`grate.keys`) and writes
``action`` (int64, shape = the tensordict's batch shape), so classical and learned
planners run through the same loop and plug into TorchRL directly
(``env.rollout(max_steps, policy=planner)``, collectors, batched envs).

Planners are registered by name, so configs can refer to them::

    @register_planner("nearest", config=NearestPlannerConfig)
    class NearestFrontierPlanner(Planner): ...

    planner = make_planner("nearest", temperature=0.5)

Any module may register more planners (the learned ``grate`` / ``ariadne`` planners
register themselves where the networks are defined); importing that module makes the
name available to :func:`make_planner`.
"""

from __future__ import annotations

import dataclasses
import inspect
import logging
from collections.abc import Callable
from typing import Any, TypeVar

from tensordict.nn import TensorDictModuleBase

from grate import keys

__all__ = [
    "Planner",
    "PlannerEntry",
    "UnknownPlannerError",
    "available_planners",
    "get_planner_entry",
    "make_planner",
    "register_planner",
]

logger = logging.getLogger(__name__)

F = TypeVar("F", bound=Callable[..., Any])


class Planner(TensorDictModuleBase):
    """Base class of planners: an observation-to-action TensorDict module.

    Subclasses set :attr:`in_keys` (the observation entries they read) and
    :attr:`out_keys` (at least :data:`grate.keys.ACTION`) and implement ``forward``,
    which writes ``action`` of shape ``tensordict.batch_size`` (int64) into the given
    tensordict and returns it. Planners must accept any batch shape: ``()`` for one env,
    ``(B,)`` for a batched env, ``(B, T)`` for stored trajectories.

    Planners hold no episode state unless they say so; a stateful planner must reset it
    when it sees a new episode.
    """

    def extra_repr(self) -> str:
        return ", ".join(f"{name}={value!r}" for name, value in self.options().items())

    def options(self) -> dict[str, Any]:
        """The planner's settings, as plain values (written into evaluation summaries)."""
        return {}

    @property
    def observation_layout(self) -> int | None:
        """The observation layout its network was trained on (2, or 3 with the belief
        context), or None for a planner that reads the observation by name and works on
        either (the env's ``layout.context`` then stays as configured)."""
        return None


@dataclasses.dataclass(frozen=True)
class PlannerEntry:
    """One registered planner.

    Args:
        name: the registry name (``planner=<name>`` in configs).
        factory: callable returning the planner module; called with the options.
        config: optional dataclass of the factory's options (with a ``name`` field);
            the evaluation app registers it as the Hydra schema of ``planner=<name>``.
    """

    name: str
    factory: Callable[..., TensorDictModuleBase]
    config: type | None = None

    def accepts(self, option: str) -> bool:
        """Whether the factory takes the keyword ``option`` (or ``**kwargs``)."""
        try:
            params = inspect.signature(self.factory).parameters
        except (TypeError, ValueError):
            return False
        return option in params or any(p.kind is p.VAR_KEYWORD for p in params.values())


_REGISTRY: dict[str, PlannerEntry] = {}


class UnknownPlannerError(KeyError):
    """No planner is registered under the requested name."""

    def __str__(self) -> str:  # KeyError quotes its message; keep it readable
        return str(self.args[0])


def register_planner(name: str, *, config: type | None = None, override: bool = False) -> Callable[[F], F]:
    """Class / function decorator registering a planner factory under ``name``.

    Args:
        name: registry name; lower case by convention.
        config: optional options dataclass (see :class:`PlannerEntry`).
        override: replace an existing registration instead of raising.

    Returns:
        The decorator; it returns the factory unchanged.

    Raises:
        ValueError: ``name`` is already registered (and ``override`` is False).

    Examples:
        >>> from grate.planners import Planner, register_planner
        >>> @register_planner("doc_example_first_slot", override=True)
        ... class FirstSlot(Planner):
        ...     in_keys = [keys.ACTION_MASK]
        ...     out_keys = [keys.ACTION]
        ...     def forward(self, td):
        ...         return td.set(keys.ACTION, td[keys.ACTION_MASK].long().argmax(-1))
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"register_planner: name must be a non-empty string, got {name!r}")
    if config is not None and not dataclasses.is_dataclass(config):
        raise TypeError(f"register_planner({name!r}): config must be a dataclass type, got {config!r}")

    def decorator(factory: F) -> F:
        existing = _REGISTRY.get(name)
        if existing is not None and not override and existing.factory is not factory:
            raise ValueError(
                f"a planner named {name!r} is already registered ({existing.factory!r}); "
                "pick another name or pass override=True"
            )
        _REGISTRY[name] = PlannerEntry(name=name, factory=factory, config=config)
        logger.debug("registered planner %r -> %r", name, factory)
        return factory

    return decorator


def available_planners() -> list[str]:
    """Sorted names of the registered planners."""
    return sorted(_REGISTRY)


def get_planner_entry(name: str) -> PlannerEntry:
    """The registry entry of ``name``.

    Raises:
        UnknownPlannerError: no planner of that name; the message lists the known ones.
    """
    try:
        return _REGISTRY[name]
    except KeyError:
        known = ", ".join(available_planners()) or "(none)"
        raise UnknownPlannerError(
            f"unknown planner {name!r}; known planners: {known}. "
            "Learned planners are available once the module defining them is imported."
        ) from None


def make_planner(name: str, **options: Any) -> TensorDictModuleBase:
    """Builds the planner registered as ``name`` with ``options``.

    Args:
        name: registry name, e.g. ``"nearest"`` or ``"utility"``.
        **options: keyword arguments of the planner's factory (e.g. ``temperature=0.5``).

    Raises:
        UnknownPlannerError: no planner of that name (the message lists the known names).
        TypeError: an option the planner does not take (the message names it).

    Examples:
        >>> from grate.planners import make_planner
        >>> planner = make_planner("utility", decay=0.01)
        >>> planner.out_keys
        ['action']
    """
    entry = get_planner_entry(name)
    try:
        params = inspect.signature(entry.factory).parameters
    except (TypeError, ValueError):
        params = None
    if params is not None and not any(p.kind is p.VAR_KEYWORD for p in params.values()):
        unknown = sorted(set(options) - set(params))
        if unknown:
            valid = sorted(p for p in params if p != "self")
            raise TypeError(f"planner {name!r} has no option(s) {unknown}; its options are {valid}")
    return entry.factory(**options)


# The observation entries a graph planner needs.
GRAPH_KEYS = keys.PLANNER_IN_KEYS
