"""Start a set of services as real processes around one router, and stop them cleanly (used by
``ares demo`` and by the evaluation's dataset generator).

Each service is ``python -m services.<name> --connect <endpoint> …`` with its log in a file. Before
any starts, the stack checks that two sessions with the settings every member gets (``ARES_*``
environment + ``--connect <endpoint>``) reach each other through its router, and raises
:class:`~shared.bus.BusError` within seconds if they do not. It waits for every liveliness token
``service/<name>/<instance>`` before it reports ready, and stops the processes in reverse order with
SIGTERM (SIGKILL only after a timeout, which is reported).

Usage::

    with Stack(endpoint, log_dir) as stack:
        stack.start("simulator", "--pace", "realtime")
        stack.wait_ready(timeout=60)
        ...
    print(stack.exit_codes)
"""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from shared import keys
from shared.bus import check_peers_meet, open_router, open_session
from shared.config import BusConfig, load_config

log = logging.getLogger("ares.stack")
REPO = Path(__file__).resolve().parents[1]


@dataclass
class Member:
    name: str
    instance: str
    proc: subprocess.Popen
    log_path: Path
    exit_code: int | None = None


@dataclass
class Stack:
    endpoint: str
    log_dir: Path
    own_router: bool = True
    bus_check_s: float = 5.0
    members: list[Member] = field(default_factory=list)
    exit_codes: dict[str, int | None] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        # The members' settings: they inherit the environment and get --connect <endpoint>.
        self.bus = load_config(BusConfig, ["--connect", self.endpoint], prog="ares demo")
        self._router = open_router(self.endpoint) if self.own_router else None
        try:
            check_peers_meet(self.bus, self.bus_check_s)
            self.session = open_session(self.bus)
        except BaseException:
            if self._router is not None:
                self._router.close()
            raise
        self._alive: set[str] = set()
        self._lock = threading.Lock()
        self._tokens = self.session.liveliness().declare_subscriber(keys.ALL_SERVICES, self._on_token, history=True)

    def _on_token(self, sample: zenoh.Sample) -> None:
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive.add(str(sample.key_expr))
            else:
                self._alive.discard(str(sample.key_expr))

    def start(self, service: str, *args: str, instance: str | None = None, module: str | None = None) -> Member:
        instance = instance or service
        log_path = self.log_dir / f"{service}-{instance}.log"
        cmd = [sys.executable, "-m", module or f"services.{service}", "--connect", self.endpoint,
               "--instance", instance, *args]
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        handle = log_path.open("w")
        proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=handle, stderr=subprocess.STDOUT)
        handle.close()
        member = Member(service, instance, proc, log_path)
        self.members.append(member)
        log.info("started %s/%s (pid %d), log %s", service, instance, proc.pid, log_path)
        return member

    def wait_ready(self, timeout: float = 60.0, service_names: dict[str, str] | None = None) -> None:
        """Block until every member's liveliness token is up; raise if one dies or time runs out."""
        service_names = service_names or {}
        deadline = time.monotonic() + timeout
        while True:
            missing = []
            for m in self.members:
                if m.proc.poll() is not None:
                    raise RuntimeError(f"{m.name} exited with {m.proc.returncode}; see {m.log_path}:\n{_tail(m.log_path)}")
                token = f"service/{service_names.get(m.name, m.name)}/{m.instance}"
                with self._lock:
                    if token not in self._alive:
                        missing.append(token)
            if not missing:
                return
            if time.monotonic() > deadline:
                raise TimeoutError(f"services not ready after {timeout:.0f} s: {', '.join(missing)}")
            time.sleep(0.1)

    def stop(self, timeout: float = 20.0) -> dict[str, int | None]:
        for m in reversed(self.members):
            if m.proc.poll() is None:
                m.proc.terminate()
        for m in reversed(self.members):
            try:
                m.exit_code = m.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                log.error("%s/%s ignored SIGTERM for %.0f s; killing it", m.name, m.instance, timeout)
                m.proc.kill()
                m.exit_code = m.proc.wait()
            self.exit_codes[f"{m.name}/{m.instance}"] = m.exit_code
        self._tokens.undeclare()
        self.session.close()
        if self._router is not None:
            self._router.close()
        return self.exit_codes

    def __enter__(self) -> Stack:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def _tail(path: Path, lines: int = 20) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return ""
