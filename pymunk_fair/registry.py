"""PettingZoo registry ids for the bundled scenarios, and a picklable env factory.

With a PettingZoo that has a registry (1.27+), importing ``pymunk_fair`` registers every
bundled scenario twice, ``pettingzoo.make("parallel", "pymunk_fair/nav3-v0")`` and
``pettingzoo.make("aec", "pymunk_fair/nav3-v0")``; older PettingZoo versions keep the
module-factory style (``pymunk_fair.parallel_env("nav3")``) only. ``max_cycles`` given to
``pettingzoo.make`` sets ``episode.length``.

The same ids are registered with Gymnasium's registry as vector entry points
(:func:`register_gymnasium_envs`): ``gymnasium.make_vec("pymunk_fair/nav3-v0", num_envs=8)``
gives a :class:`~pymunk_fair.gym_vector.GymVectorEnv` of 8 teams. The entry point is a
string, so registering imports nothing; :mod:`pymunk_fair.gym_vector` is imported by the
first ``make_vec``.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import gymnasium

from .env import FairNavEnv, env, parallel_env
from .scenario import Scenario, bundled_scenarios, load_scenario

__all__ = [
    "ENV_VERSION", "env_id", "make_env_fn", "register_envs", "register_gymnasium_envs",
]

#: Version suffix of the registry ids; bumped when a scenario's behaviour changes.
ENV_VERSION = 0
NAMESPACE = "pymunk_fair"
#: Gymnasium's vector entry point of every id (see :mod:`pymunk_fair.gym_vector`).
GYM_VECTOR_ENTRY_POINT = "pymunk_fair.gym_vector:make_gym_vector_env"


def env_id(name: str) -> str:
    """Registry id of a bundled scenario, e.g. ``pymunk_fair/nav3-v0``."""
    return f"{NAMESPACE}/{name}-v{ENV_VERSION}"


def _with_max_cycles(maker: Callable[..., Any], scenario: str, max_cycles: int | None = None,
                     **kwargs: Any) -> Any:
    if max_cycles is not None:
        kwargs["episode__length"] = max_cycles
    return maker(scenario, **kwargs)


def _parallel_entry(scenario: str, max_cycles: int | None = None, **kwargs: Any) -> FairNavEnv:
    return _with_max_cycles(parallel_env, scenario, max_cycles, **kwargs)


def _aec_entry(scenario: str, max_cycles: int | None = None, **kwargs: Any):
    return _with_max_cycles(env, scenario, max_cycles, **kwargs)


def register_envs() -> list[str]:
    """Register the bundled scenarios with PettingZoo's registry; returns the ids ([] without
    a registry). Safe to call twice."""
    try:
        from pettingzoo import aec_registry, parallel_registry, register
    except ImportError:  # PettingZoo before the registry: factories only
        return []
    ids = []
    for name in bundled_scenarios():
        key = env_id(name)
        ids.append(key)
        if key not in parallel_registry:
            register("parallel", key, entry_point=_parallel_entry, kwargs={"scenario": name})
        if key not in aec_registry:
            register("aec", key, entry_point=_aec_entry, kwargs={"scenario": name})
    return ids


def register_gymnasium_envs() -> list[str]:
    """Register the bundled scenarios with Gymnasium's registry, each as a vector entry point
    only (``gymnasium.make_vec(id, num_envs=B)``, any ``vectorization_mode`` other than
    ``"vector_entry_point"`` is refused by Gymnasium for lack of a single-env entry point);
    returns the ids. ``scenario=`` given to ``make_vec`` replaces the bundled scenario (a YAML
    path, say). Safe to call twice."""
    ids = []
    for name in bundled_scenarios():
        key = env_id(name)
        ids.append(key)
        if key not in gymnasium.registry:
            gymnasium.register(key, vector_entry_point=GYM_VECTOR_ENTRY_POINT,
                               kwargs={"scenario": name})
    return ids


def make_env_fn(
    scenario: str | Scenario, parallel: bool = True, **overrides: Any
) -> Callable[..., Any]:
    """A picklable zero-argument factory (for Ray actors and subprocess workers).

    The scenario is resolved and validated here, once; the factory carries the validated
    :class:`Scenario` (a plain pydantic model), not a path that might differ on another machine.
    Extra keyword arguments at call time (e.g. ``render_mode``) pass through.
    """
    resolved = load_scenario(scenario, **overrides)
    return functools.partial(parallel_env if parallel else env, resolved)
