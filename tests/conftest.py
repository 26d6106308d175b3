"""Fixtures shared by every test: free loopback ports, a real Zenoh router on one of them, service
subprocesses, network namespaces as loopback-only hosts (``hosts``, see tests/netns.py), and the
mocap data (``mocap_path``: a clear failure when it is missing)."""

from __future__ import annotations

import os

# One OpenBLAS thread in the tests and every process they start (children inherit os.environ): on
# 2 shared cores OpenBLAS's spinning worker threads fight the other processes, and an SVD of the
# templates (1024 x 780) took 2.3-3.6 s instead of 0.54 s single-threaded (load 6). Set before
# numpy is imported anywhere; an explicit OPENBLAS_NUM_THREADS still wins. Results do not depend
# on it (the tests compare within tolerances; OpenBLAS splits output blocks, not sums, by thread).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

# Property tests: the same examples on every run (reproducible failures, no flaky CI), no deadline
# (a shared 2-core machine makes timings meaningless), no example database written into the tree.
settings.register_profile("ares", derandomize=True, deadline=None, database=None, max_examples=200,
                          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
settings.load_profile("ares")

REPO = Path(__file__).resolve().parents[1]


def pytest_configure(config: pytest.Config) -> None:
    # A temp root per checkout (unless --basetemp is given): runs of other checkouts by the same
    # user must not clean up this one's folders, and a failed run's files stay under .cache/pytest
    # until the next run.
    if config.option.basetemp is None:
        config.option.basetemp = str(REPO / ".cache" / "pytest")


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def mocap_path(relative: str = "") -> Path:
    """A file or folder of the mocap databases (``shared.mocap.mocap_dir()``: ``$ARES_MOCAP_DIR`` or
    ``../shared/mocap``). Missing data fails the calling test with one line saying what and where:
    these tests check the readers, the retarget and the demo on the real recordings, so no skip."""
    from shared.mocap import MOCAP_DIR_ENV, mocap_dir

    root = mocap_dir()
    path = root / relative
    if not path.exists():
        missing = f"{root} does not exist (this test reads {relative or 'the folder'})" if not root.is_dir() else \
            f"{path} does not exist"
        pytest.fail(f"mocap data missing: {missing}; the databases are expected in ../shared/mocap beside the "
                    f"repository, or wherever {MOCAP_DIR_ENV} points", pytrace=False)
    return path


@pytest.fixture
def endpoint() -> str:
    """A fresh tcp/127.0.0.1:<port> endpoint."""
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture
def router(endpoint: str) -> Iterator[str]:
    """A Zenoh router session in this process; yields its endpoint."""
    from shared.bus import open_router

    session = open_router(endpoint)
    try:
        yield endpoint
    finally:
        session.close()


@pytest.fixture
def bus(router: str):
    """A peer session connected to the test router."""
    from shared.bus import client_config, open_session

    session = open_session(client_config(router))
    try:
        yield session
    finally:
        session.close()


class ServiceProcess:
    """A service started as a real subprocess (``python -m ...``), stopped with SIGTERM."""

    def __init__(self, args: list[str], env: dict[str, str] | None = None, host=None, cwd: Path = REPO) -> None:
        self.args = args
        full_env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
        cmd = [sys.executable, *args]
        self.proc = subprocess.Popen(host.command(*cmd) if host is not None else cmd, cwd=cwd, env=full_env,
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def terminate(self, timeout: float = 20.0) -> int:
        if self.proc.poll() is None:
            self.proc.terminate()
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            raise

    def output(self) -> str:
        return self.proc.stdout.read() if self.proc.stdout and self.proc.poll() is not None else ""


@pytest.fixture
def spawn() -> Iterator:
    """Start service subprocesses (inside ``host=``, a tests.netns.Host, if given); every one still
    running is terminated at the end of the test."""
    started: list[ServiceProcess] = []

    def _spawn(*args: str, env: dict[str, str] | None = None, host=None, cwd: Path = REPO) -> ServiceProcess:
        sp = ServiceProcess(list(args), env, host, cwd)
        started.append(sp)
        return sp

    yield _spawn
    for sp in started:
        if sp.alive():
            try:
                sp.terminate()
            except subprocess.TimeoutExpired:
                pass


@pytest.fixture
def hosts() -> Iterator:
    """Network namespaces as hosts with loopback only, joinable by veth pairs (tests.netns.Hosts);
    all deleted after the test, pass or fail. Skipped, with the reason, without root or iproute2."""
    from tests.netns import Hosts, unavailable

    reason = unavailable()
    if reason:
        pytest.skip(reason)
    with Hosts() as made:
        yield made


def wait_for(predicate, timeout: float = 10.0, interval: float = 0.02) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval)
    return bool(predicate())

