"""Every shell and Python snippet of README.md and docs/*.md, run as written.

* **What runs.** Every fenced block tagged ```bash, ```sh or ```console, and every ```python
  block. A bash/sh block runs as one script under ``bash -e -o pipefail``. A console block is a
  transcript: each ``$ command`` runs in one shell, and what it prints (stdout and stderr)
  must be exactly the lines shown under it; a command that fails must show its error there.
  A Python block runs as a script (``__main__``). Other blocks (yaml, text) are not run.
* **Where.** In a fresh folder per snippet that looks like the repository root to the snippet:
  ``scenarios/``, ``models/``, ``examples/`` and ``benchmarks/`` are symlinks into the checkout
  (read only by every snippet), ``README.md`` is a copy, ``docs/media/`` is an empty folder
  and, when the snippet names ``results/reproduce``, that folder holds a copy of the committed
  ``nav`` sweep (JSON and ``final.pt`` files). Nothing a snippet writes reaches the checkout.
  The environment has headless SDL, matplotlib's Agg backend, ``HOME`` and a short ``TMPDIR``
  of the snippet's own, and ``OMP_NUM_THREADS=1`` (one torch thread, as the trainer uses).
* **Budgets.** A documented command that trains for minutes runs here with a small budget.
  Every such change is in :data:`BUDGETS` (flags forced onto a command: replaced where the
  doc gives them, appended where it does not) and :data:`PYTHON_SUBSTITUTIONS` (text
  replaced in a Python block), each with its reason; :func:`test_every_budget_is_used` keeps
  these tables free of entries that no longer match anything.
* **Skips.** A block preceded by ``<!-- snippet: skip (reason) -->`` is reported as skipped
  with that reason; those are blocks that cannot run in a test (installing the package or an
  extra, the test suite itself, a Ray cluster, a timing recipe). A block that needs an optional extra
  (:data:`EXTRAS`) is skipped when the extra is not installed, like the rest of the suite.
* **Speed.** Starting ``pymunk-fair`` costs about 2 s of imports (torch), and
  the snippets call it about 25 times. So, on POSIX, the ``pymunk-fair`` on the snippets'
  PATH is a small client of a server that imported ``agents.cli`` once (the server of
  ``tests/cli_server.py``): for each command the server forks, the child takes over the
  client's working directory, environment, stdin, stdout and stderr, and calls
  ``agents.cli.main()``, the function the installed console script calls, with the same
  arguments; the client exits with the child's exit status. Python blocks go through the
  same server. ``DOC_SNIPPETS_FORK=0`` runs the installed
  ``pymunk-fair`` and a fresh ``python`` instead (same results, minutes slower).
"""

from __future__ import annotations

import importlib.util
import os
import re
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import textwrap
from dataclasses import dataclass
from pathlib import Path

import pytest
from cli_server import start_server, stop_server

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
SHELL = {"bash", "sh", "console"}
RUN_LANGS = SHELL | {"python"}
SKIP_MARK = re.compile(r"^<!--\s*snippet:\s*skip\s*\((?P<why>.+)\)\s*-->$")
FENCE = re.compile(r"^(?P<indent>\s*)```(?P<lang>[\w-]*)\s*$")
TIMEOUT_S = 300

# --------------------------------------------------------------------------- budget tables

#: Flags forced onto a documented command, as (command prefix, flag, value, reason): a
#: command whose first words are the prefix gets ``flag value``, replacing the value the doc
#: gives or appended. A flag written ``--set key`` forces ``--set key=value``; an empty value
#: adds a bare flag. A command containing one of :data:`UNLESS` is left as it is.
BUDGETS: list[tuple[str, str, str, str]] = [
    ("pymunk-fair train", "--steps", "200",
     "the recipe trains 1.2M env steps (10 to 20 minutes); 200 steps are 2 updates"),
    ("pymunk-fair train", "--set train.num_envs", "4", "100 env steps per update"),
    ("pymunk-fair train", "--set train.eval_episodes", "2",
     "the final greedy evaluation plays 100 episodes"),
    ("pymunk-fair eval", "--episodes", "1", "100 episodes per agent count take minutes"),
    ("pymunk-fair render", "--steps", "5", "a 25-step video takes seconds to encode"),
    ("pymunk-fair reproduce", "--seeds", "1", "a sweep trains 3 seeds of every model"),
    ("pymunk-fair reproduce", "--variants", "OA", "one model per experiment"),
    ("pymunk-fair reproduce", "--steps", "200", "each run trains 1.2M env steps"),
    ("pymunk-fair reproduce", "--set train.num_envs", "4", "100 env steps per update"),
    ("pymunk-fair reproduce", "--agents", "3", "evaluations at m = 3 only"),
    ("pymunk-fair reproduce", "--episodes", "1", "100 episodes per evaluation"),
    ("pymunk-fair bench", "--steps", "100", "2,000 steps per measurement"),
    ("pymunk-fair bench --vector", "--env-steps", "100", "4,000 env steps per measurement"),
    ("pymunk-fair bench --vector", "--envs", "1,8", "up to 1,024 envs per measurement"),
    ("pymunk-fair bench", "--repeats", "1", "best of 3"),
    ("python benchmarks/assignment_speed.py", "--repeats", "5", "500 timed calls per size"),
    ("python benchmarks/render_speed.py", "--frames", "5", "200 frames per measurement"),
    ("python benchmarks/render_speed.py", "--repeats", "1", "best of 3"),
    ("python benchmarks/learner_speed.py", "--repeats", "1", "9 timings per network"),
    ("python benchmarks/learner_speed.py", "--envs", "2", "32 envs x 25 steps of rollouts"),
    ("python benchmarks/learner_speed.py", "--scenarios", "nav3", "nav10 minibatches take seconds"),
    ("python benchmarks/learner_speed.py", "--configs", "trainer", "the 3-layer network is slower"),
    ("python benchmarks/learner_speed.py", "--variants", "eager,foreach,fused",
     "compiling the network (the compile variant) takes 14 to 61 s"),
    ("python benchmarks/reset_speed.py", "--calls", "5", "200 calls per measurement"),
    ("python benchmarks/reset_speed.py", "--repeats", "1", "7 interleaved rounds"),
    ("python benchmarks/overlap_speed.py", "--updates", "1", "40 updates per training run"),
    ("python benchmarks/update_profile.py", "--updates", "1", "50 updates of 3,200 env steps"),
    ("python benchmarks/update_profile.py", "--set train.num_envs", "4",
     "100 env steps per update"),
    ("python benchmarks/update_profile.py", "--set train.eval_episodes", "2",
     "the final greedy evaluation plays 100 episodes"),
    ("python benchmarks/overlap_speed.py", "--rounds", "1", "3 rounds of 2 training runs"),
    ("python benchmarks/recipe_sweep.py", "--steps", "200", "each run trains 1.2M or 2M env steps"),
    ("python benchmarks/recipe_sweep.py", "--set train.num_envs", "4", "100 env steps per update"),
    ("python benchmarks/recipe_sweep.py", "--set train.eval_episodes", "2",
     "the final greedy evaluation of every run plays 100 episodes"),
    ("python benchmarks/recipe_sweep.py", "--seeds", "0", "3 training seeds per variant"),
    ("python benchmarks/recipe_sweep.py", "--variants", "baseline",
     "steps-2m trains as baseline does until 1.2M steps: under the budget both runs are one"),
    ("python benchmarks/recipe_sweep.py", "--episodes", "2",
     "100 episodes at m = 3 and 10 for every checkpoint scored"),
    ("python benchmarks/recipe_sweep.py", "--threads", "1",
     "two torch threads contend with the other test worker"),
    ("python -m agents.paper.reward_slope", "--episodes", "2",
     "50 episodes per model and agent count"),
    ("python benchmarks/scale_step.py", "--agents", "20,50",
     "teams of 100 and 200 padded to every entity take half a minute"),
    ("python benchmarks/scale_step.py", "--episodes", "1", "4 episodes per agent count"),
    ("python benchmarks/overlap_speed.py", "--envs", "4", "3,200 env steps per update"),
    ("tensorboard", "--inspect", "", "serving TensorBoard never ends; --inspect reads the "
     "same logs, prints what they hold and exits"),
]
#: Commands the budgets leave alone: the committed sweep is finished, so ``reproduce`` on it
#: trains nothing (and other flags would make it refuse the folders); ``--report`` only reads.
UNLESS = ("--out results/reproduce", "--report")

#: Text replaced in Python blocks, as (old, new, reason).
PYTHON_SUBSTITUTIONS: list[tuple[str, str, str]] = [
    ('FenConfig(budget={"total_steps": 1_200_000})',
     'FenConfig(budget={"total_steps": 200, "num_envs": 4, "eval_episodes": 2})',
     "FEN's default budget is 1.2M env steps"),
    ("episodes=100", "episodes=1", "100 evaluation episodes per agent count"),
    ('PPO("MlpPolicy", venv)', 'PPO("MlpPolicy", venv, n_steps=8, batch_size=64, n_epochs=1)',
     "SB3 collects whole rollouts of 2,048 steps per sub-env"),
    (".learn(100_000)", ".learn(64)", "100,000 agent-steps take minutes"),
]

#: Optional extras: a snippet matching the pattern needs these modules, else it is skipped.
EXTRAS: list[tuple[str, tuple[str, ...], str]] = [
    (r"stable_baselines3|supersuit", ("stable_baselines3", "supersuit"), "sb3"),
    (r"PPOConfig|ray\.rllib", ("ray.rllib",), "rllib"),
    (r"torchrl|PettingZooWrapper", ("torchrl", "tensordict"), "torchrl"),
    (r"--workers", ("ray",), "ray"),
]


# --------------------------------------------------------------------------- extraction


@dataclass(frozen=True)
class Snippet:
    path: Path
    line: int  # 1-based line of the opening fence
    lang: str
    text: str
    skip: str | None

    @property
    def id(self) -> str:
        return f"{self.path.relative_to(ROOT).as_posix()}:{self.line}"


def extract(path: Path) -> list[Snippet]:
    """Every fenced block of a Markdown file (all languages) with its skip mark."""
    lines = path.read_text().splitlines()
    out, i = [], 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        j = i + 1
        while j < len(lines) and not lines[j].strip().startswith("```"):
            j += 1
        prev = next((ln.strip() for ln in reversed(lines[:i]) if ln.strip()), "")
        skip = SKIP_MARK.match(prev)
        body = textwrap.dedent("\n".join(lines[i + 1:j])) + "\n"
        out.append(Snippet(path, i + 1, m["lang"], body, skip["why"] if skip else None))
        i = j + 1
    return out


SNIPPETS = [s for p in DOCS for s in extract(p) if s.lang in RUN_LANGS]


# --------------------------------------------------------------------------- rewriting


def _commands(text: str) -> list[str]:
    """Shell text as logical lines (backslash continuations joined)."""
    return text.replace("\\\n", " ").splitlines()


def _force(words: list[str], flag: str, value: str) -> list[str]:
    if flag.startswith("--set "):
        key = flag.split(" ", 1)[1]
        for k in range(len(words) - 1):
            if words[k] == "--set" and words[k + 1].split("=", 1)[0] == key:
                return [*words[:k + 1], f"{key}={value}", *words[k + 2:]]
        return [*words, "--set", f"{key}={value}"]
    if flag in words:
        k = words.index(flag)
        return words if not value else [*words[:k + 1], value, *words[k + 2:]]
    return [*words, flag, *([value] if value else [])]


def _budget_command(cmd: str, used: set[int]) -> str:
    """One shell command with the budgets of its prefix applied (comments dropped)."""
    stripped = cmd.strip()
    if not stripped or stripped.startswith("#") or any(u in stripped for u in UNLESS):
        return cmd
    words = shlex.split(stripped, comments=True)
    changed = False
    for k, (prefix, flag, value, _) in enumerate(BUDGETS):
        p = prefix.split()
        if words[:len(p)] != p:
            continue
        words = _force(words, flag, value)
        used.add(k)
        changed = True
    return shlex.join(words) if changed else cmd


def budget_shell(text: str, used: set[int]) -> str:
    out = []
    for line in _commands(text):
        parts = re.split(r"(\s+&&\s+)", line)
        out.append("".join(p if p.strip() == "&&" else _budget_command(p, used) for p in parts))
    return "\n".join(out) + "\n"


def budget_python(text: str, used: set[int]) -> str:
    for k, (old, new, _) in enumerate(PYTHON_SUBSTITUTIONS):
        if old in text:
            text = text.replace(old, new)
            used.add(k)
    return text


def console_steps(text: str) -> list[tuple[str, list[str]]]:
    """A console transcript as (command, expected output lines)."""
    steps: list[tuple[str, list[str]]] = []
    for line in text.rstrip("\n").splitlines():
        if line.startswith("$ "):
            steps.append((line[2:], []))
        elif steps:
            steps[-1][1].append(line.rstrip())
        else:
            raise AssertionError(f"console block does not start with '$ ': {line!r}")
    return steps


# --------------------------------------------------------------------------- the runner

CLIENT = r"""#!{python} -S
import json, os, socket, sys
kind = {kind!r}
argv = sys.argv[1:]
msg = json.dumps({{"kind": kind, "argv": argv, "cwd": os.getcwd(), "env": dict(os.environ),
                  "timeout": {timeout}}}).encode()
s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
s.connect({sock!r})
socket.send_fds(s, [len(msg).to_bytes(8, "big")], [0, 1, 2])
s.sendall(msg)
reply = b""  # the command's pid, then its exit status
while len(reply) < 8:
    chunk = s.recv(8 - len(reply))
    if not chunk:
        sys.exit("pymunk-fair: the snippet server went away")
    reply += chunk
sys.exit(int.from_bytes(reply[4:], "big", signed=True))
"""


def _fork_wanted() -> bool:
    return (os.environ.get("DOC_SNIPPETS_FORK", "1") != "0" and hasattr(os, "fork")
            and hasattr(socket, "send_fds"))


@pytest.fixture(scope="module")
def tools(tmp_path_factory):
    """A bin folder for the snippets' PATH: ``pymunk-fair`` and ``python-snippet`` (which runs
    a Python file), warm clients of one server where fork is available."""
    bin_dir = tmp_path_factory.mktemp("bin")
    if not _fork_wanted():
        tool = bin_dir / "python-snippet"
        tool.write_text(f'#!/bin/sh\nexec {shlex.quote(sys.executable)} "$@"\n')
        tool.chmod(0o755)
        yield bin_dir
        return
    sock = str(tmp_path_factory.mktemp("srv") / "s")
    env = {**os.environ, "MPLBACKEND": "Agg", "SDL_VIDEODRIVER": "dummy",
           "SDL_AUDIODRIVER": "dummy", "OMP_NUM_THREADS": "1"}
    server = start_server(sock, env, tmp_path_factory.getbasetemp())
    try:
        for name, kind in (("pymunk-fair", "cli"), ("python-snippet", "python")):
            tool = bin_dir / name
            tool.write_text(CLIENT.format(python=sys.executable, kind=kind, sock=sock,
                                          timeout=TIMEOUT_S))
            tool.chmod(0o755)
        yield bin_dir
    finally:
        stop_server(server)


def _workdir(tmp_path: Path, text: str) -> Path:
    work = tmp_path / "repo"
    work.mkdir()
    for name in ("scenarios", "models", "examples", "benchmarks"):
        (work / name).symlink_to(ROOT / name, target_is_directory=True)
    shutil.copy(ROOT / "README.md", work / "README.md")
    (work / "docs" / "media").mkdir(parents=True)
    if "results/reproduce" in text:
        src, dst = ROOT / "results" / "reproduce" / "nav", work / "results" / "reproduce" / "nav"
        shutil.copytree(src, dst, ignore=shutil.ignore_patterns(
            "ckpt-*", ".tmp-*", "tb", "progress.json", "error.txt"))
    return work


def _env(tools: Path, tmp_path: Path, short_tmp: Path) -> dict[str, str]:
    home = tmp_path / "home"
    home.mkdir()
    path = os.pathsep.join([str(tools), str(Path(sys.executable).parent), os.environ["PATH"]])
    # One torch thread per process: with torch's default of one per core, small forward passes
    # are several times slower when the cores are busy (docs/training.md, torch_threads).
    return {**os.environ, "PATH": path, "HOME": str(home), "MPLBACKEND": "Agg",
            "SDL_VIDEODRIVER": "dummy", "SDL_AUDIODRIVER": "dummy", "COLUMNS": "120",
            "TMPDIR": str(short_tmp), "PYTHONDONTWRITEBYTECODE": "1", "OMP_NUM_THREADS": "1"}


@pytest.fixture
def short_tmp():
    """TMPDIR for a snippet: short, because Ray puts Unix sockets (at most 107 bytes) in it."""
    path = Path(tempfile.mkdtemp(prefix="snip-"))
    yield path
    shutil.rmtree(path, ignore_errors=True)


def _run(cmd: list[str], cwd: Path, env: dict[str, str],
         merged: bool = False) -> subprocess.CompletedProcess:
    """Run with the snippet's environment; ``merged``: stderr into stdout, in order. On a
    timeout the snippet's whole process group is killed (its own session), so no command it
    started goes on running; a warm command notices its client has gone and is killed too."""
    with subprocess.Popen(cmd, cwd=cwd, env=env, text=True, stdin=subprocess.DEVNULL,
                          stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT if merged else subprocess.PIPE,
                          start_new_session=True) as proc:
        try:
            out, err = proc.communicate(timeout=TIMEOUT_S)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
            raise
    return subprocess.CompletedProcess(cmd, proc.returncode, out, err)


def _need_extras(text: str) -> None:
    for pattern, modules, extra in EXTRAS:
        if re.search(pattern, text):
            for mod in modules:
                try:
                    found = importlib.util.find_spec(mod) is not None
                except ModuleNotFoundError:
                    found = False
                if not found:
                    pytest.skip(f"needs the {extra} extra ({mod} is not installed)")


# --------------------------------------------------------------------------- the tests

_USED_BUDGETS: set[int] = set()
_USED_SUBS: set[int] = set()


@pytest.mark.parametrize("snippet", SNIPPETS, ids=[s.id for s in SNIPPETS])
def test_snippet(snippet: Snippet, tools: Path, tmp_path: Path, short_tmp: Path) -> None:
    if snippet.skip:
        pytest.skip(snippet.skip)
    _need_extras(snippet.text)
    work = _workdir(tmp_path, snippet.text)
    env = _env(tools, tmp_path, short_tmp)
    where = f"{snippet.id} ({snippet.lang})"
    if snippet.lang == "python":
        script = tmp_path / "snippet.py"
        script.write_text(budget_python(snippet.text, _USED_SUBS))
        res = _run(["python-snippet", str(script)], work, env)
        assert res.returncode == 0, f"{where} failed:\n{res.stdout}\n{res.stderr}"
    elif snippet.lang == "console":
        for k, (cmd, expected) in enumerate(console_steps(snippet.text)):
            script = tmp_path / f"step{k}.sh"
            script.write_text(budget_shell(cmd, _USED_BUDGETS))
            res = _run(["bash", str(script)], work, env, merged=True)
            got = [ln.rstrip() for ln in res.stdout.rstrip("\n").splitlines()]
            assert got == expected, f"{where}: `{cmd}` printed {got!r}, the doc shows {expected!r}"
            assert res.returncode == 0 or expected, f"{where}: `{cmd}` failed silently"
    else:
        script = tmp_path / "snippet.sh"
        script.write_text(budget_shell(snippet.text, _USED_BUDGETS))
        res = _run(["bash", "-e", "-o", "pipefail", str(script)], work, env)
        assert res.returncode == 0, (
            f"{where} failed (exit {res.returncode}); ran:\n{script.read_text()}\n"
            f"stdout:\n{res.stdout[-4000:]}\nstderr:\n{res.stderr[-4000:]}")
    if "--readme README.md" in snippet.text:
        # The README's navigation table is what the report writes from the committed sweep.
        assert (work / "README.md").read_text() == (ROOT / "README.md").read_text(), (
            f"{where}: README.md's nav table differs from the committed sweep's")


def test_every_budget_is_used() -> None:
    """No budget or substitution outlives the doc text it was written for."""
    used_b: set[int] = set()
    used_s: set[int] = set()
    for s in SNIPPETS:
        if s.lang == "python":
            budget_python(s.text, used_s)
        else:
            for cmd, _ in (console_steps(s.text) if s.lang == "console" else [(s.text, [])]):
                budget_shell(cmd, used_b)
    assert not set(range(len(BUDGETS))) - used_b, [
        BUDGETS[k][:2] for k in sorted(set(range(len(BUDGETS))) - used_b)]
    assert not set(range(len(PYTHON_SUBSTITUTIONS))) - used_s, [
        PYTHON_SUBSTITUTIONS[k][0] for k in sorted(set(range(len(PYTHON_SUBSTITUTIONS)))
                                                   - used_s)]


def test_skips_are_few_and_explained() -> None:
    skipped = [s for s in SNIPPETS if s.skip]
    assert len(skipped) <= 7, [s.id for s in skipped]
    for s in skipped:
        assert len(s.skip.split()) >= 3, f"{s.id}: say why it cannot run"


def test_budget_rewrite() -> None:
    used: set[int] = set()
    out = budget_shell("pymunk-fair train nav3 --steps 9 --out runs/x   # note\n"
                       "pymunk-fair eval runs/x --episodes 100 && pymunk-fair scenarios\n"
                       "pymunk-fair reproduce nav --out results/reproduce\n", used)
    assert out.splitlines() == [
        "pymunk-fair train nav3 --steps 200 --out runs/x --set train.num_envs=4 "
        "--set train.eval_episodes=2",
        "pymunk-fair eval runs/x --episodes 1 && pymunk-fair scenarios",
        "pymunk-fair reproduce nav --out results/reproduce",
    ]


if __name__ == "__main__":  # a quick listing: python tests/test_doc_snippets.py
    for s in SNIPPETS:
        print(s.id, s.lang, f"skip: {s.skip}" if s.skip else "")
