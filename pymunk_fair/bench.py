"""Environment speed, always against anchors measured in the same run.

* :func:`env_speed_report`: single-env steps/s with random actions against MPE2
  ``simple_spread`` (``pymunk-fair bench``, ``benchmarks/env_speed.py``);
* :func:`vector_speed_report`: agent-steps/s of many envs stepped together, the vector env
  against VMAS ``navigation`` on CPU
  (``pymunk-fair bench --vector``, ``benchmarks/vector_speed.py``).

Timings are reported as ratios against anchors measured in the same process, never asserted
in tests.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import importlib.util
import platform
import time
from collections.abc import Callable
from types import ModuleType
from typing import Any

import numpy as np

from .scenario import Scenario, bundled_scenarios

__all__ = [
    "env_speed", "env_speed_report", "mpe2_anchor", "mpe2_speed", "parse_counts", "vector_speed",
    "vector_speed_report", "vmas_anchor", "vmas_speed",
]

#: How the README installs the anchors (an editable install of this checkout).
INSTALL_HINT = "pip install -e '.[bench]'"
#: MPE2's simple_spread module, newest first: mpe2 1.2 ships v4, earlier releases v3.
MPE2_SPREAD_MODULES = ("simple_spread_v4", "simple_spread_v3")


def parse_counts(text: str, option: str) -> list[int]:
    """``"3,10"`` (the value of a count option such as ``--agents``) as positive ints; a
    ValueError naming ``option`` otherwise."""
    try:
        counts = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"{option} {text}: expected comma-separated integers") from None
    if not counts or min(counts) < 1:
        raise ValueError(f"{option} {text}: expected positive counts")
    return counts


def _time_loop(make_env: Callable[[], Any], steps: int, seed: int) -> float:
    """Steps per second of a ParallelEnv under uniform random actions (resets included)."""
    from .assign import load_fair_kernel

    load_fair_kernel()  # time the steady state, not the first seconds' enumeration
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


def pymunk_step_speed(scenario: str, steps: int = 2000, seed: int = 0, **overrides: Any) -> float:
    """Env steps/s of the bare pymunk space of one env: the bodies placed by a reset (agents
    with a random initial velocity, obstacles, walls), stepped ``substeps`` times per env step
    and nothing else; the anchor of "an env step within 5x of the bare pymunk step"."""
    from .env import FairNavEnv
    from .scenario import load_scenario

    env = FairNavEnv(load_scenario(scenario, **overrides))
    env.reset(seed=seed)
    world = env.world
    rng = np.random.default_rng(seed)
    for body in world.agent_bodies:
        body.velocity = tuple(rng.uniform(-1.0, 1.0, 2) * world.max_speed)
    # The same call of the physics step as the env makes (the C step on the fast path).
    space_step, h, substeps = world.space_step, world.h, world.substeps
    start = time.perf_counter()
    for _ in range(steps):
        for _ in range(substeps):
            space_step(h)
    elapsed = time.perf_counter() - start
    env.close()
    return steps / elapsed


def fair_assignment_engine() -> str:
    """Which fair assignment the env runs: the compiled kernel (with numba's version) or the
    Python path (and why)."""
    from .assign import _kernel as fair_kernel

    if fair_kernel.AVAILABLE:
        return f"compiled kernel (numba {_installed_version('numba')})"
    if fair_kernel.DISABLED:
        return "Python path (PYMUNK_FAIR_NUMBA=0)"
    return "Python path (numba is not installed)"


def _installed_version(package: str, module: ModuleType | None = None) -> str:
    version = getattr(module, "__version__", None)
    if version is None:
        try:
            version = importlib.metadata.version(package)
        except importlib.metadata.PackageNotFoundError:
            version = "(unknown version)"
    return str(version)


def _not_importable(package: str, exc: ImportError) -> str:
    """Why an anchor is unavailable, never calling an installed package missing."""
    if importlib.util.find_spec(package) is None:
        return f"{package} is not installed: {INSTALL_HINT} to measure the anchor"
    first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
    return f"{package} {_installed_version(package)} is installed but cannot be imported: {first}"


def mpe2_anchor() -> tuple[ModuleType | None, str]:
    """MPE2's ``simple_spread`` module and a description (``mpe2 1.2.0 simple_spread_v4``), or
    None and one line saying why it is unavailable (not installed, installed without a
    ``simple_spread_v3``/``v4``, or not importable)."""
    try:
        import mpe2
    except ImportError as exc:
        return None, _not_importable("mpe2", exc)
    version = _installed_version("mpe2", mpe2)
    for name in MPE2_SPREAD_MODULES:
        try:
            module = importlib.import_module(f"mpe2.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"mpe2.{name}":  # this release has no such module: try the next
                continue
            return None, f"mpe2 {version} is installed but mpe2.{name} cannot be imported: {exc}"
        except ImportError as exc:
            return None, f"mpe2 {version} is installed but mpe2.{name} cannot be imported: {exc}"
        return module, f"mpe2 {version} {name}"
    versions = "/".join(n.rsplit("_", 1)[1] for n in reversed(MPE2_SPREAD_MODULES))
    return None, f"mpe2 {version} is installed but has no simple_spread_{versions}"


def vmas_anchor() -> tuple[ModuleType | None, str]:
    """The ``vmas`` module and a description (``vmas 1.5.0``), or None and why not."""
    try:
        import torch  # noqa: F401 - vmas needs it; a missing torch is reported as such
        import vmas
    except ImportError as exc:
        return None, _not_importable("vmas", exc)
    return vmas, f"vmas {_installed_version('vmas', vmas)}"


def mpe2_speed(n_agents: int, steps: int = 2000, seed: int = 0) -> float | None:
    """Steps/s of MPE2 ``simple_spread`` with ``n_agents`` (None when mpe2 or its
    simple_spread is unavailable; :func:`mpe2_anchor` says why)."""
    spread, _ = mpe2_anchor()
    if spread is None:
        return None
    return _time_loop(lambda: spread.parallel_env(N=n_agents, max_cycles=25), steps, seed)


def env_speed_report(
    agent_counts: list[int],
    steps: int = 2000,
    repeats: int = 3,
    seed: int = 0,
    echo: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Measure nav<N> (FA every step), MPE2 simple_spread<N> and the bare pymunk step of the
    same bodies, alternately; best of ``repeats`` each."""
    _, anchor_about = mpe2_anchor()
    rows = []
    for n in agent_counts:
        name = f"nav{n}"
        extra = {} if name in bundled_scenarios() else {"agents.count": n, "goals.count": n}
        if extra:
            name = "nav3"
        # The three measurements alternate in every repeat, so that a slow moment of the
        # machine falls on all of them rather than on one.
        ours_runs, anchors, bare_runs = [], [], []
        for _ in range(repeats):
            ours_runs.append(env_speed(name, steps, seed, **extra))
            anchors.append(mpe2_speed(n, steps, seed))
            bare_runs.append(pymunk_step_speed(name, steps, seed, **extra))
        ours, bare = max(ours_runs), max(bare_runs)
        anchor = None if anchors[0] is None else max(anchors)
        rows.append(
            {
                "agents": n,
                "pymunk_fair_steps_per_s": ours,
                "mpe2_simple_spread_steps_per_s": anchor,
                "ratio": None if anchor is None else ours / anchor,
                "bare_pymunk_steps_per_s": bare,
                "env_step_vs_bare_pymunk": bare / ours,
            }
        )
    echo(f"single env, random actions, {steps} steps, best of {repeats} ({platform.processor() or platform.machine()})")
    echo(f"{'agents':>6} {'pymunk-fair/s':>14} {'mpe2 spread/s':>14} {'ratio':>7} "
         f"{'pymunk/s':>9} {'env/pymunk':>10}")
    for r in rows:
        anchor = r["mpe2_simple_spread_steps_per_s"]
        anchor_text = "n/a" if anchor is None else f"{anchor:.0f}"
        ratio_text = "n/a" if r["ratio"] is None else f"{r['ratio']:.2f}x"
        echo(
            f"{r['agents']:>6} {r['pymunk_fair_steps_per_s']:>14.0f} "
            f"{anchor_text:>14} {ratio_text:>7} {r['bare_pymunk_steps_per_s']:>9.0f} "
            f"{r['env_step_vs_bare_pymunk']:>9.1f}x"
        )
    echo("pymunk/s: the same bodies' bare pymunk space, substeps per env step; env/pymunk: "
         "how many times longer an env step takes")
    engine = fair_assignment_engine()
    echo(f"fair assignment: {engine}")
    if rows and rows[0]["mpe2_simple_spread_steps_per_s"] is None:
        echo(anchor_about)
    else:
        echo(f"anchor: {anchor_about}")
    return {"steps": steps, "repeats": repeats, "seed": seed, "anchor": anchor_about,
            "fair_assignment": engine, "rows": rows}


# ----------------------------------------------------------------------------- vector envs
def vector_speed(
    scenario: str | Scenario, num_envs: int, env_steps: int = 4000, seed: int = 0
) -> float:
    """Agent-steps/s of the vector env (:func:`~pymunk_fair.vector.make_vector_env`) of
    ``num_envs`` envs under uniform random actions.

    Ended episodes are reset inside the timing, as in training. About ``env_steps`` env steps
    are timed (at least 20 vector steps).
    """
    from .assign import load_fair_kernel
    from .vector import make_vector_env

    load_fair_kernel()  # time the steady state, not the first seconds' enumeration
    envs = make_vector_env(scenario, num_envs, seed=seed)
    envs.reset()
    steps = max(20, env_steps // num_envs)
    actions = np.random.default_rng(seed).integers(0, 5, (steps + 5, num_envs, envs.n_agents))
    for t in range(5):  # warm-up: first-call caches
        envs.step(actions[t])
    start = time.perf_counter()
    for t in range(steps):
        envs.step(actions[5 + t])
    elapsed = time.perf_counter() - start
    envs.close()
    return steps * num_envs * envs.n_agents / elapsed


def vmas_speed(
    n_agents: int, num_envs: int, env_steps: int = 4000, seed: int = 0, max_steps: int = 25
) -> float | None:
    """Agent-steps/s of VMAS ``navigation`` on CPU (None when vmas is unavailable;
    :func:`vmas_anchor` says why).

    Discrete actions, uniform random, episodes of ``max_steps`` with done envs reset inside the
    timing (one batched ``reset()`` when all are done, the cheapest way VMAS offers); torch
    runs on one thread, like numpy here.
    """
    vmas, _ = vmas_anchor()
    if vmas is None:
        return None
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        env = vmas.make_env(
            "navigation", num_envs=num_envs, device="cpu", continuous_actions=False, seed=seed,
            n_agents=n_agents, max_steps=max_steps,
        )
        env.reset()
        steps = max(20, env_steps // num_envs)
        gen = torch.Generator().manual_seed(seed)
        actions = torch.randint(0, 5, (steps + 5, n_agents, num_envs), generator=gen)

        def step(t: int) -> None:
            _, _, dones, _ = env.step(list(actions[t]))
            if bool(dones.all()):  # the usual case: every env hits max_steps together
                env.reset()
            elif bool(dones.any()):
                for i in torch.nonzero(dones).flatten().tolist():
                    env.reset_at(i)

        for t in range(5):
            step(t)
        start = time.perf_counter()
        for t in range(steps):
            step(5 + t)
        elapsed = time.perf_counter() - start
    finally:
        torch.set_num_threads(threads)
    return steps * num_envs * n_agents / elapsed


def vector_speed_report(
    scenarios: list[str],
    env_counts: list[int],
    env_steps: int = 4000,
    repeats: int = 3,
    seed: int = 0,
    echo: Callable[[str], None] = print,
) -> dict[str, Any]:
    """The vector env vs VMAS navigation (same agent count), at each env count, alternately;
    agent-steps/s, best of ``repeats`` each."""
    from .scenario import load_scenario

    _, anchor_about = vmas_anchor()
    rows = []
    for name in scenarios:
        sc = load_scenario(name)
        n_agents = sc.n_agents
        for b in env_counts:
            vector_runs, anchors, bare_runs = [], [], []
            for _ in range(repeats):  # alternating, as in env_speed_report
                vector_runs.append(vector_speed(sc, b, env_steps, seed))
                anchors.append(vmas_speed(n_agents, b, env_steps, seed))
                bare_runs.append(pymunk_step_speed(name, 2000, seed))
            vector, bare = max(vector_runs), max(bare_runs)
            anchor = None if anchors[0] is None else max(anchors)
            rows.append({
                "scenario": name, "agents": n_agents, "envs": b,
                "vector_agent_steps_per_s": vector,
                "vmas_navigation_agent_steps_per_s": anchor,
                "vector_over_vmas": None if anchor is None else vector / anchor,
                "bare_pymunk_steps_per_s": bare,
                # Time of one env step in the vector env (B envs step together) over one bare
                # pymunk env step of the same bodies.
                "env_step_vs_bare_pymunk": bare / (vector / n_agents),
            })
    echo(f"agent-steps/s, random actions, resets included, ~{env_steps} env steps per "
         f"measurement, best of {repeats} ({platform.processor() or platform.machine()})")
    echo(f"{'scenario':>10} {'envs':>5} {'vector':>9} {'vmas nav':>9} {'/vmas':>6} "
         f"{'env/pymunk':>10}")
    for r in rows:
        anchor = r["vmas_navigation_agent_steps_per_s"]
        anchor_text = "n/a" if anchor is None else f"{anchor:.0f}"
        vs_vmas = "n/a" if anchor is None else f"{r['vector_over_vmas']:.2f}x"
        echo(
            f"{r['scenario']:>10} {r['envs']:>5} {r['vector_agent_steps_per_s']:>9.0f} "
            f"{anchor_text:>9} {vs_vmas:>6} {r['env_step_vs_bare_pymunk']:>9.1f}x"
        )
    echo("env/pymunk: an env step of the vector env (B envs per vector step) against the bare "
         "pymunk step of one env's bodies")
    engine = fair_assignment_engine()
    echo(f"fair assignment: {engine}")
    if rows and rows[0]["vmas_navigation_agent_steps_per_s"] is None:
        echo(anchor_about)
    else:
        echo(f"anchor: {anchor_about} navigation")
    return {"env_steps": env_steps, "repeats": repeats, "seed": seed, "anchor": anchor_about,
            "fair_assignment": engine, "rows": rows}
