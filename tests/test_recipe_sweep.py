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


def test_the_final_model_counts_for_the_quality_at_the_runs_end(sweep, tmp_path) -> None:
    """A run whose checkpoints miss the paper's quality and whose final model (the tail
    average, ``average-UPDATE.pt``) meets it reaches it at the run's end; the goal table shows
    the final model."""
    import json

    assert train_config(pymunk_fair.load_scenario("nav3"),
                        total_steps=2_000_000).total_steps == 2_000_000
    assert sweep.VARIANTS["steps-2m"] == ("train.total_steps=2000000",)
    run = tmp_path / "baseline-s0"
    run.mkdir()
    history = [{"updates": 75, "wall_time_s": 60.0, "success_mean": 0.96},
               {"updates": 150, "wall_time_s": 130.0, "success_mean": 0.97}]
    (run / "result.json").write_text(json.dumps({
        "history": history, "updates": 150, "env_steps": 480_000, "wall_time_s": 140.0,
        "seed": 0}))

    def summary(s3, f3, s10, f10):
        return [{"protocol": {"agents": 3}, "summary": {
                    "success_mean": s3, "fairness_median": f3, "time_median": 0.4,
                    "distance_median": 4.0}},
                {"protocol": {"agents": 10}, "summary": {
                    "success_mean": s10, "fairness_median": f10, "time_median": 0.8,
                    "distance_median": 10.5}}]

    for update in (75, 150):  # cached evaluations: nothing is evaluated here
        (run / f"ckpt-{update:07d}.pt").write_bytes(b"")
        (run / f"eval-paper-{update}-seed-7-episodes-100.json").write_text(
            json.dumps(summary(0.99, 1.97, 0.95, 1.25)))  # S at m = 10 short
    (run / "average-0000150.pt").write_bytes(b"")  # the tail average: the final model
    (run / "eval-paper-final-seed-7-episodes-100.json").write_text(json.dumps(summary(1.0, 2.0, 0.97, 1.3)))
    (row,) = sweep.summarise(tmp_path, ["baseline"], 75, 7)
    assert [c["updates"] for c in row["checkpoints"]] == [75, 150]
    assert row["minutes_to_paper_quality"] == pytest.approx(140.0 / 60)
    assert row["steps_to_paper_quality"] == 480_000
    assert row["minutes_to_s95"] == pytest.approx(1.0)
    table = sweep.final_model_table([row])
    assert "| baseline | 0 | 2.3 | 1.0 | 2.3 | 2.00 / 100.0 / 0.40 / 4.00 | " \
           "1.30 / 97.0 / 0.80 / 10.50 |" in table
    # Another evaluation seed is another cache: seed 8 evaluates the (empty, so unreadable)
    # checkpoints instead of reading the seed-7 files.
    with pytest.raises(subprocess.CalledProcessError):
        sweep.run_summary(run, 75, 8)
