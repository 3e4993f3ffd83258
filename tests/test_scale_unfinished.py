"""The unfinished agents of large teams (``agents.paper.scale_unfinished``): the share after
the last step is the evaluation's 1 - S on the same episodes, and the counts at the end are
consistent."""

from __future__ import annotations

import json

import pytest

import pymunk_fair
from agents.evaluate import evaluate_policy
from agents.paper import scale_unfinished as su
from agents.policy import load_policy


def test_the_last_share_is_one_minus_the_evaluations_success():
    m, episodes = 20, 6
    got = su.unfinished_agents("models/nav3-fafr.pt", m, episodes, batch_envs=4)
    policy, _ = load_policy("models/nav3-fafr.pt")
    sc = pymunk_fair.load_scenario("nav3", **{"observation.max_nodes": 48})
    res = evaluate_policy(policy, sc, episodes=episodes, seed=100_000, n_agents=m,
                          world_size=got["world_size"], episode_length=50)
    success = sum(e["success_rate"] for e in res["episodes"]) / episodes
    assert got["world_size"] == pytest.approx(3.0 * 2**0.5, abs=1e-6)
    assert got["steps"] == [10, 20, 30, 40, 50]
    assert got["unfinished_share"][-1] == pytest.approx(1.0 - success, abs=1e-12)
    shares = got["unfinished_share"]
    # Finished agents stay finished.
    assert all(a >= b for a, b in zip(shares[:-1], shares[1:], strict=True))
    assert got["unfinished_at_end"] == round(shares[-1] * m * episodes)
    assert 0 <= got["contested"] <= got["unfinished_at_end"]
    assert 0 <= got["beyond_sensing"] <= got["unfinished_at_end"]


def test_the_command_and_its_refusals(tmp_path, capsys):
    out = tmp_path / "su.json"
    result = su.main(["models/nav3-oa.pt", "--agents", "12", "--episodes", "2",
                      "--out", str(out)])
    assert json.loads(out.read_text()) == json.loads(json.dumps(result))
    assert "| 12 | nav3-oa |" in capsys.readouterr().out
    for args, fragment in ((["models/none.pt"], "models/none.pt: no such model file"),
                           (["models/nav3-oa.pt", "--agents", "a"], "--agents 'a'"),
                           (["models/nav3-oa.pt", "--episodes", "0"], "--episodes 0")):
        with pytest.raises(SystemExit):
            su.main([*args, "--out", str(out)])
        assert fragment in capsys.readouterr().err


def test_the_beyond_page_paragraph(tmp_path):
    from agents.paper.beyond_page import _scale_unfinished

    assert _scale_unfinished(tmp_path) == []
    row = {"label": "nav3-fafr", "model": "models/nav3-fafr.pt", "agents": 100,
           "episodes": 10, "world_size": 9.486833, "episode_length": 50,
           "steps": [10, 20, 30, 40, 50], "unfinished_share": [0.5, 0.3, 0.2, 0.12, 0.1],
           "unfinished_at_end": 100, "gap_median": 0.9, "contested": 60,
           "beyond_sensing": 45, "sensing_radius": 1.0}
    data = {"seed": 100_000, "max_nodes": 48, "rows": [row]}
    (tmp_path / "scale-unfinished.json").write_text(json.dumps(data))
    text = "\n".join(_scale_unfinished(tmp_path))
    assert "| 100 | nav3-fafr | 50.0 % | 30.0 % | 20.0 % | 12.0 % | 10.0 % | 0.90 | 60 % | " \
           "45 % |" in text
    assert "From 50 % unfinished after 10 steps the share falls to 10 % at the end" in text
    assert "60 % head for a free goal" in text
    assert "--agents 100 --episodes 10" in text


def test_labels_name_the_rows_and_the_tuned_experiment_has_its_own_paragraph(tmp_path, capsys):
    from agents.paper.beyond_page import _scale_unfinished

    out = tmp_path / "scale-tuned-unfinished.json"
    su.main(["models/nav3-oa.pt", "models/nav3-fafr.pt", "--agents", "12", "--episodes", "1",
             "--label", "OA tuned,FA+FR tuned", "--out", str(out)])
    assert "| 12 | OA tuned |" in capsys.readouterr().out
    text = "\n".join(_scale_unfinished(tmp_path, "scale-tuned"))
    assert "--label 'OA tuned,FA+FR tuned' --out" in text
    assert "up to 9 other claimants" in text and "at most two other" not in text
    assert _scale_unfinished(tmp_path) == []  # the scale experiment's file is another one
    with pytest.raises(SystemExit):
        su.main(["models/nav3-oa.pt", "--label", "a,b", "--out", str(out)])
    assert "--label a,b: 2 labels for 1 checkpoint" in capsys.readouterr().err
