"""``pymunk-fair`` commands for the tests, run in forked children of one warm process.

Starting ``pymunk-fair`` costs about 2 s of CPU in imports (torch above all), and the tests
run it well over a hundred times. :func:`run_cli` sends the command to a server process that
imported ``agents.cli`` once (one per test process, started at the first call): for each
command the server forks a waiter, the waiter forks the child, and the child takes the
caller's working directory, environment and pipes as its stdin, stdout and stderr, sets
``sys.argv = ["pymunk-fair", *args]`` and calls ``agents.cli.main()``, the function the
installed console script calls. The waiter sends the child's pid (so that a timeout can kill
it) and then its exit status, including death by a signal. The result is a
:class:`subprocess.CompletedProcess`, as ``subprocess.run(..., capture_output=True,
text=True)`` gives.

A child is a real process, but it starts from the server's imports, so what a fresh
interpreter reads only at start-up must already be right in the server: environment
variables that modules read when imported (``PYMUNK_FAIR_*``), torch's and glibc's
(``OMP_*``, ``MALLOC_*``, ``PYTHON*``). So there is one server per set of values of these
variables, started with them. Where fork or descriptor passing is missing, or with
``CLI_SERVER=0``, every call runs a fresh ``pymunk-fair``. Tests that need a fresh interpreter on purpose (two processes compared bit
for bit, a process killed with SIGKILL, an interpreter without torch, the console script
itself) keep using ``subprocess`` directly.
"""

from __future__ import annotations

import atexit
import json
import os
import re
import selectors
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping
from pathlib import Path

__all__ = ["SERVER_CODE", "run_cli", "send_request", "start_server", "stop_server"]

#: Environment variables read when a process starts or a module is imported: a call that
#: changes one of them runs a fresh process.
START_UP_VARS = re.compile(r"^(PYMUNK_FAIR_|OMP_|MKL_|MALLOC_|PYTHON|LD_|CUDA|TORCH|NUMBA_)")

SERVER_CODE = r"""
import atexit, json, os, runpy, select, signal, socket, sys, time, traceback
import torch  # the slow imports, done once (torch._dynamo: torch imports it at the first
import torch._dynamo  # optimiser a process makes, about 2 s)
import agents.cli, agents.api, agents.evaluate, agents.train, agents.paper.reproduce
import pymunk_fair

signal.signal(signal.SIGCHLD, signal.SIG_IGN)  # waiters are reaped by the kernel
srv = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
srv.bind(sys.argv[1])
srv.listen(16)
print("ready", flush=True)
while True:
    conn, _ = srv.accept()
    head, fds, _, _ = socket.recv_fds(conn, 8, 3)
    size, data = int.from_bytes(head, "big"), b""
    while len(data) < size:
        data += conn.recv(size - len(data))
    if os.fork() != 0:  # the server: back to accepting
        conn.close()
        for fd in fds:
            os.close(fd)
        continue
    # The waiter: fork the command, report its pid, then its exit status.
    srv.close()
    signal.signal(signal.SIGCHLD, signal.SIG_DFL)
    req = json.loads(data)
    pid = os.fork()
    if pid == 0:
        code = 1
        try:
            # Its own process group: a timeout kills the command and whatever it started.
            os.setpgid(0, 0)
            conn.close()
            for target, fd in enumerate(fds):
                os.dup2(fd, target)
                os.close(fd)
            os.chdir(req["cwd"])
            os.environ.clear()
            os.environ.update(req["env"])
            if req.get("kind", "cli") == "cli":
                sys.argv = ["pymunk-fair", *req["argv"]]
                agents.cli.main()
            else:  # "python": run a script file as __main__
                sys.argv = [req["argv"][0], *req["argv"][1:]]
                sys.path[0] = os.path.dirname(os.path.abspath(req["argv"][0]))
                runpy.run_path(req["argv"][0], run_name="__main__")
            code = 0
        except SystemExit as exc:
            if exc.code is None or isinstance(exc.code, int):
                code = exc.code or 0
            else:
                print(exc.code, file=sys.stderr)
        except BaseException:
            traceback.print_exc()
        finally:
            try:
                atexit._run_exitfuncs()
                sys.stdout.flush()
                sys.stderr.flush()
            finally:
                os._exit(code)
    for fd in fds:
        os.close(fd)
    try:
        os.setpgid(pid, pid)  # the child does it too; whichever runs first, the group exists
    except OSError:
        pass
    conn.sendall(pid.to_bytes(4, "big"))
    # Wait for the command; kill its whole group when the time is up or the client has gone
    # (it sends nothing after the request, so a readable socket means it closed: killed by
    # its own caller's timeout, for instance), so that nothing it started outlives it.
    deadline = time.monotonic() + float(req["timeout"])
    watch = [conn]
    try:
        watch.append(os.pidfd_open(pid))  # readable when the command ends
    except (AttributeError, OSError):
        pass
    while True:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            break
        left = max(0.0, deadline - time.monotonic())
        # Without a pidfd nothing wakes us when the command ends: poll every 50 ms.
        wait = left if len(watch) > 1 else min(left, 0.05)
        ready = select.select(watch, [], [], wait)[0]
        if left <= 0 or conn in ready:
            try:
                os.killpg(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            _, status = os.waitpid(pid, 0)
            break
    conn.sendall(os.waitstatus_to_exitcode(status).to_bytes(4, "big", signed=True))
    conn.close()
    os._exit(0)
"""

_servers: dict[tuple[tuple[str, str], ...], tuple[subprocess.Popen, str]] = {}


def _fresh_command() -> list[str]:
    found = shutil.which("pymunk-fair")
    return [found] if found else [sys.executable, "-m", "agents.cli"]


def _wanted() -> bool:
    return (os.environ.get("CLI_SERVER", "1") != "0" and hasattr(os, "fork")
            and hasattr(socket, "send_fds"))


def start_server(sock: str, env: Mapping[str, str], cwd: str | Path) -> subprocess.Popen:
    """A server (its own session: ``os.killpg`` stops it and every command it runs) listening
    on the Unix socket ``sock``, started with ``env``, once it is ready. A request is 8 bytes
    of length sent with the descriptors of stdin, stdout and stderr, then the JSON
    ``{"kind": "cli" | "python", "argv": [...], "cwd": ..., "env": {...}, "timeout": s}``;
    the reply is the command's pid (4 bytes), then its exit status (4 bytes, signed)."""
    proc = subprocess.Popen([sys.executable, "-c", SERVER_CODE, sock], stdout=subprocess.PIPE,
                            stdin=subprocess.DEVNULL, env=dict(env), cwd=cwd,
                            start_new_session=True)
    line = proc.stdout.readline().strip()
    if line != b"ready":
        proc.kill()
        raise RuntimeError(f"the pymunk-fair test server did not start (it said {line!r})")
    return proc


def stop_server(proc: subprocess.Popen) -> None:
    """Kill a server from :func:`start_server` and every process of its session: its waiters,
    and the commands, which run in process groups of their own (read from ``/proc`` where
    there is one)."""
    victims = {proc.pid}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            # Fields after the command's ")": state, ppid, pgrp, session, ...
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        if int(fields[3]) == proc.pid:
            victims.add(int(fields[2]))
    for group in victims:
        try:
            os.killpg(group, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
    proc.wait()


def _server_for(env: Mapping[str, str]) -> str:
    """The socket of the server started with ``env``'s start-up variables (started now if
    there is none yet, or if it died)."""
    key = tuple(sorted((k, v) for k, v in env.items() if START_UP_VARS.match(k)))
    found = _servers.get(key)
    if found is not None and found[0].poll() is None:
        return found[1]
    folder = tempfile.mkdtemp(prefix="pf-cli-")
    sock = os.path.join(folder, "s")
    proc = start_server(sock, env, folder)
    _servers[key] = (proc, sock)

    def stop() -> None:
        stop_server(proc)
        shutil.rmtree(folder, ignore_errors=True)

    atexit.register(stop)
    return sock


def send_request(sock: str, request: Mapping[str, object],
                 fds: tuple[int, int, int]) -> socket.socket:
    """Send one request (see :func:`start_server`) with ``fds`` as the command's stdin, stdout
    and stderr; returns the connection, on which the pid and then the exit status come. The
    caller still owns (and closes) ``fds``."""
    msg = json.dumps(dict(request)).encode()
    conn = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        conn.connect(sock)
        socket.send_fds(conn, [len(msg).to_bytes(8, "big")], list(fds))
        conn.sendall(msg)
    except BaseException:
        conn.close()
        raise
    return conn


def run_cli(*args: str, cwd: str | Path | None = None, env: Mapping[str, str] | None = None,
            timeout: float = 600) -> subprocess.CompletedProcess:
    """``pymunk-fair *args`` with its output captured as text: ``returncode`` (negative for
    death by a signal), ``stdout``, ``stderr``; :class:`subprocess.TimeoutExpired` after
    ``timeout`` seconds (the command is killed)."""
    env = dict(os.environ if env is None else env)
    argv = [str(a) for a in args]
    if not _wanted():
        return subprocess.run([*_fresh_command(), *argv], capture_output=True, text=True,
                              cwd=cwd, env=env, timeout=timeout, stdin=subprocess.DEVNULL)
    sock = _server_for(env)
    out_r, out_w = os.pipe()
    err_r, err_w = os.pipe()
    null = os.open(os.devnull, os.O_RDONLY)
    try:
        conn = send_request(sock, {"argv": argv, "cwd": os.path.abspath(cwd or os.getcwd()),
                                   "env": env, "timeout": int(timeout) + 5},
                            (null, out_w, err_w))
    finally:
        for fd in (null, out_w, err_w):
            os.close(fd)
    deadline = time.monotonic() + timeout
    reply = b""
    chunks: dict[int, list[bytes]] = {out_r: [], err_r: []}
    sel = selectors.DefaultSelector()
    for fd in (out_r, err_r):
        sel.register(fd, selectors.EVENT_READ)
    sel.register(conn, selectors.EVENT_READ)
    try:
        while sel.get_map():  # until both pipes are at EOF and the status has come
            left = deadline - time.monotonic()
            if left <= 0:
                if len(reply) >= 4:
                    try:
                        os.killpg(int.from_bytes(reply[:4], "big"), signal.SIGKILL)
                    except ProcessLookupError:
                        pass
                raise subprocess.TimeoutExpired(["pymunk-fair", *argv], timeout)
            for key, _ in sel.select(min(left, 1.0)):
                if key.fileobj is conn:
                    data = conn.recv(8 - len(reply))
                    reply += data
                    if not data or len(reply) == 8:
                        sel.unregister(conn)
                    continue
                data = os.read(key.fd, 65536)
                if data:
                    chunks[key.fd].append(data)
                else:
                    sel.unregister(key.fd)
    finally:
        sel.close()
        conn.close()
        os.close(out_r)
        os.close(err_r)
    if len(reply) < 8:
        raise RuntimeError("the pymunk-fair test server went away")
    code = int.from_bytes(reply[4:], "big", signed=True)
    return subprocess.CompletedProcess(
        ["pymunk-fair", *argv], code,
        b"".join(chunks[out_r]).decode(errors="replace"),
        b"".join(chunks[err_r]).decode(errors="replace"))
