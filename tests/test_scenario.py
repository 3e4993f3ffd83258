"""Scenario DSL: loading by name or path, validation errors, the train block, placement limits."""

import numpy as np
import pytest

from pymunk_fair.placement import MAX_TRIES_PER_BODY, PlacementError, place
from pymunk_fair.scenario import (
    Scenario,
    ScenarioError,
    bundled_scenarios,
    load_scenario,
)


def _write(tmp_path, text, name="s.yaml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_bundled_by_name_and_by_path(tmp_path):
    by_name = load_scenario("nav7")
    assert by_name.n_agents == 7 and by_name.n_goals == 7 and by_name.n_obstacles == 3
    path = _write(tmp_path, "agents: {count: 4}\n")
    assert load_scenario(path).n_agents == 4
    assert load_scenario(str(path)).n_goals == 4  # goals default to one per agent


def test_empty_file_is_the_paper_training_setting(tmp_path):
    sc = load_scenario(_write(tmp_path, ""))
    assert (sc.n_agents, sc.n_goals, sc.n_obstacles) == (3, 3, 3)
    assert sc.reward.variant_name == "FA+FR"
    assert sc.world.size == 2.0 and sc.world.dt == 0.1 and sc.episode.length == 25
    assert sc.observation.sensing_radius == 1.0 and sc.observation.ego_goals == 2
    assert sc.reward.fairness_shift == 5.0 and sc.reward.goal_reward == 30.0


@pytest.mark.parametrize("name", bundled_scenarios())
def test_every_bundled_scenario_places(name):
    sc = load_scenario(name)
    for seed in range(5):
        layout = place(sc, np.random.default_rng(seed))
        assert layout.agents.shape == (sc.n_agents, 2)
        assert layout.targets.shape == (sc.n_goals, 2)


@pytest.mark.parametrize(
    "text, fragment",
    [
        ("agents: {cuont: 3}\n", "agents.cuont: unknown key"),
        ("agents: {count: -2}\n", "agents.count: Input should be greater than or equal to 1"),
        ("agents: {count: 0}\n", "agents.count"),
        ("agents: {count: three}\n", "agents.count: Input should be a valid integer"),
        ("agents: {radius: 0}\n", "agents.radius: Input should be greater than 0"),
        ("obstacles: {radius: -0.1}\n", "obstacles.radius"),
        ("goals: {count: 2}\n", "goals.count: 2 is smaller than agents.count 3"),
        ("reward: {assignment: greedy}\n", "reward.assignment"),
        ("reward: {variant: OA, assignment: fair}\n", "variant OA means assignment='optimal'"),
        ("world: {dt: 0}\n", "world.dt"),
        ("walls: {segments: [{start: [0, 0], end: [0, 0]}]}\n", "walls.segments.0"),
        ("formation: {shape: hexagon}\n", "formation"),
        ("formation: {shape: circle, radius: -1}\n", "formation.circle.radius"),
        ("agents: {region: [[1, 1], [0, 0]]}\n", "agents: Value error, region must be"),
        ("[1, 2]\n", "top level: expected a mapping"),
        ("bogus_block: 1\n", "bogus_block: unknown key"),
    ],
)
def test_validation_errors_name_file_and_field(tmp_path, text, fragment):
    path = _write(tmp_path, text)
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    msg = str(err.value)
    assert msg.startswith(f"{path}: ")
    assert fragment.replace("Value error, ", "") in msg
    assert "\n" not in msg


def test_yaml_syntax_error_has_line_and_column(tmp_path):
    path = _write(tmp_path, "agents:\n  count: 3\n  radius: [0.05\n")
    with pytest.raises(ScenarioError, match=r"line \d+, column \d+: YAML syntax error"):
        load_scenario(path)


def test_missing_file_and_unknown_name():
    with pytest.raises(ScenarioError, match="no such scenario file"):
        load_scenario("does/not/exist.yaml")
    with pytest.raises(ScenarioError, match="bundled: .*nav3"):
        load_scenario("nav99")


def test_region_too_small_gives_up_with_a_message():
    sc = load_scenario(
        "nav3", **{"agents.count": 50, "goals.count": 50, "agents.region": [[0, 0], [0.2, 0.2]]}
    )
    with pytest.raises(PlacementError) as err:
        place(sc, np.random.default_rng(0))
    msg = str(err.value)
    assert msg.startswith("agents: could not place 50 bodies")
    assert f"after {MAX_TRIES_PER_BODY} tries" in msg


def test_fixed_points_are_used_as_given():
    sc = load_scenario(
        "nav3",
        **{
            "agents.count": None, "agents.points": [[0.1, 0.2], [0.3, 0.4]],
            "goals.count": None, "goals.points": [[-0.5, 0.5], [0.5, -0.5]],
            "obstacles.count": None, "obstacles.points": [[0.0, -0.9]],
        },
    )
    layout = place(sc, np.random.default_rng(0))
    np.testing.assert_array_equal(layout.agents, [[0.1, 0.2], [0.3, 0.4]])
    np.testing.assert_array_equal(layout.targets, [[-0.5, 0.5], [0.5, -0.5]])
    np.testing.assert_array_equal(layout.obstacles, [[0.0, -0.9]])


def test_reference_placement_rules_hold():
    sc = load_scenario("nav10-walls")
    for seed in range(20):
        lay = place(sc, np.random.default_rng(seed))
        assert np.abs(lay.obstacles).max() <= 0.8
        assert np.abs(lay.targets).max() <= 0.8
        assert np.abs(lay.agents).max() <= 1.0
        d_aa = np.linalg.norm(lay.agents[:, None] - lay.agents[None], axis=-1)
        assert d_aa[np.triu_indices(10, 1)].min() >= 0.105
        d_gg = np.linalg.norm(lay.targets[:, None] - lay.targets[None], axis=-1)
        assert d_gg[np.triu_indices(10, 1)].min() >= 0.12
        d_ao = np.linalg.norm(lay.agents[:, None] - lay.obstacles[None], axis=-1)
        assert d_ao.min() >= 0.2
        # Two walls mirrored at +-wp, each horizontal or vertical, half length in [0.1, 0.4].
        assert len(lay.wall_starts) == 2
        mid = (lay.wall_starts + lay.wall_ends) / 2
        axis_pos = np.abs(mid).max(axis=1)
        assert np.allclose(axis_pos[0], axis_pos[1]) and 0.2 <= axis_pos[0] <= 0.9
        half = np.linalg.norm(lay.wall_ends - lay.wall_starts, axis=1) / 2
        assert ((half >= 0.1) & (half <= 0.4)).all()


def test_world_size_scales_default_regions():
    sc = load_scenario("nav3", **{"world.size": 3.0})
    lay = place(sc, np.random.default_rng(0))
    big = max(np.abs(place(sc, np.random.default_rng(s)).targets).max() for s in range(30))
    assert big > 0.8  # goals now spread over 0.8 x 1.5
    assert np.abs(lay.targets).max() <= 1.2


def test_scenario_model_is_typed():
    assert isinstance(load_scenario("formation-line"), Scenario)
    assert load_scenario("formation-line").n_goals == 3


def test_train_block_is_stored_and_passed_on_unread(tmp_path):
    # Keys no trainer knows are kept too: the env checks only that train is a mapping.
    text = "train: {epochs: 4, anything: {nested: [1, 2]}}\n"
    sc = load_scenario(_write(tmp_path, text))
    assert sc.train == {"epochs": 4, "anything": {"nested": [1, 2]}}
    assert Scenario.model_validate(sc.model_dump()).train == sc.train
    assert load_scenario("nav3").train is None
    sc = load_scenario(_write(tmp_path, text), **{"train.epochs": 8, "train.lr": 0.1})
    assert sc.train == {"epochs": 8, "anything": {"nested": [1, 2]}, "lr": 0.1}
    with pytest.raises(ScenarioError, match=r"s\.yaml: train: Input should be a valid dictionary"):
        load_scenario(_write(tmp_path, "train: [1, 2]\n"))
