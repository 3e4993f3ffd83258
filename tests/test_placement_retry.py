"""Placement that works once works every time: a scenario whose placement could give up is
refused before its first episode, and the rare unlucky draw during training is retried with
the generator's next draws (counted), so a long run does not die at an arbitrary update."""

from __future__ import annotations

import hashlib
import logging
import math

import numpy as np
import pytest

import pymunk_fair.placement as placement
from pymunk_fair.env import FairNavEnv
from pymunk_fair.placement import (
    MAX_FAILURE_CHANCE,
    MAX_PLACEMENT_RETRIES,
    PlacementError,
    failure_bound,
    place,
    place_episode,
    placement_problem,
)
from pymunk_fair.scenario import bundled_scenarios, load_scenario
from pymunk_fair.vector import make_vector_env

#: 25 agents 0.105 apart in a 0.6 x 0.6 box: about one placement in ten gives up (seeds 0, 1
#: and 2 place, seed 16 does not), so three trial episodes said nothing.
NOW_AND_THEN = {"agents.count": 25, "goals.count": 25, "obstacles.count": 0,
                "agents.region": [[-0.3, -0.3], [0.3, 0.3]]}


def test_a_scenario_that_fails_now_and_then_is_refused_before_its_first_episode():
    sc = load_scenario("nav3", **NOW_AND_THEN)
    for seed in (0, 1, 2):  # what three trial episodes saw: they placed
        placement._place(sc, np.random.default_rng(seed))
    with pytest.raises(PlacementError):
        placement._place(sc, np.random.default_rng(16))
    # Now the first placement, whatever its seed, says so in one line, before any draw.
    rng = np.random.default_rng(0)
    state = rng.bit_generator.state
    with pytest.raises(PlacementError) as err:
        place(sc, rng)
    msg = str(err.value)
    assert err.value.certain and "\n" not in msg
    assert msg.startswith("agents: could not place 25 bodies in region [-0.3, -0.3]..[0.3, 0.3]")
    assert "trial placement" in msg
    assert rng.bit_generator.state == state  # nothing drawn from the env's generator


def test_validate_refuses_a_scenario_that_fails_now_and_then(tmp_path):
    import yaml
    from typer.testing import CliRunner

    from agents.cli import app

    data = {"agents": {"count": 25, "region": [[-0.3, -0.3], [0.3, 0.3]]},
            "goals": {"count": 25}, "obstacles": {"count": 0}}
    path = tmp_path / "crowded.yaml"
    path.write_text(yaml.safe_dump(data))
    out = CliRunner().invoke(app, ["validate", str(path)])
    assert out.exit_code == 2
    assert "agents: could not place 25 bodies" in out.output


def test_a_spread_out_scenario_is_vouched_for_by_the_bound_and_a_dense_one_by_trials():
    assert failure_bound(load_scenario("nav10")) < 1e-12
    # 24 agents in the box: too dense for the bound, but no trial placement gives up.
    dense = load_scenario("nav3", **{**NOW_AND_THEN, "agents.count": 24, "goals.count": 24})
    assert failure_bound(dense) == 1.0
    assert placement_problem(dense) is None
    # The bound itself: 3 agents whose two placed ones' keep-out discs (radius 0.105) can
    # cover 99% of their box: each candidate passes with a chance of at least 1%.
    side = math.sqrt(2 * math.pi * 0.105**2 / 0.99)
    sc = load_scenario("formation-circle", **{
        "agents.region": [[-side / 2, -side / 2], [side / 2, side / 2]]})
    assert failure_bound(sc) == pytest.approx(3 * 0.99**2048, rel=1e-9)
    assert failure_bound(sc) < MAX_FAILURE_CHANCE


@pytest.mark.parametrize("name", bundled_scenarios())
def test_every_bundled_scenario_is_vouched_for_by_the_bound(name):
    # No trial placements (and no change to any draw) for the bundled scenarios.
    assert failure_bound(load_scenario(name)) <= MAX_FAILURE_CHANCE


def _layout_digest(sc, seeds=range(3)) -> str:
    h = hashlib.sha256()
    for seed in seeds:
        layout = place(sc, np.random.default_rng(seed))
        for field in ("agents", "targets", "landmarks", "obstacles", "wall_starts", "wall_ends",
                      "wall_thickness"):
            h.update(np.ascontiguousarray(getattr(layout, field), dtype=np.float64).tobytes())
    return h.hexdigest()[:16]


@pytest.mark.parametrize(("name", "digest"), [
    ("nav3", "97b0531354ab4cf7"),
    ("nav10", "d508ff373edc06ae"),
    ("formation-circle", "5aa4a4390d936c71"),
    ("nav3-walls", "9ad043bfc2126732"),
    ("nav10-walls", "271043f640ff077f"),
    ("formation-line", "b0fc42df1f71fa53"),
])
def test_bundled_layouts_are_bit_identical_to_the_shipped_models_own(name, digest):
    # The layouts the shipped models were trained and evaluated on (seeds 0, 1, 2).
    assert _layout_digest(load_scenario(name)) == digest


class _FailOn:
    """Makes placement give up at the given calls (0-based), as an unlucky draw would."""

    def __init__(self, monkeypatch, calls):
        self.calls = set(calls)
        self.count = 0
        real = placement._place

        def flaky(scenario, rng):
            k = self.count
            self.count += 1
            layout = real(scenario, rng)  # draws what a real placement draws
            if k in self.calls:
                raise PlacementError("agents: could not place 3 bodies (unlucky)")
            return layout

        monkeypatch.setattr(placement, "_place", flaky)


def test_a_reset_whose_placement_gives_up_is_retried_with_the_next_draws(monkeypatch, caplog):
    clean = FairNavEnv("nav3")
    clean.reset(seed=5)
    _FailOn(monkeypatch, [0])
    env = FairNavEnv("nav3")
    with caplog.at_level(logging.WARNING, logger="pymunk_fair.placement"):
        obs, _ = env.reset(seed=5)
    assert env.world.placement_retries == 1
    assert env._core.layouts[0].retries == 1
    assert any("retrying with the next draws (retry 1 of 10)" in r.getMessage()
               for r in caplog.records)
    # The retry drew the generator's next layout, not the first one again.
    assert not np.array_equal(env.world.agent_pos, clean.world.agent_pos)
    # The same seed gives the same retried episode.
    again = FairNavEnv("nav3")
    _FailOn(monkeypatch, [0])
    obs2, _ = again.reset(seed=5)
    np.testing.assert_array_equal(again.world.agent_pos, env.world.agent_pos)
    for agent in obs:
        np.testing.assert_array_equal(obs[agent]["ego"], obs2[agent]["ego"])


def test_an_auto_reset_during_training_survives_a_placement_that_gives_up(monkeypatch):
    # Four envs of nav3 for 60 steps: the episodes of 25 steps end twice; the placements of the
    # first auto-reset (calls 4 to 7) give up once each.
    _FailOn(monkeypatch, [4, 6])
    envs = make_vector_env("nav3", 4, seed=0)
    envs.reset()
    rng = np.random.default_rng(0)
    ended = 0
    for _ in range(60):
        out = envs.step(rng.integers(0, 5, (4, 3)))
        ended += int(out.ended.sum())
    assert ended >= 8
    assert envs.placement_retries == 2
    assert sum(w.placement_retries for w in envs.core.worlds) == 2


def test_a_placement_that_keeps_giving_up_ends_with_one_line(monkeypatch):
    _FailOn(monkeypatch, range(100))
    with pytest.raises(PlacementError) as err:
        place_episode(load_scenario("nav3"), np.random.default_rng(0))
    msg = str(err.value)
    assert msg.endswith(f"(and again on {MAX_PLACEMENT_RETRIES} retries with the next draws)")
    assert "\n" not in msg


def test_a_certain_failure_is_not_retried(monkeypatch):
    # Listed agent and obstacle positions that overlap fail whatever the draws.
    sc = load_scenario("nav3", **{"agents.count": None, "agents.points": [[0.0, 0.0]],
                                  "goals.count": None, "goals.points": [[0.5, 0.5]],
                                  "obstacles.count": None, "obstacles.points": [[0.05, 0.0]]})
    calls = []
    real = placement._place
    monkeypatch.setattr(placement, "_place", lambda s, r: calls.append(1) or real(s, r))
    with pytest.raises(PlacementError, match=r"^agents.points: agent 0 at \(0.0, 0.0\) overlaps"):
        place_episode(sc, np.random.default_rng(0))
    assert len(calls) <= 2  # the scenario's one check (a trial) and no retry


# ---------------------------------------------------------------------------------------------
# Long placement runs (fuzz): whatever the check accepts places in every episode.


def _crowded(rng: np.random.Generator) -> dict:
    def pick(*values):
        return values[int(rng.integers(len(values)))]

    r = pick(0.01, 0.05, 0.1)
    size = pick(1.0, 2.0, 4.0)
    n = int(pick(5, 20, 60, 120))
    return {
        "world": {"size": size, "bounds": pick("none", "walls"), "substeps": 16},
        "agents": {"count": n, "radius": r, "min_spacing": 2 * r * pick(1.0, 1.3),
                   "obstacle_clearance": pick(0.0, 0.2), "region_scale": pick(0.5, 1.0)},
        "goals": {"count": n, "min_spacing": pick(0.0, 2 * r), "region_scale": pick(0.5, 0.8)},
        "obstacles": {"count": int(pick(0, 5, 20)), "radius": pick(0.02, 0.1),
                      "min_spacing": pick(0.0, 0.2)},
        "walls": {"random_count": int(pick(0, 2, 6)), "thickness": pick(0.01, 0.1),
                  "clearance": pick(0.0, 0.01)},
    }


def test_every_scenario_the_check_accepts_places_in_a_long_run():
    from pymunk_fair.scenario import Scenario

    rng = np.random.default_rng(11)
    accepted = refused = placed = 0
    for _ in range(30):
        try:
            sc = Scenario.model_validate(_crowded(rng))
        except ValueError:
            continue
        stream = np.random.default_rng(int(rng.integers(1 << 30)))
        try:
            place(sc, stream)
        except PlacementError as exc:
            assert exc.certain  # refused by the check, before any draw
            refused += 1
            continue
        accepted += 1
        for _ in range(100 if sc.n_agents <= 20 else 20):
            layout = place(sc, stream)  # one env's stream, episode after episode
            d = np.linalg.norm(layout.agents[:, None] - layout.agents[None], axis=-1)
            assert d[~np.eye(sc.n_agents, dtype=bool)].min() >= 2 * sc.agents.radius
            placed += 1
    assert accepted >= 8 and refused >= 3 and placed >= 500, (accepted, refused, placed)


def test_training_reports_the_placement_retries_in_its_stats(monkeypatch, tmp_path):
    """A placement that gives up during training costs nothing but a redraw, and the trainer
    logs how many there were (train/placement_retries)."""
    from agents.config import train_config
    from agents.train import train

    # 8 envs: the reset draws placements 0 to 7; 4 and 9 give up once each.
    _FailOn(monkeypatch, [4, 9])
    logged = []

    class Logger:
        def add_scalar(self, tag, value, step):
            logged.append((tag, value))

        def flush(self):
            pass

        def close(self):
            pass

    sc = load_scenario("nav2-open")
    result = train(sc, train_config(sc, total_steps=400, eval_every=0, num_envs=8,
                                    rollout_steps=25), tmp_path / "r", logger=Logger())
    assert result.env_steps == 400
    retries = [v for tag, v in logged if tag == "train/placement_retries"]
    assert retries and retries[-1] == 2.0
