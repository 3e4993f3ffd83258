"""`pymunk-fair reproduce`: runs that start from another run's final model (``scale-tuned``)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from agents.paper import reproduce as rep
from agents.paper.experiments import EXPERIMENTS
from agents.paper.reproduce import ReproduceError, plan_runs, run_sweep


class _FakeRuns:
    """Stands for the local processes: a run 'trains' when the sweep waits on it, writing its
    final model unless it is told to fail; the order of starts is recorded."""

    started: list[str] = []
    failing: set[str] = set()

    def __init__(self, jobs: int | None) -> None:
        self.jobs = jobs or 2

    def capacity(self) -> int:
        return self.jobs

    def start(self, plan, evals):
        type(self).started.append(plan.label)
        return plan

    def wait(self, handles, timeout):
        for plan in handles:
            if plan.label not in self.failing:
                (plan.folder / "final.pt").write_bytes(b"")
                for ev in plan.evals:
                    (plan.folder / f"eval-{ev.name}.json").write_text("{}")
        return list(handles)

    def outcome(self, plan, handle):
        return "boom" if plan.label in self.failing else None

    def stop(self, handles) -> None:
        pass


@pytest.fixture
def fake_runs(monkeypatch):
    monkeypatch.setattr(rep, "_LocalRuns", _FakeRuns)
    _FakeRuns.started, _FakeRuns.failing = [], set()
    return _FakeRuns


def test_a_tuned_run_starts_from_its_base_runs_final_model(tmp_path: Path) -> None:
    plans = {p.label: p for p in plan_runs(["scale-tuned"], tmp_path, 2, variants=("FA+FR",))}
    assert list(plans) == ["nav/fafr-s0", "nav/fafr-s1", "scale-tuned/fafr-s0",
                           "scale-tuned/fafr-s1"]
    tuned = plans["scale-tuned/fafr-s1"]
    assert tuned.needs == tmp_path / "nav" / "fafr-s1" / "final.pt"
    assert tuned.config["train"]["init_from"] == tuned.needs.as_posix()
    assert tuned.config["scenario"]["agents"]["count"] == 10
    assert tuned.config["train"]["total_steps"] == 480_000
    assert plans["nav/fafr-s1"].needs is None
    assert plans["nav/fafr-s1"].config["train"]["init_from"] is None


def test_the_sweep_trains_the_base_first_and_fails_what_a_failed_base_holds(
        tmp_path: Path, fake_runs) -> None:
    plans = plan_runs(["scale-tuned"], tmp_path, 1, variants=("FA+FR",))
    for p in plans:
        p.folder.mkdir(parents=True)
    # Listed first, the tuned run still waits for its base (two jobs, one of them idle).
    assert run_sweep(list(reversed(plans)), jobs=2) == []
    assert fake_runs.started == ["nav/fafr-s0", "scale-tuned/fafr-s0"]

    other = tmp_path / "other"
    plans = plan_runs(["scale-tuned"], other, 1, variants=("OA",))
    fake_runs.started, fake_runs.failing = [], {"nav/oa-s0"}
    failures = run_sweep(plans, jobs=2)
    assert fake_runs.started == ["nav/oa-s0"]
    assert failures == ["nav/oa-s0: boom", "scale-tuned/oa-s0: its base model "
                        f"{other / 'nav' / 'oa-s0' / 'final.pt'} was not trained"]


def test_a_base_neither_trained_nor_planned_is_refused(tmp_path: Path, monkeypatch) -> None:
    alone = dataclasses.replace(EXPERIMENTS["scale-tuned"], reuses=())
    monkeypatch.setitem(EXPERIMENTS, "scale-tuned", alone)
    with pytest.raises(ReproduceError, match=r"scale-tuned/oa-s0: starts from .*nav/oa-s0/"
                                             r"final.pt, which is not trained"):
        plan_runs(["scale-tuned"], tmp_path, 1, variants=("OA",))
    # Once the base model is there (trained by an earlier sweep), the run is planned.
    (tmp_path / "nav" / "oa-s0").mkdir(parents=True)
    (tmp_path / "nav" / "oa-s0" / "final.pt").write_bytes(b"")
    (plan,) = plan_runs(["scale-tuned"], tmp_path, 1, variants=("OA",))
    assert plan.label == "scale-tuned/oa-s0"


def test_the_beyond_page_says_what_fine_tuning_changed() -> None:
    from agents.paper.beyond_page import _tuning_change

    exp = EXPERIMENTS["scale-tuned"]
    models = {"OA, trained with 3": [], "OA, fine-tuned with 10": [],
              "FA+FR, trained with 3": []}  # FA+FR has no tuned runs yet: no line for it
    timed = {("OA, trained with 3", 100, "S %"): (89.6, 88.0, 91.0),
             ("OA, fine-tuned with 10", 100, "S %"): (93.4, 92.0, 95.0),
             ("OA, trained with 3", 100, "F"): (0.92, 0.9, 0.95),
             ("OA, fine-tuned with 10", 100, "F"): (0.85, 0.8, 0.9),
             ("OA, fine-tuned with 10", 100, "D"): (150.0, 140.0, 160.0)}
    small = {("OA, trained with 3", 3, "S %"): (99.3, 98.0, 100.0),
             ("OA, fine-tuned with 10", 3, "S %"): (99.7, 99.0, 100.0)}
    text = "\n".join(_tuning_change(exp, models, [timed, small]))
    assert "- OA: m = 3: S 99.3 → 99.7; m = 100: S 89.6 → 93.4, F 0.92 → 0.85." in text
    assert "FA+FR:" not in text and "D " not in text.split("OA:")[1]
    assert _tuning_change(exp, {"OA, trained with 3": []}, [timed]) == []


def test_the_frontier_reward_is_fine_tuned_under_its_own_reward(tmp_path: Path) -> None:
    """``scale-frontier`` starts each run from the frontier part of the same seed and keeps
    that part's fairness reward (fine-tuning under the paper's would change two things)."""
    plans = {p.label: p for p in plan_runs(["scale-frontier"], tmp_path, 1)}
    tuned = plans["scale-frontier/fafr-s0"]
    assert tuned.needs == tmp_path / "frontier-l2-t7" / "fafr-s0" / "final.pt"
    base = plans["frontier-l2-t7/fafr-s0"].config["scenario"]["reward"]
    reward = tuned.config["scenario"]["reward"]
    assert (reward["fairness_lambda"], reward["fairness_shift"]) == (2.0, 7.0)
    assert {k: reward[k] for k in base} == base
    assert tuned.config["scenario"]["agents"]["count"] == 10
    assert tuned.config["train"]["total_steps"] == 480_000
    # Its page compares the fine-tuned models with scale-tuned's, which it reuses.
    assert {"scale-tuned/oa-s0", "scale-tuned/fafr-s0"} <= set(plans)
