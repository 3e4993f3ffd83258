"""The shipped models are package data, found by name from any working directory
(`agents/shipped.py`), and the checkpoint loader and the CLI accept those names."""

from __future__ import annotations

import subprocess
from fnmatch import fnmatch
from pathlib import Path

import pytest
from cli_server import run_cli

from agents.checkpoint import CheckpointError, load_checkpoint
from agents.shipped import SHIPPED_MODELS, resolve_checkpoint, shipped_model, shipped_model_names

ROOT = Path(__file__).resolve().parents[1]
#: One model per paper model (seed 0): the results page and tests/test_shipped_models.py name them.
EXPECTED = {
    "formation-circle-fa", "formation-circle-fafr", "formation-circle-oa", "nav3-fa",
    "nav3-fafr", "nav3-fen", "nav3-oa", "nav3-ra", "nav3-walls-fa", "nav3-walls-fafr",
    "nav3-walls-oa", "nav3-walls-ra",
}


def test_the_models_live_in_the_agents_package():
    assert SHIPPED_MODELS.resolve() == (ROOT / "agents" / "models").resolve()
    assert set(shipped_model_names()) == EXPECTED
    assert shipped_model_names() == sorted(shipped_model_names())


def test_the_repository_models_folder_is_a_link_to_them():
    link = ROOT / "models"
    assert link.is_symlink()
    assert link.resolve() == SHIPPED_MODELS.resolve()
    assert (link / "nav3-fafr.pt").read_bytes() == shipped_model("nav3-fafr").read_bytes()


def test_the_wheel_carries_every_shipped_model():
    """setuptools packs what package-data names: every shipped file must match its glob."""
    tomllib = pytest.importorskip("tomllib")  # Python 3.11+
    config = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    globs = config["tool"]["setuptools"]["package-data"]["agents"]
    for path in SHIPPED_MODELS.glob("*"):
        name = path.relative_to(SHIPPED_MODELS.parent).as_posix()
        assert any(fnmatch(name, g) for g in globs), f"{name} is left out of the wheel"


@pytest.mark.parametrize("name", ["nav3-fafr", "nav3-fafr.pt"])
def test_a_shipped_model_by_name(name):
    path = shipped_model(name)
    assert path == SHIPPED_MODELS / "nav3-fafr.pt" and path.is_file()


@pytest.mark.parametrize("name", ["nav4-fafr", "", "..", "../models/nav3-fafr", "models/nav3-fafr"])
def test_an_unknown_name_lists_the_shipped_models(name):
    with pytest.raises(FileNotFoundError) as err:
        shipped_model(name)
    message = str(err.value)
    assert "\n" not in message
    assert message.startswith(f"{name}: not a shipped model; shipped: ")
    assert message.endswith(", ".join(shipped_model_names()))


def test_an_existing_path_wins_over_a_shipped_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "nav3-fafr").mkdir()  # a run folder of the user's that has a shipped name
    assert resolve_checkpoint("nav3-fafr") == Path("nav3-fafr")
    assert resolve_checkpoint(tmp_path / "nav3-fafr") == tmp_path / "nav3-fafr"


def test_a_name_resolves_from_any_working_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert resolve_checkpoint("nav3-oa") == SHIPPED_MODELS / "nav3-oa.pt"
    assert resolve_checkpoint("nav3-oa.pt") == SHIPPED_MODELS / "nav3-oa.pt"


def test_neither_path_nor_name_is_one_line_naming_it(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(FileNotFoundError) as err:
        resolve_checkpoint("runs/nav3")
    assert str(err.value) == (
        "runs/nav3: no such checkpoint file or run folder, nor a shipped model name "
        f"(shipped: {', '.join(shipped_model_names())})")


def test_load_checkpoint_takes_a_shipped_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    payload = load_checkpoint("nav3-fen")
    assert payload["path"] == str(SHIPPED_MODELS / "nav3-fen.pt")
    assert payload["algorithm"] == "fen"
    with pytest.raises(CheckpointError, match=r"^nav3-fenn: no such checkpoint file .*nav3-fen"):
        load_checkpoint("nav3-fenn")


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return run_cli(*args, cwd=cwd, timeout=300)


def test_eval_and_render_take_a_shipped_name_anywhere(tmp_path):
    out = _cli("eval", "nav3-fafr", "--agents", "3", "--episodes", "1", "--quiet",
               "--json", "rows.json", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert "nav3-fafr" in out.stdout and (tmp_path / "rows.json").is_file()
    out = _cli("render", "nav3", "--checkpoint", "nav3-fafr", "--steps", "3",
               "--out", "a.gif", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "a.gif").stat().st_size > 0
    # (A name that is no shipped model: test_load_checkpoint_takes_a_shipped_name, and the
    # CLI's one line for it: tests/test_video.py's test_cli_render_bad_input.)
