"""Files of a run written atomically (temporary file + rename), without importing torch."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

__all__ = ["FolderBusy", "folder_lock", "named_os_error", "write_json"]


def write_json(path: Path, data: Any, indent: int = 2) -> None:
    """Write ``data`` as JSON to ``path`` atomically: readers see the old file or the new one,
    never a torn one. An OSError (a full disk) leaves the old file and no temporary file."""
    path = Path(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".tmp-{path.name}-", dir=path.parent)
    except OSError as exc:
        raise named_os_error(exc, path) from None
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(json.dumps(data, indent=indent))
        os.replace(tmp, path)
    except OSError as exc:  # named as the file it was writing, not the temporary one
        Path(tmp).unlink(missing_ok=True)
        raise OSError(exc.errno, exc.strerror or str(exc), str(path)) from None
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def named_os_error(exc: OSError, path: Path | str) -> OSError:
    """``exc`` naming ``path`` as the file it could not write (a write to an open file, as on
    a full disk, raises an OSError that names no file)."""
    if exc.filename:
        return exc
    return OSError(exc.errno, exc.strerror or str(exc), str(path))


class FolderBusy(RuntimeError):
    """Another live process holds the folder's lock (one-line message naming the folder)."""


#: The lock file of a run folder (or a sweep folder).
LOCK_NAME = ".lock"

#: Folders this process holds, with how many times: taking a lock the process already holds
#: nests (the CLI and the trainer it calls both take it).
_HELD: dict[Path, list] = {}


def _alive(pid: int) -> bool:
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process: alive
        return True
    return True


def _holder(path: Path) -> str:
    """What the lock file says of its holder: 'pid N, COMMAND' or 'another process'."""
    try:
        pid, _, what = path.read_text(encoding="utf-8").strip().partition(" ")
        return f"pid {int(pid)}" + (f", {what}" if what else "")
    except (OSError, ValueError):
        return "another process"


@contextmanager
def folder_lock(folder: Path, what: str = "a training") -> Iterator[Path]:
    """Hold ``folder``'s lock (``FOLDER/.lock``, created with the folder if needed) while the
    block runs, so that one process at a time writes a run folder.

    The lock is an OS lock on the open file (``flock``): it goes away with its process however
    that process ends, so a lock file left by a killed run is simply taken over; the file is
    removed when the block ends. A live holder
    makes this raise :class:`FolderBusy` naming it. ``what`` is written into the lock file
    (``pid WHAT``) for that message. The same process may take a lock it holds (it nests).
    A folder this call created is removed again if the block leaves it empty.
    """
    folder = Path(folder)
    key = folder.resolve()
    if key in _HELD:
        _HELD[key][1] += 1
        try:
            yield folder
        finally:
            _HELD[key][1] -= 1
        return
    created = not folder.exists()
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / LOCK_NAME
    fh = _acquire(path, what)
    _HELD[key] = [fh, 1]
    try:
        yield folder
    finally:
        del _HELD[key]
        # Removed while still locked: a process that opened the old file and locks it after
        # this sees it is no longer the file at that path and tries again (see _acquire).
        path.unlink(missing_ok=True)
        fh.close()  # releases the OS lock
        if created:
            try:
                folder.rmdir()  # only if nothing else was written
            except OSError:
                pass


def _busy(path: Path) -> str:
    return (f"{path.parent}: in use by another process ({_holder(path)}); wait for it to "
            "end or use another folder")


def _acquire(path: Path, what: str):
    """The open, locked lock file ``path`` with this process written into it."""
    try:
        import fcntl
    except ImportError:  # no flock (Windows): a pid file, taken over when its pid is dead
        fcntl = None
    while True:
        fh = open(path, "a+", encoding="utf-8")  # noqa: SIM115 - held while the lock is
        if fcntl is not None:
            try:
                fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                fh.close()
                raise FolderBusy(_busy(path)) from None
            try:  # the file may have been removed and made again while we waited for it
                same = os.stat(path).st_ino == os.fstat(fh.fileno()).st_ino
            except FileNotFoundError:
                same = False
            if not same:
                fh.close()
                continue
        else:
            fh.seek(0)
            pid, _, _ = fh.read().strip().partition(" ")
            if pid.isdigit() and int(pid) != os.getpid() and _alive(int(pid)):
                fh.close()
                raise FolderBusy(_busy(path))
        fh.seek(0)
        fh.truncate()
        fh.write(f"{os.getpid()} {what}\n")
        fh.flush()
        return fh
