"""The classifier's CPU with the recorder beside it: the recorder's default keys against ``recognition/**``.

The classifier publishes its per-primitive results (``recognition/{source}/{stream}/{primitive}``)
only while a subscriber matches them (``--per-primitive matched``, the default). The recorder's
default keys (``keys.RECORDER_DEFAULT_KEYS``) take the combined results (``recognition/*/*``) and
the decision events but not those keys; ``recognition/**`` (``keys.SYSTEM_KEYS``, the default before)
matches them, so the classifier publishes five more messages a frame. Real processes on loopback:
a Zenoh router and a publisher thread in this process (one mocap stream of jab exemplars, paced at
``--rate-hz``, congestion control BLOCK), ``ares classify --all`` (the five primitives, tracking
model), and ``ares record`` (MCAP only) started anew for each phase. Per phase, after a warm-up,
the classifier process's CPU time (user + system, psutil) over a window of ``--window-s`` seconds
(``--rounds`` windows, phases interleaved: none, default, all, none, …).

Keys of the JSON object (the last line printed):

* ``benchmark``: "classifier_with_recorder"; ``quick``: true for ``--quick`` (1 s windows, one round).
* ``rate_hz``: the frame rate asked for; ``window_s``, ``rounds``: as run.
* ``phases``: per phase (``none``: no recorder; ``default``: the recorder's default keys; ``all``:
  the default keys with ``recognition/**`` in place of the batches and events), summed over its
  windows: ``cpu_percent`` (classifier CPU seconds per wall second × 100: 100 = one core),
  ``recorder_cpu_percent`` (the recorder process's, the same way; 0 without one), ``total_cpu_percent``
  (their sum),
  ``frames_per_s`` (frames the classifier classified per second of window: the rate received,
  not the one asked for), ``results_per_frame`` (its ``results_published`` per frame classified:
  k = 6 hosted primitives when the per-primitive keys are matched, 0 when not), ``batches_per_frame``
  (``batches_published`` per frame classified: below 1 when the service takes several queued frames
  in one wake), ``recorder_received`` (samples the recorder
  counted, last window; 0 without a recorder), ``latency_ms``: ``p50``, ``p99`` (ms) and ``frames``
  of publish → the RecognitionBatch carrying the frame received by this process (every frame
  of the windows; a subscriber on the combined key, which the per-primitive keys' matching
  does not see).
* ``cpu_saving_percent``: 100 × (``all`` − ``default``) / ``all`` of ``cpu_percent``: the part of
  the classifier's CPU the default keys save; ``total_cpu_saving_percent``: the same of
  ``total_cpu_percent`` (classifier and recorder).
* ``recorder_exit_codes``: of each recorder after SIGTERM (0 = it finished its file).
* ``load_average_1min``: at the end (on a loaded machine the figures are noisy).

Run: ``.venv/bin/python benchmarks/classifier_with_recorder.py [--rate-hz 1000] [--window-s 20] [--rounds 2] [--quick]``
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from _harness import jab_frames, mocap_payload  # noqa: E402

import numpy as np  # noqa: E402
import orjson  # noqa: E402
import psutil  # noqa: E402
import zenoh  # noqa: E402

from shared import keys  # noqa: E402
from shared.bus import free_tcp_endpoint  # noqa: E402
from shared.codec import decode_message  # noqa: E402
from shared.messages import ServiceStats  # noqa: E402
from shared.stack import Stack  # noqa: E402

STREAM = "bench"
PHASE_KEYS = {"none": None, "default": list(keys.RECORDER_DEFAULT_KEYS), "all": list(keys.SYSTEM_KEYS)}


class Counters:
    """The latest ServiceStats counters of each service/instance (stats every 0.2 s)."""

    def __init__(self, session: zenoh.Session) -> None:
        self.latest: dict[str, dict[str, int]] = {}
        self.sub = session.declare_subscriber("service/*/*/stats", self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        s = decode_message(ServiceStats, sample.payload.to_bytes())
        self.latest[f"{s.service}/{s.instance}"] = dict(s.counters)

    def get(self, member: str, name: str) -> int:
        return self.latest.get(member, {}).get(name, 0)

    def fresh(self, member: str, timeout: float = 2.0) -> dict[str, int]:
        """The next stats of ``member`` after this call (at most ``timeout`` s old)."""
        old = self.latest.get(member)
        deadline = time.monotonic() + timeout
        while self.latest.get(member) is old and time.monotonic() < deadline:
            time.sleep(0.01)
        return dict(self.latest.get(member, {}))


class Latency:
    """Publish time of every frame (by seq) and, while a window is open, publish → batch received
    here of every frame a RecognitionBatch of the stream carries."""

    def __init__(self, session: zenoh.Session) -> None:
        self.sent: list[float] = []  # perf_counter at put, index = seq
        self.window: list[float] | None = None
        self.sub = session.declare_subscriber(keys.recognition_batch("mocap", STREAM), self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        now = time.perf_counter()
        window = self.window
        if window is not None:
            sent = self.sent
            window.extend(now - sent[s] for s in orjson.loads(sample.payload.to_bytes())["seq"] if s < len(sent))


def publish(session: zenoh.Session, rate_hz: float, stop: threading.Event, latency: Latency) -> None:
    """One mocap stream of jab exemplars, paced from one absolute start (catches up, never drifts)."""
    frames = jab_frames(100)
    pub = session.declare_publisher(keys.mocap_joint_states(STREAM), congestion_control=zenoh.CongestionControl.BLOCK)
    period, start, i = 1.0 / rate_hz, time.perf_counter(), 0
    while not stop.is_set():
        delay = start + i * period - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        payload = mocap_payload(frames[i % len(frames)], i, STREAM, rate_hz, inline=i == 0)
        latency.sent.append(time.perf_counter())
        pub.put(payload)
        i += 1


def percentile(values: list[float], q: float) -> float | None:
    return round(1000 * float(np.percentile(values, q)), 2) if values else None


def wait_matching(session: zenoh.Session, key: str, timeout: float = 30.0) -> None:
    probe = session.declare_publisher(key)
    deadline = time.monotonic() + timeout
    while not probe.matching_status.matching:
        if time.monotonic() > deadline:
            raise TimeoutError(f"nothing subscribed to {key} after {timeout:.0f} s")
        time.sleep(0.02)
    probe.undeclare()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rate-hz", type=float, default=1000.0)
    parser.add_argument("--window-s", type=float, default=20.0)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--warmup-s", type=float, default=2.0)
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    window, rounds, warmup = (1.0, 1, 0.5) if args.quick else (args.window_s, args.rounds, args.warmup_s)
    out = Path(tempfile.mkdtemp(prefix="ares-bench-clsrec-"))
    totals = {p: {"cpu_s": 0.0, "recorder_cpu_s": 0.0, "wall_s": 0.0, "frames": 0, "results": 0, "batches": 0, "recorder_received": 0,
                  "latency": []}
              for p in PHASE_KEYS}
    codes: dict[str, int | None] = {}
    member = "classifier/bench"
    with Stack(free_tcp_endpoint(), out / "logs") as stack:
        counters = Counters(stack.session)
        classifier = stack.start("classifier", "--all", "--stats-period-s", "0.2", instance="bench")
        stack.wait_ready(timeout=180)
        wait_matching(stack.session, keys.mocap_joint_states(STREAM))
        stop = threading.Event()
        latency = Latency(stack.session)
        sender = threading.Thread(target=publish, args=(stack.session, args.rate_hz, stop, latency), daemon=True)
        sender.start()
        proc = psutil.Process(classifier.proc.pid)
        try:
            for r in range(rounds):
                for phase, phase_keys in PHASE_KEYS.items():
                    recorder = None
                    if phase_keys is not None:
                        instance = f"{phase}{r}"
                        recorder = stack.start("recorder", "--mcap", str(out / f"{instance}.mcap"), "--no-liveliness",
                                               "--stats-period-s", "0.2", "--keys", *phase_keys, instance=instance)
                        stack.wait_ready(timeout=60)
                        wait_matching(stack.session, keys.recognition_batch("mocap", STREAM))
                    time.sleep(warmup)  # the classifier's matching listeners have heard of it
                    rec_proc = psutil.Process(recorder.proc.pid) if recorder is not None else None
                    before, t0, cpu0 = counters.fresh(member), time.monotonic(), proc.cpu_times()
                    rec0 = rec_proc.cpu_times() if rec_proc is not None else None
                    latency.window = totals[phase]["latency"]
                    time.sleep(window)
                    latency.window = None
                    after, t1, cpu1 = counters.fresh(member), time.monotonic(), proc.cpu_times()
                    rec1 = rec_proc.cpu_times() if rec_proc is not None else None
                    total = totals[phase]
                    total["cpu_s"] += (cpu1.user + cpu1.system) - (cpu0.user + cpu0.system)
                    if rec_proc is not None:
                        total["recorder_cpu_s"] += (rec1.user + rec1.system) - (rec0.user + rec0.system)
                    total["wall_s"] += t1 - t0
                    total["frames"] += after.get("frames_classified", 0) - before.get("frames_classified", 0)
                    total["results"] += after.get("results_published", 0) - before.get("results_published", 0)
                    total["batches"] += after.get("batches_published", 0) - before.get("batches_published", 0)
                    if recorder is not None:
                        total["recorder_received"] = counters.get(f"recorder/{recorder.instance}", "received")
                        recorder.proc.terminate()
                        codes[recorder.instance] = recorder.proc.wait(30)
                        stack.members.remove(recorder)  # gone on purpose: the next wait_ready must not fail on it
        finally:
            stop.set()
            sender.join(5)

    phases = {}
    for phase, t in totals.items():
        frames = max(t["frames"], 1)
        phases[phase] = {"cpu_percent": round(100 * t["cpu_s"] / t["wall_s"], 1),
                         "recorder_cpu_percent": round(100 * t["recorder_cpu_s"] / t["wall_s"], 1),
                         "total_cpu_percent": round(100 * (t["cpu_s"] + t["recorder_cpu_s"]) / t["wall_s"], 1),
                         "frames_per_s": round(t["frames"] / t["wall_s"], 1),
                         "results_per_frame": round(t["results"] / frames, 2),
                         "batches_per_frame": round(t["batches"] / frames, 3),
                         "recorder_received": t["recorder_received"],
                         "latency_ms": {"p50": percentile(t["latency"], 50), "p99": percentile(t["latency"], 99),
                                        "frames": len(t["latency"])}}
    def saving(field: str) -> float | None:
        everything, default = phases["all"][field], phases["default"][field]
        return round(100 * (everything - default) / everything, 1) if everything > 0 else None
    result = {
        "benchmark": "classifier_with_recorder", "quick": args.quick, "rate_hz": args.rate_hz, "window_s": window,
        "rounds": rounds, "phases": phases,
        "cpu_saving_percent": saving("cpu_percent"), "total_cpu_saving_percent": saving("total_cpu_percent"),
        "recorder_exit_codes": codes, "load_average_1min": round(os.getloadavg()[0], 2),
    }
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
