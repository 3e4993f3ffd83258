"""The two errors of the scenario DSL."""

from __future__ import annotations

__all__ = ["FieldError", "ScenarioError"]


class ScenarioError(ValueError):
    """A scenario that cannot be loaded, validated or placed; the message is one line."""


class FieldError(ValueError):
    """A cross-field check that fails at ``path`` (dotted, from the block that raises it);
    the error message then names that field instead of the enclosing block."""

    def __init__(self, path: str, message: str) -> None:
        super().__init__(message)
        self.path = path
