"""Shared test set-up: headless SDL so nothing ever opens a window or an audio device; the
shipped nav3 FA+FR checkpoint as a payload (``good``) and a helper that writes a payload."""

import os
from pathlib import Path

import pytest

from agents.shipped import shipped_model

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")

SHIPPED_CHECKPOINT = shipped_model("nav3-fafr")


@pytest.fixture(scope="module")
def good() -> dict:
    """The shipped nav3 FA+FR checkpoint's payload (torch's weights-only loader)."""
    import torch

    return torch.load(SHIPPED_CHECKPOINT, map_location="cpu", weights_only=True)


def save_payload(tmp_path: Path, payload: dict, name: str) -> Path:
    """``payload`` written as a checkpoint file ``tmp_path / name``."""
    import torch

    path = tmp_path / name
    torch.save(payload, path)
    return path


#: Tests that take a minute or more on the 2-core reference machine (``--durations`` of the
#: README's test command). Under pytest-xdist they are collected first, so that a worker
#: starts each of them at once instead of finding one at the end of the queue while the
#: other workers sit idle. A name that no longer matches only loses its place at the front.
SLOW_FIRST = (
    "tests/test_training.py::test_learns_the_trivial_scenario",
    "tests/test_reproduce.py::test_sweep_runs_end_to_end_skips_done_runs_and_resumes",
    "tests/test_ray_reproduce.py::test_a_sweep_on_a_two_node_cluster",
    "tests/test_training.py::test_kill_and_resume",
    "tests/test_reproducibility.py::test_the_default_recipe_is_bit_for_bit_in_two_processes",
    "tests/test_doc_snippets.py::test_snippet[docs/reproduce.md",
    "tests/test_overlap.py::test_an_overlapped_run_trains_reproducibly",
    "tests/test_reproduce.py::test_bad_cli_input_is_one_line",
    "tests/test_doc_snippets.py::test_snippet[docs/performance.md",
    "tests/test_run_lock.py::test_reproduce_locks_its_sweep_and_its_run_folders",
    "tests/test_training.py::test_cli_train_logs_and_side_by_side_eval",
    "tests/test_physics.py::test_no_tunnelling_through_walls_at_full_speed_for_1e5_steps",
    "tests/test_placement_retry.py::test_every_scenario_the_check_accepts_places_in_a_long_run",
)


def _slow_rank(item: pytest.Item) -> int:
    """The place of ``item`` in :data:`SLOW_FIRST`, or one past its end for any other test."""
    return next((i for i, prefix in enumerate(SLOW_FIRST) if item.nodeid.startswith(prefix)),
                len(SLOW_FIRST))


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Under pytest-xdist (``-n``), the slow tests first, longest first; every other test
    keeps its order (the sort is stable). Without xdist the order is left as it is."""
    if config.pluginmanager.hasplugin("xdist") and getattr(config.option, "numprocesses", None):
        items.sort(key=_slow_rank)
