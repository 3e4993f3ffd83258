"""TorchRL integration: PettingZooWrapper specs, and MAPPO from examples/torchrl_mappo.py."""

from __future__ import annotations

import importlib.util
import math
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType

import pytest

pytest.importorskip("torchrl")

import torch  # noqa: E402
from torchrl.envs import PettingZooWrapper  # noqa: E402
from torchrl.envs.utils import ExplorationType, check_env_specs, set_exploration_type  # noqa: E402

import pymunk_fair  # noqa: E402

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "torchrl_mappo.py"
pytestmark = [  # TorchRL's own notices: its tested PettingZoo pin, its collector-module deprecations
    pytest.mark.filterwarnings("ignore:PettingZoo in TorchRL is tested:UserWarning"),
    pytest.mark.filterwarnings("ignore:Creating .*WeightUpdater:DeprecationWarning"),
]


def _load_example() -> ModuleType:
    spec = importlib.util.spec_from_file_location("torchrl_mappo", EXAMPLE)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture
def one_thread() -> Iterator[None]:
    """Tiny tensors: more intra-op threads are much slower on a shared machine."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.mark.parametrize(
    "overrides",
    [
        {"observation__mode": "flat"},
        {"observation__mode": "dict"},
        {"observation__mode": "dict", "agents__action": "continuous"},
    ],
    ids=["flat", "dict", "dict-continuous"],
)
def test_wrapped_env_specs(overrides: dict, one_thread: None) -> None:
    env = PettingZooWrapper(pymunk_fair.parallel_env("nav2-open", **overrides), seed=0)
    assert env.group_map == {"agent": ["agent_0", "agent_1"]}  # one group: shared parameters
    check_env_specs(env, seed=0)
    keys = set(env.observation_spec.keys(True, True))
    discrete = overrides.get("agents__action") != "continuous"
    # The mask sits in one standard place whether it came from the infos (flat) or the obs (dict).
    assert (("agent", "action_mask") in keys) == discrete
    assert ("agent", "info", "action_mask") not in keys
    assert ("agent", "info", "success_rate") in keys
    td = env.rollout(60, break_when_any_done=False)  # two 25-step episodes and a reset between
    assert td["next", "done"].sum() == 2
    if discrete:
        chosen = td["agent", "action_mask"].gather(-1, td["agent", "action"].unsqueeze(-1))
        assert chosen.all()  # random actions drawn from the masked spec are legal


def test_mappo_trains_and_acts(one_thread: None) -> None:
    ex = _load_example()
    torch.manual_seed(0)
    env = ex.make_env("nav2-open", seed=0)
    actor, critic = ex.make_actor_critic(env)
    before = {k: v.clone() for k, v in actor.state_dict().items()}
    history = ex.train(env, actor, critic, frames=2000, frames_per_batch=1000, log=False)
    assert len(history) == 2
    for stats in history:
        assert set(stats) >= {"episode_reward", "loss_objective", "loss_critic", "loss_entropy"}
        assert all(math.isfinite(v) for v in stats.values()), stats
    after = actor.state_dict()
    assert before.keys() == after.keys()
    changed = [k for k in before if not torch.equal(before[k], after[k])]
    assert changed, "PPO left every actor weight unchanged"

    fresh = ex.make_env("nav2-open", seed=1)
    length = pymunk_fair.parallel_env("nav2-open").scenario.episode.length
    episode = ex.run_episode(fresh, actor)
    steps = episode.shape[0]
    assert 1 <= steps <= length
    done = episode["next", "done"].flatten()
    assert done[-1] and not done[:-1].any()  # it ran to the end of one episode
    actions = episode["agent", "action"]
    assert actions.dtype == torch.int64 and ((actions >= 0) & (actions < 5)).all()
    legal = episode["agent", "action_mask"].gather(-1, actions.unsqueeze(-1))
    assert legal.all()
    finished = episode["agent", "info", "finished"].bool()
    assert (actions[finished] == 0).all()  # a finished agent may only no-op
    # The env's own bookkeeping agrees: one full episode, step counter at its end.
    assert episode["next", "agent", "info", "episode_step"][-1].eq(steps).all()

    # Few agents finish after so little training, so check the mask directly: an agent whose
    # mask is the finished one ([1, 0, 0, 0, 0]) gets the no-op, sampled or greedy.
    states = episode.select(("agent", "observation"), ("agent", "action_mask")).clone()
    states["agent", "action_mask"][:, 0] = torch.tensor([True, False, False, False, False])
    for exploration in (ExplorationType.RANDOM, ExplorationType.DETERMINISTIC):
        with torch.no_grad(), set_exploration_type(exploration):
            acted = actor(states.clone())
        assert (acted["agent", "action"][:, 0] == 0).all(), exploration


def test_removed_agents_ride_along_under_a_mask(one_thread: None) -> None:
    """episode.remove_finished: TorchRL's group keeps every agent and masks the removed ones
    (use_mask=True); the env ignores the actions it still sends for them."""
    base = pymunk_fair.parallel_env("nav3", observation__mode="flat",
                                    episode__remove_finished=True, goals__threshold=0.5)
    env = PettingZooWrapper(base, seed=0, use_mask=True, done_on_any=False)
    td = env.rollout(25)
    live = td["agent", "mask"].sum(-1).flatten().tolist()
    assert live[0] == 3 and min(live) < 3  # someone finished and was removed mid-episode
    assert td["next", "done"].flatten().tolist()[-1]  # the episode still ends at the time limit
