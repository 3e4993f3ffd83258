"""The trainers' error: training cannot start or go on (one-line message)."""

from __future__ import annotations

__all__ = ["TrainingError"]


class TrainingError(RuntimeError):
    """Training cannot go on (non-finite loss, incompatible resume, a train block that cannot
    run on this machine); one-line message."""
