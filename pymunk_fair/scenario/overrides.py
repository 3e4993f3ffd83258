"""Overrides: dotted-path changes applied to a scenario's plain data before validation.

The same function serves ``load_scenario(..., **overrides)``, ``Scenario.override``, the
CLI's ``--set key.path=value`` and a trainer's own block (``train:``), so a key means the same
thing everywhere.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import Any

import yaml

from .errors import ScenarioError
from .schema import REWARD_VARIANTS

__all__ = ["apply_overrides", "parse_set_option"]


def apply_overrides(data: dict[str, Any], overrides: Mapping[str, Any]) -> None:
    """Apply ``overrides`` to the plain mapping ``data`` in place, before it is validated.

    Each key is a field path with ``.`` or ``__`` between names (``"reward.assignment"``,
    ``reward__assignment``); a number picks an item of a list of blocks (``"obstacles.1.radius"``).
    Missing blocks on the way are created; a mapping value merges into an existing block, any
    other value replaces the field (a deep copy, so ``data`` never shares the caller's objects).
    Between ``reward.variant`` and the two fields it stands for, the override wins. Raises
    ScenarioError ``override KEY: ...`` when the path crosses a value that is not a block or an
    index that is not in its list.
    """
    for key, value in overrides.items():
        path = key.replace("__", ".").split(".")
        node: Any = data
        for part in path[:-1]:
            if isinstance(node, list):  # a list of blocks (obstacle groups): an index
                node = _list_item(node, part, key)
                continue
            child = node.get(part) if isinstance(node, dict) else None
            if child is None:
                child = {}
                node[part] = child
            if not isinstance(child, (dict, list)):
                raise ScenarioError(f"override {key}: {part} is not a block")
            if isinstance(child, list) and not (child and isinstance(child[0], dict)):
                raise ScenarioError(f"override {key}: {part} is not a block")
            node = child
        last = path[-1]
        if isinstance(node, list):
            _list_item(node, last, key)  # checks the index
            last = int(last)
            current = node[last]
        else:
            current = node.get(last)
        if isinstance(value, Mapping) and isinstance(current, dict):
            merged = copy.deepcopy(current)
            apply_overrides(merged, value)
            node[last] = merged
        else:
            node[last] = copy.deepcopy(value)
        if len(path) >= 2 and path[-2] == "reward":
            _reconcile_variant(node, path[-1])


def _list_item(items: list[Any], part: str, key: str) -> Any:
    """``items[int(part)]`` for an override path, or a ScenarioError naming ``key``."""
    if not (part.isdigit() and int(part) < len(items)):
        raise ScenarioError(f"override {key}: {part!r} is not an index of a list of "
                            f"{len(items)} (0..{len(items) - 1})")
    return items[int(part)]


def _reconcile_variant(reward: dict[str, Any], changed: str) -> None:
    """The later word wins between ``reward.variant`` and the two fields it stands for.

    Overriding ``variant`` replaces a file's ``assignment``/``fairness_reward``; overriding one
    of those drops the file's ``variant`` (the other field keeps the value the variant meant).
    """
    if changed == "variant":
        reward.pop("assignment", None)
        reward.pop("fairness_reward", None)
    elif changed in ("assignment", "fairness_reward") and reward.get("variant") in REWARD_VARIANTS:
        assignment, fair_reward = REWARD_VARIANTS[reward.pop("variant")]
        reward.setdefault("assignment", assignment)
        reward.setdefault("fairness_reward", fair_reward)


def parse_set_option(text: str) -> tuple[str, Any]:
    """Parse a CLI ``--set key.path=value`` into (key, value); the value is read as YAML."""
    if "=" not in text:
        raise ScenarioError(f"--set {text}: expected key.path=value")
    key, raw = text.split("=", 1)
    key = key.strip()
    if not key:
        raise ScenarioError(f"--set {text}: empty key")
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError:
        value = raw
    return key, value
