"""The fairness reward's slope over training episodes (``agents.paper.reward_slope``): the
numbers are those of tanh over the steps' F, the episodes are reproducible, and the command
refuses bad lists with one line."""

from __future__ import annotations

import json

import numpy as np
import pytest

from agents.paper import reward_slope as rs


def test_slopes_follow_from_the_steps_fairness_and_repeat():
    got = rs.reward_slopes("models/nav3-fafr.pt", 3, 2.0, 25, episodes=3, shifts=(1.0, 5.0))
    again = rs.reward_slopes("models/nav3-fafr.pt", 3, 2.0, 25, episodes=3, shifts=(1.0, 5.0))
    assert got == again
    assert got["steps"] > 0 and got["steps"] <= 3 * 25
    p = got["fairness_percentiles"]
    assert p["p10"] <= p["p50"] <= p["p90"]
    low, high = got["shifts"]
    for row in (low, high):
        assert 0.0 < row["mean_slope"] <= 1.0
        assert -1.0 <= row["mean_reward"] <= 1.0
        assert 0.0 <= row["above"] <= 1.0
    for row in (low, high):  # the share above a shift sits on the right side of the median F
        assert row["above"] >= 0.5 if p["p50"] > row["shift"] else row["above"] <= 0.5
    # A lower shift pays more on every step, and at least as many steps lie above it.
    assert low["mean_reward"] > high["mean_reward"]
    assert low["above"] >= high["above"]


def test_matched_shift_is_the_nearest_slope():
    ref = {"shifts": [{"shift": 5.0, "mean_slope": 0.11}]}
    other = {"shifts": [{"shift": 4.0, "mean_slope": 0.30}, {"shift": 5.0, "mean_slope": 0.15},
                        {"shift": 6.0, "mean_slope": 0.10}]}
    assert rs.matched_shift(ref, other) == 6.0
    assert rs.matched_shift(ref, ref) == 5.0


def test_the_command_and_its_refusals(tmp_path, capsys):
    out = tmp_path / "new folder" / "rs.json"  # --out's folder is made
    result = rs.main(["models/nav3-oa.pt", "--agents", "3", "--episodes", "2",
                      "--out", str(out)])
    assert json.loads(out.read_text()) == json.loads(json.dumps(result))
    (row,) = result["rows"]
    # Without --world-size and --episode-length: the model's own training scenario.
    assert (row["world_size"], row["episode_length"]) == (2.0, 25)
    assert len(row["shifts"]) == len(rs.SHIFTS)
    assert np.isclose(row["shifts"][-1]["shift"], 7.0)
    assert "| nav3-oa | 3 | 2 | 25 |" in capsys.readouterr().out
    for args, fragment in ((["--agents", "3,10", "--world-size", "2,3,4"],
                            "--world-size '2,3,4': expected one value or one per agent count"),
                           (["--episode-length", "x"], "--episode-length 'x': expected numbers")):
        with pytest.raises(SystemExit, match=fragment):
            rs.main(["models/nav3-oa.pt", *args, "--out", str(out)])
