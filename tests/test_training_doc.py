"""docs/training.md's configuration table lists every field of ``TrainConfig`` with its
default and its description, so a new field cannot land undocumented."""

from __future__ import annotations

import json
from pathlib import Path

from pydantic import BaseModel

from agents.config import TrainConfig

DOC = Path(__file__).resolve().parents[1] / "docs" / "training.md"


def _fields(model: type[BaseModel], prefix: str = "train.") -> dict[str, tuple[str, str]]:
    rows = {}
    for name, info in model.model_fields.items():
        sub = info.annotation
        if isinstance(sub, type) and issubclass(sub, BaseModel):
            rows.update(_fields(sub, f"{prefix}{name}."))
            continue
        default = info.get_default(call_default_factory=True)
        shown = json.dumps(default) if default is None or isinstance(default, bool) \
            else str(default)
        rows[prefix + name] = (shown.strip('"'), info.description or "")
    return rows


def _table() -> dict[str, tuple[str, str]]:
    text = DOC.read_text().split("## Configuration", 1)[1].split("\n### ", 1)[0]
    rows = {}
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 3 and cells[0].startswith("train."):
            rows[cells[0]] = (cells[1], cells[2])
    return rows


def test_every_train_field_is_a_row_with_its_default_and_description():
    table = _table()
    fields = _fields(TrainConfig)
    assert sorted(table) == sorted(fields)
    for name, (default, description) in fields.items():
        assert table[name][0] == default, name
        # The doc may cut a description's cross-reference; its first sentence is there.
        assert table[name][1].split(";")[0].split(" (")[0] in description or \
            description.split(";")[0].split(" (")[0] in table[name][1], name
