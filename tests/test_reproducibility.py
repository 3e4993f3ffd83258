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


def _start(out, *extra: str) -> subprocess.Popen:
    """``pymunk-fair train nav3``: one update of the default recipe (128 envs x 25 steps), no
    evaluations, in a process of its own."""
    cmd = [CLI] if CLI else [sys.executable, "-m", "agents.cli"]
    return subprocess.Popen([*cmd, "train", "nav3", "--steps", "3200", "--out", str(out),
                             "--set", "train.eval_every=0", *extra], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, env=ENV)


def _weights(run: subprocess.Popen, out) -> dict:
    _, err = run.communicate(timeout=600)
    assert run.returncode == 0, err[-2000:]
    return load_checkpoint(out)["model"]


def test_the_default_recipe_is_bit_for_bit_in_two_processes(tmp_path):
    # The two processes run at the same time (half the wall time of one after the other), so
    # they also share the cores, as two runs of a user's often do.
    runs = [(_start(tmp_path / name), tmp_path / name) for name in ("a", "b")]
    try:
        a, b = (_weights(run, out) for run, out in runs)
    finally:
        for run, _ in runs:
            if run.poll() is None:  # the other one failed: do not leave this one running
                run.kill()
                run.wait()
    assert a.keys() == b.keys() and len(a) > 10
    assert all(torch.equal(a[k], b[k]) for k in a)
    # (tests/test_training.py checks in one process that another seed gives other weights.)
