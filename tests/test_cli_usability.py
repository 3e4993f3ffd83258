"""What trips new users of the CLI: help text, eval's labels and progress, train's rounding,
the bench's anchors. Small runs only (a few eval episodes, a 120-step training)."""

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from agents.cli import _natural_key, _steps_line, app

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "models" / "nav3-fafr.pt"
CLI = shutil.which("pymunk-fair")
COMMANDS = ["validate", "scenarios", "bench", "render", "train", "eval", "average", "reproduce"]


def help_text(*command: str, columns: int = 80) -> str:
    """``COLUMNS=80 pymunk-fair ... --help`` as a user's terminal shows it (no colours)."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("FORCE_COLOR", "PY_COLORS", "GITHUB_ACTIONS", "TERMINAL_WIDTH")}
    env.update(COLUMNS=str(columns), _TYPER_FORCE_DISABLE_TERMINAL="1")
    cmd = [CLI] if CLI else [sys.executable, "-m", "agents.cli"]
    out = subprocess.run([*cmd, *command, "--help"], capture_output=True, text=True, env=env,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    return out.stdout


@pytest.fixture(scope="module")
def helps() -> dict[str, str]:
    return {name: help_text(*([name] if name else [])) for name in ["", *COMMANDS]}


def _early_breaks(lines: list[str], width: int) -> list[str]:
    """Lines of one wrapped paragraph that end although the next word would have fitted."""
    bad = []
    for line, nxt in zip(lines, lines[1:], strict=False):
        word = nxt.split()[0] if nxt.split() else ""
        if word and len(line.rstrip()) + 1 + len(word) <= width:
            bad.append(f"{line.rstrip()!r} then {word!r}")
    return bad


# ------------------------------------------------------------------------------- help text
def test_flags_show_no_value_placeholder(helps):
    for name, text in helps.items():
        assert "<bool>" not in text, name
    flag_lines = [ln for ln in helps["bench"].splitlines() if "--vector " in ln]
    assert flag_lines and "<" not in flag_lines[0]
    assert "--quiet" in helps["eval"]
    help_line = next(ln for ln in helps["train"].splitlines() if "--help" in ln)
    assert "<" not in help_line
    # Options that take a value keep theirs.
    assert re.search(r"--steps\s+<int>", helps["bench"])


def test_usage_lines_name_arguments_readably(helps):
    usage = {name: next(ln for ln in text.splitlines() if "Usage:" in ln).strip()
             for name, text in helps.items()}
    assert usage["validate"] == "Usage: pymunk-fair validate [OPTIONS] SCENARIO"
    assert usage["train"] == "Usage: pymunk-fair train [OPTIONS] SCENARIO"
    assert usage["eval"] == "Usage: pymunk-fair eval [OPTIONS] CHECKPOINTS..."
    assert usage["reproduce"] == "Usage: pymunk-fair reproduce [OPTIONS] [EXPERIMENTS]..."
    assert not any("{" in u for u in usage.values()), usage
    res = CliRunner().invoke(app, ["validate"])
    assert res.exit_code == 2 and "Missing argument 'SCENARIO'" in res.output


def test_help_is_plain_text(helps):
    for name, text in helps.items():
        assert "``" not in text, name
    assert 'prints "ok", or one line naming the field' in " ".join(helps["validate"].split())


def test_help_reads_well_at_80_columns(helps):
    # The command list: each entry wraps greedily (no break after "and MPE2" with room left).
    panel = helps[""].split("Commands")[1].splitlines()[1:]
    panel = panel[:next(i for i, ln in enumerate(panel) if not ln.startswith("│"))]
    offset = len(re.match(r"│ \S+\s+", panel[0]).group(0))
    width = len(panel[0]) - offset - 2  # the text column, less the border and its padding
    entries: dict[str, list[str]] = {}
    for line in panel:
        name = line[1:offset].strip()
        if name:
            entries[name] = []
        entries[list(entries)[-1]].append(line[offset:-1])
    assert set(entries) == set(COMMANDS)
    for name, lines in entries.items():
        assert not _early_breaks(lines, width), (name, lines)
    # Each description: every paragraph wraps greedily at 78 columns (80 less the padding),
    # whatever the docstring's own line breaks.
    for name in ["", *COMMANDS]:
        head = helps[name].split("╭")[0].splitlines()
        paragraphs, para = [], []
        for line in [*head, ""]:
            if line.strip() and "Usage:" not in line:
                para.append(line[1:])
            elif para:
                paragraphs.append(para)
                para = []
        assert paragraphs, name
        for para in paragraphs:
            assert not _early_breaks(para, 78), (name, para)
    assert "Measure env speed" in helps["bench"]


def test_train_help_says_steps_are_rounded(helps):
    text = " ".join(helps["train"].replace("│", " ").split())
    assert "rounded up to whole updates" in text and "--steps 20000 runs 7 updates, 22,400" in text


# ------------------------------------------------------------------------------- train
def test_steps_line_from_the_config():
    import pymunk_fair
    from agents.config import train_config

    nav3 = pymunk_fair.load_scenario("nav3")
    assert _steps_line(train_config(nav3, total_steps=20_000)) == (
        "20,000 steps requested: 22,400 will run (7 updates of 3,200)")
    assert _steps_line(train_config(nav3, total_steps=6_400)) == (
        "6,400 steps will run (2 updates of 3,200)")
    assert _steps_line(train_config(nav3, total_steps=100, target_success=0.95)) == (
        "100 steps requested: 3,200 will run (1 update of 3,200; fewer if an evaluation "
        "reaches S 0.95)")


def test_train_first_line_says_how_many_steps_run(tmp_path):
    out = tmp_path / "run"
    tiny = ["--set", "train.num_envs=4", "--set", "train.rollout_steps=10",
            "--set", "train.eval_every=0"]
    res = CliRunner().invoke(app, ["train", "nav2-open", "--steps", "90", "--out", str(out),
                                   *tiny])
    assert res.exit_code == 0, res.output
    assert res.stderr.splitlines()[0] == "90 steps requested: 120 will run (3 updates of 40)"
    assert json.loads((out / "result.json").read_text())["env_steps"] == 120
    assert json.loads(res.stdout)["env_steps"] == 120  # the bar is on stderr: stdout is JSON


# ------------------------------------------------------------------------------- scenarios
def test_scenarios_sort_naturally():
    res = CliRunner().invoke(app, ["scenarios"])
    assert res.exit_code == 0, res.output
    names = [line.split()[0] for line in res.stdout.splitlines()]
    assert names == sorted(names, key=_natural_key)
    assert names.index("nav2-open") < names.index("nav3") < names.index("nav10")
    assert names.index("nav7-walls") < names.index("nav10")


# ------------------------------------------------------------------------------- eval
@pytest.fixture(scope="module")
def two_fafr(tmp_path_factory) -> tuple[Path, Path]:
    """Two FA+FR checkpoints (the shipped one and a copy under another name)."""
    if not MODEL.is_file():
        pytest.skip("models/nav3-fafr.pt is not in this checkout")
    copy = tmp_path_factory.mktemp("ckpts") / "fafr-seed1.pt"
    shutil.copy(MODEL, copy)
    return MODEL, copy


def test_eval_labels_rows_shows_progress_and_names_the_scenario(two_fafr, tmp_path):
    out = tmp_path / "eval.json"
    res = CliRunner().invoke(app, ["eval", *map(str, two_fafr), "--agents", "3", "--episodes",
                                   "2", "--json", str(out)])
    assert res.exit_code == 0, res.output
    assert "| 3 | nav3-fafr |" in res.stdout and "| 3 | fafr-seed1 |" in res.stdout
    assert "Protocol: scenario nav3, " in res.stdout
    # The progress display: on stderr, never in the results on stdout.
    assert re.search(r"4/4\s+episodes", res.stderr), res.stderr
    assert "episodes 0:" not in res.stdout
    rows = json.loads(out.read_text())
    assert [r["label"] for r in rows] == ["nav3-fafr", "fafr-seed1"]
    for r in rows:  # the keys written before labels existed are all still there
        assert r["model"] == "FA+FR" and {"episodes", "summary", "protocol", "checkpoint"} <= set(r)
        assert r["protocol"]["scenario"] == "nav3" and len(r["episodes"]) == 2


def test_eval_label_option_and_quiet(two_fafr, tmp_path):
    out = tmp_path / "eval.json"
    res = CliRunner().invoke(app, ["eval", *map(str, two_fafr), "--agents", "3", "--episodes",
                                   "1", "--label", "FA+FR s0,FA+FR s1", "--quiet",
                                   "--json", str(out)])
    assert res.exit_code == 0, res.output
    assert res.stderr == ""
    assert "| 3 | FA+FR s0 |" in res.stdout and "| 3 | FA+FR s1 |" in res.stdout
    assert [r["label"] for r in json.loads(out.read_text())] == ["FA+FR s0", "FA+FR s1"]


@pytest.mark.parametrize("labels, message", [
    ("a", "--label a: 1 label for 2 checkpoints; expected one per checkpoint, comma separated"),
    ("a,a", "--label a,a: 'a' given twice"),
    ("a,", "--label a,: an empty label"),
])
def test_eval_bad_labels_are_one_line_before_any_work(two_fafr, labels, message):
    res = CliRunner().invoke(app, ["eval", *map(str, two_fafr), "--label", labels])
    assert res.exit_code == 2
    assert res.stderr.strip() == res.stderr.strip().splitlines()[0]
    assert message in res.stderr


# ------------------------------------------------------------------------------- bench
@pytest.fixture
def fake_packages(tmp_path, monkeypatch):
    """Write stand-in packages (``{"mpe2/__init__.py": text}``) and import them from here;
    sys.modules is as it was afterwards."""
    import importlib

    def ours(name: str) -> bool:
        return name.split(".")[0] in ("mpe2", "vmas")

    before = {k: v for k, v in sys.modules.items() if ours(k)}

    def forget() -> None:
        for name in [m for m in sys.modules if ours(m)]:
            del sys.modules[name]

    def write(files: dict[str, str]) -> None:
        forget()
        for rel, text in files.items():
            path = tmp_path / rel
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text)
        monkeypatch.syspath_prepend(str(tmp_path))
        importlib.invalidate_caches()

    yield write
    forget()
    sys.modules.update(before)


MPE2_INIT = '__version__ = "1.2.0"\n'
# A stand-in simple_spread: pymunk-fair's own nav env, so the timing loop has a real env.
SPREAD = ("def parallel_env(N=3, max_cycles=25):\n"
          "    from pymunk_fair.env import parallel_env as make\n"
          "    return make('nav3', **{'agents.count': N, 'goals.count': N})\n")


@pytest.mark.parametrize("module", ["simple_spread_v4", "simple_spread_v3"])
def test_bench_finds_simple_spread_of_either_mpe2_release(fake_packages, module):
    from pymunk_fair.bench import env_speed_report

    fake_packages({"mpe2/__init__.py": MPE2_INIT, f"mpe2/{module}.py": SPREAD})
    lines = []
    report = env_speed_report([3], steps=20, repeats=1, echo=lines.append)
    assert report["rows"][0]["mpe2_simple_spread_steps_per_s"] > 0, lines
    assert lines[-1] == f"anchor: mpe2 1.2.0 {module}"
    assert report["anchor"] == f"mpe2 1.2.0 {module}"
    assert not any("not installed" in line for line in lines)


def test_bench_never_calls_an_installed_mpe2_missing(fake_packages):
    from pymunk_fair.bench import env_speed_report, mpe2_speed

    fake_packages({"mpe2/__init__.py": MPE2_INIT, "mpe2/simple_tag_v4.py": ""})
    lines = []
    env_speed_report([3], steps=20, repeats=1, echo=lines.append)
    assert lines[-1] == "mpe2 1.2.0 is installed but has no simple_spread_v3/v4"
    assert mpe2_speed(3, steps=10) is None


def test_bench_reports_a_broken_mpe2_as_installed(fake_packages):
    from pymunk_fair.bench import mpe2_anchor

    fake_packages({"mpe2/__init__.py": "import no_such_dependency_of_mpe2\n"})
    module, why = mpe2_anchor()
    assert module is None and why.startswith("mpe2 ") and "is installed but cannot be imported" in why
    assert "no_such_dependency_of_mpe2" in why


def test_bench_install_hint_is_the_readme_command(monkeypatch):
    import importlib.util

    from pymunk_fair import bench

    real_find_spec = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name in ("mpe2", "vmas") else real_find_spec(name, *a))
    monkeypatch.setitem(sys.modules, "mpe2", None)  # importing it fails, as when not installed
    monkeypatch.setitem(sys.modules, "vmas", None)
    lines = []
    bench.env_speed_report([3], steps=10, repeats=1, echo=lines.append)
    assert lines[-1] == "mpe2 is not installed: pip install -e '.[bench]' to measure the anchor"
    lines = []
    bench.vector_speed_report(["nav3"], [1], env_steps=20, repeats=1, echo=lines.append)
    assert lines[-1] == "vmas is not installed: pip install -e '.[bench]' to measure the anchor"
