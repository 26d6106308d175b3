"""Benchmark of the Ares simulator: physics speed, and real-time pacing over a real Zenoh bus.

1. ``realtime_factor``: simulated seconds per wall second, stepping the 132-DOF model (servos
   tracking targets that change every 0.1 s) without publishing; median of 3 runs of 10 s.
2. ``publish_hz_achieved`` / ``drift_percent``: a real ``python -m services.simulator`` process in
   real-time mode publishing at 100 Hz through a router in this process, while this process
   streams commands at 100 Hz; over 10 s of received frames, drift = (sim elapsed − wall elapsed)
   / wall elapsed, from the first to the last frame's stamp and arrival time.

Run: ``.venv/bin/python benchmarks/simulator.py``  (last line: one JSON object)
Targets: realtime_factor ≥ 20, |drift_percent| ≤ 1.
"""

from __future__ import annotations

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
WINDOW_S = 10.0


def realtime_factor(sim_seconds: float = 10.0, runs: int = 3) -> tuple[float, float]:
    """(median sim-s per wall-s, median µs per physics step)."""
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


def realtime_run() -> dict:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_router(endpoint)
    session = open_session(client_config(endpoint))
    frames: list[tuple[float, float, int]] = []  # (arrival monotonic, stamp, seq)
    lock = threading.Lock()

    def on_state(sample) -> None:
        arrived = time.monotonic()
        s = decode_joint_state(sample.payload.to_bytes())
        with lock:
            frames.append((arrived, s.stamp, s.seq))

    session.declare_subscriber(keys.joint_states("bench"), on_state)
    env = {**os.environ, "NUMBA_CACHE_DIR": str(REPO / ".cache" / "numba")}
    proc = subprocess.Popen([sys.executable, "-m", "services.simulator", "--connect", endpoint, "--robot", "bench",
                             "--log-level", "WARNING", "--stats-period-s", "0"], cwd=REPO, env=env)
    pub = session.declare_publisher(keys.joint_commands("bench"))
    names = ("r_shoulder_z", "r_elbow_z", "l_shoulder_z", "l_elbow_z")
    try:
        deadline = time.monotonic() + 60
        while not frames and time.monotonic() < deadline:
            time.sleep(0.05)
        if not frames:
            raise RuntimeError("no joint_states from the simulator within 60 s")
        time.sleep(1.0)  # let start-up settle
        with lock:
            start = len(frames)
        t0 = time.monotonic()
        k = 0
        while time.monotonic() - t0 < WINDOW_S:  # a controller-like 100 Hz command stream
            a = 0.5 * np.sin(2 * np.pi * 0.5 * k * 0.01)
            pub.put(encode_joint_command(JointCommand(names, np.array([0.6 + a, 0.8 + a, -0.6 - a, -0.8 - a]), seq=k)))
            k += 1
            time.sleep(max(0.0, t0 + k * 0.01 - time.monotonic()))
        with lock:
            window = frames[start:]
    finally:
        proc.terminate()
        code = proc.wait(20)
        session.close()
        router.close()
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


def main() -> dict:
    rtf, step_us = realtime_factor()
    rt = realtime_run()
    return {
        "dof": len(ares.DOF_NAMES),
        "timestep_s": Physics.load().timestep,
        "realtime_factor": rtf,
        "step_us": step_us,
        **rt,
        "targets": {"realtime_factor": 20.0, "abs_drift_percent": 1.0},
        "meets_targets": bool(rtf >= 20.0 and abs(rt["drift_percent"]) <= 1.0),
    }


if __name__ == "__main__":
    print(json.dumps(main()))
