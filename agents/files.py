"""Files of a run written atomically (temporary file + rename), without importing torch."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

__all__ = ["write_json"]


def write_json(path: Path, data: Any, indent: int = 2) -> None:
    """Write ``data`` as JSON to ``path`` atomically: readers see the old file or the new one,
    never a torn one. An OSError (a full disk) leaves the old file and no temporary file."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".tmp-{path.name}-", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(json.dumps(data, indent=indent))
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
