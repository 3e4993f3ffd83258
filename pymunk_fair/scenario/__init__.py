"""Scenario DSL: a typed YAML schema that describes one scenario completely.

A scenario file has the top-level blocks ``world``, ``agents``, ``goals``, ``obstacles``,
``walls``, ``formation``, ``observation``, ``reward``, ``collision``, ``episode``, ``render``
and an optional ``train`` block, which the environment stores as a plain mapping and never
reads (it belongs to the trainer). Every block and field has a default, so ``{}`` is a valid
scenario (three agents, three goals, three obstacles: the paper's training setting).

Errors are :class:`ScenarioError` with one line ``FILE: field.path: what is wrong
(expected ...)``; YAML syntax errors carry the line and column.

Modules: :mod:`~pymunk_fair.scenario.schema` (the blocks and :class:`Scenario`),
:mod:`~pymunk_fair.scenario.loading` (by name or path, from data, with overrides),
:mod:`~pymunk_fair.scenario.yaml_loader` (the hardened YAML reader),
:mod:`~pymunk_fair.scenario.overrides` (dotted-path overrides, ``--set``),
:mod:`~pymunk_fair.scenario.error_messages` (one-line messages) and
:mod:`~pymunk_fair.scenario.errors`; this package exports their public names.
"""

from .errors import FieldError, ScenarioError
from .loading import bundled_scenarios, load_scenario, scenario_from_data
from .overrides import apply_overrides, parse_set_option
from .schema import (
    REWARD_VARIANTS,
    AgentGroupConfig,
    AgentKind,
    AgentsConfig,
    AppearConfig,
    CollisionConfig,
    CommunicationConfig,
    EpisodeConfig,
    GoalsConfig,
    MotionConfig,
    NoiseConfig,
    ObservationConfig,
    ObstaclesConfig,
    RenderConfig,
    RewardConfig,
    Scenario,
    WallsConfig,
    WallSegment,
    WorldConfig,
    scale_group_counts,
)

__all__ = [
    "AgentGroupConfig",
    "AgentKind",
    "AgentsConfig",
    "AppearConfig",
    "CollisionConfig",
    "CommunicationConfig",
    "EpisodeConfig",
    "FieldError",
    "GoalsConfig",
    "MotionConfig",
    "NoiseConfig",
    "ObservationConfig",
    "ObstaclesConfig",
    "REWARD_VARIANTS",
    "RenderConfig",
    "RewardConfig",
    "Scenario",
    "ScenarioError",
    "WallSegment",
    "WallsConfig",
    "WorldConfig",
    "apply_overrides",
    "bundled_scenarios",
    "load_scenario",
    "parse_set_option",
    "scale_group_counts",
    "scenario_from_data",
]
