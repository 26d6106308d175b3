"""Fuzz a running stack over Zenoh: ``--payloads`` mutated messages (default 100,000) at every key a
service listens to, then check that every service is alive and still right on good input.

Starts a router (in this process), the recorder, the simulator (real time), the controller and one
classifier per primitive as processes (not supervised: a crash must show, not be restarted). One
session then sends payloads made from valid templates of every kind — joint states (the robot's
and mocap streams, new layouts), joint commands, perform requests (queries), and every JSON message
type on its key — each mutated by a seeded generator: bit flips, truncation, random bytes, header
fields set to hostile values (stamp 1e300/NaN/inf/negative, seq 2^62, joint counts), JSON fields
replaced by huge numbers, long strings, deep nesting, wrong types, 1.5 MiB payloads. Publishers use
congestion control BLOCK, so what is sent is delivered (nothing is dropped on the way).

Then good input: a perform request must finish; a jab exemplar replayed as a mocap stream must get
one result per frame from every classifier, and the jab classifier must recognize it; after SIGTERM
every process exits 0 and the MCAP file reads back.

Keys of the JSON object (the last line printed):

* ``benchmark``: "fuzz"; ``quick``: true for ``--quick`` (3,000 payloads, two classifiers).
* ``payloads_sent``: mutated payloads sent (puts and queries); ``by_kind``: how many of each
  template kind; ``queries_answered``: perform queries that got a reply (every reply a rejection
  or an acceptance, never a crash).
* ``rejected``: per service (``service/instance``), its ``error.<code>`` counters (stats): every
  rejection, by code; ``rejected_total``: their sum; ``reported_total``: the sum of the counts its
  ErrorReports carried as received here (reports travel with congestion control DROP, so on a
  loaded bus some may be lost; the counters are exact).
* ``alive``: per service, whether its process still ran and its liveliness token was up after the
  fuzzing; ``all_alive``.
* ``good_perform``: the end event kind of a perform request sent after the fuzzing ("finished").
* ``good_results``: per classifier, results received for the good mocap stream (``GOOD_FRAMES``
  = 120 frames: the guard held 0.5 s, a jab, the guard);
  ``jab_recognized_fraction``: fraction of the jab's own frames the jab classifier decided were a jab.
* ``mcap``: ``readable`` (the file reads back to the end), ``messages``, ``raw`` (kept on ``_raw/``
  topics with the reason) after the recorder's clean stop.
* ``exit_codes``: of every service after SIGTERM.
* ``elapsed_s``: fuzzing time; ``payloads_per_s``; ``load_average_1min``.
* ``targets``, ``met``: all alive, good perform finished, every classifier 120 results, jab
  recognized on ≥ half the frames, the MCAP readable, every exit code 0, ≥ 100,000 payloads
  (not required of ``--quick``).

Run: ``.venv/bin/python benchmarks/fuzz.py [--payloads 100000] [--seed 13] [--quick]``
"""

from __future__ import annotations

import argparse
import json
import os
import struct
import sys
import tempfile
import time
from collections import Counter, deque
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _harness import member_key, running_stack  # noqa: E402

import numpy as np  # noqa: E402
import zenoh  # noqa: E402
from mcap.reader import make_reader  # noqa: E402

from shared import ares, keys  # noqa: E402
from shared.codec import JointCommand, JointState, encode_joint_command, encode_joint_state, encode_message  # noqa: E402
from shared.control.client import perform  # noqa: E402
from shared.messages import (ControllerEvent, DecisionEvent, ErrorReport, PerformRequest, Prediction,  # noqa: E402
                             RecognitionBatch, RecognitionResult, ServiceStats)

GOOD_FRAMES = 120  # the good stream after the fuzzing (good_stream)
HOSTILE_FLOATS = [1e300, -1e300, float("nan"), float("inf"), -float("inf"), -1.0, 2.0**64, 5e-324, 0.0]
HOSTILE_INTS = [2**62, 2**63 - 1, -(2**63), -1, 2**53, 2**32, 0]
HOSTILE_JSON = [1e300, -1e300, 2**62, -1, "x" * 100_000, "j" * 65, None, [], {}, True, "NaN", [[[[]]]] * 10]


class Mutator:
    """Seeded mutations of valid templates (binary joint frames, JSON messages)."""

    def __init__(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)
        self.layouts = 0

    def choice(self, items):
        return items[int(self.rng.integers(len(items)))]

    def binary(self, data: bytes) -> bytes:
        r = self.rng
        buf = bytearray(data)
        op = int(r.integers(8))
        if op == 0:  # bit flips
            for _ in range(int(r.integers(1, 9))):
                i = int(r.integers(len(buf)))
                buf[i] ^= 1 << int(r.integers(8))
        elif op == 1:  # truncate
            buf = buf[:int(r.integers(len(buf)))]
        elif op == 2:  # random bytes
            return r.bytes(int(r.integers(0, 600)))
        elif op == 3:  # hostile stamp
            struct.pack_into("<d", buf, 16, float(self.choice(HOSTILE_FLOATS)))
        elif op == 4:  # hostile seq
            struct.pack_into("<q", buf, 8, int(self.choice(HOSTILE_INTS)))
        elif op == 5:  # hostile joint count / flags / kind
            field = int(r.integers(3))
            if field == 0:
                struct.pack_into("<H", buf, 6, int(r.integers(65536)))
            else:
                buf[3 + field - 1] = int(r.integers(256))
        elif op == 6:  # overwrite a run of bytes
            i = int(r.integers(len(buf)))
            buf[i:i + 8] = r.bytes(8)
        else:  # append garbage
            buf += r.bytes(int(r.integers(1, 64)))
        return bytes(buf)

    def json(self, data: bytes) -> bytes:
        r = self.rng
        op = int(r.integers(7))
        if op == 0:
            return self.binary(data)  # byte-level damage: usually not JSON any more
        obj = json.loads(data)
        if op == 1 and obj:  # a field to a hostile value
            obj[self.choice(list(obj))] = self.choice(HOSTILE_JSON)
        elif op == 2 and obj:  # drop a field
            obj.pop(self.choice(list(obj)))
        elif op == 3:  # an unknown field
            obj["unexpected"] = self.choice(HOSTILE_JSON)
        elif op == 4:  # nesting
            depth = int(r.integers(30, 3000))
            return json.dumps(obj)[:-1].encode() + b', "deep": ' + b"[" * depth + b"]" * depth + b"}"
        elif op == 5 and r.random() < 0.02:  # rarely: over the 1 MiB JSON limit (under the transport's 2 MiB)
            obj["padding"] = "p" * (3 << 19)
        else:  # a numeric field to a float edge written the way JSON cannot (NaN, Infinity)
            text = json.dumps(obj)
            return text.replace("0.5", self.choice(["NaN", "Infinity", "-Infinity", "1e999"]), 1).encode()
        return json.dumps(obj).encode()

    def new_layout(self) -> bytes:
        """A frame announcing a layout never seen before (the memory attack of finding 5)."""
        self.layouts += 1
        names = tuple(f"fuzz{self.layouts}_{k}" for k in range(int(self.rng.integers(1, 9))))
        return encode_joint_state(JointState(names, self.rng.normal(size=len(names)), stamp=0.01 * self.layouts,
                                             seq=self.layouts, stream="fuzz"))


def templates() -> dict[str, tuple[str, bytes, str]]:
    """kind -> (key, valid payload, 'binary' | 'json' | 'query')."""
    q = np.zeros(ares.DOF_COUNT)
    state = encode_joint_state(JointState(ares.DOF_NAMES, q, np.zeros(ares.DOF_COUNT), stamp=1.0, seq=100,
                                          stream="ares"), names_inline=False)
    state_names = encode_joint_state(JointState(ares.DOF_NAMES, q, stamp=1.0, seq=100, stream="ares"))
    command = encode_joint_command(JointCommand(("r_elbow_z", "l_shoulder_x"), np.array([0.3, -0.2]),
                                                kp=np.array([50.0, 50.0]), stamp=1.0, seq=5, stream="ares"))
    result = RecognitionResult(source="mocap", stream="fuzz", primitive="jab", seq=1, stamp=0.5, probability=0.5,
                               log_likelihood_ratio=0.5, decision=False, phase=0.5, n=2, frames=1)
    return {
        "robot_joint_states": (keys.joint_states("ares"), state, "binary"),
        "robot_joint_states_names": (keys.joint_states("ares"), state_names, "binary"),
        "mocap_joint_states": (keys.mocap_joint_states("fuzz"), state, "binary"),
        "joint_commands": (keys.joint_commands("ares"), command, "binary"),
        "perform": (keys.perform("ares"), encode_message(PerformRequest(primitive="jab", duration_s=0.5)), "query"),
        "events": (keys.events("ares"), encode_message(ControllerEvent(kind="started", id="f", primitive="jab",
                                                                       sim_time=0.5)), "json"),
        "recognition": (keys.recognition("mocap", "fuzz", "jab"), encode_message(result), "json"),
        "recognition_batch": (keys.recognition_batch("mocap", "fuzz"), encode_message(RecognitionBatch(
            source="mocap", stream="fuzz", instance="f", model="tracking", primitives=["jab", "hook"], counter=1,
            seq=[1, 2], stamp=[0.5, 0.51], frames=[1, 2], probability=[[0.5, 0.1], [0.6, 0.1]],
            log_likelihood_ratio=[[0.5, -1.0], [0.6, -1.0]], decision=[[False, False], [True, False]],
            phase=[[0.5, 0.1], [0.55, 0.1]])), "json"),
        "decision": (keys.recognition_events("mocap", "fuzz", "jab"), encode_message(DecisionEvent(
            source="mocap", stream="fuzz", primitive="jab", seq=1, stamp=0.5, decision=True, probability=0.5)), "json"),
        "prediction": (keys.prediction("mocap", "fuzz", "jab"), encode_message(Prediction(
            source="mocap", stream="fuzz", primitive="jab", seq=1, stamp=0.5, params=[0.5], phase=0.5,
            residual_rad=0.5, dofs=["r_elbow_x"], times=[0.5], positions=[[0.5]])), "json"),
        "errors": ("robot/ares/errors", encode_message(ErrorReport(service="f", code="c", detail="d", wall_time=0.5)),
                   "json"),
        "stats": ("service/fuzz/f/stats", encode_message(ServiceStats(service="fuzz", instance="f", wall_time=0.5,
                                                                       uptime_s=0.5)), "json"),
    }


def fuzz(session, n: int, seed: int) -> tuple[Counter, int, float]:
    """Send n mutated payloads; returns (sent by kind, queries answered, seconds)."""
    mut = Mutator(seed)
    tmpl = templates()
    kinds = list(tmpl) + ["new_layout"]
    weights = np.array([3, 1, 3, 3, 0.3, 1, 1, 1, 1, 1, 1, 1, 1.5])  # the hot paths more often
    weights /= weights.sum()
    block = zenoh.CongestionControl.BLOCK
    pubs = {kind: session.declare_publisher(key, congestion_control=block)
            for kind, (key, _, how) in tmpl.items() if how != "query"}
    pubs["new_layout"] = session.declare_publisher(keys.mocap_joint_states("fuzzlayouts"), congestion_control=block)
    time.sleep(1.0)  # declarations reach every service
    sent: Counter = Counter()
    pending: deque = deque()
    answered = 0

    def collect(block_on_oldest: bool) -> int:
        got = 0
        while pending and (block_on_oldest or len(pending) > 64):
            handler = pending.popleft()
            got += sum(1 for r in handler if r.ok is not None)
            block_on_oldest = False
        return got

    picks = mut.rng.choice(len(kinds), size=n, p=weights)
    t0 = time.monotonic()
    for i in picks:
        kind = kinds[int(i)]
        if kind == "new_layout":
            pubs[kind].put(mut.new_layout())
        else:
            key, data, how = tmpl[kind]
            payload = mut.json(data) if how in ("json", "query") else mut.binary(data)
            if how == "query":
                pending.append(session.get(key, payload=payload, timeout=5.0))
                answered += collect(False)
            else:
                pubs[kind].put(payload)
        sent[kind] += 1
    while pending:
        answered += collect(True)
    return sent, answered, time.monotonic() - t0


def good_input(stack, probe, primitives) -> dict:
    """After the fuzzing: a perform that finishes, and a good mocap stream every classifier classifies."""
    out: dict = {}
    deadline = time.monotonic() + 30
    reply = None
    while time.monotonic() < deadline:  # the robot may still be settling back into the guard
        reply = perform(stack.session, "ares", PerformRequest(primitive="jab", duration_s=0.5, id="after-fuzz"), 10.0)
        if reply is not None and reply.accepted:
            break
        time.sleep(0.5)
    end = probe.end_of("after-fuzz", 30) if reply is not None and reply.accepted else None
    out["good_perform"] = end.kind if end is not None else (f"rejected: {reply.code}" if reply else "no reply")
    pub = stack.session.declare_publisher(keys.mocap_joint_states("goodcheck"),
                                          congestion_control=zenoh.CongestionControl.BLOCK)
    time.sleep(0.5)
    frames, times, labels = good_stream()
    for i, (q, t) in enumerate(zip(frames, times)):
        pub.put(encode_joint_state(JointState(ares.DOF_NAMES, q, stamp=float(t), seq=i, stream="goodcheck"),
                                   names_inline=i == 0))
        time.sleep(0.01)
    time.sleep(2.0)
    with probe.lock:
        got = {p: probe.results.get(("mocap", "goodcheck", p), []) for p in primitives}
    out["good_results"] = {p: len(r) for p, r in got.items()}
    jab = [r for r in got.get("jab", []) if labels[r.seq] == 0]  # the jab's own frames
    out["jab_recognized_fraction"] = round(float(np.mean([r.decision for r in jab])), 3) if jab else None
    return out


def good_stream() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """GOOD_FRAMES whole-body frames a user's stream would have: the guard held, a jab, the guard
    (kinematic, shared.recognition.synthetic), with their times and labels (0: the jab)."""
    from shared.primitive import PRIMITIVES_DIR, Primitive
    from shared.recognition.synthetic import Step, body_stream

    jab = Primitive.load(PRIMITIVES_DIR / "jab.json")
    middle = tuple(float(v) for v in jab.adverb_ranges.mean(axis=1))
    frames, times, labels = body_stream([jab], [Step("hold", 0.5), Step("move", 0.5, 0, adverbs=middle),
                                                Step("hold", 0.19)])
    assert len(frames) == GOOD_FRAMES, len(frames)
    return frames, times, labels


def read_mcap(path: Path) -> dict:
    messages = raw = 0
    try:
        with open(path, "rb") as fh:
            for _schema, channel, _message in make_reader(fh).iter_messages():
                messages += 1
                raw += channel.topic.startswith("_raw/")
        return {"readable": True, "messages": messages, "raw": raw}
    except Exception as exc:  # noqa: BLE001 - the point is to report it
        return {"readable": False, "messages": messages, "raw": raw, "error": f"{type(exc).__name__}: {exc}"}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--payloads", type=int, default=100_000, help="mutated payloads to send")
    parser.add_argument("--seed", type=int, default=13, help="seed of the mutations")
    parser.add_argument("--quick", action="store_true", help="3,000 payloads, two classifiers (smoke test)")
    parser.add_argument("--out", default=None, help="folder for logs and the MCAP (default: a temp folder)")
    args = parser.parse_args()
    n = 3_000 if args.quick else args.payloads
    primitives = ("jab", "hook") if args.quick else ares.PRIMITIVES
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="ares-fuzz-"))
    result: dict = {"benchmark": "fuzz", "quick": args.quick}
    with running_stack(out, primitives) as (stack, probe):
        sent, answered, elapsed = fuzz(stack.session, n, args.seed)
        time.sleep(2.0)  # the last error reports are folded into the next second's
        alive = {member_key(m): m.proc.poll() is None for m in stack.members}
        with stack._lock:
            tokens = set(stack._alive)
        for m in stack.members:
            alive[member_key(m)] = alive[member_key(m)] and f"service/{member_key(m)}" in tokens
        good = good_input(stack, probe, primitives)
        members = {member_key(m) for m in stack.members}
        with probe.lock:  # each service's own error.<code> counters: exact (reports may be dropped on the bus)
            rejected = {k: {c.removeprefix("error."): n for c, n in s.counters.items() if c.startswith("error.")}
                        for k, s in probe.stats.items() if k in members}
            reported = {k: sum(v.values()) for k, v in probe.errors.items() if k in members}
    codes = dict(stack.exit_codes)
    mcap = read_mcap(out / "run.mcap")
    targets = {"payloads": 100_000, "good_results_per_classifier": GOOD_FRAMES, "jab_recognized_fraction_min": 0.5}
    met = (all(alive.values()) and good["good_perform"] == "finished"
           and all(v == GOOD_FRAMES for v in good["good_results"].values())
           and (good["jab_recognized_fraction"] or 0) >= 0.5 and mcap["readable"]
           and all(c == 0 for c in codes.values()) and (args.quick or sum(sent.values()) >= 100_000))
    result.update({
        "payloads_sent": sum(sent.values()), "by_kind": dict(sent), "queries_answered": answered,
        "rejected": rejected, "rejected_total": sum(sum(v.values()) for v in rejected.values()),
        "reported_total": sum(reported.values()),
        "alive": alive, "all_alive": all(alive.values()), **good, "mcap": mcap, "exit_codes": codes,
        "elapsed_s": round(elapsed, 1), "payloads_per_s": round(sum(sent.values()) / elapsed, 1),
        "load_average_1min": round(os.getloadavg()[0], 2), "targets": targets, "met": bool(met),
    })
    print(f"logs and recording in {out}", file=sys.stderr)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
