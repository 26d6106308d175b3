"""Benchmark of the classifier service: real processes on loopback (router here, classifiers, publisher).

Scenarios (each a function returning a dict, so more can be added beside them):

1. ``sustained``: one classifier process (the 12-DOF jab) and a publisher process sending 132-joint
   frames round robin over ``streams`` streams at an offered ``rate_offered`` frames/s for
   ``duration_s`` (≥ 10 s, except ``--quick``). Every frame's stamp is the publisher's
   CLOCK_MONOTONIC at sending. The run ends when every result has arrived at a subscriber in this
   process (the backlog drained) or 30 s after the last frame sent.
2. ``latency_1khz``: five classifier processes (jab, hook, elbow, shield, uppercut) and one stream
   at 1 kHz for a few seconds (the older, lighter latency figure).

The publisher and, by default, the classifiers' results use congestion control BLOCK: a slow
consumer then slows the sender instead of losing data, so what the system cannot take shows as a
lower rate, never as silent loss (with Zenoh's default DROP a descheduled sender loses frames on a
loaded 2-core machine). ``--congestion drop`` runs the DROP variant; losses are then counted.

Keys of the JSON object (the last line printed):

* ``benchmark``: "classifier_service".
* ``frames_per_s``: frames classified per second whose result reached the subscriber here, over
  the sustained run from the first frame sent to the last result received (backlog included):
  ``results_received / span_s``.
* ``frames_received_per_s``: frames the classifier received (its ``frames_in`` counter) per second
  of the same span; ``frames_sent_per_s``: frames the publisher sent per second of its own sending
  time (what the offered load became under back-pressure).
* ``sustained``: the run's counts — ``rate_offered``, ``duration_s`` (sending time), ``span_s``,
  ``drain_s`` (last frame sent → last result received), ``sent``, ``received`` (classifier
  ``frames_in``), ``classified``, ``dropped`` (sequence gaps the classifier counted),
  ``rejected``, ``results_published``, ``results_received``, ``lost`` = sent − results_received.
* ``latency_ms_at_rated_load``: publish → result latency of every frame sent in the sustained run
  (arrival here − the frame's stamp), percentiles ``p50``, ``p90``, ``p99`` and ``max`` over all
  ``sent`` frames, where a lost result counts as infinite latency; a percentile that falls on a
  lost result is ``null``. ``lost`` repeats the count.
* ``latency_ms_1khz_5_classifiers``: the same percentiles over every (frame, classifier) pair of
  the 1 kHz run (losses infinite, ``null`` likewise), with ``results_received``, ``expected`` and
  ``lost``.
* ``streams``, ``sender_congestion_control``, ``primitive_dofs`` (DOFs per primitive),
  ``frame_joints`` (132), ``cores``, ``load_average_1min`` (before, after).
* ``targets``, ``targets_met``: frames_per_s ≥ 50,000 with lost = 0 and dropped = 0 (sustained
  ≥ 10 s); latency at the rated load p50 ≤ 0.3 ms and p99 ≤ 3 ms.
* ``quick``: true for ``--quick`` (a 2 s run at 5,000 frames/s and a 1 s latency run: a smoke
  test, not a figure; ``targets_met`` is then false by construction for the rate).

Run: ``.venv/bin/python benchmarks/classifier_service.py [--quick] [--rate 50000] [--duration 12]``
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

import zenoh  # noqa: E402

from shared import ares  # noqa: E402
from shared.bus import client_config, open_router, open_session  # noqa: E402
from shared.codec import JointState, decode_message, encode_joint_state  # noqa: E402
from shared.messages import ServiceStats  # noqa: E402
from shared.primitive import PRIMITIVES_DIR, Primitive  # noqa: E402

PRIMITIVES = ("jab", "hook", "elbow", "shield", "uppercut")
TARGETS = {"frames_per_s": 50_000, "lost": 0, "dropped": 0, "min_duration_s": 10.0,
           "latency_p50_ms": 0.3, "latency_p99_ms": 3.0}
DRAIN_TIMEOUT_S = 30.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ------------------------------------------------------------------------------- publisher process
def frames_for(primitive: Primitive, count: int = 200) -> np.ndarray:
    """(count, 132) Ares frames performing the primitive's first exemplar (other DOFs at rest)."""
    index = [ares.DOF_NAMES.index(d) for d in primitive.dofs]
    full = np.zeros((count, ares.DOF_COUNT))
    full[:, index] = primitive.exemplar_trajectory(0, np.linspace(0.0, 1.0, count))
    return full


def run_publisher(args: argparse.Namespace) -> int:
    """Send frames at ``rate`` Hz round robin over ``streams`` streams for ``duration`` s, each stamped
    with CLOCK_MONOTONIC at sending; print one JSON line (sent, first/last send time, rate)."""
    session = open_session(client_config(args.endpoint))
    primitive = Primitive.load(args.primitive_file)
    congestion = zenoh.CongestionControl.BLOCK if args.congestion == "block" else zenoh.CongestionControl.DROP
    pubs = [session.declare_publisher(f"mocap/{args.prefix}{i}/joint_states", congestion_control=congestion)
            for i in range(args.streams)]
    # one encoded frame per trajectory sample; per send only seq (bytes 8..16) and stamp (16..24) are patched
    templates = [bytearray(encode_joint_state(JointState(ares.DOF_NAMES, q, stream="bench"), names_inline=False))
                 for q in frames_for(primitive)]
    seqs = [0] * args.streams
    deadline = time.monotonic() + 10.0
    while not all(p.matching_status.matching for p in pubs) and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.3)
    total = int(args.rate * args.duration)
    sent, start = 0, time.monotonic()
    while sent < total:
        due = min(total, int((time.monotonic() - start) * args.rate) + 1)
        while sent < due:
            s = sent % args.streams
            buf = templates[seqs[s] % len(templates)]
            buf[8:16] = seqs[s].to_bytes(8, "little", signed=True)
            buf[16:24] = np.float64(time.monotonic()).tobytes()
            pubs[s].put(bytes(buf))
            seqs[s] += 1
            sent += 1
        ahead = start + sent / args.rate - time.monotonic()
        if ahead > 0.0005:  # ahead of schedule: yield the core instead of spinning
            time.sleep(ahead)
    end = time.monotonic()
    time.sleep(0.2)
    session.close()
    print(json.dumps({"sent": sent, "start": start, "end": end, "rate": sent / (end - start)}))
    return 0


# ------------------------------------------------------------------------------- orchestration
class StatsWatch:
    """Latest ServiceStats per classifier instance (from service/classifier/*/stats)."""

    def __init__(self, session: zenoh.Session) -> None:
        self.latest: dict[str, ServiceStats] = {}
        self._sub = session.declare_subscriber("service/classifier/*/stats", self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        st = decode_message(ServiceStats, sample.payload.to_bytes())
        self.latest[st.instance] = st

    def counters(self, instance: str) -> dict[str, int]:
        st = self.latest.get(instance)
        return dict(st.counters) if st else {}


class ResultClock:
    """Arrival time − frame stamp of every result on a key expression, timed in the callback
    (a callback wakes ~50 µs sooner than a channel's recv, measured)."""

    def __init__(self, session: zenoh.Session, key: str) -> None:
        self.latencies: list[float] = []
        self.last_arrival = 0.0
        self._sub = session.declare_subscriber(key, zenoh.handlers.Callback(self._on, indirect=False))

    def _on(self, sample: zenoh.Sample) -> None:
        now = time.monotonic()
        payload = sample.payload.to_bytes()
        start = payload.index(b'"stamp":') + 8
        self.latencies.append(now - float(payload[start:payload.index(b",", start)]))
        self.last_arrival = now

    @property
    def count(self) -> int:
        return len(self.latencies)

    def close(self) -> None:
        self._sub.undeclare()


def percentiles_ms(latencies_s: list[float], expected: int) -> dict:
    """p50/p90/p99/max in ms over ``expected`` samples, the missing ones (lost) as infinite.
    A percentile that lands on a lost sample is None (JSON null)."""
    lost = max(0, expected - len(latencies_s))
    values = np.concatenate([np.sort(np.asarray(latencies_s, dtype=float)), np.full(lost, np.inf)])
    if values.size == 0:
        return {"p50": None, "p90": None, "p99": None, "max": None, "lost": lost}

    def pick(q: float) -> float | None:
        v = float(np.percentile(values, q, method="inverted_cdf"))  # an actual sample, no interpolation
        return round(v * 1e3, 4) if np.isfinite(v) else None

    return {"p50": pick(50), "p90": pick(90), "p99": pick(99), "max": pick(100), "lost": lost}


def spawn(args: list[str]) -> subprocess.Popen:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen([sys.executable, *args], cwd=REPO, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


def stop(proc: subprocess.Popen) -> int:
    proc.terminate()
    try:
        return proc.wait(20)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.wait()


def publish(endpoint: str, primitive_file: Path, rate: float, streams: int, duration: float, prefix: str,
            congestion: str = "block") -> dict:
    cmd = [str(Path(__file__).resolve()), "--publisher", "--endpoint", endpoint, "--primitive-file", str(primitive_file),
           "--rate", str(rate), "--streams", str(streams), "--duration", str(duration), "--prefix", prefix,
           "--congestion", congestion]
    proc = spawn(cmd)
    out, _ = proc.communicate(timeout=duration + 120)
    lines = [ln for ln in out.strip().splitlines() if ln.startswith("{")]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"publisher failed ({proc.returncode}): {out[-2000:]}")
    return json.loads(lines[-1])


def wait_until(pred, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.05)
    return pred()


def primitive_files() -> dict[str, Path]:
    found = {name: PRIMITIVES_DIR / f"{name}.json" for name in PRIMITIVES}
    missing = [n for n, p in found.items() if not p.is_file()]
    if missing:
        raise SystemExit(f"benchmark needs models/primitives/{{{','.join(missing)}}}.json")
    return found


def classifier_cmd(endpoint: str, primitive_file: Path, instance: str, extra: list[str]) -> list[str]:
    return ["-m", "services.classifier", str(primitive_file), "--connect", endpoint, "--instance", instance,
            "--stats-period-s", "0.25", "--subscribe", "mocap/*/joint_states", *extra]


def drain(clock: ResultClock, expected: int) -> None:
    """Wait until ``expected`` results arrived, or nothing new arrived for DRAIN_TIMEOUT_S."""
    seen, idle_since = -1, time.monotonic()
    while clock.count < expected:
        if clock.count != seen:
            seen, idle_since = clock.count, time.monotonic()
        elif time.monotonic() - idle_since > DRAIN_TIMEOUT_S:
            return
        time.sleep(0.02)


def final_counters(stats: StatsWatch, instance: str, settle_s: float = 1.0) -> dict[str, int]:
    """The classifier's counters once they stop changing (two stats periods alike)."""
    last, deadline = None, time.monotonic() + 10.0
    while time.monotonic() < deadline:
        now = stats.counters(instance)
        if now == last:
            return now
        last = now
        time.sleep(settle_s / 2)
    return last or {}


# ------------------------------------------------------------------------------- scenarios
def sustained(endpoint: str, session: zenoh.Session, stats: StatsWatch, files: dict[str, Path], rate: float,
              streams: int, duration: float, extra: list[str], congestion: str) -> dict:
    """One classifier at an offered rate for ``duration`` s: counts, span, latency of every frame."""
    name, instance = "jab", "bench-sustained"
    # lossless end to end by default (results BLOCK too): a shortfall shows as a lower rate
    proc = spawn(classifier_cmd(endpoint, files[name], instance,
                                [*extra, "--block-results"] if congestion == "block" else extra))
    try:
        if not wait_until(lambda: instance in stats.latest, 120):
            raise RuntimeError("classifier did not start: " + (proc.stdout.read() if proc.poll() is not None else ""))
        before = final_counters(stats, instance)
        clock = ResultClock(session, f"recognition/mocap/*/{name}")
        sent = publish(endpoint, files[name], rate, streams, duration, prefix="s", congestion=congestion)
        drain(clock, sent["sent"])
        clock.close()
        after = final_counters(stats, instance)
    finally:
        stop(proc)
    delta = {k: after.get(k, 0) - before.get(k, 0)
             for k in ("frames_in", "frames_classified", "frames_rejected", "dropped", "results_published")}
    span = (clock.last_arrival or sent["end"]) - sent["start"]
    return {
        "rate_offered": rate, "duration_s": round(sent["end"] - sent["start"], 3), "span_s": round(span, 3),
        "drain_s": round(max(0.0, clock.last_arrival - sent["end"]), 3),
        "sent": sent["sent"], "sent_per_s": round(sent["rate"], 1),
        "received": delta["frames_in"], "classified": delta["frames_classified"], "dropped": delta["dropped"],
        "rejected": delta["frames_rejected"], "results_published": delta["results_published"],
        "results_received": clock.count, "lost": sent["sent"] - clock.count,
        "latency_ms": percentiles_ms(clock.latencies, sent["sent"]),
    }


def latency_1khz(endpoint: str, session: zenoh.Session, stats: StatsWatch, files: dict[str, Path],
                 duration: float, extra: list[str]) -> dict:
    """Five classifiers, one stream at 1 kHz: latency of every (frame, classifier) result."""
    procs = [spawn(classifier_cmd(endpoint, path, f"bench-lat-{name}", extra)) for name, path in files.items()]
    try:
        if not wait_until(lambda: all(f"bench-lat-{n}" in stats.latest for n in files), 120):
            raise RuntimeError("classifiers did not start")
        clock = ResultClock(session, "recognition/mocap/*/*")
        time.sleep(0.5)
        sent = publish(endpoint, files["jab"], 1000, 1, duration, prefix="lat")
        expected = sent["sent"] * len(files)
        drain(clock, expected)
        clock.close()
    finally:
        for p in procs:
            stop(p)
    return {**percentiles_ms(clock.latencies, expected), "results_received": clock.count, "expected": expected,
            "classifiers": len(files)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--publisher", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--endpoint", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--primitive-file", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--prefix", default="s", help=argparse.SUPPRESS)
    parser.add_argument("--rate", type=float, default=float(TARGETS["frames_per_s"]),
                        help="offered frames/s of the sustained run (default: the target)")
    parser.add_argument("--duration", type=float, default=12.0, help="seconds of sending in the sustained run")
    parser.add_argument("--streams", type=int, default=50)
    parser.add_argument("--congestion", choices=("block", "drop"), default="block",
                        help="publisher (and result) congestion control in the sustained run (see the docstring)")
    parser.add_argument("--quick", action="store_true", help="2 s at 5,000 frames/s and a 1 s latency run (smoke test)")
    parser.add_argument("--classifier-args", default="", help="extra flags for the classifier processes")
    args = parser.parse_args()
    if args.publisher:
        return run_publisher(args)

    load_before = os.getloadavg()[0]
    files = primitive_files()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    extra = args.classifier_args.split()
    rate, duration = (5000.0, 2.0) if args.quick else (args.rate, args.duration)
    router = open_router(endpoint)
    session = open_session(client_config(endpoint))
    stats = StatsWatch(session)
    dims = {n: len(Primitive.load(p).dofs) for n, p in files.items()}
    try:
        run = sustained(endpoint, session, stats, files, rate, args.streams, duration, extra, args.congestion)
        print(json.dumps(run), file=sys.stderr)
        lat = latency_1khz(endpoint, session, stats, files, 1.0 if args.quick else 5.0, extra)
    finally:
        session.close()
        router.close()
    span = run["span_s"] or float("nan")
    frames_per_s = run["results_received"] / span
    at_load = run.pop("latency_ms")
    result = {
        "benchmark": "classifier_service",
        "frames_per_s": round(frames_per_s, 1),
        "frames_received_per_s": round(run["received"] / span, 1),
        "frames_sent_per_s": run["sent_per_s"],
        "sustained": run,
        "latency_ms_at_rated_load": at_load,
        "latency_ms_1khz_5_classifiers": lat,
        "streams": args.streams,
        "sender_congestion_control": args.congestion,
        "primitive_dofs": dims,
        "frame_joints": ares.DOF_COUNT,
        "cores": os.cpu_count(),
        "load_average_1min": {"before": round(load_before, 2), "after": round(os.getloadavg()[0], 2)},
        "targets": TARGETS,
        "quick": args.quick,
    }
    p50, p99 = at_load["p50"], at_load["p99"]
    result["targets_met"] = {
        "frames_per_s": bool(frames_per_s >= TARGETS["frames_per_s"] and run["lost"] == 0 and run["dropped"] == 0
                             and run["duration_s"] >= TARGETS["min_duration_s"]),
        "latency_p50": p50 is not None and p50 <= TARGETS["latency_p50_ms"],
        "latency_p99": p99 is not None and p99 <= TARGETS["latency_p99_ms"],
    }
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
