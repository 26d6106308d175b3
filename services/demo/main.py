"""``ares demo``: the whole system end to end, as separate processes on one Zenoh router.

It starts a router (inside this process), the MuJoCo simulator, the controller, one classifier
process hosting the five primitives (``ares classify jab hook elbow shield uppercut``, the tracking
model unless ``--model paper``) and the recorder; asks the controller to perform each of the five primitives at a target
inside its exemplar range, each after ``--rest-s`` at the guard; replays a short piece of human
motion capture (when ``--mocap`` names a file, by default a Bandai-Namco punch in the mocap folder,
``$ARES_MOCAP_DIR`` or ``../shared/mocap``, if present); then stops every process with SIGTERM and
prints what was recognized for each primitive, as a table and one JSON line. The MCAP and Rerun recordings
land in ``--out``.

The JSON line (what the end-to-end test reads):

* ``movements``: per movement, the primitive, target, id, duration, how it ``ended`` and
  ``recognized_fraction``: per primitive, the fraction of the results whose frame stamp lies in
  [started, finished] that said yes;
* ``rest``: ``frames`` (robot frames heard at the guard: from each ``posture_achieved`` before a
  movement to its start) and ``recognized_fraction`` per primitive over those frames;
* ``robot``: ``frames_heard`` (joint_states frames this process heard from the first rest to the
  last movement's end) and ``frames_classified`` per primitive (distinct frames with a result);
* ``mocap`` (or null): ``file``, ``exit_code``, ``frames_in_clip`` and ``frames_published`` (the
  replayer's own counts), ``frames_heard`` and ``first_frame_heard`` (the lowest seq heard) by
  this process, and per primitive
  ``frames_classified`` (distinct frames with a result), ``first_frame_classified`` (the lowest
  seq with a result: the frames before it never reached that classifier) and
  ``frames_recognized`` (results saying yes);
* ``model``: the recognizer model; ``results_lost``: combined results missing by their counter;
* ``exit_codes`` per process, ``files`` in ``--out``.

Results are read from the combined key ``recognition/{source}/{stream}`` (one RecognitionBatch per
run of frames, every primitive).

Run: ``ares demo`` · then ``.venv/bin/rerun recordings/demo-<time>/demo.rrd`` to watch it.
"""

from __future__ import annotations

import json
import logging
import sys
import threading
import time
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import zenoh

from shared.control.client import perform
from shared.stack import REPO, Stack
from shared import ares, keys
from shared.bus import BusError
from shared.codec import CodecError, decode_joint_state, decode_message
from shared.config import DEFAULT_ENDPOINT, ConfigError, load_config
from shared.messages import END_KINDS, ControllerEvent, PerformRequest, RecognitionBatch, ServiceStats
from shared.recognition.recognizer import DEFAULT_MODEL, MODELS
from shared.recognition.tracking_model import REALTIME_TIMING_JITTER_S
from shared.mocap import mocap_dir
from shared.primitive import PRIMITIVES_DIR, Primitive
from shared.service import setup_logging

log = logging.getLogger("ares.demo")
PRIMITIVES = ares.PRIMITIVES
DEFAULT_MOCAP = "bandai-namco-1/dataset-1_punch_normal_002.bvh"  # in the mocap folder


@dataclass
class Observations:
    """Controller events, joint frames (stamp by seq, per stream) and recognition results heard on the bus."""

    events: list[ControllerEvent] = field(default_factory=list)
    # (source, stream, primitive) -> [(frame stamp, frame seq, decision, probability)]
    results: dict[tuple[str, str, str], list[tuple[float, int, bool, float]]] = field(default_factory=lambda: defaultdict(list))
    frames: dict[tuple[str, str], dict[int, float]] = field(default_factory=lambda: defaultdict(dict))
    stats: dict[str, ServiceStats] = field(default_factory=dict)  # last stats per service/instance key
    counters: dict[tuple[str, str, str], int] = field(default_factory=dict)  # last counter per (instance, source, stream)
    results_lost: int = 0  # combined messages missing by their counter
    lock: threading.Lock = field(default_factory=threading.Lock)
    finished: threading.Condition = field(default_factory=threading.Condition)

    def on_frame(self, sample) -> None:
        try:
            state = decode_joint_state(sample.payload.to_bytes())
        except CodecError:
            return
        source, stream = keys.stream_of(str(sample.key_expr))
        with self.lock:
            self.frames[(source, stream)][state.seq] = state.stamp

    def on_stats(self, sample) -> None:
        try:
            stats = decode_message(ServiceStats, sample.payload.to_bytes())
        except CodecError:
            return
        with self.lock:
            self.stats[f"{stats.service}/{stats.instance}"] = stats

    def on_event(self, sample) -> None:
        try:
            event = decode_message(ControllerEvent, sample.payload.to_bytes())
        except CodecError:
            return
        with self.finished:
            self.events.append(event)
            self.finished.notify_all()

    def on_result(self, sample) -> None:
        try:
            b = decode_message(RecognitionBatch, sample.payload.to_bytes())
        except CodecError:
            return
        with self.lock:
            last = self.counters.get((b.instance, b.source, b.stream), 0)
            self.results_lost += max(b.counter - last - 1, 0)
            self.counters[(b.instance, b.source, b.stream)] = b.counter
            for j, name in enumerate(b.primitives):
                rows = self.results[(b.source, b.stream, name)]
                for i in range(len(b.seq)):
                    rows.append((b.stamp[i], b.seq[i], b.decision[i][j], b.probability[i][j]))

    def wait_event(self, match, timeout: float) -> ControllerEvent | None:
        """The first event (in arrival order) for which ``match(event)`` holds, waiting up to ``timeout``."""
        def found():
            return next((e for e in self.events if match(e)), None)

        with self.finished:
            self.finished.wait_for(lambda: found() is not None, timeout)
            return found()

    def wait_end(self, request_id: str, timeout: float) -> ControllerEvent | None:
        return self.wait_event(lambda e: e.id == request_id and e.kind in END_KINDS, timeout)

    def decisions(self, source: str, stream: str, primitive: str, windows: list[tuple[float, float]]) -> list[bool]:
        """Decisions on the frames whose stamp lies in any of the [start, end) windows."""
        with self.lock:
            rows = list(self.results.get((source, stream, primitive), []))
        return [d for t, _, d, _ in rows if any(a <= t < b for a, b in windows)]

    def decided_fraction(self, source: str, stream: str, primitive: str, start: float, end: float) -> float | None:
        rows = self.decisions(source, stream, primitive, [(start, end + 1e-9)])
        return float(np.mean(rows)) if rows else None

    def classified_frames(self, source: str, stream: str, primitive: str, start: float, end: float) -> int:
        """Distinct frames (by seq) with a result whose stamp lies in [start, end]."""
        with self.lock:
            return len({s for t, s, _, _ in self.results.get((source, stream, primitive), []) if start <= t <= end})

    def wait_classified(self, source: str, stream: str, start: float, end: float, timeout: float = 15.0) -> None:
        """Wait (at least 0.3 s, at most ``timeout``) until every frame heard in [start, end] has its result:
        the classifier may trail the simulator (in lockstep they run as fast as they go)."""
        time.sleep(0.3)
        deadline = time.monotonic() + timeout
        while (time.monotonic() < deadline and self.classified_frames(source, stream, PRIMITIVES[-1], start, end)
               < self.heard_frames(source, stream, start, end)):
            time.sleep(0.05)

    def first_classified(self, source: str, stream: str, timeout: float) -> float | None:
        """The stamp of the first frame of the stream with a result, waiting up to ``timeout``: a
        classifier whose token is up may not hear the stream yet (the publisher learns of its
        subscription a moment later, longer on a loaded machine)."""
        deadline = time.monotonic() + timeout
        while True:
            with self.lock:
                rows = self.results.get((source, stream, PRIMITIVES[0]))
                if rows:
                    return min(t for t, _, _, _ in rows)
            if time.monotonic() >= deadline:
                return None
            time.sleep(0.05)

    def heard_frames(self, source: str, stream: str, start: float = -np.inf, end: float = np.inf) -> int:
        with self.lock:
            return sum(1 for t in self.frames.get((source, stream), {}).values() if start <= t <= end)

    def first_heard(self, source: str, stream: str) -> int | None:
        with self.lock:
            return min(self.frames.get((source, stream), {}), default=None)


def target_inside(primitive: Primitive, rng: np.random.Generator) -> list[float]:
    """A target between the exemplars: a random convex mix of their adverb points."""
    weights = rng.dirichlet(np.ones(len(primitive.exemplars)))
    return (weights @ primitive.exemplar_adverbs).round(4).tolist()


@dataclass
class DemoConfig:
    """Run the whole system on this machine and show what the classifiers recognized.

    Starts a Zenoh router (inside this process) on --endpoint, then the simulator, the controller,
    one classifier process for the five primitives and the recorder, each as its own process;
    performs the five primitives at random targets inside their exemplar ranges, each after
    --rest-s at the guard; replays a human punch clip (--mocap); stops everything with SIGTERM and
    prints, per movement and for the rests, the fraction of frames recognized as each primitive,
    as a table and one JSON line. Recordings and every service's log go to --out. The first run on a machine compiles
    the numba kernels first (about a minute).

    examples:
      ares demo
      ares demo --rounds 3 --seed 1 --out recordings/my-demo
      ares demo --mocap ''                          # no replay
      ares demo --endpoint tcp/127.0.0.1:7500        # another router port (one demo is running)
    """

    endpoint: str = field(default=DEFAULT_ENDPOINT, metadata={"help": "where the demo's router listens", "metavar": "EP"})
    out: str | None = field(default=None, metadata={"help": "output folder (default: recordings/demo-<UTC time>)",
                                                    "metavar": "DIR"})
    mocap: str | None = field(default=None, metadata={
        "help": f"mocap file to replay after the movements ('' = none; default: <mocap folder>/{DEFAULT_MOCAP}, "
                "the mocap folder being $ARES_MOCAP_DIR or ../shared/mocap)", "metavar": "FILE"})
    rest_s: float = field(default=0.5, metadata={"help": "seconds (sim time) at the guard before each movement"})
    rounds: int = field(default=1, metadata={"help": "how many times to perform the five primitives"})
    seed: int = field(default=7, metadata={"help": "seed of the random targets"})
    rrd: bool = field(default=True, metadata={"help": "also record into Rerun (demo.rrd); --no-rrd: MCAP only"})
    model: str = field(default=DEFAULT_MODEL, metadata={"help": "the classifier's recognizer model",
                                                        "choices": tuple(sorted(MODELS))})
    lockstep: bool = field(default=True, metadata={
        "help": "run the simulator in lockstep with the controller (each tick waits for its command; as fast as "
                "they go); --no-lockstep: paced to the wall clock, where on a loaded machine commands arrive "
                "1-4 ticks late (the tracking model then gets timing_jitter_s, docs/recognition.md)"})

    def __post_init__(self) -> None:
        if "/" not in self.endpoint:
            raise ConfigError(f"endpoint {self.endpoint!r} must look like tcp/127.0.0.1:7447")
        if not self.rest_s >= 0:
            raise ConfigError("rest_s must be ≥ 0")
        if self.rounds < 1:
            raise ConfigError("rounds must be ≥ 1")


def main(argv: Sequence[str] | None = None) -> int:
    cfg = load_config(DemoConfig, argv, prog="ares demo")
    setup_logging("INFO")

    out = Path(cfg.out or REPO / "recordings" / f"demo-{datetime.now(timezone.utc):%Y%m%dT%H%M%SZ}")
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(cfg.seed)
    primitives = {name: Primitive.load(PRIMITIVES_DIR / f"{name}.json") for name in PRIMITIVES}
    obs = Observations()
    summary: dict = {"out": str(out), "model": cfg.model, "movements": [], "rest": None, "robot": None, "mocap": None}
    rests: list[tuple[float, float]] = []  # [guard achieved, next movement started) in sim time

    try:
        stack = Stack(cfg.endpoint, out / "logs")
    except zenoh.ZError as exc:
        print(f"ares demo: cannot start the demo's router on {cfg.endpoint} ({exc}).\n"
              "Is another router or demo running there? Pass --endpoint tcp/127.0.0.1:<free port>.", file=sys.stderr)
        return 2
    except BusError as exc:
        print(f"ares demo: the bus does not carry data on this host: {exc}", file=sys.stderr)
        return 2
    status = 0
    try:
        stack.session.declare_subscriber(keys.events("ares"), obs.on_event)
        stack.session.declare_subscriber(keys.ALL_RECOGNITION_BATCHES, obs.on_result)
        stack.session.declare_subscriber(keys.joint_states("ares"), obs.on_frame)
        stack.session.declare_subscriber(keys.mocap_joint_states("human"), obs.on_frame)
        stack.session.declare_subscriber(keys.service_stats("replayer", "human"), obs.on_stats)
        record_args = ["--mcap", str(out / "demo.mcap")] + (["--rrd", str(out / "demo.rrd")] if cfg.rrd else [])
        stack.start("recorder", *record_args)
        stack.start("simulator", *(["--lockstep"] if cfg.lockstep else ["--pace", "realtime"]))
        stack.start("controller")
        # one process hosts all five; its results block rather than drop (the simulator in lockstep sends
        # bursts, and the demo counts every frame's result)
        # paced to the wall clock, commands arrive late under load: the tracking model allows for it
        timing = (["--option", f"timing_jitter_s={REALTIME_TIMING_JITTER_S}"]
                  if not cfg.lockstep and cfg.model == "tracking" else [])
        stack.start("classifier", *PRIMITIVES, "--model", cfg.model, "--block-results", *timing, instance="classifier")
        log.info("waiting for %d services (first start compiles numba kernels: up to a minute)", len(stack.members))
        try:
            stack.wait_ready(timeout=180)
        except (RuntimeError, TimeoutError) as exc:
            print(f"ares demo: {exc}", file=sys.stderr)
            return 2

        # The rests and movements counted are the ones the classifier can have heard: from its first
        # result on (the robot publishes from the start; the subscription reaches it a moment later).
        classified_from = obs.first_classified("robot", "ares", timeout=60)
        if classified_from is None:
            print("ares demo: the classifier gave no result for the robot within 60 s", file=sys.stderr)
            return 2
        last_end = -np.inf
        for _ in range(cfg.rounds):
            for name, prim in primitives.items():
                # rest at the guard first: a stream a user sees has rests between movements
                guard = obs.wait_event(lambda e: e.kind == "posture_achieved" and e.sim_time >= last_end, timeout=15)
                target = target_inside(prim, rng)
                # the rest is held in sim time by the controller (rest_s), whatever the pace
                reply = perform(stack.session, "ares", PerformRequest(primitive=name, target=target, rest_s=cfg.rest_s),
                                timeout_s=15)
                if reply is None or not reply.accepted:
                    log.error("%s was not accepted: %s", name, reply)
                    status = 1
                    continue
                end = obs.wait_end(reply.id, timeout=15)
                start = next((e.sim_time for e in obs.events if e.id == reply.id and e.kind == "started"), None)
                row = {"primitive": name, "target": target, "id": reply.id,
                       "duration_s": reply.duration_s, "ended": end.kind if end else "timeout"}
                if end is not None and start is not None:
                    if guard is not None:
                        rests.append((max(guard.sim_time, classified_from), start))
                    last_end = end.sim_time
                    obs.wait_classified("robot", "ares", start, end.sim_time)  # the movement's last results
                    row["recognized_fraction"] = {
                        p: obs.decided_fraction("robot", "ares", p, start, end.sim_time) for p in PRIMITIVES
                    }
                else:
                    status = 1
                summary["movements"].append(row)
        if rests:
            first, last = rests[0][0], last_end
            obs.wait_classified("robot", "ares", first, last)
            summary["rest"] = {"frames": sum(obs.heard_frames("robot", "ares", a, b - 1e-9) for a, b in rests),
                               "recognized_fraction": {p: _mean(obs.decisions("robot", "ares", p, rests))
                                                       for p in PRIMITIVES}}
            summary["robot"] = {"frames_heard": obs.heard_frames("robot", "ares", first, last),
                                "frames_classified": {p: obs.classified_frames("robot", "ares", p, first, last)
                                                      for p in PRIMITIVES}}

        mocap = mocap_dir() / DEFAULT_MOCAP if cfg.mocap is None else Path(cfg.mocap) if cfg.mocap else None
        if mocap is not None and mocap.exists():
            replay = stack.start("replayer", str(mocap), "--stream", "human", instance="human")
            replay.proc.wait(timeout=120)
            time.sleep(0.5)
            with obs.lock:
                seqs = {p: {seq for _, seq, _, _ in obs.results.get(("mocap", "human", p), [])} for p in PRIMITIVES}
                fired = {p: int(sum(d for _, _, d, _ in obs.results.get(("mocap", "human", p), []))) for p in PRIMITIVES}
                replayer = obs.stats.get("replayer/human")
            summary["mocap"] = {
                "file": str(mocap), "exit_code": replay.proc.returncode,
                "frames_in_clip": int(replayer.gauges.get("frames_in_clip", -1)) if replayer else None,
                "frames_published": replayer.counters.get("frames_published", 0) if replayer else None,
                "frames_heard": obs.heard_frames("mocap", "human"),
                "first_frame_heard": obs.first_heard("mocap", "human"),
                "frames_classified": {p: len(v) for p, v in seqs.items()},
                "first_frame_classified": {p: min(v, default=None) for p, v in seqs.items()},
                "frames_recognized": fired}
        elif mocap is not None:
            log.warning("mocap file %s not found; skipping the replay", mocap)
    finally:
        codes = stack.stop()
        summary["exit_codes"] = codes
        summary["results_lost"] = obs.results_lost
        if any(c != 0 for c in codes.values()):
            status = 1

    print_table(summary)
    summary["files"] = sorted(str(p.relative_to(out)) for p in out.iterdir() if p.is_file())
    print(json.dumps(summary))
    return status


def _mean(rows: list[bool]) -> float | None:
    return float(np.mean(rows)) if rows else None


def print_table(summary: dict) -> None:
    header = f"{'performed':<10} {'ended':<9}" + "".join(f"{p:>9}" for p in PRIMITIVES)
    print(f"\nFraction of the movement's frames recognized as each primitive (robot/ares, {summary.get('model')} model):")
    print(header)
    for row in summary["movements"]:
        fr = row.get("recognized_fraction") or {}
        cells = "".join(f"{'-' if fr.get(p) is None else f'{fr[p]:.0%}':>9}" for p in PRIMITIVES)
        print(f"{row['primitive']:<10} {row['ended']:<9}{cells}")
    if summary.get("rest"):
        fr = summary["rest"]["recognized_fraction"]
        cells = "".join(f"{'-' if fr.get(p) is None else f'{fr[p]:.0%}':>9}" for p in PRIMITIVES)
        print(f"{'(at rest)':<10} {'':<9}{cells}   over {summary['rest']['frames']} frames at the guard")
    if summary.get("mocap"):
        m = summary["mocap"]
        print(f"\nMocap replay {Path(m['file']).name}: frames recognized as each primitive "
              + ", ".join(f"{p} {m['frames_recognized'][p]}/{m['frames_classified'][p]}" for p in PRIMITIVES))
    print(f"\nRecordings in {summary['out']}  (view: .venv/bin/rerun {summary['out']}/demo.rrd)\n")
