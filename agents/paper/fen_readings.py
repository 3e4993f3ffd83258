"""Readings of the paper's FEN row: which behaviour could give F about 1.0-1.1, S = 10.0 %,
T = 1 and D 1.5-7.3 at m = 3..10 (paper protocol)?

The paper gives no FEN settings and no weights ship. This evaluates, under the paper protocol
and on episodes of their own (:data:`READINGS_SEED`), our FEN model deployed in every way the
method allows (the controller greedy or sampled, or one sub-policy acting throughout) and, as
references for "barely moving", policies that pick uniformly random actions (moving with
probability p, else no-op). The results page puts the table beside the paper's row.

Run as ``python -m agents.paper.fen_readings MODEL --out FILE.json``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..modeling import obs_to_torch

__all__ = ["READINGS_SEED", "fen_readings"]

#: Episode seed of the readings (episode k: READINGS_SEED + 1000 k).
READINGS_SEED = 400_000
COUNTS = (3, 5, 7, 10)


class _Deployed:
    """A FEN model deployed with a fixed sub-policy, or with the controller sampled."""

    recurrent = False

    def __init__(self, policy: Any, z: int | None, seed: int = 0) -> None:
        self.policy, self.nets, self.z = policy, policy.networks, z
        self.g = torch.Generator().manual_seed(seed)
        self.step, self.choices = 0, None

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        return self.logits(obs_to_torch(obs)).argmax(-1).numpy()

    def begin_episodes(self, num_envs: int, n_agents: int) -> None:
        self.step, self.choices = 0, None

    @torch.no_grad()
    def logits(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        s = obs["ego"].shape[0]
        if self.z is not None:
            return self.nets.sub_logits(obs, torch.full((s,), self.z, dtype=torch.long))
        if self.choices is None or self.choices.shape[0] != s:
            self.step = 0
        if self.step % self.policy.period == 0:
            ctrl, _ = self.nets.controller_forward(obs)
            probs = torch.softmax(ctrl, -1)
            self.choices = torch.multinomial(probs, 1, generator=self.g).squeeze(-1)
        self.step += 1
        return self.nets.sub_logits(obs, self.choices)


class _Random:
    """Uniformly random actions, each agent moving with probability ``p`` (else no-op)."""

    recurrent = False

    def __init__(self, p: float, seed: int = 0) -> None:
        self.p = p
        self.g = torch.Generator().manual_seed(seed)

    def begin_episodes(self, num_envs: int, n_agents: int) -> None:
        pass  # no state

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        return self.logits(obs_to_torch(obs)).argmax(-1).numpy()

    def logits(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        s = obs["ego"].shape[0]
        out = torch.rand((s, 5), generator=self.g)
        still = torch.rand((s,), generator=self.g) >= self.p
        out[still, 0] = 10.0
        return out


def fen_readings(model: Path, episodes: int = 100, seed: int = READINGS_SEED) -> dict[str, Any]:
    """Every reading at every count: {reading: {m: summary}}."""
    from pymunk_fair.scenario import Scenario

    from ..evaluate import evaluate_policy
    from ..policy import load_policy
    from ..protocols import paper_protocol

    torch.set_num_threads(1)
    policy, payload = load_policy(model)
    sc = Scenario.model_validate(payload["scenario"])
    readings: dict[str, Any] = {"FEN, controller greedy (as deployed)": policy,
                                "FEN, controller sampled": _Deployed(policy, None)}
    for z in range(policy.networks.k):
        kind = "the env reward" if z == 0 else "diversity"
        readings[f"FEN, sub-policy {z} only ({kind})"] = _Deployed(policy, z)
    for p in (1.0, 0.5, 0.2):
        readings[f"random actions, moving with p = {p:g}"] = _Random(p)
    out: dict[str, Any] = {"model": str(model), "episodes": episodes, "seed": seed,
                           "readings": {}}
    for name, deployed in readings.items():
        out["readings"][name] = {}
        for m in COUNTS:
            size, length = paper_protocol(False, m)
            res = evaluate_policy(deployed, sc, episodes=episodes, seed=seed, n_agents=m,
                                  world_size=size, episode_length=length)
            out["readings"][name][str(m)] = res["summary"]
    return out


def format_readings(data: dict[str, Any], paper: dict[tuple, tuple]) -> str:
    """The readings as a Markdown table (F, S %, T, D per count), the paper's row first."""
    head = "| reading | " + " | ".join(f"m={m}: F / S % / T / D" for m in COUNTS) + " |"
    lines = [head, "|---|" + "---|" * len(COUNTS)]
    lines.append("| paper's FEN | " + " | ".join(
        "{:.2f} / {:.1f} / {:.2f} / {:.2f}".format(*paper[(m, "FEN")]) for m in COUNTS) + " |")
    for name, by_m in data["readings"].items():
        cells = []
        for m in COUNTS:
            s = by_m[str(m)]
            cells.append(f"{s['fairness_median']:.2f} / {100 * s['success_mean']:.1f} / "
                         f"{s['time_median']:.2f} / {s['distance_median']:.2f}")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    from ._measure import measurement_main
    from .paper_results import PAPER_TABLES

    measurement_main(__doc__, "a FEN checkpoint (models/nav3-fen.pt)",
                     lambda inputs, episodes: fen_readings(inputs[0], episodes),
                     lambda data: format_readings(data, PAPER_TABLES["fen"]), argv, many=False)


if __name__ == "__main__":
    main()
