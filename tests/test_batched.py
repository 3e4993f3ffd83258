"""The vector env (the step core at B envs) gives exactly the results of B single envs
stepped one by one (the loop oracle, ``tests/loop_vector_env.py``), at every B >= 1."""

from __future__ import annotations

import numpy as np
import pytest
from loop_vector_env import LoopVectorEnv

from pymunk_fair import FORMATION_INFO_KEYS, bundled_scenarios, fair_assignment
from pymunk_fair.assign import _kernel as fair_kernel
from pymunk_fair.assign import fair_assignment_batch
from pymunk_fair.scenario import Scenario, load_scenario
from pymunk_fair.vector import VectorEnv, make_vector_env

STEP_FIELDS = ("reward", "active", "finished", "ended", "truncated")


def _actions(obs: dict[str, np.ndarray], rng: np.random.Generator) -> np.ndarray:
    """Mostly towards the first goal slot (so agents finish and episodes end early), some
    random."""
    rel = obs["ego"][..., 4:6]
    greedy = np.where(
        np.abs(rel[..., 0]) > np.abs(rel[..., 1]),
        np.where(rel[..., 0] > 0, 1, 2),
        np.where(rel[..., 1] > 0, 3, 4),
    )
    noise = rng.integers(0, 5, greedy.shape)
    return np.where(rng.random(greedy.shape) < 0.75, greedy, noise)


def _assert_same_run(
    scenario: str | Scenario, steps: int = 100, num_envs: int = 4, **overrides
) -> int:
    loop = LoopVectorEnv(scenario, num_envs, seed=11, **overrides)
    batch = make_vector_env(scenario, num_envs, seed=11, **overrides)
    assert type(batch) is VectorEnv
    formation = loop.envs[0].is_formation
    obs_l, obs_b = loop.reset(), batch.reset()
    for key in obs_l:
        np.testing.assert_array_equal(obs_b[key], obs_l[key], err_msg=f"reset {key}")
    rng = np.random.default_rng(0)
    finishes = 0
    episodes = 0
    for t in range(steps):
        actions = _actions(obs_l, rng)
        res_l, res_b = loop.step(actions), batch.step(actions)
        for name in STEP_FIELDS:
            a, b = getattr(res_l, name), getattr(res_b, name)
            assert a.dtype == b.dtype, (t, name)
            np.testing.assert_array_equal(b, a, err_msg=f"step {t} {name}")
        assert res_l.obs.keys() == res_b.obs.keys()
        for key in res_l.obs:
            assert res_l.obs[key].dtype == res_b.obs[key].dtype, (t, key)
            np.testing.assert_array_equal(res_b.obs[key], res_l.obs[key], err_msg=f"{t} {key}")
        assert res_l.final_obs.keys() == res_b.final_obs.keys()
        for key in res_l.final_obs:
            np.testing.assert_array_equal(res_b.final_obs[key], res_l.final_obs[key])
        assert res_b.episode_metrics == res_l.episode_metrics, t
        assert len(res_b.tracking_series) == len(res_l.tracking_series), t
        for a, b in zip(res_b.tracking_series, res_l.tracking_series, strict=True):
            np.testing.assert_array_equal(a, b, err_msg=f"step {t} tracking_series")
        for metrics in res_b.episode_metrics:  # formations only: S and T by shape test
            assert (set(FORMATION_INFO_KEYS) <= set(metrics)) == formation, t
            assert not (set(FORMATION_INFO_KEYS) & set(metrics)) or formation, t
        if formation:  # the shape-test state of every env, step by step
            for k, env in enumerate(loop.envs):
                np.testing.assert_array_equal(batch.shape_ok[k], env.shape_ok, err_msg=f"{t}")
                assert batch.shape_since[k] == env.shape_since, t
        finishes += int(res_l.finished.sum())
        episodes += len(res_l.episode_metrics)
        obs_l = res_l.obs
    assert episodes > 0
    if loop.scenario.targets_move:
        # Moving targets (formation.landmark_motion): nobody finishes, the tracking error runs.
        assert finishes == 0
        return 1
    return finishes


@pytest.mark.parametrize("scenario", bundled_scenarios())
def test_bundled_scenarios_match_the_loop_bit_for_bit(scenario):
    assert _assert_same_run(scenario) > 0  # the run exercised finishing and freezing


@pytest.mark.parametrize("scenario", bundled_scenarios())
def test_one_env_matches_the_single_env_bit_for_bit(scenario):
    # B = 1 is the core-backed vector env too (there is no other): auto-reset, final
    # observations and metrics of one env. 75 steps: nav3-hetero's first finish at seed 11
    # is step 61.
    assert _assert_same_run(scenario, steps=75, num_envs=1) > 0


@pytest.mark.parametrize(
    "overrides",
    [
        {"reward__variant": "RA"},
        {"reward__variant": "OA"},
        {"reward__variant": "FA"},
        {"reward__assignment": "none"},
        {"episode__finish_on": "any_free_goal", "reward__assignment": "none"},
        {"episode__finish_on": "any_free_goal"},
        {"obstacles__motion__kind": "circular"},
        {"obstacles__motion__kind": "linear", "obstacles__motion__velocity": [0.4, 0.1]},
        {"observation__mode": "flat"},
        {"observation__ego_goals": 5},
        {"observation__first_goal": "nearest_free"},
        {"goals__count": 5},
        {"observation__sensing_radius": 0.3},
        {"reward__collision_mode": "any", "reward__clip": [-1, 1]},
        {"observation__communication": {"range": 0.5}},
        {"observation__communication": {"drop_probability": 0.3}},
        {"observation__communication": {"delay_steps": 3}},
        {"observation__communication": {"range": 0.6, "drop_probability": 0.2,
                                        "delay_steps": 2},
         "observation__noise": {"relative_position": 0.05}},
        {"reward__fairness": "cv", "reward__fairness_slope": 0.5},
        {"reward__fairness": "jain"},
        {"reward__fairness": "gini", "reward__fairness_threshold": 0.2},
        {"reward__fairness": "maxmin", "reward__fairness_slope": 5.0},
    ],
    ids=lambda o: ",".join(f"{k}={v}" for k, v in o.items()),
)
def test_variants_match_the_loop_bit_for_bit(overrides):
    assert _assert_same_run("nav3", steps=80, **overrides) > 0


FORMATIONS = [s for s in bundled_scenarios() if s.startswith("formation-")]


@pytest.mark.parametrize(
    "overrides",
    [
        {},
        {"episode__finish_on": "any_free_goal"},
        {"formation__finish_requires_shape": False},
        {"episode__finish_on": "any_free_goal", "formation__finish_requires_shape": False},
        {"agents__count": 5},
        {"reward__variant": "OA", "observation__mode": "flat"},
        {"reward__fairness": "gini"},
    ],
    ids=lambda o: ",".join(f"{k}={v}" for k, v in o.items()) or "default",
)
@pytest.mark.parametrize("scenario", FORMATIONS)
def test_formation_variants_match_the_loop_bit_for_bit(scenario, overrides):
    assert len(FORMATIONS) >= 4
    assert _assert_same_run(scenario, steps=75, num_envs=3, **overrides) > 0


@pytest.mark.parametrize(
    "overrides",
    [{}, {"episode__finish_on": "any_free_goal", "formation__finish_requires_shape": False},
     {"observation__formation_target": "assigned"}],
    ids=lambda o: ",".join(f"{k}={v}" for k, v in o.items()) or "default",
)
@pytest.mark.parametrize("scenario", FORMATIONS)
def test_one_formation_env_matches_the_single_env_bit_for_bit(scenario, overrides):
    # Formations have no goals block (their targets are the shape's expected positions).
    assert load_scenario(scenario).goals.count is None
    assert _assert_same_run(scenario, steps=60, num_envs=1, **overrides) > 0


def _with_formation(block: dict, n_agents: int = 3) -> Scenario:
    base = load_scenario("formation-circle", agents__count=n_agents)
    return Scenario.model_validate({**base.model_dump(exclude={"formation"}), "formation": block})


@pytest.mark.parametrize(
    "block",
    [
        {"shape": "points", "points": [[0.0, 0.0], [0.2, 0.0], [0.0, 0.2]]},
        {"shape": "curve", "x": "0.4*cos(t)", "y": "0.25*sin(2*t)", "tolerance": 0.03},
        {"shape": "curve", "x": "0.6*t - 0.3", "y": "0.2*t*t", "t_range": [0, 1],
         "closed": False},
        {"shape": "circle", "phase": "random", "radius": 0.3},
        {"shape": "arrow", "half_angle": 0.7},
        {"shape": "line", "start": None, "length": 0.8},
    ],
    ids=lambda b: b["shape"],
)
def test_custom_formations_match_the_loop_bit_for_bit(block):
    assert _assert_same_run(_with_formation(block), steps=75, num_envs=3) > 0


def test_seven_agents_match_the_loop():
    # 7! maps x 7 is past the enumeration limit: the kernel or the per-env solver.
    _assert_same_run("nav7", steps=40, num_envs=2)


def _pinned_problem(rng, n, g, integer=False):
    cost = rng.integers(0, 3, (n, g)).astype(float) if integer else rng.random((n, g))
    allowed = np.ones((n, g), dtype=bool)
    done = rng.random(n) < 0.4
    if done.all():
        done[0] = False
    held = rng.permutation(g)[: int(done.sum())]
    allowed[:, held] = False
    allowed[np.flatnonzero(done), :] = False
    allowed[np.flatnonzero(done), held] = True
    return cost, allowed, np.flatnonzero(done), held


@pytest.mark.parametrize("kernel", [True, False], ids=["kernel", "no-numba"])
@pytest.mark.parametrize("integer", [False, True], ids=["distinct", "tie-heavy"])
@pytest.mark.parametrize("shape", [(3, 3), (4, 6), (5, 5), (6, 6), (7, 8)])
def test_fair_assignment_batch_equals_the_exact_solver(shape, integer, kernel, monkeypatch):
    if kernel and not fair_kernel.AVAILABLE:
        pytest.skip("numba is not installed")
    # Without numba: the enumeration up to 6 agents, the per-problem solver beyond.
    monkeypatch.setattr(fair_kernel, "AVAILABLE", kernel)
    rng = np.random.default_rng(sum(shape) + integer)
    n, g = shape
    problems = [_pinned_problem(rng, n, g, integer) for _ in range(40)]
    cost = np.stack([p[0] for p in problems])
    allowed = np.stack([p[1] for p in problems])
    got = fair_assignment_batch(cost, allowed)
    for k, (c, allow, done, held) in enumerate(problems):
        np.testing.assert_array_equal(got[k, done], held)
        free_rows = np.flatnonzero(~np.isin(np.arange(n), done))
        free_cols = np.flatnonzero(allow[free_rows].any(axis=0))
        want = free_cols[fair_assignment(c[np.ix_(free_rows, free_cols)])]
        np.testing.assert_array_equal(got[k, free_rows], want, err_msg=f"problem {k}")
    # Without restrictions it is fair_assignment of every matrix.
    plain = fair_assignment_batch(cost)
    for k in range(len(problems)):
        np.testing.assert_array_equal(plain[k], fair_assignment(cost[k]))


def test_make_vector_env_gives_the_core_env_for_every_scenario_and_count():
    for b in (1, 2, 4):
        assert type(make_vector_env("nav3", b)) is VectorEnv
    for name in bundled_scenarios():
        assert type(make_vector_env(name, 1)) is VectorEnv
    removing = {"episode__remove_finished": True}
    assert type(make_vector_env("nav3", 4, **removing)) is VectorEnv
    continuous = {"agents__action": "continuous"}
    with pytest.raises(ValueError, match=r"^agents.action: the vector env takes discrete "
                       r"actions .*got 'continuous'; step continuous agents with "
                       r"pymunk_fair.parallel_env$"):
        make_vector_env("nav3", 4, **continuous)
    with pytest.raises(ValueError, match="^agents.action: the vector env takes discrete"):
        VectorEnv(load_scenario("nav3", **continuous), 2)


def _vector_steps(env, steps: int, seed: int) -> list:
    rng = np.random.default_rng(seed)
    out = [env.reset()]
    for _ in range(steps):
        s = env.step(rng.integers(0, 5, (env.num_envs, env.n_agents)))
        out.append([s.obs, s.reward, s.active, s.finished, s.ended, s.truncated, s.final_obs,
                    s.episode_metrics])
    return out


def _assert_same(a, b, where: str = "") -> None:
    if isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for key in a:
            _assert_same(a[key], b[key], f"{where}/{key}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape, where
        np.testing.assert_array_equal(a, b, err_msg=where)
    else:
        assert a == b, where


def test_remove_finished_batched_agrees_with_the_loop_and_with_kept_agents():
    """episode.remove_finished: the vector env equals the loop over single envs (which remove
    the agents), and both equal the run that keeps finished agents (a vector env marks them
    inactive either way)."""
    removing = {"episode__remove_finished": True}
    steps = 120  # several episodes end and reset, agents finish on the way
    batched = _vector_steps(make_vector_env("nav3", 3, seed=5, **removing), steps, 1)
    loop = _vector_steps(LoopVectorEnv("nav3", 3, seed=5, **removing), steps, 1)
    kept = _vector_steps(make_vector_env("nav3", 3, seed=5), steps, 1)
    assert any(bool(step[3].any()) for step in batched[1:])  # some agents finished
    _assert_same(batched, loop)
    _assert_same(batched, kept)


def test_bad_actions_are_refused_with_the_culprit_named():
    env = make_vector_env("nav3", 2)
    env.reset()
    before = env.pos.copy()
    with pytest.raises(ValueError, match=r"shape \(2, 2\), expected \(2, 3\)"):
        env.step(np.zeros((2, 2), dtype=np.int64))
    bad = np.zeros((2, 3), dtype=np.int64)
    bad[1, 2] = 7
    with pytest.raises(ValueError, match=r"actions\[1, 2\]: 7 is out of range 0..4"):
        env.step(bad)
    with pytest.raises(ValueError, match="dtype float64"):
        env.step(np.full((2, 3), np.nan))
    np.testing.assert_array_equal(env.pos, before)  # nothing moved
    assert (env.step_count == 0).all()


def test_the_batch_steps_through_its_shared_record_bank(monkeypatch):
    """B > 1 worlds share one RecordBank: the physics writes and reads every world's agents at
    once. The bank must follow each world's record order (it changes when agents freeze)."""
    from pymunk_fair import _pymunk_fast

    batch = make_vector_env("nav3", 4, seed=11)
    obs = batch.reset()
    bank = batch.core.worlds[0]._bank
    assert bank is not None and bank.worlds is batch.core.worlds and bank.ready
    # Every substep makes one call for the spaces of all worlds.
    calls = []
    substep_spaces = _pymunk_fast.substep_spaces

    def counted(spaces, full, h):
        calls.append(len(spaces))
        substep_spaces(spaces, full, h)

    monkeypatch.setattr(_pymunk_fast, "substep_spaces", counted)
    rng = np.random.default_rng(0)
    frozen_seen = False
    for _ in range(60):
        obs = batch.step(_actions(obs, rng)).obs
        frozen_seen |= bool(batch.core.finished.any())
        for k, w in enumerate(batch.core.worlds):
            np.testing.assert_array_equal(bank.agent_rec[k], w._agent_rec)
        # One slice for all worlds exactly when every world's agents are that run of records.
        sels = [w._agent_sel for w in batch.core.worlds]
        common = all(isinstance(x, slice) and x == sels[0] for x in sels)
        assert (bank.agent_slice is not None) == common
    assert frozen_seen
    assert calls == [4] * (60 * batch.core.worlds[0].substeps)


def test_the_bank_gathers_by_index_when_the_records_are_not_one_slice(monkeypatch):
    """The bank's index path (some world's agents out of record order) gives what its slice
    path gives."""
    from pymunk_fair.world import RecordBank

    runs = []
    for gather in (False, True):
        if gather:
            update = RecordBank.update

            def update_without_slice(self, *args, update=update):
                update(self, *args)
                self.agent_slice = None

            monkeypatch.setattr(RecordBank, "update", update_without_slice)
        batch = make_vector_env("nav3", 3, seed=5)
        obs = batch.reset()
        rng = np.random.default_rng(1)
        steps = []
        for _ in range(40):
            res = batch.step(_actions(obs, rng))
            obs = res.obs
            steps.append((res.reward, obs["ego"], obs["nodes"]))
        assert (batch.core.worlds[0]._bank.agent_slice is None) == gather
        runs.append(steps)
    for (r0, e0, n0), (r1, e1, n1) in zip(*runs, strict=True):
        np.testing.assert_array_equal(r1, r0)
        np.testing.assert_array_equal(e1, e0)
        np.testing.assert_array_equal(n1, n0)
