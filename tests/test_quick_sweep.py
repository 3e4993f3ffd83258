"""The quick sweep of docs/reproduce.md, as a new user follows it: the report of a sweep whose
models barely trained (zero medians) is written, not a ZeroDivisionError; ``reproduce example``
on it names the options to repeat and then counts the trained runs it only evaluates; and
``--report`` writes its page inside ``--out``, never over the committed docs/results.md."""

from __future__ import annotations

import json
from pathlib import Path

from typer.testing import CliRunner

from agents.cli import _sweep_progress, app
from agents.paper.experiments import variant_slug
from agents.paper.reproduce import ReproduceError, plan_runs
from agents.paper.results_page import _headlines, _pct, write_results_page

QUICK = {"train.num_envs": 8}


def _zero_sweep(out: Path) -> None:
    """A nav sweep whose every median F and D is 0 (what a few hundred steps can give)."""
    for variant in ("RA", "OA", "FA", "FA+FR"):
        folder = out / "nav" / f"{variant_slug(variant)}-s0"
        folder.mkdir(parents=True)
        spec = {"group": "nav", "scenario": "nav3", "variant": variant, "seed": 0,
                "algorithm": "mappo"}
        (folder / "run.json").write_text(json.dumps(
            {"spec": spec, "scenario": {}, "train": {"total_steps": 3200}}))
        (folder / "final.pt").write_bytes(b"")
        (folder / "result.json").write_text(json.dumps(
            {"env_steps": 3200, "wall_time_s": 5.0, "history": []}))
        summary = {f"{k}_{s}": 0.0 for k in ("fairness", "time", "distance")
                   for s in ("median", "p10", "p90")}
        summary.update(success_mean=0.0, episodes=1.0)
        results = [{"protocol": {"agents": 3, "world_size": ws, "episode_length": n,
                                 "episodes": 1, "seed": 100_000, "scenario": "nav3"},
                    "summary": summary, "episodes": [{"fairness": 0.0, "success_rate": 0.0,
                                                      "time_fraction": 1.0,
                                                      "total_distance": 0.0}]}
                   for ws, n in ((3.0, 50),)]
        for name in ("paper", "training"):
            (folder / f"eval-{name}.json").write_text(json.dumps(
                {"eval": name, "caption": name, "spec": spec, "checkpoint": "final.pt",
                 "env_steps": 3200, "results": results}))


def test_pct_of_a_zero_median_is_no_number():
    assert _pct(1.0, 0.0) is None and _pct(3.0, 2.0) == 50.0
    means = {(3, "FA+FR", "fairness_median"): 0.0, (3, "FA", "fairness_median"): 0.0,
             (3, "FA+FR", "distance_median"): 0.0, (3, "FA", "distance_median"): 0.0}
    assert _headlines(means, (3,), "FA+FR", "FA") is None


def test_the_report_of_a_zero_median_sweep_is_written(tmp_path):
    out = tmp_path / "quick"
    _zero_sweep(out)
    page = write_results_page(out, out / "results.md", out / "media").page
    assert "## `nav`" in page.read_text()


def test_report_writes_its_page_inside_out_by_default(tmp_path, monkeypatch):
    out = tmp_path / "quick"
    _zero_sweep(out)
    committed = tmp_path / "docs" / "results.md"
    committed.parent.mkdir()
    committed.write_text("the committed page\n")
    monkeypatch.chdir(tmp_path)
    res = CliRunner().invoke(app, ["reproduce", "--report", "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert f"wrote {out / 'results.md'}" in res.output
    assert committed.read_text() == "the committed page\n"
    assert (out / "results.md").is_file() and (out / "media").is_dir()
    missing = CliRunner().invoke(app, ["reproduce", "--report", "--out", str(tmp_path / "no")])
    assert missing.exit_code == 2 and "no such sweep folder" in missing.output
    assert not (tmp_path / "no").exists()


def test_example_after_a_quick_sweep_names_the_options_and_counts_trained_runs(tmp_path,
                                                                                capsys):
    out = tmp_path / "quick"
    for plan in plan_runs(["nav"], out, 1, sets=QUICK, steps=3200):  # as if trained
        plan.folder.mkdir(parents=True)
        (plan.folder / "run.json").write_text(json.dumps(plan.config))
        (plan.folder / "final.pt").write_bytes(b"")
    try:
        plan_runs(["example"], out, 1)
    except ReproduceError as exc:
        message = str(exc)
    else:
        raise AssertionError("a sweep of other options was not refused")
    assert "train.total_steps differs" in message
    assert "repeat the options it was trained with (--steps 3200 --set train.num_envs=8)" \
        in message
    plans = plan_runs(["example"], out, 1, sets=QUICK, steps=3200)  # the advice works
    with _sweep_progress(plans, 2) as on_status:
        err = capsys.readouterr().err
        assert "4 runs, 0 done already, 4 trained, to evaluate (2 at once)" in err
        assert callable(on_status)  # runs to do: the sweep gets a status display
