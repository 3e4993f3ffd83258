"""eval --protocol paper: the paper's arena and episode length for the scenario's kind, grown
above 10 agents, overridden by --world-size / --episode-length; and the protocol search."""

import json
import math
from pathlib import Path

import pytest
from typer.testing import CliRunner

from agents.cli import app
from agents.paper.protocol_search import RULES, protocol_error
from agents.protocols import PAPER, PAPER_FORMATION, paper_protocol

ROOT = Path(__file__).resolve().parents[1]
NAV = ROOT / "models" / "nav3-fafr.pt"
CIRCLE = ROOT / "models" / "formation-circle-fafr.pt"


def test_paper_protocol_by_kind_and_count():
    assert paper_protocol(False, 3) == (PAPER["world_size"], PAPER["episode_length"]) == (3.0, 50)
    assert paper_protocol(True, 5) == (PAPER_FORMATION["world_size"], 50)
    size, _ = paper_protocol(False, 40)  # four times the agents: twice the side
    assert size == pytest.approx(6.0)
    size, _ = paper_protocol(True, 20)
    assert size == pytest.approx(PAPER_FORMATION["world_size"] * math.sqrt(2), abs=1e-6)


def _eval(tmp_path: Path, *args: str) -> list[dict]:
    out = tmp_path / "eval.json"
    res = CliRunner().invoke(app, ["eval", *args, "--episodes", "1", "--quiet",
                                   "--json", str(out)])
    assert res.exit_code == 0, res.output
    return json.loads(out.read_text())


@pytest.mark.skipif(not (NAV.is_file() and CIRCLE.is_file()), reason="shipped models missing")
def test_eval_protocol_paper_picks_the_protocol_from_the_scenario(tmp_path):
    rows = _eval(tmp_path, str(NAV), str(CIRCLE), "--agents", "3,12", "--protocol", "paper")
    got = {(r["protocol"]["scenario"], r["protocol"]["agents"]):
           (r["protocol"]["world_size"], r["protocol"]["episode_length"], r["protocol"]["name"])
           for r in rows}
    assert got[("nav3", 3)] == (3.0, 50, "paper")
    assert got[("nav3", 12)] == (pytest.approx(3.0 * math.sqrt(1.2), abs=1e-6), 50, "paper")
    assert got[("formation-circle", 3)] == (2.0, 50, "paper")
    # The formation rows report D and T both ways.
    circle = next(r for r in rows if r["protocol"]["scenario"] == "formation-circle")
    assert {"pass_distance_median", "pass_time_median"} <= set(circle["summary"])


@pytest.mark.skipif(not NAV.is_file(), reason="shipped model missing")
def test_eval_explicit_world_size_and_length_override_the_paper_protocol(tmp_path):
    rows = _eval(tmp_path, str(NAV), "--agents", "3", "--protocol", "paper",
                 "--world-size", "2.5", "--episode-length", "30")
    assert (rows[0]["protocol"]["world_size"], rows[0]["protocol"]["episode_length"]) == (2.5, 30)
    rows = _eval(tmp_path, str(NAV), "--agents", "3")  # the default: the scenario's own
    assert (rows[0]["protocol"]["world_size"], rows[0]["protocol"]["episode_length"]) == (2.0, 25)


def test_eval_refuses_an_unknown_protocol():
    res = CliRunner().invoke(app, ["eval", str(NAV), "--protocol", "papr"])
    assert res.exit_code == 2
    assert "--protocol papr: expected scenario or paper" in res.output


def test_protocol_error_is_the_mean_relative_error_of_t_and_d():
    paper = {3: (0.28, 2.0), 5: (0.30, 3.0)}
    t_key, d_key = RULES["first_pass"]
    ours = {3: {t_key: 0.28, d_key: 2.2}, 5: {t_key: 0.33, d_key: 3.0}}
    assert protocol_error(ours, paper, "first_pass") == pytest.approx((0.1 + 0.1) / 4)


def test_another_scenario_keeps_the_observation_the_model_was_trained_with(tmp_path):
    from agents.evaluate import evaluate_policy, with_observation_of
    from agents.policy import load_policy
    from pymunk_fair.scenario import Scenario, load_scenario

    trained = load_scenario("formation-circle", **{"observation.formation_target":
                                                   "nearest_free"})
    line = load_scenario("formation-line")
    assert line.observation.formation_target == "assigned"  # the shape file's own default
    mixed = with_observation_of(trained, line)
    assert mixed.observation == trained.observation and mixed.formation == line.formation
    if not CIRCLE.is_file():
        pytest.skip("shipped model missing")
    policy, payload = load_policy(CIRCLE)
    own = Scenario.model_validate(payload["scenario"])
    rows = _eval(tmp_path, str(CIRCLE), "--scenario", "formation-line", "--agents", "5")
    want = evaluate_policy(policy, with_observation_of(own, line), episodes=1, seed=0,
                           n_agents=5)
    assert rows[0]["episodes"] == want["episodes"]


def test_measurement_main_writes_json_prints_the_table_and_checks_episodes(tmp_path, capsys):
    from agents.paper._measure import measurement_main

    seen = []

    def run(inputs, episodes):
        seen.append((inputs, episodes))
        return {"rows": [str(p) for p in inputs], "episodes": episodes}

    out = tmp_path / "x" / "r.json"
    got = measurement_main("Doc.", "inputs", run, lambda d: f"TABLE {d['episodes']}",
                           ["a", "b", "--out", str(out), "--episodes", "7"])
    assert got == json.loads(out.read_text()) == {"rows": ["a", "b"], "episodes": 7}
    assert "TABLE 7" in capsys.readouterr().out and seen == [([Path("a"), Path("b")], 7)]
    with pytest.raises(SystemExit):
        measurement_main("Doc.", "inputs", run, str, ["a", "--out", str(out), "--episodes", "0"])


SEARCH = ROOT / "results" / "reproduce" / "protocol-search-formation.json"


@pytest.mark.skipif(not SEARCH.is_file(), reason="the committed protocol search is missing")
def test_the_formation_protocol_is_the_committed_search_choice():
    """The paper protocol eval uses for formations is what the committed search chose."""
    best = json.loads(SEARCH.read_text())["best"]
    assert (best["world_size"], best["episode_length"]) == (
        PAPER_FORMATION["world_size"], PAPER_FORMATION["episode_length"])
    assert best["rule"] == "finish"  # the tables compare D and T at finishing with the paper's
