"""PettingZoo's own API, seed and conversion tests over every bundled scenario (MPE2 style)."""

import pytest
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test, seed_test

import pymunk_fair
from pymunk_fair.scenario import bundled_scenarios

SCENARIOS = bundled_scenarios()


def test_every_paper_scenario_is_bundled():
    expected = {f"nav{n}" for n in (3, 5, 7, 10)}
    expected |= {f"nav{n}-walls" for n in (3, 5, 7, 10)}
    expected |= {f"formation-{s}" for s in ("circle", "line", "arrow", "infinity")}
    assert expected <= set(SCENARIOS)


@pytest.mark.parametrize("name", SCENARIOS)
def test_parallel_api(name):
    parallel_api_test(pymunk_fair.parallel_env(name), num_cycles=100)


@pytest.mark.parametrize("name", SCENARIOS)
def test_aec_api(name):
    api_test(pymunk_fair.env(name), num_cycles=60)


@pytest.mark.parametrize("name", SCENARIOS)
def test_parallel_seed(name):
    parallel_seed_test(lambda: pymunk_fair.parallel_env(name), num_cycles=50)


@pytest.mark.parametrize("name", SCENARIOS)
def test_aec_seed(name):
    seed_test(lambda: pymunk_fair.env(name), num_cycles=50)


@pytest.mark.parametrize(
    "overrides",
    [
        {"observation.mode": "flat"},
        {"episode.remove_finished": True},
        {"agents.action": "continuous"},
        {"episode.finish_on": "any_free_goal", "reward.assignment": "none"},
        {"reward.variant": "RA"},
        {"reward.variant": "OA"},
    ],
    ids=lambda o: ",".join(f"{k}={v}" for k, v in o.items()),
)
def test_api_with_options(overrides):
    parallel_api_test(pymunk_fair.parallel_env("nav3", **overrides), num_cycles=100)
    api_test(pymunk_fair.env("nav3", **overrides), num_cycles=60)
    parallel_seed_test(lambda: pymunk_fair.parallel_env("nav3", **overrides), num_cycles=30)
