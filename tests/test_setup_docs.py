"""The README's set-up installs torch's CPU build the way PyTorch documents it (its CPU wheel
index, the version pinned), and CI installs it with the same command."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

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
    assert ci.index(CPU_INDEX) < ci.index("-e '.[test")
