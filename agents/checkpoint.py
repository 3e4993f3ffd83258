"""Checkpoints: weights, optimiser, value normaliser, RNG states, counters and the resolved
config, written atomically (temporary file + rename) so a kill or a full disk never leaves a
torn file; :func:`write_json` does the same for the JSON files of a run."""

from __future__ import annotations

import os
import pickle
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import torch

from .files import write_json

__all__ = ["CheckpointError", "FORMAT_VERSION", "checkpoint_scenario",
           "latest_checkpoint", "load_checkpoint", "restoring",
           "save_checkpoint", "write_json"]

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
    except (OSError, RuntimeError) as exc:  # a full disk: torch reports it as RuntimeError
        Path(tmp).unlink(missing_ok=True)
        reason = getattr(exc, "strerror", None) or (str(exc).splitlines() or [""])[0][:120]
        raise CheckpointError(f"{path}: could not write the checkpoint ({reason}); the "
                              "checkpoints written before are kept") from None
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
    _check_fields(payload, path)
    payload["path"] = str(path)
    return payload


def _field_error(path: Path, field: str, expected: str, value: Any) -> CheckpointError:
    got = type(value).__name__
    return CheckpointError(f"{path}: field {field!r} is a {got}; expected {expected}")


def _check_fields(payload: dict[str, Any], path: Path) -> None:
    """The types every reader of a checkpoint relies on (a hand-edited or foreign file gets
    one line naming the field, not a KeyError deep inside the trainer)."""
    for key in ("network", "scenario", "train", "counters"):
        if not isinstance(payload[key], dict):
            raise _field_error(path, key, "a mapping", payload[key])
    model = payload["model"]
    if not isinstance(model, dict) or not all(
            isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in model.items()):
        raise CheckpointError(f"{path}: field 'model' is not a mapping of names to tensors")
    counters = payload["counters"]
    for key in ("updates", "env_steps"):
        value = counters.get(key)
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise CheckpointError(
                f"{path}: field 'counters.{key}' is {str(value)[:40]!r}; expected a count >= 0")
    history = payload.get("history", [])
    if not isinstance(history, list) or not all(isinstance(h, dict) for h in history):
        raise CheckpointError(f"{path}: field 'history' is not a list of evaluation records")


@contextmanager
def restoring(payload: dict[str, Any], field: str) -> Iterator[None]:
    """Around the code that restores ``payload[field]`` into live objects (``load_state_dict``
    and the like): any failure there becomes one CheckpointError line naming the field."""
    try:
        yield
    except (KeyError, TypeError, ValueError, RuntimeError, IndexError, AttributeError) as exc:
        first = (str(exc).splitlines() or [""])[0][:160] or type(exc).__name__
        path = payload.get("path", "checkpoint")
        raise CheckpointError(f"{path}: field {field!r} cannot be restored ({first})") from None


def checkpoint_scenario(payload: dict[str, Any]) -> Any:
    """The scenario recorded in a checkpoint, validated (CheckpointError when it is not a
    valid scenario, naming the field)."""
    from pymunk_fair.scenario import ScenarioError, scenario_from_data

    path = payload.get("path", "checkpoint")
    try:
        return scenario_from_data(payload["scenario"], f"{path}: recorded scenario")
    except ScenarioError as exc:
        raise CheckpointError(str(exc)) from None
