"""Soak: the whole stack at twice its rated load for 10 minutes (``--quick``: 60 s): memory must stay
flat after warm-up, nothing may stall, and every frame lost on the way must be counted.

*Rated load* is the README's recorder target, 10,000 messages/s into the recorder, made of joint
frames and the results the five classifiers publish for them (one frame: 1 + 5 messages), i.e.
≈ 1,670 frames/s. Twice that, the default: the simulated robot at 100 Hz plus ``--streams`` 26
mocap streams at ``--rate-hz`` 120 (3,220 frames/s, ≈ 19,300 recorder messages/s), and a perform
request every 2 s. The mocap streams come from a separate generator process (a jab exemplar,
looped, paced from one absolute start, congestion control DROP as a real replayer: what the bus
drops shows up as sequence gaps). The recorder records every key (``keys.SYSTEM_KEYS``, with
``recognition/**``: so the classifiers publish their per-primitive results, which its default keys
leave out) and writes MCAP rotated every 30 s; closed parts are
deleted as it goes (a 10-minute soak would otherwise fill the disk).

Keys of the JSON object (the last line printed):

* ``benchmark``: "soak"; ``quick``: true for ``--quick`` (60 s instead of 600 s; an explicit
  ``--duration-s`` wins: the smoke test runs 20 s).
* ``duration_s``, ``warmup_s``: the run and the part of it before memory is taken as the baseline.
* ``load``: ``streams``, ``rate_hz``, ``frames_per_s_offered`` (mocap + robot),
  ``recorder_msgs_per_s_offered`` (frames × (1 + classifiers)), ``rated_recorder_msgs_per_s``
  (10,000), ``factor`` (offered / rated), ``frames_per_s_sent`` (what the generator achieved).
* ``rss_mb``: per service, ``warmup`` (median RSS over the 5 s ending at warm-up), ``end`` (median
  over the last 5 s) and ``growth_pct``; ``rss_growth_pct_max``: the largest growth.
* ``max_gap_ms``: per watched stream, the longest wait between two consecutive messages: the
  robot's joint_states, each classifier's results for the robot, each service's stats;
  ``stalls_over_100ms``: how many of the robot's and results' gaps exceeded 100 ms (stats come
  every 0.5 s, so theirs count only above 600 ms); ``max_stall_ms``.
* ``drops``: per classifier, ``sent`` (mocap frames the generator published + robot frames
  published by the simulator), ``received`` (its ``frames_in``), ``lost`` (sent − received),
  ``counted`` (its ``dropped``: sequence gaps); for the recorder, ``offered`` (frames sent plus
  every classifier's ``results_published``; its own count also holds stats, events and errors, so
  ``lost`` = offered − ``received`` is a lower bound), ``frames_counted`` (its ``seq_gaps``: lost
  frames it can see; lost results carry no sequence to see them by), ``writer_full_polls`` (polls
  skipped while the MCAP writer was a full queue behind: back-pressure);
  ``all_counted``: every classifier's lost frames equal its counted ones (within the frames
  still in flight at the end: ``in_flight_tolerance``).
* ``performs``: ``sent``, ``finished``, ``other`` (end events that were not "finished").
* ``load_average_1min``: at the end (the figures mean little on a loaded machine).
* ``targets``, ``met``: RSS growth ≤ 10 %, no stall > 100 ms, all drops counted.

Run: ``.venv/bin/python benchmarks/soak.py [--duration-s 600] [--streams 26] [--rate-hz 120] [--quick]``
(the full soak belongs on a quiet machine: 2 cores shared with other work cannot carry it).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _harness import jab_frames, mocap_payload, rss_mb, running_stack  # noqa: E402

import numpy as np  # noqa: E402
import zenoh  # noqa: E402

from shared import ares, keys  # noqa: E402
from shared.bus import client_config, open_session  # noqa: E402
from shared.control.client import perform  # noqa: E402
from shared.messages import PerformRequest  # noqa: E402

RATED_RECORDER_MSGS_PER_S = 10_000
PRIMITIVES = ares.PRIMITIVES
STALL_MS = 100.0


# ------------------------------------------------------------------------------ generator process
def generate(endpoint: str, streams: int, rate_hz: float, duration_s: float) -> None:
    """Publish ``streams`` mocap streams at ``rate_hz`` for ``duration_s``; print what was sent (JSON)."""
    session = open_session(client_config(endpoint))
    frames = jab_frames(120)
    pubs = [session.declare_publisher(keys.mocap_joint_states(f"soak{k:02d}")) for k in range(streams)]
    time.sleep(2.0)  # declarations reach the classifiers and the recorder
    sent = [0] * streams
    start = time.monotonic()
    period = 1.0 / rate_hz
    late = 0
    tick = 0
    while True:
        due = start + tick * period
        now = time.monotonic()
        if due - start >= duration_s:
            break
        if due > now:
            time.sleep(due - now)
        elif now - due > 0.1:
            late += 1
        for k, pub in enumerate(pubs):
            pub.put(mocap_payload(frames[tick % len(frames)], tick, f"soak{k:02d}", rate_hz=rate_hz,
                                  inline=tick % 100 == 0))
            sent[k] += 1
        tick += 1
    elapsed = time.monotonic() - start
    print(json.dumps({"sent": sum(sent), "per_stream": sent[0], "elapsed_s": elapsed, "late_ticks": late}), flush=True)
    session.close()


# --------------------------------------------------------------------------------------- watchers
class Gaps:
    """Longest gap between consecutive samples per key expression, after the warm-up; and the first
    robot frame (seq) each classifier classified, so its share of the robot's frames is known."""

    def __init__(self) -> None:
        self.first_robot_seq: dict[str, int] = {}
        self.lock = threading.Lock()
        self.last: dict[str, float] = {}
        self.max_gap: dict[str, float] = defaultdict(float)
        self.over: dict[str, int] = defaultdict(int)
        self.measuring = False
        self.limit_s: dict[str, float] = {}

    def seen(self, name: str, limit_s: float = STALL_MS / 1000) -> None:
        now = time.monotonic()
        with self.lock:
            last = self.last.get(name)
            self.last[name] = now
            if last is None or not self.measuring:
                return
            gap = now - last
            self.max_gap[name] = max(self.max_gap[name], gap)
            if gap > limit_s:
                self.over[name] += 1


def perform_steadily(session, stop: threading.Event, probe, out: dict) -> None:
    """A perform request every 2 s (cycling through the primitives), counting how each ended."""
    k = 0
    while not stop.wait(2.0):
        name = PRIMITIVES[k % len(PRIMITIVES)]
        rid = f"soak-{k}"
        k += 1
        reply = perform(session, "ares", PerformRequest(primitive=name, id=rid), timeout_s=5.0)
        out["sent"] += 1
        if reply is None or not reply.accepted:
            out["other"] += 1
            continue
        end = probe.end_of(rid, 15.0)
        out["finished" if end is not None and end.kind == "finished" else "other"] += 1


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--duration-s", type=float, default=None, help="length of the soak (default 600 s, 60 with --quick)")
    parser.add_argument("--streams", type=int, default=26, help="mocap streams (26 at 120 Hz: twice the rated load)")
    parser.add_argument("--rate-hz", type=float, default=120.0, help="frames per second of each mocap stream")
    parser.add_argument("--quick", action="store_true", help="60 s (smoke test)")
    parser.add_argument("--generate", default=None, help=argparse.SUPPRESS)  # the generator process: its endpoint
    args = parser.parse_args()
    if args.generate:
        generate(args.generate, args.streams, args.rate_hz, float(args.duration_s))
        return 0
    duration = args.duration_s if args.duration_s is not None else 60.0 if args.quick else 600.0
    warmup = max(15.0, 0.2 * duration)
    out = Path(tempfile.mkdtemp(prefix="ares-soak-"))
    frames_per_s = args.streams * args.rate_hz + 100.0
    gaps = Gaps()
    performs = {"sent": 0, "finished": 0, "other": 0}
    samples: list[tuple[float, dict[str, float]]] = []
    # every key, the per-primitive results too (not the recorder's default): the rated load is
    # 1 + 5 messages per frame, and the recorder's offered count below is frames + results_published
    recorder_args = ("--rotate-seconds", "30", "--mcap", str(out / "soak-{time}.mcap"), "--keys", *keys.SYSTEM_KEYS)
    with running_stack(out, PRIMITIVES, recorder_args=recorder_args,
                       results_key="recognition/robot/ares/*") as (stack, probe):
        session = stack.session
        session.declare_subscriber(keys.joint_states(ares.ROBOT), lambda s: gaps.seen("robot/ares/joint_states"))
        def on_result(sample) -> None:
            key = str(sample.key_expr)
            gaps.seen(key)
            if key not in gaps.first_robot_seq:
                gaps.first_robot_seq[key] = json.loads(sample.payload.to_bytes())["seq"]
        session.declare_subscriber("recognition/robot/ares/*", on_result)
        session.declare_subscriber("service/*/*/stats", lambda s: gaps.seen(str(s.key_expr), 0.6))
        gen = subprocess.Popen([sys.executable, __file__, "--generate", stack.endpoint, "--streams", str(args.streams),
                                "--rate-hz", str(args.rate_hz), "--duration-s", str(duration)],
                               stdout=subprocess.PIPE, text=True)
        stop = threading.Event()
        performer = threading.Thread(target=perform_steadily, args=(session, stop, probe, performs), daemon=True)
        performer.start()
        t0 = time.monotonic()
        while time.monotonic() - t0 < duration + 2.0:
            now = time.monotonic() - t0
            gaps.measuring = now >= warmup
            samples.append((now, rss_mb(stack)))
            for part in sorted(out.glob("soak-*.mcap"))[:-1]:  # closed parts: the disk is not the test
                part.unlink(missing_ok=True)
            time.sleep(1.0)
        stop.set()
        performer.join(30)
        gen_out = json.loads(gen.communicate(timeout=60)[0].strip().splitlines()[-1])
        # Until the recorder has taken what its queues still hold (at most 60 s): the robot, its
        # results and the stats go on arriving, so "received" never stops growing; the backlog is
        # gone once a 2 s poll adds no more than twice that live traffic. (Waiting for no growth
        # at all always waited the whole 60 s.)
        live_per_poll = 2.0 * (100.0 * (1 + len(PRIMITIVES)) + 50.0)
        settle = time.monotonic() + 60
        seen = probe.counter("recorder/recorder", "received")
        while time.monotonic() < settle:
            time.sleep(2.0)
            now_received = probe.counter("recorder/recorder", "received")
            if now_received - seen <= 2 * live_per_poll:
                break
            seen = now_received
        robot_published = probe.counter("simulator/simulator", "published")  # seq runs 0 .. published - 1
        classifiers = {}
        results_published = 0
        for p in PRIMITIVES:
            member = f"classifier/{p}"
            first = gaps.first_robot_seq.get(keys.recognition("robot", ares.ROBOT, p), 0)
            sent = gen_out["sent"] + robot_published - first  # the robot's frames from the first it heard
            received = probe.counter(member, "frames_in")
            classifiers[member] = {"sent": sent, "received": received, "lost": sent - received,
                                   "counted": probe.counter(member, "dropped")}
            results_published += probe.counter(member, "results_published")
        offered = gen_out["sent"] + robot_published + results_published
        rec_received = probe.counter("recorder/recorder", "received")
        recorder = {"offered": offered, "received": rec_received, "lost": offered - rec_received,
                    "frames_counted": probe.counter("recorder/recorder", "seq_gaps"),
                    "writer_full_polls": probe.counter("recorder/recorder", "writer_full")}
    # the stats are sampled every 0.5 s (the simulator runs on: up to ~50 robot frames apart) and a
    # stream's last frames, if lost, leave no gap to see them by: a tolerance for both
    tolerance = int(args.streams * 2 + 100)
    all_counted = all(abs(c["lost"] - c["counted"]) <= tolerance for c in classifiers.values())

    def median_between(a: float, b: float) -> dict[str, float]:
        window = [s for t, s in samples if a <= t <= b] or [samples[-1][1]]
        return {k: float(np.median([s.get(k, 0.0) for s in window])) for k in window[0]}
    base, end = median_between(warmup - 5, warmup), median_between(duration - 5, duration + 2)
    rss = {k: {"warmup": round(base[k], 1), "end": round(end[k], 1),
               "growth_pct": round(100 * (end[k] - base[k]) / base[k], 1) if base[k] else None} for k in base}
    growth_max = max((v["growth_pct"] for v in rss.values() if v["growth_pct"] is not None), default=0.0)
    with gaps.lock:
        max_gap = {k: round(1000 * v, 1) for k, v in gaps.max_gap.items()}
        stalls = sum(n for k, n in gaps.over.items())
        stream_gaps = [v for k, v in max_gap.items() if not k.endswith("/stats")]
    result = {
        "benchmark": "soak", "quick": args.quick, "duration_s": duration, "warmup_s": warmup,
        "load": {"streams": args.streams, "rate_hz": args.rate_hz, "frames_per_s_offered": frames_per_s,
                 "recorder_msgs_per_s_offered": frames_per_s * (1 + len(PRIMITIVES)),
                 "rated_recorder_msgs_per_s": RATED_RECORDER_MSGS_PER_S,
                 "factor": round(frames_per_s * (1 + len(PRIMITIVES)) / RATED_RECORDER_MSGS_PER_S, 2),
                 "frames_per_s_sent": round(gen_out["sent"] / gen_out["elapsed_s"] + 100.0, 1)},
        "rss_mb": rss, "rss_growth_pct_max": growth_max,
        "max_gap_ms": max_gap, "stalls_over_100ms": stalls, "max_stall_ms": max(stream_gaps, default=0.0),
        "drops": {**classifiers, "recorder/recorder": recorder, "all_counted": all_counted,
                  "in_flight_tolerance": tolerance},
        "performs": performs, "load_average_1min": round(os.getloadavg()[0], 2),
        "targets": {"rss_growth_pct_max": 10.0, "max_stall_ms": STALL_MS, "all_counted": True},
    }
    result["met"] = bool(growth_max <= 10.0 and stalls == 0 and all_counted)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
