"""The trained models shipped with the package, and how a checkpoint argument finds its file.

The models are package data (``agents/models/*.pt``; the repository's ``models/`` is a link to
that folder), so an installed package finds them from any working directory:
``pymunk-fair eval nav3-fafr`` means the shipped ``nav3-fafr.pt``.

This module needs no torch: it only finds files.
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

__all__ = ["SHIPPED_MODELS", "resolve_checkpoint", "shipped_model", "shipped_model_names"]

#: The folder of the shipped models (``agents/models`` inside the installed package).
SHIPPED_MODELS: Path = Path(str(files("agents") / "models"))


def shipped_model_names() -> list[str]:
    """The names of the shipped models (file stems such as ``nav3-fafr``), sorted."""
    return sorted(p.stem for p in SHIPPED_MODELS.glob("*.pt"))


def shipped_model(name: str) -> Path:
    """The file of the shipped model ``name`` (``nav3-fafr`` or ``nav3-fafr.pt``).

    Raises
    ------
    FileNotFoundError
        One line naming ``name`` and listing the shipped models.
    """
    stem = name.removesuffix(".pt")
    path = SHIPPED_MODELS / f"{stem}.pt"
    # A name, not a path: "../x" or "a/b" must not reach outside the models folder.
    if stem and "/" not in stem and "\\" not in stem and stem not in (".", "..") \
            and path.is_file():
        return path
    raise FileNotFoundError(
        f"{name}: not a shipped model; shipped: {', '.join(shipped_model_names()) or 'none'}")


def resolve_checkpoint(path_or_name: str | Path) -> Path:
    """The checkpoint file or run folder that ``path_or_name`` means.

    An existing file or folder wins (relative to the working directory); otherwise a shipped
    model's name (``nav3-fafr``, with or without ``.pt``) gives its file.

    Raises
    ------
    FileNotFoundError
        One line: ``X: no such checkpoint file or run folder, nor a shipped model name
        (shipped: ...)``.
    """
    path = Path(path_or_name)
    if path.exists():
        return path
    try:
        return shipped_model(str(path_or_name))
    except FileNotFoundError:
        raise FileNotFoundError(
            f"{path}: no such checkpoint file or run folder, nor a shipped model name "
            f"(shipped: {', '.join(shipped_model_names()) or 'none'})") from None
