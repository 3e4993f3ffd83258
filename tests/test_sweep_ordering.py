"""benchmarks/sweep_ordering.py: a run's model in the place of the shipped FA+FR model on the
ordering's sets gives what ordering_seeds gives for the same four models, whether the shipped
rows are evaluated or read from a cache."""

from __future__ import annotations

import importlib.util
import json
import shutil
from pathlib import Path

import pytest

from agents.paper import ordering_seeds

ROOT = Path(__file__).resolve().parents[1]


def _script():
    spec = importlib.util.spec_from_file_location("sweep_ordering",
                                                  ROOT / "benchmarks" / "sweep_ordering.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture
def run(tmp_path):
    folder = tmp_path / "runs" / "fafr-s9"
    folder.mkdir(parents=True)
    shutil.copy(ROOT / "models" / "nav3-fafr.pt", folder / "ckpt-0000001.pt")
    (folder / "result.json").write_text("{}")
    return folder


def test_it_equals_ordering_seeds_with_or_without_the_shipped_cache(tmp_path, run, capsys):
    sweep = _script()
    shipped = [ROOT / p for p in ("models/nav3-ra.pt", "models/nav3-oa.pt",
                                  "models/nav3-fa.pt")]
    want = ordering_seeds.main([*map(str, shipped), str(run), "--sets", "2", "--episodes",
                                "2", "--cache", str(tmp_path / "full"),
                                "--out", str(tmp_path / "want.json")])
    capsys.readouterr()
    # Without a shipped cache every model is evaluated; with one (the full cache above holds
    # the shipped rows) only the run's model is.
    for name, extra in (("plain", []), ("cached", ["--shipped-cache", str(tmp_path / "full")])):
        got = sweep.main([str(run), "--cache", str(tmp_path / name), "--json",
                          str(tmp_path / f"{name}.json"), "--sets", "2", "--episodes", "2",
                          *extra])
        assert got["fafr-s9"]["goals"] == want["goals"]
        assert json.loads((tmp_path / f"{name}.json").read_text())["fafr-s9"]["goals"] == \
            want["goals"]
    table = capsys.readouterr().out
    assert "| fafr-s9 |" in table and "| fafr | 1 |" in table


def test_bad_input_gets_one_line(tmp_path, capsys):
    sweep = _script()
    for args, fragment in (([str(tmp_path)], "not a finished run folder"),
                           ([str(tmp_path), "--sets", "0"], "--sets 0")):
        (tmp_path / "result.json").unlink(missing_ok=True)
        if "--sets" in args:
            (tmp_path / "result.json").write_text("{}")
        with pytest.raises(SystemExit):
            sweep.main([*args, "--cache", str(tmp_path / "c"), "--json", str(tmp_path / "x")])
        assert fragment in capsys.readouterr().err
