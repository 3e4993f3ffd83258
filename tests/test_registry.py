"""PettingZoo registry ids and the picklable env factory."""

import pickle

import numpy as np
import pettingzoo
import pytest

import pymunk_fair
from pymunk_fair.registry import env_id

if not hasattr(pettingzoo, "make"):  # PettingZoo before 1.27 has no registry
    pytest.skip("this PettingZoo has no registry", allow_module_level=True)


@pytest.mark.parametrize("name", ["nav3", "nav10-walls", "formation-circle"])
def test_registered_ids_make_envs(name):
    par = pettingzoo.make("parallel", env_id(name))
    aec = pettingzoo.make("aec", f"pymunk_fair/{name}-v0")
    direct = pymunk_fair.parallel_env(name)
    assert isinstance(par, pymunk_fair.FairNavEnv)
    assert par.possible_agents == direct.possible_agents == aec.possible_agents
    a, _ = par.reset(seed=4)
    b, _ = direct.reset(seed=4)
    np.testing.assert_array_equal(a["agent_0"]["nodes"], b["agent_0"]["nodes"])


def test_every_bundled_scenario_is_registered_once():
    ids = pymunk_fair.register_envs()  # a second call changes nothing
    assert ids == [env_id(n) for n in pymunk_fair.bundled_scenarios()]
    for key in ids:
        assert key in pettingzoo.parallel_registry and key in pettingzoo.aec_registry


def test_make_passes_max_cycles_and_overrides():
    env = pettingzoo.make("parallel", "pymunk_fair/nav3-v0", max_cycles=7, reward__variant="OA")
    assert env.scenario.episode.length == 7 and env.scenario.reward.variant_name == "OA"


def test_env_factory_pickles():
    factory = pymunk_fair.make_env_fn("nav5", **{"reward.variant": "FA"})
    clone = pickle.loads(pickle.dumps(factory))
    a, b = factory(), clone()
    assert a.scenario == b.scenario and a.scenario.reward.variant_name == "FA"
    oa, _ = a.reset(seed=1)
    ob, _ = b.reset(seed=1)
    for _ in range(10):
        act = {x: 2 for x in a.agents}
        oa, ra, *_ = a.step(act)
        ob, rb, *_ = b.step(act)
        assert ra == rb
    aec = pickle.loads(pickle.dumps(pymunk_fair.make_env_fn("nav3", parallel=False)))()
    aec.reset(seed=0)
    assert aec.agent_selection == "agent_0"
