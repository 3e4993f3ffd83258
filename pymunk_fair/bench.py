"""Environment speed: single-env steps/s with random actions, against MPE2 in the same run.

Timings are reported as ratios against anchors measured in the same process, never asserted
in tests. ``pymunk-fair bench`` and ``benchmarks/env_speed.py`` call :func:`env_speed_report`.
"""

from __future__ import annotations

import platform
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from .scenario import bundled_scenarios

__all__ = ["env_speed", "env_speed_report", "mpe2_speed"]


def _time_loop(make_env: Callable[[], Any], steps: int, seed: int) -> float:
    """Steps per second of a ParallelEnv under uniform random actions (resets included)."""
    env = make_env()
    env.reset(seed=seed)
    spaces = {a: env.action_space(a) for a in env.possible_agents}
    for k, a in enumerate(env.possible_agents):
        spaces[a].seed(seed + k)
    rng = np.random.default_rng(seed)
    done_steps = 0
    start = time.perf_counter()
    while done_steps < steps:
        if not env.agents:
            env.reset(seed=int(rng.integers(2**31)))
        actions = {a: spaces[a].sample() for a in env.agents}
        env.step(actions)
        done_steps += 1
    elapsed = time.perf_counter() - start
    env.close()
    return steps / elapsed


def env_speed(scenario: str, steps: int = 2000, seed: int = 0, **overrides: Any) -> float:
    """Steps/s of one pymunk-fair env (full observations; the scenario's assignment)."""
    from .env import parallel_env

    return _time_loop(lambda: parallel_env(scenario, **overrides), steps, seed)


def mpe2_speed(n_agents: int, steps: int = 2000, seed: int = 0) -> float | None:
    """Steps/s of MPE2 ``simple_spread`` with ``n_agents`` (None when mpe2 is not installed)."""
    try:
        from mpe2 import simple_spread_v3
    except ImportError:
        return None
    return _time_loop(
        lambda: simple_spread_v3.parallel_env(N=n_agents, max_cycles=25), steps, seed
    )


def env_speed_report(
    agent_counts: list[int],
    steps: int = 2000,
    repeats: int = 3,
    seed: int = 0,
    echo: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Measure nav<N> (FA every step) and MPE2 simple_spread<N>; best of ``repeats``."""
    rows = []
    for n in agent_counts:
        name = f"nav{n}"
        extra = {} if name in bundled_scenarios() else {"agents.count": n, "goals.count": n}
        if extra:
            name = "nav3"
        ours = max(env_speed(name, steps, seed, **extra) for _ in range(repeats))
        anchors = [mpe2_speed(n, steps, seed) for _ in range(repeats)]
        anchor = None if anchors[0] is None else max(anchors)
        rows.append(
            {
                "agents": n,
                "pymunk_fair_steps_per_s": ours,
                "mpe2_simple_spread_steps_per_s": anchor,
                "ratio": None if anchor is None else ours / anchor,
            }
        )
    echo(f"single env, random actions, {steps} steps, best of {repeats} ({platform.processor() or platform.machine()})")
    echo(f"{'agents':>6} {'pymunk-fair/s':>14} {'mpe2 spread/s':>14} {'ratio':>7}")
    for r in rows:
        anchor = r["mpe2_simple_spread_steps_per_s"]
        anchor_text = "n/a" if anchor is None else f"{anchor:.0f}"
        ratio_text = "n/a" if r["ratio"] is None else f"{r['ratio']:.2f}x"
        echo(
            f"{r['agents']:>6} {r['pymunk_fair_steps_per_s']:>14.0f} "
            f"{anchor_text:>14} {ratio_text:>7}"
        )
    if rows and rows[0]["mpe2_simple_spread_steps_per_s"] is None:
        echo("mpe2 is not installed: pip install 'pymunk-fair[bench]' to measure the anchor")
    return {"steps": steps, "repeats": repeats, "seed": seed, "rows": rows}
