"""Benchmark of the controller on the real simulator: latency, duration exactness, accuracy.

Starts a Zenoh router (in this process), the simulator (real-time pace, physics on) and the
controller as subprocesses, then performs ``--count`` random primitives (seeded) at random
in-range targets with random durations (0.3-0.8 s), one after another, each sent once the guard
is regained.

Keys of the JSON object (the last line printed):

* ``benchmark``: "controller".
* ``command_to_first_joint_command_ms``: median wall time from sending the perform query to
  receiving the first joint command of that movement (commands carry the movement id as their
  source), over the movements sent with the guard held; ``command_to_first_joint_command_ms_p90``.
* ``duration_error_ticks``: max over completed movements of |(finished − started) − requested|,
  in control ticks (1/100 s).
* ``target_error_cm``: effector-to-target distance in the simulated joint state at the finished
  stamp: ``median`` and ``max`` over completed movements.
* ``performs``: movements asked for; ``completed``: finished ones; ``failures``: the first five
  that were not accepted or not finished (id and reason).
* ``exit_codes``: of the simulator and controller after SIGTERM; ``load_average_1min``.
* ``targets``, ``met``: latency ≤ 10 ms, duration error ≤ 1 tick, median target error ≤ 2 cm.
* ``quick``: true for ``--quick`` (three movements: a smoke test).

Run: ``.venv/bin/python benchmarks/controller.py [--count 50] [--quick]``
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

from shared import ares, keys  # noqa: E402
from shared.bus import client_config, open_router, open_session  # noqa: E402
from shared.codec import decode_joint_command, decode_joint_state, decode_message, encode_message  # noqa: E402
from shared.messages import END_KINDS, ControllerEvent, PerformRequest  # noqa: E402
from shared.primitive import Primitive  # noqa: E402
from shared.robot import Robot  # noqa: E402
from shared.control.client import perform  # noqa: E402

NAMES = ares.PRIMITIVES
RATE_HZ = 100.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Probe:
    """Bus listener: joint states by stamp, first command wall time per source, events."""

    def __init__(self, session, robot: str = "ares") -> None:
        self.lock = threading.Condition()
        self.states: dict[int, np.ndarray] = {}
        self.first_command: dict[str, float] = {}
        self.events: list[ControllerEvent] = []
        self._subs = [session.declare_subscriber(keys.joint_states(robot), self._on_state),
                      session.declare_subscriber(keys.joint_commands(robot), self._on_command),
                      session.declare_subscriber(keys.events(robot), self._on_event)]

    def _on_state(self, sample) -> None:
        s = decode_joint_state(sample.payload.to_bytes())
        with self.lock:
            self.states[round(s.stamp * RATE_HZ)] = np.array(s.positions)
            if len(self.states) > 3000:
                for k in sorted(self.states)[:1000]:
                    del self.states[k]

    def _on_command(self, sample) -> None:
        now = time.perf_counter()
        c = decode_joint_command(sample.payload.to_bytes())
        with self.lock:
            self.first_command.setdefault(c.source, now)
            self.lock.notify_all()

    def _on_event(self, sample) -> None:
        e = decode_message(ControllerEvent, sample.payload.to_bytes())
        with self.lock:
            self.events.append(e)
            self.lock.notify_all()

    def wait_event(self, pred, timeout: float) -> ControllerEvent | None:
        with self.lock:
            ok = self.lock.wait_for(lambda: any(pred(e) for e in self.events), timeout)
            return next(e for e in self.events if pred(e)) if ok else None


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--count", type=int, default=50)
    parser.add_argument("--seed", type=int, default=20261214)
    parser.add_argument("--quick", action="store_true", help="three movements (smoke test)")
    args = parser.parse_args()
    if args.quick:
        args.count = 3
    load_before = os.getloadavg()[0]
    rng = np.random.default_rng(args.seed)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_router(endpoint)
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    procs = [subprocess.Popen([sys.executable, "-m", mod, "--connect", endpoint, "--log-level", "WARNING", *extra],
                              cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
             for mod, extra in (("services.simulator", ["--rate-hz", str(RATE_HZ)]), ("services.controller", []))]
    session = open_session(client_config(endpoint))
    robot = Robot.load()
    prims = {n: Primitive.load(REPO / "models" / "primitives" / f"{n}.json") for n in NAMES}
    probe = Probe(session)
    latencies, tick_errors, target_errors, failures = [], [], [], []
    try:
        if probe.wait_event(lambda e: e.kind == "posture_achieved", 60.0) is None:
            raise RuntimeError("the controller never reached the guard (simulator or controller not running?)")
        for i in range(args.count):
            name = NAMES[int(rng.integers(len(NAMES)))]
            r = prims[name].adverb_ranges
            target = r[:, 0] + rng.random(3) * (r[:, 1] - r[:, 0])
            duration = float(np.round(rng.uniform(0.3, 0.8), 3))
            rid = f"bench-{i}"
            # wait until the guard is held again (the previous movement's return has ended)
            ready = wait_posture(probe, 10.0)
            sent = time.perf_counter()
            reply = perform(session, "ares", PerformRequest(primitive=name, target=target.tolist(),
                                                            duration_s=duration, id=rid), 5.0)
            if reply is None or not reply.accepted:
                failures.append({"id": rid, "reply": None if reply is None else reply.model_dump(exclude_none=True)})
                continue
            started = probe.wait_event(lambda e: e.kind == "started" and e.id == rid, 5.0)
            finished = probe.wait_event(lambda e: e.kind in END_KINDS and e.id == rid, 10.0)
            if started is None or finished is None or finished.kind != "finished":
                failures.append({"id": rid, "error": "no started/finished event"})
                continue
            with probe.lock:
                first = probe.first_command.get(rid)
            if first is not None and ready:
                latencies.append((first - sent) * 1e3)
            tick_errors.append(abs((finished.sim_time - finished.start_time) - duration) * RATE_HZ)
            q = wait_state(probe, round(finished.sim_time * RATE_HZ), 2.0)
            if q is not None:
                target_errors.append(100 * float(np.linalg.norm(robot.site_position(prims[name].effector, q) - target)))
    finally:
        session.close()
        for p in procs:
            p.terminate()
        codes = [p.wait(20) for p in procs]
        router.close()
    lat = float(np.median(latencies)) if latencies else float("nan")
    dur = float(max(tick_errors)) if tick_errors else float("nan")
    med = float(np.median(target_errors)) if target_errors else float("nan")
    result = {
        "benchmark": "controller",
        "performs": args.count, "completed": len(tick_errors), "failures": failures[:5],
        "command_to_first_joint_command_ms": round(lat, 3),
        "command_to_first_joint_command_ms_p90": round(float(np.percentile(latencies, 90)), 3) if latencies else None,
        "duration_error_ticks": round(dur, 3),
        "target_error_cm": {"median": round(med, 3), "max": round(float(max(target_errors)), 3) if target_errors else None},
        "exit_codes": codes,
        "load_average_1min": {"before": round(load_before, 2), "after": round(os.getloadavg()[0], 2)},
        "targets": {"command_to_first_joint_command_ms": 10, "duration_error_ticks": 1, "target_error_cm_median": 2},
        "met": {"command_to_first_joint_command_ms": lat <= 10, "duration_error_ticks": dur <= 1 + 1e-6,
                "target_error_cm_median": med <= 2},
        "quick": args.quick,
    }
    print(json.dumps(result))
    return 0


def wait_posture(probe: Probe, timeout: float) -> bool:
    """True once the latest posture event says the guard is held."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with probe.lock:
            last = next((e for e in reversed(probe.events) if e.kind in ("posture_achieved", "posture_lost", "started")), None)
        if last is not None and last.kind == "posture_achieved":
            return True
        time.sleep(0.005)
    return False


def wait_state(probe: Probe, tick: int, timeout: float) -> np.ndarray | None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with probe.lock:
            if tick in probe.states:
                return probe.states[tick]
        time.sleep(0.005)
    return None


if __name__ == "__main__":
    sys.exit(main())
