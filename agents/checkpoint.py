"""Checkpoints: weights, optimiser, value normaliser, RNG states, counters and the resolved
config, written atomically (temporary file + rename) so a kill never leaves a torn file."""

from __future__ import annotations

import os
import pickle
import tempfile
from pathlib import Path
from typing import Any

import torch

__all__ = ["CheckpointError", "FORMAT_VERSION", "latest_checkpoint", "load_checkpoint",
           "save_checkpoint"]

#: Bumped whenever the layout of a checkpoint changes incompatibly.
FORMAT_VERSION = 1
_REQUIRED = ("format_version", "model", "network", "scenario", "train", "counters")


class CheckpointError(ValueError):
    """A missing, truncated or incompatible checkpoint (one-line message naming the file)."""


def save_checkpoint(path: Path, payload: dict[str, Any], keep: int | None = None) -> Path:
    """Write ``payload`` to ``path`` atomically; with ``keep``, delete older ``ckpt-*.pt``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {"format_version": FORMAT_VERSION, **payload}
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".pt", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            torch.save(payload, fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    if keep is not None:
        old = sorted(path.parent.glob("ckpt-*.pt"))
        for stale in old[:-keep]:
            stale.unlink(missing_ok=True)
    return path


def latest_checkpoint(folder: Path) -> Path | None:
    """The newest ``ckpt-*.pt`` in ``folder`` (names sort by update count), or None."""
    found = sorted(Path(folder).glob("ckpt-*.pt"))
    return found[-1] if found else None


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Load and check a checkpoint; a directory means its newest checkpoint.

    Raises
    ------
    CheckpointError
        ``FILE: no such checkpoint`` / ``is truncated or not a checkpoint`` /
        ``format version X, expected Y`` / ``missing field F``.
    """
    path = Path(path)
    if path.is_dir():
        newest = latest_checkpoint(path)
        if newest is None:
            raise CheckpointError(f"{path}: no ckpt-*.pt checkpoint in this folder")
        path = newest
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint")
    try:
        # A checkpoint is a file from a stranger: torch's safe loader rebuilds tensors and
        # plain containers only and refuses anything that would run code when unpickled.
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        what = str(exc).split("Unsupported global: ")[-1].split(" was not")[0].strip()
        what = what.splitlines()[0][:120] if what else "a non-tensor object"
        raise CheckpointError(
            f"{path}: refused: it holds {what}, not only tensors and plain data "
            "(loading it could run code)") from None
    except Exception as exc:  # noqa: BLE001 - any other failure means a broken file
        reason = str(exc).splitlines()[0].split(". ")[0] if str(exc) else type(exc).__name__
        raise CheckpointError(f"{path}: is truncated or not a checkpoint ({reason})") from None
    if not isinstance(payload, dict):
        raise CheckpointError(f"{path}: is not a pymunk-fair checkpoint")
    version = payload.get("format_version")
    if version != FORMAT_VERSION:
        raise CheckpointError(f"{path}: format version {version}, expected {FORMAT_VERSION}")
    for key in _REQUIRED:
        if key not in payload:
            raise CheckpointError(f"{path}: missing field {key!r}")
    payload["path"] = str(path)
    return payload
