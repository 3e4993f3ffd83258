"""The test harness's warm command server (``tests/cli_server.py``): a command that runs out of
time, or whose client goes away, is killed with everything it started, and stopping the
server stops the commands still running."""

from __future__ import annotations

import os
import socket
import textwrap
import time
from pathlib import Path

import pytest
from cli_server import send_request, start_server, stop_server

pytestmark = pytest.mark.skipif(
    not (hasattr(os, "fork") and hasattr(socket, "send_fds")),
    reason="the warm server needs fork and descriptor passing",
)

#: A command that starts a child which would sleep for minutes, records the child's pid, then
#: sleeps itself.
SPAWNER = textwrap.dedent("""
    import subprocess, sys, time
    child = subprocess.Popen(["sleep", "300"])
    with open(sys.argv[1], "w") as f:
        f.write(str(child.pid))
    time.sleep(300)
""")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A killed child not yet reaped by its parent is a zombie: gone for this purpose.
    stat = Path(f"/proc/{pid}/stat")
    return not (stat.exists() and stat.read_text().rsplit(")", 1)[1].split()[0] == "Z")


def _wait_gone(pid: int, seconds: float = 10.0) -> bool:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if not _alive(pid):
            return True
        time.sleep(0.05)
    return False


def _wait_file(path: Path, seconds: float = 20.0) -> int:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if path.is_file() and path.read_text():
            return int(path.read_text())
        time.sleep(0.05)
    raise AssertionError(f"{path} was never written")


@pytest.fixture
def server(tmp_path):
    sock = str(tmp_path / "s")
    proc = start_server(sock, dict(os.environ), tmp_path)
    yield sock, proc
    stop_server(proc)


def _send(sock: str, script: Path, pid_file: Path, timeout: float) -> socket.socket:
    """Start ``script pid_file`` on the server; return the connection (the client's end)."""
    null = os.open(os.devnull, os.O_RDWR)
    try:
        return send_request(sock, {"kind": "python", "argv": [str(script), str(pid_file)],
                                   "cwd": str(script.parent), "env": dict(os.environ),
                                   "timeout": timeout}, (null, null, null))
    finally:
        os.close(null)


@pytest.fixture
def spawner(tmp_path) -> tuple[Path, Path]:
    """The spawning script and the file it writes its child's pid to."""
    script = tmp_path / "spawn.py"
    script.write_text(SPAWNER)
    return script, tmp_path / "child.pid"


def _recv(conn: socket.socket, size: int) -> bytes:
    data = b""
    while len(data) < size:
        chunk = conn.recv(size - len(data))
        if not chunk:
            break
        data += chunk
    return data


def test_a_command_out_of_time_is_killed_with_its_children(server, spawner) -> None:
    sock, _ = server
    script, pid_file = spawner
    conn = _send(sock, script, pid_file, timeout=3)
    with conn:
        command = int.from_bytes(_recv(conn, 4), "big")
        child = _wait_file(pid_file)
        status = int.from_bytes(_recv(conn, 4), "big", signed=True)
    assert status == -9, status  # SIGKILL, at the deadline
    assert not _alive(command)
    assert _wait_gone(child), f"the command's child {child} outlived its timeout"


def test_a_command_whose_client_has_gone_is_killed_with_its_children(server, spawner) -> None:
    sock, _ = server
    script, pid_file = spawner
    conn = _send(sock, script, pid_file, timeout=600)
    command = int.from_bytes(_recv(conn, 4), "big")
    child = _wait_file(pid_file)
    conn.close()  # what a client killed by its caller's timeout leaves behind
    assert _wait_gone(command), "the command outlived its client"
    assert _wait_gone(child), "the command's child outlived the client"


def test_stopping_the_server_stops_its_running_commands(tmp_path, spawner) -> None:
    sock = str(tmp_path / "s")
    proc = start_server(sock, dict(os.environ), tmp_path)
    script, pid_file = spawner
    conn = _send(sock, script, pid_file, timeout=600)
    try:
        command = int.from_bytes(_recv(conn, 4), "big")
        child = _wait_file(pid_file)
        stop_server(proc)
        assert _wait_gone(command) and _wait_gone(child)
    finally:
        conn.close()


def test_a_command_that_ends_in_time_reports_its_status(server, tmp_path) -> None:
    sock, _ = server
    script = tmp_path / "exit.py"
    script.write_text("import sys\nsys.exit(3)\n")
    conn = _send(sock, script, tmp_path / "unused", timeout=60)
    with conn:
        _recv(conn, 4)
        assert int.from_bytes(_recv(conn, 4), "big", signed=True) == 3
