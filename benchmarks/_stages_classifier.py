"""CPU per frame of each stage of the classifier service's hot path, replayed in one process.

Real Zenoh samples (captured from a subscription on loopback) go through a real
``ClassifierService`` (five primitives, tracking model, its session on an in-process router, its
publishers real; nothing subscribes to its results, as in ``classifier_service.py``), and each
stage is run alone over the same frames: taking the key and payload from the samples, decoding,
the recognizer, publishing (encoding and putting the combined message), and the whole
``process()`` call. Times are the thread's CPU time (``time.thread_time_ns``) over many frames,
so another process taking the core does not count (load still costs caches).

Paths: ``frame`` (the 1 kHz latency path: one sample per ``process()`` call, one stream) back to
back, and again timed frame by frame with 1 ms of sleep between frames (``frame_path_1khz``:
caches as cold as at 1 kHz; the clock read's own cost subtracted), and ``block`` (saturation:
``--streams`` streams, ``--block`` frames each per call).

Run: ``.venv/bin/python benchmarks/_stages_classifier.py [--frames 4000] [--block 80] [--repeat 3]``
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
os.environ.setdefault("NUMBA_CACHE_DIR", str(REPO / ".cache" / "numba"))

import zenoh  # noqa: E402

from shared import ares  # noqa: E402
from shared.bus import client_config, free_tcp_endpoint, open_router, open_session  # noqa: E402
from shared.codec import JointState, encode_joint_state  # noqa: E402
from shared.config import load_config  # noqa: E402
from shared.streams import decode_block, decode_single  # noqa: E402
from services.classifier.main import ClassifierConfig, ClassifierService, build_vocabulary, load_primitives  # noqa: E402

PRIMITIVES = ("jab", "hook", "elbow", "shield", "uppercut")


def frames(count: int) -> np.ndarray:
    """(count, 132) frames performing the jab's first exemplar (the benchmark's stream)."""
    from shared.primitive import PRIMITIVES_DIR, Primitive

    jab = Primitive.load(PRIMITIVES_DIR / "jab.json")
    full = np.zeros((count, ares.DOF_COUNT))
    full[:, [ares.DOF_NAMES.index(d) for d in jab.dofs]] = jab.exemplar_trajectory(0, np.linspace(0.0, 1.0, count))
    return full


def capture(session: zenoh.Session, sender: zenoh.Session, streams: int, per_stream: int, prefix: str,
            t0: float) -> list[zenoh.Sample]:
    """Real samples: ``per_stream`` frames of each of ``streams`` streams, round robin, 1 ms apart."""
    total = streams * per_stream
    sub = session.declare_subscriber(f"mocap/{prefix}$*/joint_states", zenoh.handlers.FifoChannel(total + 16))
    pubs = [sender.declare_publisher(f"mocap/{prefix}{i:02d}/joint_states", congestion_control=zenoh.CongestionControl.BLOCK)
            for i in range(streams)]
    time.sleep(0.5)
    q = frames(200)
    for s in range(per_stream):
        payload = bytearray(encode_joint_state(JointState(ares.DOF_NAMES, q[s % len(q)], stream="bench"),
                                               names_inline=False))
        payload[8:16] = s.to_bytes(8, "little", signed=True)
        payload[16:24] = np.float64(t0 + s * 1e-3).tobytes()
        for p in pubs:
            p.put(bytes(payload))
    got = []
    deadline = time.monotonic() + 30
    while len(got) < total and time.monotonic() < deadline:
        sample = sub.handler.try_recv()
        if sample is None:
            time.sleep(0.01)
            continue
        got.append(sample)
    sub.undeclare()
    for p in pubs:
        p.undeclare()
    if len(got) != total:
        raise RuntimeError(f"captured {len(got)} of {total} samples")
    return got


def cpu_ns(fn) -> int:
    t = time.thread_time_ns()
    fn()
    return time.thread_time_ns() - t


def fresh(svc: ClassifierService) -> None:
    """Forget every stream (a replay starts each stream afresh: time must not go back)."""
    for state in list(svc.table.values()):
        svc._release(state)
    svc.table._states.clear()


def each_ns(fn, items, gap_s: float) -> float:
    """Mean thread CPU ns of fn(item), ``gap_s`` of sleep between items (caches go cold, as at 1 kHz),
    less the cost of reading the clock (measured on an empty call)."""
    clock, total = time.thread_time_ns, 0
    empty = []
    for _ in range(200):
        t = clock()
        empty.append(clock() - t)
    floor = float(np.median(empty))
    for item in items:
        t = clock()
        fn(item)
        total += clock() - t - floor
        time.sleep(gap_s)
    return total / len(items)


def frame_path_cold(svc: ClassifierService, samples: list, gap_s: float) -> dict:
    """The frame path's stages with ``gap_s`` between frames, each stage over the whole stream alone."""
    n = len(samples)
    out: dict[str, float] = {}
    compiled = svc.cfg.compiled
    fresh(svc)
    out["process"] = each_ns(lambda s: svc.process([s]), samples, gap_s) / 1e3
    svc.cfg.compiled = not compiled  # the other one-frame path, for comparison (streams are made afresh)
    fresh(svc)
    out["process_compiled_off" if compiled else "process_compiled_on"] = \
        each_ns(lambda s: svc.process([s]), samples, gap_s) / 1e3
    svc.cfg.compiled = compiled
    kp = [(str(s.key_expr), s.payload.to_bytes()) for s in samples]
    out["key+payload"] = each_ns(lambda s: (str(s.key_expr), s.payload.to_bytes()), samples, gap_s) / 1e3
    fresh(svc)
    key = kp[0][0]
    state = svc._stream(key)
    cache = state.extra.get("header")
    decoded = [decode_single(p, svc.mapper) for _, p in kp]
    out["decode"] = each_ns(lambda p: decode_single(p[1], svc.mapper, *(() if cache is None else (cache,))), kp,
                            gap_s) / 1e3
    push = svc.vocab.push
    out["recognizer"] = each_ns(lambda d: push(state.recognizer, d[2], d[1]), decoded, gap_s) / 1e3
    svc.vocab.reset(state.recognizer)
    results = [_copy(push(state.recognizer, q, t)) for _, t, q in decoded]
    one = getattr(svc, "_publish_one", None)
    counter = iter(range(1, n + 1))

    def publish(i: int) -> None:
        state.frames = next(counter)
        if one is None:
            svc._publish(key, state, np.array([decoded[i][0]], dtype=np.int64), np.array([decoded[i][1]]), results[i])
        else:
            one(key, state, decoded[i][0], decoded[i][1], results[i])
    out["publish"] = each_ns(publish, range(n), gap_s) / 1e3
    return {k: round(v, 2) for k, v in out.items()}


def frame_path(svc: ClassifierService, samples: list, repeat: int) -> dict:
    """One sample per process() call, and each stage over the same frames (µs of CPU per frame)."""
    n = len(samples)
    other = "process_compiled_off" if svc.cfg.compiled else "process_compiled_on"
    out: dict[str, list[float]] = {k: [] for k in ("process", other, "key+payload", "decode", "recognizer", "publish")}
    for _ in range(repeat):
        fresh(svc)
        out["process"].append(cpu_ns(lambda: [svc.process([s]) for s in samples]) / n / 1e3)
        svc.cfg.compiled = not svc.cfg.compiled
        fresh(svc)
        out[other].append(cpu_ns(lambda: [svc.process([s]) for s in samples]) / n / 1e3)
        svc.cfg.compiled = not svc.cfg.compiled
        keys_payloads = []
        out["key+payload"].append(cpu_ns(lambda: keys_payloads.extend(
            (str(s.key_expr), s.payload.to_bytes()) for s in samples)) / n / 1e3)
        decoded = []
        out["decode"].append(cpu_ns(lambda: decoded.extend(decode_single(p, svc.mapper) for _, p in keys_payloads))
                             / n / 1e3)
        fresh(svc)
        key = keys_payloads[0][0]
        state = svc._stream(key)
        push = svc.vocab.push
        out["recognizer"].append(cpu_ns(lambda: [push(state.recognizer, q, t) for _, t, q in decoded]) / n / 1e3)
        svc.vocab.reset(state.recognizer)
        results = [_copy(push(state.recognizer, q, t)) for _, t, q in decoded]  # untimed: the publish stage's input
        seqs = [np.array([s], dtype=np.int64) for s, _, _ in decoded]
        stamps = [np.array([t]) for _, t, _ in decoded]

        one = getattr(svc, "_publish_one", None)  # the one-frame path where the service has it

        def publish() -> None:
            for i, res in enumerate(results):
                state.frames = i + 1
                if one is None:
                    svc._publish(key, state, seqs[i], stamps[i], res)
                else:
                    one(key, state, decoded[i][0], decoded[i][1], res)
        out["publish"].append(cpu_ns(publish) / n / 1e3)
    return {k: round(float(np.median(v)), 2) for k, v in out.items()}


def _copy(res):
    import copy

    return copy.deepcopy(res)


def block_path(svc: ClassifierService, samples: list, streams: int, block: int, repeat: int) -> dict:
    """``block`` frames of each of ``streams`` streams per process() call, and the stages (µs per frame)."""
    n = len(samples)
    calls = [samples[i:i + streams * block] for i in range(0, n, streams * block)]
    out: dict[str, list[float]] = {k: [] for k in ("process", "key+payload+group", "decode", "recognizer",
                                                   "publish")}
    for _ in range(repeat):
        fresh(svc)
        out["process"].append(cpu_ns(lambda: [svc.process(c) for c in calls]) / n / 1e3)
        groups: list[dict[str, list[bytes]]] = []

        def group() -> None:
            for c in calls:
                g: dict[str, list[bytes]] = {}
                for s in c:
                    g.setdefault(str(s.key_expr), []).append(s.payload.to_bytes())
                groups.append(g)
        out["key+payload+group"].append(cpu_ns(group) / n / 1e3)
        blocks = []
        out["decode"].append(cpu_ns(lambda: blocks.extend(
            (k, decode_block(p, svc.mapper)) for g in groups for k, p in g.items())) / n / 1e3)
        fresh(svc)
        states = {k: svc._stream(k) for k, _ in blocks[:streams]}
        results = []
        out["recognizer"].append(cpu_ns(lambda: results.extend(
            svc.vocab.batch(b.positions, b.stamp, states[k].recognizer) for k, b in blocks)) / n / 1e3)

        def publish() -> None:
            for (k, b), res in zip(blocks, results):
                st = states[k]
                st.frames += len(b)
                svc._publish(k, st, b.seq, b.stamp, res)
        out["publish"].append(cpu_ns(publish) / n / 1e3)
    return {k: round(float(np.median(v)), 2) for k, v in out.items()}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--frames", type=int, default=4000, help="frames of the one stream (frame path)")
    parser.add_argument("--streams", type=int, default=50)
    parser.add_argument("--block", type=int, default=80, help="frames per stream per process() call (block path)")
    parser.add_argument("--blocks", type=int, default=4, help="process() calls of the block path")
    parser.add_argument("--repeat", type=int, default=3, help="runs of each; the median is reported")
    parser.add_argument("--cold-frames", type=int, default=1500,
                        help="frames of the frame path timed one by one 1 ms apart (caches as at 1 kHz)")
    parser.add_argument("--compiled", action=argparse.BooleanOptionalAction, default=True,
                        help="the service's compiled one-frame path (its \"process\"; the other is timed beside)")
    args = parser.parse_args()
    load0 = os.getloadavg()[0]
    endpoint = free_tcp_endpoint()
    router = open_router(endpoint)
    session = open_session(client_config(endpoint))
    sender = open_session(client_config(endpoint))
    cfg = load_config(ClassifierConfig, [*PRIMITIVES, "--connect", endpoint, "--instance", "stages", "--log-level",
                                          "WARNING", "--compiled" if args.compiled else "--no-compiled"], prog="stages")
    vocab = build_vocabulary(load_primitives(cfg.primitive_args), cfg)
    svc = ClassifierService(cfg, vocab)
    svc.session = session
    try:
        one = capture(session, sender, 1, args.frames, "f", 100.0)
        many = capture(session, sender, args.streams, args.block * args.blocks, "b", 100.0)
        result = {"frame_path_us_per_frame": frame_path(svc, one, args.repeat),
                  "frame_path_1khz_us_per_frame": frame_path_cold(svc, one[:args.cold_frames], 1e-3),
                  "block_path_us_per_frame": block_path(svc, many, args.streams, args.block, args.repeat),
                  "frames": {"frame_path": len(one), "block_path": len(many), "block": args.block,
                             "streams": args.streams},
                  "load_average_1min": {"before": round(load0, 2), "after": round(os.getloadavg()[0], 2)}}
    finally:
        fresh(svc)
        sender.close()
        session.close()
        router.close()
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
