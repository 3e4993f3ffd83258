"""What is reproducible where: on one machine, `pymunk-fair train nav3` (the default recipe)
gives the same weights bit for bit in two separate processes.
(On another machine the weights may differ from the first update on: torch picks its CPU
kernels by the processor's instruction set, and they round differently. See the README.)"""

import os
import shutil
import subprocess
import sys

import torch

from agents.checkpoint import load_checkpoint

CLI = shutil.which("pymunk-fair")
ENV = {**os.environ, "MALLOC_MMAP_THRESHOLD_": "1000000000",
       "MALLOC_TRIM_THRESHOLD_": "1000000000"}


def _train(out, *extra: str) -> dict:
    cmd = [CLI] if CLI else [sys.executable, "-m", "agents.cli"]
    # One update of the default nav3 recipe (128 envs x 25 steps), no evaluations.
    res = subprocess.run([*cmd, "train", "nav3", "--steps", "3200", "--out", str(out), "--set",
                          "train.eval_every=0", *extra], capture_output=True, text=True,
                         timeout=600, env=ENV)
    assert res.returncode == 0, res.stderr[-2000:]
    return load_checkpoint(out)["model"]


def test_the_default_recipe_is_bit_for_bit_in_two_processes(tmp_path):
    a = _train(tmp_path / "a")
    b = _train(tmp_path / "b")
    assert a.keys() == b.keys() and len(a) > 10
    assert all(torch.equal(a[k], b[k]) for k in a)
    # (tests/test_training.py checks in one process that another seed gives other weights.)
