"""Overrides: dotted paths applied to a scenario's plain data (``apply_overrides``, ``--set``)."""

import pytest

from pymunk_fair.scenario import ScenarioError, apply_overrides, load_scenario, parse_set_option


def test_variants_are_one_override_away():
    assert load_scenario("nav3").reward.variant_name == "FA+FR"
    for variant, assignment, fr in [
        ("RA", "random", False), ("OA", "optimal", False), ("FA", "fair", False),
    ]:
        r = load_scenario("nav3", reward__variant=variant).reward
        assert (r.assignment, r.fairness_reward, r.variant_name) == (assignment, fr, variant)
    r = load_scenario("nav3", **{"reward.assignment": "optimal"}).reward
    assert r.assignment == "optimal" and r.fairness_reward is True


def test_overrides_dotted_double_underscore_and_nested():
    a = load_scenario("nav3", **{"reward.fairness_lambda": 2})
    b = load_scenario("nav3", reward__fairness_lambda=2)
    c = load_scenario("nav3", reward={"fairness_lambda": 2})
    assert a.reward.fairness_lambda == b.reward.fairness_lambda == c.reward.fairness_lambda == 2
    assert c.reward.goal_reward == 30.0  # a mapping merges into the block
    sc = load_scenario("nav3").override(agents__count=5, goals__count=5)
    assert sc.n_agents == 5


def test_parse_set_option():
    assert parse_set_option("reward.fairness_lambda=2") == ("reward.fairness_lambda", 2)
    assert parse_set_option("reward.clip=[-60, 31]") == ("reward.clip", [-60, 31])
    assert parse_set_option("reward.variant=FA+FR") == ("reward.variant", "FA+FR")
    with pytest.raises(ScenarioError, match="expected key.path=value"):
        parse_set_option("reward.fairness_lambda")


def test_apply_overrides_on_plain_data():
    data = {"reward": {"goal_reward": 30.0}, "obstacles": [{"count": 1}, {"count": 2}]}
    given = {"points": [[0.0, 0.0]]}
    apply_overrides(data, {"reward.fairness_lambda": 2, "world__size": 3.0,
                           "obstacles.1.radius": 0.1, "agents": given})
    assert data == {
        "reward": {"goal_reward": 30.0, "fairness_lambda": 2},
        "world": {"size": 3.0},  # a missing block is created
        "obstacles": [{"count": 1}, {"count": 2, "radius": 0.1}],
        "agents": {"points": [[0.0, 0.0]]},
    }
    given["points"].append([1.0, 1.0])
    assert data["agents"] == {"points": [[0.0, 0.0]]}  # a copy of the caller's value


def test_apply_overrides_reconciles_the_variant():
    data = {"reward": {"variant": "OA"}}
    apply_overrides(data, {"reward.fairness_reward": True})
    assert data == {"reward": {"assignment": "optimal", "fairness_reward": True}}
    apply_overrides(data, {"reward.variant": "FA"})
    assert data == {"reward": {"variant": "FA"}}


@pytest.mark.parametrize(
    "data, key, message",
    [
        ({"reward": 3}, "reward.x", "override reward.x: reward is not a block"),
        ({"walls": {"segments": []}}, "walls.segments.thickness",
         "override walls.segments.thickness: segments is not a block"),
        ({"obstacles": [{"count": 1}]}, "obstacles.3.radius",
         "override obstacles.3.radius: '3' is not an index of a list of 1 (0..0)"),
    ],
)
def test_apply_overrides_refuses_a_path_through_a_value(data, key, message):
    with pytest.raises(ScenarioError) as err:
        apply_overrides(data, {key: 1})
    assert str(err.value) == message
