"""docs/scenarios.md lists every field of every block with its default."""

from pathlib import Path

import numpy as np
import pydantic
import pytest
import yaml

from pymunk_fair.formation.shapes import LandmarkMotion, _FormationBase
from pymunk_fair.placement import place
from pymunk_fair.scenario import (
    AgentGroupConfig,
    AppearConfig,
    CommunicationConfig,
    MotionConfig,
    NoiseConfig,
    ObstaclesConfig,
    Scenario,
    WallSegment,
    load_scenario,
)

DOC = (Path(__file__).resolve().parents[1] / "docs" / "scenarios.md").read_text()


def _rows(title: str) -> dict[str, str]:
    start = DOC.index(f"### `{title}`")
    rows = {}
    for line in DOC[start:].splitlines()[1:]:
        if line.startswith("###"):
            break
        if line.startswith("| ") and not line.startswith("| field"):
            cells = [c.strip() for c in line.strip("|").split("|")]
            rows[cells[0]] = cells[1]
    return rows


def _fmt(v):
    if v is None:
        return "null"
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, (tuple, list)):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return str(v)


BLOCKS = [(n, f.annotation) for n, f in Scenario.model_fields.items()
          if isinstance(f.annotation, type) and issubclass(f.annotation, pydantic.BaseModel)]
# obstacles: one block or a list of groups, each group an obstacles block.
BLOCKS += [("obstacles", ObstaclesConfig)]
BLOCKS += [("obstacles.motion", MotionConfig), ("walls.segments[]", WallSegment)]
BLOCKS += [("observation.noise", NoiseConfig), ("observation.communication", CommunicationConfig)]
BLOCKS += [("agents.groups[]", AgentGroupConfig)]
BLOCKS += [("formation", _FormationBase)]  # the fields every shape has (formations.md: the rest)
BLOCKS += [("formation.landmark_motion", LandmarkMotion), ("goals.appear", AppearConfig)]


@pytest.mark.parametrize("title, model", BLOCKS, ids=[b[0] for b in BLOCKS])
def test_every_field_documented_with_default(title, model):
    rows = _rows(title)
    assert set(rows) == set(model.model_fields)
    for name, field in model.model_fields.items():
        if field.default_factory is not None:
            value = field.default_factory()
            expected = "(block)" if isinstance(value, pydantic.BaseModel) else _fmt(value)
        elif field.is_required():
            expected = "required"
        else:
            expected = _fmt(field.default)
        assert rows[name] == expected, f"{title}.{name}"


def test_example_in_doc_is_valid(tmp_path):
    example = DOC.split("## A complete example")[1].split("```yaml")[1].split("```")[0]
    path = tmp_path / "example.yaml"
    path.write_text(example)
    sc = load_scenario(path)
    assert sc.name == yaml.safe_load(example)["name"] and sc.n_walls == 6
    for seed in range(3):
        place(sc, np.random.default_rng(seed))
