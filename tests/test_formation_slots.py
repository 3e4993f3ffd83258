"""Formation expected positions closer than two agent radii are refused (two agents would
fight for one slot), and the formation errors name their field."""

from __future__ import annotations

import numpy as np
import pytest

from pymunk_fair.env import FairNavEnv
from pymunk_fair.placement import PlacementError, place
from pymunk_fair.scenario import ScenarioError, bundled_scenarios, load_scenario, scenario_from_data


def _error(data) -> str:
    with pytest.raises(ScenarioError) as err:
        scenario_from_data(data, "f.yaml")
    msg = str(err.value)
    assert "\n" not in msg and "top level" not in msg
    return msg


def test_closed_curve_whose_samples_meet():
    # x = 0.5 cos 2t over [0, 2 pi): 8 samples go round twice, sample k meets sample k + 4.
    msg = _error({"agents": {"count": 8},
                  "formation": {"shape": "curve", "x": "0.5*cos(2*t)", "y": "0.5*sin(2*t)"}})
    assert msg == ("f.yaml: formation.curve: expected positions 0 and 4 are 0.000 apart at "
                   "(0.5, 0.0), closer than 2 x agents.radius = 0.1")


def test_points_listing_an_offset_twice():
    msg = _error({"formation": {"shape": "points",
                                "points": [[0.0, 0.0], [0.3, 0.1], [0.3, 0.1]]}})
    assert msg == ("f.yaml: formation.points: expected positions 1 and 2 are 0.000 apart at "
                   "(0.3, 0.1), closer than 2 x agents.radius = 0.1")
    near = _error({"formation": {"shape": "points", "points": [[0, 0], [0.3, 0], [0.36, 0]]}})
    assert "expected positions 1 and 2 are 0.060 apart at (0.3, 0.0) and (0.36, 0.0)" in near


def test_circle_with_too_many_agents_for_its_radius():
    msg = _error({"agents": {"count": 12}, "formation": {"shape": "circle", "radius": 0.15}})
    assert msg.startswith("f.yaml: formation.circle: expected positions 0 and 1 are 0.078 apart")
    assert msg.endswith("closer than 2 x agents.radius = 0.1")
    # The rule follows agents.radius.
    scenario_from_data({"agents": {"count": 12, "radius": 0.03},
                        "formation": {"shape": "circle", "radius": 0.15}})


def test_fixed_arrow_and_fixed_line_are_checked_in_the_schema():
    msg = _error({"formation": {"shape": "arrow", "spacing": 0.02, "half_angle": 0.3}})
    assert msg.startswith("f.yaml: formation.arrow: expected positions 0 and 1 are")
    msg = _error({"formation": {"shape": "line", "landmarks": [[0, 0], [0.1, 0]]}})
    assert "formation.line: expected positions 0 and 1 are 0.050 apart at (0.0, 0.0) and " \
           "(0.05, 0.0)" in msg


def test_exactly_two_radii_apart_is_allowed():
    # A line of length 0.2 for 3 agents: slots 0.1 apart (up to rounding) = 2 x 0.05.
    sc = scenario_from_data({"formation": {"shape": "line", "length": 0.2, "start": None}})
    for seed in range(10):
        place(sc, np.random.default_rng(seed))
    scenario_from_data({"formation": {"shape": "points", "points": [[0, 0], [0.1, 0], [0.2, 0]]}})


@pytest.mark.parametrize(
    "formation",
    [
        {"shape": "arrow", "spacing": 0.02, "half_angle": None},  # random angle
        {"shape": "line", "length": 0.1, "start": None},  # random ends
        {"shape": "line", "length": 0.1, "start": [0.0, 0.0]},  # random direction
    ],
    ids=["arrow", "line-random", "line-start"],
)
def test_shapes_drawn_per_episode_are_checked_at_placement(formation):
    sc = scenario_from_data({"formation": formation})  # the schema cannot know them
    with pytest.raises(PlacementError) as err:
        place(sc, np.random.default_rng(0))
    msg = str(err.value)
    assert msg.startswith(f"formation.{formation['shape']}: expected positions 0 and ")
    assert msg.endswith("closer than 2 x agents.radius = 0.1") and "\n" not in msg
    with pytest.raises(PlacementError):
        FairNavEnv(sc).reset(seed=1)


@pytest.mark.parametrize("name", [n for n in bundled_scenarios() if n.startswith("formation")])
@pytest.mark.parametrize("agents", [3, 5, 10])
def test_bundled_formations_keep_their_slots_apart(name, agents):
    sc = load_scenario(name, **{"agents.count": agents})
    for seed in range(20):
        place(sc, np.random.default_rng(seed))


def test_points_count_error_names_the_field():
    msg = _error({"formation": {"shape": "points",
                                "points": [[0, 0], [0.5, 0], [0, 0.5], [0.5, 0.5]]}})
    assert msg == "f.yaml: formation.points: has 4 points but agents.count is 3"


def test_close_slots_helpers():
    from pymunk_fair.formation import close_slots, slot_problem

    assert close_slots(np.zeros((1, 2)), 0.1) is None
    assert close_slots([[0, 0], [1, 0], [1, 0.05], [0, 0.01]], 0.1) == (0, 3, 0.01)
    assert slot_problem([[0, 0], [0.2, 0]], 0.05) is None
    assert slot_problem([[0, 0], [-0.0, 0.0]], 0.05) == (
        "expected positions 0 and 1 are 0.000 apart at (0.0, 0.0), closer than "
        "2 x agents.radius = 0.1")
