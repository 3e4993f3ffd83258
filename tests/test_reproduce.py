"""`pymunk-fair reproduce`: experiments as data, the resumable sweep, the generated results page."""

from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path

import pytest
from cli_server import run_cli

from agents.checkpoint import load_checkpoint
from agents.paper.experiments import EXPERIMENTS, EvalSpec, variant_slug
from agents.paper.reproduce import ReproduceError, plan_runs
from agents.paper.results_page import load_sweep, seed_interval, write_results_page
from pymunk_fair.scenario import load_scenario


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return run_cli(*args, cwd=cwd, timeout=600)


# ------------------------------------------------------------------------------- data


def test_experiments_cover_the_paper() -> None:
    paper_page = {n for n, e in EXPERIMENTS.items() if e.page == "paper"}
    assert paper_page == {"nav", "walls", "formation", "formation-nearest", "fen", "example"}
    nav = EXPERIMENTS["nav"]
    runs = nav.runs(3)
    assert len(runs) == 12 and {r.variant for r in runs} == {"RA", "OA", "FA", "FA+FR"}
    assert {r.seed for r in runs} == {0, 1, 2}
    assert str(runs[3].folder) == "nav/fafr-s0"
    # The example reuses the seed-0 nav runs instead of training its own.
    assert {str(r.folder) for r in EXPERIMENTS["example"].runs(3)} == {
        f"nav/{variant_slug(v)}-s0" for v in ("RA", "OA", "FA", "FA+FR")}
    paper = nav.evals[0]
    assert paper.agents == (3, 5, 7, 10, 20, 50)
    assert paper.world_size_for(10, 2.0) == 3.0
    assert paper.world_size_for(20, 2.0) == pytest.approx(3.0 * math.sqrt(2))
    assert paper.world_size_for(50, 2.0) == pytest.approx(3.0 * math.sqrt(5))
    assert EXPERIMENTS["nav"].evals[1].agents == (3, 5, 7, 10)
    shapes = {e.scenario for e in EXPERIMENTS["formation"].evals if e.scenario}
    assert shapes == {f"formation-{s}" for s in ("circle", "line", "arrow", "infinity")}
    # Formations: the paper protocol is the 2 x 2 arena with 50-step episodes; every
    # experiment has a second episode set for the intervals' coverage.
    for name in ("formation", "formation-nearest"):
        paper = EXPERIMENTS[name].evals[0]
        assert (paper.name, paper.world_size, paper.episode_length) == ("paper", 2.0, 50)
    for name in ("nav", "walls", "formation", "formation-nearest", "fen"):
        check = [e for e in EXPERIMENTS[name].evals if e.name == "check"]
        assert len(check) == 1 and check[0].seed == 500_000 and check[0].agents == (3, 5, 7, 10)
    # The two formation experiments differ in the target the agents observe.
    targets = {name: load_scenario("formation-circle", **dict(EXPERIMENTS[name].runs(1)[0]
                                                              .scenario_overrides))
               .observation.formation_target for name in ("formation", "formation-nearest")}
    assert targets == {"formation": "assigned", "formation-nearest": "nearest_free"}
    # Both train on the circle with 5 agents, and the committed runs and the shipped models
    # were trained so.
    root = Path(__file__).resolve().parents[1]
    for name in ("formation", "formation-nearest"):
        for run in EXPERIMENTS[name].runs(3):
            assert load_scenario("formation-circle", **dict(run.scenario_overrides)).n_agents == 5
            recorded = json.loads((root / "results" / "reproduce" / run.folder / "run.json")
                                  .read_text())
            assert recorded["scenario"]["agents"]["count"] == 5, run.folder
    for variant in ("oa", "fa", "fafr"):
        shipped = load_checkpoint(root / "models" / f"formation-circle-{variant}.pt")
        assert shipped["scenario"]["agents"]["count"] == 5


def test_plan_refuses_an_unknown_experiment_and_a_foreign_folder(tmp_path: Path) -> None:
    with pytest.raises(ReproduceError, match="experiment 'navv'"):
        plan_runs(["navv"], tmp_path, 1)
    plans = plan_runs(["nav"], tmp_path, 1, steps=1000)
    plans[0].folder.mkdir(parents=True)
    (plans[0].folder / "run.json").write_text(json.dumps(plans[0].config))
    assert len(plan_runs(["nav"], tmp_path, 1, steps=1000)) == 4  # same config: fine
    with pytest.raises(ReproduceError, match=r"train\.total_steps differs"):
        plan_runs(["nav"], tmp_path, 1, steps=2000)


# ------------------------------------------------------------------------------- the sweep


def test_sweep_runs_end_to_end_skips_done_runs_and_resumes(tmp_path: Path) -> None:
    """The real CLI on a tiny budget: nav runs trained and evaluated, then nothing to do; a
    run cut short (checkpoint, no final model) resumes from its checkpoint."""
    out = tmp_path / "sweep"
    tiny = ["--seeds", "1", "--variants", "OA,FA+FR", "--steps", "400", "--agents", "3", "--episodes", "2",
            "--set", "train.num_envs=8", "--set", "train.eval_every=1",
            "--set", "train.eval_episodes=2", "--set", "train.checkpoint_every=1",
            "--out", str(out), "--jobs", "2"]
    first = _cli("reproduce", "nav", *tiny, cwd=tmp_path)
    assert first.returncode == 0, first.stderr
    assert "2 runs, 0 done already" in first.stderr
    for v in ("oa", "fafr"):
        folder = out / "nav" / f"{v}-s0"
        assert (folder / "final.pt").is_file()
        paper = json.loads((folder / "eval-paper.json").read_text())
        (res,) = paper["results"]
        assert res["protocol"] == {**res["protocol"], "agents": 3, "world_size": 3.0,
                                   "episode_length": 50, "episodes": 2, "seed": 100_000}
        assert len(res["episodes"]) == 2
        assert json.loads((folder / "result.json").read_text())["env_steps"] == 400
    again = _cli("reproduce", "nav", *tiny, cwd=tmp_path)
    assert again.returncode == 0 and "2 runs, 2 done already" in again.stderr
    # The example reuses the trained seed-0 run: nothing trains, one episode is recorded.
    example = _cli("reproduce", "example", *tiny, cwd=tmp_path)
    assert example.returncode == 0, example.stderr
    recorded = json.loads((out / "nav" / "fafr-s0" / "eval-example.json").read_text())
    assert len(recorded["record"]["positions"][0]) == 3 and "fairness" in recorded["metrics"]

    # Cut one run short: keep its first checkpoint only; the sweep resumes from it.
    folder = out / "nav" / "oa-s0"
    for name in ("final.pt", "eval-paper.json", "eval-training.json", "result.json"):
        (folder / name).unlink()
    for ck in sorted(folder.glob("ckpt-*.pt"))[1:]:
        ck.unlink()
    (first_ckpt,) = folder.glob("ckpt-*.pt")
    assert first_ckpt.name == "ckpt-0000001.pt"
    resumed = _cli("reproduce", "nav", *tiny, cwd=tmp_path)
    assert resumed.returncode == 0, resumed.stderr
    assert "2 runs, 1 done already" in resumed.stderr
    result = json.loads((folder / "result.json").read_text())
    assert result["resumed_from"] == {"updates": 1, "env_steps": 200}
    assert result["env_steps"] == 400 and (folder / "eval-paper.json").is_file()

    other = _cli("reproduce", "nav", *tiny[:4], "--steps", "600", *tiny[6:], cwd=tmp_path)
    assert other.returncode == 2
    assert len(other.stderr.strip().splitlines()) == 1 and "total_steps differs" in other.stderr

    page = tmp_path / "docs" / "results.md"
    rep = _cli("reproduce", "--report", "--out", str(out), "--page", str(page), cwd=tmp_path)
    assert rep.returncode == 0, rep.stderr
    text = page.read_text()
    assert "| 3 | FA+FR | 1 |" in text and (tmp_path / "docs" / "media" / "curves-nav.png").is_file()
    assert (tmp_path / "docs" / "media" / "example-fafr.png").is_file()
    # --report alone only reads the sweep: an option that trains is refused, not ignored.
    ignored = _cli("reproduce", "--report", "--out", str(out), "--seeds", "2", cwd=tmp_path)
    assert ignored.returncode == 2
    assert ignored.stderr.strip() == ("--seeds: has no effect with --report alone (it only "
                                      "reads --out); name the experiments to train or "
                                      "evaluate them first")


def test_bad_cli_input_is_one_line(tmp_path: Path) -> None:
    for args, needle in ((["reproduce"], "name an experiment"),
                         (["reproduce", "nav", "--seeds", "0"], "--seeds 0"),
                         (["reproduce", "nav", "--jobs", "0"], "--jobs 0"),
                         (["reproduce", "bogus"], "experiment 'bogus'"),
                         (["reproduce", "nav", "--variants", "FEN"], "'FEN' is not a model")):
        res = _cli(*args, "--out", str(tmp_path / "x"), cwd=tmp_path)
        assert res.returncode == 2, args
        assert len(res.stderr.strip().splitlines()) == 1 and needle in res.stderr, res.stderr


# ------------------------------------------------------------------------------- the page

#: Fixture: per-seed summary statistics (F, S, T, D) of each variant at m = 3 and 10.
FIXTURE = {
    "RA": [(1.5, 0.80, 0.9, 5.0), (1.7, 0.84, 0.8, 5.4)],
    "OA": [(1.6, 1.00, 0.4, 4.0), (1.8, 0.98, 0.5, 4.2)],
    "FA": [(1.9, 0.99, 0.4, 4.1), (2.1, 1.00, 0.4, 4.1)],
    "FA+FR": [(2.0, 1.00, 0.4, 4.2), (2.2, 0.99, 0.4, 4.4)],
}


def _write_fixture(out: Path) -> None:
    for variant, per_seed in FIXTURE.items():
        for seed, (f, s, t, d) in enumerate(per_seed):
            folder = out / "nav" / f"{variant_slug(variant)}-s{seed}"
            folder.mkdir(parents=True)
            spec = {"group": "nav", "scenario": "nav3", "variant": variant, "seed": seed,
                    "algorithm": "mappo"}
            (folder / "run.json").write_text(json.dumps(
                {"spec": spec, "scenario": {}, "train": {"total_steps": 1000}}))
            (folder / "final.pt").write_bytes(b"")
            history = [{"env_steps": 500, "success_mean": s / 2, "fairness_median": f / 2},
                       {"env_steps": 1000, "success_mean": s, "fairness_median": f}]
            (folder / "result.json").write_text(json.dumps(
                {"env_steps": 1000, "wall_time_s": 60.0, "history": history}))
            results = []
            for m, scale in ((3, 1.0), (10, 0.9)):
                summary = {"fairness_median": f * scale, "success_mean": s * scale,
                           "time_median": t, "distance_median": d * m / 3}
                # Every episode alike: each seed's statistic is its summary's.
                eps = [{"fairness": f * scale, "success_rate": s * scale, "time_fraction": t,
                        "total_distance": d * m / 3}] * 3
                results.append({"protocol": {"agents": m}, "summary": summary, "episodes": eps})
            (folder / "eval-paper.json").write_text(json.dumps(
                {"eval": "paper", "caption": "fixture", "spec": spec, "env_steps": 1000,
                 "results": results}))


def test_results_page_from_a_fixture(tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    _write_fixture(out)
    assert len(load_sweep(out)["runs"]) == 8
    page = write_results_page(out, tmp_path / "results.md", tmp_path / "media").page
    text = page.read_text()
    # FA+FR at m=3: F seeds 2.0 and 2.2 -> mean 2.10; with episodes all alike, the bootstrap
    # over seeds x episodes spans the seeds' own values.
    mean, half = seed_interval([2.0, 2.2])
    assert mean == pytest.approx(2.1) and half == pytest.approx(12.7062 * 0.1414214 / 1.4142136,
                                                                rel=1e-4)
    assert "| 3 | FA+FR | 2 | 2.10 [2.00, 2.20] | 2.09 | 99.5 [99.0, 100.0] | 99.7 |" in text
    # The paper's m = 10 row is beside ours.
    assert "| 10 | OA | 2 | 1.53 [1.44, 1.62] | 1.05 |" in text
    # Goals computed from the means: F(FA+FR)/F(OA) = 2.1/1.7 = 1.235 -> met; D ratio 4.3/4.1.
    # Each numeric goal has its interval over seeds x episodes between the value and "met".
    rows = {line.split(" | ")[0] + " | " + line.split(" | ")[1]: line
            for line in text.splitlines() if line.startswith(("| F(FA+FR)", "| D(FA+FR)"))}
    for goal, shown in (("| F(FA+FR) ≥ 1.15·F(OA) | 3", "1.235×"),
                        ("| D(FA+FR) ≤ 1.10·D(OA) | 3", "1.049×"),
                        ("| D(FA+FR) ≤ 0.90·D(RA) | 3", "0.827×")):
        assert rows[goal].startswith(f"{goal} | {shown} | [") and rows[goal].endswith("| yes |")
    assert "| S(RA) the lowest | 3 | lowest: RA |  | yes |" in text
    assert "| S(FA+FR) ≥ 99 % | 3 | 99.5 % | [99.0 %, 100.0 %] | yes |" in text
    assert "| S(FA+FR) ≥ 96 % | 10 | 89.5 % | [89.1 %, 90.0 %] | no |" in text
    assert "Of the 1 numeric goal the means miss, none has the bound inside" in text
    assert "FA+FR vs OA (ours, mean over m = 3, 10): fairness +23.5" in text
    # RA at m=3: S 82 vs the paper's 87.7 -> -5.7 points; ...; F: mean of 8 relative gaps.
    gaps = [FIXTURE[v][0][0] / 2 + FIXTURE[v][1][0] / 2 for v in FIXTURE]
    paper_f3 = {"RA": 1.84, "OA": 1.86, "FA": 2.11, "FA+FR": 2.09}
    paper_f10 = {"RA": 1.32, "OA": 1.05, "FA": 1.30, "FA+FR": 1.30}
    rel = [100 * (g - paper_f3[v]) / paper_f3[v] for g, v in zip(gaps, FIXTURE, strict=True)]
    rel += [100 * (0.9 * g - paper_f10[v]) / paper_f10[v] for g, v in zip(gaps, FIXTURE,
                                                                            strict=True)]
    assert f"Ours minus the paper, mean over the rows both have: F {sum(rel) / 8:+.1f} %" in text
    assert (tmp_path / "media" / "curves-nav.png").is_file()
    assert "`walls`" in text.split("## Not run yet")[1]  # experiments without runs are named
    assert "| 3 | FA+FR | 2.00 | 100.0 | 0.40 | 4.20 |" in text  # the seed-0 model's own row


def test_goals_of_walls_and_formations() -> None:
    from agents.paper.results_page import _formation_goals, _nav_goals

    means = {(3, "FA+FR", "fairness_median"): 1.9, (3, "OA", "fairness_median"): 1.7,
             (3, "FA+FR", "distance_median"): 4.0, (3, "OA", "distance_median"): 3.9,
             (3, "RA", "distance_median"): 4.45, **{(3, v, "success_mean"): s for v, s in
                                                   (("RA", 80.0), ("OA", 95.0), ("FA", 93.0),
                                                    ("FA+FR", 94.0))}}
    walls = _nav_goals(means, (3,), success_targets=False)
    assert "| F(FA+FR) ≥ 1.15·F(OA) | 3 | 1.118× | no |" in walls
    assert "| D(FA+FR) ≤ 0.90·D(RA) | 3 | 0.899× | yes |" in walls
    assert "| S(RA) the lowest | 3 | lowest: RA | yes |" in walls
    assert not any("S(FA+FR) ≥" in line for line in walls)  # navigation's own targets
    assert any("S(FA+FR) ≥ 99 %" in line for line in _nav_goals(means, (3,)))
    shapes = {("circle", "FA+FR", "success_mean"): 99.0,
              ("circle", "FA+FR", "shape_success_mean"): 98.5,
              ("line", "FA+FR", "success_mean"): 99.0,
              ("line", "FA+FR", "shape_success_mean"): 60.0,
              ("arrow", "FA+FR", "success_mean"): 50.0}  # no shape test: no row
    circle = {(5, "FA+FR", "success_mean"): 99.5, (5, "FA+FR", "shape_success_mean"): 99.0,
              (5, "FA+FR", "fairness_median"): 1.40, (5, "OA", "fairness_median"): 1.30,
              (5, "OA", "distance_median"): 3.03 * 1.2, (5, "FA+FR", "distance_median"): 3.10,
              (5, "OA", "pass_distance_median"): 3.03, (5, "FA+FR", "pass_distance_median"): 3.0}
    rows = _formation_goals(circle, shapes, [("circle", 5), ("line", 5), ("arrow", 5)], (5,))
    assert rows[2:] == [
        "| S(FA+FR) ≥ 98 % by both measures | circle, m = 5 | 99.5 % / 99.0 % | yes |",
        "| S(FA+FR) ≥ 98 % by both measures | line, m = 5 | 99.0 % / 60.0 % | no |",
        "| F(FA+FR) ≥ 1.05·F(OA) | circle, m = 5 | 1.077× | yes |",
        "| D at finishing within 10 % of the paper's | circle, every m and model | 1 of 2 cells "
        "(largest gap 20 %) | no |",
        "| D at first pass within 10 % of the paper's | circle, every m and model | 2 of 2 cells "
        "(largest gap 3 %) | yes |",
    ]


def test_readme_table_between_markers(tmp_path: Path) -> None:
    from agents.paper.results_page import README_END, README_START, update_readme

    out = tmp_path / "sweep"
    _write_fixture(out)
    readme = tmp_path / "README.md"
    readme.write_text(f"intro\n{README_START}\nold table\n{README_END}\noutro\n")
    assert update_readme(out, readme)
    text = readme.read_text()
    assert "old table" not in text and text.startswith("intro\n") and text.endswith("outro\n")
    assert "| 3 | FA+FR | 2 | 2.10 [2.00, 2.20] | 2.09 |" in text
    readme.write_text("no markers\n")
    assert not update_readme(out, readme) and readme.read_text() == "no markers\n"


def test_eval_spec_caption_states_the_protocol() -> None:
    spec = EvalSpec("paper", (3, 20), world_size=3.0, episode_length=50, density_from=10)
    assert spec.caption == ("3 x 3 arena, 50-step episodes; above 10 agents the arena grows "
                            "to keep the density of 10")


def test_bootstrap_interval_over_seeds_and_episodes() -> None:
    import numpy as np

    from agents.paper.results_page import bootstrap_interval, cell_interval

    rng = np.random.default_rng(1)
    seeds = [list(rng.normal(mu, 0.3, 100)) for mu in (1.0, 1.2, 1.4)]
    value, lo, hi = bootstrap_interval(seeds, "median")
    assert value == pytest.approx(np.mean([np.median(x) for x in seeds]))
    assert lo < value < hi
    assert bootstrap_interval(seeds, "median") == (value, lo, hi)  # deterministic
    # Seeds that agree: only the episodes' spread is left, so the interval is narrower.
    same = [list(rng.normal(1.2, 0.3, 100)) for _ in range(3)]
    _, lo2, hi2 = bootstrap_interval(same, "median")
    assert hi2 - lo2 < hi - lo
    # One seed: an interval over its episodes alone (the t-interval has none).
    _, lo1, hi1 = bootstrap_interval(seeds[:1], "mean")
    assert lo1 < np.mean(seeds[0]) < hi1
    # A cell reads the episodes of every seed's evaluation (counts must agree).
    entries = [{"evals": {"paper": {"by_m": {3: {"summary": {}, "episodes": [
        {"fairness": v} for v in x]}}}}} for x in seeds]
    assert cell_interval(entries, "paper", 3, "fairness_median", 1.0) == (value, lo, hi)
    entries[0]["evals"]["paper"]["by_m"][3]["episodes"].pop()
    assert cell_interval(entries, "paper", 3, "fairness_median", 1.0) is None


def test_results_page_refreshes_the_readme_it_is_given(tmp_path: Path) -> None:
    from agents.paper.results_page import README_END, README_START

    out = tmp_path / "sweep"
    _write_fixture(out)
    readme = tmp_path / "README.md"
    readme.write_text(f"intro\n{README_START}\nold table\n{README_END}\noutro\n")
    written = write_results_page(out, tmp_path / "page" / "results.md", readme=readme)
    assert written.page == tmp_path / "page" / "results.md" and written.page.is_file()
    assert (tmp_path / "page" / "media").is_dir()  # the figures beside the page by default
    assert written.readme_updated is True and "old table" not in readme.read_text()
    assert write_results_page(out, tmp_path / "again.md").readme_updated is None


def test_results_page_refuses_a_missing_sweep_or_readme_before_writing(tmp_path: Path) -> None:
    page = tmp_path / "results.md"
    with pytest.raises(ReproduceError, match=r"^--out .*nowhere: no such sweep folder"):
        write_results_page(tmp_path / "nowhere", page)
    out = tmp_path / "sweep"
    _write_fixture(out)
    with pytest.raises(ReproduceError, match=r"^--readme .*README.md: no such file$"):
        write_results_page(out, page, readme=tmp_path / "README.md")
    assert not page.exists()


def test_results_page_names_the_shipped_models_found_in_the_models_folder(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from agents.paper.results_page import SHIPPED_MODELS

    out = tmp_path / "sweep"
    _write_fixture(out)
    monkeypatch.chdir(tmp_path)  # no models/ here: the default is not the working directory's
    assert (SHIPPED_MODELS / "nav3-fafr.pt").is_file()
    text = write_results_page(out, tmp_path / "a.md").page.read_text()
    assert "`models/nav3-fafr.pt`" in text
    empty = tmp_path / "no-models"
    empty.mkdir()
    text = write_results_page(out, tmp_path / "b.md", models=empty).page.read_text()
    assert "`models/nav3-fafr.pt`" not in text
    assert f"`{(out / 'nav' / 'fafr-s0' / 'final.pt').as_posix()}`" in text


def test_second_set_interval_covers_a_second_set_of_episodes() -> None:
    """Simulated cells: three seeds evaluated on one set of 100 episodes whose starts make
    every seed's episode k alike in difficulty (a shared factor), then on a second,
    independent set. The second-set interval of the first set contains the second set's cell
    about 95 % of the time; the 95 % interval of the mean over one seed's episodes contains
    it only about 80 % of the time (why the page reports both); and resampling each seed's
    episodes on its own, as if the seeds had separate episodes, covers less (about 81 %)."""
    import numpy as np

    from agents.paper import results_page
    from agents.paper.results_page import bootstrap_interval, second_set_interval

    def episode_set(rng: np.random.Generator) -> list[list[float]]:
        difficulty = rng.lognormal(0.0, 0.5, 100)  # the same starts for every seed
        return [list(difficulty * rng.lognormal(0.0, 0.2, 100)) for _ in range(3)]

    def independent(per_seed: list[list[float]]) -> tuple[float, float]:
        values = np.asarray(per_seed)
        rng = np.random.default_rng(0)
        idx = rng.integers(100, size=(2, 400, 3, 100))
        draws = [np.median(values[np.arange(3)[None, :, None], i], axis=2).mean(axis=1)
                 for i in idx]
        lo, hi = np.percentile(draws[0] - draws[1], [2.5, 97.5])
        value = float(np.median(values, axis=1).mean())
        return value + lo, value + hi

    rng = np.random.default_rng(7)
    trials, in_second, in_mean, in_independent = 150, 0, 0, 0
    for t in range(trials):
        first, again = episode_set(rng), episode_set(rng)
        value2 = float(np.mean([np.median(x) for x in again]))
        value, lo, hi = second_set_interval(first, "median", resamples=400, seed=t)
        assert lo < value < hi
        in_second += lo <= value2 <= hi
        _, lo1, hi1 = bootstrap_interval(first[:1], "median", resamples=400, seed=t)
        in_mean += lo1 <= float(np.median(again[0])) <= hi1
        lo_i, hi_i = independent(first)
        in_independent += lo_i <= value2 <= hi_i
    assert 0.90 <= in_second / trials <= 0.99
    assert in_mean / trials < 0.90
    assert in_independent / trials < 0.87
    # Deterministic, and a constant statistic has a zero-width interval.
    assert second_set_interval(first, "mean") == second_set_interval(first, "mean")
    assert second_set_interval([[1.0] * 50] * 3, "mean") == (1.0, 1.0, 1.0)
    assert results_page.BOOTSTRAP_RESAMPLES >= 1000
