"""The real console script: validate and bench (exit codes and one-line messages)."""

import json

import pytest
from cli_server import run_cli


def run(*args, cwd=None):
    return run_cli(*args, cwd=cwd, timeout=300)


@pytest.mark.parametrize("name", ["nav3", "nav10-walls", "formation-infinity", "scenarios/nav7.yaml"])
def test_validate_ok(name):
    out = run("validate", name)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


@pytest.mark.parametrize(
    "text, fragment",
    [
        ("agents: {count: 0}\n", "agents.count:"),
        ("agents: {cuont: 3}\n", "agents.cuont: unknown key (expected one of: count"),
        ("agents: [1,\n", "line 2, column 1: YAML syntax error"),
        ("agents: {count: 40, region: [[0, 0], [0.3, 0.3]]}\ngoals: {count: 40}\n",
         "agents: could not place 40 bodies"),
        # Non-finite numbers would pass the range checks and then abort pymunk or poison
        # every reward: the schema refuses them.
        ("agents: {count: 3, mass: .inf}\n", "agents.mass: Input should be a finite number"),
        ("world: {dt: .inf}\n", "world.dt: Input should be a finite number"),
        ("world: {force: .inf}\n", "world.force: Input should be a finite number"),
        ("reward: {fairness_lambda: .nan}\n", "reward.fairness_lambda: Input should be a finite"),
        ("reward: {goal_reward: .inf}\n", "reward.goal_reward: Input should be a finite"),
        ("agents: {count: 2, points: [[0, .inf], [0, 0]]}\n", "agents.points.0.1: Input should"),
        # Untrusted YAML: duplicate keys, deep nesting and alias bombs are refused early.
        ("agents: {count: 3}\nagents: {count: 4}\n", "line 2, column 1: YAML: duplicate key"),
        ("agents: " + "[" * 100_000 + "\n", "YAML: nested deeper than 50 levels"),
        ("a0: &a0 [x, x, x, x, x, x, x, x, x, x]\n"
         + "".join(f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 10) + "]\n" for i in range(1, 9))
         + "agents: {points: *a8}\n", "more than 200,000 values once its aliases are expanded"),
        # The train: block is checked exactly as `train` reads it.
        ("train: {total_stepz: 1000}\n", "train.total_stepz: unknown key"),
        ("train: {learning_rate: .nan}\n", "train.learning_rate: Input should be a finite"),
    ],
)
def test_validate_bad_file(tmp_path, text, fragment):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    out = run("validate", str(path))
    assert out.returncode == 2
    assert out.stdout == ""
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, out.stderr  # no traceback
    assert lines[0].startswith(f"{path}: ")
    assert fragment in lines[0]


def test_validate_refuses_non_utf8_and_huge_files(tmp_path):
    latin = tmp_path / "latin.yaml"
    latin.write_bytes("name: caf\u00e9\n".encode("latin-1"))
    out = run("validate", str(latin))
    assert out.returncode == 2 and out.stderr.strip() == (
        f"{latin}: not UTF-8 text (byte 9 is 0xe9); save it as UTF-8")
    huge = tmp_path / "huge.yaml"
    huge.write_text("# padding\n" * 200_000)
    out = run("validate", str(huge))
    assert out.returncode == 2 and "a scenario file is at most 1,000,000 bytes" in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1


def test_validate_with_set_override():
    out = run("validate", "nav3", "--set", "reward.variant=OA", "--set", "agents.count=5",
              "--set", "goals.count=5")
    assert out.returncode == 0 and out.stdout.strip() == "ok"
    out = run("validate", "nav3", "--set", "agents.count=-1")
    assert out.returncode == 2 and "agents.count" in out.stderr


def test_scenarios_lists_bundled():
    out = run("scenarios")
    assert out.returncode == 0
    assert "nav3" in out.stdout and "formation-circle" in out.stdout


def test_bench_runs_and_writes_json(tmp_path):
    path = tmp_path / "bench.json"
    out = run("bench", "--steps", "50", "--repeats", "1", "--agents", "3", "--json", str(path))
    assert out.returncode == 0, out.stderr
    data = json.loads(path.read_text())
    row = data["rows"][0]
    assert row["agents"] == 3 and row["pymunk_fair_steps_per_s"] > 0
    from pymunk_fair.assign import _kernel as fair_kernel

    engine = "compiled kernel (numba" if fair_kernel.AVAILABLE else "Python path"
    assert data["fair_assignment"].startswith(engine)
    assert f"fair assignment: {data['fair_assignment']}" in out.stdout
    out = run("bench", "--agents", "three")
    assert out.returncode == 2 and "--agents three" in out.stderr


def test_bench_vector_runs_and_writes_json(tmp_path):
    path = tmp_path / "vector.json"
    out = run("bench", "--vector", "--envs", "1,3", "--scenarios", "nav3", "--env-steps", "60",
              "--repeats", "1", "--json", str(path))
    assert out.returncode == 0, out.stderr
    rows = json.loads(path.read_text())["rows"]
    assert [(r["scenario"], r["envs"], r["agents"]) for r in rows] == [("nav3", 1, 3), ("nav3", 3, 3)]
    for r in rows:
        assert r["vector_agent_steps_per_s"] > 0
        assert r["env_step_vs_bare_pymunk"] == pytest.approx(
            r["bare_pymunk_steps_per_s"] * r["agents"] / r["vector_agent_steps_per_s"])
        try:
            import vmas  # noqa: F401
        except ImportError:
            assert r["vmas_navigation_agent_steps_per_s"] is None
        else:
            assert r["vmas_navigation_agent_steps_per_s"] > 0
    out = run("bench", "--vector", "--envs", "0")
    assert out.returncode == 2 and "--envs 0" in out.stderr
    out = run("bench", "--vector", "--scenarios", "nope")
    assert out.returncode == 2 and out.stderr.startswith("nope: ")


@pytest.mark.parametrize(
    "args, message",
    [
        (["train", "nav2-open", "--seed", "-1", "--steps", "10"], "--seed -1: expected 0 or more"),
        (["train", "nav2-open", "--set", "train.seed=-2"], "train.seed: Input should be greater"),
        (["render", "nav3", "--hold", "nan", "--out", "x.gif"], "--hold nan: expected 0 or more"),
        (["render", "nav3", "--fps", "0", "--out", "x.gif"], "--fps 0.0: expected a positive"),
        (["bench", "--repeats", "0"], "--repeats 0: expected at least 1"),
        (["bench", "--steps", "0"], "--steps 0: expected at least 1"),
        (["bench", "--vector", "--env-steps", "0"], "--env-steps 0: expected at least 1"),
        (["eval", "models/nav3-fafr.pt", "--json", "no/such/dir/x.json"],
         "--json no/such/dir/x.json: the folder no/such/dir does not exist"),
        (["eval", "models/nav3-fafr.pt", "--seed", "-3"], "--seed -3: expected 0 or more"),
        (["bench", "--json", "docs"], "--json docs: is a folder; expected a file name"),
    ],
)
def test_bad_options_are_one_line_before_any_work(args, message):
    from pathlib import Path

    out = run(*args, cwd=Path(__file__).resolve().parents[1])
    assert out.returncode == 2, out.stderr
    assert out.stderr.strip().splitlines() == [out.stderr.strip()]
    assert message in out.stderr
