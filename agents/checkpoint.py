"""Checkpoints: weights, optimiser, value normaliser, RNG states, counters and the resolved
config, written atomically (temporary file + rename) so a kill or a full disk never leaves a
torn file (:func:`agents.files.write_json` does the same for the JSON files of a run)."""

from __future__ import annotations

import os
import pickle
import re
import tempfile
import warnings
import zipfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import torch

from .shipped import resolve_checkpoint

__all__ = ["CheckpointError", "FORMAT_VERSION", "average_checkpoints", "averaged_checkpoints",
           "checkpoint_scenario", "final_model", "latest_checkpoint", "load_checkpoint",
           "restoring", "save_checkpoint", "write_average"]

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
        for stale in _checkpoints(path.parent)[:-keep]:
            stale.unlink(missing_ok=True)
    return path


def _checkpoints(folder: Path) -> list[Path]:
    """The ``ckpt-*.pt`` of ``folder``, oldest first (names sort by update count)."""
    return sorted(Path(folder).glob("ckpt-*.pt"))


def latest_checkpoint(folder: Path) -> Path | None:
    """The newest ``ckpt-*.pt`` in ``folder``, or None."""
    found = _checkpoints(folder)
    return found[-1] if found else None


def _average_name(checkpoint: Path) -> str:
    """``ckpt-0000375.pt`` -> ``average-0000375.pt``: the averaged model ending at it."""
    return "average-" + checkpoint.name.removeprefix("ckpt-")


def final_model(folder: Path) -> Path | None:
    """A run folder's final model: ``average-N.pt`` when the run averaged its last checkpoints
    (``train.average_last``) and N is its newest checkpoint's update count, else the newest
    ``ckpt-*.pt`` (an average older than the newest checkpoint is stale: a resumed run that
    has not finished yet). None when the folder holds no checkpoint."""
    newest = latest_checkpoint(folder)
    if newest is None:
        return None
    average = newest.with_name(_average_name(newest))
    return average if average.is_file() else newest


def average_checkpoints(paths: list[str | Path]) -> dict[str, Any]:
    """The mean of the weights of the checkpoints ``paths``, as a policy payload (for
    :func:`save_checkpoint`): the weights averaged element-wise in float64 in the order given
    and stored as float32, every other field from the last of ``paths`` except the optimiser
    and RNG states (an average is a model to deploy, not a state to resume), and
    ``averaged_from``: each checkpoint's file name and update count.

    Raises CheckpointError (one line naming the file) when a file is no checkpoint, or when
    its algorithm, network or scenario differs from the first's, or its weights' names or
    shapes do (weights of different networks have no meaningful mean)."""
    if not paths:
        raise CheckpointError("average: no checkpoints given")
    loaded = [load_checkpoint(p) for p in paths]
    first = loaded[0]
    for ckpt in loaded[1:]:
        for field in ("algorithm", "network", "scenario"):
            if ckpt.get(field) != first.get(field):
                raise CheckpointError(f"{ckpt['path']}: its {field} differs from "
                                      f"{first['path']}'s; only checkpoints of one network "
                                      "and scenario can be averaged")
        shapes = {name: tuple(t.shape) for name, t in ckpt["model"].items()}
        if shapes != {name: tuple(t.shape) for name, t in first["model"].items()}:
            raise CheckpointError(f"{ckpt['path']}: its weights differ in names or shapes "
                                  f"from {first['path']}'s")
    last = loaded[-1]
    model = {}
    for name in first["model"]:
        total = torch.zeros_like(first["model"][name], dtype=torch.float64)
        for ckpt in loaded:
            total += ckpt["model"][name].double()
        model[name] = (total / len(loaded)).float()
    payload = {k: v for k, v in last.items()
               if k not in ("format_version", "path", "model", "optimizer", "torch_rng")}
    payload["model"] = model
    payload["averaged_from"] = [{"checkpoint": Path(c["path"]).name,
                                 "updates": c["counters"]["updates"]} for c in loaded]
    return payload


def _update_of(checkpoint: Path) -> int:
    """The update count in a checkpoint's name (``ckpt-0000375.pt`` -> 375)."""
    digits = checkpoint.stem.removeprefix("ckpt-")
    return int(digits) if digits.isdigit() else -1


def averaged_checkpoints(folder: Path, last: int) -> list[Path]:
    """The checkpoints :func:`write_average` averages: the ``last`` newest ``ckpt-*.pt`` of
    ``folder``, less those written in the first half of the run's updates (those of an early
    stage of learning, which a short run's last K would reach); the newest always."""
    found = _checkpoints(folder)
    if not found:
        return []
    half = _update_of(found[-1]) / 2
    return [c for c in found[-last:-1] if _update_of(c) > half] + [found[-1]]


def write_average(folder: Path, last: int, out: Path | None = None) -> Path:
    """Average the checkpoints :func:`averaged_checkpoints` picks in run folder ``folder``
    into ``out``, by default the folder's ``average-N.pt`` (N the newest's update count; older
    averages of the folder are then deleted). Returns the file written; CheckpointError when
    the folder has no checkpoint."""
    folder = Path(folder)
    chosen = averaged_checkpoints(folder, last)
    if not chosen:
        raise CheckpointError(f"{folder}: no ckpt-*.pt checkpoint in this folder to average")
    if out is not None:
        return save_checkpoint(out, average_checkpoints(chosen))
    out = folder / _average_name(chosen[-1])
    save_checkpoint(out, average_checkpoints(chosen))
    for stale in folder.glob("average-*.pt"):
        if stale != out:
            stale.unlink(missing_ok=True)
    return out


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Load and check a checkpoint; a directory means its final model (:func:`final_model`: the
    average of its last checkpoints where the run wrote one, else its newest checkpoint), and a
    name that is no file or folder a shipped model's (``nav3-fafr``, see :mod:`agents.shipped`).

    Raises
    ------
    CheckpointError
        ``FILE: no such checkpoint file or run folder, nor a shipped model name (shipped:
        ...)`` / ``is not a checkpoint`` / ``is truncated or not a
        checkpoint`` / ``refused: it holds the Python object X`` / ``format version X,
        expected 1`` / ``missing field F`` / a field or weight of the wrong type, dtype or
        value; always one line naming the file.
    """
    try:
        path = resolve_checkpoint(path)
    except FileNotFoundError as exc:
        raise CheckpointError(str(exc)) from None
    if path.is_dir():
        newest = final_model(path)
        if newest is None:
            raise CheckpointError(f"{path}: no ckpt-*.pt checkpoint in this folder")
        path = newest
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint")
    payload = _read(path)
    if not isinstance(payload, dict):
        raise CheckpointError(f"{path}: is not a pymunk-fair checkpoint (it holds a "
                              f"{type(payload).__name__}, not a mapping of fields)")
    if "format_version" not in payload:
        raise CheckpointError(f"{path}: is not a pymunk-fair checkpoint (no format_version field)")
    version = payload["format_version"]
    if type(version) is not int or version != FORMAT_VERSION:
        shown = repr(version)[:40] if type(version) is not int else str(version)
        kind = "" if type(version) is int else f" (a {type(version).__name__})"
        raise CheckpointError(
            f"{path}: format version {shown}{kind}, expected the integer {FORMAT_VERSION}")
    for key in _REQUIRED:
        if key not in payload:
            raise CheckpointError(f"{path}: missing field {key!r}")
    _check_fields(payload, path)
    payload["path"] = str(path)
    return payload


#: What every torch.save file starts with: the zip archive torch writes since 1.6. Anything
#: else is refused before torch reads it (the legacy format is a bare pickle stream).
_ZIP_MAGIC = b"PK\x03\x04"


def _read(path: Path) -> Any:
    """The payload of a torch file, read by torch's safe loader only; CheckpointError (one
    line) for anything that is not a readable torch file of tensors and plain data."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(4)
    except OSError as exc:
        raise CheckpointError(f"{path}: cannot be read ({exc.strerror})") from None
    if head != _ZIP_MAGIC:
        what = "it is empty" if not head else "not a file written by torch.save"
        raise CheckpointError(f"{path}: is not a checkpoint ({what})")
    try:
        zipfile.ZipFile(path).close()  # the archive's directory only: cut-short files end here
    except (zipfile.BadZipFile, OSError, ValueError):
        raise CheckpointError(f"{path}: is truncated or not a checkpoint (its zip archive is "
                              "incomplete or damaged)") from None
    try:
        # A checkpoint is a file from a stranger: torch's safe loader rebuilds tensors and
        # plain containers only and refuses anything that would run code when unpickled.
        # Its warnings (pickle protocols and the like) would print before our one line.
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        raise CheckpointError(f"{path}: {_refusal(str(exc))}") from None
    except Exception as exc:  # noqa: BLE001 - any other failure means a broken file
        raise CheckpointError(f"{path}: is truncated or not a checkpoint ({_short(exc)})") from None


def _refusal(text: str) -> str:
    """torch's multi-paragraph refusal of an unpickling as one clause of our own."""
    found = re.search(r"(?:[Uu]nsupported global|GLOBAL) ([\w.]+)", text)
    if found:
        return (f"refused: it holds the Python object {found.group(1)}, not only tensors and "
                "plain data (loading it could run code)")
    return "is truncated or not a checkpoint (data torch's safe loader cannot read)"


def _short(exc: BaseException) -> str:
    """An exception as a short clause: its first line, without torch's C++ source markers."""
    text = re.sub(r"\[enforce fail at [^\]]*\]\s*\.?\s*", "", str(exc)).strip()
    first = (text.splitlines() or [""])[0][:120].rstrip(". ")
    if isinstance(exc, (KeyError, EOFError)) or not first:
        return f"{type(exc).__name__}: {first}" if first else type(exc).__name__
    return first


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
    for name, tensor in model.items():
        _check_weight(path, name, tensor)
    counters = payload["counters"]
    for key in ("updates", "env_steps"):
        value = counters.get(key)
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise CheckpointError(
                f"{path}: field 'counters.{key}' is {str(value)[:40]!r}; expected a count >= 0")
    history = payload.get("history", [])
    if not isinstance(history, list) or not all(isinstance(h, dict) for h in history):
        raise CheckpointError(f"{path}: field 'history' is not a list of evaluation records")


def _check_weight(path: Path, name: str, tensor: torch.Tensor) -> None:
    """A weight as every trainer here writes it: a dense float32 tensor of finite values."""
    where = f"{path}: weight {name[:80]!r}"
    if tensor.layout != torch.strided or tensor.is_quantized:
        raise CheckpointError(f"{where} is a {tensor.layout} tensor; expected a dense one")
    if tensor.dtype != torch.float32:
        raise CheckpointError(f"{where} has dtype {str(tensor.dtype).removeprefix('torch.')}; "
                              "expected float32")
    if tensor.numel() and not bool(torch.isfinite(tensor).all()):
        bad = tensor[~torch.isfinite(tensor)].flatten()[0].item()
        raise CheckpointError(f"{where} holds a non-finite value ({bad}); expected finite "
                              "weights")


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
