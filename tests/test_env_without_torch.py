"""The environment installs and runs without the learning side: `pymunk_fair` (single env,
vector env, Gymnasium vector env, rendering, scenario loading) never imports torch,
torch-geometric or tensorboard, and the CLI's env commands (validate, scenarios, render
without a checkpoint, bench) run where torch cannot be imported at all. Each check runs in a
fresh interpreter, so that no other test's imports hide an import of torch."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LEARNING = ("torch", "torch_geometric", "tensorboard")

#: Uses the env the way a PettingZoo user with their own trainer does, then lists the learning
#: packages that got imported on the way.
ENV_USE = textwrap.dedent("""
    import sys
    import numpy as np
    import pymunk_fair
    from pymunk_fair.vector import make_vector_env

    scenario = pymunk_fair.load_scenario(sys.argv[1])  # a YAML file, validated
    assert scenario.n_agents == 3, scenario.n_agents
    env = pymunk_fair.parallel_env("nav5", render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(3):
        env.step({a: env.action_space(a).sample() for a in env.agents})
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3, frame.shape
    env.close()
    aec = pymunk_fair.env("nav3")
    aec.reset(seed=1)
    aec.step(0)
    for num_envs in (1, 4):
        vec = make_vector_env("nav3", num_envs, seed=0)
        vec.reset()
        step = vec.step(np.zeros((num_envs, 3), dtype=np.int64))
        assert step.reward.shape == (num_envs, 3), step.reward.shape
        vec.close()
    import gymnasium
    gym_vec = gymnasium.make_vec("pymunk_fair/nav3-v0", num_envs=2)
    gym_vec.reset(seed=0)
    _, reward, *_ = gym_vec.step(gym_vec.action_space.sample())
    assert reward.shape == (2,), reward.shape
    gym_vec.close()
    print(",".join(m for m in LEARNING if m in sys.modules))
""").replace("LEARNING", repr(LEARNING))

#: Runs the CLI in a process where importing any learning package fails, as where none is
#: installed.
CLI_WITHOUT_TORCH = textwrap.dedent("""
    import sys
    for name in LEARNING:
        sys.modules[name] = None  # `import torch` now raises ImportError
    from agents.cli import main
    sys.argv = ["pymunk-fair", *sys.argv[1:]]
    main()
""").replace("LEARNING", repr(LEARNING))


def _python(code: str, *args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True,
                          cwd=cwd, timeout=300)


def test_the_env_never_imports_the_learning_side(tmp_path):
    out = _python(ENV_USE, str(ROOT / "scenarios" / "nav3-walls.yaml"), cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "", f"imported by pymunk_fair: {out.stdout.strip()}"


@pytest.mark.parametrize(
    "args, wrote",
    [
        (["validate", "nav3", "--seeds", "1"], None),
        (["scenarios"], None),
        (["render", "nav3", "--steps", "3", "--out", "a.gif"], "a.gif"),
        (["bench", "--steps", "20", "--agents", "3", "--repeats", "1", "--json", "b.json"],
         "b.json"),
    ],
)
def test_the_cli_env_commands_run_without_torch(tmp_path, args, wrote):
    out = _python(CLI_WITHOUT_TORCH, *args, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    if wrote is not None:
        assert (tmp_path / wrote).stat().st_size > 0


@pytest.mark.parametrize(
    "args",
    [
        ["eval", "nav3-fafr", "--agents", "3", "--episodes", "1"],
        ["train", "nav3", "--steps", "10", "--out", "run"],
        ["render", "nav3", "--checkpoint", "nav3-fafr", "--out", "a.gif"],
        ["reproduce", "nav", "--steps", "10", "--out", "sweep"],
    ],
)
def test_learning_commands_without_torch_say_what_to_install(tmp_path, args):
    """The check above can fail (a command that needs torch fails in the same set-up), and
    that command ends with one line naming the extra to install, writing nothing."""
    out = _python(CLI_WITHOUT_TORCH, *args, cwd=tmp_path)
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, out.stderr
    assert "needs the learning side" in lines[0] and "pymunk-fair[train]" in lines[0], lines[0]
    assert list(tmp_path.iterdir()) == []
