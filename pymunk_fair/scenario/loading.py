"""Loading a scenario: by bundled name or path, from YAML text or plain data, with overrides.

Errors are :class:`ScenarioError` with one line ``FILE: field.path: what is wrong
(expected ...)``; YAML syntax errors carry the line and column.
"""

from __future__ import annotations

import importlib.resources
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from .error_messages import format_validation_error
from .errors import ScenarioError
from .overrides import apply_overrides
from .schema import Scenario
from .yaml_loader import MAX_FILE_BYTES, parse_yaml

__all__ = ["bundled_scenarios", "load_scenario", "scenario_from_data"]


def bundled_scenarios() -> list[str]:
    """Names of the scenarios shipped with the package (``load_scenario(name)`` loads them)."""
    root = importlib.resources.files("pymunk_fair.scenarios")
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".yaml"))


def _resolve(path_or_name: str | Path) -> tuple[str, str]:
    """Return (label for messages, YAML text)."""
    candidate = Path(path_or_name)
    if candidate.suffix in (".yaml", ".yml") or candidate.exists():
        if not candidate.is_file():
            raise ScenarioError(f"{candidate}: no such scenario file")
        size = candidate.stat().st_size
        if size > MAX_FILE_BYTES:
            raise ScenarioError(f"{candidate}: {size:,} bytes; a scenario file is at most "
                                f"{MAX_FILE_BYTES:,} bytes")
        raw = candidate.read_bytes()
        try:
            return str(candidate), raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise ScenarioError(f"{candidate}: not UTF-8 text (byte {exc.start} is "
                                f"0x{raw[exc.start]:02x}); save it as UTF-8") from None
    name = str(path_or_name)
    resource = importlib.resources.files("pymunk_fair.scenarios").joinpath(f"{name}.yaml")
    if not resource.is_file():
        known = ", ".join(bundled_scenarios())
        raise ScenarioError(f"{name}: no such scenario file or bundled scenario (bundled: {known})")
    return name, resource.read_text(encoding="utf-8")


def _validate(data: dict[str, Any], label: str) -> Scenario:
    """``data`` as a Scenario, or a one-line ScenarioError that starts with ``label``."""
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        raise ScenarioError(format_validation_error(exc, label)) from None


def scenario_from_data(data: Mapping[str, Any], label: str = "<data>") -> Scenario:
    """Validate a plain mapping (e.g. ``Scenario.model_dump()`` read back from a file) as a
    scenario; raises ScenarioError ``LABEL: field.path: what is wrong``."""
    if not isinstance(data, Mapping):
        raise ScenarioError(f"{label}: expected a mapping of blocks, got {type(data).__name__}")
    return _validate(dict(data), label)


def load_scenario(path_or_name: str | Path | Scenario, **overrides: Any) -> Scenario:
    """Load a scenario by bundled name (``"nav3"``) or YAML path, applying overrides.

    Overrides are keyword arguments with ``__`` or ``.`` between field names, e.g.
    ``load_scenario("nav3", reward__assignment="optimal")`` or
    ``load_scenario("nav3", **{"agents.count": 5})``; a mapping value merges into a block.

    Raises
    ------
    ScenarioError
        One line ``FILE: field.path: what is wrong``.
    """
    if isinstance(path_or_name, Scenario):
        return path_or_name.override(**overrides) if overrides else path_or_name
    label, text = _resolve(path_or_name)
    data = parse_yaml(text, label)
    if overrides:
        apply_overrides(data, overrides)
    scenario = _validate(data, label)
    return scenario
