"""reward.fairness: the four fairness measures in R_fair (cv, jain, gini, maxmin), their
shaping and defaults, their validation, and the episode metrics fairness_jain, fairness_gini
and fairness_maxmin (docs/scenarios.md, Reward)."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from pymunk_fair.env import FairNavEnv
from pymunk_fair.fairness import (
    DEFAULT_SLOPES,
    DEFAULT_THRESHOLDS,
    FAIRNESS_MEASURES,
    fairness_index,
    fairness_reward,
    gini,
    ginis,
    jain_index,
    jain_indices,
    maxmin_ratio,
    maxmin_ratios,
    measure_indices,
    measure_reward,
)
from pymunk_fair.scenario import Scenario, ScenarioError, load_scenario
from pymunk_fair.vector import make_vector_env

#: Only the fairness term left in the reward: it is then R_fair exactly (-0 * dist + R_fair
#: + 0 - 0 changes no bit), so a rollout's rewards can be checked against the formula.
ONLY_FAIRNESS = {"reward__distance_scale": 0.0, "reward__goal_reward": 0.0,
                 "reward__collision_penalty": 0.0}
METRIC_OF = {"cv": "fairness", "jain": "fairness_jain", "gini": "fairness_gini",
             "maxmin": "fairness_maxmin"}


def _scalar(measure: str, d: np.ndarray) -> float:
    return {"cv": fairness_index, "jain": jain_index, "gini": gini,
            "maxmin": maxmin_ratio}[measure](d)


@functools.cache
def _shaping(measure: str) -> tuple[float, float]:
    """The measure's default (threshold, slope), as a scenario resolves them (loading a
    scenario is the slow part, so once per measure)."""
    return load_scenario("nav3", reward__fairness=measure).reward.fairness_shaping()


def _reward_of(d: np.ndarray, measure: str, scale: float = 1.0) -> float:
    threshold, slope = _shaping(measure)
    return measure_reward(_scalar(measure, d), measure, scale, threshold, slope)


# ------------------------------------------------------------------------------ validation
@pytest.mark.parametrize(
    "overrides, field",
    [
        ({"reward__fairness": "theil"}, "reward.fairness"),
        ({"reward__fairness": "jain", "reward__fairness_threshold": 1.5},
         "reward.fairness_threshold"),
        ({"reward__fairness": "gini", "reward__fairness_threshold": -0.1},
         "reward.fairness_threshold"),
        ({"reward__fairness_threshold": 0.5}, "reward.fairness_threshold"),  # cv: shift is tau0
        ({"reward__fairness": "maxmin", "reward__fairness_shift": 3.0}, "reward.fairness_shift"),
        ({"reward__fairness": "jain", "reward__fairness_slope": 0.0}, "reward.fairness_slope"),
        ({"reward__fairness_slope": -1.0}, "reward.fairness_slope"),
        ({"reward__fairness_slope": 1e5}, "reward.fairness_slope"),
    ],
)
def test_bad_settings_give_one_line_naming_the_field(overrides, field):
    with pytest.raises(ScenarioError) as err:
        load_scenario("nav3", **overrides)
    message = str(err.value)
    assert "\n" not in message
    assert message.startswith(f"nav3: {field}: "), message


def test_defaults_and_a_dumped_scenario_loads_again():
    rw = load_scenario("nav3").reward
    assert (rw.fairness, rw.fairness_threshold, rw.fairness_slope) == ("cv", None, None)
    assert rw.fairness_shaping() == (5.0, 1.0)
    sc = load_scenario("nav3", reward__fairness="gini", reward__fairness_slope=20.0)
    assert sc.reward.fairness_shaping() == (0.1, 20.0)
    again = Scenario.model_validate(sc.model_dump(mode="json"))  # a run record's scenario
    assert again.reward == sc.reward
    sc = load_scenario("nav3", reward__fairness="maxmin", reward__fairness_threshold=0.5)
    assert sc.reward.fairness_shaping() == (0.5, 18.0)


# ------------------------------------------------------------------ the shaping's defaults
def test_default_thresholds_sit_at_cv_0_2_of_the_reference_distribution():
    # Half the agents at 0.8, half at 1.2 (mu 1, c = 0.2): CV 0.2, F = 5 (minus epsilon).
    d = np.array([0.8, 1.2] * 4)
    assert d.std() / d.mean() == pytest.approx(0.2, abs=1e-15)
    assert DEFAULT_THRESHOLDS["jain"] == 1.0 / 1.04
    assert jain_index(d) == pytest.approx(DEFAULT_THRESHOLDS["jain"], abs=1e-15)
    assert gini(d) == pytest.approx(DEFAULT_THRESHOLDS["gini"], abs=1e-15)
    assert maxmin_ratio(d) == pytest.approx(DEFAULT_THRESHOLDS["maxmin"], abs=1e-15)
    for measure in ("jain", "gini", "maxmin"):
        assert abs(_reward_of(d, measure)) < 1e-12, measure
    assert abs(_reward_of(d, "cv")) < 3e-3  # epsilon: F is 1 / (0.2 + 1e-4) = 5 - 2.5e-3


@pytest.mark.parametrize("measure", FAIRNESS_MEASURES)
def test_default_slopes_match_the_papers_slope_in_f_at_the_threshold(measure):
    # Along the reference family (CV = c = 1/F), dR/dF at F = 5 is lambda for every measure.
    def reward_at(f: float) -> float:
        c = 1.0 / f
        return _reward_of(np.array([1.0 - c, 1.0 + c] * 3), measure, scale=2.0)

    f = 5.0  # 1 / |dm/dF| at F = 5 (docs/scenarios.md: why these slopes)
    expected = {"cv": 1.0, "jain": (f**2 + 1) ** 2 / (2 * f), "gini": 2 * f**2,
                "maxmin": (f + 1) ** 2 / 2}
    assert DEFAULT_SLOPES[measure] == pytest.approx(expected[measure], rel=1e-12)
    h = 1e-4
    slope = (reward_at(5.0 + h) - reward_at(5.0 - h)) / (2 * h)
    # cv's epsilon makes its F 1/(CV + 1e-4): its slope in 1/CV is 0.1 % lower.
    assert slope == pytest.approx(2.0, rel=2e-3 if measure == "cv" else 1e-6), measure


# ---------------------------------------------------------------------- property checks
@pytest.mark.parametrize("measure", FAIRNESS_MEASURES)
def test_equal_distances_give_the_largest_reward(measure):
    rng = np.random.default_rng(4)
    equal = _reward_of(np.full(5, 0.7), measure, scale=3.0)
    others = [_reward_of(rng.random(5) * 2.0, measure, scale=3.0) for _ in range(300)]
    assert max(others) < equal <= 3.0
    lowest = {"cv": 0.999, "jain": np.tanh(2.6), "gini": 0.9999, "maxmin": 0.99998}
    assert equal >= 3.0 * lowest[measure] - 1e-12, (measure, equal)
    assert min(others) >= -3.0


@pytest.mark.parametrize("measure", FAIRNESS_MEASURES)
def test_reward_increases_as_distances_become_more_equal(measure):
    d = np.array([0.7, 1.0, 1.3, 0.85, 1.15, 0.95])  # CV about 0.2: tanh not saturated
    steps = np.linspace(0.0, 0.6, 13)
    rewards = [_reward_of((1 - t) * d + t * d.mean(), measure) for t in steps]
    assert np.all(np.diff(rewards) > 0), (measure, rewards)
    # And the other way: spreading them out lowers it.
    assert _reward_of(1.0 + 2.0 * (d - 1.0), measure) < rewards[0]


def test_jain_reward_is_the_documented_function_of_cv():
    rng = np.random.default_rng(8)
    for n in (2, 3, 5, 10):
        for _ in range(50):
            d = rng.random(n) * 3.0 + 0.01
            cv = d.std() / d.mean()  # population std
            want = 1.5 * np.tanh(67.6 * (1.0 / (1.0 + cv**2) - 1.0 / 1.04))
            assert _reward_of(d, "jain", scale=1.5) == pytest.approx(want, rel=1e-9, abs=1e-12)


def test_gini_and_maxmin_rewards_are_their_formulas():
    d = np.array([0.0, 1.0, 3.0])  # Gini 12 / (2 * 9 * 4/3) = 1/2, min/max 0
    assert gini(d) == pytest.approx(0.5)
    assert _reward_of(d, "gini") == pytest.approx(np.tanh(50.0 * (0.1 - 0.5)))
    assert _reward_of(d, "maxmin") == pytest.approx(np.tanh(18.0 * (0.0 - 2.0 / 3.0)))
    d = np.array([2.0, 3.0])
    assert _reward_of(d, "maxmin") == pytest.approx(np.tanh(18.0 * (2.0 / 3.0 - 2.0 / 3.0)))


def test_cv_measure_reward_is_the_papers_formula_bit_for_bit():
    rng = np.random.default_rng(2)
    for f in rng.random(500) * 12.0:
        for lam, tau in ((1.0, 5.0), (2.5, 3.0), (-0.5, 7.0)):
            assert measure_reward(float(f), "cv", lam, tau, 1.0) == fairness_reward(
                float(f), lam, tau)


def test_batched_measures_equal_the_scalar_ones_row_by_row():
    rng = np.random.default_rng(3)
    for n in (1, 2, 3, 7, 10, 17, 130):
        d = rng.random((40, n)) * rng.integers(0, 3, (40, 1))  # some all-zero rows
        assert jain_indices(d).tolist() == [jain_index(row) for row in d]
        assert ginis(d).tolist() == [gini(row) for row in d]
        assert maxmin_ratios(d).tolist() == [maxmin_ratio(row) for row in d]
        for measure in FAIRNESS_MEASURES:
            rows = [measure_indices(d[k : k + 1], measure)[0] for k in range(len(d))]
            assert measure_indices(d, measure).tolist() == rows, (measure, n)
    assert maxmin_ratio(np.zeros(3)) == 1.0 and maxmin_ratio(np.array([0.0, 2.0])) == 0.0


# ----------------------------------------------------------------------- in the envs
def _rollout(steps: int = 40, **overrides) -> list[tuple[dict, dict, dict]]:
    """Seeded single-env rollout with fixed random actions: per step, (the infos before it,
    its rewards, its infos)."""
    env = FairNavEnv("nav3", **overrides)
    _, before = env.reset(seed=3)
    rng = np.random.default_rng(0)
    out = []
    for _ in range(steps):
        if not env.agents:
            break
        actions = {a: int(rng.integers(0, 5)) for a in env.agents}
        _, rewards, _, _, infos = env.step(actions)
        out.append((before, rewards, infos))
        before = infos
    return out


def test_default_cv_is_bit_identical_to_naming_it_and_to_the_papers_formula():
    base = [rewards for _, rewards, _ in _rollout()]
    for explicit in ({"reward__fairness": "cv"},
                     {"reward__fairness": "cv", "reward__fairness_slope": 1.0}):
        got = [rewards for _, rewards, _ in _rollout(**explicit)]
        assert got == base, explicit  # floats compared exactly
    # The fairness term alone, against the paper's R_fair = lambda tanh(F - tau0) of the
    # step's F, bit for bit, for every agent that had not finished before the step.
    checked = 0
    for before, rewards, infos in _rollout(reward__fairness_lambda=1.7,
                                           reward__fairness_shift=4.0, **ONLY_FAIRNESS):
        want = fairness_reward(next(iter(infos.values()))["fairness"], 1.7, 4.0)
        for a, r in rewards.items():
            if not before[a]["finished"]:
                assert r == want
                checked += 1
    assert checked > 0


@pytest.mark.parametrize("measure", ["jain", "gini", "maxmin"])
def test_a_measure_changes_only_the_reward(measure):
    # Same seed and actions: the same observations and infos, no extra random draws.
    env_a, env_b = FairNavEnv("nav3"), FairNavEnv("nav3", reward__fairness=measure)
    obs_a, _ = env_a.reset(seed=9)
    obs_b, _ = env_b.reset(seed=9)
    rng = np.random.default_rng(1)
    differ = False
    for _ in range(25):
        if not env_a.agents:
            break
        actions = {a: int(rng.integers(0, 5)) for a in env_a.agents}
        obs_a, rew_a, _, _, info_a = env_a.step(actions)
        obs_b, rew_b, _, _, info_b = env_b.step(actions)
        for a in obs_a:
            for key in obs_a[a]:
                assert obs_a[a][key].tobytes() == obs_b[a][key].tobytes()
        assert info_a == info_b
        differ = differ or rew_a != rew_b
    assert differ


@pytest.mark.parametrize("measure", FAIRNESS_MEASURES)
def test_single_and_vector_env_give_the_measures_reward_of_the_metric(measure):
    # The reward's (batched) measure is the episode metric's (scalar) value bit for bit, and
    # the vector env at B = 3 gives each single env's rewards.
    over = {"reward__fairness": measure, "reward__fairness_lambda": 2.0, **ONLY_FAIRNESS}
    sc = load_scenario("nav3", **over)
    threshold, slope = sc.reward.fairness_shaping()
    venv = make_vector_env(sc, 3, seed=21)
    venv.reset()
    singles = [FairNavEnv(sc) for _ in range(3)]
    for k, env in enumerate(singles):
        env.reset(seed=21 + 1000 * k)
    rng = np.random.default_rng(5)
    for t in range(20):  # nav3 episodes are 25 steps: no auto-reset in between
        actions = rng.integers(0, 5, (3, sc.n_agents))
        res = venv.step(actions)
        for k, env in enumerate(singles):
            _, rew, _, _, info = env.step(
                {a: int(actions[k, i]) for i, a in enumerate(env.possible_agents)
                 if a in env.agents})
            shared = next(iter(info.values()))
            want = measure_reward(shared[METRIC_OF[measure]], measure, 2.0, threshold, slope)
            assert not res.ended[k], (t, k)  # the comparison needs no auto-reset
            for i, a in enumerate(env.possible_agents):
                assert rew[a] == res.reward[k, i], (t, k, a)
                if res.active[k, i]:
                    assert rew[a] == want, (t, k, a)


# ------------------------------------------------------------------------- evaluation
class _MoveOnly:
    """A policy that moves the agents of ``moving`` (+x) and leaves the others still."""

    recurrent = False

    def __init__(self, moving: list[int]) -> None:
        self.moving = moving

    def begin_episodes(self, num_envs: int, n_agents: int) -> None:
        self.n_agents = n_agents

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        rows = obs["ego"].shape[0]
        actions = np.zeros(rows, dtype=np.int64)
        for i in self.moving:
            actions[i :: self.n_agents] = 1
        return actions


def test_eval_episodes_carry_every_measure():
    from agents.evaluate import evaluate_policy

    # Agents on three rows, agent 0 moving +x along the bottom one, away from everything:
    # nobody pushes a still agent.
    sc = load_scenario("nav3", obstacles__count=0,
                       agents__points=[[-0.8, -0.8], [-0.8, 0.0], [-0.8, 0.8]],
                       goals__points=[[-0.9, -0.4], [-0.9, 0.4], [0.0, 0.9]])
    one = evaluate_policy(_MoveOnly([0]), sc, episodes=2, seed=0)["episodes"]
    for e in one:  # distances (x, 0, 0): Jain 1/3, Gini 2/3, min/max 0
        assert e["path_length_max"] > 0 and e["path_length_min"] == 0.0
        assert e["fairness_jain"] == pytest.approx(1.0 / 3.0, abs=1e-12)
        assert e["fairness_gini"] == pytest.approx(2.0 / 3.0, abs=1e-12)
        assert e["fairness_maxmin"] == 0.0
    still = evaluate_policy(_MoveOnly([]), sc, episodes=1, seed=0)["episodes"][0]
    assert (still["fairness_jain"], still["fairness_gini"], still["fairness_maxmin"]) == (
        1.0, 0.0, 1.0)  # all distances 0: equal
    every = evaluate_policy(_MoveOnly([0, 1, 2]), sc, episodes=3, seed=0)["episodes"]
    for e in every:
        assert e["fairness_maxmin"] == e["path_length_min"] / e["path_length_max"]
        assert e["fairness_jain"] == e["jain_index"] and e["fairness_gini"] == e["gini"]
        assert 0.0 < e["fairness_maxmin"] <= 1.0


def test_sweeps_keep_the_measures():
    from agents.paper.reproduce import EPISODE_KEYS

    assert {"fairness", "fairness_jain", "fairness_gini", "fairness_maxmin"} <= set(
        EPISODE_KEYS)


def test_the_summary_aggregates_every_measure_like_f():
    from agents.evaluate import summarise

    episodes = [{"fairness": f, "success_rate": 1.0, "time_fraction": 0.5, "total_distance": 2.0,
                 "fairness_jain": j, "fairness_gini": g, "fairness_maxmin": m}
                for f, j, g, m in ((1.0, 0.5, 0.4, 0.1), (3.0, 0.9, 0.1, 0.6),
                                   (2.0, 0.7, 0.2, 0.3))]
    s = summarise(episodes)
    assert (s["fairness_jain_median"], s["fairness_gini_median"],
            s["fairness_maxmin_median"]) == (0.7, 0.2, 0.3)
    assert s["fairness_jain_mean"] == pytest.approx(0.7)
    assert s["fairness_maxmin_p90"] == pytest.approx(np.percentile([0.1, 0.6, 0.3], 90))
    assert s["fairness_gini_p10"] == pytest.approx(np.percentile([0.4, 0.1, 0.2], 10))
    # An older record's episodes, without the measures: summarised as before.
    old = summarise([{k: e[k] for k in ("fairness", "success_rate", "time_fraction",
                                        "total_distance")} for e in episodes])
    assert not any(k.startswith(("fairness_jain", "fairness_gini", "fairness_maxmin"))
                   for k in old)
    assert set(s) - set(old) == {f"fairness_{m}_{stat}" for m in ("jain", "gini", "maxmin")
                                 for stat in ("median", "mean", "p10", "p90")}
    assert old["fairness_median"] == s["fairness_median"] == 2.0


# ------------------------------------------------------------- overrides and determinism
def test_dotted_overrides_set_the_measure_as_a_training_run_does():
    from agents.paper.experiments import RunSpec
    from agents.paper.reproduce import _resolve
    from pymunk_fair.scenario import apply_overrides, parse_set_option

    data: dict = {"reward": {"variant": "FA+FR"}}
    apply_overrides(data, {"reward.fairness": "jain", "reward.fairness_slope": 30})
    assert data == {"reward": {"variant": "FA+FR", "fairness": "jain", "fairness_slope": 30}}
    rw = Scenario.model_validate(data).reward
    assert (rw.fairness, rw.fairness_reward, rw.fairness_shaping()) == (
        "jain", True, (DEFAULT_THRESHOLDS["jain"], 30.0))
    assert parse_set_option("reward.fairness=maxmin") == ("reward.fairness", "maxmin")
    # The experiment runner: a run's overrides tuple and a --set, recorded in run.json.
    spec = RunSpec(group="g", scenario="nav3", variant="FA+FR", seed=0,
                   overrides=(("reward.fairness", "gini"),))
    resolved = _resolve(spec, {"reward.fairness_threshold": 0.15}, steps=1000)
    assert resolved["scenario"]["reward"]["fairness"] == "gini"
    assert resolved["scenario"]["reward"]["fairness_threshold"] == 0.15
    assert Scenario.model_validate(resolved["scenario"]).reward.fairness_shaping() == (0.15, 50.0)
    with pytest.raises(ScenarioError, match=r"reward\.fairness: "):
        _resolve(spec, {"reward.fairness": "atkinson"}, steps=1000)


@pytest.mark.parametrize("value", [True, "0.5", [0.5]])
def test_threshold_and_slope_take_numbers_only(value):
    for field in ("fairness_threshold", "fairness_slope"):
        with pytest.raises(ScenarioError, match=rf"^nav3: reward\.{field}: "):
            load_scenario("nav3", reward__fairness="jain", **{f"reward__{field}": value})
    sc = load_scenario("nav3", reward__fairness="jain", reward__fairness_threshold=1,
                       reward__fairness_slope=2)  # ints are numbers
    assert sc.reward.fairness_shaping() == (1.0, 2.0)


@pytest.mark.parametrize("measure", FAIRNESS_MEASURES)
def test_same_seed_same_rewards_and_another_seed_others(measure):
    def vector_rewards(seed: int) -> np.ndarray:
        venv = make_vector_env(load_scenario("nav3", reward__fairness=measure), 2, seed=seed)
        venv.reset()
        rng = np.random.default_rng(6)
        return np.stack([venv.step(rng.integers(0, 5, (2, 3))).reward for _ in range(30)])

    first = [r for _, r, _ in _rollout(30, reward__fairness=measure)]
    assert first == [r for _, r, _ in _rollout(30, reward__fairness=measure)]
    a, b = vector_rewards(11), vector_rewards(11)
    assert a.tobytes() == b.tobytes()
    assert a.tobytes() != vector_rewards(12).tobytes()
