"""The beyond-the-paper experiments as data and their generated page (docs/beyond.md)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from agents.paper.beyond_page import model_runs, write_beyond_page
from agents.paper.experiments import (
    EXPERIMENTS,
    NOISE_LEVELS,
    NOISE_PARTS,
    noise_overrides,
    variant_slug,
)
from agents.paper.results_page import load_sweep, write_results_page
from pymunk_fair.scenario import load_scenario


def test_noise_experiment_reuses_the_clean_nav_runs_and_trains_its_own() -> None:
    noise = EXPERIMENTS["noise"]
    assert noise.page == "beyond" and not noise.ships_models
    runs = noise.runs(3)
    folders = [str(r.folder) for r in runs]
    # The reused clean nav runs come first, then the noise-trained ones.
    assert folders[:6] == [f"nav/{v}-s{s}" for s in range(3) for v in ("oa", "fafr")]
    assert folders[6:] == [f"noise/{v}-s{s}" for s in range(3) for v in ("oa", "fafr")]
    assert noise.all_variants == ("OA", "FA+FR")
    assert [str(r.folder) for r in noise.runs(1, ("OA",))] == ["nav/oa-s0", "noise/oa-s0"]
    # Its own runs train under noise on every part; the evaluations form one grid.
    trained = load_scenario("nav3", **dict(runs[6].scenario_overrides)).observation.noise
    assert {p: getattr(trained, p) for p in NOISE_PARTS} == dict.fromkeys(NOISE_PARTS, 0.1)
    assert [e.level for e in noise.evals] == list(NOISE_LEVELS)
    assert {e.axis for e in noise.evals} == {"noise std"}
    assert all(e.agents == (3, 10) for e in noise.evals)
    assert noise.evals[-1].caption.endswith("observation.noise.relative_velocity=0.4")


def test_noise_overrides_validate_on_the_scenario() -> None:
    noisy = load_scenario("nav3", **dict(noise_overrides(0.2))).observation.noise
    assert {p: getattr(noisy, p) for p in NOISE_PARTS} == dict.fromkeys(NOISE_PARTS, 0.2)


# S % falls with the level and is higher for the noise-trained OA at the top level.
LEVELS = (0.0, 0.4)
S_OF = {("nav", "OA"): (1.0, 0.7), ("nav", "FA+FR"): (0.98, 0.6),
        ("noise", "OA"): (0.99, 0.9)}


def _write_beyond_fixture(out: Path) -> None:
    for (group, variant), s_levels in S_OF.items():
        for seed in (0, 1):
            folder = out / group / f"{variant_slug(variant)}-s{seed}"
            folder.mkdir(parents=True)
            spec = {"group": group, "scenario": "nav3", "variant": variant, "seed": seed,
                    "algorithm": "mappo"}
            (folder / "run.json").write_text(json.dumps(
                {"spec": spec, "scenario": {}, "train": {"total_steps": 1000}}))
            (folder / "final.pt").write_bytes(b"")
            (folder / "result.json").write_text(json.dumps(
                {"env_steps": 1000, "wall_time_s": 60.0, "history": []}))
            for level, s in zip(LEVELS, s_levels, strict=True):
                results = []
                for m in (3, 10):
                    eps = [{"fairness": 2.0 - level, "success_rate": s, "time_fraction": 0.5,
                            "total_distance": 1.0 + level}] * 4
                    results.append({"protocol": {"agents": m}, "summary": {}, "episodes": eps})
                (folder / f"eval-noise-{level:g}.json").write_text(json.dumps(
                    {"eval": f"noise-{level:g}", "caption": "fixture", "spec": spec,
                     "env_steps": 1000, "results": results}))


def test_beyond_page_from_a_fixture(tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    _write_beyond_fixture(out)
    models = model_runs(load_sweep(out), EXPERIMENTS["noise"])
    assert list(models) == ["OA, trained clean", "FA+FR, trained clean",
                            "OA, trained under noise 0.1"]
    assert all(len(entries) == 2 for entries in models.values())
    page = write_beyond_page(out, tmp_path / "beyond.md", tmp_path / "media")
    text = page.read_text()
    # Every episode alike: the cell and its interval are the seeds' common value.
    assert "| 3 | 0.4 | OA, trained clean | 2 | 70.0 [70.0, 70.0] | 1.60 [1.60, 1.60] |" in text
    assert "| 10 | 0 | OA, trained under noise 0.1 | 2 | 99.0 [99.0, 99.0] |" in text
    # Levels without evaluations show a dash, not a number.
    assert "| 3 | 0.1 | OA, trained clean | 2 | – | – | – | – |" in text
    assert "No finished runs of its own yet for: FA+FR." in text
    assert "m = 3, noise std 0 → 0.4: OA, trained clean: S 100.0 → 70.0 %" in text
    assert ("m = 3, noise std 0.4, OA: OA, trained under noise 0.1 reaches the higher S "
            "(90.0 % against 70.0 %); the intervals do not overlap.") in text
    assert (tmp_path / "media" / "noise-noise-std.png").is_file()
    # Beyond experiments are not on the paper's page; the page writes both.
    written = write_results_page(out, tmp_path / "docs" / "results.md")
    assert written.beyond == tmp_path / "docs" / "beyond.md" and written.beyond.is_file()
    assert "`noise`" not in written.page.read_text()


@pytest.mark.parametrize("name", [n for n, e in EXPERIMENTS.items() if e.page == "beyond"])
def test_every_beyond_experiment_has_runs_and_evaluations(name: str) -> None:
    exp = EXPERIMENTS[name]
    assert exp.evals and exp.runs(3), "an experiment with nothing to evaluate or train"
    assert len({r.seed for r in exp.runs(3)}) == 3
    assert not exp.ships_models


def test_comm_grids_share_the_evaluation_with_everything_off() -> None:
    from agents.paper.beyond_page import _grid_axes

    comm = EXPERIMENTS["comm"]
    axes = _grid_axes(comm)
    assert set(axes) == {"communication range", "drop probability", "delay steps"}
    for points in axes.values():
        assert len(points) == 4 and "beyond" in [ev.name for _, ev in points]
    assert [lvl for lvl, _ in axes["communication range"]] == [0.0, 0.25, 0.5, 1.0]
    assert [lvl for lvl, _ in axes["delay steps"]] == [0.0, 1.0, 3.0, 10.0]
    # Every grid value is a valid scenario; the reused nav runs come first.
    for ev in comm.evals:
        load_scenario("nav3", **dict(ev.overrides))
    assert str(comm.runs(1)[0].folder) == "nav/oa-s0"
    assert load_scenario("nav3", **dict(comm.runs(1)[-1].scenario_overrides)) \
        .observation.communication.drop_probability == 0.5


def test_range_of_the_sensing_radius_keeps_every_link() -> None:
    """The comm grid plots the evaluation with communication off at range 1: the sensing
    radius, so that no agent seen is out of range. Checked on real episodes."""
    from agents.evaluate import evaluate_policy
    from agents.policy import load_policy

    models = Path(__file__).resolve().parents[1] / "models"
    policy, _ = load_policy(models / "nav3-fafr.pt")
    base = load_scenario("nav3")
    assert base.observation.sensing_radius == 1.0
    ranged = load_scenario("nav3", **{"observation.communication.range": 1.0})
    a = evaluate_policy(policy, base, episodes=2, n_agents=10, world_size=3.0)
    b = evaluate_policy(policy, ranged, episodes=2, n_agents=10, world_size=3.0)
    assert a["episodes"] == b["episodes"]


def test_measures_reuse_the_cv_runs_and_train_each_other_measure() -> None:
    measures = EXPERIMENTS["measures"]
    folders = [str(r.folder) for r in measures.runs(3)]
    assert folders[:3] == [f"nav/fafr-s{s}" for s in range(3)]
    for measure in ("jain", "gini", "maxmin"):
        part = EXPERIMENTS[f"measures-{measure}"]
        assert part.page == "part" and f"measures-{measure}/fafr-s2" in folders
        assert load_scenario("nav3", **dict(part.runs(1)[0].scenario_overrides)) \
            .reward.fairness == measure


def _write_runs(out: Path, group: str, variant: str, evals: dict[str, list[dict]],
                seeds: int = 2, scenario: str = "nav3") -> None:
    for seed in range(seeds):
        folder = out / group / f"{variant_slug(variant)}-s{seed}"
        folder.mkdir(parents=True, exist_ok=True)  # one run, evaluations of two experiments
        spec = {"group": group, "scenario": scenario, "variant": variant, "seed": seed,
                "algorithm": "mappo"}
        (folder / "run.json").write_text(json.dumps(
            {"spec": spec, "scenario": {}, "train": {"total_steps": 1000}}))
        (folder / "final.pt").write_bytes(b"")
        for name, results in evals.items():
            (folder / f"eval-{name}.json").write_text(json.dumps(
                {"eval": name, "caption": "fixture", "spec": spec, "env_steps": 1000,
                 "results": results}))


def _result(m: int, s: float, f: float, d: float, timing: bool = False, **extra: float) -> dict:
    ep = {"fairness": f, "success_rate": s, "time_fraction": 0.5, "total_distance": d, **extra}
    res = {"protocol": {"agents": m}, "summary": {}, "episodes": [ep] * 4}
    if timing:
        res["timing"] = {"wall_time_s": 2.0, "env_steps": 200 * m, "torch_threads": 1}
    return res


def test_measures_and_scale_sections_from_a_fixture(tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    scores = {"cv": (2.0, 0.95, 0.12, 0.6), "jain": (1.8, 0.97, 0.10, 0.65)}
    for measure, (f, jain, gini, mm) in scores.items():
        group = "nav" if measure == "cv" else f"measures-{measure}"
        _write_runs(out, group, "FA+FR", {"beyond": [
            _result(m, 0.99, f, 4.0 if measure == "cv" else 4.4, fairness_jain=jain,
                    fairness_gini=gini, fairness_maxmin=mm) for m in (3, 10)]})
    for variant, (s, f) in {"OA": (0.9, 1.0), "FA+FR": (0.96, 1.2)}.items():
        _write_runs(out, "nav", variant, {
            "scale": [_result(m, s, f, 10.0, timing=True) for m in (20, 50, 100)],
            "scale-200": [_result(200, s - 0.1, f, 20.0, timing=True)],
            "scale-long": [_result(100, s + 0.02, f, 12.0), _result(200, s - 0.08, f, 22.0)]},
            seeds=2)
        # The experiment's own runs (slot 1 uncontested): S 1 point lower, F alike.
        _write_runs(out, "scale", variant, {
            "beyond": [_result(m, s, f, 4.0) for m in (3, 10)],
            "scale": [_result(m, s - 0.01, f, 10.0, timing=True) for m in (20, 50, 100)]},
            seeds=1)
    text = write_beyond_page(out, tmp_path / "beyond.md", tmp_path / "media").read_text()
    measures = text.split("## `measures`")[1].split("## `")[0]
    assert "| 3 | cv | 2 | 99.0 [99.0, 99.0] | 2.00 [2.00, 2.00] | 0.950 [0.950, 0.950] |" \
        in measures
    assert "| 10 | jain | 2 |" in measures
    # Every episode alike: the intervals are points, apart unless the values are equal.
    assert ("m = 3: the best Jain (0.970) comes from the jain reward; its interval does not "
            "overlap those of the cv reward.") in measures
    assert "m = 3: the best Gini (0.100) comes from the jain reward;" in measures  # lower
    assert "m = 3: the best F (2.000) comes from the cv reward;" in measures
    assert "m = 10, jain: D 1.100× the cv reward's (intervals apart), S 99.0 %." in measures
    scale = text.split("## `scale`")[1]
    # 2 seeds x 2 s over 2 x 200 m env steps: 10 / m ms per step, 10 000 / m^2 us per agent.
    nearest, uncontested = "FA+FR, slot 1 nearest free", "FA+FR, slot 1 uncontested"
    assert f"| 100 | 100 | {nearest} | 2 | 96.0 [96.0, 96.0] |" in scale
    assert "| 0.10 | 1.0 |" in scale.split(f"| 100 | 100 | {nearest} |")[1].splitlines()[0]
    assert f"| 100 | 100 | {uncontested} | 1 | 95.0 [95.0, 95.0] |" in scale
    assert f"| 10 | {uncontested} | 1 | 96.0 [96.0, 96.0] |" in scale  # the m = 3, 10 table
    assert "| S(FA+FR) ≥ 95 % | 100 | slot 1 nearest free | 96.0 % | yes |" in scale
    assert "| S(FA+FR) ≥ 95 % | 100 | slot 1 uncontested | 95.0 % | yes |" in scale
    # 10 000 / m^2 us per agent-step: 25 at m = 20, 0.25 at m = 200.
    assert ("does not grow with the team: 25 µs at m = 20, 0 µs at m = 200 (0.0× for 10× the "
            "agents).") in scale
    assert "| S(FA+FR) ≥ 90 % | 200 | slot 1 nearest free | 86.0 % | no |" in scale
    assert "| F(FA+FR) ≥ 1.15·F(OA) | 200 | slot 1 nearest free | 1.200× | yes |" in scale
    assert "| 200 | slot 1 uncontested |" not in scale  # not evaluated there in this fixture
    # The longer episodes: their own table after the timed one, and what they change.
    assert scale.index("100-step episodes") > scale.index("| ms per env step |")
    assert ("S with 50-step episodes → with 100: m = 100: FA+FR, slot 1 nearest free 96.0 → "
            "98.0 %; m = 200: FA+FR, slot 1 nearest free 86.0 → 88.0 %.") in scale
    assert (tmp_path / "media" / "scale-curves.png").is_file()
    # Parts are shown inside measures, never on their own; experiments without runs are named.
    assert "## `measures-jain`" not in text
    assert "`noise`" in text.split("## Not run yet")[1]
    assert "Each graph holds at most" not in scale  # these results record no cap


def test_the_frontier_scale_section_compares_its_fafr_with_the_tuned_oa(tmp_path: Path) -> None:
    """``scale-frontier`` has no OA runs: its goals set its FA+FR runs against the OA model it
    names; its reused frontier part counts towards the frontier's compute, not its own."""
    out = tmp_path / "sweep"
    scale = {"scale": [_result(100, 0.9, 1.0, 10.0, timing=True)],
             "scale-200": [_result(200, 0.85, 1.0, 20.0, timing=True)]}
    _write_runs(out, "scale-tuned", "OA", scale, seeds=1)
    _write_runs(out, "scale-tuned", "FA+FR", {
        "scale": [_result(100, 0.88, 1.1, 10.0, timing=True)]}, seeds=1)
    _write_runs(out, "frontier-l2-t7", "FA+FR", {
        "scale": [_result(100, 0.87, 1.2, 10.0, timing=True)]}, seeds=1)
    _write_runs(out, "scale-frontier", "FA+FR", {
        "scale": [_result(100, 0.93, 1.2, 10.0, timing=True)],
        "scale-200": [_result(200, 0.9, 1.1, 20.0, timing=True)]}, seeds=1)
    for group in ("frontier-l2-t7", "scale-frontier"):
        (out / group / "fafr-s0" / "result.json").write_text(json.dumps(
            {"wall_time_s": 120.0, "env_steps": 1000}))
    text = write_beyond_page(out, tmp_path / "beyond.md", tmp_path / "media").read_text()
    section = text.split("## `scale-frontier`")[1].split("## `")[0]
    own = "λ 2, τ0 7, fine-tuned with 10"
    assert f"| S(FA+FR) ≥ 95 % | 100 | {own} (F against OA, fine-tuned with 10) | 93.0 % | no |" \
        in section
    assert (f"| F(FA+FR) ≥ 1.15·F(OA) | 100 | {own} (F against OA, fine-tuned with 10) | "
            "1.200× | yes |") in section
    assert f"| S(FA+FR) ≥ 90 % | 200 | {own} (F against OA, fine-tuned with 10) | 90.0 % | yes |" \
        in section
    # The trained-with-3 frontier model has no OA of its kind: no goal row of its own.
    assert "| 100 | λ 2, τ0 7 |" not in section
    assert (f"What the runs {own} change against the runs they start from, λ 2, τ0 7") in section
    assert "- FA+FR: m = 100: S 87.0 → 93.0, F 1.20 → 1.20." in section
    assert f"| 100 | 100 | FA+FR, {own} | 1 | 93.0 [93.0, 93.0] |" in section
    # The compute line counts its own run only (the frontier part is the frontier's).
    assert "Compute: 1 training run, 1,000 env steps in all (1,000 per run), 2 min" in section


@pytest.mark.parametrize("cut", [0, 7])
def test_the_scale_section_says_whether_the_node_cap_changed_a_result(tmp_path: Path,
                                                                      cut: int) -> None:
    out = tmp_path / "sweep"
    for variant in ("OA", "FA+FR"):
        results = [_result(m, 0.9, 1.1, 10.0, timing=True) for m in (20, 50, 100)]
        for r in results:
            r["protocol"].update(max_nodes=48, graphs_cut=cut if variant == "OA" else 0)
        _write_runs(out, "nav", variant, {"scale": results}, seeds=1)
    scale = write_beyond_page(out, tmp_path / "beyond.md", tmp_path / "media").read_text() \
        .split("## `scale`")[1].split("## `")[0]
    assert "Each graph holds at most 48 nodes (`observation.max_nodes`" in scale
    if cut:
        # 3 counts x 1 seed of OA, 7 each.
        assert "21 graphs had more entities in range and lost their farthest." in scale
    else:
        assert "no graph of any of these evaluations had more entities in range" in scale


def test_evaluate_run_applies_the_evaluation_overrides(tmp_path: Path) -> None:
    """An evaluation's overrides reach the episodes: noise 0 plays exactly the clean
    episodes, a large noise changes them."""
    import shutil

    from agents.paper.experiments import PAPER, EvalSpec, RunSpec
    from agents.paper.reproduce import RunPlan, evaluate_run

    models = Path(__file__).resolve().parents[1] / "models"
    shutil.copy(models / "nav3-oa.pt", tmp_path / "final.pt")
    spec = {"group": "nav", "scenario": "nav3", "variant": "OA", "seed": 0,
            "algorithm": "mappo"}
    plan = RunPlan(RunSpec("nav", "nav3", "OA", 0, "mappo"), tmp_path, {"spec": spec}, [])
    evals = [EvalSpec("clean", (3,), **{**PAPER, "episodes": 3}),
             EvalSpec("zero", (3,), overrides=noise_overrides(0.0), **{**PAPER, "episodes": 3}),
             EvalSpec("loud", (3,), overrides=noise_overrides(0.5), **{**PAPER, "episodes": 3})]
    evaluate_run(plan, evals)
    episodes = {e.name: json.loads((tmp_path / f"eval-{e.name}.json").read_text())
                ["results"][0]["episodes"] for e in evals}
    assert episodes["zero"] == episodes["clean"]
    assert episodes["loud"] != episodes["clean"]
    caption = json.loads((tmp_path / "eval-loud.json").read_text())["caption"]
    assert "observation.noise.ego_position=0.5" in caption


def test_frontier_points_reuse_fa_and_the_papers_fafr() -> None:
    from agents.paper.experiments import FRONTIER_LAMBDAS, FRONTIER_SHIFTS, frontier_points

    points = frontier_points()
    # lambda = 0 is one point (FA); the rest is the full grid.
    assert len(points) == 1 + (len(FRONTIER_LAMBDAS) - 1) * len(FRONTIER_SHIFTS)
    assert (0.0, 3.0, "nav", "FA") in points and (1.0, 5.0, "nav", "FA+FR") in points
    frontier = EXPERIMENTS["frontier"]
    folders = {str(r.folder) for r in frontier.runs(3)}
    assert {f"nav/{v}-s0" for v in ("ra", "oa", "fa", "fafr")} <= folders
    assert len(folders) == 3 * (4 + len(points) - 2)
    part = load_scenario("nav3", **dict(EXPERIMENTS["frontier-l2-t7"].runs(1)[0]
                                        .scenario_overrides)).reward
    assert (part.fairness_lambda, part.fairness_shift, part.variant) == (2.0, 7.0, "FA+FR")


def test_frontier_section_from_a_fixture(tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    # (F, D): lambda 2 is fairer and longer than the paper's point; FA is dominated by it.
    for group, variant, f, d in (("nav", "RA", 1.5, 6.0), ("nav", "OA", 1.6, 4.0),
                                 ("nav", "FA", 1.7, 4.6), ("nav", "FA+FR", 1.8, 4.2),
                                 ("frontier-l2-t5", "FA+FR", 2.2, 4.5),
                                 ("frontier-l4-t5", "FA+FR", 20.0, 9.0)):
        s = 0.01 if group == "frontier-l4-t5" else 0.99  # lambda 4 stops covering the goals
        _write_runs(out, group, variant, {"beyond": [_result(m, s, f, d) for m in (3, 10)]})
    # lambda 4, tau0 7: one seed of two collapses; its mean S (60 %) alone would pass, and its
    # F (the mean of 30 and 2) would put it on the frontier.
    _write_runs(out, "frontier-l4-t7", "FA+FR", {"beyond": [_result(m, 0.99, 2.0, 4.3)
                                                            for m in (3, 10)]})
    _write_runs(out, "frontier-l4-t7", "FA+FR", {"beyond": [_result(m, 0.21, 30.0, 8.0)
                                                            for m in (3, 10)]}, seeds=1)
    text = write_beyond_page(out, tmp_path / "beyond.md", tmp_path / "media").read_text()
    section = text.split("## `frontier`")[1]
    assert "| 3 | λ 1, τ0 5 (paper) | 2 | 99.0 [99.0, 99.0] | 1.80 [1.80, 1.80] |" in section
    assert "| 10 | OA | 2 |" in section and "| 3 | λ 2, τ0 5 | 2 |" in section
    assert ("m = 3: on the frontier (no other reward is both fairer and shorter): λ 1, τ0 5 "
            "(paper) (F 1.80, D 4.20); λ 2, τ0 5 (F 2.20, D 4.50).") in section
    assert "Not trained yet: λ 0.25, τ0 3; λ 0.25, τ0 5;" in section
    assert ("m = 3: λ 4, τ0 5 collapses (S 1.0 %, per seed 1.0, 1.0 %; F 20.00, D 9.00); "
            "λ 4, τ0 7 collapses on 1 of 2 seeds (S 60.0 %, per seed 21.0, 99.0 %; F 16.00, "
            "D 6.15): below S 50 % the fairness term wins over covering the goals") in section
    assert (tmp_path / "media" / "frontier-f-d.png").is_file()


def test_leader_section_from_a_fixture(tmp_path: Path) -> None:
    from agents.paper.beyond_page import tracking_series

    leader = EXPERIMENTS["leader"]
    assert {e.scenario for e in leader.evals} == {"formation-circle-moving",
                                                  "formation-circle-leader"}
    out = tmp_path / "sweep"
    for variant, err in (("OA", 0.08), ("FA+FR", 0.06)):
        evals = {}
        for ev in leader.evals:
            results = []
            for m in ev.agents:
                res = _result(m, 0.9, 5.0, 3.0, tracking_error=err,
                              tracking_error_final=err / 2)
                res["tracking_error_series"] = [err * 3, err * 2, err]
                results.append(res)
            evals[ev.name] = results
        _write_runs(out, "formation", variant, evals, scenario="formation-circle")
    models = model_runs(load_sweep(out), leader)
    assert tracking_series(models["FA+FR, static circle"], "moving", 3) == pytest.approx(
        [0.18, 0.12, 0.06])
    text = write_beyond_page(out, tmp_path / "beyond.md", tmp_path / "media").read_text()
    section = text.split("## `leader`")[1]
    assert ("| formation-circle-leader | 6 | FA+FR | 2 | 90.0 [90.0, 90.0] | 5.00 [5.00, 5.00] "
            "| 3.00 [3.00, 3.00] | 0.060 [0.060, 0.060] | 0.030 [0.030, 0.030] |") in section
    assert (tmp_path / "media" / "leader-tracking.png").is_file()


def test_grid_findings_compare_both_ends_and_flag_wandering() -> None:
    from agents.paper.beyond_page import _grid_findings

    models = ["OA, trained clean", "OA, trained under noise 0.1"]
    cells = {}
    for label, s, f, d in ((models[0], (99.0, 70.0), (1.6, 2.5), (4.0, 6.0)),
                           (models[1], (97.0, 95.0), (1.6, 1.7), (4.1, 4.0))):
        for i, level in enumerate((0.0, 0.4)):
            for column, v in (("S %", s[i]), ("F", f[i]), ("D", d[i])):
                cells[(label, 3, column, level)] = (v, v - 1, v + 1)
    found = _grid_findings(cells, models, "noise std", [0.0, 0.4], (3,))
    assert ("F and D both rise from noise std 0 to 0.4 for OA, trained clean at m = 3: every "
            "agent's path grows, so the higher F is agents wandering, not a fairer split of "
            "the work.") in found
    assert ("m = 3, noise std 0, OA: OA, trained clean reaches the higher S (99.0 % against "
            "97.0 %); the intervals overlap.") in found  # [98, 100] and [96, 98] touch
    assert ("m = 3, noise std 0.4, OA: OA, trained under noise 0.1 reaches the higher S "
            "(95.0 % against 70.0 %); the intervals do not overlap.") in found


def test_hetero_section_from_a_fixture(tmp_path: Path) -> None:
    hetero = EXPERIMENTS["hetero"]
    groups = load_scenario(hetero.scenario).agents.groups
    assert [g.count for g in groups] == [2, 1] and groups[0].max_speed > groups[1].max_speed
    assert {r.variant for r in hetero.runs(3)} == {"OA", "FA", "FA+FR"}
    out = tmp_path / "sweep"
    for variant, (f, ft, fe) in {"OA": (1.5, 2.0, 1.8), "FA+FR": (1.8, 2.2, 1.7)}.items():
        results = []
        for m in (3, 10):
            ep = {"fairness": f, "success_rate": 0.98, "time_fraction": 0.5,
                  "total_distance": 4.0, "fairness_time": ft, "fairness_energy": fe,
                  "energy_total": 20.0}
            results.append({"protocol": {"agents": m}, "summary": {}, "episodes": [ep] * 3})
        _write_runs(out, "hetero", variant, {"beyond": results}, scenario="nav3-hetero")
    text = write_beyond_page(out, tmp_path / "beyond.md", tmp_path / "media").read_text()
    section = text.split("## `hetero`")[1]
    assert ("| 3 | FA+FR | 2 | 98.0 [98.0, 98.0] | 1.80 [1.80, 1.80] | 2.20 [2.20, 2.20] | "
            "1.70 [1.70, 1.70] |") in section
    assert ("m = 10: the highest F energy (1.80) is OA's; its interval does not overlap "
            "FA+FR's.") in section
    assert "m = 3, FA+FR against OA: F distance 1.20×, F time 1.10×, F energy 0.94×." in section
    assert "No finished runs of its own yet for: FA." in section
