"""Benchmark of ``ares record``: the classifier service's load (20k frames/s + results), bursts, Rerun.

A real recorder process records a real Zenoh router (in this process) fed by real publishers:
1. load: 50 streams of 132-DOF joint frames at 20,000 frames/s in all and, beside them, the
   classifier service's combined results (a RecognitionBatch of the five primitives per stream
   for every ``frames_per_result`` frames) for ``load_seconds``, with Zenoh's default congestion
   control DROP as the simulator and replayer use: what the recorder cannot take is lost, and
   counted (sequence gaps, and (topic, seq) missing from the file);
2. ``bursts`` bursts of ``burst_messages`` joint frames each, congestion control BLOCK, as fast as
   the publisher can push them (the most the recorder writes per second).
Then SIGTERM; the MCAP is read back and every (topic, seq) counted. The recorder runs with its
defaults (zstd chunks, Foxglove poses at 30 Hz per stream) on the keys mocap/** and
recognition/*/* (the combined results: subscribing to recognition/** would make every classifier
publish five per-primitive results a frame too).

Keys of the JSON object (the last line printed):

* ``benchmark``: "recorder".
* ``load``: phase 1: ``frames_sent``, ``results_sent``, ``sent_per_s`` (frames and results, as
  sent), ``frames_recorded``, ``results_recorded`` (distinct (topic, seq) of each in the file),
  ``kept_fraction`` (recorded / sent, both kinds), ``recorder_seq_gaps`` (frames the recorder's
  own gap count says it never got), ``writer_full`` (polls skipped because the writer was a full
  queue behind), ``cpu_us_per_msg`` (the recorder's CPU, all threads, per message sent),
  ``rss_mb`` (``start``, ``peak``, ``end`` of the phase), ``streams``, ``frames_per_result``.
* ``load_msgs_per_s_kept``: messages per second of phase 1 that are in the file.
* ``msgs_per_s``: the recorder's sustained rate into MCAP: median over the bursts of
  burst_messages / (time from the burst's first publish until the recorder's own stats say all
  were written); ``burst_msgs_per_s_trials``: each burst's rate; ``burst_publish_msgs_per_s``:
  median rate at which this process handed a burst to Zenoh.
* ``lost``: burst messages not in the MCAP file after SIGTERM, by (topic, sequence number).
* ``burst_messages``, ``bursts``: how much was sent in phase 2.
* ``recorder_cpu_us_per_msg``: CPU µs (all the recorder's threads) per burst message, median.
* ``rrd_msgs_per_s``: messages/s through the Rerun logger into an .rrd in this process (joint
  frames 1:1 with recognition results, ``rrd_messages`` of them; robot posed at ``rrd_robot_hz``;
  ``rrd_bytes`` written) — no target, for information.
* ``dof``, ``mcap_bytes``, ``recorder_exit_code``, ``load_average_1min``: joints per frame, the file's
  size, the recorder's exit code after SIGTERM, the 1-minute load average (``before``, ``after``).
* ``targets``, ``met``: ``kept_fraction`` = 1 (nothing lost at the load), ``rss_peak_mb`` ≤ 1,000
  (bounded), ``msgs_per_s`` ≥ 20,000 with lost = 0; ``met`` one boolean each, and exit 0 in all.
* ``quick``: true for ``--quick`` (1 s of load at 5,000 frames/s, one burst of 5,000, 2,000 Rerun
  messages: a smoke test).

Run: ``.venv/bin/python benchmarks/recorder.py [--quick] [--load-seconds 15]``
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

import numpy as np
import psutil
import zenoh

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from mcap.reader import make_reader  # noqa: E402

from shared import ares, keys  # noqa: E402
from shared.bus import client_config, free_tcp_endpoint, open_router, open_session  # noqa: E402
from shared.codec import JointState, decode_message, encode_joint_state  # noqa: E402
from shared.messages import ServiceStats  # noqa: E402
from shared.streams import BatchEncoder  # noqa: E402

PRIMITIVES = ("jab", "hook", "elbow", "shield", "uppercut")
TARGETS = {"kept_fraction": 1.0, "rss_peak_mb": 1000.0, "msgs_per_s": 20_000, "lost": 0}
STREAMS = 50
RNG = np.random.default_rng(8)


def joint_payload(i: int, pos: np.ndarray, stream: str = ares.ROBOT) -> bytes:
    pos[:] = np.sin(0.01 * i + np.arange(132) * 0.1)  # smooth, joint-like values
    return encode_joint_state(JointState(ares.DOF_NAMES, pos, stamp=i * 0.01, seq=i, stream=stream),
                              names_inline=(i % 100 == 0))


def wait_matching(pub: zenoh.Publisher, timeout: float = 15.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        status = pub.matching_status
        if bool(getattr(status, "matching", status)):
            return
        time.sleep(0.02)
    raise RuntimeError("the recorder never subscribed")


class Stats:
    """The recorder's latest counters (service/recorder/*/stats)."""

    def __init__(self, session: zenoh.Session) -> None:
        self.counters: dict[str, int] = {}
        self._sub = session.declare_subscriber("service/recorder/*/stats", self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        self.counters = dict(decode_message(ServiceStats, sample.payload.to_bytes()).counters)

    def get(self, name: str) -> int:
        return int(self.counters.get(name, 0))

    def close(self) -> None:
        self._sub.undeclare()


def load_phase(session: zenoh.Session, stats: Stats, proc: psutil.Process, rate: float, seconds: float,
               frames_per_result: int) -> tuple[dict, dict[str, int]]:
    """50 streams at ``rate`` frames/s in all, a RecognitionBatch per stream every
    ``frames_per_result`` of its frames, congestion control DROP; returns the counts and the
    (topic -> messages sent) table."""
    drop = zenoh.CongestionControl.DROP
    streams = [f"b{i:02d}" for i in range(STREAMS)]
    joint_pubs = [session.declare_publisher(keys.mocap_joint_states(s), congestion_control=drop) for s in streams]
    result_pubs = [session.declare_publisher(keys.recognition_batch("mocap", s), congestion_control=drop) for s in streams]
    for pub in (*joint_pubs, *result_pubs):
        wait_matching(pub)
    pos = np.zeros(132)
    # one template per stream; per frame only seq (bytes 8..16) and stamp (16..24) are patched
    templates = [bytearray(encode_joint_state(JointState(ares.DOF_NAMES, np.sin(np.arange(132) * 0.1 + k), stream=s),
                                              names_inline=False)) for k, s in enumerate(streams)]
    encoders = [BatchEncoder("mocap", s, "bench", "tracking", PRIMITIVES) for s in streams]
    k = len(PRIMITIVES)
    probability = RNG.uniform(0, 1, (frames_per_result, k))
    llr = np.log(probability / (1 - probability))
    decision = probability > 0.5
    phase = RNG.uniform(0, 1, (frames_per_result, k))
    seqs = [0] * STREAMS
    sent: dict[str, int] = defaultdict(int)
    rss = [proc.memory_info().rss]
    sampling = threading.Event()

    def sample_rss() -> None:
        while not sampling.wait(0.25):
            rss.append(proc.memory_info().rss)

    sampler = threading.Thread(target=sample_rss, daemon=True)
    sampler.start()
    cpu0 = proc.cpu_times()
    gaps0, full0 = stats.get("seq_gaps"), stats.get("writer_full")
    total = int(rate * seconds)
    n, results = 0, 0
    t0 = time.monotonic()
    while n < total:
        due = min(total, int((time.monotonic() - t0) * rate) + 1)
        while n < due:
            s = n % STREAMS
            seq = seqs[s]
            buf = templates[s]
            buf[8:16] = seq.to_bytes(8, "little")
            buf[16:24] = np.float64(seq * 0.01).tobytes()
            joint_pubs[s].put(bytes(buf))
            seqs[s] = seq + 1
            n += 1
            if (seq + 1) % frames_per_result == 0:
                first = seq + 1 - frames_per_result
                rows = np.arange(first, seq + 1)
                for payload in encoders[s].encode(rows, rows * 0.01, rows + 1, probability, llr, decision, phase):
                    result_pubs[s].put(payload)
                    results += 1
        ahead = t0 + n / rate - time.monotonic()
        if ahead > 0.0005:
            time.sleep(ahead)
    elapsed = time.monotonic() - t0
    # let the recorder take what is in flight (it cannot catch up on what was dropped)
    deadline, last = time.monotonic() + 30, -1
    while time.monotonic() < deadline:
        now = stats.get("written")
        if now == last:
            break
        last = now
        time.sleep(1.0)
    cpu1 = proc.cpu_times()
    sampling.set()
    sampler.join()
    rss.append(proc.memory_info().rss)
    for s, count in zip(streams, seqs):
        sent[keys.mocap_joint_states(s)] = count
        sent[keys.recognition_batch("mocap", s)] = encoders[streams.index(s)].counter
    for pub in (*joint_pubs, *result_pubs):
        pub.undeclare()
    counts = {
        "frames_sent": n, "results_sent": results, "sent_per_s": round((n + results) / elapsed, 1),
        "recorder_seq_gaps": stats.get("seq_gaps") - gaps0, "writer_full": stats.get("writer_full") - full0,
        "cpu_us_per_msg": round((cpu1.user + cpu1.system - cpu0.user - cpu0.system) / (n + results) * 1e6, 2),
        "rss_mb": {"start": round(rss[0] / 2**20, 1), "peak": round(max(rss) / 2**20, 1),
                   "end": round(rss[-1] / 2**20, 1)},
        "streams": STREAMS, "frames_per_result": frames_per_result, "seconds": round(elapsed, 2),
    }
    return counts, dict(sent)


def burst_phase(session: zenoh.Session, stats: Stats, proc: psutil.Process, burst_messages: int,
                bursts: int) -> tuple[dict, int]:
    """Bursts of joint frames on robot/ares, BLOCK, as fast as the publisher goes."""
    joints = session.declare_publisher(keys.joint_states(ares.ROBOT), congestion_control=zenoh.CongestionControl.BLOCK)
    wait_matching(joints)
    pos = np.zeros(132)
    rates, publish_rates, cpu_us = [], [], []
    for trial in range(bursts):
        base = trial * burst_messages
        payloads = [joint_payload(base + k, pos) for k in range(burst_messages)]
        goal = stats.get("written") + burst_messages
        cpu0 = proc.cpu_times()
        t_burst = time.perf_counter()
        for payload in payloads:
            joints.put(payload)
        publish_s = time.perf_counter() - t_burst
        deadline = time.monotonic() + 120
        while stats.get("written") < goal and time.monotonic() < deadline:
            time.sleep(0.005)
        rates.append(burst_messages / (time.perf_counter() - t_burst))
        cpu1 = proc.cpu_times()
        cpu_us.append((cpu1.user + cpu1.system - cpu0.user - cpu0.system) / burst_messages * 1e6)
        publish_rates.append(burst_messages / publish_s)
    joints.undeclare()
    return {"rates": rates, "publish_rates": publish_rates, "cpu_us": cpu_us}, bursts * burst_messages


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="1 s of load at 5,000 frames/s, one burst of 5,000 (smoke test)")
    parser.add_argument("--load-seconds", type=float, default=15.0, help="seconds of the 20k frames/s phase")
    parser.add_argument("--rate", type=float, default=20_000.0, help="frames/s of the load phase, all streams")
    parser.add_argument("--frames-per-result", type=int, default=2,
                        help="a stream's frames per RecognitionBatch (the service sends one per stream per processed run)")
    args = parser.parse_args(argv)
    if args.quick:
        args.load_seconds, args.rate = 1.0, 5_000.0
    burst_messages, bursts, rrd_messages = (5_000, 1, 2_000) if args.quick else (40_000, 3, 20_000)
    load_before = os.getloadavg()[0]
    tmp = Path(tempfile.mkdtemp(prefix="ares-bench-recorder-"))
    endpoint = free_tcp_endpoint()
    router = open_router(endpoint)
    session = open_session(client_config(endpoint))
    mcap_path = tmp / "bench.mcap"
    stats = Stats(session)
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.recorder", "--connect", endpoint, "--mcap", str(mcap_path),
         "--keys", "robot/**", "mocap/**", "recognition/*/*", "--no-liveliness", "--stats-period-s", "0.05",
         "--log-level", "WARNING"],
        cwd=REPO, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    recorder_ps = psutil.Process(proc.pid)
    try:
        if not _wait(lambda: "written" in stats.counters or proc.poll() is not None, 120) or proc.poll() is not None:
            raise RuntimeError("the recorder did not start")
        load, load_sent = load_phase(session, stats, recorder_ps, args.rate, args.load_seconds, args.frames_per_result)
        burst, burst_sent = burst_phase(session, stats, recorder_ps, burst_messages, bursts)
    finally:
        proc.terminate()
        code = proc.wait(120)
        stats.close()
        session.close()
        router.close()

    seqs: dict[str, set[int]] = defaultdict(set)
    with open(mcap_path, "rb") as fh:
        for _schema, channel, message in make_reader(fh).iter_messages(log_time_order=False):
            seqs[channel.topic].add(message.sequence)
    frames_rec = sum(len(seqs.get(t, ())) for t in load_sent if t.endswith("/joint_states"))
    results_rec = sum(len(seqs.get(t, ()) & set(range(1, load_sent[t] + 1))) for t in load_sent
                      if not t.endswith("/joint_states"))
    load.update(frames_recorded=frames_rec, results_recorded=results_rec,
                kept_fraction=round((frames_rec + results_rec) / max(1, load["frames_sent"] + load["results_sent"]), 6))
    got_burst = len(seqs.get(keys.joint_states(ares.ROBOT), set()))
    lost = burst_sent - got_burst
    msgs_per_s = float(np.median(burst["rates"]))

    rrd = rerun_rate(tmp, rrd_messages)
    met = {"kept_fraction": load["kept_fraction"] >= TARGETS["kept_fraction"],
           "rss_peak_mb": load["rss_mb"]["peak"] <= TARGETS["rss_peak_mb"],
           "msgs_per_s": bool(msgs_per_s >= TARGETS["msgs_per_s"] and lost == 0),
           "lost": lost == 0, "exit_code": code == 0}
    result = {
        "benchmark": "recorder",
        "load": load,
        "load_msgs_per_s_kept": round((frames_rec + results_rec) / load["seconds"], 1),
        "msgs_per_s": round(msgs_per_s, 1),
        "lost": int(lost),
        "rrd_msgs_per_s": rrd.get("rrd_msgs_per_s"),
        "burst_msgs_per_s_trials": [round(r, 1) for r in burst["rates"]],
        # CPU the recorder spends per message (all its threads): independent of how loaded the
        # shared machine is, unlike the wall-clock rate above
        "recorder_cpu_us_per_msg": round(float(np.median(burst["cpu_us"])), 1),
        "load_average_1min": {"before": round(load_before, 2), "after": round(os.getloadavg()[0], 2)},
        "burst_publish_msgs_per_s": round(float(np.median(burst["publish_rates"])), 1),
        "burst_messages": burst_messages,
        "bursts": bursts,
        "dof": ares.DOF_COUNT,
        "mcap_bytes": mcap_path.stat().st_size,
        "recorder_exit_code": code,
        **{k: v for k, v in rrd.items() if k != "rrd_msgs_per_s"},
        "targets": TARGETS,
        "met": met,
        "quick": args.quick,
    }
    mcap_path.unlink()
    print(json.dumps(result))
    return 0


def _wait(pred, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.05)
    return pred()


def rerun_rate(tmp: Path, messages: int) -> dict:
    """Messages/s through the Rerun logger into an .rrd (no target; reported for information)."""
    from shared.recording.rerun_log import rrd_throughput

    return rrd_throughput(tmp / "bench.rrd", messages)


if __name__ == "__main__":
    sys.exit(main())
