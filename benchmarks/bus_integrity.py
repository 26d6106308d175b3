"""Benchmark of the bus's integrity: does every joint frame arrive byte for byte as it was sent, when a
publisher closes its session while its link is congested?

Three times at 20k frames/s the classifier rejected a finite frame as NaN (docs/classifier-service.md,
"Torn frames"): a frame torn by the transport, its tail replaced by the next batch of the wire. This
benchmark reproduces the conditions without the service: ``benchmarks/classifier_service.py``'s own
publisher (50 streams round robin, Zenoh's default congestion control DROP) connects straight to a
subscriber in this process (no router), which drains a bounded FIFO channel of 8,192 frames as the
classifier does but slowly (a busy wait of ``--busy-us`` per frame, holding the GIL as its work
does), so the link stays congested. The publisher runs ``--runs`` times (each run a session that
closes ``--linger-s`` after its last put); every payload received is compared with the frame that
was sent (all bytes but the send stamp, which must be finite).

Keys of the JSON object (the last line printed):

* ``benchmark``: "bus_integrity"; ``quick``: true for ``--quick`` (2 short runs at a low rate: a
  smoke test whose figures mean nothing).
* ``runs``, ``seconds_per_run``, ``rate``, ``streams``, ``busy_us``, ``linger_s``, ``congestion``: what
  was asked (``congestion``: the publisher's, ``drop`` by default as the simulator and replayer).
  With ``block`` the publisher's put waits for room, so ``rate`` is what it is asked, not what it sends.
* ``sent``: frames the publisher put; ``received``: payloads the subscriber got; ``lost``: sent −
  received (dropped by congestion control: expected, not torn); ``lost_tail``: those of them after
  their stream's last frame received in its run (where no later seq shows a gap).
* ``torn``: payloads received that differ from the frame sent (length, or any byte but the stamp).
  ``torn_rejected``: those the codec rejects (the NaN rejections seen); ``torn_accepted``: those it
  decodes as a valid frame with other values (silently wrong data downstream).
* ``torn_near_end``: torn payloads among the last ``end_window_s`` (0.5 s) of their run's frames.
* ``tears``: the first 5 torn payloads: ``run``, ``key``, ``seq``, ``frames_before_end`` (of its
  stream in its run), ``offset`` (first byte that differs), ``batch_header_at`` (where, from that
  offset, the payload holds a Zenoh batch start: a 2-byte length and a FRAME header, else null),
  ``frame_header_at`` (where it holds another joint frame's header, else null), ``code`` (the
  codec's error code, or null when it accepted the frame).
* ``load_average_1min``: ``before`` and ``after``; ``wall_s``: the run's seconds.

Run: ``.venv/bin/python benchmarks/bus_integrity.py [--quick] [--runs N] [--linger-s S]``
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
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import zenoh  # noqa: E402

from shared import ares  # noqa: E402
from shared.bus import free_tcp_endpoint, open_session  # noqa: E402
from shared.codec import MAGIC, VERSION, CodecError, JointState, LayoutRegistry, decode_joint_state, encode_joint_state  # noqa: E402
from shared.config import BusConfig  # noqa: E402

PUBLISHER = REPO / "benchmarks" / "classifier_service.py"
STREAMS = 50
QUEUE = 8192
MAX_BATCH = 4096  # the classifier's --max-batch
END_WINDOW_S = 0.5
FRAME_HEADER = MAGIC + bytes([VERSION, 0])  # magic, version, kind "state"


def batch_header_at(p: bytes, start: int) -> int | None:
    """The first offset ≥ start where ``p`` holds a Zenoh stream batch start: a plausible 2-byte
    length, then a transport FRAME header (id 0x05, flag bits above it)."""
    for i in range(start, len(p) - 2):
        if p[i + 2] & 0x1F == 0x05 and 64 <= int.from_bytes(p[i:i + 2], "little") <= 65535:
            return i
    return None


class Checker:
    """Drains the subscriber's channel like the classifier (batches of up to MAX_BATCH, busy work per
    frame) and compares every payload with the frame that was sent."""

    def __init__(self, templates: list[bytes], busy_us: float) -> None:
        self.templates, self.busy_us = templates, busy_us
        self.received = 0
        self.last: dict[str, int] = {}  # the highest seq received per key
        self.torn: list[dict] = []
        self.stop = threading.Event()
        self.registry = LayoutRegistry()
        self.registry.register(ares.DOF_NAMES, pin=True)

    def drain(self, handler) -> None:
        while not self.stop.is_set():
            first = handler.try_recv()
            if first is None:
                time.sleep(0.001)
                continue
            batch = [first]
            while len(batch) < MAX_BATCH and (s := handler.try_recv()) is not None:
                batch.append(s)
            pairs = [(str(s.key_expr), s.payload.to_bytes()) for s in batch]
            until = time.perf_counter() + self.busy_us * 1e-6 * len(batch)
            while time.perf_counter() < until:  # the consumer's work, holding the GIL
                pass
            for key, p in pairs:
                self.check(key, p)

    def check(self, key: str, p: bytes) -> None:
        self.received += 1
        seq = int.from_bytes(p[8:16], "little", signed=True) if len(p) >= 16 else -1
        if seq > self.last.get(key, -1):
            self.last[key] = seq
        want = self.templates[seq % len(self.templates)] if seq >= 0 else b""
        stamp = np.frombuffer(p, "<f8", 1, 16)[0] if len(p) >= 24 else np.nan
        if len(p) == len(want) and p[:8] == want[:8] and p[24:] == want[24:] and np.isfinite(stamp):
            return
        offset = next((i for i in range(min(len(p), len(want))) if not 8 <= i < 24 and p[i] != want[i]),
                      min(len(p), len(want)))
        try:
            decode_joint_state(p, self.registry)
            code = None
        except CodecError as exc:
            code = exc.code
        at = p.find(FRAME_HEADER, max(1, offset))
        self.torn.append({"key": key, "seq": seq, "offset": offset, "batch_header_at": batch_header_at(p, offset),
                          "frame_header_at": None if at < 0 else at, "code": code})


def publish(endpoint: str, frames: Path, rate: float, duration: float, prefix: str, linger_s: float,
            congestion: str) -> dict:
    out = subprocess.run([sys.executable, str(PUBLISHER), "--publisher", "--endpoint", endpoint, "--frames", str(frames),
                          "--rate", str(rate), "--streams", str(STREAMS), "--duration", str(duration), "--prefix", prefix,
                          "--congestion", congestion, "--linger-s", str(linger_s)],
                         cwd=REPO, capture_output=True, text=True, timeout=duration + linger_s + 120)
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith("{")]
    if out.returncode != 0 or not lines:
        raise RuntimeError(f"publisher failed ({out.returncode}): {out.stdout[-1000:]} {out.stderr[-2000:]}")
    return json.loads(lines[-1])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--runs", type=int, default=12, help="publisher sessions, one after the other")
    parser.add_argument("--seconds", type=float, default=4.0, help="seconds of sending per run")
    parser.add_argument("--rate", type=float, default=20_000.0, help="frames/s over all streams")
    parser.add_argument("--busy-us", type=float, default=150.0, help="the consumer's work per frame, µs")
    parser.add_argument("--linger-s", type=float, default=0.2, help="seconds between a run's last put and its close")
    parser.add_argument("--congestion", choices=("drop", "block"), default="drop", help="the publisher's congestion control")
    parser.add_argument("--quick", action="store_true", help="2 runs of 1 s at 2,000 frames/s (smoke test)")
    args = parser.parse_args()
    if args.quick:
        args.runs, args.seconds, args.rate, args.busy_us = 2, 1.0, 2000.0, 20.0
    wall0, load_before = time.monotonic(), os.getloadavg()[0]
    sys.path.insert(0, str(REPO / "benchmarks"))
    from classifier_service import frames_for  # the publisher's frames, as in that benchmark

    tmp = Path(tempfile.mkdtemp(prefix="ares-bench-integrity-"))
    frames = tmp / "frames.npy"
    np.save(frames, frames_for())
    templates = [encode_joint_state(JointState(ares.DOF_NAMES, q, stream="bench"), names_inline=False)
                 for q in np.load(frames)]
    endpoint = free_tcp_endpoint()
    session = open_session(BusConfig(connect=[], listen=[endpoint]))  # the publisher connects straight here
    sub = session.declare_subscriber("mocap/*/joint_states", zenoh.handlers.FifoChannel(QUEUE))
    checker = Checker(templates, args.busy_us)
    worker = threading.Thread(target=checker.drain, args=(sub.handler,), daemon=True)
    worker.start()
    sent, ends = 0, {}
    try:
        for run in range(args.runs):
            prefix = f"r{run}s"
            res = publish(endpoint, frames, args.rate, args.seconds, prefix, args.linger_s, args.congestion)
            sent += res["sent"]
            for i, n in enumerate(res["per_stream"]):
                ends[f"mocap/{prefix}{i:02d}/joint_states"] = (run, n)
        idle_since, seen = time.monotonic(), -1
        while time.monotonic() - idle_since < 2.0:  # drain what is queued
            if checker.received != seen:
                seen, idle_since = checker.received, time.monotonic()
            time.sleep(0.05)
    finally:
        checker.stop.set()
        worker.join(10)
        sub.undeclare()
        session.close()
        frames.unlink()
        tmp.rmdir()
    window = END_WINDOW_S * args.rate / STREAMS
    for t in checker.torn:
        run, n = ends.get(t["key"], (None, None))
        t["run"], t["frames_before_end"] = run, None if n is None else n - 1 - t["seq"]
    torn = checker.torn
    print(json.dumps({
        "benchmark": "bus_integrity", "quick": args.quick, "runs": args.runs, "seconds_per_run": args.seconds,
        "rate": args.rate, "streams": STREAMS, "busy_us": args.busy_us, "linger_s": args.linger_s,
        "congestion": args.congestion,
        "sent": sent, "received": checker.received, "lost": sent - checker.received,
        "lost_tail": sum(n - 1 - checker.last.get(key, -1) for key, (_, n) in ends.items()), "torn": len(torn),
        "torn_rejected": sum(t["code"] is not None for t in torn), "torn_accepted": sum(t["code"] is None for t in torn),
        "torn_near_end": sum(t["frames_before_end"] is not None and 0 <= t["frames_before_end"] < window for t in torn),
        "end_window_s": END_WINDOW_S,
        "tears": [{k: t[k] for k in ("run", "key", "seq", "frames_before_end", "offset", "batch_header_at",
                                     "frame_header_at", "code")} for t in torn[:5]],
        "load_average_1min": {"before": round(load_before, 2), "after": round(os.getloadavg()[0], 2)},
        "wall_s": round(time.monotonic() - wall0, 1),
    }))
    return 0


if __name__ == "__main__":
    sys.exit(main())
