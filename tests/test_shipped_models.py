"""The shipped models reproduce the results page: `models/SCENARIO-MODEL.pt` evaluated by the
documented `pymunk-fair eval` command gives, episode for episode, the metrics recorded in the
committed sweep (`results/reproduce/GROUP/MODEL-s0/eval-paper.json`) that the page is made of.

Episode k of an evaluation is seeded on its own (seed + 1000 k), so the first few episodes of
the documented command are the first few of the recorded 100; the test runs 4 of them."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from agents.paper.experiments import EXPERIMENTS, variant_slug
from agents.policy import load_policy

ROOT = Path(__file__).resolve().parents[1]
SWEEP = ROOT / "results" / "reproduce"
KEYS = ("fairness", "success_rate", "time_fraction", "total_distance")


def _shipped() -> list[tuple[str, str, Path, Path]]:
    found = []
    for exp in EXPERIMENTS.values():
        if exp.name == "example" or not exp.ships_models:
            continue
        for variant in exp.variants:
            model = ROOT / "models" / f"{exp.scenario}-{variant_slug(variant)}.pt"
            recorded = SWEEP / (exp.group or exp.name) / f"{variant_slug(variant)}-s0"
            if model.is_file() and (recorded / "eval-paper.json").is_file():
                found.append((exp.name, variant, model, recorded))
    return found


SHIPPED = _shipped()


def _weights(policy) -> dict:
    """The tensors of a loaded policy: a FEN policy keeps its networks apart from ``model``."""
    networks = getattr(policy, "networks", None)
    return (networks if networks is not None else policy.model).state_dict()


def test_the_navigation_models_ship_with_their_results() -> None:
    assert {v for name, v, _, _ in SHIPPED if name == "nav"} == {"RA", "OA", "FA", "FA+FR"}


@pytest.mark.parametrize(("experiment", "variant", "model", "recorded"), SHIPPED,
                         ids=[f"{e}-{v}" for e, v, _, _ in SHIPPED])
def test_shipped_model_reproduces_its_recorded_episodes(experiment, variant, model, recorded,
                                                        tmp_path) -> None:
    from typer.testing import CliRunner

    from agents.cli import app

    # The shipped file is the run's final model, weight for weight.
    shipped, _ = load_policy(model)
    final, payload = load_policy(recorded / "final.pt")
    for key, value in _weights(final).items():
        assert torch.equal(_weights(shipped)[key], value), key
    data = json.loads((recorded / "eval-paper.json").read_text())
    by_m = {r["protocol"]["agents"]: r for r in data["results"]}
    # The navigation models at 3 and 10 agents, the others at 3 (keeps the suite short).
    counts = [m for m in ((3, 10) if experiment == "nav" else (3,)) if m in by_m]
    episodes = 4 if experiment == "nav" else 2
    proto = by_m[counts[0]]["protocol"]
    out = tmp_path / "eval.json"
    res = CliRunner().invoke(app, [
        "eval", str(model), "--agents", ",".join(map(str, counts)), "--episodes", str(episodes),
        "--seed", str(proto["seed"]), "--world-size", str(proto["world_size"]),
        "--episode-length", str(proto["episode_length"]), "--json", str(out)])
    assert res.exit_code == 0, res.output
    for row in json.loads(out.read_text()):
        want = by_m[row["protocol"]["agents"]]["episodes"][:episodes]
        got = [{k: e[k] for k in KEYS} for e in row["episodes"]]
        assert got == [{k: e[k] for k in KEYS} for e in want]
