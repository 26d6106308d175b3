"""Linux network namespaces as throwaway hosts for bus tests: each starts with loopback only, and
:meth:`Hosts.link` joins two of them by a veth pair (e.g. to build a multi-host deployment).

Needs root and iproute2; :func:`unavailable` says why not, for ``pytest.skip``. Every namespace is
deleted, and every process still running in it killed, when the :class:`Hosts` closes, also when
a test fails; namespaces left by a killed test run (named after a pid that is gone) are removed the
next time one is created.

Usage::

    with Hosts() as hosts:
        a = hosts.add()                              # loopback only
        proc = a.popen(sys.executable, "-m", "services.router")
        b = hosts.add()
        hosts.link(a, "10.77.0.1/24", b, "10.77.0.2/24")   # a veth pair between them
"""

from __future__ import annotations

import functools
import itertools
import os
import shutil
import signal
import subprocess
import time
from dataclasses import dataclass

PREFIX = "ares-test-"
_counter = itertools.count()


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check, timeout=10)


@functools.cache
def unavailable() -> str | None:
    """Why network namespaces cannot be used here (None when they can)."""
    if os.name != "posix" or not hasattr(os, "geteuid"):
        return "network namespaces need Linux"
    if os.geteuid() != 0:
        return "network namespaces need root (run the suite as root to test a loopback-only host)"
    if shutil.which("ip") is None:
        return "network namespaces need iproute2's `ip` (apt-get install iproute2)"
    probe = f"{PREFIX}{os.getpid()}-probe"
    made = _ip("netns", "add", probe, check=False)
    if made.returncode != 0:
        return f"`ip netns add` failed (no CAP_SYS_ADMIN?): {made.stderr.strip()}"
    _ip("netns", "delete", probe, check=False)
    return None


@dataclass
class Host:
    """One network namespace: commands run in it see only its interfaces."""

    name: str

    def command(self, *cmd: str) -> list[str]:
        """``cmd`` run inside this namespace (``ip netns exec`` execs it: its pid is the command's)."""
        return ["ip", "netns", "exec", self.name, *cmd]

    def popen(self, *cmd: str, **kwargs) -> subprocess.Popen:
        return subprocess.Popen(self.command(*cmd), **kwargs)

    def run(self, *cmd: str, **kwargs) -> subprocess.CompletedProcess:
        kwargs.setdefault("capture_output", True)
        kwargs.setdefault("text", True)
        kwargs.setdefault("timeout", 30)
        return subprocess.run(self.command(*cmd), **kwargs)

    def addresses(self) -> list[str]:
        """Every IPv4/IPv6 address of this namespace, e.g. ``["127.0.0.1/8", "::1/128"]``."""
        out = self.run("ip", "-o", "addr", "show", check=True).stdout
        return [line.split()[3] for line in out.splitlines()]

    def listening(self) -> list[str]:
        """Local addresses of every listening TCP socket here, e.g. ``["127.0.0.1:7447"]``."""
        out = self.run("ss", "-Hltn", check=True).stdout
        return [line.split()[3] for line in out.splitlines()]

    def pids(self) -> list[int]:
        return [int(p) for p in _ip("netns", "pids", self.name, check=False).stdout.split()]


class Hosts:
    """Creates network namespaces and deletes them (and kills what runs in them) on close."""

    def __init__(self) -> None:
        reason = unavailable()
        if reason:
            raise RuntimeError(reason)
        self.hosts: list[Host] = []
        _remove_stale()

    def add(self) -> Host:
        """A new namespace with its loopback interface up and nothing else."""
        host = Host(f"{PREFIX}{os.getpid()}-{next(_counter)}")
        _ip("netns", "add", host.name)
        self.hosts.append(host)
        _ip("-n", host.name, "link", "set", "lo", "up")
        return host

    def link(self, a: Host, address_a: str, b: Host, address_b: str) -> None:
        """Join ``a`` and ``b`` by a veth pair, with these addresses (CIDR, e.g. ``10.77.0.1/24``)."""
        n = next(_counter)
        end_a, end_b = f"va{os.getpid() % 100000}x{n}", f"vb{os.getpid() % 100000}x{n}"  # ≤ 15 characters
        _ip("link", "add", end_a, "netns", a.name, "type", "veth", "peer", "name", end_b, "netns", b.name)
        for host, end, address in ((a, end_a, address_a), (b, end_b, address_b)):
            _ip("-n", host.name, "addr", "add", address, "dev", end)
            _ip("-n", host.name, "link", "set", end, "up")

    def close(self) -> None:
        for host in reversed(self.hosts):
            _delete(host.name)
        self.hosts.clear()

    def __enter__(self) -> Hosts:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _delete(name: str, grace_s: float = 5.0) -> None:
    """Stop whatever still runs in namespace ``name`` (SIGTERM, then SIGKILL), then delete it."""
    host = Host(name)
    for sig in (signal.SIGTERM, signal.SIGKILL):
        pids = host.pids()
        for pid in pids:
            try:
                os.kill(pid, sig)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + grace_s
        while pids and host.pids() and time.monotonic() < deadline:
            time.sleep(0.05)
    _ip("netns", "delete", name, check=False)


def _remove_stale() -> None:
    """Delete test namespaces whose creating process is gone (a test run that was killed)."""
    names = [line.split()[0] for line in _ip("netns", "list", check=False).stdout.splitlines() if line.strip()]
    for name in names:
        if not name.startswith(PREFIX):
            continue
        owner = name.removeprefix(PREFIX).split("-")[0]
        if owner.isdigit() and not os.path.exists(f"/proc/{owner}"):
            _delete(name)
