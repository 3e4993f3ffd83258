"""docs/observations.md against the code: field tables, dict keys, sizes, actions, info keys."""

import re
from pathlib import Path

import numpy as np
import pytest

import pymunk_fair
from pymunk_fair.core import DIRECTIONS
from pymunk_fair.env import INFO_KEYS
from pymunk_fair.observation import EGO_FIELDS, ENTITY_TYPES, NODE_FIELDS

DOC = (Path(__file__).resolve().parents[1] / "docs" / "observations.md").read_text()


def _table(heading: str) -> list[list[str]]:
    """Rows (cells) of the first table after ``heading``."""
    start = DOC.index(heading)
    rows = []
    for line in DOC[start:].splitlines()[1:]:
        if line.startswith("#") and rows:
            break
        if line.startswith("|") and not set(line) <= set("|- "):
            rows.append([c.strip() for c in line.strip("|").split("|")])
        elif rows and not line.startswith("|"):
            break
    return rows[1:]  # drop the header row


def test_ego_table_matches_code():
    rows = _table("## Ego vector")
    assert [int(r[0]) for r in rows] == list(range(len(EGO_FIELDS(2))))
    assert tuple(r[1] for r in rows) == EGO_FIELDS(2)


def test_node_table_matches_code():
    rows = _table("### Node features")
    assert [int(r[0]) for r in rows] == list(range(len(NODE_FIELDS)))
    assert tuple(r[1] for r in rows) == NODE_FIELDS
    assert tuple(f"type_{t}" for t in ENTITY_TYPES) == NODE_FIELDS[7:]


def test_info_table_matches_code():
    rows = _table("## Infos")
    assert tuple(r[0] for r in rows) == INFO_KEYS


def test_action_table_matches_code():
    rows = _table("## Actions")
    names = {"no-op": (0, 0), "+x": (1, 0), "−x": (-1, 0), "+y": (0, 1), "−y": (0, -1)}
    assert [int(r[0]) for r in rows] == list(range(len(DIRECTIONS)))
    for r in rows:
        assert tuple(DIRECTIONS[int(r[0])]) == names[r[1]]


def test_dict_table_matches_spaces():
    rows = {r[0]: r for r in _table("## Observation dict")}
    for name in ("nav3", "nav10", "nav3-walls", "formation-line"):
        env = pymunk_fair.parallel_env(name)
        space = env.observation_space("agent_0")
        assert set(rows) == set(space.spaces)
        m, emax = env.sizes.max_nodes, env.sizes.max_edges
        k = env.scenario.observation.ego_goals
        for key, (_, shape, dtype, _) in rows.items():
            expected = eval(shape, {"M": m, "Emax": emax, "K": k})  # noqa: S307 - our own doc
            assert space[key].shape == tuple(expected), key
            assert space[key].dtype == np.dtype(dtype), key
        obs, _ = env.reset(seed=0)
        assert space.contains(obs["agent_0"])


@pytest.mark.parametrize("name, m, emax", [("nav3", 9, 24), ("nav10", 23, 220), ("nav3-walls", 11, 30)])
def test_quoted_sizes(name, m, emax):
    env = pymunk_fair.parallel_env(name)
    assert (env.sizes.max_nodes, env.sizes.max_edges) == (m, emax)
    assert re.search(rf"{re.escape(name)}[^.]*M = {m}, Emax = {emax}", DOC)


def test_flat_layout_matches_doc():
    env = pymunk_fair.parallel_env("nav3", **{"observation.mode": "flat"})
    m = env.sizes.max_nodes
    assert env.observation_space("agent_0").shape == ((4 + 3 * 2) + (m - 1) * 12,)
    flat, _ = env.reset(seed=5)
    ref = pymunk_fair.parallel_env("nav3")
    d, _ = ref.reset(seed=5)
    a = d["agent_0"]
    np.testing.assert_array_equal(flat["agent_0"][:10], a["ego"])
    np.testing.assert_array_equal(flat["agent_0"][10 : 10 + (m - 1) * 11], a["nodes"][1:].ravel())
    np.testing.assert_array_equal(flat["agent_0"][10 + (m - 1) * 11 :], a["node_mask"][1:])
