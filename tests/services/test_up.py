"""`ares up` / `ares status` / `ares down` with real processes (finding 4 of issue 13: a service
killed with SIGKILL stayed dead, and killing the controller mid-strike left `ares perform --wait`
without an end event, exit 2)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time

import pytest
import zenoh

from shared.bus import client_config, open_session
from tests.conftest import REPO, free_port, wait_for


def ares(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "services.cli", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=timeout)


def status(run_dir) -> list[dict]:
    out = ares("status", "--run-dir", str(run_dir), "--json")
    return json.loads(out.stdout.strip().splitlines()[-1])


class Tokens:
    """Liveliness tokens under service/**, as PUT/DELETE samples with their arrival times."""

    def __init__(self, session) -> None:
        self.lock = threading.Lock()
        self.samples: list[tuple[float, str, bool]] = []
        session.liveliness().declare_subscriber("service/**", self._on, history=True)

    def _on(self, sample) -> None:
        with self.lock:
            self.samples.append((time.monotonic(), str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT))

    def alive(self) -> set[str]:
        up: set[str] = set()
        with self.lock:
            for _, key, put in self.samples:
                (up.add if put else up.discard)(key)
        return up

    def back_after(self, key: str, since: float) -> float | None:
        with self.lock:
            return next((t - since for t, k, put in self.samples if t > since and k == key and put), None)


@pytest.mark.slow
def test_up_restarts_what_dies_and_the_controller_ends_what_it_left(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    run_dir = tmp_path / "run"
    sup = subprocess.Popen([sys.executable, "-m", "services.cli", "up", "--connect", endpoint, "--run-dir", str(run_dir),
                            "--services", "simulator", "controller", "classifier", "--primitives", "jab"],
                           cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    session = None
    try:
        assert wait_for(lambda: (run_dir / "up.json").exists(), 30), sup.stdout.read() if sup.poll() is not None else ""
        session = open_session(client_config(endpoint))
        tokens = Tokens(session)
        names = {"service/simulator/sim", "service/controller/controller", "service/classifier/jab"}
        assert wait_for(lambda: names <= tokens.alive(), 90), tokens.alive()
        rows = status(run_dir)
        assert [(r["name"], r["instance"], r["alive"], r["restarts"]) for r in rows] == [
            ("router", "router", True, 0), ("simulator", "sim", True, 0), ("controller", "controller", True, 0),
            ("classifier", "jab", True, 0)]
        assert all(isinstance(r["pid"], int) and r["pid"] != sup.pid for r in rows)
        assert ares("up", "--connect", endpoint, "--run-dir", str(run_dir)).returncode == 2  # one per run dir

        # SIGKILL a classifier and the simulator: each comes back (a new process, its token again)
        for name, instance in (("classifier", "jab"), ("simulator", "sim")):
            pid = next(r["pid"] for r in status(run_dir) if r["instance"] == instance)
            killed = time.monotonic()
            os.kill(pid, signal.SIGKILL)
            key = f"service/{name}/{instance}"
            assert wait_for(lambda: tokens.back_after(key, killed) is not None, 30), key
            print(f"{key} back {tokens.back_after(key, killed):.2f} s after SIGKILL (load {os.getloadavg()[0]:.1f})")
            row = next(r for r in status(run_dir) if r["instance"] == instance)
            assert row["restarts"] == 1 and row["pid"] != pid and row["alive"], row

        # the controller killed mid-strike: its successor ends the movement with an explicit event,
        # and `ares perform --wait` reports it (exit 1, the aborted event) instead of timing out (exit 2)
        perform = subprocess.Popen([sys.executable, "-m", "services.cli", "perform", "jab", "--duration", "4",
                                    "--id", "cut", "--wait", "--timeout-s", "40", "--connect", endpoint],
                                   cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        started = []
        session.declare_subscriber("robot/ares/events", lambda s: started.append(s.payload.to_bytes())
                                   if b'"started"' in s.payload.to_bytes() and b'"cut"' in s.payload.to_bytes() else None)
        assert wait_for(lambda: started, 30), perform.communicate(timeout=5) if perform.poll() is not None else ""
        pid = next(r["pid"] for r in status(run_dir) if r["name"] == "controller")
        os.kill(pid, signal.SIGKILL)
        out, err = perform.communicate(timeout=60)
        lines = [json.loads(line) for line in out.strip().splitlines()]
        assert perform.returncode == 1, (out, err)
        assert lines[0]["accepted"] and lines[-1]["kind"] == "aborted" and lines[-1]["id"] == "cut", lines
        assert "controller restarted" in lines[-1]["detail"], lines[-1]
        assert next(r for r in status(run_dir) if r["name"] == "controller")["restarts"] == 1

        # and the restarted stack still works
        again = ares("perform", "jab", "--wait", "--timeout-s", "30", "--connect", endpoint)
        assert again.returncode == 0 and json.loads(again.stdout.splitlines()[-1])["kind"] == "finished", again

        down = ares("down", "--run-dir", str(run_dir))
        assert down.returncode == 0, down.stderr
        assert sup.wait(30) == 0
        stopped = json.loads(sup.stdout.read().strip().splitlines()[-1])["stopped"]
        assert set(stopped.values()) == {"exit code 0"}, stopped  # every service stopped cleanly on SIGTERM
        assert ares("status", "--run-dir", str(run_dir)).returncode == 1
    finally:
        if session is not None:
            session.close()
        if sup.poll() is None:
            sup.terminate()
            sup.wait(30)


def test_a_wall_clock_robot_gets_the_classifiers_timing_allowance_and_a_fast_one_does_not():
    """Paced to the wall clock, the robot's commands can arrive a tick late under load; the tracking
    model is told so (docs/recognition.md: without it the tracks of a stalled movement die)."""
    from services.up.main import UpConfig, specs_of
    from shared.config import load_config
    from shared.recognition.tracking_model import REALTIME_TIMING_JITTER_S

    def classifier_args(*argv: str) -> tuple[str, ...]:
        cfg = load_config(UpConfig, list(argv), prog="ares up")
        return next(s for s in specs_of(cfg) if s.name == "classifier").argv

    realtime = classifier_args("--run-dir", "/nonexistent")
    assert ("--option", f"timing_jitter_s={REALTIME_TIMING_JITTER_S}") == realtime[-2:]
    assert not any("timing_jitter_s" in a for a in classifier_args("--pace", "fast"))
