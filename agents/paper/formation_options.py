"""The reference code's two other formation rules, measured as scenario options on trained
models: the turning ring (``formation.phase: turning``: the circle's expected positions follow
the agents' smallest polar angle at every step) against the fixed ring of the reset, and the
line that grows with the arena (``formation.length: arena``, 0.8 x world size) against the
fixed 1.6. Both are deployment-time measurements of the circle-trained models; nothing is
retrained.

The line rules differ only outside the 2 x 2 arena (0.8 x 2 = 1.6), so the line is measured in
the 3 x 3 arena of the navigation protocol with 50-step episodes; the ring in the formation
protocol (2 x 2, 50 steps).

Run as ``python -m agents.paper.formation_options RUN_FOLDER ... --out FILE.json``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

__all__ = ["measure_options"]

#: (name, scenario, agent counts, arena side, episode length, {rule: overrides}).
MEASUREMENTS = (
    ("ring", "formation-circle", (3, 5), 2.0, 50,
     {"fixed (default)": {}, "turning": {"formation.phase": "turning"}}),
    ("line", "formation-line", (5,), 3.0, 50,
     {"1.6 (default)": {}, "0.8 x world size": {"formation.length": "arena"}}),
)
KEYS = ("fairness_median", "success_mean", "shape_success_mean", "time_median",
        "pass_time_median", "distance_median", "pass_distance_median")


def measure_options(run_folders: list[Path], episodes: int = 100,
                    seed: int = 100_000) -> dict[str, Any]:
    """Every measurement, rule, model and count: the evaluation summary's key statistics."""
    import torch

    from pymunk_fair.scenario import Scenario, load_scenario

    from ..evaluate import evaluate_policy, with_observation_of
    from ..policy import load_policy

    torch.set_num_threads(1)
    out: dict[str, Any] = {"episodes": episodes, "seed": seed, "measurements": []}
    for folder in run_folders:
        policy, payload = load_policy(Path(folder) / "final.pt")
        trained_on = Scenario.model_validate(payload["scenario"])
        for name, scenario, counts, size, length, rules in MEASUREMENTS:
            for rule, overrides in rules.items():
                base = with_observation_of(trained_on, load_scenario(scenario, **overrides))
                for m in counts:
                    summary = evaluate_policy(policy, base, episodes=episodes, seed=seed,
                                              n_agents=m, world_size=size,
                                              episode_length=length)["summary"]
                    out["measurements"].append({
                        "measurement": name, "rule": rule, "model": trained_on.reward.variant,
                        "run": str(folder), "agents": m, "world_size": size,
                        "episode_length": length, **{k: summary[k] for k in KEYS}})
    return out


def format_options(data: dict[str, Any]) -> str:
    """The measurements as a Markdown table."""
    lines = ["| shape | rule | model | m | F | S % | S % (shape) | T | T (first pass) | D | "
             "D (first pass) |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in data["measurements"]:
        lines.append(
            f"| {r['measurement']} | {r['rule']} | {r['model']} | {r['agents']} | "
            f"{r['fairness_median']:.2f} | {100 * r['success_mean']:.1f} | "
            f"{100 * r['shape_success_mean']:.1f} | {r['time_median']:.2f} | "
            f"{r['pass_time_median']:.2f} | {r['distance_median']:.2f} | "
            f"{r['pass_distance_median']:.2f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    from ._measure import measurement_main

    measurement_main(__doc__, "run folders holding final.pt", measure_options, format_options,
                     argv)


if __name__ == "__main__":
    main()
