"""Evaluation as in the paper (§3.3, §4.2): no assignment, an agent finishes on any free goal,
greedy actions; per-episode F, S, T, D aggregated as the paper's tables (median F, T, D and
mean S, with 10th/90th percentiles). The protocol (arena size, episode length) is explicit and
recorded with every result."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from pymunk_fair.scenario import Scenario
from pymunk_fair.vector import make_vector_env

from .policy import Policy

__all__ = ["eval_scenario", "evaluate_policy", "mean_series", "play_without_reset", "summarise",
           "with_observation_of"]

METRICS = ("fairness", "success_rate", "time_fraction", "total_distance")
#: Episode metrics aggregated when every episode has them: the fairness measures
#: reward.fairness can name besides F (every env gives them; an older record's episodes may
#: not), for formations the shape tests, and with moving targets the tracking error
#: (docs/formations.md).
OPTIONAL_METRICS = {"fairness_jain": "fairness_jain", "fairness_gini": "fairness_gini",
                    "fairness_maxmin": "fairness_maxmin",
                    "shape_success": "shape_success", "shape_time_fraction": "shape_time",
                    "first_pass_distance": "pass_distance",
                    "first_pass_time_fraction": "pass_time",
                    "first_pass_fairness": "pass_fairness",
                    "tracking_error": "tracking", "tracking_error_final": "tracking_final",
                    # Every scenario's env has these (fairness of time and of energy); an
                    # episode recorded before they existed lacks them.
                    "fairness_time": "fairness_time", "fairness_energy": "fairness_energy",
                    "energy_total": "energy_total"}


def eval_scenario(
    scenario: Scenario,
    n_agents: int | None = None,
    world_size: float | None = None,
    episode_length: int | None = None,
) -> Scenario:
    """The evaluation version of ``scenario``: any free goal finishes, no assignment.

    ``n_agents``: that many agents at random places (as many goals when navigating); agent
    groups keep their proportions (:meth:`~pymunk_fair.scenario.Scenario.agent_count_override`)."""
    over: dict[str, Any] = {"episode.finish_on": "any_free_goal", "reward.assignment": "none",
                            "reward.assignment_timing": "every_step",
                            "reward.fairness_reward": False, "episode.remove_finished": False}
    if n_agents is not None:
        over.update(scenario.agent_count_override(n_agents))
        if scenario.formation is None:
            over["goals.count"] = n_agents
            over["goals.points"] = None
    if world_size is not None:
        over["world.size"] = world_size
    if episode_length is not None:
        over["episode.length"] = episode_length
    return scenario.override(**over)


def play_without_reset(policy: Policy, envs: Any, obs: dict[str, np.ndarray]) -> Iterator[Any]:
    """Step every env of ``envs`` (a :class:`~pymunk_fair.vector.VectorEnv` just reset, ``obs``
    its observations) with ``policy``'s actions, and yield the core's outcome of each step
    (``all_done``, ``time_up``, ...: a :class:`pymunk_fair.core.StepResult`).

    The core is stepped directly, so an env whose episode ends is not reset: its state
    (``envs.core.held``, ``finished``, ``pos``) can be read at that step or any later one, its
    finished agents stay where they finished and its others go on moving. The caller stops
    iterating when it has read what it needs; :func:`evaluate_policy` is the evaluation with
    automatic resets."""
    core = envs.core
    policy.begin_episodes(core.num_envs, core.n_agents)
    while True:
        flat = {k: v.reshape(-1, *v.shape[2:]) for k, v in obs.items()}
        actions = policy.act(flat).reshape(core.num_envs, core.n_agents)
        out = core.step(core.action_forces(actions))
        obs = core.obs_dict(core.observe())
        yield out


def with_observation_of(trained_on: Scenario, other: Scenario) -> Scenario:
    """``other`` (another task: a shape, an arena) with the observation block a model was
    trained with (``trained_on``): any other setting would change what the policy sees."""
    data = other.model_dump(mode="json")
    data["observation"] = trained_on.observation.model_dump(mode="json")
    return Scenario.model_validate(data)


def summarise(episodes: list[dict[str, float]]) -> dict[str, float]:
    """Paper-table aggregation: median F, T, D and mean S, plus 10/90 percentiles of each
    (``KEY_median``, ``KEY_mean``, ``KEY_p10``, ``KEY_p90``), and the same four of every
    :data:`OPTIONAL_METRICS` entry that all episodes have (``fairness_jain_median``, ...)."""
    out: dict[str, float] = {"episodes": float(len(episodes))}
    pairs = list(zip(METRICS, ("fairness", "success", "time", "distance"), strict=True))
    pairs += [(k, short) for k, short in OPTIONAL_METRICS.items()
              if episodes and all(k in e for e in episodes)]
    for key, short in pairs:
        values = np.array([e[key] for e in episodes], dtype=np.float64)
        out[f"{short}_median"] = float(np.median(values))
        out[f"{short}_mean"] = float(values.mean())
        out[f"{short}_p10"] = float(np.percentile(values, 10))
        out[f"{short}_p90"] = float(np.percentile(values, 90))
    return out


def mean_series(series: list[np.ndarray]) -> list[float]:
    """Per-step mean of episodes' series (each (T_e + 1,), state 0 the reset): entry t is the
    mean over the episodes that reached state t (every episode does when none ended early)."""
    if not series:
        return []
    longest = max(len(a) for a in series)
    table = np.full((len(series), longest), np.nan)
    for j, a in enumerate(series):
        table[j, : len(a)] = a
    return np.nanmean(table, axis=0).tolist()


def evaluate_policy(
    policy: Policy,
    scenario: Scenario,
    episodes: int = 100,
    seed: int = 0,
    n_agents: int | None = None,
    world_size: float | None = None,
    episode_length: int | None = None,
    batch_envs: int = 50,
    progress: Callable[[int], None] | None = None,
) -> dict[str, Any]:
    """Run ``episodes`` episodes of ``policy``; returns per-episode metrics, summary and protocol.

    Episode k uses its own env seeded ``seed + 1000 k`` so results do not depend on
    ``batch_envs``. ``policy`` is a :class:`agents.policy.Policy` (a loaded checkpoint's, a
    greedy :class:`agents.policy.TrainedPolicy` of a model being trained): its
    ``begin_episodes`` is called before each batch of episodes starts, then ``act`` once per
    env step with the agents of every env of the batch (a recurrent policy's state runs on
    past an episode's end, which is not kept). ``progress(n)`` is called whenever ``n`` more
    episodes have ended. The protocol names the scenario (``protocol["scenario"]``).

    With moving targets (``formation.landmark_motion``, ``goals.motion``) the result also has
    ``tracking_error_series``: the tracking error at every state (0: the reset, t: after step
    t), the mean over the episodes (:func:`mean_series`); the episodes carry
    ``tracking_error`` and ``tracking_error_final`` (docs/formations.md).
    """
    sc = eval_scenario(scenario, n_agents, world_size, episode_length)
    results: list[dict[str, float]] = []
    tracked: list[np.ndarray] = []
    done = 0
    graphs_cut = 0
    while done < episodes:
        count = min(batch_envs, episodes - done)
        envs = make_vector_env(sc, count, seed=seed + 1000 * done)
        obs = envs.reset()
        policy.begin_episodes(count, sc.n_agents)
        pending = np.ones(count, dtype=bool)
        got: dict[int, dict[str, float]] = {}
        series: dict[int, np.ndarray] = {}
        while pending.any():
            flat = {k: v.reshape(-1, *v.shape[2:]) for k, v in obs.items()}
            actions = policy.act(flat).reshape(count, sc.n_agents)
            res = envs.step(actions)
            ended = 0
            for j, k in enumerate(np.flatnonzero(res.ended)):
                if pending[k]:
                    got[int(k)] = res.episode_metrics[j]
                    if res.tracking_series:
                        series[int(k)] = res.tracking_series[j]
                    pending[k] = False
                    ended += 1
            if ended and progress is not None:
                progress(ended)
            obs = res.obs
        results.extend(got[k] for k in range(count))
        graphs_cut += envs.core.builder.graphs_cut
        tracked.extend(series[k] for k in range(count) if k in series)
        done += count
    protocol = {"scenario": sc.name, "agents": sc.n_agents, "world_size": sc.world.size,
                "episode_length": sc.episode.length, "episodes": episodes, "seed": seed,
                "finish_on": "any_free_goal", "assignment": "none", "actions": "greedy"}
    if sc.observation.max_nodes is not None:
        # How often the cap changed what an agent saw: 0 means every graph was whole, so the
        # results equal those without the cap.
        protocol["max_nodes"] = sc.observation.max_nodes
        protocol["graphs_cut"] = graphs_cut
    out = {"episodes": results, "summary": summarise(results), "protocol": protocol}
    if sc.targets_move:
        out["tracking_error_series"] = mean_series(tracked)
    return out
