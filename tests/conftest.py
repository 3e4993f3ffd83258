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
