"""RLlib integration: PPO (new API stack) trains on nav2-open through RLlib's own
``ParallelPettingZooEnv`` with one shared module, and the trained module drives a fresh env.

Uses the config of ``examples/rllib_ppo.py``, so the example is tested too. About 30-40 s on
two CPU cores; skipped without ``ray[rllib]`` (``pip install -e '.[rllib]'``).
"""

import importlib.util
from pathlib import Path

import pytest

pytest.importorskip("ray.rllib")

import numpy as np  # noqa: E402
import ray  # noqa: E402
import torch  # noqa: E402
from ray.rllib.core.columns import Columns  # noqa: E402
from ray.rllib.core.rl_module import RLModule  # noqa: E402

import pymunk_fair  # noqa: E402

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "rllib_ppo.py"
SCENARIO = "nav2-open"
BATCH = 1000  # env steps per iteration = 2000 agent steps on nav2-open


def _load_example():
    spec = importlib.util.spec_from_file_location("rllib_ppo_example", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture
def local_ray(request, tmp_path, monkeypatch):
    """A local 2-CPU Ray instance, shut down whatever the test does."""
    # Algorithm makes a log dir under ~/ray_results with no public option to move it.
    import ray.tune.trainable.trainable as trainable_mod

    monkeypatch.setattr(trainable_mod, "DEFAULT_STORAGE_PATH", str(tmp_path / "ray_results"),
                        raising=False)
    request.addfinalizer(ray.shutdown)  # registered first: runs even if init or the test fails
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    return ray


def _weights(module: RLModule) -> dict[str, np.ndarray]:
    return {k: v.detach().cpu().numpy().copy() for k, v in module.state_dict().items()}


def test_ppo_trains_shared_module_and_acts(local_ray, tmp_path):
    example = _load_example()
    algo = example.build_config(SCENARIO, seed=0, batch=BATCH).build_algo()
    try:
        before = _weights(algo.get_module(example.MODULE_ID))
        results = [algo.train() for _ in range(2)]
        after = _weights(algo.get_module(example.MODULE_ID))
        ckpt = tmp_path / "ckpt"
        algo.save_to_path(str(ckpt))
    finally:
        algo.stop()

    last = results[-1]
    runners = last["env_runners"]
    assert runners["num_env_steps_sampled_lifetime"] >= 2 * BATCH
    agent_steps = runners["num_agent_steps_sampled_lifetime"]
    assert set(agent_steps) == {"agent_0", "agent_1"} and min(agent_steps.values()) > 0
    assert runners["num_episodes_lifetime"] > 0
    assert np.isfinite(runners["episode_return_mean"])
    # Parameter sharing: the learner updated exactly one module, the shared one.
    assert set(last["learners"]) - {"__all_modules__"} == {example.MODULE_ID}
    assert np.isfinite(last["learners"][example.MODULE_ID]["total_loss"])
    assert before.keys() == after.keys()
    changed = [k for k in before if not np.array_equal(before[k], after[k])]
    assert changed, "PPO updates did not change any weight"

    # The checkpoint holds the trained weights; the restored module drives a fresh env.
    module = RLModule.from_checkpoint(
        ckpt / "learner_group" / "learner" / "rl_module" / example.MODULE_ID
    )
    restored = _weights(module)
    assert all(np.allclose(restored[k], after[k]) for k in after)

    env = pymunk_fair.parallel_env(SCENARIO, **example.OVERRIDES)
    obs, _ = env.reset(seed=123)
    length = env.scenario.episode.length
    steps = 0
    while env.agents:
        assert steps < length, "episode did not end within episode.length steps"
        names = list(obs)
        assert names == env.agents
        batch = torch.from_numpy(np.stack([obs[a] for a in names]))
        with torch.no_grad():
            logits = module.forward_inference({Columns.OBS: batch})[Columns.ACTION_DIST_INPUTS]
        assert logits.shape == (len(names), 5) and torch.isfinite(logits).all()
        actions = dict(zip(names, logits.argmax(dim=-1).tolist(), strict=True))
        for a, act in actions.items():
            assert env.action_space(a).contains(act), (a, act)
        obs, rewards, terms, truncs, infos = env.step(actions)
        assert set(rewards) == set(names)
        steps += 1
    assert all(terms[a] or truncs[a] for a in names)
    assert 1 <= steps <= length
    env.close()
