"""Benchmark of ``ares record``: sustained messages/s into MCAP, losses, and Rerun logging rate.

A real recorder process records a real Zenoh router (in this process) fed by real publishers
(congestion control BLOCK, so a loss can only be the recorder's):
1. paced: 10,000 msg/s for ``paced_seconds`` (half 132-DOF joint frames, half RecognitionResults);
2. ``bursts`` bursts of ``burst_messages`` joint frames each, as fast as the publisher can push them.
Then SIGTERM; the MCAP is read back and every (topic, seq) counted.

Keys of the JSON object (the last line printed):

* ``benchmark``: "recorder".
* ``msgs_per_s``: the recorder's sustained rate into MCAP: median over the bursts of
  burst_messages / (time from the burst's first publish until the recorder's own stats say all
  were written); ``burst_msgs_per_s_trials``: each burst's rate; ``burst_publish_msgs_per_s``:
  median rate at which this process handed a burst to Zenoh.
* ``lost``: messages sent (paced and bursts) that are not in the MCAP file after SIGTERM, by
  (topic, sequence number).
* ``paced_rate_msgs_per_s``: the rate the paced phase actually sent; ``paced_messages``,
  ``burst_messages``, ``bursts``: how much was sent.
* ``recorder_cpu_us_per_msg``: CPU µs (all the recorder's threads) per burst message, median.
* ``rrd_msgs_per_s``: messages/s through the Rerun logger into an .rrd in this process (joint
  frames 1:1 with recognition results, ``rrd_messages`` of them; robot posed at ``rrd_robot_hz``;
  ``rrd_bytes`` written) — no target, for information.
* ``dof``, ``mcap_bytes``, ``recorder_exit_code`` (of the SIGTERM), ``load_average_1min``.
* ``target_msgs_per_s``, ``target_lost``, ``met``: msgs_per_s ≥ 10,000 with lost = 0 and exit 0.
* ``quick``: true for ``--quick`` (0.5 s paced, one burst of 5,000, 2,000 Rerun messages: a smoke test).

Run: ``.venv/bin/python benchmarks/recorder.py [--quick]``
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np
import psutil
import zenoh

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from mcap.reader import make_reader  # noqa: E402

from shared import ares, keys  # noqa: E402
from shared.bus import client_config, open_router, open_session  # noqa: E402
from shared.codec import JointState, decode_message, encode_joint_state, encode_message  # noqa: E402
from shared.messages import RecognitionResult, ServiceStats  # noqa: E402

TARGET_MSGS_PER_S = 10_000
PACED_RATE = 10_000
RNG = np.random.default_rng(8)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def joint_payload(i: int, pos: np.ndarray) -> bytes:
    pos[:] = np.sin(0.01 * i + np.arange(132) * 0.1)  # smooth, joint-like values
    return encode_joint_state(JointState(ares.DOF_NAMES, pos, stamp=i * 0.01, seq=i, stream=ares.ROBOT),
                              names_inline=(i % 100 == 0))


def recognition_payload(i: int) -> bytes:
    p = float(RNG.uniform())
    return encode_message(RecognitionResult(source="robot", stream="ares", primitive="jab", seq=i, stamp=i * 0.01,
                                            probability=p, log_likelihood_ratio=float(np.log(p / (1 - p + 1e-12) + 1e-12)),
                                            decision=p > 0.5, phase=0.5, n=2, frames=i))


def wait_matching(pub: zenoh.Publisher, timeout: float = 15.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        status = pub.matching_status
        if bool(getattr(status, "matching", status)):
            return
        time.sleep(0.02)
    raise RuntimeError("the recorder never subscribed")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="0.5 s paced, one burst of 5,000 (smoke test)")
    args = parser.parse_args(argv)
    paced_seconds, burst_messages, bursts, rrd_messages = (0.5, 5_000, 1, 2_000) if args.quick else (3.0, 40_000, 3, 20_000)
    tmp = Path(tempfile.mkdtemp(prefix="ares-bench-recorder-"))
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_router(endpoint)
    session = open_session(client_config(endpoint))
    mcap_path = tmp / "bench.mcap"
    written = {"n": 0}

    def on_stats(sample: zenoh.Sample) -> None:
        stats = decode_message(ServiceStats, sample.payload.to_bytes())
        written["n"] = max(written["n"], stats.counters.get("written", 0))

    stats_sub = session.declare_subscriber("service/recorder/*/stats", on_stats)
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.recorder", "--connect", endpoint, "--mcap", str(mcap_path),
         "--keys", "robot/**", "recognition/**", "--no-liveliness", "--stats-period-s", "0.05",
         "--log-level", "WARNING"],
        cwd=REPO, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    block = zenoh.CongestionControl.BLOCK  # losses can then only be the recorder's
    joints = session.declare_publisher(keys.joint_states(ares.ROBOT), congestion_control=block)
    recog = session.declare_publisher(keys.recognition("robot", ares.ROBOT, "jab"), congestion_control=block)
    wait_matching(joints)
    wait_matching(recog)
    time.sleep(0.3)

    pos = np.zeros(132)
    sent: Counter[str] = Counter()
    n_paced = int(PACED_RATE * paced_seconds)
    base = n_paced // 2
    # Payloads are encoded up front, so the publisher (which shares the two cores) costs little
    # and the figures are the recorder's.
    paced = [(joint_payload(i, pos), recognition_payload(i)) for i in range(base)]
    burst = [joint_payload(i, pos) for i in range(base, base + burst_messages)]
    # 1. paced at 10 kHz: a joint frame and a recognition result every 200 µs
    t0 = time.perf_counter()
    for i, (jp, rp) in enumerate(paced):
        joints.put(jp)
        recog.put(rp)
        target = t0 + (2 * i + 2) / PACED_RATE
        while time.perf_counter() < target:
            pass
    paced_elapsed = time.perf_counter() - t0
    sent["paced"] = 2 * (n_paced // 2)
    # let the recorder catch up so the burst is timed on its own
    deadline = time.monotonic() + 30
    while written["n"] < sent["paced"] and time.monotonic() < deadline:
        time.sleep(0.01)

    # 2. bursts of joint frames, as fast as the publisher goes; the median of bursts is reported
    rates, publish_rates, cpu_us = [], [], []
    recorder_ps = psutil.Process(proc.pid)
    goal = sent["paced"]
    for trial in range(bursts):
        offset = trial * burst_messages
        payloads = burst if trial == 0 else [joint_payload(base + offset + k, pos) for k in range(burst_messages)]
        goal += burst_messages
        cpu0 = recorder_ps.cpu_times()
        t_burst = time.perf_counter()
        for payload in payloads:
            joints.put(payload)
        publish_s = time.perf_counter() - t_burst
        deadline = time.monotonic() + 120
        while written["n"] < goal and time.monotonic() < deadline:
            time.sleep(0.005)
        rates.append(burst_messages / (time.perf_counter() - t_burst))
        cpu1 = recorder_ps.cpu_times()
        cpu_us.append((cpu1.user + cpu1.system - cpu0.user - cpu0.system) / burst_messages * 1e6)
        publish_rates.append(burst_messages / publish_s)
    sent["burst"] = bursts * burst_messages

    proc.terminate()
    code = proc.wait(60)
    stats_sub.undeclare()
    session.close()
    router.close()

    seqs: dict[str, set[int]] = {}
    with open(mcap_path, "rb") as fh:
        for _schema, channel, message in make_reader(fh).iter_messages():
            seqs.setdefault(channel.topic, set()).add(message.sequence)
    got_joint = len(seqs.get(keys.joint_states(ares.ROBOT), set()))
    got_recog = len(seqs.get(keys.recognition("robot", ares.ROBOT, "jab"), set()))
    lost = (n_paced // 2 + sent["burst"] - got_joint) + (n_paced // 2 - got_recog)
    msgs_per_s = float(np.median(rates))

    rrd = rerun_rate(tmp, rrd_messages)
    result = {
        "benchmark": "recorder",
        "msgs_per_s": round(msgs_per_s, 1),
        "lost": int(lost),
        "rrd_msgs_per_s": rrd.get("rrd_msgs_per_s"),
        "paced_rate_msgs_per_s": round(sent["paced"] / paced_elapsed, 1),
        "burst_msgs_per_s_trials": [round(r, 1) for r in rates],
        # CPU the recorder spends per message (all its threads): independent of how loaded the
        # shared machine is, unlike the wall-clock rate above
        "recorder_cpu_us_per_msg": round(float(np.median(cpu_us)), 1),
        "load_average_1min": round(os.getloadavg()[0], 2),
        "burst_publish_msgs_per_s": round(float(np.median(publish_rates)), 1),
        "burst_messages": burst_messages,
        "bursts": bursts,
        "paced_messages": sent["paced"],
        "dof": ares.DOF_COUNT,
        "mcap_bytes": mcap_path.stat().st_size,
        "recorder_exit_code": code,
        **{k: v for k, v in rrd.items() if k != "rrd_msgs_per_s"},
        "target_msgs_per_s": TARGET_MSGS_PER_S,
        "target_lost": 0,
        "met": bool(msgs_per_s >= TARGET_MSGS_PER_S and lost == 0 and code == 0),
        "quick": args.quick,
    }
    print(json.dumps(result))
    return 0


def rerun_rate(tmp: Path, messages: int) -> dict:
    """Messages/s through the Rerun logger into an .rrd (no target; reported for information)."""
    from shared.recording.rerun_log import rrd_throughput

    return rrd_throughput(tmp / "bench.rrd", messages)


if __name__ == "__main__":
    sys.exit(main())
