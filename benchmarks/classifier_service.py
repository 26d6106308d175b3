"""Benchmark of the classifier service: real processes on loopback (router, classifiers, publisher).

1. Throughput: one classifier (12-DOF primitive), a publisher sending 132-joint frames round-robin
   over many streams at increasing rates; a rate counts as sustained when the publisher kept
   the rate (≥ 97 %), every frame was classified, no sequence gap (drop) was seen and every
   result reached a subscriber. ``frames_per_s`` is the highest such rate tried. The publisher
   uses congestion control BLOCK by default: with Zenoh's default DROP, a sender whose tx
   thread is descheduled for over 1 ms drops frames even towards a subscriber that does
   nothing (measured on the shared 2-core machine at 20 kHz), which would measure the
   machine's scheduling, not the classifier; the classifier's results then use BLOCK too
   (``--block-results``). ``--congestion drop`` runs the all-DROP variant.
2. Latency: five classifier processes, one stream at 1 kHz whose frames carry the publisher's
   CLOCK_MONOTONIC time as their stamp; latency = arrival time of each result - stamp.

Run: ``.venv/bin/python benchmarks/classifier_service.py [--quick]``  (last line: one JSON object)
Targets: frames_per_s ≥ 50,000 with dropped == 0; latency p50 ≤ 0.3 ms, p99 ≤ 3 ms.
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
os.environ.setdefault("NUMBA_CACHE_DIR", str(REPO / ".cache" / "numba"))

import zenoh  # noqa: E402

from shared import ares  # noqa: E402
from shared.bus import client_config, open_router, open_session  # noqa: E402
from shared.codec import JointState, decode_message, encode_joint_state  # noqa: E402
from shared.messages import ServiceStats  # noqa: E402
from shared.primitive import Primitive  # noqa: E402

PRIMITIVES = ("jab", "hook", "elbow", "shield", "uppercut")
TARGETS = {"frames_per_s": 50_000, "dropped": 0, "latency_p50_ms": 0.3, "latency_p99_ms": 3.0}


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
    """Send frames at ``rate`` Hz round-robin over ``streams`` streams for ``duration`` s; print a JSON line."""
    session = open_session(client_config(args.endpoint))
    primitive = Primitive.load(args.primitive_file)
    traj = frames_for(primitive)
    congestion = zenoh.CongestionControl.BLOCK if args.congestion == "block" else zenoh.CongestionControl.DROP
    pubs = [session.declare_publisher(f"mocap/{args.prefix}{i}/joint_states", congestion_control=congestion)
            for i in range(args.streams)]
    # one encoded frame per trajectory sample; per send only seq and stamp are patched in
    templates = [bytearray(encode_joint_state(JointState(ares.DOF_NAMES, q, stream="bench"), names_inline=False))
                 for q in traj]
    seqs = [0] * args.streams
    deadline = time.monotonic() + 5.0
    while not all(p.matching_status.matching for p in pubs) and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.3)
    sent, start = 0, time.monotonic()
    total = int(args.rate * args.duration)
    view_seq = np.ndarray((1,), dtype="<i8")  # scratch for packing
    while sent < total:
        now = time.monotonic()
        due = min(total, int((now - start) * args.rate) + 1)
        while sent < due:
            s = sent % args.streams
            buf = templates[seqs[s] % len(templates)]
            view_seq[0] = seqs[s]
            buf[8:16] = view_seq.tobytes()
            buf[16:24] = np.float64(time.monotonic() if args.stamp_clock else seqs[s] * 0.01).tobytes()
            pubs[s].put(bytes(buf))
            seqs[s] += 1
            sent += 1
        if args.rate <= 5000:
            time.sleep(max(0.0, start + sent / args.rate - time.monotonic()))
    elapsed = time.monotonic() - start
    time.sleep(0.2)
    session.close()
    print(json.dumps({"sent": sent, "elapsed_s": elapsed, "rate": sent / elapsed}))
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

    def counter(self, instance: str, name: str) -> int:
        st = self.latest.get(instance)
        return st.counters.get(name, 0) if st else 0


class ResultCounter:
    """Counts results arriving on recognition/mocap/*/<primitive>, drained from a FIFO in a thread."""

    def __init__(self, session: zenoh.Session, key: str, latency: bool = False) -> None:
        self.count = 0
        self.latencies: list[float] = []
        self._latency = latency
        self._thread = None
        if latency:  # a callback wakes ~50 µs sooner than a channel's recv (measured): time on arrival
            self._sub = session.declare_subscriber(key, zenoh.handlers.Callback(self._on_arrival, indirect=False))
            return
        self._sub = session.declare_subscriber(key, zenoh.handlers.FifoChannel(1 << 16))
        self._handler = self._sub.handler
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _on_arrival(self, sample: zenoh.Sample) -> None:
        now = time.monotonic()
        payload = sample.payload.to_bytes()
        stamp = float(payload[payload.index(b'"stamp":') + 8:payload.index(b',"probability"')])
        self.latencies.append(now - stamp)
        self.count += 1

    def _run(self) -> None:
        handler = self._handler
        while True:
            try:
                sample = handler.recv()
            except zenoh.ZError:
                return
            if self._latency:
                now = time.monotonic()
                payload = sample.payload.to_bytes()
                stamp = float(payload[payload.index(b'"stamp":') + 8:payload.index(b',"probability"')])
                self.latencies.append(now - stamp)
            self.count += 1

    def close(self) -> None:
        self._sub.undeclare()
        if self._thread is not None:
            self._thread.join(2.0)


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
            stamp_clock: bool = False, congestion: str = "block") -> dict:
    cmd = [str(Path(__file__).resolve()), "--publisher", "--endpoint", endpoint, "--primitive-file", str(primitive_file),
           "--rate", str(rate), "--streams", str(streams), "--duration", str(duration), "--prefix", prefix,
           "--congestion", congestion]
    if stamp_clock:
        cmd.append("--stamp-clock")
    proc = spawn(cmd)
    out, _ = proc.communicate(timeout=duration + 60)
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
    found = {name: REPO / "models" / "primitives" / f"{name}.json" for name in PRIMITIVES}
    missing = [n for n, p in found.items() if not p.is_file()]
    if missing:
        raise SystemExit(f"benchmark needs models/primitives/{{{','.join(missing)}}}.json")
    return found


def classifier_cmd(endpoint: str, primitive_file: Path, instance: str, extra: list[str]) -> list[str]:
    return ["-m", "services.classifier", str(primitive_file), "--connect", endpoint, "--instance", instance,
            "--stats-period-s", "0.25", "--subscribe", "mocap/*/joint_states", *extra]


def throughput(endpoint: str, session: zenoh.Session, stats: StatsWatch, files: dict[str, Path],
               rates: list[int], streams: int, duration: float, extra: list[str],
               congestion: str) -> tuple[list[dict], int]:
    name = "jab"
    # lossless end to end (results BLOCK too): a shortfall shows as a lower sent rate, never as silent loss
    proc = spawn(classifier_cmd(endpoint, files[name], "bench-tp",
                                [*extra, "--block-results"] if congestion == "block" else extra))
    trials: list[dict] = []
    try:
        if not wait_until(lambda: "bench-tp" in stats.latest, 120):
            raise RuntimeError("classifier did not start: " + (proc.stdout.read() if proc.poll() is not None else ""))
        best = 0
        for trial, rate in enumerate(rates):
            counter = ResultCounter(session, f"recognition/mocap/*/{name}")
            before = {k: stats.counter("bench-tp", k)
                      for k in ("frames_classified", "dropped", "frames_rejected", "results_published")}
            sent = publish(endpoint, files[name], rate, streams, duration, prefix=f"t{trial}s", congestion=congestion)
            wait_until(lambda: stats.counter("bench-tp", "frames_classified") - before["frames_classified"] >= sent["sent"]
                       and counter.count >= stats.counter("bench-tp", "results_published") - before["results_published"],
                       5.0)
            time.sleep(0.5)  # one more stats period
            after = {k: stats.counter("bench-tp", k) for k in before}
            counter.close()
            row = {"rate_target": rate, "rate_sent": round(sent["rate"]), "sent": sent["sent"],
                   "classified": after["frames_classified"] - before["frames_classified"],
                   "dropped": after["dropped"] - before["dropped"],
                   "results_published": after["results_published"] - before["results_published"],
                   "results_received": counter.count}
            # every frame classified, no gap, every published result delivered (one a frame unless decimated)
            row["ok"] = (row["dropped"] == 0 and row["classified"] == row["sent"] and row["results_published"] > 0
                         and row["results_received"] == row["results_published"] and row["rate_sent"] >= 0.97 * rate)
            trials.append(row)
            print(json.dumps(row), file=sys.stderr)
            if row["ok"]:
                best = rate
            else:
                break
    finally:
        stop(proc)
    return trials, best


def latency(endpoint: str, session: zenoh.Session, stats: StatsWatch, files: dict[str, Path],
            duration: float, extra: list[str]) -> dict:
    procs = [spawn(classifier_cmd(endpoint, path, f"bench-lat-{name}", extra)) for name, path in files.items()]
    try:
        if not wait_until(lambda: all(f"bench-lat-{n}" in stats.latest for n in files), 120):
            raise RuntimeError("classifiers did not start")
        counter = ResultCounter(session, "recognition/mocap/*/*", latency=True)
        time.sleep(0.5)
        sent = publish(endpoint, files["jab"], 1000, 1, duration, prefix="lat", stamp_clock=True)
        wait_until(lambda: counter.count >= sent["sent"] * len(files), 5.0)
        counter.close()
        lat = np.array(counter.latencies[len(files) * 200:]) * 1e3  # skip the first 0.2 s (connection warm-up)
        return {"sent": sent["sent"], "results": counter.count, "expected": sent["sent"] * len(files),
                "p50": round(float(np.percentile(lat, 50)), 4), "p90": round(float(np.percentile(lat, 90)), 4),
                "p99": round(float(np.percentile(lat, 99)), 4), "max": round(float(lat.max()), 3)}
    finally:
        for p in procs:
            stop(p)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--publisher", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--endpoint", default=None)
    parser.add_argument("--primitive-file", default=None)
    parser.add_argument("--rate", type=float, default=1000.0)
    parser.add_argument("--streams", type=int, default=50)
    parser.add_argument("--duration", type=float, default=3.0)
    parser.add_argument("--prefix", default="s")
    parser.add_argument("--stamp-clock", action="store_true")
    parser.add_argument("--congestion", choices=("block", "drop"), default="block",
                        help="publisher congestion control in the throughput trials (see module docstring)")
    parser.add_argument("--rates", default="10000,20000,30000,40000,50000,60000,70000,80000,100000")
    parser.add_argument("--quick", action="store_true", help="short trials")
    parser.add_argument("--classifier-args", default="", help="extra flags for the classifier processes")
    args = parser.parse_args()
    if args.publisher:
        return run_publisher(args)

    files = primitive_files()
    endpoint = args.endpoint or f"tcp/127.0.0.1:{free_port()}"
    extra = args.classifier_args.split()
    router = open_router(endpoint)
    session = open_session(client_config(endpoint))
    stats = StatsWatch(session)
    dims = {n: len(Primitive.load(p).dofs) for n, p in files.items()}
    try:
        trial_s = 1.5 if args.quick else args.duration
        trials, best = throughput(endpoint, session, stats, files, [int(r) for r in args.rates.split(",")],
                                  args.streams, trial_s, extra, args.congestion)
        lat = latency(endpoint, session, stats, files, 2.0 if args.quick else 5.0, extra)
    finally:
        session.close()
        router.close()
    at_best = next((t for t in trials if t["rate_target"] == best), None)
    result = {
        "benchmark": "classifier_service",
        "frames_per_s": best,
        "dropped": at_best["dropped"] if at_best else None,
        "streams": args.streams,
        "sender_congestion_control": args.congestion,
        "primitive_dofs": dims,
        "frame_joints": ares.DOF_COUNT,
        "trials": trials,
        "latency_ms": {"p50": lat["p50"], "p90": lat["p90"], "p99": lat["p99"], "max": lat["max"]},
        "latency_results": {"received": lat["results"], "expected": lat["expected"]},
        "classifier_processes_in_latency_run": len(files),
        "cores": os.cpu_count(),
        "targets": TARGETS,
    }
    result["targets_met"] = {
        "frames_per_s": best >= TARGETS["frames_per_s"] and result["dropped"] == 0,
        "latency_p50": lat["p50"] <= TARGETS["latency_p50_ms"],
        "latency_p99": lat["p99"] <= TARGETS["latency_p99_ms"],
    }
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
