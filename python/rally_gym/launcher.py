"""Starts `rally game` servers for you:

    with GameServers(2, track="coast") as servers:
        env = RallyEnv(servers.addresses[0])

The binary is, in this order: the `rally_bin` argument, $RALLY_BIN, `rally` on PATH, or
target/release/rally or target/debug/rally (the newer of the two) of a rally checkout found
from the current directory upwards.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import tempfile
import time
import weakref
from pathlib import Path
from typing import List, Optional, Sequence

from .errors import RallyError


class LauncherError(RallyError):
    """A rally game server could not be found or started."""


def _repo_binaries(start: Path) -> List[Path]:
    """target/{release,debug}/rally of the first rally checkout at or above `start`."""
    for folder in [start, *start.parents]:
        if (folder / "Cargo.toml").is_file() and (folder / "game-bridge").is_dir():
            found = [folder / "target" / kind / "rally" for kind in ("release", "debug")]
            return [p for p in found if p.is_file() and os.access(p, os.X_OK)]
    return []


def find_rally_binary(rally_bin: Optional[str] = None) -> str:
    """The `rally` executable to run (see the module documentation for the search order);
    LauncherError naming every place looked at when there is none."""
    looked = []
    if rally_bin:
        path = Path(rally_bin)
        if path.is_file() and os.access(path, os.X_OK):
            return str(path)
        raise LauncherError(f"the rally binary {rally_bin} (rally_bin argument) is not an executable file")
    env = os.environ.get("RALLY_BIN")
    if env:
        path = Path(env)
        if path.is_file() and os.access(path, os.X_OK):
            return str(path)
        raise LauncherError(f"$RALLY_BIN={env} is not an executable file")
    looked.append("$RALLY_BIN (unset)")
    on_path = shutil.which("rally")
    if on_path:
        return on_path
    looked.append("`rally` on PATH")
    here = Path(__file__).resolve().parent
    candidates = _repo_binaries(Path.cwd()) or _repo_binaries(here)
    if candidates:
        return str(max(candidates, key=lambda p: p.stat().st_mtime))
    looked.append("target/release/rally and target/debug/rally of a rally checkout above the current directory")
    raise LauncherError(
        "no rally binary found; looked at " + ", ".join(looked) + ". Build it with "
        "`cargo build -p rally` (or `make build`) in the rally repository, or pass rally_bin= "
        "or set RALLY_BIN"
    )


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port free on `host` right now (the OS's pick)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        return sock.getsockname()[1]


def _tail(path: Path, lines: int = 20) -> str:
    try:
        text = path.read_text(errors="replace")
    except OSError:
        return "(no log)"
    tail = text.strip().splitlines()[-lines:]
    return "\n".join(tail) if tail else "(nothing on stderr)"


def _stop(processes: Sequence[subprocess.Popen], grace_s: float) -> None:
    for proc in processes:
        if proc.poll() is None:
            try:
                proc.send_signal(signal.SIGTERM)
            except OSError:
                pass
    deadline = time.monotonic() + grace_s
    for proc in processes:
        try:
            proc.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


class GameServers:
    """`n` `rally game --listen HOST:PORT` processes, each on a free port, ready (accepting
    connections) once constructed or entered; stopped (SIGTERM, then kill after `grace_s`)
    by `close()` or on leaving the `with` block, and at the latest when this object is
    garbage-collected or the interpreter exits.

    `track`: each server's default stage; `extra_args`: more `rally game` flags (e.g.
    ["--max-connections", "32"]); `startup_timeout_s`: how long each may take to accept."""

    def __init__(
        self,
        n: int = 1,
        *,
        track: str = "coast",
        rally_bin: Optional[str] = None,
        host: str = "127.0.0.1",
        extra_args: Sequence[str] = (),
        startup_timeout_s: float = 60.0,
        grace_s: float = 5.0,
    ):
        if n < 1:
            raise ValueError(f"GameServers needs at least one server, got {n}")
        self.binary = find_rally_binary(rally_bin)
        self.track = track
        self.host = host
        self.addresses: List[str] = []
        self.processes: List[subprocess.Popen] = []
        self._logs = tempfile.TemporaryDirectory(prefix="rally-game-")
        self.log_paths: List[Path] = []
        self._finalizer = weakref.finalize(self, _stop, self.processes, grace_s)
        self._grace_s = grace_s
        try:
            for i in range(n):
                self._start_one(i, list(extra_args))
            for i in range(n):
                self._wait_ready(i, startup_timeout_s)
        except BaseException:
            self.close()
            raise

    def _start_one(self, i: int, extra_args: List[str]) -> None:
        port = free_port(self.host)
        log = Path(self._logs.name) / f"game-{i}.log"
        command = [self.binary, "game", "--listen", f"{self.host}:{port}", "--track", self.track, *extra_args]
        with open(log, "wb") as out:
            try:
                proc = subprocess.Popen(
                    command, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT
                )
            except OSError as err:
                raise LauncherError(f"cannot run {' '.join(command)}: {err}") from err
        self.processes.append(proc)
        self.log_paths.append(log)
        self.addresses.append(f"{self.host}:{port}")

    def _wait_ready(self, i: int, timeout_s: float) -> None:
        proc, address, log = self.processes[i], self.addresses[i], self.log_paths[i]
        host, port = address.rsplit(":", 1)
        deadline = time.monotonic() + timeout_s
        while True:
            status = proc.poll()
            if status is not None:
                raise LauncherError(
                    f"the game server `{' '.join(map(str, proc.args))}` exited with status "
                    f"{status} at start; its output ends:\n{_tail(log)}"
                )
            try:
                with socket.create_connection((host, int(port)), timeout=0.5):
                    return
            except OSError:
                pass
            if time.monotonic() > deadline:
                raise LauncherError(
                    f"the game server at {address} did not accept connections within "
                    f"{timeout_s} s; its output ends:\n{_tail(log)}"
                )
            time.sleep(0.05)

    def log_tail(self, i: int = 0, lines: int = 20) -> str:
        """The last lines of server `i`'s output (stdout and stderr)."""
        return _tail(self.log_paths[i], lines)

    def close(self) -> None:
        """Stops every server (idempotent)."""
        _stop(self.processes, self._grace_s)
        self._finalizer.detach()
        self._logs.cleanup()

    def __enter__(self) -> "GameServers":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __len__(self) -> int:
        return len(self.addresses)
