"""The hardened YAML reader of scenario files: every refusal is one line with its position."""

import pytest

from pymunk_fair.scenario import ScenarioError
from pymunk_fair.scenario.yaml_loader import MAX_ALIASES, MAX_DEPTH, parse_yaml

ALIASES = "x: &a [1]\n" + "".join(f"y{i}: *a\n" for i in range(MAX_ALIASES + 1))


@pytest.mark.parametrize(
    "text, message",
    [
        ("a: 1\na: 2\n", "f.yaml: line 2, column 1: YAML: duplicate key 'a'"),
        (ALIASES, f"f.yaml: line {MAX_ALIASES + 2}, column 7: YAML: more than {MAX_ALIASES} "
                  "aliases (*name)"),
        ("a: " + "[" * (MAX_DEPTH + 10), "f.yaml: line 1, column 53: YAML: nested deeper than "
                                         f"{MAX_DEPTH} levels"),
        ("a: [1\n", "f.yaml: line 2, column 1: YAML syntax error: expected ',' or ']', but got "
                    "'<stream end>'"),
        ("- 1\n", "f.yaml: top level: expected a mapping of blocks, got list"),
        ("a: !!python/object:os.system x\n", "f.yaml: line 1, column 4: YAML: could not "
         "determine a constructor for the tag 'tag:yaml.org,2002:python/object:os.system'"),
    ],
)
def test_refusals_are_one_line_with_position(text, message):
    with pytest.raises(ScenarioError) as err:
        parse_yaml(text, "f.yaml")
    assert str(err.value) == message


def test_plain_mappings_are_read():
    assert parse_yaml("", "f.yaml") == {}
    assert parse_yaml("x: &a [1]\ny: *a\n", "f.yaml") == {"x": [1], "y": [1]}
    assert parse_yaml("agents: {count: 3}\n", "f.yaml") == {"agents": {"count": 3}}
