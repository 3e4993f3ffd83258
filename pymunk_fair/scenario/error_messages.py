"""One-line messages for schema violations: ``LABEL: field.path: what is wrong (got ...)``.

pydantic reports every violation with its location and type; the scenario DSL shows the first
one, names the field by its dotted path in the file (without pydantic's union tags), lists
the keys a block accepts when a key is unknown, and says how many more there are.
"""

from __future__ import annotations

import reprlib
import typing
from typing import Any

from pydantic import BaseModel, ValidationError

from ..formation import (
    ArrowFormation,
    CircleFormation,
    CurveFormation,
    InfinityFormation,
    LineFormation,
    PointsFormation,
)
from .errors import FieldError
from .schema import OBSTACLE_TAGS, ObstaclesConfig, Scenario

__all__ = ["format_validation_error"]


def format_validation_error(exc: ValidationError, label: str) -> str:
    """The one line ``LABEL: field.path: what is wrong`` for the first of ``exc``'s errors,
    with ``(+K more)`` when there are others."""
    errors = exc.errors(include_url=False)
    first = errors[0]
    # Drop pydantic's union-branch tags (e.g. 'circle') only when they are not real keys.
    loc_path = tuple(first["loc"])
    if len(loc_path) > 1 and loc_path[0] == "obstacles" and loc_path[1] in OBSTACLE_TAGS:
        loc_path = loc_path[:1] + loc_path[2:]  # the union tag of obstacles: is not a key
    parts = [str(p) for p in loc_path]
    cause = (first.get("ctx") or {}).get("error")
    if isinstance(cause, FieldError):
        parts.append(cause.path)
    loc = ".".join(parts) or "top level"
    msg = first["msg"]
    kind = first["type"]
    if kind == "extra_forbidden":
        known = _known_fields(loc_path[:-1])
        msg = f"unknown key (expected one of: {', '.join(known)})" if known else "unknown key"
    elif kind == "missing":
        msg = "required field is missing"
    elif "input" in first and kind not in ("value_error", "assertion_error"):
        msg = f"{msg} (got {_short_repr(first['input'])})"
    msg = msg.replace("Value error, ", "")
    more = f" (+{len(errors) - 1} more)" if len(errors) > 1 else ""
    return f"{label}: {loc}: {msg}{more}"


def _short_repr(value: Any, limit: int = 40) -> str:
    """repr of ``value`` cut to ``limit`` characters, built without rendering all of a large
    input (reprlib stops after a few items of each container)."""
    short = reprlib.Repr()  # attributes, not keywords: Python 3.11's Repr takes none
    short.maxlevel, short.maxlist, short.maxtuple, short.maxdict = 2, 4, 4, 4
    short.maxstring = short.maxother = limit
    shown = short.repr(value)
    return shown if len(shown) <= limit else shown[: limit - 3] + "..."


def _known_fields(loc: tuple) -> list[str]:
    """Field names of the block at ``loc`` (for 'unknown key' messages); [] if not a model."""
    shapes = {
        m.model_fields["shape"].default: m
        for m in (CircleFormation, LineFormation, ArrowFormation, InfinityFormation,
                  PointsFormation, CurveFormation)
    }
    model: Any = Scenario
    for part in loc:
        if isinstance(part, int):
            continue
        if model == "formation":  # pydantic names the union branch by its shape tag
            model = shapes.get(part)
            continue
        if not (isinstance(model, type) and issubclass(model, BaseModel)):
            return []
        if part == "formation" and model is Scenario:
            model = "formation"
            continue
        if part == "obstacles" and model is Scenario:  # one block or a list of them
            model = ObstaclesConfig
            continue
        if part not in model.model_fields:
            return []
        annotation = model.model_fields[part].annotation
        candidates = [annotation, *typing.get_args(annotation)]
        # A list of blocks (agents.groups) inside an optional: the block's type.
        candidates += [a for c in candidates for a in typing.get_args(c)]
        models = [c for c in candidates if isinstance(c, type) and issubclass(c, BaseModel)]
        model = models[0] if models else None
    if isinstance(model, type) and issubclass(model, BaseModel):
        return list(model.model_fields)
    return []
