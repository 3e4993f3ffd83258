"""benchmarks/recipe_sweep.py: every variant is a valid recipe that keeps the paper's reward,
and its tables say what the runs measured."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

import pymunk_fair
from agents.config import train_config

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "recipe_sweep.py"


@pytest.fixture(scope="module")
def sweep():
    sys.path.insert(0, str(SCRIPT.parent))
    try:
        spec = importlib.util.spec_from_file_location("recipe_sweep", SCRIPT)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        yield module
    finally:
        sys.path.remove(str(SCRIPT.parent))


def test_every_variant_is_a_valid_train_config_that_keeps_the_reward(sweep) -> None:
    nav3 = pymunk_fair.load_scenario("nav3")
    base = train_config(nav3)
    assert sweep.VARIANTS["baseline"] == ()

    def config(name: str):
        sets = sweep.VARIANTS[name]
        assert all(s.startswith("train.") for s in sets), name  # never the reward block
        # A typo fails here, not hours into a sweep.
        return train_config(nav3, **dict(s.removeprefix("train.").split("=", 1) for s in sets))

    for name, sets in sweep.VARIANTS.items():
        cfg = config(name)
        if sets:
            assert cfg != base, name

    # The rollout variant keeps the batch; envs-64 halves it.
    def batch(name: str) -> int:
        return config(name).num_envs * config(name).rollout_steps

    assert batch("rollout-50") == batch("baseline") == 2 * batch("envs-64")


def _row(variant: str, seed: int, s95: float | None, quality: float | None) -> dict:
    paper = {"3": {"success_mean": 0.99, "fairness_median": 1.9},
             "10": {"success_mean": 0.95, "fairness_median": 1.2}}
    return {"variant": variant, "seed": seed, "minutes": 8.0 + seed, "minutes_to_s95": s95,
            "best_training_s": 0.94, "minutes_to_paper_quality": quality,
            "checkpoints": [{"paper": paper}]}


def test_the_tables(sweep) -> None:
    rows = [_row("baseline", 0, None, None), _row("baseline", 1, 7.0, None)]
    table = sweep.table(rows)
    assert "| baseline | 0 | 8.0 | not reached (best 94.0 %) | not reached | 99.0 / 1.90 | " \
           "95.0 / 1.20 |" in table
    assert "| baseline | 1 | 9.0 | 7.0 | not reached |" in table
    summary = sweep.variant_table(rows)
    assert "| baseline | 2 | 1 of 2 (mean 7.0 min) | 0 of 2 | 99.0 / 1.90 | 95.0 / 1.20 | 8.5 |" \
        in summary


def test_an_unknown_variant_is_one_line(tmp_path) -> None:
    res = subprocess.run([sys.executable, str(SCRIPT), "--out", str(tmp_path), "--variants",
                          "baseline,epochs-3"], capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 2
    assert "--variants: unknown epochs-3; known: baseline" in res.stderr
