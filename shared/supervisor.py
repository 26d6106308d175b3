"""Keeping a set of service processes running: start them, restart one that dies, stop them all.

The supervisor (``ares up``) imports every service's code once and starts each service as a
*fork* of itself, so a restart costs the service's own start-up (load a model, open a session,
declare its token), not a fresh interpreter importing numpy, numba, MuJoCo and Zenoh (1-2 s on a
loaded 2-core machine: more than the 2 s a restart may take). It never opens a Zenoh session or
starts a thread, so forking is safe. Each child runs ``services.cli.main(argv)`` in its own
process group with its output in a log file; the supervisor reaps it with ``waitpid`` and starts it
again at once, or after a growing delay when it keeps dying within seconds of starting.

State goes to ``<run dir>/up.json`` (written atomically on every change) for ``ares status`` and
``ares down``; a lock file keeps a second supervisor off the same run directory.

Usage::

    sup = Supervisor([Spec("simulator", "sim", ["sim", "--connect", ep]), ...], run_dir)
    sup.start()
    while running:
        sup.poll()          # reap and restart; returns seconds to sleep
    sup.stop()
"""

from __future__ import annotations

import fcntl
import importlib
import json
import logging
import os
import signal
import sys
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger("ares.up")
STATE_FILE = "up.json"
LOCK_FILE = "up.lock"
MIN_UPTIME_S = 5.0  # a child that dies sooner than this after starting is failing, not crashing once
MAX_BACKOFF_S = 10.0
POLL_S = 0.02


@dataclass(frozen=True)
class Spec:
    """One supervised service: its liveliness name (``service/{name}/{instance}``), instance and the
    ``ares`` argv that runs it (e.g. ``["classify", "jab", "--instance", "jab", ...]``)."""

    name: str
    instance: str
    argv: tuple[str, ...]


@dataclass
class Child:
    spec: Spec
    log_path: Path
    pid: int | None = None
    restarts: int = 0
    started: float = 0.0  # monotonic
    started_wall: float = 0.0
    fast_failures: int = 0  # deaths in a row within MIN_UPTIME_S of starting
    due: float | None = None  # monotonic time of the next start (after a death), None when running
    last_exit: str = ""


def describe_status(status: int) -> str:
    if os.WIFSIGNALED(status):
        return f"killed by {signal.Signals(os.WTERMSIG(status)).name}"
    return f"exit code {os.WEXITSTATUS(status)}"


def fork_spawn(argv: Sequence[str], log_path: Path) -> int:
    """Run ``ares <argv>`` in a forked child (own process group, output appended to ``log_path``)."""
    pid = os.fork()
    if pid:
        return pid
    code = 1
    try:
        os.setpgid(0, 0)  # a Ctrl-C at the terminal reaches the supervisor only; it stops children in order
        for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGCHLD, signal.SIGHUP):
            signal.signal(sig, signal.SIG_DFL)
        fd = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        os.dup2(fd, 1)
        os.dup2(fd, 2)
        os.close(fd)
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        os.close(null)
        logging.root.handlers.clear()  # the service configures its own logging to the new stderr
        print(f"=== ares {' '.join(argv)} (pid {os.getpid()}, {time.strftime('%Y-%m-%d %H:%M:%S')})", flush=True)
        from services.cli import main as ares_main

        sys.argv = ["ares", *argv]
        code = int(ares_main(list(argv)) or 0)
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    except BaseException:
        traceback.print_exc()
        code = 1
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code)


def preload(specs: Sequence[Spec]) -> None:
    """Import every service module the specs run, so forked children start without importing."""
    from services.cli import COMMANDS

    for spec in specs:
        entry = COMMANDS.get(spec.argv[0])
        if entry is not None:
            importlib.import_module(entry[0].split(":")[0])


class AlreadyRunning(RuntimeError):
    pass


class Supervisor:
    def __init__(self, specs: Sequence[Spec], run_dir: Path, *, endpoint: str = "",
                 spawn: Callable[[Sequence[str], Path], int] = fork_spawn,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.run_dir = Path(run_dir)
        self.log_dir = self.run_dir / "logs"
        self.endpoint = endpoint
        self.spawn = spawn
        self.clock = clock
        self.children = [Child(s, self.log_dir / f"{s.name}-{s.instance}.log") for s in specs]
        self.started_wall = time.time()
        self._lock_fd: int | None = None
        self.stopping = False

    # ------------------------------------------------------------------ lifecycle
    def lock(self) -> None:
        """Take the run directory (raises AlreadyRunning naming the supervisor that has it)."""
        self.log_dir.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.run_dir / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            state = read_state(self.run_dir)
            pid = state.get("supervisor", {}).get("pid") if state else None
            raise AlreadyRunning(f"`ares up` is already running in {self.run_dir}" + (f" (pid {pid})" if pid else "")
                                 + ": `ares status`, `ares down`") from None
        self._lock_fd = fd

    def start(self) -> None:
        if self._lock_fd is None:
            self.lock()
        for child in self.children:
            self._start(child)
        self.write_state()

    def _start(self, child: Child) -> None:
        child.pid = self.spawn(child.spec.argv, child.log_path)
        child.started, child.started_wall, child.due = self.clock(), time.time(), None
        log.info("started %s/%s (pid %d), log %s", child.spec.name, child.spec.instance, child.pid, child.log_path)

    def poll(self) -> float:
        """Reap children that exited and restart them (at once, or after their back-off); returns how
        long the caller may sleep before the next poll."""
        changed = False
        while True:
            try:
                pid, status = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                break
            if pid == 0:
                break
            child = next((c for c in self.children if c.pid == pid), None)
            if child is None:
                continue
            changed = True
            now = self.clock()
            child.pid, child.last_exit = None, describe_status(status)
            if self.stopping:
                continue
            child.fast_failures = child.fast_failures + 1 if now - child.started < MIN_UPTIME_S else 1
            delay = 0.0 if child.fast_failures <= 1 else min(MAX_BACKOFF_S, 0.5 * 2 ** (child.fast_failures - 2))
            child.due = now + delay
            log.warning("%s/%s (pid %d) died: %s after %.1f s; restarting%s", child.spec.name, child.spec.instance,
                        pid, child.last_exit, now - child.started, f" in {delay:.1f} s" if delay else "")
        now = self.clock()
        for child in self.children:
            if child.pid is None and child.due is not None and now >= child.due and not self.stopping:
                child.restarts += 1
                self._start(child)
                changed = True
        if changed:
            self.write_state()
        due = [c.due - now for c in self.children if c.due is not None]
        return max(0.0, min([POLL_S, *due]))

    def stop(self, timeout_s: float = 20.0) -> dict[str, str]:
        """SIGTERM every child in reverse start order, wait, SIGKILL what is left; their exits by name."""
        self.stopping = True
        for child in reversed(self.children):
            if child.pid is not None:
                try:
                    os.kill(child.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
        deadline = self.clock() + timeout_s
        while any(c.pid is not None for c in self.children) and self.clock() < deadline:
            self.poll()
            time.sleep(POLL_S)
        for child in self.children:
            if child.pid is not None:
                log.error("%s/%s ignored SIGTERM for %.0f s: killing it", child.spec.name, child.spec.instance, timeout_s)
                try:
                    os.kill(child.pid, signal.SIGKILL)
                    os.waitpid(child.pid, 0)
                except (ProcessLookupError, ChildProcessError):
                    pass
                child.pid, child.last_exit = None, "killed by SIGKILL (ignored SIGTERM)"
        exits = {f"{c.spec.name}/{c.spec.instance}": c.last_exit for c in self.children}
        try:
            (self.run_dir / STATE_FILE).unlink()
        except FileNotFoundError:
            pass
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None
        return exits

    # ------------------------------------------------------------------ state
    def state(self) -> dict:
        return {
            "supervisor": {"pid": os.getpid(), "started_wall": self.started_wall, "endpoint": self.endpoint,
                           "run_dir": str(self.run_dir)},
            "services": [{"name": c.spec.name, "instance": c.spec.instance, "pid": c.pid, "restarts": c.restarts,
                          "started_wall": c.started_wall, "last_exit": c.last_exit, "log": str(c.log_path),
                          "argv": list(c.spec.argv)} for c in self.children],
        }

    def write_state(self) -> None:
        path = self.run_dir / STATE_FILE
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(self.state(), indent=1))
        os.replace(tmp, path)


def read_state(run_dir: Path) -> dict | None:
    """The running supervisor's state, or None when there is none (no file, or its writer is gone)."""
    try:
        state = json.loads((Path(run_dir) / STATE_FILE).read_text())
    except (FileNotFoundError, ValueError):
        return None
    pid = state.get("supervisor", {}).get("pid")
    return state if isinstance(pid, int) and pid_alive(pid) else None


def pid_alive(pid: int) -> bool:
    """Whether a process runs with this pid (a zombie does not count)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return False
