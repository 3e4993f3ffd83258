"""A full disk stops a command with one line naming the file it could not write, and nothing
before it: no traceback from TensorBoard's writer thread, no temporary file named instead of
the real one. The disk is faked: a writer that fails with ENOSPC."""

from __future__ import annotations

import errno
import json
import os
import sys

import pytest

from agents.files import write_json

ENOSPC = OSError(errno.ENOSPC, "No space left on device")


class _FullFile:
    """A file object whose writes fail as on a full disk (no file name in the error)."""

    def __init__(self, fh):
        self._fh = fh

    def write(self, data):
        raise OSError(errno.ENOSPC, "No space left on device")

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._fh.close()


def test_write_json_names_the_file_it_could_not_write(tmp_path, monkeypatch):
    target = tmp_path / "result.json"
    write_json(target, {"old": True})
    real = os.fdopen
    monkeypatch.setattr(os, "fdopen", lambda fd, *a, **k: _FullFile(real(fd, *a, **k)))
    with pytest.raises(OSError) as err:
        write_json(target, {"old": False})
    assert err.value.errno == errno.ENOSPC and err.value.filename == str(target)
    assert json.loads(target.read_text()) == {"old": True}
    assert [p.name for p in tmp_path.iterdir()] == ["result.json"]


#: The CLI with a disk that fills after the event file's header (TensorBoard's first write):
#: every later write of TensorBoard's writer thread fails with ENOSPC.
FULL_UNDER_TENSORBOARD = """
import errno, sys
from tensorboard.summary.writer import record_writer
real, calls = record_writer.RecordWriter.write, []
def write(self, data):
    calls.append(1)
    if len(calls) > 1:
        raise OSError(errno.ENOSPC, "No space left on device")
    return real(self, data)
record_writer.RecordWriter.write = write
from agents.cli import main
sys.argv[0] = "pymunk-fair"
main()
"""


def test_a_full_disk_under_tensorboard_is_one_line_naming_the_event_file(tmp_path):
    import subprocess

    out = tmp_path / "run"
    res = subprocess.run(
        [sys.executable, "-c", FULL_UNDER_TENSORBOARD, "train", "nav2-open", "--out", str(out),
         "--steps", "300", "--set", "train.num_envs=4", "--set", "train.eval_every=0"],
        capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert res.returncode == 2, res.stderr
    err = res.stderr
    assert "Traceback" not in err and "Exception in thread" not in err, err
    (event_file,) = (out / "tb").glob("events.out.tfevents.*")
    line = (f"pymunk-fair: cannot write {event_file}: No space left on device; files written "
            "before are kept")
    # The steps line comes first (training had started), then ours, and nothing else.
    assert [ln for ln in err.splitlines() if ln.strip()] == [
        "300 steps will run (3 updates of 100)", line], err


def test_only_tensorboard_writer_errors_are_left_unprinted(monkeypatch):
    import threading
    from types import SimpleNamespace

    from agents.train import _quiet_tensorboard_threads

    seen = []
    monkeypatch.setattr(threading, "excepthook", seen.append)
    _quiet_tensorboard_threads()

    class _AsyncWriterThread(threading.Thread):  # TensorBoard's writer thread, by name
        pass

    writer, other = _AsyncWriterThread(), threading.Thread()
    threading.excepthook(SimpleNamespace(thread=writer, exc_value=OSError(errno.ENOSPC, "x")))
    assert seen == []  # the trainer gets it from the writer's next call instead
    bug = SimpleNamespace(thread=writer, exc_value=ValueError("a bug"))
    threading.excepthook(bug)
    disk = SimpleNamespace(thread=other, exc_value=OSError(errno.ENOSPC, "x"))
    threading.excepthook(disk)
    assert seen == [bug, disk]
