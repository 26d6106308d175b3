"""Benchmark of the Ares simulator: speed of its real loop, and real-time pacing over a real Zenoh bus.

Keys of the JSON object (the last line printed):

* ``benchmark``: "simulator"; ``dof``: the model's DOFs (132).
* ``realtime_factor``: simulated seconds per wall second of the simulator *service* in
  ``--pace fast`` (a real ``python -m services.simulator`` process): its whole loop — physics
  step, state encoding, publishing through a router in this process (congestion control BLOCK:
  every frame delivered) — measured at a subscriber here as (stamp of the last frame − stamp of
  the first) / (arrival of the last − arrival of the first), while this process sends a new
  posture command every 3 ms (≈ every 0.1 s of sim time); median of ``realtime_factor_runs``
  (each ``fast_sim_s`` of sim time at 100 Hz).
* ``fast_frames``, ``fast_frames_lost``: frames received in those runs, and sequence gaps.
* ``physics_realtime_factor``: the same stepping in this process with no bus (``Physics`` only,
  targets changed every 0.1 s of sim time): the ceiling of the above; ``step_us``: µs per
  physics step there (timestep ``timestep_s``).
* ``publish_hz_achieved``, ``drift_percent``: the service in real-time mode publishing at 100 Hz
  while this process streams commands at 100 Hz; over ``window_s`` of received frames (``frames``,
  ``frames_lost`` = sequence gaps), drift = (sim elapsed − wall elapsed) / wall elapsed from the
  first to the last frame's stamp and arrival; ``drift_percent_fit``: the same from a
  least-squares slope (insensitive to the two end frames); ``jitter_ms_p99``: 99th percentile of
  |arrival lateness − its median|; ``sigterm_exit_code``: the real-time process's exit code.
* ``load_average_1min``: before and after (the machine is shared).
* ``targets``, ``meets_targets``: realtime_factor ≥ 20 and |drift_percent| ≤ 1.
* ``quick``: true for ``--quick`` (one short fast run, a 2 s real-time window: a smoke test).

Run: ``.venv/bin/python benchmarks/simulator.py [--quick]``
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from shared.physics import Physics  # noqa: E402
from shared import ares, keys  # noqa: E402
from shared.bus import client_config, open_router, open_session  # noqa: E402
from shared.codec import JointCommand, decode_joint_state, encode_joint_command  # noqa: E402

RNG = np.random.default_rng(20261214)
COMMAND_NAMES = ("r_shoulder_z", "r_elbow_z", "l_shoulder_z", "l_elbow_z")
ENV = dict(os.environ)  # the services share shared.NUMBA_CACHE_DIR by themselves


def physics_realtime_factor(sim_seconds: float = 10.0, runs: int = 3) -> tuple[float, float]:
    """(median sim-s per wall-s, median µs per physics step) of stepping alone, in this process."""
    factors, step_us = [], []
    for _ in range(runs):
        physics = Physics.load()
        lo, hi = physics.limits.T
        t0 = time.perf_counter()
        steps = 0
        for k in range(int(sim_seconds / 0.1)):
            target = lo + (hi - lo) * RNG.uniform(0.3, 0.7, lo.size)  # new posture every 0.1 s
            physics.set_targets(physics.validate(JointCommand(ares.DOF_NAMES, target)))
            steps += physics.step_until((k + 1) * 0.1)
        wall = time.perf_counter() - t0
        assert physics.is_finite()
        factors.append(physics.time / wall)
        step_us.append(wall / steps * 1e6)
    return float(np.median(factors)), float(np.median(step_us))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def posture_command(k: int, stamp: float) -> bytes:
    """A controller-like command for four arm joints, moving smoothly with k, stamped with the newest
    frame heard (as the controller does: older than --max-command-age-s, the simulator rejects it)."""
    a = 0.5 * np.sin(2 * np.pi * 0.5 * k * 0.01)
    return encode_joint_command(JointCommand(COMMAND_NAMES, np.array([0.6 + a, 0.8 + a, -0.6 - a, -0.8 - a]),
                                             stamp=stamp, seq=k))


class FrameLog:
    """(arrival monotonic, stamp, seq) of every joint state heard on one key."""

    def __init__(self, session, key: str) -> None:
        self.frames: list[tuple[float, float, int]] = []
        self.lock = threading.Lock()
        self._sub = session.declare_subscriber(key, self._on)

    def _on(self, sample) -> None:
        arrived = time.monotonic()
        s = decode_joint_state(sample.payload.to_bytes())
        with self.lock:
            self.frames.append((arrived, s.stamp, s.seq))

    def count(self) -> int:
        with self.lock:
            return len(self.frames)

    def latest_stamp(self) -> float:
        with self.lock:
            return self.frames[-1][1] if self.frames else 0.0

    def close(self) -> None:
        self._sub.undeclare()


def simulator(endpoint: str, robot: str, *extra: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "services.simulator", "--connect", endpoint, "--robot", robot,
                             "--log-level", "WARNING", "--stats-period-s", "0", *extra], cwd=REPO, env=ENV)


def fast_run(session, endpoint: str, sim_seconds: float, robot: str) -> dict:
    """One --pace fast run of the service for sim_seconds at 100 Hz: its real-time factor at a subscriber."""
    log = FrameLog(session, keys.joint_states(robot))
    pub = session.declare_publisher(keys.joint_commands(robot))
    proc = simulator(endpoint, robot, "--pace", "fast", "--duration-s", str(sim_seconds))
    try:
        k = 0
        while proc.poll() is None:  # a new posture every 3 ms: about every 0.1 s of sim time at 30x
            pub.put(posture_command(k, log.latest_stamp()))
            k += 1
            time.sleep(0.003)
        code = proc.wait(20)
        time.sleep(0.2)  # the last frames in flight
    finally:
        if proc.poll() is None:
            proc.kill()
        pub.undeclare()
        log.close()
    arrived, stamps, seqs = (np.array(c) for c in zip(*log.frames)) if log.frames else (np.zeros(0),) * 3
    if len(arrived) < 2 or code != 0:
        raise RuntimeError(f"fast simulator run failed: exit {code}, {len(arrived)} frames")
    return {"factor": float((stamps[-1] - stamps[0]) / (arrived[-1] - arrived[0])), "frames": int(len(arrived)),
            "lost": int(seqs[-1] - seqs[0] + 1 - len(seqs))}


def realtime_run(session, endpoint: str, window_s: float) -> dict:
    log = FrameLog(session, keys.joint_states("bench"))
    proc = simulator(endpoint, "bench")
    pub = session.declare_publisher(keys.joint_commands("bench"))
    try:
        deadline = time.monotonic() + 60
        while not log.count() and time.monotonic() < deadline:
            time.sleep(0.05)
        if not log.count():
            raise RuntimeError("no joint_states from the simulator within 60 s")
        time.sleep(1.0)  # let start-up settle
        start = log.count()
        t0 = time.monotonic()
        k = 0
        while time.monotonic() - t0 < window_s:  # a controller-like 100 Hz command stream
            pub.put(posture_command(k, log.latest_stamp()))
            k += 1
            time.sleep(max(0.0, t0 + k * 0.01 - time.monotonic()))
        with log.lock:
            window = log.frames[start:]
    finally:
        proc.terminate()
        code = proc.wait(20)
        pub.undeclare()
        log.close()
    arrived = np.array([w[0] for w in window])
    stamps = np.array([w[1] for w in window])
    seqs = np.array([w[2] for w in window])
    wall, sim = arrived[-1] - arrived[0], stamps[-1] - stamps[0]
    lateness = (arrived - arrived[0]) - (stamps - stamps[0])
    return {
        "publish_hz_achieved": float((len(window) - 1) / wall),
        "drift_percent": float((sim - wall) / wall * 100.0),
        "frames": len(window),
        "frames_lost": int(seqs[-1] - seqs[0] + 1 - len(window)),
        "window_s": float(wall),
        # slope of arrival time against sim time, least squares: insensitive to the two end frames
        "drift_percent_fit": float((1.0 / np.polyfit(stamps - stamps[0], arrived - arrived[0], 1)[0] - 1.0) * 100.0),
        "jitter_ms_p99": float(np.percentile(np.abs(lateness - np.median(lateness)), 99) * 1e3),
        "sigterm_exit_code": code,
    }


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="one short fast run and a 2 s real-time window (smoke test)")
    args = parser.parse_args(argv)
    load_before = os.getloadavg()[0]
    fast_sim_s, runs, window_s = (10.0, 1, 2.0) if args.quick else (60.0, 3, 10.0)
    physics_rtf, step_us = physics_realtime_factor(sim_seconds=2.0 if args.quick else 10.0, runs=1 if args.quick else 3)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_router(endpoint)
    session = open_session(client_config(endpoint))
    try:
        fast = [fast_run(session, endpoint, fast_sim_s, f"fast{i}") for i in range(runs)]
        rt = realtime_run(session, endpoint, window_s)
    finally:
        session.close()
        router.close()
    rtf = float(np.median([f["factor"] for f in fast]))
    return {
        "benchmark": "simulator",
        "dof": len(ares.DOF_NAMES),
        "timestep_s": Physics.load().timestep,
        "realtime_factor": round(rtf, 2),
        "realtime_factor_runs": [round(f["factor"], 2) for f in fast],
        "fast_sim_s": fast_sim_s,
        "fast_frames": sum(f["frames"] for f in fast),
        "fast_frames_lost": sum(f["lost"] for f in fast),
        "physics_realtime_factor": round(physics_rtf, 2),
        "step_us": round(step_us, 1),
        **rt,
        "load_average_1min": {"before": round(load_before, 2), "after": round(os.getloadavg()[0], 2)},
        "targets": {"realtime_factor": 20.0, "abs_drift_percent": 1.0},
        "meets_targets": bool(rtf >= 20.0 and abs(rt["drift_percent"]) <= 1.0),
        "quick": args.quick,
    }


if __name__ == "__main__":
    print(json.dumps(main()))
