"""The README's set-up installs torch's CPU build the way PyTorch documents it (its CPU wheel
index, the version pinned), and CI installs it with the same command."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CPU_INDEX = "https://download.pytorch.org/whl/cpu"


def _torch_install(text: str) -> list[str]:
    """The words of the `pip install torch...` command in ``text`` (continuations joined)."""
    text = text.replace("\\\n", " ")
    for line in text.splitlines():
        for part in re.split(r"&&|;", line):
            try:
                words = shlex.split(part, comments=True)
            except ValueError:  # a quote split by && or ; (not an install line)
                continue
            if "install" in words and any(w.startswith("torch==") for w in words):
                return words
    raise AssertionError("no pip install of torch found")


def _essential(words: list[str]) -> list[str]:
    """The install command without pip's output and retry options (--quiet, --retries N)."""
    out, skip = [], False
    for w in words[words.index("install") + 1:]:
        if skip:
            skip = False
        elif w in ("--quiet", "-q"):
            continue
        elif w == "--retries":
            skip = True
        else:
            out.append(w)
    return out


def _setup_block() -> str:
    """The README's set-up command block."""
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    setup = readme.split("## Set-up", 1)[1].split("\n## ", 1)[0]
    return setup.split("```bash", 1)[1].split("```", 1)[0]


def test_the_readme_installs_the_cpu_build_from_pytorchs_index():
    words = _essential(_torch_install(_setup_block()))
    assert words[0].startswith("torch==")
    assert words[1:] == ["--index-url", CPU_INDEX]
    import torch

    assert torch.__version__.split("+")[0] == words[0].removeprefix("torch==")


def test_ci_installs_torch_as_the_readme_does():
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    assert _essential(_torch_install(ci)) == _essential(_torch_install(_setup_block()))
    # ... before the package itself, so that its torch requirement is met by the CPU build.
    assert ci.index(CPU_INDEX) < ci.index("-e '.[")


def _test_command() -> str:
    """The README's test command: the shell block right after the set-up block."""
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    setup = readme.split("## Set-up", 1)[1].split("\n## ", 1)[0]
    return setup.split("```bash", 2)[2].split("```", 1)[0].strip()


def test_ci_runs_exactly_the_readmes_test_command():
    command = _test_command()
    assert command.startswith("python -m pytest") and "-n auto" in command
    ci_lines = (ROOT / ".ci" / "run").read_text(encoding="utf-8").splitlines()
    assert command in ci_lines
    assert [x for x in ci_lines if "pytest" in x and not x.startswith("#")] == [command]


def test_the_set_up_installs_the_learning_side_that_its_commands_use():
    """The set-up command evaluates and renders trained models: it needs the train extra, and
    the test extra brings pytest-xdist for the test command's -n."""
    setup = _setup_block()
    assert "pip install -e '.[train,test]'" in setup
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    assert "-e '.[train,test,bench,integrations]'" in ci


def test_the_env_installs_without_the_learning_side():
    tomllib = pytest.importorskip("tomllib")  # Python 3.11+
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    base = {re.split(r"[<>=!~\[ ]", d, maxsplit=1)[0].lower() for d in project["dependencies"]}
    assert not base & {"torch", "torch-geometric", "tensorboard", "numba"}
    extras = project["optional-dependencies"]
    train = " ".join(extras["train"])
    assert "torch>=" in train and "<" in train  # a range, which the CPU wheel satisfies
    assert "tensorboard" in train and "pymunk-fair[fast]" in train
    assert any(d.startswith("numba") for d in extras["fast"])
    assert any(d.startswith("pytest-xdist") for d in extras["test"])
